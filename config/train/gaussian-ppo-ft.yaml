# PPO fine-tuning of the shipped PPO-from-scratch checkpoint mrtagent-ppo-gaussian-10 (issue 12
# part 3; measured, not shipped: docs/training.md "PPO fine-tuning of the shipped PPO
# checkpoints", run A; runs B-E are --set variants of this file). No teacher, no cloning: the
# start is the shipped file (its observation normaliser is folded into its first layers, so
# obs_norm is off and the nets take raw features, as when deployed). Executor only (the planner
# frozen, greedy): the learned agent's TRTO is its weak part (0.989 x BFO's vs matching's 0.947).
# Against part 2's recipe (gaussian-ppo.yaml):
#   * a fresh separate critic (the shipped file has none) fitted alone for the first block
#     (critic_warmup_updates 10 x 4 episodes; policy learning rate 0 meanwhile);
#   * lr 5e-5 decaying linearly to 0 (lr_decay), 4 episodes per update (about 4 x 500 decisions:
#     a less noisy gradient), entropy bonus 0.003 (the shipped executor's entropy had collapsed
#     to 0.03-0.05);
#   * 10 validation scenarios (seeds 20000..20009); model.pt = the best-validated weights, the
#     start itself when no block beats it.
# Train:  mrta train --config config/train/gaussian-ppo-ft.yaml --out runs/gaussian-ppo-ft-s1 --seed 1
/**:
  ros__parameters:
    dist: gaussian
    n_tasks: 505
    n_robots: 10
    la_length: 5
    init_checkpoint: mrtagent-ppo-gaussian-10
    critic_warmup_updates: 10
    n_blocks: 5
    block_episodes: 40
    first_agent: executor
    train_agents: executor
    frozen_greedy: true
    layout: rel
    time_scale_s: 20.0
    embed_dim: 16
    pool: sum
    lr: 0.00005
    lr_decay: true
    gamma: 0.99
    gamma_per_s: 0.995
    gae_lambda: 0.95
    ent_coef: 0.003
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
    episodes_per_update: 4
    workers: 1
    val_episodes: 10
    keep: best
