"""Training figures: the learning curve of one or more runs (like the paper's training figure).

``plot_training(run_dirs, out_png)`` reads ``RUN_DIR/log.csv`` of every run
(the rows :func:`mrta_ros.core.rl.train.train` writes, one per PPO update),
and draws the episode cost (x 10^3) against the episode index: the mean over
runs (seeds) as a line, the band mean +- one standard deviation (min..max when
there are two runs), a moving average of ``smooth`` episodes on top, and the
alternation blocks shaded by which agent learns (planner / executor), taken
from the first run. Baseline levels (e.g. ``{"BFO": 16285}``) are drawn as
horizontal lines when given.
"""
from __future__ import annotations

import csv
import os
from typing import Dict, Optional, Sequence

import numpy as np

AGENT_COLOURS = {"planner": "#dbe9f6", "executor": "#fbe3d6"}


def read_log(run_dir: str) -> Dict[str, np.ndarray]:
    """Columns of RUN_DIR/log.csv: episode, cost (float arrays) and agent (str array)."""
    path = os.path.join(run_dir, "log.csv")
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no training log (is {run_dir!r} a run directory of `mrta train`?)")
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: the training log has no rows yet")
    for key in ("episode", "agent", "charts/episode_cost"):
        if key not in rows[0]:
            raise ValueError(f"{path}: column {key!r} missing (found {sorted(rows[0])})")
    return {"episode": np.array([int(r["episode"]) for r in rows]),
            "cost": np.array([float(r["charts/episode_cost"]) for r in rows]),
            "agent": np.array([r["agent"] for r in rows])}


def _moving_average(x: np.ndarray, k: int) -> np.ndarray:
    """Trailing mean over min(k, t + 1) values: m_t = mean(x[max(0, t - k + 1) .. t])."""
    c = np.cumsum(np.insert(x, 0, 0.0))
    t = np.arange(1, len(x) + 1)
    lo = np.maximum(0, t - k)
    return (c[t] - c[lo]) / (t - lo)


def plot_training(run_dirs: Sequence[str], out_png: str, *, smooth: int = 20, title: Optional[str] = None,
                  baselines: Optional[Dict[str, float]] = None) -> str:
    """Write the learning-curve PNG of ``run_dirs`` (one per seed) to ``out_png``; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not run_dirs:
        raise ValueError("plot_training needs at least one run directory")
    logs = [read_log(d) for d in run_dirs]
    n = min(len(lg["cost"]) for lg in logs)
    costs = np.stack([lg["cost"][:n] for lg in logs]) / 1e3          # (runs, episodes) [x 10^3]
    ep = logs[0]["episode"][:n]
    mean = costs.mean(axis=0)
    fig, ax = plt.subplots(figsize=(8, 4.2), dpi=120)
    agents = logs[0]["agent"][:n]
    start = 0
    seen = set()
    for i in range(1, n + 1):
        if i == n or agents[i] != agents[start]:
            a = str(agents[start])
            ax.axvspan(ep[start] - 0.5, ep[i - 1] + 0.5, color=AGENT_COLOURS.get(a, "#eeeeee"), lw=0,
                       label=f"{a} learns" if a not in seen else None)
            seen.add(a)
            start = i
    if len(logs) > 2:
        sd = costs.std(axis=0)
        ax.fill_between(ep, mean - sd, mean + sd, color="#555555", alpha=0.25, lw=0, label="mean ± 1 sd over seeds")
    elif len(logs) == 2:
        ax.fill_between(ep, costs.min(0), costs.max(0), color="#555555", alpha=0.25, lw=0, label="min..max of 2 seeds")
    ax.plot(ep, mean, color="#555555", lw=0.6, alpha=0.8, label=f"episode cost (mean of {len(logs)} seed(s))")
    ax.plot(ep, _moving_average(mean, smooth), color="black", lw=1.6, label=f"moving average ({smooth} episodes)")
    for k, (name, level) in enumerate(sorted((baselines or {}).items())):
        ax.axhline(level / 1e3, ls="--", lw=1.0, color=f"C{k}", label=f"{name} ({level / 1e3:.2f})")
    ax.set_xlabel("episode")
    ax.set_ylabel("episode cost  (sum TRTO + α sum TTGT, × 10³)")
    ax.set_xlim(ep[0] - 0.5, ep[-1] + 0.5)
    ax.set_title(title or f"MRTAgent training: {', '.join(os.path.basename(os.path.normpath(d)) for d in run_dirs)}",
                 fontsize=9)
    ax.legend(fontsize=7, loc="upper right", ncol=2)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out_png)), exist_ok=True)
    fig.savefig(out_png)
    plt.close(fig)
    return out_png


__all__ = ["plot_training", "read_log"]
