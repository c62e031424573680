"""Fingerprints of the default policy's decisions: to compare two code trees' decisions.

Runs the shipped nextt checkpoints (greedy) on the 10 held-out scenarios per distribution of
docs/training.md (seeds 10000..10009, 505 tasks, 10 robots), and the default ``mrtagent`` on two
1000-robot scenarios (bench_scale's 1000 x 300 world; 3000 uniform tasks arriving within 30 s,
a backlog that fills the nextt window), and prints, per episode, the total cost and a hash of
the full assignment list, plus the process CPU seconds of the 1000-robot episodes, as one JSON
line. Two trees decide identically on these episodes iff their lines agree (but for the CPU
seconds and the module path). Not a test: nothing is asserted.

    OMP_NUM_THREADS=1 PYTHONPATH=TREE python bench/decision_fingerprint.py
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import mrta_ros  # noqa: E402
from mrta_ros.core.config import GeneratorConfig  # noqa: E402
from mrta_ros.core.evaluate import run_episode  # noqa: E402
from mrta_ros.core.rl.agent import load_policy  # noqa: E402
from mrta_ros.core.scenario import generate_scenario  # noqa: E402


def fingerprint(result: dict) -> list:
    return [result["cost"], hashlib.sha1(json.dumps(result["assignments"], default=str).encode()).hexdigest()[:12]]


def main() -> int:
    out: dict = {"module": mrta_ros.__file__}  # the tree whose code decided
    for dist in ("gaussian", "uniform"):
        pol = load_policy("mrtagent", checkpoint=f"mrtagent-nextt-{dist}-10")
        for seed in range(10000, 10010):
            out[f"{dist}-{seed}"] = fingerprint(run_episode(
                generate_scenario(dist=dist, n_tasks=505, n_robots=10, seed=seed), pol))
    from bench_scale import scale_scenario  # after mrta_ros: it puts its own checkout first on sys.path

    pol = load_policy("mrtagent")
    gen = GeneratorConfig(dist="uniform", uniform_low_s=0.0, uniform_high_s=30.0)
    big = {"scale-1000x300": scale_scenario(1000, 300),
           "backlog-1000x3000": generate_scenario(dist="uniform", n_tasks=3000, n_robots=1000, seed=3, gen=gen)}
    for name, sc in big.items():
        t0 = time.process_time()
        out[name] = fingerprint(run_episode(sc, pol)) + [round(time.process_time() - t0, 1)]
    sys.stdout.write(json.dumps(out) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
