# MRTAgent learned by PPO from scratch ("mrtagent-ppo", issue 12 part 2; docs/training.md "PPO from
# scratch"). No behaviour cloning, no teacher, no init checkpoint: both networks start from random
# weights and learn on the paper's alternating schedule (executor first, blocks of episodes). The
# changes to the paper's recipe, each an ablation row of docs/training.md:
#   * layout rel: pair features plus relational ones (pick-up and distance regrets, contention);
#   * reward increment: each decision is charged only the cost it causes from then on (rewards.py);
#   * critic separate: a value network with its own parameters and optimiser (critic.py);
#   * gamma_per_s: semi-Markov discounting per second of simulated time;
#   * obs_norm / reward_norm: running normalisation (folded into the saved weights).
# Train:  mrta train --config config/train/gaussian-ppo.yaml --out runs/gaussian-ppo-s0 --seed 0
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
    layout: rel
    time_scale_s: 20.0
    embed_dim: 16
    pool: sum
    lr: 0.0003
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
    obs_norm: true
    reward_norm: true
    episodes_per_update: 1
    workers: 1
    val_episodes: 8
    keep: best
