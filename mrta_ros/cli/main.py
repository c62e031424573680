"""The ``mrta`` command line: a thin layer over mrta_ros.core (a stable contract).

    mrta scenario --dist {gaussian,uniform} --tasks N --robots M --seed S -o FILE.json
    mrta evaluate --scenario FILE [FILE|DIR ...] --policy {fifo,bfo,matching,mrtagent}
                  [--checkpoint PATH] [--motion {kinematic,lqr_apf}] [--json]
    mrta run      the main job (see README)

All output goes through :func:`emit`; errors are one clear line on stderr and
exit status 2, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys

from ..core.config import ConfigError, load_generator_config, load_model_config
from ..core.scenario import ScenarioError, default_scenario_path, generate_scenario, load_scenario
from ..reports.output import emit, print_table
from .errors import CLIError
from .run import cmd_run, evaluate_files


def _scenario_files(paths: list) -> list:
    files = []
    for p in paths:
        if os.path.isdir(p):
            found = sorted(os.path.join(p, f) for f in os.listdir(p) if f.endswith(".json"))
            if not found:
                raise CLIError(f"{p}: directory holds no .json scenario files")
            files.extend(found)
        else:
            files.append(p)
    return files


# --- scenario ------------------------------------------------------------------------
def cmd_scenario(args) -> int:
    gen = load_generator_config(args.generator_config)
    tasks = gen.n_tasks if args.tasks is None else args.tasks
    robots = gen.n_robots if args.robots is None else args.robots
    dist = args.dist or gen.dist
    sc = generate_scenario(dist=dist, n_tasks=tasks, n_robots=robots, seed=args.seed, gen=gen)
    if args.output == "-":
        emit(sc.to_json())
    else:
        sc.save(args.output)
        emit(f"wrote {args.output}: {dist}, {tasks} tasks, {robots} robots, seed {args.seed}",
             stream=sys.stderr)
    return 0


# --- evaluate ------------------------------------------------------------------------
def cmd_evaluate(args) -> int:
    files = _scenario_files(args.scenario or [default_scenario_path()])
    inject = None
    if args.inject:
        from ..core.env import parse_faults

        try:
            inject = parse_faults(args.inject)
        except ValueError as exc:
            raise CLIError(f"--inject: {exc}") from None
    rows = evaluate_files(files, policy=args.policy, checkpoint=args.checkpoint,
                          motion=args.motion, model_config=args.model_config, inject=inject)
    if args.json:
        from ..core.evaluate import mean_row

        out = rows[0] if len(rows) == 1 else {**mean_row(rows), "rows": rows}
        out.setdefault("policy", args.policy)
        emit(json.dumps(out, sort_keys=True))
    else:
        print_table(rows, files, policy=args.policy, motion=args.motion)
    return 0


def cmd_compare(args) -> int:
    """Policies side by side on the same files, paired against the first (a markdown table)."""
    from ..core.evaluate import paired_comparison

    files = _scenario_files(args.scenario or [default_scenario_path()])
    labels = []
    jobs = []
    for item in args.policies:
        name, _, ckpt = item.partition("=")
        labels.append(item if ckpt else name)
        jobs.append((name, ckpt or None))
    if args.workers == 1 and args.ray is None:
        costs = {}
        for label, (name, ckpt) in zip(labels, jobs, strict=True):
            rows = evaluate_files(files, policy=name, checkpoint=ckpt, motion="kinematic",
                                  model_config=args.model_config, show_progress=not args.no_progress)
            costs[label] = [r["cost"] for r in rows]
    else:  # every (policy, file) episode is one item of the parallel map (core/parallel.py)
        from ..core.episodes import evaluate_job
        from ..core.parallel import parallel_map
        from ..core.registry import make_policy

        for name, ckpt in jobs:  # a bad policy name or weights file fails here, before any worker
            make_policy(name, checkpoint=ckpt)
        items = [(path, name, ckpt, "kinematic", args.model_config) for name, ckpt in jobs for path in files]
        rows = parallel_map(evaluate_job, items, workers=args.workers, ray=args.ray)
        costs = {label: [r["cost"] for r in rows[k * len(files):(k + 1) * len(files)]]
                 for k, label in enumerate(labels)}
    table = paired_comparison(costs, reference=next(iter(costs)))
    if args.json:
        emit(json.dumps({"files": files, "rows": table, "costs": costs}, sort_keys=True))
        return 0
    ref = table[0]["policy"]
    emit(f"{len(files)} scenario file(s); cost x 10^3 (kinematic); paired difference vs {ref}")
    emit()
    emit(f"| policy | cost | vs {ref} | sd | t | lower |")
    emit("|---|---:|---:|---:|---:|---:|")
    for r in table:
        emit(f"| {r['policy']} | {r['mean'] / 1e3:.3f} | {r['diff_pct']:+.2f} % | {r['sd_pct']:.2f} % "
             f"| {r['t']:.1f} | {r['lower']}/{r['n']} |")
    return 0


# --- plot ----------------------------------------------------------------------------
def cmd_plot(args) -> int:
    if args.what and args.what[0] == "training":
        if len(args.what) < 2:
            raise CLIError("plot training needs at least one run directory")
        from ..core.rl.plots import plot_training

        plot_training(args.what[1:], args.output)
    elif args.what:
        raise CLIError(f"unknown plot {args.what[0]!r} (use 'training' or --scenario)")
    else:
        from ..reports.plots import plot_episode

        path = args.scenario or default_scenario_path()
        plot_episode(load_scenario(path), policy=args.policy, checkpoint=args.checkpoint,
                     motion=args.motion, out_png=args.output, window=args.window)
    emit(f"wrote {args.output}", stream=sys.stderr)
    return 0


# --- tables --------------------------------------------------------------------------
def cmd_tables(args) -> int:
    """docs/results.md: every episode cached per (policy, checkpoint content, scenario)."""
    from ..reports.tables import Spec, make_tables

    overrides = {}
    for item in args.checkpoint or []:
        key, _, path = item.partition("=")
        name, _, dist = key.partition(":")
        if not path or name not in ("mrtagent", "mrtagent-ppo") or dist not in ("gaussian", "uniform",
                                                                                "gaussian-30"):
            raise CLIError(f"--checkpoint {item!r}: expected NAME:DIST=FILE with NAME mrtagent or "
                           "mrtagent-ppo and DIST gaussian, uniform or gaussian-30")
        overrides[(name, dist)] = path
    spec = Spec()
    if args.quick and args.update:
        raise CLIError("--update with --quick would put smoke-run figures into the docs")
    if args.quick:
        spec = Spec(seeds=spec.seeds[:2], decision_seeds=spec.decision_seeds[:2], tasks=60, tasks_long=120,
                    robots_big=12, plan_budgets_ms=(10, 1), extra_plan_ms=1, sample_seeds=(0,),
                    paper=False)
    command = ("mrta tables -o " + args.output + (" --quick" if args.quick else "")
               + "".join(f" --update {p}" for p in args.update or []))
    text = make_tables(cfg=load_model_config(args.model_config), spec=spec, workers=args.workers,
                       cache_dir=None if args.no_cache else args.cache_dir, fresh=args.fresh,
                       checkpoints=overrides, command=command,
                       stream=None if args.no_progress else sys.stderr,
                       update_docs=args.update or [], results_path=args.output)
    with open(args.output, "w", encoding="utf-8") as f:
        f.write(text)
    emit(f"wrote {args.output}", stream=sys.stderr)
    return 0


def _workers_arg(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return n


def add_parallel_flags(parser) -> None:
    """``--workers N`` and ``--ray ADDRESS`` (core/parallel.py), for every command that fans out."""
    parser.add_argument("--workers", type=_workers_arg, default=1, metavar="N",
                        help="local worker processes (results identical to 1) [1]")
    parser.add_argument("--ray", default=None, metavar="ADDRESS",
                        help="run the episodes on a Ray cluster: auto, HOST:PORT, ray://HOST:PORT, or "
                             "local (a private local Ray with --workers CPUs); needs `make setup-ray`")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mrta", description="MRTAgent dispatch: scenarios, "
                                "evaluation, training, the ROS 2 graph.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("scenario", help="generate a scenario file")
    s.add_argument("--dist", choices=["gaussian", "uniform"], default=None)
    s.add_argument("--tasks", type=int, default=None, help="number of tasks [505]")
    s.add_argument("--robots", type=int, default=None, help="number of robots [10]")
    s.add_argument("--seed", type=int, required=True)
    s.add_argument("-o", "--output", required=True, help="output file, or - for stdout")
    s.add_argument("--generator-config", default=None, help="YAML (default: config/scenario.yaml)")
    s.set_defaults(func=cmd_scenario)

    e = sub.add_parser("evaluate", help="run a policy on scenario files")
    e.add_argument("--scenario", nargs="+", default=None,
                   help="scenario files or directories (default: the embedded scenario)")
    e.add_argument("--policy", default="bfo",
                   choices=["fifo", "bfo", "matching", "mrtagent", "mrtagent-paper", "mrtagent-ppo", "rollout",
                            "rollout-uniform", "pairscore", "plan", "clairvoyant"],
                   help="rollout / rollout-uniform: offline rollout planning over resampled futures "
                        "(kinematic model only; ~20-40 ms a decision); pairscore: the pair-score "
                        "rule of mrta cem (--checkpoint DIR/cem.json); plan: online planning over "
                        "the known buffer (docs/planning.md; options as --checkpoint "
                        "KEY=VALUE,..., e.g. budget_ms=10,depth=1)")
    e.add_argument("--checkpoint", default=None,
                   help="mrtagent: a checkpoint (default: the shipped one); pairscore: a cem.json; "
                        "plan: its options KEY=VALUE,...")
    e.add_argument("--motion", choices=["kinematic", "lqr_apf"], default="kinematic")
    e.add_argument("--model-config", default=None, help="YAML (default: config/model.yaml)")
    e.add_argument("--inject", default=None, metavar="FAULTS",
                   help="faults in sim seconds, e.g. fail:r3@400,recover:r3@700,add:r10@500,"
                        "remove:r4@800,cancel:t7@300 (add:ID@T/X/Y places the new robot)")
    e.add_argument("--json", action="store_true", help="stdout: exactly one JSON object")
    e.set_defaults(func=cmd_evaluate)

    c = sub.add_parser("compare", help="policies side by side, paired against the first",
                       description="mrta compare --scenario DIR -p bfo -p matching -p mrtagent "
                                   "-p mrtagent=RUN/model.pt -p pairscore=RUN/cem.json")
    c.add_argument("-p", "--policy", dest="policies", action="append", required=True,
                   metavar="POLICY[=CHECKPOINT]",
                   help="repeatable; a policy name as in evaluate, NAME=PATH with its checkpoint / weights "
                        "file; the first is the reference")
    c.add_argument("--scenario", nargs="+", default=None, help="scenario files or directories")
    c.add_argument("--model-config", default=None)
    c.add_argument("--json", action="store_true", help="stdout: one JSON object")
    c.add_argument("--no-progress", action="store_true")
    add_parallel_flags(c)
    c.set_defaults(func=cmd_compare)

    r = sub.add_parser("run", help="the main job: dispatch the embedded default scenario")
    r.add_argument("--offline", action="store_true", help="offline evaluation, no ROS graph")
    r.add_argument("rest", nargs=argparse.REMAINDER, help="extra dispatcher flags")
    r.set_defaults(func=cmd_run)

    pl = sub.add_parser("plot", help="plots: trajectories of an episode, or training curves",
                        description="mrta plot --scenario FILE --policy P -o PNG  |  "
                                    "mrta plot training RUN_DIR [RUN_DIR ...] -o PNG")
    pl.add_argument("what", nargs="*", help="'training' followed by run directories")
    pl.add_argument("--scenario", default=None)
    pl.add_argument("--policy", default="bfo")
    pl.add_argument("--checkpoint", default=None)
    pl.add_argument("--motion", choices=["kinematic", "lqr_apf"], default="lqr_apf")
    pl.add_argument("--window", type=float, nargs=2, default=None, metavar=("T0", "T1"),
                    help="time window [s] of the trajectories to draw")
    pl.add_argument("-o", "--output", required=True)
    pl.set_defaults(func=cmd_plot)

    tb = sub.add_parser("tables", help="re-run the paper's experiments into a markdown file",
                        description="mrta tables -o docs/results.md --workers 2: every table paired "
                                    "with BFO over held-out scenarios; results cached per (policy, "
                                    "checkpoint content, scenario), so a rerun computes only what "
                                    "changed (e.g. a new default checkpoint in core/rl/agent.py TRAINED)")
    tb.add_argument("-o", "--output", required=True, help="markdown file (e.g. docs/results.md)")
    tb.add_argument("--quick", action="store_true",
                    help="a small smoke run (2 seeds, small scenarios, no paper columns)")
    tb.add_argument("--model-config", default=None)
    tb.add_argument("--cache-dir", default=os.path.join("runs", "tables_cache"),
                    help="where each episode's result is kept [runs/tables_cache]")
    tb.add_argument("--no-cache", action="store_true", help="keep results in memory only")
    tb.add_argument("--fresh", action="store_true", help="recompute every episode (overwrites the cache)")
    tb.add_argument("--checkpoint", action="append", metavar="NAME:DIST=FILE",
                    help="repeatable: the checkpoint of a learned row instead of core/rl/agent.py "
                         "TRAINED, e.g. mrtagent:gaussian=runs/x/model.pt")
    tb.add_argument("--update", action="append", metavar="FILE",
                    help="repeatable: rewrite the generated summary block of FILE (README.md, "
                         "docs/training.md) with the headline figures")
    tb.add_argument("--no-progress", action="store_true")
    tb.add_argument("--workers", type=_workers_arg, default=1, metavar="N",
                    help="local worker processes (results identical to 1) [1]")
    tb.set_defaults(func=cmd_tables)

    if importlib.util.find_spec("mrta_ros.cli.rl") is not None:
        from . import rl

        rl.register(sub)
    return p


def _checkpoint_error():
    """CheckpointError without importing torch unless the package is there."""
    try:
        from ..core.rl.checkpoint import CheckpointError
    except ImportError:  # pragma: no cover - torch missing
        return CLIError
    return CheckpointError


def main(argv=None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args, unknown = parser.parse_known_args(argv)
    if args.command == "run":
        # everything after 'run' but --offline goes to the dispatcher (argparse's REMAINDER
        # would refuse a leading option such as `mrta run --policy bfo`); a leading '--' is dropped
        rest = [a for a in argv[argv.index("run") + 1:] if a != "--offline"]
        args.rest = rest[1:] if rest[:1] == ["--"] else rest
        if args.offline and args.rest:
            parser.error(f"mrta run --offline takes no dispatcher flags (got {' '.join(args.rest)})")
    elif unknown:
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    try:
        return args.func(args) or 0
    except (CLIError, ScenarioError, ConfigError, ValueError, _checkpoint_error()) as exc:
        emit(f"mrta {args.command}: error: {exc}", stream=sys.stderr)
        return 2
    except KeyboardInterrupt:
        emit("interrupted", stream=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
