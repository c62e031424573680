"""A rollout teacher: one step of policy improvement over a base policy, for behaviour cloning.

At a decision epoch with observation ``obs`` of environment ``env`` the teacher

1. ranks candidate (slot, robot) pairs: the pair the base policy would commit first, then
   the other pairs of the Hungarian matching, then every feasible pair by estimated pick-up
   time (BFO's order); it keeps the first ``k`` distinct ones;
2. for each candidate c, on a copy of the environment (:func:`clone_env`), commits c and lets
   the base policy make the next ``horizon`` decisions, and scores

       J(c) = sum_{t=0}^{H} (TRTO_t + alpha TTGT_t)
              + alpha * sum_{i in LA at the end} (t_end - la_entry_i)

   (the step costs of the H + 1 committed pairs plus the look-ahead wait already accrued by
   the tasks still waiting, so that leaving a task behind is not free);
3. commits the candidate with the lowest mean J over ``n_samples`` futures (ties: rank order).

Futures (``future``)
--------------------
``"resample"`` (default, deployable): the tasks that have not arrived yet are replaced by a
draw from the generator's distribution conditioned on arriving after now (arrival times
from the gaussian N(mu, sigma^2) truncated to (now, inf) by inverse CDF, or U(max(now, lo), hi);
origins and destinations uniform on the floor), with the same number of remaining tasks.
The same draw is used for every candidate (common random numbers), a fresh one at every epoch,
all from the teacher's seeded rng. The planner therefore knows only the arrival
distribution and the number of tasks still to come, as a deployed planner could.
``"scenario"`` (privileged): the scenario's true future tasks. Only for measuring how much
the knowledge is worth; never deployed.

The student (the networks) never sees either: it is cloned from the teacher's decisions
on its observation alone.

Cost per decision = k * (horizon + 1) base-policy steps on cloned environments
(measured in docs/training.md).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import List, Optional, Tuple

import numpy as np
from scipy.special import ndtr, ndtri

from ..config import GeneratorConfig
from ..env import DispatchEnv, KinematicFleet, Observation
from ..policies import BFOPolicy, MatchingPolicy
from ..scenario import Scenario

FUTURES = ("resample", "scenario")
BASES = ("matching", "bfo")

def clone_fleet(fleet: KinematicFleet) -> KinematicFleet:
    """An independent copy of a :class:`KinematicFleet` (``KinematicFleet.clone``)."""
    if type(fleet) is not KinematicFleet:
        raise TypeError(f"clone_fleet needs a KinematicFleet, got {type(fleet).__name__} "
                        "(rollouts run under the kinematic model only)")
    return fleet.clone()


def clone_env(env: DispatchEnv, *, scenario: Optional[Scenario] = None) -> DispatchEnv:
    """A fast independent copy of a kinematic :class:`DispatchEnv`, open epoch included
    (``DispatchEnv.clone``: the scenario is shared; with ``scenario`` given, same task count,
    same tasks up to ``env.next_arrival``, the clone runs on it: the resampled future)."""
    if type(env.fleet) is not KinematicFleet:
        raise TypeError(f"clone_env needs a kinematic DispatchEnv, got a {type(env.fleet).__name__} fleet "
                        "(rollouts run under the kinematic model only)")
    return env.clone(scenario=scenario)


def resample_future(scenario: Scenario, first: int, now: float, rng: np.random.Generator, *,
                    dist: str, gen: Optional[GeneratorConfig] = None) -> Scenario:
    """A copy of ``scenario`` whose tasks ``first..M-1`` (not arrived by ``now``) are redrawn.

    Arrivals: gaussian -> N(mu, sigma^2) truncated to (now, inf) by inverse CDF,
    x = mu + sigma Phi^-1(u), u ~ U(Phi((now - mu) / sigma), 1); uniform -> U(max(now, lo), hi)
    (now itself when now >= hi). Origins, destinations uniform on the floor. Sorted.
    """
    gen = gen or GeneratorConfig()
    m = scenario.n_tasks - first
    new = copy.copy(scenario)
    if m <= 0:
        return new
    floor = np.asarray(scenario.floor, dtype=float)
    origin = rng.random((m, 2)) * floor
    dest = rng.random((m, 2)) * floor
    if dist == "gaussian":
        mu, sd = gen.gaussian_mean_s, gen.gaussian_std_s
        lo = float(ndtr((now - mu) / sd))
        u = lo + (1.0 - lo) * rng.random(m)
        arrival = mu + sd * ndtri(np.clip(u, 1e-12, 1 - 1e-12))
    elif dist == "uniform":
        lo = max(now, gen.uniform_low_s)
        arrival = rng.uniform(lo, max(lo, gen.uniform_high_s), m)
    else:
        raise ValueError(f"resample_future: dist must be 'gaussian' or 'uniform', got {dist!r}")
    arrival = np.sort(np.maximum(arrival, np.nextafter(now, np.inf)))
    new.task_arrival = np.r_[scenario.task_arrival[:first], arrival]
    new.task_origin = np.vstack([scenario.task_origin[:first], origin])
    new.task_dest = np.vstack([scenario.task_dest[:first], dest])
    return new


@dataclass(frozen=True)
class TeacherConfig:
    """Parameters of :class:`RolloutTeacher`."""

    base: str = "matching"      # base policy of the rollouts (and of the first candidate): matching | bfo
    k: int = 5                  # candidate pairs evaluated per decision
    horizon: int = 20           # base-policy decisions after the candidate's commit
    future: str = "resample"    # resample (deployable) | scenario (privileged)
    n_samples: int = 1          # resampled futures per decision (common to all candidates)
    dist: str = "gaussian"      # arrival distribution of the resampled futures
    seed: int = 0               # seed of the teacher's rng (resampling)

    def __post_init__(self):
        if self.base not in BASES:
            raise ValueError(f"TeacherConfig.base must be one of {BASES}, got {self.base!r}")
        if self.future not in FUTURES:
            raise ValueError(f"TeacherConfig.future must be one of {FUTURES}, got {self.future!r}")
        if self.k < 1 or self.horizon < 0 or self.n_samples < 1:
            raise ValueError(f"TeacherConfig needs k >= 1, horizon >= 0, n_samples >= 1; got k={self.k}, "
                             f"horizon={self.horizon}, n_samples={self.n_samples}")
        if self.dist not in ("gaussian", "uniform"):
            raise ValueError(f"TeacherConfig.dist must be 'gaussian' or 'uniform', got {self.dist!r}")


def _base_policy(name: str):
    return MatchingPolicy() if name == "matching" else BFOPolicy()


def candidate_pairs(obs: Observation, k: int, base: str = "matching") -> List[Tuple[int, int]]:
    """Up to ``k`` distinct valid (slot, robot) pairs, best-ranked first.

    Order: the base policy's pair; (matching only) the other matched pairs by pick-up time;
    then all feasible pairs by estimated pick-up time (ties: slot, then robot index).
    """
    out: List[Tuple[int, int]] = []
    pol = _base_policy(base)
    first = pol.choose_task(obs)
    out.append((first, pol.choose_robot(obs, first)))
    if base == "matching":
        choice = pol._pairs(obs)[1]
        rest = sorted(choice.items(), key=lambda sr: (obs.pickup_at[sr[0], sr[1]], sr[0], sr[1]))
        for pair in rest:
            if len(out) >= k:
                return out
            if pair not in out:
                out.append(pair)
    valid = obs.elig & obs.task_mask[:, None]
    times = np.where(valid, obs.pickup_at, np.inf).ravel()
    for flat in np.argsort(times, kind="stable"):
        if len(out) >= k or not np.isfinite(times[flat]):
            break
        pair = (int(flat // obs.n_robots), int(flat % obs.n_robots))
        if pair not in out:
            out.append(pair)
    return out


def rollout_cost(env: DispatchEnv, slot: int, robot: int, horizon: int, base) -> float:
    """J of committing (slot, robot) in ``env`` (modified: pass a clone), then ``horizon`` base steps."""
    obs, reward, _ = env.step(slot, robot)
    cost = -reward
    for _ in range(horizon):
        if obs is None:
            return cost
        s = base.choose_task(obs)
        obs, reward, _ = env.step(s, base.choose_robot(obs, s))
        cost -= reward
    waiting = [i for i in env.buffer[:env.cfg.la_length] if np.isfinite(env.la_entry[i])]
    if waiting:
        cost += env.cfg.alpha * float(np.sum(env.now - env.la_entry[waiting]))
    return cost


class RolloutTeacher:
    """Policy improvement by rollouts of a base policy (module docstring). Needs its environment.

    Use ``teacher.attach(env)`` after building the environment (or pass ``env``); then it is a
    policy like the others (``choose_task(obs)``, ``choose_robot(obs, slot)``) for ``obs`` the
    environment's open epoch. ``stats`` counts decisions, rollout steps and how often the
    teacher departed from the base policy.
    """

    def __init__(self, cfg: TeacherConfig = TeacherConfig(), env: Optional[DispatchEnv] = None):
        self.cfg = cfg
        self.name = f"rollout-{cfg.base}-k{cfg.k}-h{cfg.horizon}-{cfg.future}"
        self.rng = np.random.default_rng(cfg.seed)
        self._base = _base_policy(cfg.base)
        self.env = env
        self._cache: Optional[Tuple[Observation, Tuple[int, int]]] = None
        self.last: Tuple[List[Tuple[int, int]], np.ndarray] = ([], np.zeros(0))
        self.stats = {"decisions": 0, "rollout_steps": 0, "changed": 0}
        # optional overrides (train.py, teacher_base "student"): the rollout policy and the
        # candidate generator obs -> [(slot, robot), ...] (default: candidate_pairs)
        self.candidates = None

    def attach(self, env: DispatchEnv) -> "RolloutTeacher":
        if not isinstance(env.fleet, KinematicFleet):
            raise ValueError(f"the rollout policy plans on the kinematic model; it cannot run with "
                             f"motion {env.motion!r} (use --motion kinematic)")
        self.env = env
        self._cache = None
        return self

    def decide(self, obs: Observation) -> Tuple[int, int]:
        """The (slot, robot) the teacher commits at the environment's open epoch ``obs``."""
        if self._cache is not None and self._cache[0] is obs:
            return self._cache[1]
        env = self.env
        if env is None or env.observation is not obs:
            raise ValueError("RolloutTeacher: obs is not the open epoch of the attached environment "
                             "(call attach(env) with the environment that produced it)")
        cands = (self.candidates(obs) if self.candidates is not None
                 else candidate_pairs(obs, self.cfg.k, self.cfg.base))
        costs = np.zeros(1)
        if len(cands) == 1:
            best = cands[0]
        else:
            costs = np.zeros(len(cands))
            for _ in range(self.cfg.n_samples):
                scenario = None
                if self.cfg.future == "resample":
                    scenario = resample_future(env.scenario, env.next_arrival, env.now, self.rng,
                                               dist=self.cfg.dist)
                for c, (slot, robot) in enumerate(cands):
                    costs[c] += rollout_cost(clone_env(env, scenario=scenario), slot, robot,
                                             self.cfg.horizon, self._base)
            best = cands[int(np.argmin(costs))]  # ties: the earlier (better-ranked) candidate
            self.stats["rollout_steps"] += self.cfg.n_samples * len(cands) * (self.cfg.horizon + 1)
            self.stats["changed"] += int(best != cands[0])
        self.stats["decisions"] += 1
        self.last = (cands, costs / self.cfg.n_samples)  # the candidates and their mean J [m + s]
        self._cache = (obs, best)
        return best

    def choose_task(self, obs: Observation) -> int:
        return self.decide(obs)[0]

    def choose_robot(self, obs: Observation, slot: int) -> int:
        s, r = self.decide(obs)
        if slot == s:
            return r
        return self._base.choose_robot(obs, slot)


def soft_slot_target(cands: List[Tuple[int, int]], costs: np.ndarray, n_slots: int, tau: float) -> np.ndarray:
    """Planner target over LA slots from the candidates' rollout costs J [m + s].

    p(s) = exp(-(J_s - J_min) / tau) / Z over candidate slots, J_s the lowest J of the slot's
    candidates; other slots 0. tau -> 0 gives the teacher's hard choice.
    """
    best = np.full(n_slots, np.inf)
    for (s, _r), j in zip(cands, costs, strict=True):
        best[s] = min(best[s], j)
    ok = np.isfinite(best)
    p = np.zeros(n_slots)
    if tau <= 0:
        p[int(np.argmin(best))] = 1.0
        return p
    z = -(best[ok] - best[ok].min()) / tau
    p[ok] = np.exp(z) / np.exp(z).sum()
    return p


def run_teacher_episode(scenario: Scenario, cfg: TeacherConfig, model=None) -> dict:
    """The teacher on one scenario (its own environment); returns ``env.summary()`` + teacher stats."""
    env = DispatchEnv(scenario, model)
    teacher = RolloutTeacher(cfg)
    obs = env.reset()
    teacher.attach(env)
    while obs is not None:
        slot, robot = teacher.decide(obs)
        obs, _, _ = env.step(slot, robot)
    out = env.summary()
    out.update({f"teacher/{k}": v for k, v in teacher.stats.items()})
    return out


__all__ = ["TeacherConfig", "RolloutTeacher", "clone_env", "clone_fleet", "resample_future",
           "candidate_pairs", "rollout_cost", "run_teacher_episode", "soft_slot_target", "FUTURES", "BASES"]
