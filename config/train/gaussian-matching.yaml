# MRTAgent, the first recipe of ours (shipped until 2026-12-14; now an ablation row of docs/training.md):
# the paper's problem (505 tasks, 10 robots, LA 5) and PPO with these changes, measured to help:
#   * "pair" features (the executor sees each robot's pick-up time for the chosen task,
#     the planner each task's best pick-up), time features in units of 20 s;
#   * a behaviour-cloning warm start from the Hungarian "matching" baseline;
#   * PPO fine-tuning of the executor only (the cloned planner stays frozen: planner PPO
#     blocks made it worse), 12 blocks of 40 episodes, smaller lr, larger value coefficient,
#     keeping the weights that validate best (validation scenarios 20000.., disjoint from
#     the held-out set 10000..10009).
# Train:  mrta train --config config/train/gaussian-matching.yaml --out runs/gaussian-matching-s0 --seed 0
/**:
  ros__parameters:
    dist: gaussian
    n_tasks: 505
    n_robots: 10
    la_length: 5
    n_blocks: 12
    block_episodes: 40
    first_agent: executor
    train_agents: executor
    frozen_greedy: true
    layout: pair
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
    bc_teacher: matching
    bc_episodes: 20
    bc_epochs: 30
    bc_lr: 0.003
    bc_minibatch: 256
    bc_value_coef: 0.5
    val_episodes: 4
    keep: best
