# MRTAgent distilled from a rollout teacher ("mrtagent", second recipe; docs/training.md).
# The teacher (mrta_ros/core/rl/teacher.py) improves on BFO by rollouts: at every epoch it
# commits each of the k best pairs by pick-up time in a copy of the environment, lets BFO make
# the next H decisions on a *resampled* future (arrivals redrawn from the uniform distribution, so
# the teacher sees no future task of the scenario), and keeps the pair of the lowest cost.
# The networks (pair features, as gaussian.yaml) are cloned from its decisions, then DAgger
# rounds (the student acts, the teacher labels the states it visits) and refits.
# Train:  mrta train --config config/train/uniform-rollout.yaml --out runs/uniform-rollout-s0 --seed 0
/**:
  ros__parameters:
    dist: uniform
    n_tasks: 505
    n_robots: 10
    la_length: 5
    n_blocks: 0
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
    bc_teacher: rollout
    bc_episodes: 20
    bc_epochs: 30
    bc_lr: 0.003
    bc_minibatch: 256
    bc_value_coef: 0.5
    bc_dagger_rounds: 2
    bc_dagger_episodes: 6
    teacher_base: bfo
    teacher_k: 4
    teacher_horizon: 10
    teacher_future: resample
    teacher_samples: 1
    val_episodes: 4
    keep: best
