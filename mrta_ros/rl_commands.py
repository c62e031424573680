"""``mrta`` subcommands for MRTAgent training (thin: the logic is in mrta_ros.core.rl).

    mrta train --config FILE --out RUN_DIR [--seed S] [--episodes N] [--blocks B]
               [--init CHECKPOINT --train executor] [--robots N] [--set KEY=VALUE ...] [--no-progress]
    mrta checkpoints                       the shipped checkpoints, one absolute path a line

``register(subparsers)`` adds them to the ``mrta`` parser; each sets
``func(args) -> int`` (exit status). torch is imported only when a command runs.
"""
from __future__ import annotations

import os
import sys


def _emit(text: str, stream=None) -> None:
    try:  # the CLI's one output function, when available
        from .cli import emit
    except ImportError:  # pragma: no cover - cli is always there in the package
        (stream or sys.stdout).write(text + "\n")
        return
    emit(text, stream=stream)


def cmd_train(args) -> int:
    """Train per --config; overrides from the flags; prints the model.pt path."""
    from .core.config import ConfigError
    from .core.rl.checkpoint import CheckpointError
    from .core.rl.train import load_train_config, train
    import yaml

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
    from .core.rl.agent import shipped_checkpoints

    paths = shipped_checkpoints()
    for p in paths:
        _emit(os.path.abspath(p))
    if not paths:
        _emit("mrta checkpoints: no checkpoint is shipped with this installation", stream=sys.stderr)
        return 1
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
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_train)
    c = subparsers.add_parser("checkpoints", help="list the shipped MRTAgent checkpoints")
    c.set_defaults(func=cmd_checkpoints)


__all__ = ["register", "cmd_train", "cmd_checkpoints"]
