"""Running observation and reward normalisation for PPO, and folding it into the networks.

Observation normalisation (per network input key, per feature)::

    x' = (x - mu) / sigma,      sigma = max(sqrt(var), SIGMA_MIN)

with mu, var running moments over every valid entity row seen so far (Chan et al.'s
parallel update). The networks are trained on x'. At save time the normaliser is folded
into the first linear layer of the encoder that reads the key, which is exact algebra::

    W x' + b = (W / sigma) x + (b - W (mu / sigma))

so a shipped checkpoint takes raw features and needs no extra state (the moments are
recorded in its metadata for the reader).

Reward normalisation (SB3 VecNormalize's rule): rewards are divided by the running
standard deviation of the discounted return R_t = gamma_t R_{t-1} + r_t accumulated
forward over each training episode (no mean subtraction, so the sign of a cost stays).
"""
from __future__ import annotations

import copy
from typing import Dict, Mapping

import numpy as np
import torch

SIGMA_MIN = 1e-2
# network input key -> (encoder of the planner / executor that reads it, mask key for the moments)
OBS_KEYS = {
    "planner": {"task_feats": ("task_enc", "task_mask"), "robot_feats": ("robot_enc", "robot_mask")},
    "executor": {"chosen_task_feat": ("task_enc", None), "robot_feats": ("robot_enc", "robot_mask")},
}


class RunningMeanStd:
    """Running mean and (population) variance of vectors of width ``dim``."""

    def __init__(self, dim: int):
        self.mean = np.zeros(dim, dtype=np.float64)
        self.var = np.ones(dim, dtype=np.float64)
        self.count = 0.0

    def update(self, x: np.ndarray) -> None:
        """Merge the rows of ``x`` (n, dim) into the moments."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.mean.shape[0])
        n = x.shape[0]
        if n == 0:
            return
        m, v = x.mean(axis=0), x.var(axis=0)
        if self.count == 0:
            self.mean, self.var, self.count = m, v, float(n)
            return
        tot = self.count + n
        delta = m - self.mean
        self.mean = self.mean + delta * n / tot
        self.var = (self.var * self.count + v * n + delta ** 2 * self.count * n / tot) / tot
        self.count = tot

    @property
    def std(self) -> np.ndarray:
        return np.maximum(np.sqrt(self.var), SIGMA_MIN)

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "count": self.count}


class ObsNormaliser:
    """Per-key running moments of one agent's network inputs (keys: :data:`OBS_KEYS`)."""

    def __init__(self, agent: str, dims: Mapping[str, int]):
        self.agent = agent
        self.stats = {k: RunningMeanStd(int(dims[k])) for k in OBS_KEYS[agent]}
        self.frozen = {k: (np.zeros(int(dims[k]), np.float32), np.ones(int(dims[k]), np.float32))
                       for k in OBS_KEYS[agent]}

    def snapshot(self) -> Dict[str, tuple]:
        """(mu, sigma) float32 per key as they stand now: what :meth:`apply` uses until the next snapshot."""
        return {k: (s.mean.astype(np.float32), s.std.astype(np.float32)) if s.count else self.frozen[k]
                for k, s in self.stats.items()}

    def update(self, items) -> None:
        """Merge the valid rows of raw input dicts ``items`` into the moments."""
        for key, (_enc, mask_key) in OBS_KEYS[self.agent].items():
            rows = []
            for it in items:
                x = np.asarray(it[key])
                if x.ndim == 1:
                    rows.append(x[None, :])
                else:
                    rows.append(x[np.asarray(it[mask_key], dtype=bool)] if mask_key else x)
            if rows:
                self.stats[key].update(np.concatenate(rows, axis=0))

    def to_dict(self) -> dict:
        return {k: s.to_dict() for k, s in self.stats.items()}


def apply(inputs: Mapping[str, np.ndarray], snap: Dict[str, tuple]) -> Dict[str, np.ndarray]:
    """``inputs`` with every normalised key replaced by (x - mu) / sigma (float32)."""
    out = dict(inputs)
    for key, (mu, sd) in snap.items():
        out[key] = ((np.asarray(inputs[key], dtype=np.float32) - mu) / sd).astype(np.float32)
    return out


def fold(net: torch.nn.Module, agent: str, snap: Dict[str, tuple]) -> torch.nn.Module:
    """A copy of ``net`` that takes raw inputs and computes what ``net`` computes on normalised ones."""
    out = copy.deepcopy(net)
    with torch.no_grad():
        for key, (enc, _m) in OBS_KEYS[agent].items():
            mu, sd = (torch.as_tensor(np.asarray(a, dtype=np.float64)) for a in snap[key])
            lin = getattr(out, enc).net[0]
            w = lin.weight.detach().to(torch.float64)
            b = lin.bias.detach().to(torch.float64)
            lin.weight.copy_((w / sd[None, :]).to(lin.weight.dtype))
            lin.bias.copy_((b - w @ (mu / sd)).to(lin.bias.dtype))
    return out


class ReturnNormaliser:
    """Running std of the forward discounted return; rewards are divided by it."""

    def __init__(self):
        self.stats = RunningMeanStd(1)

    def update(self, rewards: np.ndarray, gammas: np.ndarray) -> None:
        """Merge the discounted returns R_t = gamma_{t-1} R_{t-1} + r_t of one episode (R_{-1} = 0)."""
        r = np.asarray(rewards, dtype=np.float64)
        g = np.asarray(gammas, dtype=np.float64)
        ret = np.empty_like(r)
        acc = 0.0
        for t in range(len(r)):
            acc = (g[t - 1] * acc if t else 0.0) + r[t]
            ret[t] = acc
        self.stats.update(ret[:, None])

    @property
    def scale(self) -> float:
        """1 / std of the returns so far (1 before any update)."""
        return float(1.0 / np.sqrt(self.stats.var[0] + 1e-8)) if self.stats.count else 1.0


__all__ = ["RunningMeanStd", "ObsNormaliser", "ReturnNormaliser", "apply", "fold", "OBS_KEYS", "SIGMA_MIN"]
