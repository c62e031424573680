"""How often is the executor's robot for a slot the slot's earliest-pick-up robot?

    PYTHONPATH=. python bench/executor_vs_earliest.py 20000,20001

For the default networks of each distribution (mrtagent-ppo-DIST-10, greedy) on the given
scenario seeds (505 tasks, 10 robots, kinematic; use validation seeds), at every state they
visit: for every feasible LA slot (``GreedyNets.slot_pairs``: the pairs ``teacher_base: student``
scores) and for the slot the planner chose, the fraction where the executor's robot r_i is b_i,
the eligible active robot of the earliest pick-up. The planner's pair features describe task i
with b_i ("pair3"/"rel": pickup_0, trto_0, delay_0; "next": gain(i, b_i)), so when r_i = b_i
almost always, a separate per-pair head over (i, r_i) would see what the planner already sees
(docs/training.md, session 8).
"""
import sys

import numpy as np

from mrta_ros.core.env import DispatchEnv
from mrta_ros.core.rl.agent import resolve_checkpoint
from mrta_ros.core.rl.checkpoint import load_checkpoint
from mrta_ros.core.rl.features import _active, _best_robots
from mrta_ros.core.rl.networks import NumpyNet
from mrta_ros.core.rl.train import GreedyNets
from mrta_ros.core.scenario import generate_scenario

if len(sys.argv) != 2:
    sys.exit(__doc__)
seeds = [int(s) for s in sys.argv[1].split(",")]
for dist in ("gaussian", "uniform"):
    p, e, spec, _c, _m = load_checkpoint(resolve_checkpoint("mrtagent", f"mrtagent-ppo-{dist}-10"))
    nets = GreedyNets({"planner": NumpyNet(p), "executor": NumpyNet(e)}, spec)
    n = same = n_chosen = same_chosen = 0
    for s in seeds:
        env = DispatchEnv(generate_scenario(dist=dist, n_tasks=505, n_robots=10, seed=s))
        obs = env.reset()
        while obs is not None:
            b = _best_robots(obs, np.asarray(obs.elig) & _active(obs, obs.n_robots)[None, :])
            pairs = nets.slot_pairs(obs)
            n += len(pairs)
            same += sum(int(r == b[slot]) for slot, r in pairs)
            slot, r = pairs[0]  # the planner's choice first
            n_chosen += 1
            same_chosen += int(r == b[slot])
            obs, _, _ = env.step(slot, r)
    print(f"{dist}: r_i == b_i at {same / n:.3f} of {n} feasible slots, {same_chosen / n_chosen:.3f} of "
          f"{n_chosen} chosen slots", flush=True)
