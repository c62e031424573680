"""bench_policy.py on two code trees and several checkpoints, interleaved, in one run.

For each of ``--rounds`` rounds, for each tree (``--tree LABEL=PATH``: a checkout of the
project; its own bench/bench_policy.py runs with PYTHONPATH=PATH, so it imports that tree's
code), each checkpoint and each clock, one subprocess

    OMP_NUM_THREADS=1 PYTHONPATH=PATH python PATH/bench/bench_policy.py --checkpoint C
        --reps R --robots N --clock CLOCK

and its "numpy" row (the policy's default engine) and the BFO-like baseline of the same
process are kept. Prints, per (tree, checkpoint, clock), the median over rounds of p50 and
p99 [us] and of the ratio to the same process's BFO-like p50, and the range of p99 over
rounds; the load average before and after. Interleaving puts every configuration under the
same machine load. Not a test: nothing is asserted.

    PYTHONPATH=. python bench/bench_policy_ab.py --tree before=/tmp/lat_before --tree after=. \\
        --checkpoint mrtagent-nextt-gaussian-10 --checkpoint mrtagent-ppo-gaussian-10 --rounds 3
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys

import numpy as np


def run_one(tree: str, ckpt: str, reps: int, robots: int, clock: str) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=os.path.abspath(tree))
    cmd = [sys.executable, os.path.join(tree, "bench", "bench_policy.py"), "--checkpoint", ckpt, "--reps", str(reps),
           "--robots", str(robots), "--clock", clock]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
    for line in out.splitlines():
        f = line.split()
        if len(f) >= 8 and f[1] == "numpy" and f[0] == str(robots):
            return {"p50": float(f[2]), "p99": float(f[3]), "bfo_p50": float(f[4]), "bfo_p99": float(f[5])}
    raise RuntimeError(f"no numpy row in the output of {' '.join(cmd)}:\n{out}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", action="append", required=True, help="LABEL=PATH of a checkout")
    ap.add_argument("--checkpoint", action="append", required=True)
    ap.add_argument("--clock", action="append", choices=["cpu", "wall"], default=None)
    ap.add_argument("--reps", type=int, default=300)
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    trees = [t.split("=", 1) for t in args.tree]
    clocks = args.clock or ["cpu", "wall"]
    res: dict = {}
    load0 = os.getloadavg()
    for r in range(args.rounds):
        for label, path in trees:
            for ckpt in args.checkpoint:
                for clock in clocks:
                    res.setdefault((label, ckpt, clock), []).append(run_one(path, ckpt, args.reps, args.robots, clock))
        sys.stderr.write(f"round {r + 1}/{args.rounds} done\n")
    load1 = os.getloadavg()
    lines = [f"N {args.robots}, reps {args.reps}, rounds {args.rounds}, numpy engine; load average "
             f"{load0[0]:.2f} before, {load1[0]:.2f} after; medians over rounds [us]",
             f"{'tree':>8} {'checkpoint':>28} {'clock':>5} {'p50':>8} {'p99':>8} {'p99 range':>17} "
             f"{'bfo p50':>8} {'p50/bfo':>8}"]
    for (label, ckpt, clock), rows in res.items():
        p50 = np.median([x["p50"] for x in rows])
        p99s = [x["p99"] for x in rows]
        b50 = np.median([x["bfo_p50"] for x in rows])
        ratio = np.median([x["p50"] / x["bfo_p50"] for x in rows])
        lines.append(f"{label:>8} {ckpt:>28} {clock:>5} {p50:>8.1f} {np.median(p99s):>8.1f} "
                     f"{min(p99s):>8.1f}-{max(p99s):<8.1f} {b50:>8.1f} {ratio:>8.1f}")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
