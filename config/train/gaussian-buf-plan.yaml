# Distilling plan into the "buf" planner (issue 12 part 3): the PPO checkpoint mrtagent-ppo-gaussian-10
# widened to layout buf (buffer summary; zero weights at the start), then DAgger from its own
# states: the student's nets act, plan (budget_ms 10, work mode) labels every state with its
# per-candidate costs J, the planner is fitted to the expected regret sum_s pi(s) (J_s - J_min) / tau,
# then bc_dagger_rounds more rounds on the refitted student's states. Executor unchanged.
# Train:  mrta train --config config/train/gaussian-buf-plan.yaml --out runs/gaussian-buf-plan-s9 --seed 9
/**:
  ros__parameters:
    dist: gaussian
    n_tasks: 505
    n_robots: 10
    la_length: 5
    init_checkpoint: mrtagent-ppo-gaussian-10
    init_layout: buf
    n_blocks: 0
    train_agents: planner
    layout: buf
    time_scale_s: 20.0
    bc_teacher: plan
    plan_options: budget_ms=10
    bc_student_init: true
    bc_episodes: 16
    bc_epochs: 4
    bc_lr: 0.0003
    bc_minibatch: 256
    bc_value_coef: 0.0
    bc_soft_tau: 10.0
    bc_loss: regret
    bc_dagger_rounds: 2
    bc_dagger_episodes: 6
    val_episodes: 8
    keep: best
