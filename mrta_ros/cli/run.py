"""``mrta run`` (the ROS graph, or the offline baselines) and the evaluation loop it shares
with ``mrta evaluate``."""
from __future__ import annotations

import os
import sys

from ..core.scenario import default_scenario_path, load_scenario
from ..reports.output import emit, print_table

__all__ = ["cmd_run", "evaluate_files", "LATEST_RUN"]


def evaluate_files(files: list, *, policy: str, checkpoint, motion: str, model_config,
                   inject=None, show_progress: bool = True) -> list:
    from ..core.episodes import evaluate_file

    rows = []
    for path in files:
        bar = None
        if show_progress:
            from tqdm import tqdm

            bar = tqdm(total=load_scenario(path).n_tasks, desc=os.path.basename(path)[:24], unit="task",
                       file=sys.stderr, disable=None, leave=False)
        rows.append(evaluate_file(path, policy=policy, checkpoint=checkpoint, motion=motion,
                                  model_config=model_config, inject=inject,
                                  progress=(lambda n, bar=bar: bar.update(n - bar.n)) if bar else None))
        if bar:
            bar.close()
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
