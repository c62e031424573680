"""The Nav2 stand-in's walls make contacts (issue 13, open): a reproduction, not a test.

The stand-in (sim_node/nav2_iface.py, ``Nav2StandIn._walls``) keeps robots on the floor by
putting a robot pushed past an edge back on it and zeroing its outward speed, after each
``FleetDynamics.step``: outside the dynamics' braking-distance safety filter. This drives 10
robots of a generated scenario through random goals (docks, points on the top / bottom
walls, anywhere) for 40 episodes of 30 rounds, and prints contacts (discs overlapping), the
minimum separation and the largest excursion past a wall, for the stand-in as shipped
(``walls``), with only the outward speed zeroed (``speed``) and with no walls at all (``none``).

    PYTHONPATH=. python bench/stress_nav2_walls.py [--episodes 40] [--seed 0]

Measured 2026-12-16 (seed 0, 40 episodes): walls 6 contacts, min separation 0.68 m; speed 2,
0.92 m (excursion 0.78 m); none 0, 1.099 m (the safety margin holds) but excursions up to
4.8 m. So walls belong inside the dynamics (a wall term the safety filter sees), which
FleetDynamics does not have; the direct interface has no walls at all.
"""
from __future__ import annotations

import argparse

import numpy as np

from mrta_ros.core.config import ModelConfig
from mrta_ros.core.scenario import generate_scenario
from sim_node.nav2_iface import Nav2StandIn


def _speed_only(sim: Nav2StandIn) -> None:
    z = sim.dyn.state
    p, v = z[:, :2], z[:, 2:4]
    below, above = p < 0.0, p > sim.floor
    sim.max_off_floor_m = max(sim.max_off_floor_m, float(np.max(-p, initial=0.0)),
                              float(np.max(p - sim.floor, initial=0.0)))
    v[below & (v < 0.0)] = 0.0
    v[above & (v > 0.0)] = 0.0


def _no_walls(sim: Nav2StandIn) -> None:
    p = sim.dyn.state[:, :2]
    sim.max_off_floor_m = max(sim.max_off_floor_m, float(np.max(-p, initial=0.0)),
                              float(np.max(p - sim.floor, initial=0.0)))


VARIANTS = {"walls": None, "speed": _speed_only, "none": _no_walls}


def run(variant: str, episodes: int, seed: int) -> tuple:
    rng = np.random.default_rng(seed)
    sc = generate_scenario(dist="gaussian", n_tasks=10, n_robots=10, seed=3)
    cfg = ModelConfig()
    contacts, min_sep, off = 0, np.inf, 0.0
    for _ in range(episodes):
        sim = Nav2StandIn(sc, cfg)
        if VARIANTS[variant] is not None:
            sim._walls = lambda sim=sim: VARIANTS[variant](sim)
        W, H = sim.floor
        for _ in range(30):
            for j in range(len(sim.robot_ids)):
                if rng.random() < 0.5:
                    mode = rng.integers(4)
                    if mode == 0:
                        g = sim.dock_xy[rng.integers(len(sim.dock_xy))]
                    elif mode == 1:
                        g = np.array([rng.uniform(0, W), rng.choice([0.0, H])])
                    else:
                        g = rng.uniform(0, 1, 2) * [W, H]
                    sim.on_goal(sim.robot_ids[j], *g)
            sim.run_for(float(rng.uniform(0.5, 15)))
        contacts += sim.dyn.collisions
        min_sep = min(min_sep, sim.dyn.min_separation_m)
        off = max(off, sim.max_off_floor_m)
    return contacts, min_sep, off


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    print(f"{'variant':>8} {'contacts':>9} {'min sep m':>10} {'max off floor m':>16}")
    for v in VARIANTS:
        c, m, o = run(v, a.episodes, a.seed)
        print(f"{v:>8} {c:>9d} {m:>10.3f} {o:>16.3f}", flush=True)


if __name__ == "__main__":
    main()
