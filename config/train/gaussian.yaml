# MRTAgent, our recipe ("mrtagent", shipped as mrtagent-gaussian-10.pt; docs/training.md has the
# ablation that chose it). The paper's problem (505 tasks, 10 robots, LA 5) and networks
# (16-wide embeddings, attention pooling, 48 -> 8 -> 1 heads) with these changes:
#   * "pair3" features: the executor sees each robot's pick-up time, distance and wait for the
#     chosen task; the planner each task's three best robots (pick-up, distance, delay);
#     time features in units of 20 s;
#   * a behaviour-cloning warm start from the pair-score rule (pairscore.py) whose six weights
#     were learned by the cross-entropy method on episode cost:
#         mrta cem --dist gaussian --out runs/cem-gaussian --seed 0
#         mrta cem --dist gaussian --out runs/cem16-gaussian --seed 1 --scenarios 16 --generations 12 \
#                  --init runs/cem-gaussian/cem.json --init-std 0.15
#     (pairscore_weights below = the second search's weights, rounded to 4 decimals), then
#     2 DAgger rounds of 10 episodes (the student acts, the rule labels);
#   * PPO fine-tuning of the executor only (the cloned planner stays frozen: planner PPO blocks
#     made it worse), 6 blocks of 40 episodes, smaller lr, larger value coefficient, keeping the
#     weights that validate best on 10 validation scenarios (seeds 20000..20009, disjoint from the
#     held-out set).
# Train:  mrta train --config config/train/gaussian.yaml --out runs/gaussian-s0 --seed 0
/**:
  ros__parameters:
    dist: gaussian
    n_tasks: 505
    n_robots: 10
    la_length: 5
    n_blocks: 6
    block_episodes: 40
    first_agent: executor
    train_agents: executor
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
    bc_teacher: pairscore
    pairscore_weights: [0.1727, 1.0077, -0.0239, -1.3612, 0.0092, 0.0924]
    bc_episodes: 40
    bc_epochs: 10
    bc_lr: 0.003
    bc_minibatch: 256
    bc_value_coef: 0.5
    bc_dagger_rounds: 2
    bc_dagger_episodes: 10
    val_episodes: 10
    keep: best
