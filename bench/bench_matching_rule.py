"""Which matched pair should `matching` commit? (docs/model.md "Baselines")

    python bench/bench_matching_rule.py

Mean cost (x 10^3) over gaussian and uniform scenarios, seeds 0-4, 505 tasks, 10 robots,
kinematic model, of FIFO, BFO and matching with each commit rule: "earliest" (the matched pair
with the earliest pick-up, shipped) and "cheapest" (the matched pair of least TRTO + alpha TTGT).
"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mrta_ros.core.evaluate import run_episode  # noqa: E402
from mrta_ros.core.policies import BFOPolicy, FIFOPolicy, MatchingPolicy  # noqa: E402
from mrta_ros.core.scenario import generate_scenario  # noqa: E402

POLICIES = {"fifo": FIFOPolicy, "bfo": BFOPolicy,
            "matching (earliest)": lambda: MatchingPolicy("earliest"),
            "matching (cheapest)": lambda: MatchingPolicy("cheapest")}


def main():
    print(f"{'dist':<9}" + "".join(f"{name:>22}" for name in POLICIES))
    for dist in ("gaussian", "uniform"):
        costs = {name: [] for name in POLICIES}
        for seed in range(5):
            sc = generate_scenario(dist=dist, n_tasks=505, n_robots=10, seed=seed)
            for name, make in POLICIES.items():
                costs[name].append(run_episode(sc, make())["cost"] / 1e3)
        print(f"{dist:<9}" + "".join(f"{np.mean(v):22.2f}" for v in costs.values()))


if __name__ == "__main__":
    main()
