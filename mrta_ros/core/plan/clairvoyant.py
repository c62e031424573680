"""The ``clairvoyant`` policy: the ``plan`` planner given the scenario's true future (offline only).

Never deployable: it reads the arrivals that have not happened yet (the scenario file). It
exists to draw the headroom line of docs/results.md: what this planner, with the same
budget, gains from knowing the future (a bound on what better information is worth to this
search, not the optimum of the problem).

At an epoch of a kinematic :class:`~mrta_ros.core.env.DispatchEnv` without faults:

1. the snapshot holds the buffer **and every not-yet-arrived task of the scenario**
   (engine.snapshot(env, future="scenario")), so a rollout to the end of the known work is a
   rollout to the end of the episode, and its score is the exact cost of the rest of the
   episode under that trajectory (the engine equals the environment decision for decision,
   test/test_plan.py);
2. candidates and scores exactly as ``plan`` (planner.py: the root candidates, J1 by BFO
   rollouts, J2 by the nested rollout of the ``nested`` best, same PlanConfig and budget in
   engine steps; only the decisions-left estimate that decides whether level 2 fits counts
   the future tasks too);
3. the decision is the argmin (J2 where level 2 ran, else J1), as ``plan``'s, but scored
   over the whole future: this is the "future-aware plan" trajectory T_F;
4. never worse than ``plan``: at :meth:`attach` T_F1 (steps 1-3 with level 1 only: every
   root candidate scored by a BFO rollout to the episode's end), T_FW (``plan``'s own search,
   levels 1 and 2 within the budget, over its window of ``window`` tasks (default 20) filled
   with the buffer and then the true next arrivals: the same search as ``plan``'s, which sees
   only the buffer, with the window's tail known), with option ``full=true`` also T_F (levels
   1 and 2 over the whole future), and the trajectory T_P of ``plan`` with the same PlanConfig
   are computed on clones of the environment (the future is known, so each complete
   episode's cost is known exactly), and the episode replays the cheapest (ties: T_P)::

       cost(clairvoyant) = min(cost(T_F1), [cost(T_FW),] [cost(T_F),] cost(T_P)) <= cost(plan)

   on the same scenario with the same budget. ``stats["source"]`` says which one ran
   ("future-depth1", "future-window", "future" or "plan"; TRAJECTORIES). With ``window=0``
   (whole-buffer rollouts) T_FW is not run (it would be T_F). Measured in session 6 (plan's
   rollouts then covered the whole buffer) on one 505-task gaussian file (seed
   10000): at 100 ms T_P beat T_F (0.895 vs 0.908 x BFO; T_F costs as much as T_P again, so
   it is off by default); at 10 ms T_F, level 1 only there, beat T_P (0.898 vs 0.903).
   A fortified rollout (follow T_P unless a scored trajectory beats what is left of it) was
   tried first: on three 60-task, 4-robot instances it never left T_P, so it measured nothing.

Refused (ValueError, clear message): a fleet other than the kinematic one, an environment
with faults or cancellations (the engine does not simulate faults after the snapshot, so
the scores would not be exact), and :meth:`set_view` (the planner / executor nodes: the
node graph never has the future). Options as ``plan``'s (``budget_ms=10,...``; ``future``
is not an option here). Cost: one ``plan`` run per episode plus the level-1 search over
rollouts to the episode's end (a few seconds at 505 x 10), then a replay.
"""
from __future__ import annotations

import time
from typing import List, Optional, Tuple

import numpy as np

from ..env import DispatchEnv, Observation
from ..fleet import KinematicFleet
from . import engine as E
from .planner import PlanConfig, PlanPolicy, resolve_window, root_candidates

#: the trajectories whose cheapest the policy replays (mrta tables hashes this into its cache
#: keys: a new trajectory recomputes the clairvoyant rows)
TRAJECTORIES = ("plan", "future-depth1", "future-window", "future (full=true)")
OFFLINE_ONLY = ("the clairvoyant policy reads the scenario's future arrivals: offline only "
                "(mrta evaluate / compare / tables), never in the node graph")


class ClairvoyantPolicy(PlanPolicy):
    """``plan`` with the true future, never worse than ``plan`` (module docstring).

    ``stats`` adds ``plan_cost`` (T_P's episode cost), ``future_cost`` (T_F's) and ``source``.
    """

    def __init__(self, cfg: Optional[PlanConfig] = None, env: Optional[DispatchEnv] = None, model=None,
                 full: bool = False):
        cfg = cfg or PlanConfig()
        self.full = bool(full)
        if cfg.future != "none":
            raise ValueError("clairvoyant: the option 'future' does not apply (it plans with the "
                             "scenario's true future)")
        super().__init__(cfg, None, model)
        self.name = "clairvoyant"
        self._inc: List[Tuple[int, int, float]] = []
        self._pos = 0
        self.stats.update(plan_cost=float("nan"), future_cost=float("nan"), future_window_cost=float("nan"),
                          future_depth1_cost=float("nan"), source="")
        self.summaries: dict = {}
        if env is not None:
            self.attach(env)

    # -- refusals -------------------------------------------------------------------------
    def set_view(self, obs, view) -> None:
        raise ValueError(OFFLINE_ONLY)

    def attach(self, env: DispatchEnv) -> "ClairvoyantPolicy":
        """Check the environment, compute T_P and T_F on clones, keep the cheaper."""
        if not isinstance(env.fleet, KinematicFleet) or env.motion != "kinematic":
            raise ValueError(f"clairvoyant: needs the kinematic model (its scores are exact only "
                             f"there), got motion {env.motion!r}")
        if env._fault_plan or env.cancelled.any():
            raise ValueError("clairvoyant: refuses an environment with faults or cancellations "
                             "(the rollout engine does not simulate faults after the snapshot)")
        super().attach(env)
        self._inc, self._pos = [], 0
        if env.observation is None:  # nothing to decide
            return self
        t0 = time.perf_counter()
        plan = PlanPolicy(self.cfg)
        runs = {"plan": self._record(env, lambda twin: plan.attach(twin).decide)}
        runs["future-depth1"] = self._record(
            env, lambda twin: (lambda obs: self._future_choice(twin, obs, depth=1)))
        w = resolve_window(self.cfg.window)
        if w > 0:  # plan's own windowed search, the window filled with the true next arrivals
            w = max(w, env.cfg.la_length)
            runs["future-window"] = self._record(
                env, lambda twin: (lambda obs: self._future_choice(twin, obs, window=w)))
        if self.full and self.cfg.depth >= 2:
            runs["future"] = self._record(env, lambda twin: (lambda obs: self._future_choice(twin, obs)))
        costs = {k: float(sum(c for _, _, c in t)) for k, (t, _) in runs.items()}
        src = min(costs, key=lambda k: (costs[k], k != "plan"))  # ties: plan
        self.stats.update(plan_cost=costs["plan"], future_cost=costs.get("future", float("nan")),
                          future_window_cost=costs.get("future-window", float("nan")),
                          future_depth1_cost=costs["future-depth1"], source=src)
        self._inc = runs[src][0]
        #: the summaries of the recorded episodes (the "plan" one is plan's own episode on this
        #: scenario with this PlanConfig: mrta tables stores it as the plan row's result)
        self.summaries = {k: s for k, (_, s) in runs.items()}
        self.stats["seconds"] += time.perf_counter() - t0
        return self

    @staticmethod
    def _record(env: DispatchEnv, make_decide) -> tuple:
        """([(task, robot, cost), ...], summary) of the episode from ``env``'s open epoch, on a
        clone."""
        twin = env.clone()
        decide = make_decide(twin)
        out = []
        obs = twin.observation
        while obs is not None:
            slot, robot = decide(obs)
            task = int(obs.la_tasks[slot])
            obs, reward, _ = twin.step(slot, robot)
            out.append((task, int(robot), -float(reward)))
        return out, twin.summary()

    def _future_choice(self, env: DispatchEnv, obs: Observation, depth: Optional[int] = None,
                       window: int = 0) -> Tuple[int, int]:
        """``plan``'s choice at ``env``'s open epoch, scored with the true future (``window`` n > 0:
        over the first n tasks of the buffer followed by the future arrivals)."""
        sn = E.snapshot(env, future="scenario", window=window)
        left = int(sn.tk.shape[0])  # decisions left at most: buffer + future tasks
        budget = self._budget_steps()
        work = np.zeros(1, dtype=np.int64)
        cands = root_candidates(obs, self.cfg.candidates)
        j1 = self._level1([sn], cands, work)
        order = np.argsort(j1, kind="stable")
        best = cands[int(order[0])]
        if (self.cfg.depth if depth is None else depth) >= 2 and len(cands) > 1:
            for m2, k2 in ((self.cfg.nested, self.cfg.k2), (2, 2)):
                m2 = min(m2, len(cands))
                h = left if self.cfg.h2 <= 0 else min(self.cfg.h2, left)
                est = m2 * (1 + left + k2 * h * left)
                if m2 >= 2 and work[0] + est <= budget:
                    top = order[:m2]
                    j2 = self._level2([sn], [cands[c] for c in top], k2, work)
                    best = cands[int(top[np.argmin(j2)])]  # ties: the better J1
                    self.stats["nested"] += 1
                    break
        self.stats["steps"] += int(work[0])
        return best

    # -- deciding: replay the kept trajectory ----------------------------------------------
    def decide(self, obs: Observation) -> Tuple[int, int]:
        if self._cache is not None and self._cache[0] is obs:
            return self._cache[1]
        env = self.env
        if env is None or env.observation is not obs:
            raise ValueError("clairvoyant: obs is not the open epoch of the attached environment "
                             "(call attach(env) with the environment that produced it)")
        if self._pos >= len(self._inc):
            raise RuntimeError("clairvoyant: more epochs than the recorded trajectory has "
                               "(the environment changed after attach)")
        task, robot, _ = self._inc[self._pos]
        self._pos += 1
        hit = np.flatnonzero(obs.task_mask & (obs.la_tasks == task))
        if not len(hit) or not obs.elig[int(hit[0]), robot]:
            raise RuntimeError(f"clairvoyant: the recorded pair (task {task}, robot {robot}) is not "
                               "eligible at this epoch (the environment changed after attach)")
        best = (int(hit[0]), int(robot))
        self.stats["decisions"] += 1
        self._cache = (obs, best)
        return best


def make_clairvoyant_policy(spec: str = "") -> ClairvoyantPolicy:
    """``clairvoyant`` or ``clairvoyant:KEY=VALUE,...``: PlanConfig.parse's options plus
    ``full=true`` (also T_F, the nested search over the whole future; offline only)."""
    items = [x.strip() for x in spec.split(",") if x.strip()]
    full = [x for x in items if x.partition("=")[0] == "full"]
    rest = ",".join(x for x in items if x not in full)
    value = full[-1].partition("=")[2].lower() if full else "false"
    if value not in ("1", "true", "yes", "0", "false", "no"):
        raise ValueError(f"clairvoyant option {full[-1]!r}: full must be true or false")
    return ClairvoyantPolicy(PlanConfig.parse(rest), full=value in ("1", "true", "yes"))


__all__ = ["ClairvoyantPolicy", "make_clairvoyant_policy", "OFFLINE_ONLY", "TRAJECTORIES"]
