"""Per-decision rewards that charge only the cost a decision causes from then on.

The episode cost (SPEC.md "Cost") is

    C = sum_i TRTO_i + alpha * sum_i TTGT_i,      TTGT_i = exec_start_i - la_entry_i.

The paper's step reward, -(TRTO + alpha TTGT) of the committed pair, charges the
decision that commits task i with all of TTGT_i, including the wait
``t_k - la_entry_i`` that task i had already accrued before the decision at
time t_k: every alternative decision would have accrued it too (the task was
already waiting), so it is noise on the action's credit, and it is smallest for
the newest task, which biases a planner towards newest-first.

The *increment* reward writes C as a sum over decisions of increments of the
cost accrued so far. At time t, with the committed tasks' (decision-time,
kinematic) estimates and the uncommitted tasks' wait since LA entry up to t::

    A(t) = sum_{i committed} (trto_i + alpha ttgt_i)
           + alpha * sum_{i uncommitted, entered the LA} (t - la_entry_i)

A(t) is 0 before any task has entered the LA and equals C once every task is
committed (each committed task's estimate is its realised figure under the
kinematic model). Decision k is made at epoch time t_k; with A_k = A(t_k) *just
before* decision k is committed, A_0 := 0 and A_K := C (after the last one)::

    r_k = -(A_{k+1} - A_k)
        = -[ trto_k + alpha (exec_start_k - t_k)                 (the committed task, from now on)
             + alpha * sum_{i waiting in the LA} (t_{k+1} - max(t_k, la_entry_i)) ]
                                                                  (the sojourn to the next epoch)

so sum_k r_k = -C exactly up to float rounding (telescoping), and no reward
contains wait accrued before its decision (the first reward also carries A(t_0),
the wait accrued before the first epoch, which no decision influences).
Under the lqr_apf motion model the realised cost differs from the estimates;
the trainer uses the kinematic model.
"""
from __future__ import annotations

import numpy as np

REWARDS = ("step", "increment")


def accrued_cost(env) -> float:
    """A(env.now): committed tasks' estimated TRTO + alpha TTGT plus alpha x the wait so far of the
    uncommitted tasks that have entered the LA (see the module docstring). Cancelled tasks count 0."""
    live = ~np.asarray(env.cancelled, dtype=bool)
    committed = (np.asarray(env.robot_of) >= 0) & live
    alpha = float(env.cfg.alpha)
    cost = float(np.sum(env.est_trto[committed])) + alpha * float(np.sum(env.est_ttgt[committed]))
    waiting = np.isfinite(env.la_entry) & ~committed & live
    if waiting.any():
        cost += alpha * float(np.sum(env.now - env.la_entry[waiting]))
    return cost


class IncrementReward:
    """Tracks A(t) over one episode and returns the increment reward of each decision.

    Usage (``env`` freshly reset)::

        acc = IncrementReward(env)
        obs, _r, info = env.step(slot, robot)
        r = acc.after_step()          # -(A(t_{k+1}) - A_k), A_0 = 0

    ``total`` is the sum of the rewards so far (= -A(now)).
    """

    def __init__(self, env):
        self.env = env
        self.prev = 0.0

    def after_step(self) -> float:
        """The reward of the decision just committed by ``env.step`` (the env is at the next epoch or done)."""
        a = accrued_cost(self.env)
        r = -(a - self.prev)
        self.prev = a
        return r

    @property
    def total(self) -> float:
        return -self.prev


__all__ = ["REWARDS", "accrued_cost", "IncrementReward"]
