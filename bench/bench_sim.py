"""Real-time factor of the LQR + APF fleet dynamics (sim_node/dynamics.py).

Robots drive to uniform random goals on a square floor scaled with the fleet so the
density stays that of 10 robots on 64 x 64 m (side = 64 sqrt(N / 10) m); a robot that
reaches its goal gets a new one. Reports simulated seconds per wall second (real-time
factor, RTF), the share of step time spent in neighbour search (pair finding), and the
safety figures. Baseline, measured in the same run: the same step loop with no
interactions (robots far apart, one per 1000 m cell), so the ratio shows what the
neighbour terms cost.

Back ends (--backend numpy numba, default both, in the same run): the vectorised numpy
reference and the compiled numba kernel (sim_node/_kernels.py); the "x numpy" column is
the kernel's RTF over the numpy RTF at the same size. The kernel is compiled (or loaded
from its cache) by a short warm-up before timing. With the numba back end the neighbour
search runs inside the kernel for N <= neighbour_search_above (64), so "search" is only
measured above that (cKDTree).

    OMP_NUM_THREADS=1 python bench/bench_sim.py [--sim-s 60] [--sizes 10 30 100 1000]
                                                [--backend numpy numba] [--episode 505]

--episode T additionally runs one whole T-task dispatch episode (uniform scenario, seed 21,
10 robots, BFO policy, motion "lqr_apf": SimFleet + FleetDynamics + policy, all-in) per
back end, each in a subprocess (MRTA_NO_NUMBA=1 for numpy), after a 5-task warm-up.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from sim_node.dynamics import DynamicsParams, FleetDynamics  # noqa: E402


def _spread_start(rng, n, side_m, min_gap_m=2.0):
    """Uniform start positions at least min_gap_m apart (rejection, vectorised in rounds)."""
    pts = np.zeros((0, 2))
    while pts.shape[0] < n:
        cand = rng.uniform(1.0, side_m - 1.0, size=(2 * n, 2))
        for c in cand:
            if pts.shape[0] == n:
                break
            if pts.shape[0] == 0 or np.min(np.sum((pts - c) ** 2, axis=1)) >= min_gap_m**2:
                pts = np.vstack([pts, c])
    return pts


def run(n, sim_s, seed, *, sparse=False, backend="numpy"):
    rng = np.random.default_rng(seed)
    side = 64.0 * np.sqrt(n / 10.0) if not sparse else 1000.0 * np.sqrt(n)
    p0 = _spread_start(rng, n, side) if not sparse else rng.uniform(0, side, size=(n, 2))
    fleet = FleetDynamics(p0, params=DynamicsParams(), backend=backend)
    fleet.set_goals(np.arange(n), rng.uniform(1.0, side - 1.0, size=(n, 2))
                    if not sparse else p0 + rng.uniform(-20, 20, size=(n, 2)))
    search_s = [0.0]
    orig = fleet._neighbour_pairs

    def timed():
        t0 = time.perf_counter()
        out = orig()
        search_s[0] += time.perf_counter() - t0
        return out

    fleet._neighbour_pairs = timed
    steps = int(round(sim_s / fleet.params.dt_s))
    delivered = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        fleet.step()
        done = ~fleet.en_route
        if done.any():
            k = np.flatnonzero(done)
            delivered += k.size
            new = (rng.uniform(1.0, side - 1.0, size=(k.size, 2)) if not sparse
                   else fleet.state[k, :2] + rng.uniform(-20, 20, size=(k.size, 2)))
            fleet.set_goals(k, new)
    wall = time.perf_counter() - t0
    return dict(n=n, rtf=sim_s / wall, us_per_step=1e6 * wall / steps,
                search_share=search_s[0] / wall, delivered=delivered,
                collisions=fleet.collisions, min_sep=fleet.min_separation_m,
                max_speed=fleet.max_speed_mps, max_accel=fleet.max_accel_mps2)


_EPISODE = """
import sys, time
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.policies import BFOPolicy
from mrta_ros.core.scenario import generate_scenario
import sim_node.dynamics as D
acc = [0.0, 0]
orig = D.FleetDynamics.step
def timed(self):
    t0 = time.perf_counter(); orig(self); acc[0] += time.perf_counter() - t0; acc[1] += 1
D.FleetDynamics.step = timed
run_episode(generate_scenario(dist="uniform", n_tasks=5, n_robots=10, seed=1), BFOPolicy(),
            motion="lqr_apf")
acc[0], acc[1] = 0.0, 0
sc = generate_scenario(dist="uniform", n_tasks=int(sys.argv[1]), n_robots=10, seed=21)
t0 = time.perf_counter()
r = run_episode(sc, BFOPolicy(), motion="lqr_apf")
wall = time.perf_counter() - t0
print(wall, acc[1], acc[0], r["delivered"], r["collisions"])
"""


def run_episode_subprocess(n_tasks, backend):
    """(wall s, steps, s inside FleetDynamics.step, delivered, collisions) of one episode."""
    import subprocess
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    if backend == "numpy":
        env["MRTA_NO_NUMBA"] = "1"
    else:
        env.pop("MRTA_NO_NUMBA", None)
    out = subprocess.run([sys.executable, "-c", _EPISODE, str(n_tasks)], env=env, check=True,
                         capture_output=True, text=True).stdout.split()
    wall, steps, dyn, delivered, coll = (float(out[0]), int(out[1]), float(out[2]),
                                         int(out[3]), int(out[4]))
    return wall, steps, dyn, delivered, coll


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sim-s", type=float, default=60.0, help="simulated seconds per size")
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 30, 100, 1000])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backend", nargs="+", choices=["numpy", "numba"],
                    default=["numpy", "numba"], help="back ends to measure (same run)")
    ap.add_argument("--episode", type=int, default=0, metavar="T",
                    help="also time one whole T-task episode at 10 robots per back end")
    a = ap.parse_args(argv)
    if "numba" in a.backend:        # compile / load the kernel cache outside the timing
        for kd in (False, True):
            run(2 if not kd else 70, 0.5, a.seed, backend="numba")
    rows = []
    for n in a.sizes:
        ref = None
        for be in a.backend:
            base = run(n, a.sim_s, a.seed, sparse=True, backend=be)
            r = run(n, a.sim_s, a.seed, backend=be)
            r["backend"] = be
            r["vs_free"] = r["rtf"] / base["rtf"]
            r["rtf_free"] = base["rtf"]
            ref = r["rtf"] if ref is None else ref
            r["vs_first"] = r["rtf"] / ref
            rows.append(r)
    hdr = (f"{'N':>5} {'backend':>7} {'RTF':>9} {'x ' + a.backend[0]:>8} {'RTF free':>9} "
           f"{'ratio':>6} {'us/step':>8} {'search':>7} "
           f"{'goals':>6} {'coll':>5} {'min sep m':>9} {'v max':>6} {'a max':>6}")
    print(f"sim {a.sim_s:.0f} s per size, dt 0.05 s, OMP_NUM_THREADS="
          f"{os.environ.get('OMP_NUM_THREADS')}, density 10 robots / 64x64 m")
    print(hdr)
    for r in rows:
        print(f"{r['n']:>5} {r['backend']:>7} {r['rtf']:>9.0f} {r['vs_first']:>8.2f} "
              f"{r['rtf_free']:>9.0f} {r['vs_free']:>6.2f} "
              f"{r['us_per_step']:>8.0f} {100 * r['search_share']:>6.1f}% {r['delivered']:>6d} "
              f"{r['collisions']:>5d} {r['min_sep']:>9.3f} {r['max_speed']:>6.3f} "
              f"{r['max_accel']:>6.3f}")
    if a.episode:
        print(f"\nwhole episode: {a.episode} tasks, 10 robots, BFO, lqr_apf (all-in wall time)")
        print(f"{'backend':>7} {'wall s':>7} {'steps':>6} {'sim s':>7} {'RTF':>6} "
              f"{'x ' + a.backend[0]:>8} {'dyn us/step':>11} {'rest us/step':>12} "
              f"{'delivered':>9} {'coll':>5}")
        ref = None
        for be in a.backend:
            wall, steps, dyn, dlv, coll = run_episode_subprocess(a.episode, be)
            sim = steps * DynamicsParams().dt_s
            ref = sim / wall if ref is None else ref
            print(f"{be:>7} {wall:>7.2f} {steps:>6d} {sim:>7.0f} {sim / wall:>6.0f} "
                  f"{sim / wall / ref:>8.2f} {1e6 * dyn / steps:>11.1f} "
                  f"{1e6 * (wall - dyn) / steps:>12.1f} {dlv:>9d} {coll:>5d}")


if __name__ == "__main__":
    main()
