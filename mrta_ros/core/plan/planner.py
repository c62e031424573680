"""The ``plan`` policy: anytime rollout planning over the known buffer, online.

At a decision epoch (an environment attached with ``attach(env)``, any motion model: the
planner plans on the kinematic model from the fleet's free-state estimates; or a view given
with ``set_view``, as the planner / executor nodes do) the planner

1. takes root candidates: the first ``candidates`` pairs in BFO's order (estimated pick-up
   time, then slot, then robot) and the pairs of the Hungarian matching (MatchingPolicy);
2. level 1: scores each by committing it on a snapshot (engine.py) and rolling BFO out
   **to the end of the known work in the window**: the first ``window`` tasks in the buffer
   now (the LA and the tasks behind it; default 20, ``window=0``: all of them), no future
   arrival (none is known; ``future="resample"`` adds drawn ones)::

       J1(c) = cost(c) + sum of the costs of BFO's pairs until the window's tasks are served;

   with ``widen`` and budget left, the next ``candidates`` pairs in BFO's order are added
   (measured: more root candidates made the plans worse, docs/planning.md; off by default);
3. level 2 (``depth`` 2), if the work it needs fits in the budget left: the ``nested`` best
   candidates by J1 are scored again with a nested rollout: after c, for the next ``h2``
   epochs a one-step rollout policy tries the first ``k2`` pairs in BFO's order (a BFO
   rollout to the end each) and commits the cheapest, then BFO to the end (J2(c)). If
   (nested, k2) does not fit, (2, 2) is tried, else level 2 is skipped;
4. commits argmin J2 over the level-2 candidates (ties: the better J1), or argmin J1 when
   level 2 did not run (ties: candidate order).

The budget is a cap on levels 2 and widening: a decision that needs less (small buffer)
stops early. Level 1 always runs (about (candidates + L) x buffer length engine steps), so
at a very small budget_ms, or with a long buffer, a decision can take longer than
budget_ms.

Window (``window``): the rollouts cover only the first ``window`` tasks of the buffer (the LA
first), so each candidate is scored by what it does to the next few decisions. Rolled out to
the end of a long buffer (hundreds of tasks) the candidates' J1 differ mostly by what happens
far ahead: on an estimated fleet (LQR + APF simulator, the nodes) by the drift of the realised
times from the kinematic estimates (about a second per task), on the exact kinematic fleet by
the base policy's far tail (BFO for hundreds of decisions that ``plan`` will not take as BFO
would); the argmin then selects for that noise (docs/planning.md, "The window").
``window=-1`` (default, "auto") is AUTO_WINDOW tasks on every fleet (chosen on the validation
seeds, docs/planning.md); ``window=0`` is the whole buffer (the behaviour before session 7),
``window=n`` the first n (never fewer than L).

Cost of a pair = TRTO + alpha TTGT (the environment's -reward), so J is the known work's
total cost from now on.

Budget (``budget_ms``) and reproducibility
------------------------------------------
Work is counted in *engine steps* (pairs committed in rollouts, all levels). In the default
``mode="work"`` a decision may use ``budget_ms * steps_per_ms`` steps, a fixed number: the
decisions, hence the costs, are the same on every machine and every run (evaluate, compare
and the node graph in lockstep use this mode). ``steps_per_ms`` (default STEPS_PER_MS) is
the engine's throughput measured on the development machine (bench/bench_plan.py reports
the wall time per decision next to each result). ``mode="wall"`` instead converts the
budget into steps with the throughput measured on this machine over the previous decisions
(an exponential average), so a decision takes about ``budget_ms`` of wall time whatever the
machine; its results then depend on the machine and its load.

Resampled futures (``future="resample"``, ``samples`` n): the not-yet-arrived tasks that
arrive within ``future_s`` seconds are drawn from the arrival distribution (as the rollout
teacher's, core/rl/teacher.py) and added to the known work, common to all candidates; J is
averaged over the n draws.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import List, Optional, Tuple

import numpy as np

from ..env import DispatchEnv, Observation
from ..policies import BFOPolicy, MatchingPolicy
from . import engine as E

AUTO_WINDOW = 20  # window=-1 (default): tasks the rollouts cover, every fleet (docs/planning.md)
STEPS_PER_MS = 600.0  # engine steps per ms of one core at 10 robots, nested rollouts (bench_plan.py)
MODES = ("work", "wall")
PLAN_FUTURES = ("none", "resample")


@dataclass(frozen=True)
class PlanConfig:
    """Parameters of :class:`PlanPolicy` (module docstring)."""

    budget_ms: float = 100.0     # per decision: work budget (mode work) or wall time (mode wall)
    candidates: int = 4          # root candidates in BFO's order (plus the matching's pairs)
    depth: int = 2               # 1: BFO rollouts only; 2: nested (one-step rollout over BFO)
    nested: int = 3              # level 2: the best root candidates by J1 scored again
    k2: int = 3                  # pairs the level-2 rollout policy tries at each epoch
    h2: int = 10                 # epochs the level-2 rollout policy plans, then BFO (0: all)
    widen: bool = False          # spend budget on more root candidates at level 1 (measured: worse)
    mode: str = "work"           # work (deterministic, default) | wall
    steps_per_ms: float = STEPS_PER_MS  # work mode: engine steps per budget millisecond
    window: int = -1             # tasks of the buffer the rollouts cover: 0 all, n > 0 the first n,
    #                              -1 auto: AUTO_WINDOW (resolve_window)
    future: str = "none"         # none (known buffer only) | resample (drawn arrivals added)
    samples: int = 1             # resample: draws per decision
    future_s: float = 120.0      # resample: how far ahead arrivals are drawn [s]
    dist: str = "gaussian"       # resample: arrival distribution
    seed: int = 0                # resample: rng seed

    def __post_init__(self):
        if not (np.isfinite(self.budget_ms) and self.budget_ms >= 0):
            raise ValueError(f"plan: budget_ms must be a finite number >= 0, got {self.budget_ms!r}")
        if self.candidates < 1 or self.k2 < 1 or self.samples < 1 or self.nested < 1:
            raise ValueError("plan: candidates, nested, k2 and samples must be >= 1 (got "
                             f"{self.candidates}, {self.nested}, {self.k2}, {self.samples})")
        if self.depth not in (1, 2):
            raise ValueError(f"plan: depth must be 1 or 2, got {self.depth!r}")
        if self.mode not in MODES:
            raise ValueError(f"plan: mode must be one of {MODES}, got {self.mode!r}")
        if self.future not in PLAN_FUTURES:
            raise ValueError(f"plan: future must be one of {PLAN_FUTURES}, got {self.future!r}")
        if self.window < -1:
            raise ValueError(f"plan: window must be -1 (auto), 0 (whole buffer) or > 0, got {self.window!r}")
        if not self.steps_per_ms > 0:
            raise ValueError(f"plan: steps_per_ms must be > 0, got {self.steps_per_ms!r}")
        if self.dist not in ("gaussian", "uniform"):
            raise ValueError(f"plan: dist must be 'gaussian' or 'uniform', got {self.dist!r}")

    @classmethod
    def parse(cls, spec: str) -> "PlanConfig":
        """``budget_ms=10,depth=2,mode=wall`` -> PlanConfig (unknown keys are an error)."""
        fields = {f: type(getattr(cls(), f)) for f in cls.__dataclass_fields__}
        kw = {}
        for item in (x.strip() for x in spec.split(",") if x.strip()):
            key, _, value = item.partition("=")
            if key not in fields or not value:
                raise ValueError(f"plan option {item!r}: expected KEY=VALUE with KEY one of "
                                 f"{', '.join(fields)}")
            typ = fields[key]
            try:
                kw[key] = (value.lower() in ("1", "true", "yes")) if typ is bool else typ(value)
            except ValueError:
                raise ValueError(f"plan option {item!r}: {key} must be a {typ.__name__}") from None
        return cls(**kw)


def resolve_window(window: int) -> int:
    """Tasks the rollouts cover (0: the whole buffer) for the option ``window``: itself when
    >= 0, AUTO_WINDOW for -1 (auto), on every fleet (exact or estimated)."""
    if window < -1:
        raise ValueError(f"plan: window must be -1 (auto), 0 (whole buffer) or > 0, got {window!r}")
    return window if window >= 0 else AUTO_WINDOW


def root_candidates(obs: Observation, k: int, skip: int = 0) -> List[Tuple[int, int]]:
    """Pairs ``skip .. skip + k - 1`` in BFO's order, then (with skip 0) the matching's pairs."""
    valid = obs.elig & obs.task_mask[:, None]
    times = np.where(valid, obs.pickup_at, np.inf).ravel()
    order = np.argsort(times, kind="stable")
    out = [(int(f // obs.n_robots), int(f % obs.n_robots)) for f in order[skip:skip + k]
           if np.isfinite(times[f])]
    if skip == 0:
        first, choice = MatchingPolicy()._pairs(obs)
        for pair in sorted(choice.items(), key=lambda sr: (obs.pickup_at[sr[0], sr[1]], sr[0], sr[1])):
            if pair not in out:
                out.append(pair)
    return out


class PlanPolicy:
    """The ``plan`` policy (module docstring). Needs its environment: ``attach(env)``.

    ``stats``: decisions, engine steps, decisions where the plan departs from BFO, wall time.
    ``last``: the candidates of the last decision with their J1, J2.
    ``candidates``: None (default: :func:`root_candidates`), or a callable obs -> root pairs that
    replaces them (training's policy-improvement teacher: the student's own pair for each slot,
    core/rl/train.set_student); the levels, window and budget are unchanged.
    """

    def __init__(self, cfg: PlanConfig = PlanConfig(), env: Optional[DispatchEnv] = None,
                 model=None):
        from ..config import ModelConfig

        self.cfg = cfg
        self.cfg_model = model or ModelConfig()  # the model of set_view() epochs (nodes)
        self._view = None
        self.name = "plan"
        self.env = env
        self.rng = np.random.default_rng(cfg.seed)
        self._rate = cfg.steps_per_ms  # wall mode: measured steps per ms (exponential average)
        self._cache = None
        self.candidates = None  # optional obs -> root pairs (class docstring)
        self.last = ([], np.zeros(0), np.zeros(0))
        self.stats = {"decisions": 0, "steps": 0, "changed": 0, "nested": 0, "seconds": 0.0}

    def attach(self, env: DispatchEnv) -> "PlanPolicy":
        """Plan from ``env``'s state at each of its epochs (run_episode calls this)."""
        if not hasattr(env.fleet, "dock_free"):
            raise ValueError(f"the plan policy needs the fleet's dock reservations; "
                             f"{type(env.fleet).__name__} has none")
        self.env = env
        self._view = None
        self._cache = None
        return self

    def set_view(self, obs: Observation, view: E.PlanView) -> None:
        """Plan epoch ``obs`` from ``view`` (the planner / executor nodes: a lookahead record's
        view, mrta_ros.protocol.codec.plan_view_from_lookahead) instead of an env."""
        self._view = (obs, view)

    def window_for(self, env) -> int:
        """Tasks the rollouts cover (0: all): ``resolve_window(cfg.window)``, the same for every
        fleet: ``env`` a KinematicFleet (exact), a SimFleet (estimates) or None (a set_view()
        view from the nodes). Before session 7 auto was the whole buffer on an exact fleet."""
        return resolve_window(self.cfg.window)

    def _budget_steps(self) -> int:
        rate = self.cfg.steps_per_ms if self.cfg.mode == "work" else self._rate
        return int(self.cfg.budget_ms * rate)

    def _snapshots(self, env, view, cfg) -> list:
        if self.cfg.future == "none":
            return [E.snapshot_view(view, cfg)]
        if env is None:
            raise ValueError("plan: future=resample needs the environment (offline runs only)")
        from ..rl.teacher import resample_future  # numpy + scipy

        out = []
        for _ in range(self.cfg.samples):
            sc = resample_future(env.scenario, env.next_arrival, env.now, self.rng, dist=self.cfg.dist)
            keep = sc.task_arrival <= env.now + self.cfg.future_s
            keep[:env.next_arrival] = True
            n = int(keep.sum())
            sc.task_arrival, sc.task_origin, sc.task_dest = \
                sc.task_arrival[:n], sc.task_origin[:n], sc.task_dest[:n]
            sc.task_ids = list(sc.task_ids[:n])
            out.append(E.snapshot(env, future="scenario", scenario=sc))
        return out

    def decide(self, obs: Observation) -> Tuple[int, int]:
        if self._cache is not None and self._cache[0] is obs:
            return self._cache[1]
        t0 = time.perf_counter()
        if self._view is not None and self._view[0] is obs:
            env, view, cfg = None, self._view[1], self.cfg_model
        else:  # (window_view below covers both branches)
            env = self.env
            if env is None or env.observation is not obs:
                raise ValueError("plan: obs is not the open epoch of the attached environment "
                                 "(call attach(env) with the environment that produced it, or "
                                 "set_view(obs, view))")
            view, cfg = E.view_from_env(env), env.cfg
        w = self.window_for(env)  # both paths: offline and the nodes; never shorter than the LA
        view = E.window_view(view, max(w, cfg.la_length) if w > 0 else 0)
        budget = self._budget_steps()
        snaps = self._snapshots(env, view, cfg)
        work = np.zeros(1, dtype=np.int64)
        n_pairs = int((obs.elig & obs.task_mask[:, None]).sum())
        cands = (list(self.candidates(obs)) if self.candidates is not None
                 else root_candidates(obs, self.cfg.candidates))
        j1 = self._level1(snaps, cands, work)
        skip = self.cfg.candidates
        # breadth first: more root candidates at level 1 while the budget lasts
        while self.cfg.widen and work[0] < budget and len(cands) < n_pairs:
            more = [p for p in root_candidates(obs, self.cfg.candidates, skip) if p not in cands]
            skip += self.cfg.candidates
            if more:
                cands, j1 = cands + more, np.r_[j1, self._level1(snaps, more, work)]
            elif skip >= n_pairs:
                break
        order = np.argsort(j1, kind="stable")
        best = cands[int(order[0])]
        j2 = np.full(len(cands), np.nan)
        if self.cfg.depth >= 2 and len(cands) > 1:
            left = len(view.ids)  # decisions a rollout makes at most (known work only)
            for m2, k2 in ((self.cfg.nested, self.cfg.k2), (2, 2)):
                m2 = min(m2, len(cands))
                h = left if self.cfg.h2 <= 0 else min(self.cfg.h2, left)
                est = len(snaps) * m2 * (1 + left + k2 * h * left)
                if m2 >= 2 and work[0] + est <= budget:
                    top = order[:m2]
                    j2[top] = self._level2(snaps, [cands[c] for c in top], k2, work)
                    best = cands[int(top[np.argmin(j2[top])])]  # ties: the better J1
                    break
        dt = time.perf_counter() - t0
        if work[0] > 0 and dt > 0:
            self._rate = 0.8 * self._rate + 0.2 * (work[0] / (dt * 1e3))
        bfo = BFOPolicy()
        s0 = bfo.choose_task(obs)
        self.stats["decisions"] += 1
        self.stats["steps"] += int(work[0])
        self.stats["changed"] += int(best != (s0, bfo.choose_robot(obs, s0)))
        self.stats["nested"] += int(np.isfinite(j2).any())
        self.stats["seconds"] += dt
        self.last = (cands, j1, j2)
        self._cache = (obs, best)
        return best

    @staticmethod
    def _pairs(cands):
        # LA slot s is local task s: the snapshot's tasks are the buffer in order, LA first
        return (np.array([c[0] for c in cands], dtype=np.int64),
                np.array([c[1] for c in cands], dtype=np.int64))

    def _level1(self, snaps, cands, work) -> np.ndarray:
        """J1 of ``cands``, mean over the snapshots (futures)."""
        ct, cr = self._pairs(cands)
        out = np.zeros(len(cands))
        for sn in snaps:
            s1, s2 = np.zeros(len(cands)), np.zeros(len(cands))
            E.score_candidates(sn.fl, sn.pend, sn.npend, sn.failed, sn.dk, sn.tk, sn.la, sn.st, sn.sc,
                               sn.si, sn.cf, sn.la_idx, ct, cr, 1, 1, 0, s1, s2, work, 0)
            out += s1
        return out / len(snaps)

    def _level2(self, snaps, cands, k2, work) -> np.ndarray:
        """J2 of ``cands`` (nested rollout with ``k2``), mean over the snapshots."""
        ct, cr = self._pairs(cands)
        out = np.zeros(len(cands))
        for sn in snaps:
            s2 = np.zeros(len(cands))
            E.score_nested(sn.fl, sn.pend, sn.npend, sn.failed, sn.dk, sn.tk, sn.la, sn.st, sn.sc,
                           sn.si, sn.cf, sn.la_idx, ct, cr, k2, s2, work, self.cfg.h2)
            out += s2
        return out / len(snaps)

    def choose_task(self, obs: Observation) -> int:
        return self.decide(obs)[0]

    def choose_robot(self, obs: Observation, slot: int) -> int:
        s, r = self.decide(obs)
        if slot == s:
            return r
        return BFOPolicy().choose_robot(obs, slot)


def make_plan_policy(spec: str = "") -> PlanPolicy:
    """``plan`` or ``plan:KEY=VALUE,...`` options (PlanConfig.parse)."""
    return PlanPolicy(PlanConfig.parse(spec))


__all__ = ["PlanConfig", "PlanPolicy", "make_plan_policy", "root_candidates", "resolve_window", "STEPS_PER_MS",
           "AUTO_WINDOW"]
