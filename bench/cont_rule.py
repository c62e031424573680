"""The "nextt" continuation feature used as a rule, no network: what the timed look-ahead alone is worth.

    PYTHONPATH=. python bench/cont_rule.py runs/val/gaussian/*.json

Policy ``cont``: the valid LA slot i of the least J(i, b_i) (core/rl/features.py, layout "nextt": the pair
(i, its earliest-pick-up robot b_i) followed by BFO over the other LA tasks and the next NEXT_K behind, on
the compiled engine, from the observation alone), robot b_i. Policy ``cont-pair``: the same slot, then the
robot j of the least J(i, j). Per file the cost of BFO and of both rules (kinematic, 505 x 10 on the
project's files), then the mean ratio to BFO. Not a shipped policy: a yardstick for the networks.
"""
import sys

import numpy as np

from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.policies import BFOPolicy, earliest_pickup_robot
from mrta_ros.core.rl.features import _best_robots, continuation_costs
from mrta_ros.core.scenario import load_scenario


class ContRule:
    def __init__(self, pair_robot: bool):
        self.pair_robot = pair_robot
        self.name = "cont-pair" if pair_robot else "cont"

    def choose_task(self, obs) -> int:
        b = _best_robots(obs, obs.elig)
        v = np.flatnonzero(obs.task_mask & obs.elig[np.arange(len(b)), b])
        return int(v[np.argmin(continuation_costs(obs, v, b[v]))])

    def choose_robot(self, obs, slot: int) -> int:
        if not self.pair_robot:
            return earliest_pickup_robot(obs, slot)
        js = np.flatnonzero(obs.elig[slot])
        return int(js[np.argmin(continuation_costs(obs, np.full(len(js), slot), js))])


ratios = {"cont": [], "cont-pair": []}
for path in sys.argv[1:]:
    sc = load_scenario(path)
    bfo = run_episode(sc, BFOPolicy())["cost"]
    row = [f"{path}: bfo {bfo:.0f}"]
    for pol in (ContRule(False), ContRule(True)):
        c = run_episode(sc, pol)["cost"]
        ratios[pol.name].append(c / bfo)
        row.append(f"{pol.name} {c:.0f} ({c / bfo:.3f})")
    print(", ".join(row), flush=True)
print({k: round(float(np.mean(v)), 4) for k, v in ratios.items()}, "mean ratio to BFO over", len(sys.argv) - 1, "files")
