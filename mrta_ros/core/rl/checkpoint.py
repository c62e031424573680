"""MRTAgent checkpoints: one file, plain types and tensors only.

A checkpoint is a dict, written with ``torch.save`` and read with
``torch.load(path, map_location="cpu", weights_only=True)``::

    {"format":         "mrta_ros/mrtagent",
     "version":        1,
     "planner_state":  PlannerNet state_dict  (str -> Tensor)
     "executor_state": ExecutorNet state_dict (str -> Tensor)
     "planner_arch":   PlannerNet constructor kwargs  (task_dim, robot_dim, embed_dim, head_hidden,
                                                       value_hidden, pool)
     "executor_arch":  ExecutorNet constructor kwargs
     "feature_spec":   FeatureSpec.to_dict() (layout, time_scale_s, clip, version, feature names)
     "config":         training config (plain dict, e.g. dataclasses.asdict(PPOConfig) + env params)
     "meta":           provenance (plain dict: git commit, seed, episodes, scores, date, ...)}

Every way a file can be unusable (missing, truncated or damaged, another
format or version, architecture not matching the feature spec, state dict not
matching the architecture) raises :class:`CheckpointError` naming the file and
what is wrong.
"""
from __future__ import annotations

import os
from typing import Any, Dict, Tuple

import numpy as np
import torch

from .features import FeatureSpec
from .networks import ExecutorNet, PlannerNet

CHECKPOINT_FORMAT = "mrta_ros/mrtagent"
CHECKPOINT_VERSION = 1
_KEYS = ("format", "version", "planner_state", "executor_state", "planner_arch", "executor_arch",
         "feature_spec", "config", "meta")


class CheckpointError(Exception):
    """A checkpoint file cannot be used; the message names the file and the reason."""


def _plain(x: Any, where: str) -> Any:
    """Convert numpy scalars/arrays to python types; refuse anything weights_only cannot load."""
    if isinstance(x, np.generic):  # before float: np.float64 is a float subclass but pickles as numpy
        return x.item()
    if x is None or isinstance(x, (bool, int, float, str, torch.Tensor)):
        return x
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            if not isinstance(k, (str, int)):
                raise TypeError(f"checkpoint {where}: key {k!r} is not a str or int")
            out[k] = _plain(v, f"{where}.{k}")
        return out
    if isinstance(x, (list, tuple)):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(x)]
    raise TypeError(f"checkpoint {where}: value of type {type(x).__name__} is not a plain type "
                    "(dict, list, str, int, float, bool, None, tensor)")


def save_checkpoint(path, *, planner: PlannerNet, executor: ExecutorNet, feature_spec: FeatureSpec,
                    config: Dict[str, Any], meta: Dict[str, Any]) -> None:
    """Write planner, executor, feature spec, config and meta to ``path`` (atomically: tmp + rename)."""
    if not isinstance(planner, PlannerNet) or not isinstance(executor, ExecutorNet):
        raise TypeError("save_checkpoint needs a PlannerNet and an ExecutorNet")
    if not isinstance(feature_spec, FeatureSpec):
        raise TypeError(f"feature_spec must be a FeatureSpec, got {type(feature_spec).__name__}")
    doc = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "planner_state": {k: v.detach().cpu().clone() for k, v in planner.state_dict().items()},
        "executor_state": {k: v.detach().cpu().clone() for k, v in executor.state_dict().items()},
        "planner_arch": planner.arch,
        "executor_arch": executor.arch,
        "feature_spec": feature_spec.to_dict(),
        "config": _plain(dict(config), "config"),
        "meta": _plain(dict(meta), "meta"),
    }
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    torch.save(doc, tmp)
    os.replace(tmp, path)


def _build(cls, arch: Any, state: Any, name: str, path: str):
    if not isinstance(arch, dict):
        raise CheckpointError(f"checkpoint {path}: {name}_arch is not a dict")
    try:
        net = cls(**arch)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: {name}_arch {arch} is not a valid {cls.__name__}: {e}") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {path}: {name}_state is not a state dict")
    own = net.state_dict()
    missing = sorted(set(own) - set(state))
    extra = sorted(set(state) - set(own))
    if missing or extra:
        raise CheckpointError(f"checkpoint {path}: {name}_state does not match {cls.__name__}({arch}): "
                              f"missing {missing}, unexpected {extra}")
    for k, v in own.items():
        got = state[k]
        if not isinstance(got, torch.Tensor) or tuple(got.shape) != tuple(v.shape):
            shape = tuple(got.shape) if isinstance(got, torch.Tensor) else type(got).__name__
            raise CheckpointError(f"checkpoint {path}: {name}_state[{k!r}] has shape {shape}, "
                                  f"{cls.__name__}({arch}) needs {tuple(v.shape)}")
    net.load_state_dict(state)
    return net.eval()


def load_checkpoint(path) -> Tuple[PlannerNet, ExecutorNet, FeatureSpec, Dict[str, Any], Dict[str, Any]]:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Returns (planner, executor, feature_spec, config, meta); both nets in eval mode on CPU.
    Raises CheckpointError for any unusable file.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CheckpointError(f"checkpoint {path}: no such file")
    try:
        doc = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types (RuntimeError, UnpicklingError, EOFError, zip errors)
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        why = next((ln for ln in lines if ln.startswith("WeightsUnpickler error")), lines[0] if lines else "")
        raise CheckpointError(f"checkpoint {path}: cannot be read (truncated, damaged, not a torch file, or "
                              f"holding non-plain objects): {type(e).__name__}: {why}") from None
    if not isinstance(doc, dict):
        raise CheckpointError(f"checkpoint {path}: holds a {type(doc).__name__}, expected a dict")
    if doc.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"checkpoint {path}: format {doc.get('format')!r}, expected {CHECKPOINT_FORMAT!r}")
    if doc.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"checkpoint {path}: version {doc.get('version')!r} is not supported "
                              f"(this code reads version {CHECKPOINT_VERSION})")
    missing = [k for k in _KEYS if k not in doc]
    if missing:
        raise CheckpointError(f"checkpoint {path}: missing keys {missing}")
    try:
        spec = FeatureSpec.from_dict(doc["feature_spec"])
    except (ValueError, TypeError) as e:
        raise CheckpointError(f"checkpoint {path}: bad feature_spec: {e}") from None
    planner = _build(PlannerNet, doc["planner_arch"], doc["planner_state"], "planner", path)
    executor = _build(ExecutorNet, doc["executor_arch"], doc["executor_state"], "executor", path)
    want = {"planner": (spec.task_dim, spec.robot_dim), "executor": (spec.task_dim, spec.executor_robot_dim)}
    for name, net in (("planner", planner), ("executor", executor)):
        got = (net.arch["task_dim"], net.arch["robot_dim"])
        if got != want[name]:
            raise CheckpointError(f"checkpoint {path}: {name} takes task/robot feature dims {got} but the "
                                  f"feature spec (layout {spec.layout!r}) produces {want[name]}")
    config, meta = doc["config"], doc["meta"]
    if not isinstance(config, dict) or not isinstance(meta, dict):
        raise CheckpointError(f"checkpoint {path}: config and meta must be dicts")
    return planner, executor, spec, config, meta


__all__ = ["CheckpointError", "save_checkpoint", "load_checkpoint", "CHECKPOINT_FORMAT", "CHECKPOINT_VERSION"]
