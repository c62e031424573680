# control: the same fine-tuning without the buffer summary (layout stays rel)
/**:
  ros__parameters:
    dist: gaussian
    n_tasks: 505
    n_robots: 10
    la_length: 5
    init_checkpoint: mrtagent-ppo-gaussian-10
    init_layout: ""
    critic_warmup_updates: 10
    n_blocks: 20
    block_episodes: 40
    first_agent: planner
    train_agents: both
    frozen_greedy: true
    layout: rel
    time_scale_s: 20.0
    embed_dim: 16
    pool: sum
    lr: 0.0001
    gamma: 0.99
    gamma_per_s: 0.995
    gae_lambda: 0.95
    ent_coef: 0.001
    minibatch_size: 64
    clip: 0.2
    update_epochs: 4
    max_grad_norm: 0.5
    norm_adv: true
    reward: increment
    critic: separate
    critic_lr: 0.001
    obs_norm: false
    reward_norm: true
    episodes_per_update: 1
    workers: 1
    val_episodes: 8
    keep: best
