"""The decision interface every policy implements, and the classical baselines.

A policy is asked twice per committed pair, as in the paper's planner /
executor split::

    slot = policy.choose_task(obs)          # an LA slot with obs.task_mask set
    robot = policy.choose_robot(obs, slot)  # a robot with obs.elig[slot] set

FIFO and BFO follow SPEC.md exactly (tie rules included), so any two correct
implementations give the same cost on the same scenario. ``matching`` is a
stronger classical peer: a minimum-cost assignment between LA tasks and
eligible robots on the paper's per-task cost, committing its cheapest pair.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np
from scipy.optimize import linear_sum_assignment

from .env import Observation


class Policy(Protocol):
    name: str

    def choose_task(self, obs: Observation) -> int: ...

    def choose_robot(self, obs: Observation, slot: int) -> int: ...


def earliest_pickup_robot(obs: Observation, slot: int) -> int:
    """The eligible robot that would pick the slot's task up earliest; ties to the lower index."""
    times = np.where(obs.elig[slot], obs.pickup_at[slot], np.inf)
    return int(np.argmin(times))


class FIFOPolicy:
    """The task that entered the LA first; the robot that would pick it up earliest."""

    name = "fifo"

    def choose_task(self, obs: Observation) -> int:
        entry = np.where(obs.task_mask, obs.la_entry, np.inf)
        return int(np.argmin(entry))  # ties: the earlier LA position (buffer order)

    def choose_robot(self, obs: Observation, slot: int) -> int:
        return earliest_pickup_robot(obs, slot)


class BFOPolicy:
    """Brute-force optimal over the LA: the (task, robot) pair with the earliest pick-up.

    Ties go to the earlier LA position, then to the lower robot index (row-major argmin).
    """

    name = "bfo"

    def choose_task(self, obs: Observation) -> int:
        times = np.where(obs.elig & obs.task_mask[:, None], obs.pickup_at, np.inf)
        return int(np.argmin(times) // obs.n_robots)

    def choose_robot(self, obs: Observation, slot: int) -> int:
        return earliest_pickup_robot(obs, slot)


class MatchingPolicy:
    """Minimum-cost LA-task / robot assignment (Hungarian), committing its cheapest pair.

    Cost of a pair = TRTO + alpha * TTGT, the paper's per-task cost. Rows are the
    valid LA slots, columns the robots feasible for one of them; infeasible pairs
    cost more than all feasible ones together and are never committed. Of the
    matched pairs, the one with the earliest pick-up is committed (docs/model.md).
    Ties: earlier LA slot, then lower robot index.
    """

    name = "matching"

    def __init__(self, commit_rule: str = "earliest"):
        """``commit_rule``: "earliest" (shipped) or "cheapest" (the rejected alternative,
        kept so that bench/bench_matching_rule.py can measure it)."""
        if commit_rule not in ("earliest", "cheapest"):
            raise ValueError(f"commit_rule must be 'earliest' or 'cheapest', got {commit_rule!r}")
        self._cache = None
        self.commit_rule = commit_rule

    def _pairs(self, obs: Observation):
        if self._cache is not None and self._cache[0] is obs:
            return self._cache[1]
        rows = np.flatnonzero(obs.task_mask)
        cols = np.flatnonzero(obs.elig[rows].any(axis=0))
        feasible = obs.elig[np.ix_(rows, cols)]
        cost = obs.trto_m[np.ix_(rows, cols)] + obs.alpha * obs.ttgt_s[np.ix_(rows, cols)]
        # Infeasible pairs cost more than every feasible pair together, so a matching uses
        # one only when it must (and those are dropped); a moderate big-M keeps float
        # precision (1e18 would swamp the real costs and make ties order-dependent).
        big = float(np.abs(cost[feasible]).sum()) + 1.0
        cost = np.where(feasible, cost, big)
        r, cl = linear_sum_assignment(cost)
        ok = feasible[r, cl]
        r, cl = r[ok], cl[ok]
        c = cols[cl]
        key = obs.pickup_at[rows[r], c] if self.commit_rule == "earliest" else cost[r, cl]
        best = np.lexsort((c, rows[r], key))[0]
        choice = {int(rows[r[best]]): int(c[best])}
        for ri, ci in zip(r, c, strict=True):
            choice.setdefault(int(rows[ri]), int(ci))
        result = (int(rows[r[best]]), choice)
        self._cache = (obs, result)
        return result

    def choose_task(self, obs: Observation) -> int:
        return self._pairs(obs)[0]

    def choose_robot(self, obs: Observation, slot: int) -> int:
        choice = self._pairs(obs)[1]
        if slot in choice:
            return choice[slot]
        return earliest_pickup_robot(obs, slot)


BASELINES = {"fifo": FIFOPolicy, "bfo": BFOPolicy, "matching": MatchingPolicy}
