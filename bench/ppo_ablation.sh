#!/bin/sh
# Ablation of the PPO-from-scratch recipe (docs/training.md "PPO from scratch: ablation").
# Each run is config/train/gaussian-ppo.yaml on a shortened schedule (6 blocks of 20 episodes,
# executor / planner alternating, run seed 0) with one change undone; then every model is
# compared on the 10 held-out files:
#   sh bench/ppo_ablation.sh a & sh bench/ppo_ablation.sh b      # two queues, runs/abl-*
#   mrta compare --scenario runs/heldout/gaussian -p bfo -p fifo -p matching \
#       $(for r in runs/abl-*/model.pt; do printf -- '-p mrtagent=%s ' $r; done)
set -e
CFG=config/train/gaussian-ppo.yaml
run() { name=$1; shift; [ -f runs/abl-$name/model.pt ] || mrta train --config $CFG --out runs/abl-$name \
        --set n_blocks=6 --set block_episodes=20 --seed 0 --no-progress "$@"; }
case "${1:-all}" in
  a|all)
    run full
    run reward-step    --set reward=step
    run gamma-decision --set gamma_per_s=0.0
    run paper --set layout=paper --set time_scale_s=100.0 --set reward=step --set critic=shared \
        --set vf_coef=0.0002 --set gamma_per_s=0.0 --set obs_norm=false --set reward_norm=false \
        --set minibatch_size=32 ;;
esac
case "${1:-all}" in
  b|all)
    run layout-paper   --set layout=paper --set time_scale_s=100.0
    run critic-shared  --set critic=shared --set vf_coef=0.0002
    run no-norm        --set obs_norm=false --set reward_norm=false
    run layout-pair3   --set layout=pair3 ;;
esac
