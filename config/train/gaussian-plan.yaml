# "mrtagent" distilled from the online planner (issue 12 part 3): the shipped mrtagent-gaussian-10
# (pair-score clone + PPO executor, config/train/gaussian.yaml) fine-tuned by behaviour cloning of the
# `plan` policy (mrta_ros/core/plan/planner.py, budget_ms 10, work mode, deterministic):
#   * DAgger from the start: the shipped nets act, the planner labels every state they visit
#     (bc_student_init), then bc_dagger_rounds more rounds with the refitted student;
#   * soft planner targets: softmax(-J / bc_soft_tau) over LA slots of the planner's per-candidate
#     costs (J2 of the nested rollout where level 2 ran, else J1), not only its argmax, fitted by
#     the student's expected regret (bc_loss regret); only the planner network is refitted
#     (train_agents planner), the shipped PPO executor is kept;
#   * measured (docs/training.md): worse than the shipped checkpoint; not shipped;
#   * no PPO (n_blocks 0); the weights kept are those after the last refit (keep: best on the
#     10 validation scenarios, seeds 20000..20009, one validation after cloning).
# Train (docs/training.md):
#   nice -n 10 mrta train --config config/train/gaussian-plan.yaml --out runs/gaussian-plan-s7 --seed 7
/**:
  ros__parameters:
    dist: gaussian
    n_tasks: 505
    n_robots: 10
    la_length: 5
    n_blocks: 0
    block_episodes: 40
    first_agent: executor
    train_agents: planner
    frozen_greedy: true
    layout: pair3
    time_scale_s: 20.0
    embed_dim: 16
    pool: sum
    lr: 0.0001
    gamma: 0.99
    gae_lambda: 0.95
    ent_coef: 0.001
    vf_coef: 0.05
    minibatch_size: 32
    clip: 0.2
    update_epochs: 4
    max_grad_norm: 0.5
    norm_adv: true
    reward_scale: 0.01
    bc_teacher: plan
    pairscore_weights: [0.1727, 1.0077, -0.0239, -1.3612, 0.0092, 0.0924]
    bc_episodes: 10
    bc_epochs: 6
    bc_lr: 0.001
    bc_minibatch: 256
    bc_value_coef: 0.0
    bc_dagger_rounds: 1
    bc_dagger_episodes: 4
    val_episodes: 10
    keep: best
    init_checkpoint: mrtagent-gaussian-10
    bc_student_init: true
    bc_soft_tau: 10.0
    bc_loss: regret
    plan_options: budget_ms=10
    bc_cache: runs/plan-labels/gaussian-s7.pkl
