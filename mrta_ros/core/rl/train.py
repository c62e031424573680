"""MRTAgent training: PPO with the planner and executor alternating (the paper's schedule).

One straight training loop (CleanRL's ppo.py shape, as a function so it is testable)::

    seeding block (python, numpy, torch), torch.set_num_threads(cfg.torch_threads)
    nets  = build_networks(FeatureSpec(cfg.layout))      or the nets of cfg.init_checkpoint
    [optional] behaviour cloning of a teacher (cfg.bc_teacher: bfo | matching | fifo | rollout | pairscore | plan),
               then cfg.bc_dagger_rounds DAgger rounds (student acts, teacher labels)
    for block b in 0 .. n_blocks-1:
        learner = the agent whose turn it is (alternating, cfg.first_agent first;
                  only the executor when cfg.train_agents == "executor")
        for each of cfg.block_episodes episodes:
            scenario = generate_scenario(dist, n_tasks, n_robots, seed = scenario_seed(run seed, episode))
            roll it out: the learner *samples* its actions (and records inputs, action,
            log-prob, value); the frozen agent acts greedily (cfg.frozen_greedy) or samples
            rewards r_t = -(TRTO_t + alpha * TTGT_t) of the committed pair, x cfg.reward_scale
            GAE(gamma, lambda) over the episode (it ends the rollout: no bootstrap)
            ppo_update on the learner only (epochs x minibatches, Adam)
        validation: both agents greedy on cfg.val_episodes fixed scenarios
    save RUN_DIR/model.pt (the best-validated or the last weights, cfg.keep)

Choices (SPEC leaves them open):

* **Frozen agent acts greedily.** While one agent learns, the other takes its
  most probable action, so the learner adapts to the partner it will be
  deployed with (greedy, as ``MRTAgentPolicy(deterministic=True)``), and its
  advantage estimates are not blurred by the partner's sampling noise.
* **One PPO update per episode** (the rollout is the episode's 505 decisions
  of the learning agent, ``update_epochs`` passes of minibatches of 32).
* **Reward scale 0.01**: step costs are O(10..100) (metres + seconds); the
  value head predicts returns of scaled rewards. Advantages are normalised
  per minibatch (``norm_adv``).
* **Scenario seeds**: episode k of run seed s uses scenario seed
  ``1_000_000 + 10_000 s + k`` (recorded per row of log.csv); behaviour-cloning
  episodes use ``2_000_000 + 10_000 s + k``; validation ``20_000 + i``. None of
  them meets the held-out evaluation set 10_000..10_009 used in docs/training.md.

Rollouts run the networks through their numpy copies (:class:`NumpyNet`,
same float32 equations) because a single-observation torch forward costs
~0.3 ms of operator overhead; log-probabilities are recomputed by torch in
the PPO update, and the ratio starts at 1 up to float rounding.

Outputs in RUN_DIR: ``config.json``, ``log.csv`` (one row per PPO update with the
standard keys), ``val.csv`` (per validation), ``model.pt`` (and ``last.pt``),
TensorBoard event files when ``torch.utils.tensorboard`` imports.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import random
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import torch

from ..config import ConfigError, ModelConfig, dataclass_from_params, load_model_config, read_ros_parameters
from ..env import DispatchEnv
from ..scenario import generate_scenario
from .checkpoint import load_checkpoint, save_checkpoint
from .collect import Collector, EpisodeJob, step_discounts
from .critic import build_critics
from .features import LAYOUTS, FeatureSpec, collate, executor_inputs, planner_inputs
from .networks import MASKED_LOGIT, ExecutorNet, NumpyNet, PlannerNet, build_networks
from .normalise import ObsNormaliser, ReturnNormaliser, fold
from .normalise import apply as apply_norm
from .ppo import PPOConfig, RolloutBuffer, ppo_update

AGENTS = ("planner", "executor")
TRAIN_SEED_BASE = 1_000_000
BC_SEED_BASE = 2_000_000
VAL_SEED_BASE = 20_000
NORM_SEED_BASE = 2_500_000
NORM_WARMUP_EPISODES = 2
SEED_STRIDE = 10_000
LOG_KEYS = ("global_step", "episode", "block", "agent", "scenario_seed", "charts/episode_cost",
            "charts/episode_trto", "charts/episode_ttgt", "charts/SPS", "charts/learning_rate",
            "losses/pg_loss", "losses/v_loss", "losses/entropy", "losses/approx_kl", "losses/clipfrac",
            "losses/explained_variance", "losses/grad_norm")


@dataclass
class TrainConfig:
    """Everything one training run depends on (with the run seed). Defaults = the paper's recipe."""

    # --- the problem the agents train on
    dist: str = "gaussian"          # arrival distribution of the training scenarios: gaussian | uniform
    n_tasks: int = 505              # tasks per episode (paper 505)
    n_robots: int = 10              # robots per episode (paper 10; 30 for the executor retraining)
    la_length: int = 5              # look-ahead L (overrides the model YAML)
    model_config: str = ""          # model YAML path ('' = the shipped config/model.yaml)
    # --- the schedule
    n_blocks: int = 24              # alternation blocks (paper 24); 0 = behaviour cloning only
    block_episodes: int = 40        # episodes per block (paper 40); one PPO update per episode
    first_agent: str = "executor"   # which agent learns in block 0: planner | executor
    train_agents: str = "both"      # both (alternate) | executor | planner (the other frozen throughout: from
                                    #   init_checkpoint, or from behaviour cloning)
    frozen_greedy: bool = True      # the frozen agent takes its argmax action (False: it samples)
    # --- features and networks
    layout: str = "paper"           # feature layout: paper (6 task / 4 robot features) | pair (+ pair features) | pair3 (+ top-3 robots per task)
    time_scale_s: float = 100.0     # time features are divided by this [s]
    embed_dim: int = 16             # entity embedding width (paper 16)
    pool: str = "sum"               # attention pooling: sum (paper) | mean
    # --- PPO (paper values where stated; see PPOConfig)
    lr: float = 3e-4                # Adam learning rate (paper 3e-4)
    gamma: float = 0.99             # discount per decision (paper 0.99)
    gae_lambda: float = 0.95        # GAE lambda (paper 0.95)
    ent_coef: float = 0.001         # entropy coefficient (paper 0.001)
    vf_coef: float = 0.0002         # value-loss coefficient (paper 0.0002)
    minibatch_size: int = 32        # samples per gradient step (paper 32)
    clip: float = 0.2               # surrogate clip epsilon (PFRL default)
    update_epochs: int = 4          # passes over each episode's rollout
    max_grad_norm: float = 0.5      # global gradient-norm clip
    norm_adv: bool = True           # normalise advantages per minibatch
    reward_scale: float = 0.01      # reward multiplier before GAE (costs are O(10-100) m + s)
    target_kl: float = 0.0          # stop an update's epochs once mean approx_kl exceeds this (0 = never)
    # --- behaviour-cloning warm start (not in the paper)
    bc_teacher: str = ""            # "" (none) | bfo | matching | fifo | rollout (teacher.py) | pairscore (pairscore.py)
    bc_episodes: int = 0            # teacher episodes collected for cloning
    bc_epochs: int = 8              # passes over the cloning data
    bc_lr: float = 1e-3             # Adam learning rate of the cloning phase
    bc_minibatch: int = 128         # cloning minibatch size
    bc_value_coef: float = 0.5      # weight of the value regression (teacher's discounted scaled returns)
    bc_dagger_rounds: int = 0       # DAgger rounds after cloning: the student acts, the teacher labels, refit
    bc_dagger_episodes: int = 0     # student episodes per DAgger round
    bc_soft_tau: float = 0.0        # > 0 (teachers rollout | plan): planner target = softmax(-J / tau) over
                                    #   LA slots from the teacher's per-candidate costs J [m + s]; 0 = argmax
    bc_loss: str = "ce"             # ce: cross-entropy to the (soft) targets | regret (needs bc_soft_tau > 0):
                                    #   the student's expected regret E_pi[J_s - J_min] / tau (near-ties cost nothing)
    bc_soft_exec: bool = False      # soft targets (DAgger rounds): slot s costs J(s, r_s), r_s the student
                                    #   executor's greedy robot for s (unscored pairs: regret = worst)
    bc_student_init: bool = False   # with init_checkpoint: the first teacher episodes are already DAgger
                                    #   (the checkpoint's nets act, the teacher labels their states)
    bc_val_rounds: bool = False     # validate the greedy nets before cloning (with init_checkpoint) and after
                                    #   every fit (the first and each DAgger round); keep best then picks
                                    #   the best of these (the start itself when no round beats it)
    # --- the planning teacher (bc_teacher: plan; mrta_ros/core/plan/planner.py)
    plan_options: str = "budget_ms=10"  # PlanConfig.parse options of the teacher (work mode: deterministic)
    bc_cache: str = ""              # pickle of the first cloning episodes' labels: written once, reused
                                    #   by runs with the same key (refits without relabelling)
    # --- the rollout teacher (bc_teacher: rollout; mrta_ros/core/rl/teacher.py)
    teacher_base: str = "matching"  # base policy of the rollouts: matching | bfo | student (the nets being
                                    #   trained, greedy; candidates: each slot with the student executor's robot;
                                    #   with bc_teacher plan: plan scores those pairs, set_student)
    teacher_k: int = 4              # candidate pairs evaluated per decision
    teacher_horizon: int = 10       # base-policy decisions rolled out after each candidate
    teacher_future: str = "resample"  # resample (deployable: future arrivals redrawn) | scenario (privileged)
    teacher_samples: int = 1        # resampled futures per decision
    # --- the pair-score teacher (bc_teacher: pairscore; weights from `mrta cem`, pairscore.FEATURES order)
    pairscore_weights: tuple = ()   # trto, delay, wait, regret, od, chain
    # --- learning from scratch that works (issue 12 part 2; defaults = the paper's choices)
    reward: str = "step"            # step (paper: -(TRTO + alpha TTGT) of the pair) | increment (rewards.py)
    critic: str = "shared"          # shared (paper: the agent's value head, vf_coef) | separate (critic.py)
    critic_lr: float = 1e-3         # Adam learning rate of a separate critic
    critic_embed: int = 32          # a separate critic's entity embedding width
    critic_hidden: int = 64         # a separate critic's head width
    gamma_per_s: float = 0.0        # > 0: semi-Markov discount gamma_per_s ** dt [dt in s] (replaces gamma)
    obs_norm: bool = False          # running observation normalisation (folded into the saved weights)
    reward_norm: bool = False       # rewards / running std of the discounted return (replaces reward_scale)
    episodes_per_update: int = 1    # episodes collected with one policy before each PPO update
    workers: int = 1                # processes rolling those episodes out (same result for any count)
    # --- initialisation from a checkpoint (e.g. the 30-robot executor retraining)
    init_checkpoint: str = ""       # '' = fresh nets; else nets + feature spec from this path or shipped name
    init_layout: str = ""           # with init_checkpoint: widen its nets to this feature layout, whose features
                                    #   extend the checkpoint's (e.g. rel -> buf): the new inputs get zero
                                    #   weights, so training starts from exactly the checkpoint's decisions
    critic_warmup_updates: int = 0  # the first K updates of each agent train only its separate critic
                                    #   (policy learning rate 0): a fresh critic fitted before it steers
    lr_decay: bool = False          # policy learning rate decays linearly from lr to 0 over each agent's
                                    #   updates after its critic warm-up: lr_k = lr (1 - k / K)
    # --- validation and which weights are kept
    val_episodes: int = 4           # greedy validation scenarios (seeds 20_000 + i) after each block
    keep: str = "last"              # model.pt holds: last (final weights) | best (lowest validation cost)
    # --- run
    seed: int = 0                   # run seed (python, numpy, torch, network init, scenario seeds)
    torch_threads: int = 1          # torch.set_num_threads
    progress: bool = True           # tqdm bar on stderr

    def __post_init__(self):
        choices = {"dist": ("gaussian", "uniform"), "first_agent": AGENTS,
                   "train_agents": ("both",) + AGENTS, "layout": LAYOUTS, "pool": ("sum", "mean"),
                   "bc_teacher": ("", "bfo", "matching", "fifo", "rollout", "pairscore", "plan"), "keep": ("last", "best"),
                   "bc_loss": ("ce", "regret"), "teacher_base": ("matching", "bfo", "student"),
                   "teacher_future": ("resample", "scenario"),
                   "reward": ("step", "increment"), "critic": ("shared", "separate")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ConfigError(f"train parameter {name}={getattr(self, name)!r} must be one of {allowed}")
        for name in ("n_tasks", "n_robots", "la_length", "block_episodes", "embed_dim",
                     "minibatch_size", "update_epochs", "bc_epochs", "bc_minibatch", "torch_threads",
                     "critic_embed", "critic_hidden", "episodes_per_update", "workers"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ConfigError(f"train parameter {name}={v!r} must be an integer >= 1")
        for name in ("n_blocks", "bc_episodes", "val_episodes", "bc_dagger_rounds", "bc_dagger_episodes",
                     "teacher_horizon"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
                raise ConfigError(f"train parameter {name}={v!r} must be an integer >= 0")
        if self.init_layout and (self.init_layout not in LAYOUTS or not self.init_checkpoint):
            raise ConfigError(f"train parameter init_layout={self.init_layout!r} must be one of {LAYOUTS} "
                              "and needs init_checkpoint (the nets it widens)")
        if not (isinstance(self.critic_warmup_updates, int) and self.critic_warmup_updates >= 0):
            raise ConfigError(f"train parameter critic_warmup_updates={self.critic_warmup_updates!r} "
                              "must be an integer >= 0")
        if self.critic_warmup_updates and self.critic != "separate":
            raise ConfigError("train parameter critic_warmup_updates needs critic: separate")
        if self.train_agents != "both" and not (self.init_checkpoint or self.bc_teacher):
            raise ConfigError(f"train parameter train_agents={self.train_agents!r} keeps the other agent frozen, "
                              "so it needs init_checkpoint (mrta train --init CHECKPOINT) or bc_teacher")
        for name in ("teacher_k", "teacher_samples"):
            if getattr(self, name) < 1:
                raise ConfigError(f"train parameter {name}={getattr(self, name)!r} must be >= 1")
        if self.bc_dagger_rounds and (self.bc_dagger_episodes < 1 or not self.bc_teacher):
            raise ConfigError("train parameter bc_dagger_rounds > 0 needs bc_teacher and bc_dagger_episodes >= 1")
        if self.bc_teacher == "pairscore":
            from .pairscore import check_weights
            try:
                w = check_weights(self.pairscore_weights, "train parameter pairscore_weights")
            except ValueError as exc:
                raise ConfigError(f"{exc}; e.g. the weights of `mrta cem`") from None
            object.__setattr__(self, "pairscore_weights", w)
        if self.bc_teacher == "plan":
            from ..plan.planner import PlanConfig
            try:
                PlanConfig.parse(self.plan_options)
            except ValueError as exc:
                raise ConfigError(f"train parameter plan_options={self.plan_options!r}: {exc}") from None
        if not (isinstance(self.bc_soft_tau, (int, float)) and math.isfinite(self.bc_soft_tau)
                and self.bc_soft_tau >= 0):
            raise ConfigError(f"train parameter bc_soft_tau={self.bc_soft_tau!r} must be a number >= 0")
        if self.bc_soft_tau > 0 and self.bc_teacher not in ("rollout", "plan"):
            raise ConfigError(f"train parameter bc_soft_tau > 0 needs a teacher with per-candidate costs "
                              f"(rollout | plan), got bc_teacher={self.bc_teacher!r}")
        if self.bc_loss == "regret" and not self.bc_soft_tau > 0:
            raise ConfigError("train parameter bc_loss='regret' needs bc_soft_tau > 0 (the candidates' costs)")
        if self.bc_student_init and not self.init_checkpoint:
            raise ConfigError("train parameter bc_student_init needs init_checkpoint (the nets that act)")
        if self.bc_teacher and self.bc_episodes < 1:
            raise ConfigError(f"train parameter bc_teacher={self.bc_teacher!r} needs bc_episodes >= 1")
        if not (isinstance(self.gamma_per_s, (int, float)) and 0.0 <= self.gamma_per_s <= 1.0):
            raise ConfigError(f"train parameter gamma_per_s={self.gamma_per_s!r} must be in [0, 1] (0 = off)")
        for name in ("lr", "time_scale_s", "reward_scale", "bc_lr", "clip", "max_grad_norm", "critic_lr"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"train parameter {name}={v!r} must be a positive number")

    @property
    def episodes(self) -> int:
        """Total PPO episodes (n_blocks x block_episodes)."""
        return self.n_blocks * self.block_episodes

    def ppo(self) -> PPOConfig:
        """The PPO hyper-parameters as the helpers in ppo.py take them."""
        return PPOConfig(lr=self.lr, gamma=self.gamma, gae_lambda=self.gae_lambda, ent_coef=self.ent_coef,
                         vf_coef=self.vf_coef, minibatch_size=self.minibatch_size, clip=self.clip,
                         update_epochs=self.update_epochs, max_grad_norm=self.max_grad_norm,
                         norm_adv=self.norm_adv, reward_scale=self.reward_scale,
                         target_kl=self.target_kl if self.target_kl > 0 else None)

    def model(self) -> ModelConfig:
        """The dispatch model: the model YAML with la_length overridden."""
        return load_model_config(self.model_config or None, la_length=self.la_length)


def load_train_config(path: str, **overrides: Any) -> TrainConfig:
    """A TrainConfig from a ROS 2 style YAML file (``/**: ros__parameters:``) plus overrides."""
    params = read_ros_parameters(path)
    params.update({k: v for k, v in overrides.items() if v is not None})
    return dataclass_from_params(TrainConfig, params, source=path)


def scenario_seed(run_seed: int, episode: int, base: int = TRAIN_SEED_BASE) -> int:
    """Scenario seed of episode ``episode`` of run ``run_seed``: base + 10_000 run_seed + episode."""
    if not 0 <= episode < SEED_STRIDE:
        raise ValueError(f"episode index {episode} outside [0, {SEED_STRIDE})")
    return int(base + SEED_STRIDE * int(run_seed) + int(episode))


def policy_lr(cfg: TrainConfig, k: int, total: int) -> float:
    """Policy learning rate of an agent's update k (0-based) of its ``total`` updates.

    0 during the critic warm-up (k < W = cfg.critic_warmup_updates); then cfg.lr, or with
    cfg.lr_decay the linear decay lr (1 - (k - W) / (total - W)), which starts at lr and is
    lr / (total - W) at the last update.
    """
    w = cfg.critic_warmup_updates
    if k < w:
        return 0.0
    if not cfg.lr_decay:
        return float(cfg.lr)
    return float(cfg.lr) * (1.0 - (k - w) / max(1, total - w))


def schedule(cfg: TrainConfig) -> List[str]:
    """The learning agent of each block: alternating from cfg.first_agent, or one agent throughout."""
    if cfg.train_agents != "both":
        return [cfg.train_agents] * cfg.n_blocks
    k = AGENTS.index(cfg.first_agent)
    return [AGENTS[(k + b) % 2] for b in range(cfg.n_blocks)]


# --------------------------------------------------------------------------- acting

def choose(logits: np.ndarray, greedy: bool, rng: np.random.Generator) -> Tuple[int, float]:
    """Action and its log-probability under softmax(logits) restricted to valid candidates.

    log p_a = z_a - logsumexp(z) over valid a (invalid: logit <= MASKED_LOGIT / 2, probability 0).
    Greedy: argmax (lowest index on ties); else a draw by inverse CDF with one ``rng.random()``.
    """
    z = np.asarray(logits, dtype=np.float64)
    valid = z > 0.5 * MASKED_LOGIT
    z = np.where(valid, z, -np.inf)
    m = z.max()
    p = np.exp(z - m)
    total = p.sum()
    if greedy:
        a = int(np.argmax(z))
    else:
        a = int(np.searchsorted(np.cumsum(p), rng.random() * total, side="right"))
        a = min(a, len(z) - 1)
        while not valid[a]:  # float edge: land on the last valid candidate
            a -= 1
    return a, float(z[a] - m - math.log(total))


def rollout(env: DispatchEnv, nets: Dict[str, NumpyNet], spec: FeatureSpec, learner: Optional[str],
            rng: np.random.Generator, frozen_greedy: bool = True,
            buffer: Optional[RolloutBuffer] = None) -> dict:
    """Run one episode; the ``learner`` (or nobody: None = both greedy) samples and is recorded.

    Each committed pair adds (inputs, action, logp, value, reward, done) of the learner to
    ``buffer``; reward = -(TRTO + alpha TTGT) raw (scaled in buffer.finish). Returns env.summary().
    """
    obs = env.reset()
    while obs is not None:
        p_in = planner_inputs(obs, spec).as_dict()
        logits, v_p = nets["planner"].logits_value(p_in)
        slot, lp_p = choose(logits, greedy=(learner != "planner") and (frozen_greedy or learner is None), rng=rng)
        e_in = executor_inputs(obs, slot, spec).as_dict()
        logits, v_e = nets["executor"].logits_value(e_in)
        robot, lp_e = choose(logits, greedy=(learner != "executor") and (frozen_greedy or learner is None),
                             rng=rng)
        obs, reward, _info = env.step(slot, robot)
        if buffer is not None and learner is not None:
            if learner == "planner":
                buffer.add(p_in, slot, lp_p, v_p, reward, obs is None)
            else:
                buffer.add(e_in, robot, lp_e, v_e, reward, obs is None)
    return env.summary()


def evaluate_greedy(nets: Dict[str, NumpyNet], spec: FeatureSpec, cfg: TrainConfig, model: ModelConfig,
                    seeds) -> float:
    """Mean episode cost of both agents greedy on scenarios ``seeds`` (cfg's dist, tasks, robots)."""
    costs = []
    rng = np.random.default_rng(0)  # unused by greedy acting
    for s in seeds:
        sc = generate_scenario(dist=cfg.dist, n_tasks=cfg.n_tasks, n_robots=cfg.n_robots, seed=int(s))
        costs.append(rollout(DispatchEnv(sc, model), nets, spec, None, rng)["cost"])
    return float(np.mean(costs)) if costs else float("nan")


# --------------------------------------------------------------------------- behaviour cloning

def make_teacher(cfg: TrainConfig):
    """The cloning teacher of ``cfg``: a baseline, the rollout teacher (teacher.py), the rule, or ``plan``."""
    if cfg.bc_teacher == "rollout":
        from .teacher import RolloutTeacher, TeacherConfig

        base = "bfo" if cfg.teacher_base == "student" else cfg.teacher_base  # student: set by set_student
        return RolloutTeacher(TeacherConfig(base=base, k=cfg.teacher_k, horizon=cfg.teacher_horizon,
                                            future=cfg.teacher_future, n_samples=cfg.teacher_samples,
                                            dist=cfg.dist, seed=cfg.seed))
    if cfg.bc_teacher == "plan":
        from ..plan.planner import PlanConfig, PlanPolicy

        return PlanPolicy(PlanConfig.parse(cfg.plan_options))
    if cfg.bc_teacher == "pairscore":
        from .pairscore import PairScorePolicy

        return PairScorePolicy(cfg.pairscore_weights)
    from ..policies import BASELINES  # bc_teacher is validated against these names + rollout, pairscore

    return BASELINES[cfg.bc_teacher]()


def teacher_candidate_costs(teacher) -> Optional[Tuple[list, np.ndarray]]:
    """(candidate pairs, their costs J [m + s]) of the teacher's last decision, or None.

    RolloutTeacher: its rollout costs. PlanPolicy: J2 (nested rollout) where level 2 scored
    the candidate, else J1 (BFO rollout to the end of the known work); the committed pair is
    given the lowest J, so the soft target's mode is the teacher's choice.
    """
    last = getattr(teacher, "last", None)
    if not last or not len(last[0]):
        return None
    if len(last) == 2:  # RolloutTeacher: (cands, J)
        cands, j = last
        j = np.asarray(j, dtype=np.float64)
        return (list(cands), j) if len(j) == len(cands) else None
    cands, j1, j2 = last  # PlanPolicy: (cands, J1, J2)
    j = np.where(np.isfinite(j2), j2, j1).astype(np.float64)
    best = getattr(teacher, "_cache", None)
    if best is not None and best[1] in cands:
        k = cands.index(best[1])
        j[k] = min(j[k], float(j.min()))
    return list(cands), j


class GreedyNets:
    """The networks as a greedy policy (choose_task / choose_robot), from their numpy copies."""

    def __init__(self, nets: Dict[str, NumpyNet], spec: FeatureSpec):
        self.nets, self.spec = nets, spec
        self._rng = np.random.default_rng(0)  # unused by greedy acting

    def choose_task(self, obs) -> int:
        return choose(self.nets["planner"].logits_value(planner_inputs(obs, self.spec).as_dict())[0], True,
                      self._rng)[0]

    def choose_robot(self, obs, slot: int) -> int:
        return choose(self.nets["executor"].logits_value(executor_inputs(obs, slot, self.spec).as_dict())[0],
                      True, self._rng)[0]

    def slot_pairs(self, obs) -> List[Tuple[int, int]]:
        """Every feasible slot with this executor's robot for it, the planner's choice first."""
        first = self.choose_task(obs)
        slots = [first] + [s for s in range(len(obs.task_mask)) if s != first]
        return [(s, self.choose_robot(obs, s)) for s in slots if obs.task_mask[s] and obs.elig[s].any()]


def set_student(teacher, cfg: TrainConfig, nets: Dict[str, NumpyNet], spec: FeatureSpec) -> None:
    """teacher_base "student": the rollout teacher rolls the student out and scores each slot
    with the student executor's robot (one step of policy improvement over the student); the
    plan teacher scores the same pairs (each feasible slot with the student executor's robot)
    instead of its own root candidates, with its own continuation (BFO / nested, over its window),
    so a slot's cost is that of the robot the student would really send."""
    if cfg.teacher_base != "student" or cfg.bc_teacher not in ("rollout", "plan"):
        return
    pol = GreedyNets(nets, spec)
    if cfg.bc_teacher == "rollout":
        teacher._base = pol
    teacher.candidates = pol.slot_pairs


def collect_teacher_data(teacher, spec: FeatureSpec, cfg: TrainConfig, model: ModelConfig, seeds,
                         student: Optional[Dict[str, NumpyNet]] = None, tick=None,
                         soft: Optional[list] = None):
    """Teacher-labelled samples on scenarios ``seeds``: (inputs, actions, discounted returns).

    Without ``student`` the teacher acts (plain cloning); with it the student acts greedily and
    the teacher only labels the states the student visits (DAgger). Per epoch one planner sample
    (the teacher's slot) and one executor sample (the teacher's robot for the teacher's slot).
    Returns use the actor's rewards: G_t = sum_k gamma^k reward_scale r_{t+k}.
    With ``soft`` (a list) and cfg.bc_soft_tau > 0, one planner target per sample is appended to
    it: :func:`teacher.soft_slot_target` of the teacher's candidate costs (one-hot on the
    teacher's slot when it has none).
    """
    from .teacher import soft_slot_target
    data = {"planner": [], "executor": []}
    actions = {"planner": [], "executor": []}
    returns: List[np.ndarray] = []
    rng = np.random.default_rng(0)  # unused by greedy acting
    for seed in seeds:
        sc = generate_scenario(dist=cfg.dist, n_tasks=cfg.n_tasks, n_robots=cfg.n_robots, seed=int(seed))
        env = DispatchEnv(sc, model)
        if hasattr(teacher, "attach"):
            teacher.attach(env)
        obs = env.reset()
        rewards = []
        while obs is not None:
            slot = teacher.choose_task(obs)
            robot = teacher.choose_robot(obs, slot)
            p_in = planner_inputs(obs, spec).as_dict()
            data["planner"].append(p_in)
            data["executor"].append(executor_inputs(obs, slot, spec).as_dict())
            actions["planner"].append(slot)
            actions["executor"].append(robot)
            if soft is not None and cfg.bc_soft_tau > 0:
                jc = teacher_candidate_costs(teacher)
                n_slots = len(obs.task_mask)
                if jc is not None and cfg.bc_soft_exec and student is not None:
                    own = []
                    for s_ in range(n_slots):
                        if obs.task_mask[s_] and obs.elig[s_].any():
                            e_s = executor_inputs(obs, s_, spec).as_dict()
                            r_s, _ = choose(student["executor"].logits_value(e_s)[0], greedy=True, rng=rng)
                            if (s_, r_s) in jc[0]:
                                own.append(((s_, r_s), jc[1][jc[0].index((s_, r_s))]))
                    if own:
                        jc = ([c for c, _ in own], np.array([j for _, j in own]))
                if jc is None:
                    p = np.zeros(n_slots)
                    p[slot] = 1.0
                else:
                    p = soft_slot_target(jc[0], jc[1], n_slots, cfg.bc_soft_tau)
                soft.append(p)
            if student is not None:
                slot, _ = choose(student["planner"].logits_value(p_in)[0], greedy=True, rng=rng)
                e_in = executor_inputs(obs, slot, spec).as_dict()
                robot, _ = choose(student["executor"].logits_value(e_in)[0], greedy=True, rng=rng)
            obs, reward, _ = env.step(slot, robot)
            rewards.append(reward * cfg.reward_scale)
        g, acc = np.zeros(len(rewards)), 0.0
        for t in range(len(rewards) - 1, -1, -1):
            acc = rewards[t] + cfg.gamma * acc
            g[t] = acc
        returns.append(g)
        if tick is not None:
            tick()
    return data, actions, returns


def _fit(nets: Dict[str, Any], data, actions, returns, cfg: TrainConfig, rng: np.random.Generator,
         agents, soft: Optional[Dict[str, list]] = None, tick=None) -> Dict[str, float]:
    """cfg.bc_epochs passes of cross-entropy + value regression (see :func:`behaviour_clone`).

    ``soft[name]``, if given, holds one target distribution over the candidates per sample
    (same candidate count for all samples): the loss is then -sum_c p_c log pi_c instead of
    -log pi_a (agreement is still measured against ``actions``). With cfg.bc_loss "regret" the
    targets p_c = exp(-(J_c - J_min) / tau) / Z are turned back into regrets
    rho_c = (J_c - J_min) / tau = log(p_max / p_c) (candidates the teacher did not score get the
    sample's largest rho) and the loss is the student's expected regret sum_c pi_c rho_c: a
    decision whose candidates cost the same gives no gradient, so the student keeps its own
    preference there instead of being pulled to a near-arbitrary argmax.
    """
    ret = torch.as_tensor(np.concatenate(returns), dtype=torch.float32)
    stats = {}
    for name, net in nets.items():
        if name not in agents:
            continue
        x = collate(data[name])
        a = torch.as_tensor(actions[name], dtype=torch.long)
        p_soft = None
        if soft is not None and soft.get(name) is not None:
            p_soft = torch.as_tensor(np.stack(soft[name]), dtype=torch.float32)
        opt = torch.optim.Adam(net.parameters(), lr=cfg.bc_lr)
        net.train()
        n = len(a)
        for _epoch in range(cfg.bc_epochs):
            ce_sum, agree, seen = 0.0, 0, 0
            for idx in np.array_split(rng.permutation(n), max(1, n // cfg.bc_minibatch)):
                t = torch.as_tensor(idx, dtype=torch.long)
                dist, value = net(**{kk: vv[t] for kk, vv in x.items()})
                if p_soft is None:
                    ce = -dist.log_prob(a[t]).mean()
                elif cfg.bc_loss == "regret":
                    ce = (dist.probs * regret_from_soft(p_soft[t])).sum(-1).mean()
                else:
                    ce = -(p_soft[t] * dist.logits).sum(-1).mean()
                loss = ce + cfg.bc_value_coef * 0.5 * ((value - ret[t]) ** 2).mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
                opt.step()
                ce_sum += float(ce.detach()) * len(idx)
                agree += int((dist.probs.argmax(-1) == a[t]).sum())
                seen += len(idx)
            if tick is not None:
                tick()
        net.eval()
        stats[f"bc/{name}_ce"] = ce_sum / seen
        stats[f"bc/{name}_agreement"] = agree / seen
    stats["bc/samples"] = float(len(ret))
    return stats


def regret_from_soft(p: torch.Tensor) -> torch.Tensor:
    """rho = log(p_max / p) per row of soft targets p (N, C); rows' zero entries get the row's max rho."""
    pmax = p.max(-1, keepdim=True).values
    pos = p > 0
    # log difference, not log of the ratio: p can be subnormal (pmax / p overflows)
    rho = torch.where(pos, torch.log(pmax) - torch.log(torch.where(pos, p, pmax)), torch.zeros_like(p))
    worst = rho.max(-1, keepdim=True).values
    return torch.where(pos, rho, worst.expand_as(rho))


def behaviour_clone(planner, executor, spec: FeatureSpec, cfg: TrainConfig, model: ModelConfig,
                    rng: np.random.Generator, agents=AGENTS, on_fit=None) -> Dict[str, float]:
    """Warm start: fit both networks to a teacher's decisions (cross-entropy) and returns (value).

    Data: cfg.bc_episodes teacher episodes (scenario seeds 2_000_000 + 10_000 seed + k).
    Loss per agent, over minibatches of cfg.bc_minibatch::

        L = -mean log pi(a_teacher | s) + bc_value_coef * 0.5 * mean (V(s) - G)^2,
        G_t = sum_k gamma^k reward_scale * r_{t+k}   (the teacher's discounted return)

    Then cfg.bc_dagger_rounds DAgger rounds: the student (greedy) runs cfg.bc_dagger_episodes
    further scenarios (the next BC seeds), the teacher labels every state it visits, and the
    networks are refitted (cfg.bc_epochs passes, continuing from their weights) on all data so far.

    Only the networks named in ``agents`` are fitted (a frozen agent stays as it is).
    ``on_fit(name)``, if given, is called after every fit ("bc", then "dagger0", "dagger1", ...)
    with the networks as fitted so far (train() validates there with cfg.bc_val_rounds).
    Returns the final fit's mean cross-entropy and teacher-agreement per agent.
    """
    from tqdm import tqdm

    teacher = make_teacher(cfg)
    nets = {"planner": planner, "executor": executor}
    n_fit = sum(1 for a in agents if a in nets)
    # progress: teacher / DAgger episodes and fitting epochs
    bar = tqdm(total=cfg.bc_episodes + cfg.bc_dagger_rounds * cfg.bc_dagger_episodes
               + (1 + cfg.bc_dagger_rounds) * cfg.bc_epochs * n_fit,
               file=sys.stderr, disable=not cfg.progress, desc=f"cloning {cfg.bc_teacher}", unit="step",
               dynamic_ncols=True)
    tick = lambda: bar.update(1)  # noqa: E731
    seeds = [scenario_seed(cfg.seed, k, BC_SEED_BASE) for k in range(cfg.bc_episodes)]
    soft_p: Optional[list] = [] if cfg.bc_soft_tau > 0 else None
    first_student = {k: NumpyNet(v) for k, v in nets.items()} if cfg.bc_student_init else None
    set_student(teacher, cfg, {k: NumpyNet(v) for k, v in nets.items()}, spec)
    data, actions, returns = _cached_teacher_data(teacher, spec, cfg, model, seeds, first_student, tick,
                                                  soft_p)
    soft = {"planner": soft_p} if soft_p is not None else None
    stats = _fit(nets, data, actions, returns, cfg, rng, agents, soft=soft, tick=tick)
    bar.set_postfix(planner_agree=f"{stats.get('bc/planner_agreement', float('nan')):.2f}",
                    executor_agree=f"{stats.get('bc/executor_agreement', float('nan')):.2f}")
    if on_fit is not None:
        on_fit("bc")
    next_k = cfg.bc_episodes
    for r in range(cfg.bc_dagger_rounds):
        seeds = [scenario_seed(cfg.seed, next_k + j, BC_SEED_BASE) for j in range(cfg.bc_dagger_episodes)]
        next_k += cfg.bc_dagger_episodes
        student = {k: NumpyNet(v) for k, v in nets.items()}
        set_student(teacher, cfg, student, spec)
        d2, a2, r2 = collect_teacher_data(teacher, spec, cfg, model, seeds, student=student, tick=tick,
                                          soft=soft_p)
        for name in AGENTS:
            data[name] += d2[name]
            actions[name] += a2[name]
        returns += r2
        stats = _fit(nets, data, actions, returns, cfg, rng, agents, soft=soft, tick=tick)
        stats[f"bc/dagger{r}_student_agreement"] = float(np.mean(
            [s == t for s, t in zip(_student_actions(student, d2["planner"]), a2["planner"], strict=True)]))
        bar.set_postfix(planner_agree=f"{stats.get('bc/planner_agreement', float('nan')):.2f}",
                        student_agree=f"{stats[f'bc/dagger{r}_student_agreement']:.2f}")
        if on_fit is not None:
            on_fit(f"dagger{r}")
    bar.close()
    if hasattr(teacher, "stats"):
        stats.update({f"bc/teacher_{k}": float(v) for k, v in teacher.stats.items()})
    return stats


def _cached_teacher_data(teacher, spec, cfg: TrainConfig, model, seeds, student, tick, soft):
    """:func:`collect_teacher_data` of the first cloning episodes, through cfg.bc_cache if set.

    The cache file (pickle) is keyed by everything the labels depend on: teacher, its options,
    the problem, the features, the seeds, soft tau and the acting checkpoint (bc_student_init);
    a file with another key is an error, not silently reused.
    """
    key = {"bc_teacher": cfg.bc_teacher, "plan_options": cfg.plan_options, "pairscore": list(cfg.pairscore_weights),
           "teacher": [cfg.teacher_base, cfg.teacher_k, cfg.teacher_horizon, cfg.teacher_future,
                       cfg.teacher_samples], "dist": cfg.dist, "n_tasks": cfg.n_tasks, "n_robots": cfg.n_robots,
           "la_length": cfg.la_length, "model_config": cfg.model_config, "feature_spec": spec.to_dict(),
           "seeds": [int(s) for s in seeds], "soft_tau": cfg.bc_soft_tau, "soft_exec": cfg.bc_soft_exec, "reward_scale": cfg.reward_scale,
           "gamma": cfg.gamma, "student": cfg.init_checkpoint if student is not None else ""}
    if cfg.bc_cache and os.path.isfile(cfg.bc_cache):
        import pickle

        with open(cfg.bc_cache, "rb") as f:
            doc = pickle.load(f)
        if doc.get("key") != key:
            raise ConfigError(f"train parameter bc_cache={cfg.bc_cache!r} holds labels of another setting "
                              f"({doc.get('key')}); remove it or name another file")
        if soft is not None:
            soft.extend(doc["soft"])
        if tick is not None:
            for _ in seeds:
                tick()
        return doc["data"], doc["actions"], doc["returns"]
    got_soft: Optional[list] = [] if soft is not None else None
    data, actions, returns = collect_teacher_data(teacher, spec, cfg, model, seeds, student=student, tick=tick,
                                                  soft=got_soft)
    if soft is not None:
        soft.extend(got_soft)
    if cfg.bc_cache:
        import pickle

        os.makedirs(os.path.dirname(os.path.abspath(cfg.bc_cache)), exist_ok=True)
        with open(cfg.bc_cache, "wb") as f:
            pickle.dump({"key": key, "data": data, "actions": actions, "returns": returns,
                         "soft": got_soft or []}, f)
    return data, actions, returns


def _student_actions(student: Dict[str, NumpyNet], planner_inputs_list) -> List[int]:
    rng = np.random.default_rng(0)
    return [choose(student["planner"].logits_value(x)[0], greedy=True, rng=rng)[0] for x in planner_inputs_list]


# --------------------------------------------------------------------------- provenance

def git_commit() -> str:
    """HEAD of the repository holding this file, or '' when not in a git checkout."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=os.path.dirname(os.path.abspath(__file__)),
                             capture_output=True, text=True, timeout=5)
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def _tensorboard(out_dir: str):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # noqa: BLE001 - tensorboard not installed: CSV only
        return None
    return SummaryWriter(out_dir)


# --------------------------------------------------------------------------- the loop

def train(cfg: TrainConfig, out_dir: str, seed: Optional[int] = None) -> str:
    """Train MRTAgent per ``cfg``; write RUN_DIR files (module docstring); return the model.pt path."""
    if seed is not None:
        cfg = dataclasses.replace(cfg, seed=int(seed))
    os.makedirs(out_dir, exist_ok=True)
    t_start = time.time()

    # ---- seeding block
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)

    model = cfg.model()
    init_meta: Dict[str, Any] = {}
    if cfg.init_checkpoint:
        from .agent import resolve_checkpoint

        init_path = resolve_checkpoint("mrtagent", cfg.init_checkpoint)
        planner, executor, spec, _c, init_meta = load_checkpoint(init_path)
        # the checkpoint's features and architecture win; the saved config says what was used
        if cfg.init_layout and cfg.init_layout != spec.layout:
            planner, executor, spec = widen_networks(planner, executor, spec, cfg.init_layout)
        cfg = dataclasses.replace(cfg, init_checkpoint=os.path.abspath(init_path), layout=spec.layout,
                                  time_scale_s=spec.time_scale_s, embed_dim=int(planner.arch["embed_dim"]),
                                  pool=str(planner.arch["pool"]))
    else:
        spec = FeatureSpec(layout=cfg.layout, time_scale_s=cfg.time_scale_s)
        planner, executor = build_networks(spec, embed_dim=cfg.embed_dim, pool=cfg.pool, seed=cfg.seed)
    ppo_cfg = cfg.ppo()
    config_doc = {"train": asdict(cfg), "ppo": asdict(ppo_cfg), "model": model.to_dict(),
                  "feature_spec": spec.to_dict()}
    with open(os.path.join(out_dir, "config.json"), "w", encoding="utf-8") as f:
        json.dump(config_doc, f, indent=2)

    nets = {"planner": planner, "executor": executor}
    critics = build_critics(spec, cfg.critic_embed, cfg.critic_hidden, cfg.seed) if cfg.critic == "separate" else {}
    critic_opts = {k: torch.optim.Adam(v.parameters(), lr=cfg.critic_lr, eps=1e-5) for k, v in critics.items()}
    dims = {"planner": {"task_feats": spec.task_dim, "robot_feats": spec.robot_dim},
            "executor": {"chosen_task_feat": spec.task_dim, "robot_feats": spec.executor_robot_dim}}
    norms = {k: ObsNormaliser(k, dims[k]) for k in AGENTS} if cfg.obs_norm else {}
    snaps: Dict[str, Any] = {}
    ret_norm = ReturnNormaliser() if cfg.reward_norm else None

    def acting(name):
        """The numpy copy that acts: on raw features (the normaliser folded in, as it is saved)."""
        if name in snaps:
            return NumpyNet(fold(nets[name], name, snaps[name]))
        return NumpyNet(nets[name])

    def deployable():
        return {k: fold(v, k, snaps[k]) if k in snaps else v for k, v in nets.items()}

    opts = {k: torch.optim.Adam(v.parameters(), lr=cfg.lr, eps=1e-5) for k, v in nets.items()}
    val_seeds = [VAL_SEED_BASE + i for i in range(cfg.val_episodes)]
    writer = _tensorboard(out_dir)

    val_rows: List[Dict[str, Any]] = []
    best = {"cost": float("inf"), "block": None}
    curve: List[float] = []  # training episode costs so far
    block_ev: List[float] = []  # explained variance of the current block's updates
    extra = lambda: {"obs_norm": {k: n.to_dict() for k, n in norms.items()},  # noqa: E731
                     "reward_norm_scale": ret_norm.scale if ret_norm else None}

    def validate(block, agent, episode, acting_nets=None):
        if not val_seeds:
            return float("nan")
        cost = evaluate_greedy(acting_nets or np_nets, spec, cfg, model, val_seeds)
        ev = float(np.nanmean(block_ev)) if block_ev and np.isfinite(block_ev).any() else float("nan")
        val_rows.append({"block": block, "agent": agent, "episode": episode, "val_cost": cost,
                         "explained_variance": ev})
        with open(os.path.join(out_dir, "val.csv"), "w", newline="", encoding="utf-8") as vf:
            w = csv.DictWriter(vf, fieldnames=["block", "agent", "episode", "val_cost", "explained_variance"])
            w.writeheader()
            w.writerows(val_rows)
        if writer is not None:
            writer.add_scalar("charts/val_cost", cost, episode)
        if cost < best["cost"]:
            best.update(cost=cost, block=block, agent=agent)
            _save(os.path.join(out_dir, "best.pt"), deployable(), spec, config_doc,
                  _meta(cfg, init_meta, val_rows, curve, best, t_start, "best", extra=extra()))
        return cost

    bc_stats: Dict[str, float] = {}
    validated_bc = False
    if cfg.bc_teacher:
        # cloning fits the agents that will learn; with a fresh start both (the frozen one too)
        bc_agents = AGENTS if (cfg.train_agents == "both" or not cfg.init_checkpoint) else (cfg.train_agents,)
        on_fit = None
        if cfg.bc_val_rounds:
            # rows of block -1: "start" (the init checkpoint), "bc", "dagger0", ... (before any
            # normaliser exists: the nets act on raw features, as deployable() saves them)
            def on_fit(name):
                validate(-1, name, 0, {k: NumpyNet(v) for k, v in nets.items()})

            if cfg.init_checkpoint:
                on_fit("start")
        bc_stats = behaviour_clone(planner, executor, spec, cfg, model, rng, agents=bc_agents, on_fit=on_fit)
        validated_bc = cfg.bc_val_rounds
    collector = Collector(cfg.workers)

    def job(ep, learner, nets_now, base=TRAIN_SEED_BASE):
        return EpisodeJob(nets=nets_now, spec=spec, model=model, dist=cfg.dist, n_tasks=cfg.n_tasks,
                          n_robots=cfg.n_robots, scenario_seed=scenario_seed(cfg.seed, ep, base), learner=learner,
                          run_seed=cfg.seed, episode=ep, frozen_greedy=cfg.frozen_greedy, reward=cfg.reward)

    if norms:
        # the moments start from NORM_WARMUP_EPISODES episodes of the untrained agents (each agent
        # sampling in one of them), seeds 2_500_000 + 10_000 seed + k
        raw = {k: NumpyNet(v) for k, v in nets.items()}
        for k, res in enumerate(collector.run([job(k, AGENTS[k % 2], raw, NORM_SEED_BASE)
                                               for k in range(NORM_WARMUP_EPISODES)])):
            norms[AGENTS[k % 2]].update(res["inputs"])
        snaps = {k: n.snapshot() for k, n in norms.items()}
    np_nets = {k: acting(k) for k in AGENTS}
    if not (validated_bc and not norms):  # bc_val_rounds already validated these very weights
        validate(-1, "init", 0)

    from tqdm import tqdm

    bar = tqdm(total=cfg.episodes, file=sys.stderr, disable=not cfg.progress, desc="train", unit="ep",
               dynamic_ncols=True)
    log_path = os.path.join(out_dir, "log.csv")
    global_step = 0
    updates_done = {k: 0 for k in AGENTS}
    per_block = -(-cfg.block_episodes // cfg.episodes_per_update)  # updates per block (ceil)
    total_updates = {k: per_block * schedule(cfg).count(k) for k in AGENTS}
    try:
        with open(log_path, "w", newline="", encoding="utf-8") as log_file:
            log = csv.DictWriter(log_file, fieldnames=LOG_KEYS)
            log.writeheader()
            episode = 0
            for block, learner in enumerate(schedule(cfg)):
                block_ev.clear()
                done_in_block = 0
                while done_in_block < cfg.block_episodes:
                    t0 = time.perf_counter()
                    n_ep = min(cfg.episodes_per_update, cfg.block_episodes - done_in_block)
                    results = collector.run([job(episode + i, learner, np_nets) for i in range(n_ep)])
                    lr_now = policy_lr(cfg, updates_done[learner], total_updates[learner])
                    for g in opts[learner].param_groups:
                        g["lr"] = lr_now
                    stats = _update(results, learner, nets, critics, opts, critic_opts, snaps, ret_norm,
                                    ppo_cfg, cfg, rng)
                    updates_done[learner] += 1
                    if learner in norms:
                        for res in results:
                            norms[learner].update(res["inputs"])
                        snaps[learner] = norms[learner].snapshot()
                    np_nets[learner] = acting(learner)
                    block_ev.append(stats.get("explained_variance", float("nan")))
                    n_steps = sum(len(r["actions"]) for r in results)
                    sps = n_steps / max(1e-9, time.perf_counter() - t0)
                    for res in results:
                        summary = res["summary"]
                        global_step += len(res["actions"])
                        row = {"global_step": global_step, "episode": episode, "block": block, "agent": learner,
                               "scenario_seed": scenario_seed(cfg.seed, episode),
                               "charts/episode_cost": summary["cost"],
                               "charts/episode_trto": summary["trto"], "charts/episode_ttgt": summary["ttgt"],
                               "charts/SPS": sps, "charts/learning_rate": lr_now}
                        for k in ("pg_loss", "v_loss", "entropy", "approx_kl", "clipfrac", "explained_variance",
                                  "grad_norm"):
                            row[f"losses/{k}"] = stats.get(k, float("nan"))
                        log.writerow(row)
                        if writer is not None:
                            for k, v in row.items():
                                if "/" in k:
                                    writer.add_scalar(k, v, episode)
                        curve.append(summary["cost"])
                        episode += 1
                        done_in_block += 1
                        bar.update(1)
                        bar.set_postfix(agent=learner, cost=f"{summary['cost'] / 1e3:.2f}k",
                                        val=f"{val_rows[-1]['val_cost'] / 1e3:.2f}k" if val_rows else "-")
                log_file.flush()
                validate(block, learner, episode)
    finally:
        collector.close()
    bar.close()
    if writer is not None:
        writer.close()
    meta_last = _meta(cfg, init_meta, val_rows, curve, best, t_start, "last", bc_stats, extra=extra())
    last_path = os.path.join(out_dir, "last.pt")
    _save(last_path, deployable(), spec, config_doc, meta_last)
    model_path = os.path.join(out_dir, "model.pt")
    best_path = os.path.join(out_dir, "best.pt")
    if cfg.keep == "best" and os.path.isfile(best_path):
        p, e, _s, _c, m_best = load_checkpoint(best_path)
        meta = _meta(cfg, init_meta, val_rows, curve, best, t_start, "best", bc_stats,
                     extra={k: m_best.get(k) for k in ("obs_norm", "reward_norm_scale")})
        _save(model_path, {"planner": p, "executor": e}, spec, config_doc, meta)
    else:
        _save(model_path, deployable(), spec, config_doc, meta_last)
    for name, c in critics.items():  # the critics are training state, never shipped
        torch.save(c.state_dict(), os.path.join(out_dir, f"critic-{name}.pt"))
    return model_path


def widen_networks(planner, executor, spec: FeatureSpec, layout: str):
    """The nets of ``spec`` widened to feature ``layout``: copies whose first encoder layers take the
    new layout's inputs, the columns of the old features keeping their weights and the new ones
    zero, so the widened nets compute exactly the same logits and values on any observation.
    The new layout's feature names must start with the old ones (per kind), else ValueError."""
    new_spec = FeatureSpec(layout=layout, time_scale_s=spec.time_scale_s, clip=spec.clip)
    for kind in ("task_names", "robot_names", "executor_robot_names"):
        old, new = getattr(spec, kind), getattr(new_spec, kind)
        if tuple(new[:len(old)]) != tuple(old):
            raise ValueError(f"cannot widen layout {spec.layout!r} to {layout!r}: its {kind} {list(new)} "
                             f"do not start with {list(old)}")
    arch = {k: v for k, v in planner.arch.items() if k not in ("task_dim", "robot_dim")}
    out = []
    for net, cls, dims in ((planner, PlannerNet, (new_spec.task_dim, new_spec.robot_dim)),
                           (executor, ExecutorNet, (new_spec.task_dim, new_spec.executor_robot_dim))):
        wide = cls(task_dim=dims[0], robot_dim=dims[1], **arch)
        state = {k: v.clone() for k, v in net.state_dict().items()}
        for enc in ("task_enc", "robot_enc"):
            w = state[f"{enc}.net.0.weight"]
            target = wide.state_dict()[f"{enc}.net.0.weight"].shape[1]
            state[f"{enc}.net.0.weight"] = torch.cat([w, w.new_zeros(w.shape[0], target - w.shape[1])], dim=1)
        wide.load_state_dict(state)
        out.append(wide.eval())
    return out[0], out[1], new_spec


def _update(results, learner, nets, critics, opts, critic_opts, snaps, ret_norm, ppo_cfg: PPOConfig,
            cfg: TrainConfig, rng: np.random.Generator) -> Dict[str, float]:
    """One PPO update of ``learner`` from the trajectories ``results`` (collect.run_job, in order).

    The buffer holds the learner's inputs normalised with the snapshot the acting copy folded in,
    per-step discounts (collect.step_discounts), dones at each episode's end, and values from the
    separate critic or the learner's own value head, computed in one batch before GAE.
    """
    buf = RolloutBuffer()
    snap = snaps.get(learner)
    for res in results:
        T = len(res["actions"])
        gam = step_discounts(res["times"], cfg.gamma, cfg.gamma_per_s)
        if ret_norm is not None and T:
            ret_norm.update(res["rewards"], gam)
        for t in range(T):
            x = res["inputs"][t] if snap is None else apply_norm(res["inputs"][t], snap)
            buf.add(x, res["actions"][t], res["logps"][t], 0.0, res["rewards"][t], t == T - 1,
                    gamma=float(gam[t]), glob=res["globs"][t] if critics else None)
    if not len(buf):
        return {}
    x = buf.collated()
    with torch.no_grad():
        if critics:
            values = critics[learner](torch.as_tensor(np.stack(buf.globs)), **x)
        else:
            values = nets[learner](**x)[1]
    buf.values = [float(v) for v in values.numpy()]
    buf.finish(0.0, ppo_cfg, scale=ret_norm.scale if ret_norm is not None else None)
    if critics:
        critics[learner].train()
        out = ppo_update(nets[learner], opts[learner], buf, ppo_cfg, rng, critics[learner], critic_opts[learner])
        critics[learner].eval()
        return out
    return ppo_update(nets[learner], opts[learner], buf, ppo_cfg, rng)


def _save(path, nets, spec, config_doc, meta) -> None:
    save_checkpoint(path, planner=nets["planner"], executor=nets["executor"], feature_spec=spec,
                    config=config_doc, meta=meta)


def _meta(cfg: TrainConfig, init_meta: dict, val_rows: list, curve: list, best: dict, t_start: float,
          weights: str, bc_stats: Optional[dict] = None, extra: Optional[dict] = None) -> Dict[str, Any]:
    """Provenance stored in the checkpoint: seeds, commit, timing, the training-curve summary."""
    be = cfg.block_episodes
    block_means = [float(np.mean(curve[i:i + be])) for i in range(0, len(curve), be)]
    return {
        "seed": cfg.seed, "git_commit": git_commit(), "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "episodes": len(curve), "weights": weights, "wall_s": time.time() - t_start,
        # scenarios labelled by the cloning teacher (its own episodes + the DAgger rounds')
        "bc_episodes": (cfg.bc_episodes + cfg.bc_dagger_rounds * cfg.bc_dagger_episodes) if cfg.bc_teacher else 0,
        "train_scenario_seeds": [scenario_seed(cfg.seed, 0), scenario_seed(cfg.seed, max(0, len(curve) - 1))],
        "val_scenario_seeds": [VAL_SEED_BASE + i for i in range(cfg.val_episodes)],
        "dist": cfg.dist, "n_tasks": cfg.n_tasks, "n_robots": cfg.n_robots,
        "block_mean_cost": block_means, "schedule": schedule(cfg),
        "val": [[r["block"], r["val_cost"]] for r in val_rows],
        "val_explained_variance": [[r["block"], r.get("explained_variance")] for r in val_rows],
        "best_block": best.get("block"), "best_val_cost": best.get("cost"), "best_val_agent": best.get("agent"),
        "val_agent": [r["agent"] for r in val_rows],
        "bc": dict(bc_stats or {}), "init_checkpoint": cfg.init_checkpoint,
        "init_meta_date": str(init_meta.get("date", "")) if init_meta else "",
        "teacher": cfg.bc_teacher or None,
        "from_scratch": not cfg.bc_teacher and not cfg.init_checkpoint,
        "recipe": {k: getattr(cfg, k) for k in ("layout", "reward", "critic", "gamma", "gamma_per_s", "gae_lambda",
                                                 "obs_norm", "reward_norm", "vf_coef", "lr", "critic_lr",
                                                 "minibatch_size", "update_epochs", "n_blocks", "block_episodes",
                                                 "first_agent", "train_agents", "episodes_per_update",
                                                 "ent_coef", "lr_decay", "critic_warmup_updates")}
        | ({k: getattr(cfg, k) for k in ("bc_teacher", "plan_options", "teacher_base", "bc_loss", "bc_soft_tau",
                                         "bc_lr", "bc_epochs", "bc_episodes", "bc_dagger_rounds", "bc_dagger_episodes",
                                         "bc_student_init", "bc_val_rounds")
            if k != "plan_options" or cfg.bc_teacher == "plan"} if cfg.bc_teacher else {}),
        **(extra or {}),
    }


__all__ = ["TrainConfig", "load_train_config", "train", "rollout", "choose", "evaluate_greedy",
           "behaviour_clone", "make_teacher", "collect_teacher_data", "schedule", "policy_lr",
           "scenario_seed", "LOG_KEYS"]
