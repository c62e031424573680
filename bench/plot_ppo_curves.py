"""Learning curves of PPO-from-scratch runs with the BFO, FIFO and matching levels measured in this run.

    python bench/plot_ppo_curves.py runs/gaussian-ppo-s0 runs/uniform-ppo-s0 -o docs/ppo_learning_curves.png

One column per run directory (of ``mrta train``). Top: the training episodes' cost (the learning
agent samples, the frozen one is greedy; 20-episode trailing mean; blocks shaded by which agent
learns) with the baselines' mean cost on every ``--stride``-th training scenario of the run (the
same scenario seeds). Bottom: the greedy validation cost after each block (both agents greedy,
validation seeds 20000..) with the baselines' mean on the same validation scenarios.
Also prints the baseline levels and the curve's endpoints, so the figure's numbers are in the log.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys

import numpy as np


def _baselines(dist, n_tasks, n_robots, seeds):
    from mrta_ros.core.evaluate import run_episode
    from mrta_ros.core.registry import make_policy
    from mrta_ros.core.scenario import generate_scenario

    out = {}
    for name in ("bfo", "fifo", "matching"):
        out[name] = float(np.mean([run_episode(generate_scenario(dist=dist, n_tasks=n_tasks, n_robots=n_robots,
                                                                 seed=int(s)), make_policy(name))["cost"]
                                   for s in seeds]))
    return out


def _finish(ax, baselines: dict, title: str, ylabel: str) -> None:
    """Dashed baseline levels, y range from the best baseline to above FIFO, title and labels."""
    for k, (name, lvl) in enumerate(sorted(baselines.items())):
        ax.axhline(lvl / 1e3, ls="--", lw=1.0, color=f"C{k + 2}", label=f"{name} ({lvl / 1e3:.2f})")
    ax.set_ylim(0.9 * min(baselines.values()) / 1e3, 1.15 * baselines["fifo"] / 1e3)
    ax.set_title(title)
    ax.set_xlabel("episode")
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--stride", type=int, default=40, help="every k-th training scenario for the baselines")
    ap.add_argument("--smooth", type=int, default=20)
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mrta_ros.core.rl.plots import _moving_average

    fig, axes = plt.subplots(2, len(args.runs), figsize=(6.5 * len(args.runs), 8), squeeze=False)
    for col, run in enumerate(args.runs):
        cfg = json.load(open(os.path.join(run, "config.json")))["train"]
        with open(os.path.join(run, "log.csv"), newline="") as f:
            rows = list(csv.DictReader(f))
        with open(os.path.join(run, "val.csv"), newline="") as f:
            val = list(csv.DictReader(f))
        ep = np.array([int(r["episode"]) for r in rows])
        cost = np.array([float(r["charts/episode_cost"]) for r in rows])
        seeds = np.array([int(r["scenario_seed"]) for r in rows])
        agents = [r["agent"] for r in rows]
        b_train = _baselines(cfg["dist"], cfg["n_tasks"], cfg["n_robots"], seeds[::args.stride])
        val_seeds = [20_000 + i for i in range(cfg["val_episodes"])]
        b_val = _baselines(cfg["dist"], cfg["n_tasks"], cfg["n_robots"], val_seeds)
        ax = axes[0, col]
        start = 0
        for k in range(1, len(agents) + 1):
            if k == len(agents) or agents[k] != agents[start]:
                ax.axvspan(ep[start], ep[k - 1] + 1, color="C0" if agents[start] == "planner" else "C1",
                           alpha=0.08, lw=0)
                start = k
        ax.plot(ep, cost / 1e3, lw=0.4, color="0.6")
        ax.plot(ep, _moving_average(cost, args.smooth) / 1e3, lw=1.6, color="k", label="PPO (training episodes)")
        _finish(ax, b_train, f"{os.path.basename(run.rstrip('/'))}: training ({cfg['dist']}; "
                "blue = planner learns)", "episode cost x 10^3")
        ax = axes[1, col]
        vx = np.array([int(r["episode"]) for r in val])
        vy = np.array([float(r["val_cost"]) for r in val])
        ax.plot(vx, vy / 1e3, "o-", color="k", ms=3, label="PPO, both greedy")
        _finish(ax, b_val, f"greedy validation ({len(val_seeds)} scenarios, seeds 20000..)",
                "mean cost x 10^3")
        print(f"{run}: train baselines {b_train} (every {args.stride}th scenario); val baselines {b_val}; "
              f"last 40 training episodes {cost[-40:].mean():.1f}; val first/best/last "
              f"{vy[0]:.1f}/{vy.min():.1f}/{vy[-1]:.1f}; val best / BFO {vy.min() / b_val['bfo']:.4f}")
    fig.tight_layout()
    fig.savefig(args.output, dpi=110)
    print(f"wrote {args.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
