"""``mrta run`` (the ROS graph, or the offline baselines) and the evaluation loop it shares
with ``mrta evaluate``."""
from __future__ import annotations

import os
import sys

from ..core.config import load_model_config
from ..core.scenario import default_scenario_path, load_scenario
from ..reports.output import emit, print_table

__all__ = ["cmd_run", "evaluate_files", "LATEST_RUN"]


def evaluate_files(files: list, *, policy: str, checkpoint, motion: str, model_config,
                   inject=None, show_progress: bool = True) -> list:
    from ..core.env import DispatchEnv
    from ..core.evaluate import run_episode
    from ..core.registry import make_policy

    cfg = load_model_config(model_config)
    rows = []
    for path in files:
        sc = load_scenario(path)
        pol = make_policy(policy, checkpoint=checkpoint)
        bar = None
        if show_progress:
            from tqdm import tqdm

            bar = tqdm(total=sc.n_tasks, desc=os.path.basename(path)[:24], unit="task",
                       file=sys.stderr, disable=None, leave=False)
        env = DispatchEnv(sc, cfg, motion=motion, faults=inject)
        row = run_episode(sc, pol, cfg, env=env,
                          progress=(lambda n, bar=bar: bar.update(n - bar.n)) if bar else None)
        if bar:
            bar.close()
        row.pop("assignments", None)
        rows.append(row)
    return rows


LATEST_RUN = os.path.join("runs", "latest")


def cmd_run(args) -> int:
    """The main job: the ROS graph in lockstep on the embedded scenario, recorded to runs/latest
    (the previous latest run is replaced); ``--offline``: the baselines, no ROS graph."""
    if not args.offline:
        import shutil

        from ..launch.dispatcher import main as dispatcher_main

        if os.path.isdir(LATEST_RUN):
            shutil.rmtree(LATEST_RUN)
        return dispatcher_main(["--lockstep", "--record", LATEST_RUN] + args.rest)
    path = default_scenario_path()
    emit(f"offline evaluation of the embedded default scenario ({path})")
    for policy in ("fifo", "bfo", "matching"):
        rows = evaluate_files([path], policy=policy, checkpoint=None, motion="kinematic",
                              model_config=None)
        print_table(rows, [path], policy=policy, motion="kinematic")
        emit()
    return 0
