"""MRTAgent training: PPO with the planner and executor alternating (the paper's schedule).

One straight training loop (CleanRL's ppo.py shape, as a function so it is testable)::

    seeding block (python, numpy, torch), torch.set_num_threads(cfg.torch_threads)
    nets  = build_networks(FeatureSpec(cfg.layout))      or the nets of cfg.init_checkpoint
    [optional] behaviour cloning of a teacher (cfg.bc_teacher: bfo | matching | fifo | rollout),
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
from .features import FeatureSpec, collate, executor_inputs, planner_inputs
from .networks import MASKED_LOGIT, NumpyNet, build_networks
from .ppo import PPOConfig, RolloutBuffer, ppo_update

AGENTS = ("planner", "executor")
TRAIN_SEED_BASE = 1_000_000
BC_SEED_BASE = 2_000_000
VAL_SEED_BASE = 20_000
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
    # --- the rollout teacher (bc_teacher: rollout; mrta_ros/core/rl/teacher.py)
    teacher_base: str = "matching"  # base policy of the rollouts: matching | bfo
    teacher_k: int = 4              # candidate pairs evaluated per decision
    teacher_horizon: int = 10       # base-policy decisions rolled out after each candidate
    teacher_future: str = "resample"  # resample (deployable: future arrivals redrawn) | scenario (privileged)
    teacher_samples: int = 1        # resampled futures per decision
    # --- the pair-score teacher (bc_teacher: pairscore; weights from `mrta cem`, pairscore.FEATURES order)
    pairscore_weights: tuple = ()   # trto, delay, wait, regret, od, chain
    # --- initialisation from a checkpoint (e.g. the 30-robot executor retraining)
    init_checkpoint: str = ""       # '' = fresh nets; else nets + feature spec from this path or shipped name
    # --- validation and which weights are kept
    val_episodes: int = 4           # greedy validation scenarios (seeds 20_000 + i) after each block
    keep: str = "last"              # model.pt holds: last (final weights) | best (lowest validation cost)
    # --- run
    seed: int = 0                   # run seed (python, numpy, torch, network init, scenario seeds)
    torch_threads: int = 1          # torch.set_num_threads
    progress: bool = True           # tqdm bar on stderr

    def __post_init__(self):
        choices = {"dist": ("gaussian", "uniform"), "first_agent": AGENTS,
                   "train_agents": ("both",) + AGENTS, "layout": ("paper", "pair", "pair3"), "pool": ("sum", "mean"),
                   "bc_teacher": ("", "bfo", "matching", "fifo", "rollout", "pairscore"), "keep": ("last", "best"),
                   "teacher_base": ("matching", "bfo"), "teacher_future": ("resample", "scenario")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ConfigError(f"train parameter {name}={getattr(self, name)!r} must be one of {allowed}")
        for name in ("n_tasks", "n_robots", "la_length", "block_episodes", "embed_dim",
                     "minibatch_size", "update_epochs", "bc_epochs", "bc_minibatch", "torch_threads"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ConfigError(f"train parameter {name}={v!r} must be an integer >= 1")
        for name in ("n_blocks", "bc_episodes", "val_episodes", "bc_dagger_rounds", "bc_dagger_episodes",
                     "teacher_horizon"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
                raise ConfigError(f"train parameter {name}={v!r} must be an integer >= 0")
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
        if self.bc_teacher and self.bc_episodes < 1:
            raise ConfigError(f"train parameter bc_teacher={self.bc_teacher!r} needs bc_episodes >= 1")
        for name in ("lr", "time_scale_s", "reward_scale", "bc_lr", "clip", "max_grad_norm"):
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
    """The cloning teacher of ``cfg``: a baseline policy, or the rollout teacher (teacher.py)."""
    if cfg.bc_teacher == "rollout":
        from .teacher import RolloutTeacher, TeacherConfig

        return RolloutTeacher(TeacherConfig(base=cfg.teacher_base, k=cfg.teacher_k, horizon=cfg.teacher_horizon,
                                            future=cfg.teacher_future, n_samples=cfg.teacher_samples,
                                            dist=cfg.dist, seed=cfg.seed))
    if cfg.bc_teacher == "pairscore":
        from .pairscore import PairScorePolicy

        return PairScorePolicy(cfg.pairscore_weights)
    from ..policies import BASELINES  # bc_teacher is validated against these names + rollout, pairscore

    return BASELINES[cfg.bc_teacher]()


def collect_teacher_data(teacher, spec: FeatureSpec, cfg: TrainConfig, model: ModelConfig, seeds,
                         student: Optional[Dict[str, NumpyNet]] = None, tick=None):
    """Teacher-labelled samples on scenarios ``seeds``: (inputs, actions, discounted returns).

    Without ``student`` the teacher acts (plain cloning); with it the student acts greedily and
    the teacher only labels the states the student visits (DAgger). Per epoch one planner sample
    (the teacher's slot) and one executor sample (the teacher's robot for the teacher's slot).
    Returns use the actor's rewards: G_t = sum_k gamma^k reward_scale r_{t+k}.
    """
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
    -log pi_a (agreement is still measured against ``actions``).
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


def behaviour_clone(planner, executor, spec: FeatureSpec, cfg: TrainConfig, model: ModelConfig,
                    rng: np.random.Generator, agents=AGENTS) -> Dict[str, float]:
    """Warm start: fit both networks to a teacher's decisions (cross-entropy) and returns (value).

    Data: cfg.bc_episodes teacher episodes (scenario seeds 2_000_000 + 10_000 seed + k).
    Loss per agent, over minibatches of cfg.bc_minibatch::

        L = -mean log pi(a_teacher | s) + bc_value_coef * 0.5 * mean (V(s) - G)^2,
        G_t = sum_k gamma^k reward_scale * r_{t+k}   (the teacher's discounted return)

    Then cfg.bc_dagger_rounds DAgger rounds: the student (greedy) runs cfg.bc_dagger_episodes
    further scenarios (the next BC seeds), the teacher labels every state it visits, and the
    networks are refitted (cfg.bc_epochs passes, continuing from their weights) on all data so far.

    Only the networks named in ``agents`` are fitted (a frozen agent stays as it is).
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
    data, actions, returns = collect_teacher_data(teacher, spec, cfg, model, seeds, tick=tick)
    stats = _fit(nets, data, actions, returns, cfg, rng, agents, tick=tick)
    bar.set_postfix(planner_agree=f"{stats.get('bc/planner_agreement', float('nan')):.2f}",
                    executor_agree=f"{stats.get('bc/executor_agreement', float('nan')):.2f}")
    next_k = cfg.bc_episodes
    for r in range(cfg.bc_dagger_rounds):
        seeds = [scenario_seed(cfg.seed, next_k + j, BC_SEED_BASE) for j in range(cfg.bc_dagger_episodes)]
        next_k += cfg.bc_dagger_episodes
        student = {k: NumpyNet(v) for k, v in nets.items()}
        d2, a2, r2 = collect_teacher_data(teacher, spec, cfg, model, seeds, student=student, tick=tick)
        for name in AGENTS:
            data[name] += d2[name]
            actions[name] += a2[name]
        returns += r2
        stats = _fit(nets, data, actions, returns, cfg, rng, agents, tick=tick)
        stats[f"bc/dagger{r}_student_agreement"] = float(np.mean(
            [s == t for s, t in zip(_student_actions(student, d2["planner"]), a2["planner"])]))
        bar.set_postfix(planner_agree=f"{stats.get('bc/planner_agreement', float('nan')):.2f}",
                        student_agree=f"{stats[f'bc/dagger{r}_student_agreement']:.2f}")
    bar.close()
    if hasattr(teacher, "stats"):
        stats.update({f"bc/teacher_{k}": float(v) for k, v in teacher.stats.items()})
    return stats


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
    np_nets = {k: NumpyNet(v) for k, v in nets.items()}
    opts = {k: torch.optim.Adam(v.parameters(), lr=cfg.lr, eps=1e-5) for k, v in nets.items()}
    val_seeds = [VAL_SEED_BASE + i for i in range(cfg.val_episodes)]
    writer = _tensorboard(out_dir)

    val_rows: List[Dict[str, Any]] = []
    best = {"cost": float("inf"), "block": None}
    curve: List[float] = []  # training episode costs so far

    def validate(block, agent, episode):
        if not val_seeds:
            return float("nan")
        cost = evaluate_greedy(np_nets, spec, cfg, model, val_seeds)
        val_rows.append({"block": block, "agent": agent, "episode": episode, "val_cost": cost})
        with open(os.path.join(out_dir, "val.csv"), "w", newline="", encoding="utf-8") as vf:
            w = csv.DictWriter(vf, fieldnames=["block", "agent", "episode", "val_cost"])
            w.writeheader()
            w.writerows(val_rows)
        if writer is not None:
            writer.add_scalar("charts/val_cost", cost, episode)
        if cost < best["cost"]:
            best.update(cost=cost, block=block)
            _save(os.path.join(out_dir, "best.pt"), nets, spec, config_doc,
                  _meta(cfg, init_meta, val_rows, curve, best, t_start, "best"))
        return cost

    bc_stats: Dict[str, float] = {}
    if cfg.bc_teacher:
        # cloning fits the agents that will learn; with a fresh start both (the frozen one too)
        bc_agents = AGENTS if (cfg.train_agents == "both" or not cfg.init_checkpoint) else (cfg.train_agents,)
        bc_stats = behaviour_clone(planner, executor, spec, cfg, model, rng, agents=bc_agents)
        np_nets = {k: NumpyNet(v) for k, v in nets.items()}
    validate(-1, "init", 0)

    from tqdm import tqdm

    bar = tqdm(total=cfg.episodes, file=sys.stderr, disable=not cfg.progress, desc="train", unit="ep",
               dynamic_ncols=True)
    log_path = os.path.join(out_dir, "log.csv")
    global_step = 0
    with open(log_path, "w", newline="", encoding="utf-8") as log_file:
        log = csv.DictWriter(log_file, fieldnames=LOG_KEYS)
        log.writeheader()
        episode = 0
        for block, learner in enumerate(schedule(cfg)):
            for _ in range(cfg.block_episodes):
                t0 = time.perf_counter()
                s_seed = scenario_seed(cfg.seed, episode)
                sc = generate_scenario(dist=cfg.dist, n_tasks=cfg.n_tasks, n_robots=cfg.n_robots, seed=s_seed)
                buf = RolloutBuffer()
                summary = rollout(DispatchEnv(sc, model), np_nets, spec, learner, rng, cfg.frozen_greedy, buf)
                stats = {}
                if len(buf):
                    buf.finish(0.0, ppo_cfg)
                    stats = ppo_update(nets[learner], opts[learner], buf, ppo_cfg, rng)
                    np_nets[learner] = NumpyNet(nets[learner])
                global_step += len(buf)
                sps = len(buf) / max(1e-9, time.perf_counter() - t0)
                row = {"global_step": global_step, "episode": episode, "block": block, "agent": learner,
                       "scenario_seed": s_seed, "charts/episode_cost": summary["cost"],
                       "charts/episode_trto": summary["trto"], "charts/episode_ttgt": summary["ttgt"],
                       "charts/SPS": sps, "charts/learning_rate": cfg.lr}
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
                bar.update(1)
                bar.set_postfix(agent=learner, cost=f"{summary['cost'] / 1e3:.2f}k",
                                val=f"{val_rows[-1]['val_cost'] / 1e3:.2f}k" if val_rows else "-")
            log_file.flush()
            validate(block, learner, episode)
    bar.close()
    if writer is not None:
        writer.close()
    meta_last = _meta(cfg, init_meta, val_rows, curve, best, t_start, "last", bc_stats)
    last_path = os.path.join(out_dir, "last.pt")
    _save(last_path, nets, spec, config_doc, meta_last)
    model_path = os.path.join(out_dir, "model.pt")
    best_path = os.path.join(out_dir, "best.pt")
    if cfg.keep == "best" and os.path.isfile(best_path):
        p, e, _s, _c, _m = load_checkpoint(best_path)
        _save(model_path, {"planner": p, "executor": e}, spec, config_doc,
              _meta(cfg, init_meta, val_rows, curve, best, t_start, "best", bc_stats))
    else:
        _save(model_path, nets, spec, config_doc, meta_last)
    return model_path


def _save(path, nets, spec, config_doc, meta) -> None:
    save_checkpoint(path, planner=nets["planner"], executor=nets["executor"], feature_spec=spec,
                    config=config_doc, meta=meta)


def _meta(cfg: TrainConfig, init_meta: dict, val_rows: list, curve: list, best: dict, t_start: float,
          weights: str, bc_stats: Optional[dict] = None) -> Dict[str, Any]:
    """Provenance stored in the checkpoint: seeds, commit, timing, the training-curve summary."""
    be = cfg.block_episodes
    block_means = [float(np.mean(curve[i:i + be])) for i in range(0, len(curve), be)]
    return {
        "seed": cfg.seed, "git_commit": git_commit(), "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "episodes": len(curve), "weights": weights, "wall_s": time.time() - t_start,
        "train_scenario_seeds": [scenario_seed(cfg.seed, 0), scenario_seed(cfg.seed, max(0, len(curve) - 1))],
        "val_scenario_seeds": [VAL_SEED_BASE + i for i in range(cfg.val_episodes)],
        "dist": cfg.dist, "n_tasks": cfg.n_tasks, "n_robots": cfg.n_robots,
        "block_mean_cost": block_means, "schedule": schedule(cfg),
        "val": [[r["block"], r["val_cost"]] for r in val_rows],
        "best_block": best.get("block"), "best_val_cost": best.get("cost"),
        "bc": dict(bc_stats or {}), "init_checkpoint": cfg.init_checkpoint,
        "init_meta_date": str(init_meta.get("date", "")) if init_meta else "",
    }


__all__ = ["TrainConfig", "load_train_config", "train", "rollout", "choose", "evaluate_greedy",
           "behaviour_clone", "make_teacher", "collect_teacher_data", "schedule", "scenario_seed", "LOG_KEYS"]
