"""The MRTAgent planner and executor networks (paper, "Neural Network Architecture and Training").

Both networks are built from the same three parts, so one set of weights
serves any number of robots N and any look-ahead length L:

1. per-entity embedding, for tasks (F_i^P) and robots (F_j^R)::

       E_k = W2 ReLU(W1 F_k)                            (F -> 16 -> ReLU -> 16)

2. sigmoid-tanh attention pooling over the valid entities of a kind::

       a_k    = sigmoid(W4 tanh(W3 E_k))                (16 -> 16 -> tanh -> 1 -> sigmoid)
       pooled = sum_k m_k a_k E_k                       (m_k = mask; "mean" divides by sum_k m_k)

3. a scoring head per candidate c and a categorical over candidates::

       pi_c    = [pooled_R, pooled_T, E_c]              (16 + 16 + 16 = 48)
       logit_c = W'2 ReLU(W'1 pi_c)                     (48 -> 8 -> ReLU -> 1)
       action  ~ Categorical(softmax over valid c)      (invalid c get logit -1e9: probability 0)

   and a value head on the pooled context::

       V = W''2 ReLU(W''1 [pooled_R, pooled_T])         (32 -> 8 -> ReLU -> 1)

``PlannerNet``: candidates are the LA tasks, pooled_T pools the valid LA tasks
and pooled_R the robots. ``ExecutorNet``: candidates are the robots eligible
for the chosen task. The paper's executor formula pools *all* tasks in the
task slot; we condition on the chosen one instead: the executor's task slot
of the 48-vector (and of the value head input) is the embedding of the task
the planner chose, E_T(chosen), since which robot is best depends on that task.

Inputs are batched: features (B, L, Ft) / (B, N, Fr) with boolean masks (B, L)
/ (B, N) (True = valid; padding entries are False). Unbatched inputs (no B
axis) are accepted by :meth:`act` and by the single-observation helpers.
Every row must have at least one valid candidate; forward raises ValueError
otherwise.
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple

import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical

MASKED_LOGIT = -1.0e9  # logit of an invalid candidate: exp(-1e9 - max) == 0 exactly in float32
POOL_MODES = ("sum", "mean")


class EntityEncoder(nn.Module):
    """E = W2 ReLU(W1 F): (..., in_dim) -> (..., embed_dim)."""

    def __init__(self, in_dim: int, embed_dim: int = 16):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_dim, embed_dim), nn.ReLU(), nn.Linear(embed_dim, embed_dim))

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.net(feats)


class AttentionPool(nn.Module):
    """pooled = sum_k m_k sigmoid(W4 tanh(W3 E_k)) E_k over the entity axis (-2).

    With ``mode="mean"`` the sum is divided by max(1, sum_k m_k), which keeps the
    scale independent of the number of entities (useful to run a policy trained
    at N = 10 on N = 1000); ``"sum"`` is the paper's formula.
    """

    def __init__(self, embed_dim: int = 16, mode: str = "sum"):
        super().__init__()
        if mode not in POOL_MODES:
            raise ValueError(f"pool mode must be one of {POOL_MODES}, got {mode!r}")
        self.mode = mode
        self.score = nn.Sequential(nn.Linear(embed_dim, embed_dim), nn.Tanh(), nn.Linear(embed_dim, 1), nn.Sigmoid())

    def forward(self, emb: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        w = self.score(emb).squeeze(-1) * mask.to(emb.dtype)      # (B, K)
        pooled = torch.einsum("bk,bkd->bd", w, emb)                 # (B, D)
        if self.mode == "mean":
            pooled = pooled / mask.sum(-1, keepdim=True).clamp(min=1).to(emb.dtype)
        return pooled


def _head(in_dim: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, 1))


def _masked_logits(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    if not bool(mask.any(-1).all()):
        bad = (~mask.any(-1)).nonzero().flatten().tolist()
        raise ValueError(f"no valid candidate in batch row(s) {bad}: every row needs at least one True in its mask")
    return torch.where(mask, logits, torch.full_like(logits, MASKED_LOGIT))


def _as_tensor(x, dtype) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.to(dtype)
    return torch.as_tensor(x, dtype=dtype)


def sample(dist: Categorical, deterministic: bool, generator: Optional[torch.Generator] = None) -> torch.Tensor:
    """Greedy (argmax of probabilities) or sampled action, the draw taken from ``generator``.

    Masked candidates have probability exactly 0, so neither path selects one.
    """
    if deterministic:
        return dist.probs.argmax(-1)
    return torch.multinomial(dist.probs, 1, generator=generator).squeeze(-1)


class _MRTAgentNet(nn.Module):
    """Shared parts; subclasses define the candidate set."""

    def __init__(self, task_dim: int, robot_dim: int, embed_dim: int = 16, head_hidden: int = 8,
                 value_hidden: int = 8, pool: str = "sum"):
        super().__init__()
        for name, v in (("task_dim", task_dim), ("robot_dim", robot_dim), ("embed_dim", embed_dim),
                        ("head_hidden", head_hidden), ("value_hidden", value_hidden)):
            if not (isinstance(v, int) and v > 0):
                raise ValueError(f"{type(self).__name__}: {name} must be a positive int, got {v!r}")
        self._arch = dict(task_dim=task_dim, robot_dim=robot_dim, embed_dim=embed_dim,
                          head_hidden=head_hidden, value_hidden=value_hidden, pool=pool)
        self.task_enc = EntityEncoder(task_dim, embed_dim)
        self.robot_enc = EntityEncoder(robot_dim, embed_dim)
        self.robot_pool = AttentionPool(embed_dim, pool)
        self.policy_head = _head(3 * embed_dim, head_hidden)
        self.value_head = _head(2 * embed_dim, value_hidden)

    @property
    def arch(self) -> Dict[str, object]:
        """Constructor keyword arguments (stored in checkpoints)."""
        return dict(self._arch)

    def _score(self, pooled_r: torch.Tensor, pooled_t: torch.Tensor, cand_emb: torch.Tensor,
               cand_mask: torch.Tensor) -> Tuple[Categorical, torch.Tensor]:
        B, K, D = cand_emb.shape
        ctx = torch.cat([pooled_r, pooled_t], dim=-1)                          # (B, 2D)
        pi = torch.cat([ctx.unsqueeze(1).expand(B, K, 2 * D), cand_emb], -1)   # (B, K, 3D)
        logits = _masked_logits(self.policy_head(pi).squeeze(-1), cand_mask)
        value = self.value_head(ctx).squeeze(-1)
        return Categorical(logits=logits, validate_args=False), value

    def act(self, deterministic: bool = True, generator: Optional[torch.Generator] = None, **inputs):
        """Choose candidates for a batch (or one unbatched observation) without gradients.

        Returns (action, log_prob, value) tensors of shape (B,) (0-d when unbatched).
        """
        batched = inputs[self._batch_probe].ndim == 3
        if not batched:
            inputs = {k: _as_tensor(v, torch.bool if k.endswith("mask") else torch.float32).unsqueeze(0)
                      for k, v in inputs.items()}
        with torch.inference_mode():
            dist, value = self(**inputs)
            action = sample(dist, deterministic, generator)
            logp = dist.log_prob(action)
        if not batched:
            return action[0], logp[0], value[0]
        return action, logp, value


class PlannerNet(_MRTAgentNet):
    """Planner: which LA task to dispatch next.

    forward(task_feats (B, L, Ft), task_mask (B, L), robot_feats (B, N, Fr), robot_mask (B, N))
    -> (Categorical over the L slots, value (B,)). Task pooling uses ``task_pool_mask`` when
    given, else ``task_mask``.
    """

    _batch_probe = "task_feats"

    def __init__(self, task_dim: int = 6, robot_dim: int = 4, embed_dim: int = 16, head_hidden: int = 8,
                 value_hidden: int = 8, pool: str = "sum"):
        super().__init__(task_dim, robot_dim, embed_dim, head_hidden, value_hidden, pool)
        self.task_pool = AttentionPool(embed_dim, pool)

    def forward(self, task_feats: torch.Tensor, task_mask: torch.Tensor, robot_feats: torch.Tensor,
                robot_mask: Optional[torch.Tensor] = None,
                task_pool_mask: Optional[torch.Tensor] = None) -> Tuple[Categorical, torch.Tensor]:
        if robot_mask is None:
            robot_mask = torch.ones(robot_feats.shape[:2], dtype=torch.bool)
        e_t = self.task_enc(task_feats)
        e_r = self.robot_enc(robot_feats)
        pooled_t = self.task_pool(e_t, task_mask if task_pool_mask is None else task_pool_mask)
        pooled_r = self.robot_pool(e_r, robot_mask)
        return self._score(pooled_r, pooled_t, e_t, task_mask)


class ExecutorNet(_MRTAgentNet):
    """Executor: which robot takes the chosen task.

    forward(chosen_task_feat (B, Ft), robot_feats (B, N, Fr'), robot_mask (B, N))
    -> (Categorical over the N robots, value (B,)). robot_mask marks the eligible robots;
    they are both the candidates and the pooled set. The task slot of the scoring
    vector is E_T(chosen task) (the paper pools all tasks there; see module docstring).
    """

    _batch_probe = "robot_feats"

    def __init__(self, task_dim: int = 6, robot_dim: int = 4, embed_dim: int = 16, head_hidden: int = 8,
                 value_hidden: int = 8, pool: str = "sum"):
        super().__init__(task_dim, robot_dim, embed_dim, head_hidden, value_hidden, pool)

    def forward(self, chosen_task_feat: torch.Tensor, robot_feats: torch.Tensor,
                robot_mask: torch.Tensor) -> Tuple[Categorical, torch.Tensor]:
        e_task = self.task_enc(chosen_task_feat)              # (B, D)
        e_r = self.robot_enc(robot_feats)                     # (B, N, D)
        pooled_r = self.robot_pool(e_r, robot_mask)
        return self._score(pooled_r, e_task, e_r, robot_mask)


def build_networks(spec, embed_dim: int = 16, head_hidden: int = 8, value_hidden: int = 8,
                   pool: str = "sum", seed: Optional[int] = None) -> Tuple[PlannerNet, ExecutorNet]:
    """A planner and an executor sized for ``spec`` (a FeatureSpec); weights from ``seed``."""
    kw = dict(embed_dim=embed_dim, head_hidden=head_hidden, value_hidden=value_hidden, pool=pool)
    with torch.random.fork_rng(devices=[]):  # the global torch rng is left untouched
        if seed is not None:
            torch.manual_seed(int(seed))
        planner = PlannerNet(task_dim=spec.task_dim, robot_dim=spec.robot_dim, **kw)
        executor = ExecutorNet(task_dim=spec.task_dim, robot_dim=spec.executor_robot_dim, **kw)
    return planner, executor


class NumpyNet:
    """A frozen numpy copy of a PlannerNet / ExecutorNet for fast single-observation inference.

    Computes exactly the same equations as the torch module (float32), without
    torch's per-operator overhead (~10 us per op on a small CPU): a decision at
    N = 10 takes tens of microseconds instead of hundreds. ``logits_value``
    takes the unbatched input dict (``PlannerInputs.as_dict()`` /
    ``ExecutorInputs.as_dict()``) and returns (masked logits (K,), value).
    The weights are copied at construction: rebuild after further training.
    """

    def __init__(self, net: _MRTAgentNet):
        sd = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in net.state_dict().items()}
        self.kind = "planner" if isinstance(net, PlannerNet) else "executor"
        self.mode = net.arch["pool"]
        self._w = sd
        # layer name -> (W^T contiguous, b), resolved once
        self._layers = {k[: -len(".weight")]: (np.ascontiguousarray(v.T), sd[k[: -len(".weight")] + ".bias"])
                        for k, v in sd.items() if k.endswith(".weight")}

    def _lin(self, x, name):
        wt, b = self._layers[name]
        return x @ wt + b

    def _enc(self, x, prefix):
        return self._lin(np.maximum(self._lin(x, prefix + ".net.0"), 0.0), prefix + ".net.2")

    def _pool(self, emb, mask, prefix):
        z = self._lin(np.tanh(self._lin(emb, prefix + ".score.0")), prefix + ".score.2")[:, 0]
        w = (1.0 / (1.0 + np.exp(-z))) * mask
        pooled = w.astype(np.float32) @ emb
        if self.mode == "mean":
            pooled = pooled / max(1.0, float(mask.sum()))
        return pooled

    def logits_value(self, inputs: Dict[str, np.ndarray]) -> Tuple[np.ndarray, float]:
        """(logits with invalid candidates at MASKED_LOGIT, value) for one observation."""
        if self.kind == "planner":
            cand_mask = np.asarray(inputs["task_mask"], dtype=bool)
            cand = self._enc(inputs["task_feats"], "task_enc")
            pooled_t = self._pool(cand, cand_mask, "task_pool")
            e_r = self._enc(inputs["robot_feats"], "robot_enc")
            pooled_r = self._pool(e_r, np.asarray(inputs["robot_mask"], dtype=bool), "robot_pool")
        else:
            cand_mask = np.asarray(inputs["robot_mask"], dtype=bool)
            pooled_t = self._enc(inputs["chosen_task_feat"], "task_enc")
            cand = self._enc(inputs["robot_feats"], "robot_enc")
            pooled_r = self._pool(cand, cand_mask, "robot_pool")
        if not cand_mask.any():
            raise ValueError(f"no valid candidate for the {self.kind}: its mask is all False")
        ctx = np.concatenate([pooled_r, pooled_t])
        D = ctx.shape[0]
        # W1 [ctx, E_c] = W1[:, :2D] ctx + W1[:, 2D:] E_c : the context part is computed once
        W1, b1 = self._w["policy_head.0.weight"], self._w["policy_head.0.bias"]
        h = np.maximum(cand @ W1[:, D:].T + (W1[:, :D] @ ctx + b1), 0.0)
        logits = self._lin(h, "policy_head.2")[:, 0]
        logits = np.where(cand_mask, logits, np.float32(MASKED_LOGIT))
        value = self._lin(np.maximum(self._lin(ctx, "value_head.0"), 0.0), "value_head.2")[0]
        return logits, float(value)


class MRTAgentPolicy:
    """The learned dispatcher behind the decision interface every policy implements.

    ``choose_task(obs) -> int`` returns an LA slot with ``obs.task_mask`` True;
    ``choose_robot(obs, task_slot) -> int`` returns a robot index with
    ``obs.elig[task_slot]`` True. ``deterministic=True`` takes the most probable
    candidate (ties to the lowest index); otherwise actions are sampled, from a
    numpy Generator (engine "numpy") or torch.Generator (engine "torch")
    seeded with ``seed``.

    engine: "numpy" (default) runs frozen numpy copies of the networks
    (:class:`NumpyNet`, same equations, ~10x faster for one observation);
    "torch" runs the modules under ``torch.inference_mode`` in the current
    torch thread count (``torch.set_num_threads(1)`` for latency). The numpy
    copies are taken at construction; call :meth:`refresh` after training
    the modules further.
    """

    name = "mrtagent"
    ENGINES = ("numpy", "torch")

    def __init__(self, planner: PlannerNet, executor: ExecutorNet, feature_spec, deterministic: bool = True,
                 seed: int = 0, engine: str = "numpy"):
        from .features import FeatureSpec

        if not isinstance(feature_spec, FeatureSpec):
            raise TypeError(f"feature_spec must be a FeatureSpec, got {type(feature_spec).__name__}")
        if engine not in self.ENGINES:
            raise ValueError(f"engine must be one of {self.ENGINES}, got {engine!r}")
        if planner.arch["task_dim"] != feature_spec.task_dim or planner.arch["robot_dim"] != feature_spec.robot_dim:
            raise ValueError(f"planner expects task/robot dims {planner.arch['task_dim']}/{planner.arch['robot_dim']}"
                             f" but the feature spec gives {feature_spec.task_dim}/{feature_spec.robot_dim}")
        if (executor.arch["task_dim"] != feature_spec.task_dim
                or executor.arch["robot_dim"] != feature_spec.executor_robot_dim):
            raise ValueError(f"executor expects task/robot dims {executor.arch['task_dim']}/"
                             f"{executor.arch['robot_dim']} but the feature spec gives "
                             f"{feature_spec.task_dim}/{feature_spec.executor_robot_dim}")
        self.planner = planner.eval()
        self.executor = executor.eval()
        self.feature_spec = feature_spec
        self.deterministic = bool(deterministic)
        self.engine = engine
        self.generator = torch.Generator().manual_seed(int(seed))
        self.rng = np.random.default_rng(int(seed))
        self._last = None  # (obs, task features) of the last choose_task
        self.refresh()

    def refresh(self) -> None:
        """Re-copy the torch weights into the numpy engine."""
        self._np = {"planner": NumpyNet(self.planner), "executor": NumpyNet(self.executor)}

    def _pick(self, kind: str, inputs: Dict[str, np.ndarray]) -> int:
        if self.engine == "numpy":
            logits, _ = self._np[kind].logits_value(inputs)
            if self.deterministic:
                return int(np.argmax(logits))
            p = np.exp(logits.astype(np.float64) - logits.max())
            p[logits <= 0.5 * MASKED_LOGIT] = 0.0  # invalid candidates: probability exactly 0
            return int(self.rng.choice(p.shape[0], p=p / p.sum()))
        net = self.planner if kind == "planner" else self.executor
        with torch.inference_mode():
            dist, _ = net(**{k: torch.from_numpy(v).unsqueeze(0) for k, v in inputs.items()})
            return int(sample(dist, self.deterministic, self.generator)[0])

    def choose_task(self, obs) -> int:
        """LA slot for the planner (always a valid one: ``obs.task_mask[slot]`` is True)."""
        from .features import planner_inputs

        inputs = planner_inputs(obs, self.feature_spec)
        self._last = (obs, inputs.task_feats)  # choose_robot on this obs reuses the task features
        return self._pick("planner", inputs.as_dict())

    def choose_robot(self, obs, task_slot: int) -> int:
        """Robot index for the chosen slot (always eligible: ``obs.elig[task_slot, j]`` is True)."""
        from .features import executor_inputs

        tf = self._last[1] if self._last is not None and self._last[0] is obs else None
        return self._pick("executor", executor_inputs(obs, task_slot, self.feature_spec, task_feats=tf).as_dict())


__all__ = ["PlannerNet", "ExecutorNet", "EntityEncoder", "AttentionPool", "MRTAgentPolicy", "NumpyNet",
           "build_networks", "sample", "MASKED_LOGIT", "POOL_MODES"]
