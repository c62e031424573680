# "mrtagent" distilled from a windowed planner (issue 12 part 3, session 7): the shipped PPO
# checkpoint mrtagent-ppo-uniform-10 (layout rel) fine-tuned by DAgger of `plan` whose rollouts
# cover only the first 10 buffer tasks (plan_options window=10: the LA's 5 and the next 5), not
# the whole known buffer (hundreds of tasks) the session-5/6 distillations imitated:
#   * teacher quality (bench/bench_plan.py, validation seeds 20000..20004, budget_ms 10):
#     window 5 (the LA only) 1.144 x BFO, window 8 0.946, window 10 0.921 (gaussian 1.136 /
#     0.953 / 0.923), about 2 ms a decision, so labels are cheap;
#   * DAgger from the start: the checkpoint's nets act, the teacher labels every state they
#     visit (bc_student_init), then bc_dagger_rounds more rounds with the refitted student;
#   * soft targets softmax(-J / bc_soft_tau) over LA slots from the teacher's per-candidate
#     costs, fitted by the student's expected regret (bc_loss regret); planner only, the PPO
#     executor is kept;
#   * bc_val_rounds: the greedy nets are validated (seeds 20000..20009) before cloning and after
#     every fit; keep best makes the best of these model.pt (the start when nothing helps).
# Train:  nice -n 5 mrta train --config config/train/uniform-distil.yaml --out runs/uniform-distil-s12 --seed 12
/**:
  ros__parameters:
    dist: uniform
    n_tasks: 505
    n_robots: 10
    la_length: 5
    init_checkpoint: mrtagent-ppo-uniform-10
    n_blocks: 0
    train_agents: planner
    layout: rel
    time_scale_s: 20.0
    obs_norm: false
    bc_teacher: plan
    plan_options: budget_ms=10,window=10
    bc_student_init: true
    bc_episodes: 20
    bc_epochs: 4
    bc_lr: 0.0001
    bc_minibatch: 256
    bc_value_coef: 0.0
    bc_soft_tau: 10.0
    bc_loss: regret
    bc_dagger_rounds: 1
    bc_dagger_episodes: 8
    val_episodes: 10
    bc_val_rounds: true
    keep: best
