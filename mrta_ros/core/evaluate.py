"""Running a policy over scenarios: one episode, many, and their mean."""
from __future__ import annotations

import time

import numpy as np

from .config import ModelConfig
from .env import DispatchEnv
from .scenario import Scenario

SUMMARY_KEYS = ("cost", "trto", "ttgt", "assigned", "delivered", "makespan", "wait_mean",
                "wait_p95", "delivery_wait_mean", "delivery_wait_p95", "charges", "distance",
                "empty_distance", "utilisation", "decisions", "decide_seconds")


def run_episode(scenario: Scenario, policy, cfg: ModelConfig | None = None, *,
                motion: str = "kinematic", sim_options: dict | None = None,
                env: DispatchEnv | None = None, progress=None) -> dict:
    """Run ``policy`` on ``scenario`` to the end; returns the summary dict.

    ``decide_seconds`` is the wall time spent inside the policy's two calls.
    ``progress``, if given, is called with the number of committed tasks.
    """
    env = env or DispatchEnv(scenario, cfg, motion=motion, sim_options=sim_options)
    obs = env.reset()
    if hasattr(policy, "attach"):  # planning policies (rollout) look into the environment
        policy.attach(env)
    decide_s = 0.0
    while obs is not None:
        t0 = time.perf_counter()
        slot = policy.choose_task(obs)
        robot = policy.choose_robot(obs, slot)
        decide_s += time.perf_counter() - t0
        obs, _, _ = env.step(slot, robot)
        if progress is not None:
            progress(env.decisions)
    summary = env.summary()
    summary["policy"] = getattr(policy, "name", type(policy).__name__)
    summary["decide_seconds"] = decide_s
    summary["assignments"] = env.assignments
    return summary


def warm_up(policy, cfg: ModelConfig | None = None, *, n_tasks: int = 12, n_robots: int = 3) -> float:
    """Run a deep copy of ``policy`` over a tiny generated episode (``n_tasks`` x ``n_robots``,
    kinematic, seed 0) and return the wall seconds it took; ``policy`` itself is not touched
    (its random state, its view of an environment).

    Why: the compiled code a policy calls is compiled, or loaded from numba's on-disk cache, at
    its first call. The plan engine's kernels (the ``plan`` policy, the ``nextt`` features of the
    default ``mrtagent``) take seconds to compile cold (a cold ``make run`` spent 17.1 s in the
    policy, 4.7 s with this warm-up); a planner node that met that cost at its first look-ahead
    made the task buffer repeat the look-ahead (``retry_s``) and then ignore the stale answers.
    The planner and executor nodes call this before they subscribe, so the cost is paid at
    start-up, while the buffer holds its first look-ahead for them."""
    import copy

    from .scenario import generate_scenario

    t0 = time.perf_counter()
    scenario = generate_scenario(dist="uniform", n_tasks=n_tasks, n_robots=n_robots, seed=0)
    run_episode(scenario, copy.deepcopy(policy), cfg)
    return time.perf_counter() - t0


def mean_row(rows: list) -> dict:
    """Mean over rows of every numeric summary field."""
    out: dict = {}
    for key in rows[0]:
        values = [r[key] for r in rows]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            out[key] = float(np.mean(values))
    return out


def paired_comparison(costs: dict, reference: str) -> list:
    """Per policy, its mean cost and the paired difference against ``reference``.

    ``costs`` maps a policy label to its per-scenario costs (the same scenarios, in the same
    order, for every label). Returns one dict per label, in order: ``mean``, ``diff_pct``
    (mean over scenarios of 100 (c - c_ref) / c_ref), ``sd_pct`` (their sample sd; 0 for one
    scenario), ``t`` (paired t statistic, mean / (sd / sqrt n); 0 when sd is 0) and ``lower``
    (scenarios where the policy's cost is below the reference's).
    """
    if reference not in costs:
        raise ValueError(f"reference policy {reference!r} is not among {list(costs)}")
    ref = np.asarray(costs[reference], dtype=float)
    out = []
    for label, c in costs.items():
        c = np.asarray(c, dtype=float)
        if c.shape != ref.shape:
            raise ValueError(f"policy {label!r} has {c.size} costs, the reference {ref.size}")
        d = 100.0 * (c - ref) / ref
        sd = float(d.std(ddof=1)) if d.size > 1 else 0.0
        out.append({"policy": label, "mean": float(c.mean()), "diff_pct": float(d.mean()), "sd_pct": sd,
                    "t": float(d.mean() / (sd / np.sqrt(d.size))) if sd > 0 else 0.0,
                    "lower": int((c < ref).sum()), "n": int(c.size)})
    return out
