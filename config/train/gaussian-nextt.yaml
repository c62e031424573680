# "mrtagent" with the TIMED look-ahead observation (layout nextt, issue 12 part 3, session 9): the
# shipped PPO checkpoint mrtagent-ppo-gaussian-10 (layout rel) widened to layout "nextt" (rel + per pair
# the cost of the pair followed by BFO over the other LA tasks and the next 5 behind, on the compiled
# kinematic engine, and the pair's delivery time; features.py), new input columns at zero, then the
# recipe of gaussian-next.yaml: DAgger of `plan` (10-task window) scoring the student's own pairs,
# expected-regret loss (tau 10), planner only, validated (seeds 20000..20009) before cloning and
# after every fit, keep best.
# Train:  nice -n 5 mrta train --config config/train/gaussian-nextt.yaml --out runs/distil4/g-nextt-s11 --seed 11
#         [--set bc_cache=runs/distil4/labels-g-nextt2-pi-s11.pkl: the first 20 episodes' labels, relabelled
#          from session 8's cache by bench/relabel_cache.py]
# The shipped mrtagent-nextt-gaussian-10 is this run's model.pt (keep best: validation chose the DAgger round
# 2); lr / epochs / rounds chosen among four settings on validation (docs/training.md).
/**:
  ros__parameters:
    dist: gaussian
    n_tasks: 505
    n_robots: 10
    la_length: 5
    init_checkpoint: mrtagent-ppo-gaussian-10
    init_layout: nextt
    n_blocks: 0
    train_agents: planner
    layout: nextt
    time_scale_s: 20.0
    obs_norm: false
    bc_teacher: plan
    plan_options: budget_ms=10,window=10
    teacher_base: student
    bc_student_init: true
    bc_episodes: 20
    bc_epochs: 12
    bc_lr: 0.002
    bc_minibatch: 256
    bc_value_coef: 0.0
    bc_soft_tau: 10.0
    bc_loss: regret
    bc_dagger_rounds: 3
    bc_dagger_episodes: 8
    val_episodes: 10
    bc_val_rounds: true
    keep: best
