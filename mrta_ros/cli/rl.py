"""``mrta`` subcommands for MRTAgent training (thin: the logic is in mrta_ros.core.rl).

    mrta train --config FILE --out RUN_DIR [--seed S] [--episodes N] [--blocks B] [--workers N]
               [--init CHECKPOINT --train executor] [--robots N] [--set KEY=VALUE ...] [--no-progress]
    mrta checkpoints [--meta]              the shipped checkpoints, one absolute path a line
                                           (--meta: and a provenance line under each)
    mrta cem --dist D --out DIR [--seed S] [--workers N] [--ray ADDRESS]
                                           search the pair-score teacher's weights (pairscore.py)

``register(subparsers)`` adds them to the ``mrta`` parser; each sets
``func(args) -> int`` (exit status). torch is imported only when a command runs.
"""
from __future__ import annotations

import os
import sys

from ..reports.output import emit


def _emit(text: str, stream=None) -> None:
    emit(text, stream=stream)  # the CLI's one output function


def cmd_train(args) -> int:
    """Train per --config; overrides from the flags; prints the model.pt path."""
    import yaml

    from ..core.config import ConfigError
    from ..core.rl.checkpoint import CheckpointError
    from ..core.rl.train import load_train_config, train

    overrides = {}
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            _emit(f"mrta train: --set {item!r} must look like KEY=VALUE (a TrainConfig field)", stream=sys.stderr)
            return 2
        overrides[key.strip()] = yaml.safe_load(value)
    if args.init:
        overrides["init_checkpoint"] = os.path.abspath(args.init) if os.path.exists(args.init) else args.init
    if args.train:
        overrides["train_agents"] = args.train
    if args.robots is not None:
        overrides["n_robots"] = args.robots
    if args.tasks is not None:
        overrides["n_tasks"] = args.tasks
    if args.no_progress:
        overrides["progress"] = False
    if args.workers is not None:
        overrides["workers"] = args.workers
    try:
        cfg = load_train_config(args.config, **overrides)
        if args.blocks is not None:  # 0 = behaviour cloning only
            cfg = _replace(cfg, n_blocks=args.blocks)
        if args.episodes is not None:
            # N episodes: whole blocks of block_episodes, or one short block when N is smaller
            if args.episodes < 1:
                raise ConfigError(f"--episodes {args.episodes} must be >= 1")
            if args.episodes < cfg.block_episodes:
                cfg = _replace(cfg, n_blocks=1, block_episodes=args.episodes)
            else:
                cfg = _replace(cfg, n_blocks=max(1, round(args.episodes / cfg.block_episodes)))
        path = train(cfg, args.out, seed=args.seed)
    except (ConfigError, CheckpointError) as e:
        _emit(f"mrta train: {e}", stream=sys.stderr)
        return 2
    _emit(os.path.abspath(path))
    return 0


def _replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def cmd_checkpoints(args) -> int:
    """Print the shipped checkpoints' absolute paths, one a line."""
    from ..core.rl.agent import shipped_checkpoints

    paths = shipped_checkpoints()
    for p in paths:
        _emit(os.path.abspath(p))
        if getattr(args, "meta", False):
            from ..core.rl.agent import DEFAULT_CHECKPOINTS

            names = [n for n, f in DEFAULT_CHECKPOINTS.items() if f == os.path.basename(p)]
            _emit("    " + checkpoint_summary(p) + (f"; default of: {', '.join(names)}" if names else ""))
    if not paths:
        _emit("mrta checkpoints: no checkpoint is shipped with this installation", stream=sys.stderr)
        return 1
    return 0


def checkpoint_summary(path: str) -> str:
    """One line of a checkpoint's provenance: distribution, layout, episodes, teacher, recipe, wall time."""
    from ..core.rl.checkpoint import CheckpointError, load_checkpoint

    try:
        _p, _e, spec, config, meta = load_checkpoint(path)
    except CheckpointError as e:
        return f"unreadable: {e}"
    train = config.get("train", {}) if isinstance(config, dict) else {}
    teacher = meta.get("teacher", train.get("bc_teacher") or None)
    init = meta.get("init_checkpoint") or train.get("init_checkpoint") or ""
    scratch = meta.get("from_scratch", not teacher and not init)
    parts = [f"dist={meta.get('dist', train.get('dist', '?'))}", f"robots={meta.get('n_robots', '?')}",
             f"layout={spec.layout}", f"episodes={meta.get('episodes', '?')}",
             f"teacher={teacher or 'none'}", f"init={os.path.basename(init) if init else 'none'}",
             f"from_scratch={'yes' if scratch else 'no'}"]
    recipe = meta.get("recipe")
    if isinstance(recipe, dict):
        parts.append("recipe=" + ",".join(f"{k}:{v}" for k, v in recipe.items()))
    if "wall_s" in meta:
        parts.append(f"wall={float(meta['wall_s']) / 60:.1f}min")
    return " ".join(parts)


def cmd_cem(args) -> int:
    """Cross-entropy search of the pair-score weights; writes DIR/cem.json, prints the weights."""
    from ..core.rl.pairscore import CEMConfig, cem_search, load_pairscore, save_result

    try:
        init = ()
        if args.init:
            init = tuple(load_pairscore(args.init).weights.tolist())
        cfg = CEMConfig(dist=args.dist, n_scenarios=args.scenarios, generations=args.generations,
                        popsize=args.popsize, elite=args.elite, seed=args.seed, n_robots=args.robots,
                        init_weights=init, **({"init_std": args.init_std} if args.init_std else {}))
    except ValueError as e:
        _emit(f"mrta cem: {e}", stream=sys.stderr)
        return 2
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.generations, desc=f"cem {cfg.dist}", unit="gen", file=sys.stderr)

    def progress(row):
        if bar is not None:
            bar.set_postfix(best=f"{row['best_cost']:.0f}", vs_bfo=f"{100 * row['best_vs_bfo']:+.2f}%")
            bar.update(1)

    result = cem_search(cfg, progress=progress, workers=args.workers, ray=args.ray)
    if bar is not None:
        bar.close()
    path = save_result(result, args.out)
    _emit(f"weights ({', '.join(result['features'])}): "
          f"[{', '.join(f'{w:.4f}' for w in result['weights'])}]")
    _emit(f"training-scenario cost {result['cost']:.1f} vs BFO {result['bfo_cost']:.1f} "
          f"({100 * result['vs_bfo']:+.2f} %); {os.path.abspath(path)}")
    return 0


def register(subparsers) -> None:
    """Add ``train`` and ``checkpoints`` to the ``mrta`` subparsers."""
    t = subparsers.add_parser("train", help="train MRTAgent (PPO, planner/executor alternating)",
                              description="Train MRTAgent; writes config.json, log.csv, val.csv, model.pt "
                                          "into RUN_DIR and prints the model.pt path.")
    t.add_argument("--config", required=True, help="training YAML (config/train/*.yaml)")
    t.add_argument("--out", required=True, metavar="RUN_DIR", help="run directory (created)")
    t.add_argument("--seed", type=int, default=None, help="run seed (default: the config's)")
    t.add_argument("--episodes", type=int, default=None,
                   help="total PPO episodes (rounded to whole blocks; fewer than a block = one short block)")
    t.add_argument("--blocks", type=int, default=None, help="number of alternation blocks")
    t.add_argument("--init", default=None, metavar="CHECKPOINT", help="start from this checkpoint")
    t.add_argument("--train", choices=["both", "planner", "executor"], default=None,
                   help="which agent learns (one other than 'both' keeps the other frozen; needs --init)")
    t.add_argument("--robots", type=int, default=None, help="fleet size of the training scenarios")
    t.add_argument("--tasks", type=int, default=None, help="tasks per training scenario")
    t.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one TrainConfig field (YAML value), e.g. --set bc_teacher=bfo; repeatable")
    t.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes rolling out training episodes (same result for any N; "
                        "useful with episodes_per_update > 1)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_train)
    c = subparsers.add_parser("checkpoints", help="list the shipped MRTAgent checkpoints")
    c.add_argument("--meta", action="store_true",
                   help="also one line of provenance per file (teacher, init, from scratch, recipe, wall time)")
    c.set_defaults(func=cmd_checkpoints)
    m = subparsers.add_parser("cem", help="search the pair-score teacher's weights (cross-entropy method)",
                              description="Cross-entropy search of the pair-score rule's weights on episode "
                                          "cost (mrta_ros/core/rl/pairscore.py); writes DIR/cem.json.")
    m.add_argument("--dist", choices=["gaussian", "uniform"], required=True)
    m.add_argument("--out", required=True, metavar="DIR")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--robots", type=int, default=10)
    m.add_argument("--scenarios", type=int, default=8, help="training scenarios per evaluation [8]")
    m.add_argument("--generations", type=int, default=15)
    m.add_argument("--popsize", type=int, default=16)
    m.add_argument("--elite", type=int, default=4)
    m.add_argument("--init", default=None, metavar="CEM_JSON", help="start from these weights (default: BFO)")
    m.add_argument("--init-std", type=float, default=None, help="initial spread of every weight [0.5]")
    m.add_argument("--no-progress", action="store_true")
    from .main import add_parallel_flags

    add_parallel_flags(m)
    m.set_defaults(func=cmd_cem)


__all__ = ["register", "cmd_train", "cmd_checkpoints", "cmd_cem", "checkpoint_summary"]
