# The paper's 30-robot experiment with our recipe (shipped as mrtagent-gaussian-30.pt): the
# executor alone is retrained for a 30-robot fleet while the planner stays frozen (its weights
# are those of the init checkpoint, the 10-robot gaussian one). The executor is cloned from the
# pair-score rule searched at 30 robots,
#     mrta cem --dist gaussian --robots 30 --out runs/cem-gaussian-30 --seed 0 --generations 10 \
#              --init runs/cem-gaussian/cem.json --init-std 0.15
# (pairscore_weights below, rounded to 4 decimals; only the trto and delay weights matter for
# the executor's choice of robot for a given task), then fine-tuned by PPO as in gaussian.yaml.
# Train:  mrta train --config config/train/gaussian-30.yaml --out runs/gaussian-30-s0 --seed 0
#         (--init CHECKPOINT to start from another file than the shipped mrtagent-gaussian-10)
/**:
  ros__parameters:
    dist: gaussian
    n_tasks: 505
    n_robots: 30
    la_length: 5
    n_blocks: 4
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
    bc_teacher: pairscore
    pairscore_weights: [0.3314, 1.5429, 0.0269, -2.0067, -0.0616, 0.1384]
    bc_episodes: 20
    bc_epochs: 10
    bc_lr: 0.003
    bc_minibatch: 256
    bc_value_coef: 0.5
    bc_dagger_rounds: 1
    bc_dagger_episodes: 6
    val_episodes: 6
    keep: best
