"""The Nav2 stand-in's walls under stress (issue 13): contacts, separation and excursions.

Drives 10 robots of a generated scenario through random goals (docks, points on the top /
bottom walls, anywhere) for 40 episodes of 30 rounds, and prints contacts (discs
overlapping), the minimum centre distance and the largest excursion of a centre past a wall,
for four ways of keeping robots on the floor, all on the same goal sequence:

- ``filter``: the stand-in as shipped (sim_node/nav2_iface.py): FleetDynamics with
  ``floor_m``, the walls inside the braking-distance safety filter (sim_node/dynamics.py,
  "Walls");
- ``clip``: the stand-in before the fix: dynamics without walls, then after each step a robot
  past an edge put back on it and its outward speed zeroed (outside the safety filter);
- ``speed``: the same with only the outward speed zeroed;
- ``none``: no walls at all.

    PYTHONPATH=. python bench/stress_nav2_walls.py [--episodes 40] [--seed 0] [--variants filter,clip]

Measured 2026-12-16 before the fix (seed 0, 40 episodes): clip 6 contacts, min separation
0.68 m; speed 2, 0.92 m (excursion 0.78 m); none 0, 1.099 m but excursions up to 4.8 m.
After the fix: see docs/real_robots.md (the figures of the same command).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from mrta_ros.core.config import ModelConfig
from mrta_ros.core.scenario import generate_scenario
from sim_node.dynamics import FleetDynamics
from sim_node.nav2_iface import Nav2StandIn


def _excursion_m(sim) -> float:
    p = sim.dyn.state[:, :2]
    return max(float(np.max(-p, initial=0.0)), float(np.max(p - sim.floor, initial=0.0)))


def _clip(sim) -> None:
    """The shipped stand-in's walls before the fix (Nav2StandIn._walls, session 7)."""
    _speed_only(sim)
    np.clip(sim.dyn.state[:, :2], 0.0, sim.floor, out=sim.dyn.state[:, :2])


def _speed_only(sim) -> None:
    z = sim.dyn.state
    p, v = z[:, :2], z[:, 2:4]
    below, above = p < 0.0, p > sim.floor
    v[below & (v < 0.0)] = 0.0
    v[above & (v > 0.0)] = 0.0


def _no_walls(sim) -> None:
    pass


class _OldStandIn(Nav2StandIn):
    """The stand-in on dynamics without walls, ``post(sim)`` after every dynamics step."""

    max_off_floor_m = 0.0  # shadows the shipped property: measured here, before ``post``

    def __init__(self, scenario, cfg, post):
        super().__init__(scenario, cfg)
        dyn = FleetDynamics(scenario.robot_xy.astype(float), params=self.params, v_max_mps=self.v_max,
                            a_max_mps2=self.a_max, radius_m=self.radius)

        def step() -> None:
            FleetDynamics.step(dyn)
            self.max_off_floor_m = max(self.max_off_floor_m, _excursion_m(self))
            post(self)

        dyn.step = step
        self.dyn = dyn


VARIANTS = {"filter": None, "clip": _clip, "speed": _speed_only, "none": _no_walls}


def run(variant: str, episodes: int, seed: int) -> tuple:
    rng = np.random.default_rng(seed)
    sc = generate_scenario(dist="gaussian", n_tasks=10, n_robots=10, seed=3)
    cfg = ModelConfig()
    contacts, min_sep, off, stalls = 0, np.inf, 0.0, 0
    for _ in range(episodes):
        post = VARIANTS[variant]
        sim = Nav2StandIn(sc, cfg) if post is None else _OldStandIn(sc, cfg, post)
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
        stalls += sim.dyn.stalls
    return contacts, min_sep, off, stalls


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated subset of " + ",".join(VARIANTS))
    a = ap.parse_args()
    names = [v for v in a.variants.split(",") if v]
    bad = [v for v in names if v not in VARIANTS]
    if bad:
        ap.error(f"unknown variant(s) {bad}; choose from {list(VARIANTS)}")
    print(f"{'variant':>8} {'contacts':>9} {'min sep m':>10} {'max off floor m':>16} {'stalls':>7} {'wall s':>7}")
    for v in names:
        t0 = time.perf_counter()
        c, m, o, s = run(v, a.episodes, a.seed)
        print(f"{v:>8} {c:>9d} {m:>10.3f} {o:>16.3g} {s:>7d} {time.perf_counter() - t0:>7.0f}", flush=True)


if __name__ == "__main__":
    main()
