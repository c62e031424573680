"""Speed-up of the parallel map (mrta_ros/core/parallel.py) over one worker, in the same run.

The work is what `mrta compare` and `mrta cem` fan out: kinematic episodes of 505-task
scenarios (``--files`` gaussian scenarios, 10 robots, seeds 0..; policies bfo, matching, fifo:
one item per (policy, file), ``evaluate_job``), and one CEM generation (``--popsize`` draws x
``--scenarios`` scenarios, ``episode_cost``). Each is timed with ``workers=1`` (the plain loop,
the baseline) and with every ``--workers`` N in the same run, in alternating order over
``--repeats`` rounds; the speed-up is the baseline's median wall time over N's. The first
call of a pool size (start-up of N processes and their imports) is timed separately as
"pool start", since a kept pool pays it once. With ``--ray`` a local Ray with max(--workers)
CPUs is started (its start-up is printed, not counted) and timed the same way.

Every timed answer is checked equal to the baseline's (the map's contract). On a 2-core
machine shared with other jobs the ceiling is 2x; the load average is printed beside the figures.

    nice -n 5 .venv/bin/python bench/bench_parallel.py [--workers 2] [--files 6] [--repeats 3] [--ray]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from mrta_ros.core import parallel  # noqa: E402
from mrta_ros.core.episodes import evaluate_job  # noqa: E402
from mrta_ros.core.parallel import parallel_map  # noqa: E402
from mrta_ros.core.rl.pairscore import PairScorePolicy, episode_cost  # noqa: E402,F401
from mrta_ros.core.scenario import generate_scenario  # noqa: E402


def timed(fn, items, **kw):
    t0 = time.perf_counter()
    out = parallel_map(fn, items, **kw)
    return time.perf_counter() - t0, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", type=int, nargs="+", default=[2])
    ap.add_argument("--files", type=int, default=6)
    ap.add_argument("--scenarios", type=int, default=4, help="CEM scenarios per draw")
    ap.add_argument("--popsize", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ray", action="store_true", help="also time a local Ray with max(--workers) CPUs")
    a = ap.parse_args(argv)

    import numpy as np

    tmp = tempfile.mkdtemp(prefix="bench_parallel_")
    files = []
    for k in range(a.files):
        path = os.path.join(tmp, f"g{k}.json")
        generate_scenario(dist="gaussian", n_tasks=505, n_robots=10, seed=k).save(path)
        files.append(path)
    compare_items = [(f, p, None, "kinematic", None) for p in ("bfo", "matching", "fifo") for f in files]
    rng = np.random.default_rng(0)
    scen = [generate_scenario(dist="gaussian", n_tasks=505, n_robots=10, seed=100 + k) for k in range(a.scenarios)]
    cem_items = [(w, sc, None) for w in list(0.5 * rng.standard_normal((a.popsize, 6))) for sc in scen]
    work = {"compare": (evaluate_job, compare_items, lambda out: [r["cost"] for r in out]),
            "cem generation": (episode_cost, cem_items, lambda out: out)}

    modes = [("1 worker", {})] + [(f"{n} workers", {"workers": n}) for n in a.workers]
    print(f"load average before: {os.getloadavg()[0]:.2f}; {os.cpu_count()} cores")
    for n in a.workers:  # pool start-up, paid once per pool size
        t0 = time.perf_counter()
        parallel_map(abs, list(range(4 * n)), workers=n)
        print(f"pool start, {n} workers: {time.perf_counter() - t0:.2f} s")
    if a.ray:
        import ray

        t0 = time.perf_counter()
        ray.init(num_cpus=max(a.workers), include_dashboard=False, log_to_driver=False)
        print(f"ray start, {max(a.workers)} CPUs: {time.perf_counter() - t0:.2f} s")
        parallel_map(abs, [1, 2], ray="auto")  # Ray's workers start on first use
        modes.append((f"ray ({max(a.workers)} CPUs)", {"ray": "auto"}))

    print(f"{'work':<16} {'items':>5} {'mode':<16} {'median s':>9} {'speed-up':>9}")
    for name, (fn, items, key) in work.items():
        times = {m: [] for m, _ in modes}
        answers = {}
        for r in range(a.repeats):
            order = modes if r % 2 == 0 else modes[::-1]
            for m, kw in order:
                dt, out = timed(fn, items, **kw)
                times[m].append(dt)
                answers.setdefault(m, key(out))
        base = statistics.median(times["1 worker"])
        for m, _ in modes:
            if answers[m] != answers["1 worker"]:
                raise SystemExit(f"{name}: {m} answered differently from 1 worker")
            med = statistics.median(times[m])
            print(f"{name:<16} {len(items):5d} {m:<16} {med:9.2f} {base / med:8.2f}x")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    parallel.shutdown()
    if a.ray:
        ray.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
