# MRTAgent, the paper's recipe (AAMAS 2025, "Together We Rise"): PPO, planner and executor
# alternating in 24 blocks of 40 episodes, 505 tasks, 10 robots, LA 5, gaussian arrivals.
# Every value here equals the TrainConfig default (a test keeps them in step).
# Train:  mrta train --config config/train/gaussian-paper.yaml --out runs/paper-gaussian-s0 --seed 0
/**:
  ros__parameters:
    dist: gaussian
    n_tasks: 505
    n_robots: 10
    la_length: 5
    n_blocks: 24
    block_episodes: 40
    first_agent: executor
    train_agents: both
    frozen_greedy: true
    layout: paper
    time_scale_s: 100.0
    embed_dim: 16
    pool: sum
    lr: 0.0003
    gamma: 0.99
    gae_lambda: 0.95
    ent_coef: 0.001
    vf_coef: 0.0002
    minibatch_size: 32
    clip: 0.2
    update_epochs: 4
    max_grad_norm: 0.5
    norm_adv: true
    reward_scale: 0.01
    bc_teacher: ""
    bc_episodes: 0
    val_episodes: 4
    keep: last
