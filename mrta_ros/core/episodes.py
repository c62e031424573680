"""One scenario file under a policy named on the command line: the unit of work of ``mrta
evaluate`` and ``mrta compare``, run in this process or in a worker of the parallel map
(core/parallel.py). Apart from core.evaluate because it looks the policy up by name
(core.registry), which core.evaluate, used by rl, must not.
"""
from __future__ import annotations

from .config import load_model_config
from .env import DispatchEnv
from .evaluate import run_episode
from .registry import make_policy
from .scenario import load_scenario

__all__ = ["evaluate_file", "evaluate_job"]


def evaluate_file(path: str, *, policy: str, checkpoint=None, motion: str = "kinematic",
                  model_config=None, inject=None, progress=None) -> dict:
    """One scenario file under a fresh ``policy`` (by name, core.registry.make_policy): its
    summary row without the per-task ``assignments``. The unit of work of ``mrta evaluate`` /
    ``mrta compare``, in this process or in a worker (:func:`evaluate_job`)."""
    sc = load_scenario(path)
    pol = make_policy(policy, checkpoint=checkpoint)
    cfg = load_model_config(model_config)
    env = DispatchEnv(sc, cfg, motion=motion, faults=inject)
    row = run_episode(sc, pol, cfg, env=env, progress=progress)
    row.pop("assignments", None)
    return row


def evaluate_job(job: tuple) -> dict:
    """:func:`evaluate_file` of ``job = (path, policy, checkpoint, motion, model_config)``;
    module level, so a process pool or Ray can run it (core/parallel.py)."""
    path, policy, checkpoint, motion, model_config = job
    return evaluate_file(path, policy=policy, checkpoint=checkpoint, motion=motion,
                         model_config=model_config)
