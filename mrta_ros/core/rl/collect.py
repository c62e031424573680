"""Training rollouts as independent jobs, run in this process or in several worker processes.

One job = one training episode: the scenario (dist, tasks, robots, seed), the acting networks
(:class:`~mrta_ros.core.rl.networks.NumpyNet` copies, taking raw features), which agent
learns, and the seed of the episode's own sampling generator
``np.random.default_rng([run seed, episode, 17])``. A job's result depends on the job alone,
so ``Collector(workers=N).run(jobs)`` returns exactly what ``Collector(workers=1)`` returns,
in job order, for any N (tested in test_ppo_scratch.py).

Per decision of the learning agent the job records its raw network inputs, action, log-prob,
the reward (``"step"``: the paper's -(TRTO + alpha TTGT) of the pair; ``"increment"``: the
cost the decision causes from then on, rewards.py), the epoch time [s] and the critic's global
features (critic.py). Values are computed afterwards in the trainer, in one batch.
"""
from __future__ import annotations

import multiprocessing as mp
from dataclasses import dataclass
from typing import Any, Dict, List, Optional

import numpy as np

from ..config import ModelConfig
from ..env import DispatchEnv
from ..scenario import generate_scenario
from .critic import global_features
from .features import FeatureSpec, executor_inputs, planner_inputs
from .rewards import IncrementReward

EPISODE_RNG_TAG = 17


@dataclass
class EpisodeJob:
    """Everything one training episode depends on."""

    nets: Dict[str, Any]          # {"planner": NumpyNet, "executor": NumpyNet} (raw-feature inputs)
    spec: FeatureSpec
    model: ModelConfig
    dist: str
    n_tasks: int
    n_robots: int
    scenario_seed: int
    learner: str                  # "planner" | "executor"
    run_seed: int
    episode: int
    frozen_greedy: bool = True
    reward: str = "step"          # step | increment


def run_job(job: EpisodeJob) -> Dict[str, Any]:
    """Roll one episode out; returns the learner's trajectory and ``env.summary()``."""
    from .train import choose  # the one sampling rule (inverse CDF, one rng.random() per draw)

    rng = np.random.default_rng([int(job.run_seed), int(job.episode), EPISODE_RNG_TAG])
    sc = generate_scenario(dist=job.dist, n_tasks=job.n_tasks, n_robots=job.n_robots, seed=job.scenario_seed)
    env = DispatchEnv(sc, job.model)
    inc = IncrementReward(env) if job.reward == "increment" else None
    out: Dict[str, List] = {"inputs": [], "actions": [], "logps": [], "rewards": [], "times": [], "globs": []}
    obs = env.reset()
    nets = job.nets
    while obs is not None:
        glob = global_features(env)
        t_now = float(env.now)
        p_in = planner_inputs(obs, job.spec).as_dict()
        logits, _ = nets["planner"].logits_value(p_in)
        slot, lp_p = choose(logits, greedy=(job.learner != "planner") and job.frozen_greedy, rng=rng)
        e_in = executor_inputs(obs, slot, job.spec).as_dict()
        logits, _ = nets["executor"].logits_value(e_in)
        robot, lp_e = choose(logits, greedy=(job.learner != "executor") and job.frozen_greedy, rng=rng)
        obs, reward, _info = env.step(slot, robot)
        if inc is not None:
            reward = inc.after_step()
        if job.learner == "planner":
            out["inputs"].append(p_in)
            out["actions"].append(slot)
            out["logps"].append(lp_p)
        else:
            out["inputs"].append(e_in)
            out["actions"].append(robot)
            out["logps"].append(lp_e)
        out["rewards"].append(float(reward))
        out["times"].append(t_now)
        out["globs"].append(glob)
    out["summary"] = env.summary()
    return out


def step_discounts(times: List[float], gamma: float, gamma_per_s: float) -> np.ndarray:
    """Discount from each decision to the next of one episode: gamma (per decision) or, if
    gamma_per_s > 0, gamma_per_s ** (t_{k+1} - t_k) (semi-Markov); the last entry (no next
    decision) is the same rule with dt = 0, and GAE never uses it (done)."""
    t = np.asarray(times, dtype=np.float64)
    if gamma_per_s <= 0:
        return np.full(len(t), float(gamma))
    dt = np.append(np.diff(t), 0.0) if len(t) else t
    return np.power(float(gamma_per_s), dt)


class Collector:
    """Runs episode jobs in this process (workers=1) or in a pool of forked worker processes."""

    def __init__(self, workers: int = 1):
        if not (isinstance(workers, int) and workers >= 1):
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        self.workers = workers
        self._pool: Optional[Any] = None

    def run(self, jobs: List[EpisodeJob]) -> List[Dict[str, Any]]:
        """The jobs' results in job order."""
        if self.workers == 1 or len(jobs) <= 1:
            return [run_job(j) for j in jobs]
        if self._pool is None:
            # fork: the workers run numpy only (no torch call), so forking a torch process is safe
            self._pool = mp.get_context("fork").Pool(self.workers)
        return self._pool.map(run_job, jobs, chunksize=1)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool.join()
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


__all__ = ["EpisodeJob", "run_job", "Collector", "step_discounts", "EPISODE_RNG_TAG"]
