# The first 30-robot recipe of ours (shipped until 2026-12-14, now an ablation row of
# docs/training.md): the paper's 30-robot experiment, the executor alone retrained for a 30-robot
# fleet while the planner stays frozen (the init checkpoint's). PPO settings are those of
# gaussian-matching.yaml; no behaviour cloning (the executor starts from the 10-robot one).
# Train:  mrta train --config config/train/gaussian-30-matching.yaml \
#             --init runs/gaussian-matching-s0/model.pt --out runs/gaussian-30-matching-s0 --seed 0
/**:
  ros__parameters:
    dist: gaussian
    n_tasks: 505
    n_robots: 30
    la_length: 5
    n_blocks: 8
    block_episodes: 40
    train_agents: executor
    init_checkpoint: mrtagent-gaussian-10
    frozen_greedy: true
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
    bc_teacher: ""
    val_episodes: 4
    keep: best
