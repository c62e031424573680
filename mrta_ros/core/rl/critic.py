"""A critic with its own parameters for each MRTAgent network (training only, never shipped).

The paper's networks share their entity encoders between the policy and a value head of
8 hidden units, trained with a value coefficient of 0.0002: the value head barely moves
(explained variance -0.8..0.02 measured per block). This critic has its own encoders, a
wider head, its own Adam optimiser and loss weight 1, and it also reads a few global
features of the episode that the policy does not (they are observable by a dispatcher,
but the paper's observation leaves them out; the critic is not deployed)::

    E_k    = W2 ReLU(W1 F_k)                            (F -> D -> ReLU -> D) per task / robot
    P_T    = sum_k m_k sigmoid(W4 tanh(W3 E_k)) E_k     (attention pooling, as the agents)
    P_R    = the same over the robots
    V(s)   = W7 ReLU(W6 ReLU(W5 [P_T, P_R, g]))          ([D, D, G] -> H -> H -> 1)

Planner: P_T pools the valid LA tasks. Executor: P_T is E_T(chosen task) and P_R pools
the eligible robots. Global features g (:func:`global_features`, G = 6)::

    g = [tasks not yet committed / M, tasks not yet arrived / M, buffer length / M,
         waiting LA tasks / L, idle robots / N, now / 1000 s]
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .networks import AttentionPool, EntityEncoder

GLOBAL_DIM = 6


def global_features(env) -> np.ndarray:
    """The critic's global features g of ``env`` at its current epoch (see module docstring)."""
    m = max(1, env.scenario.n_tasks)
    n = max(1, env.scenario.n_robots)
    L = max(1, env.cfg.la_length)
    committed = int(np.sum(np.asarray(env.robot_of) >= 0))
    idle = int(np.sum(env.fleet.idle(env.now)))
    return np.array([(m - committed) / m, (m - env.next_arrival) / m, len(env.buffer) / m,
                     min(len(env.buffer), L) / L, idle / n, env.now / 1000.0], dtype=np.float32)


class CriticNet(nn.Module):
    """V(s) for the planner's or the executor's inputs plus global features ``glob`` (B, G)."""

    def __init__(self, kind: str, task_dim: int, robot_dim: int, embed_dim: int = 32, hidden: int = 64,
                 glob_dim: int = GLOBAL_DIM):
        super().__init__()
        if kind not in ("planner", "executor"):
            raise ValueError(f"CriticNet kind must be planner or executor, got {kind!r}")
        self.kind = kind
        self.task_enc = EntityEncoder(task_dim, embed_dim)
        self.robot_enc = EntityEncoder(robot_dim, embed_dim)
        self.task_pool = AttentionPool(embed_dim, "sum")
        self.robot_pool = AttentionPool(embed_dim, "sum")
        self.head = nn.Sequential(nn.Linear(2 * embed_dim + glob_dim, hidden), nn.ReLU(),
                                  nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, glob: torch.Tensor, **inputs) -> torch.Tensor:
        if self.kind == "planner":
            p_t = self.task_pool(self.task_enc(inputs["task_feats"]), inputs["task_mask"])
        else:
            p_t = self.task_enc(inputs["chosen_task_feat"])
        p_r = self.robot_pool(self.robot_enc(inputs["robot_feats"]), inputs["robot_mask"])
        return self.head(torch.cat([p_t, p_r, glob], dim=-1)).squeeze(-1)


def build_critics(spec, embed_dim: int = 32, hidden: int = 64, seed: int = 0):
    """{"planner": CriticNet, "executor": CriticNet} sized for ``spec``; weights from ``seed``."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed) + 7_919)
        return {"planner": CriticNet("planner", spec.task_dim, spec.robot_dim, embed_dim, hidden),
                "executor": CriticNet("executor", spec.task_dim, spec.executor_robot_dim, embed_dim, hidden)}


__all__ = ["CriticNet", "build_critics", "global_features", "GLOBAL_DIM"]
