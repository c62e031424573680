"""Decision quality of the ``plan`` policy against BFO, paired, at several budgets.

    python bench/bench_plan.py run --dist gaussian --seeds 10000-10009 --budgets 1,10,100 \\
        --out runs/bench_plan/gaussian.jsonl
    python bench/bench_plan.py run --dist gaussian --seeds 10000-10009 --budgets 10 \
        --motion lqr_apf --options window=0 --out runs/bench_plan/lqr_gaussian.jsonl
    python bench/bench_plan.py report runs/bench_plan/*.jsonl --plot docs/plan_budget.png

``run`` generates each scenario as ``mrta scenario --dist D --tasks T --robots N --seed S``
does, runs BFO and then ``plan`` at each budget (work mode, the deterministic default:
``budget_ms * steps_per_ms`` engine steps per decision; extra PlanConfig options with
``--options KEY=VALUE,...``), and appends one JSON line per (scenario, budget): cost, BFO's
cost on the same file, decisions, wall time per decision. Optional ``--inject`` faults;
``--motion lqr_apf`` runs both on the LQR + APF simulator (plan from the fleet's estimates).

``report`` prints, per (distribution, robots, tasks, faults, options, budget), over the
paired scenarios: mean and median of cost / cost_BFO, the paired t of the per-file
differences 100 (c - c_BFO) / c_BFO, wins (files below BFO), mean wall ms per decision;
``--plot`` draws mean ratio vs budget (one line per group).

``compare FILES --a OPTIONS --b OPTIONS`` pairs two option sets file by file (same
distribution, budget, motion, seed) and prints, per group, the mean of cost_a / cost_b, the
paired t of 100 (c_a - c_b) / c_b and the files where a is cheaper::

    python bench/bench_plan.py compare runs/bench_plan/val_window_*.jsonl --a window=30 --b window=20
"""
import argparse
import json
import os
import sys
import time
from collections import defaultdict

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mrta_ros.core.config import load_generator_config, load_model_config  # noqa: E402
from mrta_ros.core.env import DispatchEnv, parse_faults  # noqa: E402
from mrta_ros.core.evaluate import run_episode  # noqa: E402
from mrta_ros.core.plan.planner import PlanConfig, PlanPolicy  # noqa: E402
from mrta_ros.core.policies import BFOPolicy  # noqa: E402
from mrta_ros.core.scenario import generate_scenario  # noqa: E402


def seed_list(spec: str) -> list:
    out = []
    for part in spec.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def cmd_run(args) -> int:
    gen = load_generator_config(None)
    cfg = load_model_config(None)
    faults = parse_faults(args.inject) if args.inject else None
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    for seed in seed_list(args.seeds):
        sc = generate_scenario(dist=args.dist, n_tasks=args.tasks, n_robots=args.robots, seed=seed,
                               gen=gen)
        def new_env(sc=sc):
            return DispatchEnv(sc, cfg, faults=faults, motion=args.motion)

        bfo = run_episode(sc, BFOPolicy(), cfg, env=new_env())["cost"]
        for budget in (float(b) for b in args.budgets.split(",")):
            opts = f"budget_ms={budget}" + (f",{args.options}" if args.options else "")
            pol = PlanPolicy(PlanConfig.parse(opts))
            t0 = time.perf_counter()
            r = run_episode(sc, pol, cfg, env=new_env())
            wall = time.perf_counter() - t0
            row = {"dist": args.dist, "seed": seed, "tasks": args.tasks, "robots": args.robots,
                   "inject": args.inject or "", "motion": args.motion,
                   "options": args.options or "", "budget_ms": budget,
                   "cost": r["cost"], "bfo": bfo, "ratio": r["cost"] / bfo,
                   "decisions": r["decisions"], "steps": pol.stats["steps"],
                   "changed": pol.stats["changed"],
                   "ms_per_decision": 1e3 * pol.stats["seconds"] / max(1, pol.stats["decisions"]),
                   "episode_s": wall}
            with open(args.out, "a") as fh:
                fh.write(json.dumps(row) + "\n")
            print(f"{args.dist} s{seed} budget {budget:g} ms: ratio {row['ratio']:.4f} "
                  f"({row['ms_per_decision']:.1f} ms/decision)", flush=True)
    return 0


def load_rows(paths) -> list:
    rows = []
    for p in paths:
        with open(p) as fh:
            rows += [json.loads(line) for line in fh if line.strip()]
    return rows


def summarise(rows) -> list:
    groups = defaultdict(dict)
    for r in rows:  # the last row of a (group, seed) wins: a rerun replaces an earlier one
        key = (r["dist"], r["robots"], r["tasks"], r["inject"], r["options"], r["budget_ms"],
               r.get("motion", "kinematic"))
        groups[key][r["seed"]] = r
    out = []
    for key, by_seed in sorted(groups.items()):
        ratio = np.array([r["ratio"] for r in by_seed.values()])
        d = 100.0 * (ratio - 1.0)
        sd = d.std(ddof=1) if len(d) > 1 else 0.0
        out.append({"dist": key[0], "robots": key[1], "tasks": key[2], "inject": key[3],
                    "options": key[4], "budget_ms": key[5], "motion": key[6], "n": len(d),
                    "mean": float(ratio.mean()),
                    "median": float(np.median(ratio)),
                    "t": float(d.mean() / (sd / np.sqrt(len(d)))) if sd > 0 else 0.0,
                    "wins": int((ratio < 1).sum()),
                    "ms": float(np.mean([r["ms_per_decision"] for r in by_seed.values()]))})
    return out


def cmd_report(args) -> int:
    table = summarise(load_rows(args.files))
    print("| distribution | motion | robots x tasks | faults | options | budget [ms] | n | mean ratio | "
          "median | paired t | wins | wall ms / decision |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for t in table:
        print(f"| {t['dist']} | {t['motion']} | {t['robots']} x {t['tasks']} | {t['inject'] or '-'} | "
              f"{t['options'] or '-'} | {t['budget_ms']:g} | {t['n']} | {t['mean']:.3f} | "
              f"{t['median']:.3f} | {t['t']:.1f} | {t['wins']}/{t['n']} | {t['ms']:.1f} |")
    if args.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        lines = defaultdict(list)
        for t in table:
            label = f"{t['dist']} {t['robots']}x{t['tasks']}" + (f" {t['options']}" if t["options"] else "") \
                + (" faults" if t["inject"] else "") + f" (n={t['n']})"
            lines[label].append((t["budget_ms"], t["mean"], t["median"]))
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        for label, pts in lines.items():
            pts.sort()
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=label + " mean")
        ax.axhline(1.0, color="k", lw=0.8, label="BFO")
        ax.axhline(0.92, color="gray", ls=":", lw=0.8, label="target at 100 ms (0.92)")
        ax.axhline(0.94, color="gray", ls="--", lw=0.8, label="target at 10 ms (0.94)")
        ax.set_xscale("log")
        ax.set_xlabel("budget_ms (work mode: budget x steps_per_ms engine steps per decision)")
        ax.set_ylabel("cost / cost of BFO (paired, mean)")
        ax.set_title("plan vs BFO (kinematic, held-out seeds)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"wrote {args.plot}")
    return 0


def cmd_compare(args) -> int:
    rows = load_rows(args.files)
    by = defaultdict(dict)  # the last row of a (group, option set, seed) wins, as in summarise
    for r in rows:
        if r["options"] in (args.a, args.b):
            key = (r["dist"], r["robots"], r["tasks"], r["inject"], r["budget_ms"], r.get("motion", "kinematic"))
            by[key, r["options"]][r["seed"]] = r
    print(f"| distribution | motion | budget [ms] | n | mean cost ({args.a or '-'}) / cost ({args.b or '-'}) "
          f"| paired t | files where {args.a or '-'} is cheaper |")
    print("|---|---|---|---|---|---|---|")
    for key in sorted({k for k, _ in by}):
        a, b = by.get((key, args.a), {}), by.get((key, args.b), {})
        seeds = sorted(set(a) & set(b))
        if not seeds:
            continue
        ratio = np.array([a[s]["cost"] / b[s]["cost"] for s in seeds])
        d = 100.0 * (ratio - 1.0)
        sd = d.std(ddof=1) if len(d) > 1 else 0.0
        t = d.mean() / (sd / np.sqrt(len(d))) if sd > 0 else 0.0
        print(f"| {key[0]} | {key[5]} | {key[4]:g} | {len(seeds)} | {ratio.mean():.4f} | {t:.1f} | "
              f"{int((ratio < 1).sum())}/{len(seeds)} |")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--dist", choices=["gaussian", "uniform"], required=True)
    r.add_argument("--seeds", default="10000-10009")
    r.add_argument("--tasks", type=int, default=505)
    r.add_argument("--robots", type=int, default=10)
    r.add_argument("--budgets", default="1,10,100")
    r.add_argument("--options", default="", help="more PlanConfig options KEY=VALUE,...")
    r.add_argument("--inject", default="", help="faults as in mrta evaluate --inject")
    r.add_argument("--motion", choices=["kinematic", "lqr_apf"], default="kinematic")
    r.add_argument("--out", required=True)
    r.set_defaults(func=cmd_run)
    p = sub.add_parser("report")
    p.add_argument("files", nargs="+")
    p.add_argument("--plot", default=None)
    p.set_defaults(func=cmd_report)
    c = sub.add_parser("compare")
    c.add_argument("files", nargs="+")
    c.add_argument("--a", required=True, help="the options string of the first set (as in run --options)")
    c.add_argument("--b", required=True, help="the options string of the second set")
    c.set_defaults(func=cmd_compare)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
