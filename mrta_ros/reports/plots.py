"""Episode plots: the floor with robot trajectories and docks, and SOC over time.

``mrta plot --scenario FILE --policy P -o PNG`` (see mrta_ros.cli).
"""
from __future__ import annotations

import numpy as np

from ..core.config import load_model_config
from ..core.env import DispatchEnv


def plot_episode(scenario, *, policy: str, checkpoint=None, motion: str = "lqr_apf",
                 out_png: str, window=None, model_config=None, trace_every_s: float = 0.5) -> dict:
    """Run one episode and draw it; returns the episode summary.

    Left: floor, docks, task origins/destinations of the window, and each robot's path
    during the time window (default: the first 120 s in which tasks are served).
    Right: every robot's SOC over the whole episode, with the charging threshold.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..core.evaluate import run_episode
    from ..core.registry import make_policy

    cfg = load_model_config(model_config)
    if motion != "lqr_apf":
        raise ValueError("trajectory plots need the simulator: use --motion lqr_apf")
    env = DispatchEnv(scenario, cfg, motion=motion, sim_options={"trace_every_s": trace_every_s})
    summary = run_episode(scenario, make_policy(policy, checkpoint=checkpoint), cfg, env=env)
    trace = env.fleet.trace
    times = np.array([t for t, *_ in trace])
    pos = np.stack([p for _, p, _, _ in trace]) if trace else np.zeros((0, scenario.n_robots, 2))
    soc = np.stack([s for _, _, s, _ in trace]) if trace else np.zeros((0, scenario.n_robots))
    if window is None:
        t0 = float(scenario.task_arrival.min()) if scenario.n_tasks else 0.0
        window = (t0, t0 + 120.0)
    sel = (times >= window[0]) & (times <= window[1])

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(14, 6.5), gridspec_kw={"width_ratios": [1, 1.2]})
    W, H = scenario.floor
    ax.set_xlim(-1, W + 1)
    ax.set_ylim(-1, H + 1)
    ax.set_aspect("equal")
    ax.add_patch(plt.Rectangle((0, 0), W, H, fill=False, lw=1.5, color="k"))
    colors = plt.cm.tab10(np.linspace(0, 1, 10))
    for j in range(scenario.n_robots):
        c = colors[j % 10]
        if sel.any():
            ax.plot(pos[sel, j, 0], pos[sel, j, 1], "-", color=c, lw=1.0, alpha=0.85)
            ax.plot(*pos[sel, j][-1], "o", color=c, ms=7, mec="k")
    t = env.task_table()
    in_win = (t["exec_start"] >= window[0]) & (t["exec_start"] <= window[1])
    ax.scatter(*scenario.task_origin[in_win].T, marker="^", s=18, c="tab:green", label="origin")
    ax.scatter(*scenario.task_dest[in_win].T, marker="v", s=18, c="tab:red", label="destination")
    ax.scatter(*scenario.dock_xy.T, marker="s", s=80, c="gold", edgecolors="k", label="dock", zorder=5)
    ax.set_title(f"{policy}, {motion}: paths {window[0]:.0f}-{window[1]:.0f} s "
                 f"({int(in_win.sum())} tasks started)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right", fontsize=8)

    for j in range(scenario.n_robots):
        ax2.plot(times, soc[:, j], color=colors[j % 10], lw=1.0, label=scenario.robot_ids[j])
    ax2.axhline(cfg.charge_threshold, color="k", ls="--", lw=1, label="charge threshold")
    ax2.axhline(cfg.reserve_soc, color="r", ls=":", lw=1, label="reserve")
    ax2.axvspan(*window, color="grey", alpha=0.12)
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("state of charge")
    ax2.set_ylim(0, 1.02)
    ax2.set_title(f"SOC: {summary['charges']} charging stops; cost {summary['cost'] / 1e3:.2f}e3, "
                  f"collisions {summary.get('collisions', 0)}, min sep "
                  f"{summary.get('min_separation') or float('nan'):.2f} m")
    ax2.legend(ncol=4, fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return summary
