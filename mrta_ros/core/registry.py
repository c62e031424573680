"""The one policy registry: a policy by name (``make_policy``), for the CLI, the nodes and the reports.

It sits above ``policies.py`` (the baselines) and ``rl/`` (the rollout teacher, the pair-score
rule, the learned policy), so neither of those imports the other through it: rl uses
``policies`` (BFO as a base policy), never the registry.
"""
from __future__ import annotations

from .policies import BASELINES

__all__ = ["BASELINES", "ROLLOUT", "POLICY_NAMES", "make_policy"]

# Rollout planning (mrta_ros/core/rl/teacher.py; docs/training.md "rollout teacher"): each decision
# tries the 4 best pairs by pick-up time, lets BFO make the next 10 decisions on a copy of the
# environment with the future arrivals *resampled* from the named distribution (it never sees the
# scenario's own future), and commits the cheapest. Needs the environment (run_episode attaches
# it), so it is an offline policy, kinematic model only; ~20-40 ms a decision.
ROLLOUT = {"rollout": dict(base="bfo", k=4, horizon=10, future="resample", dist="gaussian"),
           "rollout-uniform": dict(base="bfo", k=4, horizon=10, future="resample", dist="uniform")}


def make_policy(name: str, *, checkpoint: str | None = None, fallback: str = "bfo"):
    """A policy by name: fifo | bfo | matching | mrtagent | mrtagent-paper | mrtagent-ppo (learned, from a
    checkpoint) |
    rollout | rollout-uniform (offline rollout planning; see ROLLOUT) |
    pairscore (the pair-score rule; ``checkpoint`` = the cem.json of ``mrta cem``) |
    plan (online planning over the known buffer, core/plan/planner.py; ``checkpoint``, if
    given, holds its options KEY=VALUE,... e.g. ``budget_ms=10,depth=1``) |
    clairvoyant (offline only: plan given the scenario's true future, core/plan/clairvoyant.py;
    options as plan's; the headroom line of docs/results.md, refused by the node graph)."""
    if name in BASELINES:
        return BASELINES[name]()
    if name == "plan":
        from .plan.planner import make_plan_policy  # numpy + numba

        return make_plan_policy(checkpoint or "")
    if name == "clairvoyant":
        from .plan.clairvoyant import make_clairvoyant_policy  # numpy + numba

        return make_clairvoyant_policy(checkpoint or "")
    if name in ROLLOUT:
        from .rl.teacher import RolloutTeacher, TeacherConfig  # numpy only, lives beside the trainer

        return RolloutTeacher(TeacherConfig(**ROLLOUT[name]))
    if name == "pairscore":
        from .rl.pairscore import load_pairscore  # numpy only

        if not checkpoint:
            raise ValueError("policy pairscore needs its weights: --checkpoint DIR/cem.json (from mrta cem)")
        return load_pairscore(checkpoint)
    if name in ("mrtagent", "mrtagent-paper", "mrtagent-ppo"):
        from .rl.agent import load_policy  # torch only when asked for

        return load_policy(name, checkpoint=checkpoint)
    raise ValueError(f"unknown policy {name!r} (choose from fifo, bfo, matching, mrtagent, "
                     "mrtagent-paper, mrtagent-ppo, rollout, rollout-uniform, pairscore, plan, clairvoyant)")


#: Every name ``make_policy`` accepts.
POLICY_NAMES = (tuple(BASELINES) + ("mrtagent", "mrtagent-paper", "mrtagent-ppo") + tuple(ROLLOUT)
                + ("pairscore", "plan", "clairvoyant"))
