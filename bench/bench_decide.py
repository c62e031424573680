"""Decision time per epoch for FIFO, BFO and matching, and whole-episode evaluation time.

    python bench/bench_decide.py [--repeats 200]

Decision time: the policy's two calls (choose_task + choose_robot) on real
observations taken from an episode's epochs (LA 5) at 10, 100 and 1000
robots. Episode time: a whole kinematic episode, 505 and 2005 tasks, 10
robots. Medians, with the ratio to FIFO measured in the same run (timings on
this machine are noisy; the ratios are what to compare).
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mrta_ros.core.env import DispatchEnv  # noqa: E402
from mrta_ros.core.evaluate import run_episode  # noqa: E402
from mrta_ros.core.registry import BASELINES  # noqa: E402
from mrta_ros.core.scenario import generate_scenario  # noqa: E402


def sample_observations(n_robots: int, k: int):
    """k observations from the epochs of a BFO episode (tasks scale with the fleet)."""
    sc = generate_scenario(dist="uniform", n_tasks=max(60, 3 * n_robots), n_robots=n_robots, seed=1)
    env = DispatchEnv(sc)
    obs, out, bfo = env.reset(), [], BASELINES["bfo"]()
    while obs is not None and len(out) < k:
        out.append(obs)
        slot = bfo.choose_task(obs)
        obs, _, _ = env.step(slot, bfo.choose_robot(obs, slot))
    return out


def time_decisions(policy_cls, observations, repeats):
    times = []
    for _ in range(repeats):
        for obs in observations:
            p = policy_cls()
            t0 = time.perf_counter()
            slot = p.choose_task(obs)
            p.choose_robot(obs, slot)
            times.append(time.perf_counter() - t0)
    return np.array(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    print("decision time per epoch (choose_task + choose_robot), LA 5")
    print(f"{'robots':>7} {'policy':>9} {'median us':>10} {'p99 us':>9} {'x FIFO':>7}")
    for n in (10, 100, 1000):
        observations = sample_observations(n, 30)
        base = None
        for name in ("fifo", "bfo", "matching"):
            t = time_decisions(BASELINES[name], observations, args.repeats)
            med = float(np.median(t))
            base = base or med
            print(f"{n:7d} {name:>9} {med * 1e6:10.1f} {np.percentile(t, 99) * 1e6:9.1f} "
                  f"{med / base:7.2f}")
    print("\nwhole kinematic episode, 10 robots (median of 3)")
    print(f"{'tasks':>7} {'policy':>9} {'seconds':>9} {'x FIFO':>7}")
    for m in (505, 2005):
        sc = generate_scenario(dist="gaussian", n_tasks=m, n_robots=10, seed=2)
        base = None
        for name in ("fifo", "bfo", "matching"):
            runs = []
            for _ in range(3):
                t0 = time.perf_counter()
                run_episode(sc, BASELINES[name]())
                runs.append(time.perf_counter() - t0)
            med = float(np.median(runs))
            base = base or med
            print(f"{m:7d} {name:>9} {med:9.3f} {med / base:7.2f}")


if __name__ == "__main__":
    main()
