# "mrtagent" with the next-tasks look-ahead observation (layout next, issue 12 part 3, session 8):
# the shipped PPO checkpoint mrtagent-ppo-uniform-10 (layout rel) widened to layout "next" (rel + per
# pair the gain in nearest-robot distance over the next 5 tasks behind the LA, features.py; the
# new input columns start at zero, so training starts from exactly the checkpoint's decisions),
# then DAgger of `plan` with a 10-task window (the LA and the 5 tasks the new features cover)
# scoring the student's own pairs (teacher_base student: each feasible slot with the student
# executor's robot), expected-regret loss on soft targets (tau 10), planner only; validated
# (seeds 20000..20009) before cloning and after every fit, keep best (the start when nothing helps).
# Train:  nice -n 5 mrta train --config config/train/uniform-next.yaml --out runs/distil3/uniform-next-s12 --seed 12
/**:
  ros__parameters:
    dist: uniform
    n_tasks: 505
    n_robots: 10
    la_length: 5
    init_checkpoint: mrtagent-ppo-uniform-10
    init_layout: next
    n_blocks: 0
    train_agents: planner
    layout: next
    time_scale_s: 20.0
    obs_norm: false
    bc_teacher: plan
    plan_options: budget_ms=10,window=10
    teacher_base: student
    bc_student_init: true
    bc_episodes: 20
    bc_epochs: 4
    bc_lr: 0.0003
    bc_minibatch: 256
    bc_value_coef: 0.0
    bc_soft_tau: 10.0
    bc_loss: regret
    bc_dagger_rounds: 1
    bc_dagger_episodes: 8
    val_episodes: 10
    bc_val_rounds: true
    keep: best
