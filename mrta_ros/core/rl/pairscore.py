"""A learned pair-scoring rule (cross-entropy method on episode cost), the teacher of "mrtagent".

BFO commits the (LA task, eligible robot) pair with the earliest estimated pick-up. The
pair-score rule commits the pair with the lowest

    s(i, j) = pickup_s[i, j] + w . f(i, j)

where f are quantities every policy can see at the epoch (``obs``; units in brackets):

    trto     distance from robot j's free position to task i's origin          [m]
    delay    time until robot j is free (execution start - now)                [s]
    wait     how long task i has been in the look-ahead (now - LA entry)       [s]
    regret   task i's second-earliest minus earliest pick-up over its eligible
             robots (0 with fewer than two)                                    [s]
    od       task i's origin-destination distance                              [m]
    chain    distance from task i's destination to the nearest origin of
             another real look-ahead task (the floor diagonal if none)         [m]

so ``w = 0`` is exactly BFO (ties: the earlier LA position, then the lower robot index, as
BFO). The weights are found by the cross-entropy method (:func:`cem_search`): a Gaussian
over w, ``popsize`` draws per generation, each scored by its mean episode cost on a fixed set
of training scenarios (common random numbers), the ``elite`` best refit the mean and spread.
It is a 6-parameter direct policy search, cheap because a kinematic episode takes ~0.1 s.

The rule is then the behaviour-cloning teacher of the networks (``bc_teacher: pairscore``,
``pairscore_weights``), whose "pair3" features (features.py) contain what the planner needs
to compare the pairs of each task. Command (docs/training.md)::

    mrta cem --dist gaussian --out runs/cem-gaussian --seed 0
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass
from typing import Callable, List, Optional, Sequence

import numpy as np

FEATURES = ("trto", "delay", "wait", "regret", "od", "chain")
CEM_SEED_BASE = 3_000_000  # training scenarios of the search: 3_000_000 + 10_000 seed + k


def pair_features(obs) -> tuple:
    """(F, mask): F (L, N, len(FEATURES)) raw pair features, mask (L, N) feasible pairs."""
    pick = np.asarray(obs.pickup_s, dtype=np.float64)
    L, N = pick.shape
    mask = np.asarray(obs.elig, dtype=bool) & np.asarray(obs.task_mask, dtype=bool)[:, None]
    act = getattr(obs, "robot_active", None)
    if act is not None:
        mask &= np.asarray(act, dtype=bool)[None, :]
    tasks = np.asarray(obs.tasks, dtype=np.float64)
    delay = np.broadcast_to(np.asarray(obs.robots, dtype=np.float64)[:, 2][None, :], (L, N))
    wait = np.broadcast_to(tasks[:, 5][:, None], (L, N))
    od = np.broadcast_to(tasks[:, 4][:, None], (L, N))
    srt = np.sort(np.where(mask, pick, np.inf), axis=1)
    regret = np.zeros(L)
    if N > 1:
        two = np.isfinite(srt[:, 1])
        regret[two] = srt[two, 1] - srt[two, 0]
    regret = np.broadcast_to(regret[:, None], (L, N))
    chain = np.broadcast_to(chain_distance(obs)[:, None], (L, N))
    F = np.stack([np.asarray(obs.trto_m, dtype=np.float64), delay, wait, regret, od, chain], axis=-1)
    return F, mask


def chain_distance(obs) -> np.ndarray:
    """(L,) distance from each slot's destination to the nearest origin of another real slot task."""
    tasks = np.asarray(obs.tasks, dtype=np.float64)
    real = np.asarray(obs.task_real, dtype=bool)
    la = np.asarray(obs.la_tasks)
    d = np.hypot(tasks[:, None, 2] - tasks[None, :, 0], tasks[:, None, 3] - tasks[None, :, 1])
    other = real[None, :] & (la[:, None] != la[None, :])
    diag = float(np.hypot(*np.asarray(obs.floor, dtype=np.float64)[:2]))
    return np.where(other, d, np.inf).min(axis=1, initial=np.inf).clip(max=diag)


def check_weights(weights, what: str = "pair-score weights") -> tuple:
    """``weights`` as a tuple of ``len(FEATURES)`` floats, or a ValueError naming ``what``:
    exactly that many finite real numbers (no bools, no strings); a list, tuple or array.
    The one check for the policy, the training config and the CEM search's start."""
    try:
        items = list(weights)
    except TypeError:
        items = None
    real = (int, float, np.integer, np.floating)
    if not (items is not None and len(items) == len(FEATURES)
            and all(isinstance(v, real) and not isinstance(v, (bool, np.bool_)) and math.isfinite(v)
                    for v in items)):
        raise ValueError(f"{what} must be {len(FEATURES)} finite numbers ({', '.join(FEATURES)}), "
                         f"got {weights!r}")
    return tuple(float(v) for v in items)


class PairScorePolicy:
    """Commit the feasible pair with the lowest ``pickup_s + w . f`` (see the module docstring)."""

    name = "pairscore"

    def __init__(self, weights: Sequence[float]):
        self.weights = np.array(check_weights(weights), dtype=np.float64)
        self._pair = None

    def scores(self, obs) -> np.ndarray:
        """(L, N) pair scores; +inf where the pair is not feasible."""
        F, mask = pair_features(obs)
        s = np.asarray(obs.pickup_s, dtype=np.float64) + F @ self.weights
        return np.where(mask, s, np.inf)

    def choose_task(self, obs) -> int:
        s = self.scores(obs)
        k = int(np.argmin(s))  # row-major: earlier slot, then lower robot index
        self._pair = (obs, k // s.shape[1], k % s.shape[1])
        return self._pair[1]

    def choose_robot(self, obs, slot: int) -> int:
        if self._pair is not None and self._pair[0] is obs and self._pair[1] == slot:
            return self._pair[2]
        row = self.scores(obs)[slot]
        return int(np.argmin(row))


@dataclass
class CEMConfig:
    """Cross-entropy search over the pair-score weights (defaults: what docs/training.md used)."""

    dist: str = "gaussian"
    n_tasks: int = 505
    n_robots: int = 10
    n_scenarios: int = 8       # training scenarios per evaluation (the same for every draw)
    generations: int = 15
    popsize: int = 16
    elite: int = 4
    init_std: float = 0.5      # initial spread of every weight
    min_std: float = 0.02      # added to the elite spread (keeps exploring)
    seed: int = 0
    init_weights: tuple = ()   # start mean (default: zeros = BFO), e.g. an earlier search's weights

    def __post_init__(self):
        if self.dist not in ("gaussian", "uniform"):
            raise ValueError(f"cem dist must be gaussian or uniform, got {self.dist!r}")
        for k in ("n_tasks", "n_robots", "n_scenarios", "generations", "popsize", "elite"):
            if int(getattr(self, k)) < 1:
                raise ValueError(f"cem {k} must be >= 1, got {getattr(self, k)!r}")
        if len(self.init_weights):
            self.init_weights = check_weights(self.init_weights, "cem init_weights")
        if self.elite > self.popsize:
            raise ValueError(f"cem elite ({self.elite}) must not exceed popsize ({self.popsize})")


def mean_cost(policy, scenarios, model=None) -> float:
    """Mean kinematic episode cost of ``policy`` over ``scenarios``."""
    from ..evaluate import run_episode

    return float(np.mean([run_episode(sc, policy, model)["cost"] for sc in scenarios]))


def episode_cost(job: tuple) -> float:
    """Kinematic episode cost of ``job = (weights, scenario, model)``; ``weights`` None is BFO.
    Module level: the unit of work of the search's parallel map (core/parallel.py)."""
    from ..evaluate import run_episode
    from ..policies import BFOPolicy

    weights, scenario, model = job
    policy = BFOPolicy() if weights is None else PairScorePolicy(weights)
    return float(run_episode(scenario, policy, model)["cost"])


def _mean_costs(weight_sets: list, scenarios, model, workers: int, ray) -> list:
    """Per weight vector, its mean episode cost over ``scenarios`` (as :func:`mean_cost`): every
    (weights, scenario) episode is one item of the parallel map, the means are taken in order."""
    from ..parallel import parallel_map

    jobs = [(w, sc, model) for w in weight_sets for sc in scenarios]
    costs = parallel_map(episode_cost, jobs, workers=workers, ray=ray)
    n = len(scenarios)
    return [float(np.mean(costs[k * n:(k + 1) * n])) for k in range(len(weight_sets))]


def cem_search(cfg: CEMConfig, *, model=None, progress: Optional[Callable[[dict], None]] = None,
               workers: int = 1, ray: Optional[str] = None) -> dict:
    """Run the search; returns {"weights", "features", "config", "history", "bfo_cost", "cost"}.

    ``history`` has one row per generation: the best draw's cost and the elite mean weights.
    The final ``weights`` are the last elite mean, re-scored as ``cost``. ``workers`` / ``ray``
    spread each generation's popsize x n_scenarios episodes (core/parallel.py); the draws come
    from one generator in this process, so the result is the same for any of them.
    """
    from ..scenario import generate_scenario

    rng = np.random.default_rng(cfg.seed)
    scenarios = [generate_scenario(dist=cfg.dist, n_tasks=cfg.n_tasks, n_robots=cfg.n_robots,
                                   seed=CEM_SEED_BASE + 10_000 * cfg.seed + k) for k in range(cfg.n_scenarios)]
    bfo = _mean_costs([None], scenarios, model, workers, ray)[0]
    mu = np.array(cfg.init_weights, dtype=np.float64) if cfg.init_weights else np.zeros(len(FEATURES))
    sd = np.full(len(FEATURES), cfg.init_std)
    history: List[dict] = []
    t0 = time.perf_counter()
    for gen in range(cfg.generations):
        draws = mu + sd * rng.standard_normal((cfg.popsize, len(FEATURES)))
        costs = np.array(_mean_costs(list(draws), scenarios, model, workers, ray))
        elite = draws[np.argsort(costs, kind="stable")[: cfg.elite]]
        mu, sd = elite.mean(axis=0), elite.std(axis=0) + cfg.min_std
        row = {"generation": gen, "best_cost": float(costs.min()), "median_cost": float(np.median(costs)),
               "best_vs_bfo": float(costs.min() / bfo - 1.0), "mean_weights": mu.tolist(),
               "wall_s": time.perf_counter() - t0}
        history.append(row)
        if progress is not None:
            progress(row)
    cost = _mean_costs([mu], scenarios, model, workers, ray)[0]
    return {"weights": mu.tolist(), "features": list(FEATURES), "config": asdict(cfg),
            "history": history, "bfo_cost": bfo, "cost": cost, "vs_bfo": cost / bfo - 1.0}


def load_pairscore(path: str) -> PairScorePolicy:
    """The rule of a ``cem.json`` written by :func:`save_result` (clear errors for a wrong file)."""
    try:
        with open(path) as f:
            doc = json.load(f)
    except OSError as e:
        raise ValueError(f"pair-score weights file {path!r}: {e.strerror}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"pair-score weights file {path!r} is not JSON: {e}") from None
    if not isinstance(doc, dict) or "weights" not in doc:
        raise ValueError(f"pair-score weights file {path!r} has no 'weights' (is it the cem.json of mrta cem?)")
    if list(doc.get("features", FEATURES)) != list(FEATURES):
        raise ValueError(f"pair-score weights file {path!r} is for features {doc.get('features')}, "
                         f"this code uses {list(FEATURES)}")
    return PairScorePolicy(doc["weights"])


def save_result(result: dict, out_dir: str) -> str:
    """Write ``cem.json`` into ``out_dir``; returns its path."""
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, "cem.json")
    with open(path, "w") as f:
        json.dump(result, f, indent=1)
    return path


__all__ = ["FEATURES", "pair_features", "chain_distance", "PairScorePolicy", "CEMConfig", "cem_search",
           "mean_cost", "episode_cost", "save_result", "load_pairscore"]
