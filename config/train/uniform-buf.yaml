# MRTAgent with the buffer-summary observation extension ("buf" layout, issue 12 part 3;
# docs/training.md "Buffer summary + PPO fine-tuning"). Starts from the PPO-from-scratch checkpoint
# mrtagent-ppo-uniform-10 (layout rel), widened to layout buf: the new inputs (a summary of the tasks
# behind the LA, features.py) get zero weights, so the start decides exactly as that checkpoint;
# then PPO (part 2's recipe: increment reward, separate critic, SMDP discount, reward
# normalisation) on the alternating schedule. obs_norm is off: the checkpoint's normaliser is
# already folded into its first layers. The fresh critic is fitted alone for the first 10
# updates of each agent. No teacher.
# Train:  mrta train --config config/train/uniform-buf.yaml --out runs/uniform-buf-s0 --seed 0
/**:
  ros__parameters:
    dist: uniform
    n_tasks: 505
    n_robots: 10
    la_length: 5
    init_checkpoint: mrtagent-ppo-uniform-10
    init_layout: buf
    critic_warmup_updates: 10
    n_blocks: 20
    block_episodes: 40
    first_agent: planner
    train_agents: both
    frozen_greedy: true
    layout: buf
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
