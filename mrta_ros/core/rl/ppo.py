"""PPO math for the MRTAgent planner and executor: small pure helpers (CleanRL / SB3 style).

Pieces, each usable and tested on its own:

* :class:`PPOConfig`     the paper's hyper-parameters, documented.
* :func:`compute_gae`    generalised advantage estimation (exact, numpy float64).
* :class:`RolloutBuffer` per-step network inputs, actions, log-probs, values, rewards, dones.
* :func:`minibatches`    index arrays covering every sample exactly once per epoch.
* :func:`ppo_loss`       clipped surrogate + value + entropy loss with the usual diagnostics.
* :func:`ppo_update`     epochs x minibatches of Adam steps on one network from one buffer.

The two agents alternate (SPEC: one learns while the other is frozen), so
each has its own buffer; the trainer adds one transition per decision epoch
to the buffer of the learning agent, with the step reward of the committed
pair, -(TRTO + alpha * TTGT).

Reward scaling: step costs are O(100) (metres + seconds), so rewards are
multiplied by ``PPOConfig.reward_scale`` (default 0.01, i.e. divided by 100)
before GAE; the value head therefore predicts scaled returns. Raw rewards
stay in the buffer for logging.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Iterator, List, Mapping, Optional, Tuple

import numpy as np
import torch

from .features import collate


@dataclass
class PPOConfig:
    """PPO hyper-parameters.

    The paper (Sec. "Experimental setup") states Adam, lr, gamma, lambda, entropy
    and value coefficients and batch size; the rest are not stated there and
    take the library defaults the paper's PFRL PPO / CleanRL use.

    Attributes:
        lr: Adam learning rate (paper 3e-4).
        gamma: discount per decision epoch (paper 0.99).
        gae_lambda: GAE lambda (paper 0.95).
        ent_coef: entropy bonus coefficient (paper 0.001).
        vf_coef: value loss coefficient (paper 0.0002).
        minibatch_size: samples per gradient step (paper "batch size 32").
        clip: surrogate clip epsilon (PFRL / CleanRL default 0.2).
        update_epochs: passes over the buffer per update (CleanRL default 4).
        max_grad_norm: global gradient norm clip (CleanRL default 0.5).
        norm_adv: normalise advantages per minibatch (CleanRL/PFRL default True).
        reward_scale: rewards are multiplied by this before GAE (ours: costs are O(100)).
        target_kl: stop the epoch loop early once mean approx_kl exceeds this (None = never).
    """

    lr: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    ent_coef: float = 0.001
    vf_coef: float = 0.0002
    minibatch_size: int = 32
    clip: float = 0.2
    update_epochs: int = 4
    max_grad_norm: float = 0.5
    norm_adv: bool = True
    reward_scale: float = 0.01
    target_kl: Optional[float] = None


def compute_gae(rewards, values, dones, last_value: float, gamma: float, lam: float,
                gammas=None) -> Tuple[Any, Any]:
    """Generalised advantage estimation over one rollout of T steps.

    ``gammas`` (optional, length T) replaces the constant ``gamma`` by a per-step discount
    gamma_t (semi-Markov: gamma_t = gamma_s ** dt_t, dt_t the time [s] from decision t to
    decision t + 1); below, gamma means gamma_t then.

    ``dones[t]`` is True when step t ended its episode (no bootstrap past it);
    ``last_value`` is V(s_T), the value of the state after the last step (used
    only if ``dones[T-1]`` is False). With V_T = last_value, m_t = 1 - dones[t]::

        delta_t = r_t + gamma * m_t * V_{t+1} - V_t
        A_t     = delta_t + gamma * lam * m_t * A_{t+1}        (A_T = 0)
        R_t     = A_t + V_t                                    (the value target)

    lam = 1 gives R_t = discounted return to the episode end (bootstrapped with
    last_value if the rollout is cut); lam = 0 gives one-step TD errors.
    Returns (advantages, returns) as float64 numpy arrays, or torch tensors if
    ``rewards`` is a tensor.
    """
    as_torch = isinstance(rewards, torch.Tensor)
    r = np.asarray(rewards.detach().cpu() if as_torch else rewards, dtype=np.float64)
    v = np.asarray(values.detach().cpu() if isinstance(values, torch.Tensor) else values, dtype=np.float64)
    d = np.asarray(dones.detach().cpu() if isinstance(dones, torch.Tensor) else dones, dtype=bool)
    if not (r.ndim == 1 and r.shape == v.shape == d.shape):
        raise ValueError(f"rewards, values, dones must be 1-D of equal length, got {r.shape}, {v.shape}, {d.shape}")
    T = r.shape[0]
    g = np.full(T, float(gamma)) if gammas is None else np.asarray(gammas, dtype=np.float64)
    if g.shape != (T,):
        raise ValueError(f"gammas must have the length of rewards ({T}), got shape {g.shape}")
    adv = np.zeros(T, dtype=np.float64)
    next_v, next_adv = float(last_value), 0.0
    for t in range(T - 1, -1, -1):
        m = 0.0 if d[t] else 1.0
        delta = r[t] + g[t] * m * next_v - v[t]
        next_adv = delta + g[t] * lam * m * next_adv
        adv[t] = next_adv
        next_v = v[t]
    ret = adv + v
    if as_torch:
        return torch.from_numpy(adv), torch.from_numpy(ret)
    return adv, ret


def minibatches(n: int, batch_size: int, rng: np.random.Generator) -> Iterator[np.ndarray]:
    """Shuffle range(n) with ``rng`` and yield index arrays of ``batch_size`` (the last may be shorter).

    Every index in [0, n) appears in exactly one yielded array.
    """
    if n < 0 or batch_size <= 0:
        raise ValueError(f"minibatches needs n >= 0 and batch_size > 0, got n={n}, batch_size={batch_size}")
    perm = rng.permutation(n)
    for start in range(0, n, batch_size):
        yield perm[start:start + batch_size]


def ppo_loss(new_logp: torch.Tensor, old_logp: torch.Tensor, adv: torch.Tensor, new_v: torch.Tensor,
             returns: torch.Tensor, entropy: torch.Tensor, clip: float = 0.2, vf_coef: float = 0.0002,
             ent_coef: float = 0.001, norm_adv: bool = True) -> Tuple[torch.Tensor, Dict[str, float]]:
    """Clipped PPO objective on one minibatch (CleanRL ppo.py, without value clipping).

    With rho = exp(new_logp - old_logp) and A the (optionally normalised:
    (A - mean) / (std + 1e-8), only if the batch has > 1 sample) advantages::

        pg_loss = mean( max(-A rho, -A clip(rho, 1 - eps, 1 + eps)) )
        v_loss  = 0.5 * mean( (new_v - returns)^2 )
        loss    = pg_loss - ent_coef * mean(entropy) + vf_coef * v_loss

    Diagnostics: approx_kl = mean((rho - 1) - log rho) (Schulman's k3 estimator),
    clipfrac = fraction of samples with |rho - 1| > eps.
    Returns (loss, stats) with stats floats: pg_loss, v_loss, entropy, approx_kl, clipfrac, loss.
    """
    if norm_adv and adv.numel() > 1:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    logratio = new_logp - old_logp
    ratio = logratio.exp()
    pg_loss = torch.max(-adv * ratio, -adv * torch.clamp(ratio, 1.0 - clip, 1.0 + clip)).mean()
    v_loss = 0.5 * ((new_v - returns) ** 2).mean()
    ent = entropy.mean()
    loss = pg_loss - ent_coef * ent + vf_coef * v_loss
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - logratio).mean()
        clipfrac = ((ratio - 1.0).abs() > clip).float().mean()
    stats = {"pg_loss": float(pg_loss.detach()), "v_loss": float(v_loss.detach()), "entropy": float(ent.detach()),
             "approx_kl": float(approx_kl), "clipfrac": float(clipfrac), "loss": float(loss.detach())}
    return loss, stats


class RolloutBuffer:
    """Transitions of one agent over one or more episodes.

    Usage::

        buf = RolloutBuffer()
        buf.add(inputs, action, logp, value, reward, done)   # inputs: PlannerInputs/ExecutorInputs .as_dict()
        ...
        buf.finish(last_value, cfg)                          # GAE over the stored steps
        stats = ppo_update(net, optimizer, buf, cfg, rng)
        buf.clear()

    ``inputs`` are the unbatched numpy keyword arguments of the agent's network
    (the number of robots N may differ between episodes; :meth:`finish` pads
    them into one tensor per key with False masks, see
    :func:`~mrta_ros.core.rl.features.collate`). ``done`` is True on the last
    decision of an episode.
    """

    def __init__(self):
        self.clear()

    def clear(self) -> None:
        """Drop every stored step."""
        self.inputs: List[Dict[str, np.ndarray]] = []
        self.actions: List[int] = []
        self.logps: List[float] = []
        self.values: List[float] = []
        self.rewards: List[float] = []
        self.dones: List[bool] = []
        self.gammas: List[float] = []    # per-step discounts (semi-Markov); empty = cfg.gamma
        self.globs: List[np.ndarray] = []  # critic-only global features (critic.py); empty = none
        self.advantages: Optional[np.ndarray] = None
        self.returns: Optional[np.ndarray] = None
        self._tensors: Optional[Dict[str, torch.Tensor]] = None

    def __len__(self) -> int:
        return len(self.actions)

    def add(self, inputs: Mapping[str, np.ndarray], action: int, logp: float, value: float, reward: float,
            done: bool, gamma: Optional[float] = None, glob: Optional[np.ndarray] = None) -> None:
        """Store one decision: network inputs, action taken, its log-prob and value, raw reward, done;
        optionally the discount to the next decision and the critic's global features (all steps or none)."""
        if self.advantages is not None:
            raise RuntimeError("RolloutBuffer.add after finish(): call clear() before a new rollout")
        if len(self) and ((gamma is None) != (not self.gammas) or (glob is None) != (not self.globs)):
            raise ValueError("RolloutBuffer.add: give gamma (and glob) on every step or on none")
        if gamma is not None:
            self.gammas.append(float(gamma))
        if glob is not None:
            self.globs.append(np.asarray(glob, dtype=np.float32))
        self.inputs.append({k: np.asarray(v) for k, v in inputs.items()})
        self.actions.append(int(action))
        self.logps.append(float(logp))
        self.values.append(float(value))
        self.rewards.append(float(reward))
        self.dones.append(bool(done))

    def collated(self) -> Dict[str, torch.Tensor]:
        """The stored inputs as padded tensors (cached)."""
        if self._tensors is None:
            self._tensors = collate(self.inputs)
        return self._tensors

    def finish(self, last_value: float, cfg: PPOConfig, scale: Optional[float] = None) -> None:
        """Compute advantages and returns (rewards x ``scale``, default cfg.reward_scale) and collate the
        inputs. The per-step discounts given to :meth:`add` replace cfg.gamma."""
        if len(self) == 0:
            raise ValueError("RolloutBuffer.finish on an empty buffer")
        r = np.asarray(self.rewards, dtype=np.float64) * (cfg.reward_scale if scale is None else scale)
        self.advantages, self.returns = compute_gae(r, np.asarray(self.values), np.asarray(self.dones),
                                                    last_value, cfg.gamma, cfg.gae_lambda,
                                                    gammas=np.asarray(self.gammas) if self.gammas else None)
        self.collated()
        self._globs = torch.as_tensor(np.stack(self.globs)) if self.globs else None

    def batch(self, idx: np.ndarray) -> Dict[str, Any]:
        """Minibatch ``idx``: {"inputs": dict of tensors, "actions", "old_logp", "advantages", "returns", "values"}."""
        if self._tensors is None:
            raise RuntimeError("RolloutBuffer.batch before finish()")
        t = torch.as_tensor(np.asarray(idx), dtype=torch.long)
        extra = {"glob": self._globs[t]} if self.globs else {}
        return {
            **extra,
            "inputs": {k: v[t] for k, v in self._tensors.items()},
            "actions": torch.as_tensor(np.asarray(self.actions)[idx], dtype=torch.long),
            "old_logp": torch.as_tensor(np.asarray(self.logps)[idx], dtype=torch.float32),
            "values": torch.as_tensor(np.asarray(self.values)[idx], dtype=torch.float32),
            "advantages": torch.as_tensor(self.advantages[idx], dtype=torch.float32),
            "returns": torch.as_tensor(self.returns[idx], dtype=torch.float32),
        }


def ppo_update(net: torch.nn.Module, optimizer: torch.optim.Optimizer, buffer: RolloutBuffer, cfg: PPOConfig,
               rng: np.random.Generator, critic: Optional[torch.nn.Module] = None,
               critic_optimizer: Optional[torch.optim.Optimizer] = None) -> Dict[str, float]:
    """cfg.update_epochs passes of minibatch PPO steps on ``net`` from a finished ``buffer``.

    ``net(**inputs)`` must return (Categorical, value). Each step: loss from
    :func:`ppo_loss`, backward, global grad-norm clip to cfg.max_grad_norm,
    optimizer step. Returns the mean of the per-minibatch stats (pg_loss,
    v_loss, entropy, approx_kl, clipfrac, loss) plus explained_variance of the
    stored values against the returns, n_updates and epochs run.

    With a separate ``critic`` (``critic(glob, **inputs) -> V``, critic.py) the policy loss has
    no value term (vf_coef is ignored) and each minibatch also takes one step of
    ``critic_optimizer`` on 0.5 mean (V - R)^2 (its own grad-norm clip); v_loss is the critic's.
    """
    if buffer.advantages is None:
        raise RuntimeError("ppo_update needs buffer.finish(last_value, cfg) first")
    if (critic is None) != (critic_optimizer is None):
        raise ValueError("ppo_update: give critic and critic_optimizer together")
    net.train()
    sums: Dict[str, float] = {}
    n_updates, epochs_run = 0, 0
    for _epoch in range(cfg.update_epochs):
        epoch_kl, epoch_n = 0.0, 0
        for idx in minibatches(len(buffer), cfg.minibatch_size, rng):
            mb = buffer.batch(idx)
            dist, value = net(**mb["inputs"])
            loss, stats = ppo_loss(dist.log_prob(mb["actions"]), mb["old_logp"], mb["advantages"], value,
                                   mb["returns"], dist.entropy(), clip=cfg.clip,
                                   vf_coef=0.0 if critic is not None else cfg.vf_coef,
                                   ent_coef=cfg.ent_coef, norm_adv=cfg.norm_adv)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
            optimizer.step()
            if critic is not None:
                v_loss = 0.5 * ((critic(mb["glob"], **mb["inputs"]) - mb["returns"]) ** 2).mean()
                critic_optimizer.zero_grad(set_to_none=True)
                v_loss.backward()
                torch.nn.utils.clip_grad_norm_(critic.parameters(), cfg.max_grad_norm)
                critic_optimizer.step()
                stats["v_loss"] = float(v_loss.detach())
            stats["grad_norm"] = float(grad_norm)
            for k, v in stats.items():
                sums[k] = sums.get(k, 0.0) + v
            n_updates += 1
            epoch_kl += stats["approx_kl"]
            epoch_n += 1
        epochs_run += 1
        if cfg.target_kl is not None and epoch_n and epoch_kl / epoch_n > cfg.target_kl:
            break
    out = {k: v / max(1, n_updates) for k, v in sums.items()}
    ret = buffer.returns
    var = float(np.var(ret))
    out["explained_variance"] = float("nan") if var == 0 else 1.0 - float(np.var(ret - np.asarray(buffer.values))) / var
    out["n_updates"] = n_updates
    out["epochs"] = epochs_run
    net.eval()
    return out


__all__ = ["PPOConfig", "compute_gae", "minibatches", "ppo_loss", "RolloutBuffer", "ppo_update"]
