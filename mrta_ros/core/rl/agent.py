"""The learned dispatcher as a policy (``make_policy("mrtagent")``) and the shipped checkpoints.

Shipped checkpoints live in the package (``mrta_ros/data/checkpoints/*.pt``)::

    mrtagent-gaussian-10.pt        pair3 features, cloned CEM pair-score rule + PPO (docs/training.md;
                                   the default of "mrtagent" until session 6)
    mrtagent-uniform-10.pt         the same recipe on uniform arrivals
    mrtagent-gaussian-30.pt        executor retrained for 30 robots, planner frozen
    mrtagent-paper-gaussian-10.pt  "mrtagent-paper": the paper's recipe (paper features, PPO only)
    mrtagent-paper-uniform-10.pt
    mrtagent-ppo-gaussian-10.pt    "mrtagent-ppo": PPO from scratch, no teacher
                                   (config/train/gaussian-ppo.yaml); the default of "mrtagent" in sessions 6-8
    mrtagent-ppo-uniform-10.pt     the same recipe on uniform arrivals
    mrtagent-nextt-gaussian-10.pt  "mrtagent": the PPO checkpoint widened to the timed look-ahead layout
                                   "nextt" (an extension: reads the tasks behind the LA), then DAgger of
                                   `plan` (config/train/gaussian-nextt.yaml); the default since session 9
    mrtagent-nextt-uniform-10.pt   the same recipe on uniform arrivals

``load_policy(name, checkpoint=None)`` takes the default file for ``name`` or
``checkpoint``: a path, or the file name / stem of a shipped checkpoint
(``"mrtagent-uniform-10"``). A missing, damaged or mismatched file raises
:class:`~mrta_ros.core.rl.checkpoint.CheckpointError`.
"""
from __future__ import annotations

import os
from importlib import resources
from typing import List, Optional

from .checkpoint import CheckpointError, load_checkpoint
from .networks import MRTAgentPolicy

#: Per learned policy name, its shipped checkpoint per training distribution (and robot count).
#: The gaussian one is the name's default (``DEFAULT_CHECKPOINTS``: what ``--policy mrtagent``
#: and the dispatcher load without ``--checkpoint``); ``mrta tables`` takes its learned rows
#: from here, so changing an entry and rerunning ``mrta tables`` regenerates exactly those rows.
#: Session 6: ``mrtagent`` is the PPO-from-scratch checkpoint (paired over 30 held-out files
#: per distribution it beats the session-5 default, docs/results.md "Which checkpoint is the
#: default"); the session-5 default stays shipped (``PREVIOUS_DEFAULT``, ``--checkpoint
#: mrtagent-gaussian-10``).
#: Session 9: ``mrtagent`` is the timed look-ahead checkpoint (layout "nextt"; paired over the same
#: 30 unseen files per distribution 4.5 % / 3.9 % below mrtagent-ppo, docs/training.md "The timed
#: look-ahead"); ``mrtagent-ppo`` keeps the PPO-from-scratch files.
TRAINED = {
    "mrtagent": {"gaussian": "mrtagent-nextt-gaussian-10.pt", "uniform": "mrtagent-nextt-uniform-10.pt",
                 "gaussian-30": "mrtagent-gaussian-30.pt"},
    "mrtagent-paper": {"gaussian": "mrtagent-paper-gaussian-10.pt", "uniform": "mrtagent-paper-uniform-10.pt"},
    "mrtagent-ppo": {"gaussian": "mrtagent-ppo-gaussian-10.pt", "uniform": "mrtagent-ppo-uniform-10.pt"},
}
DEFAULT_CHECKPOINTS = {name: files["gaussian"] for name, files in TRAINED.items()}
#: The default of ``mrtagent`` until session 6 (pair3 features, cloned CEM rule + PPO).
PREVIOUS_DEFAULT = {"gaussian": "mrtagent-gaussian-10.pt", "uniform": "mrtagent-uniform-10.pt"}
CHECKPOINT_DIR = ("data", "checkpoints")


def policy_from_checkpoint(path, deterministic: bool = True, seed: int = 0,
                           engine: str = "numpy") -> MRTAgentPolicy:
    """An :class:`MRTAgentPolicy` with planner, executor and feature spec from a checkpoint
    (raises CheckpointError). Here rather than on the class, so networks.py does not import
    checkpoint.py (which imports networks.py)."""
    planner, executor, spec, _config, _meta = load_checkpoint(path)
    return MRTAgentPolicy(planner, executor, spec, deterministic=deterministic, seed=seed, engine=engine)


def checkpoint_dir() -> str:
    """Absolute path of the package's shipped-checkpoint folder (``mrta_ros/data/checkpoints``)."""
    return str(resources.files("mrta_ros").joinpath(*CHECKPOINT_DIR))


def shipped_checkpoints() -> List[str]:
    """Absolute paths of the shipped ``*.pt`` checkpoints, sorted by name."""
    folder = resources.files("mrta_ros").joinpath(*CHECKPOINT_DIR)
    if not folder.is_dir():
        return []
    return sorted(str(p) for p in folder.iterdir() if p.name.endswith(".pt") and p.is_file())


def resolve_checkpoint(name: str, checkpoint: Optional[str] = None) -> str:
    """The checkpoint file for policy ``name``: ``checkpoint`` (path or shipped name) or the default."""
    if checkpoint is None:
        if name not in DEFAULT_CHECKPOINTS:
            raise ValueError(f"unknown learned policy {name!r} (choose from {sorted(DEFAULT_CHECKPOINTS)})")
        checkpoint = DEFAULT_CHECKPOINTS[name]
        path = os.path.join(checkpoint_dir(), checkpoint)
        if not os.path.isfile(path):
            raise CheckpointError(f"checkpoint {path}: the default checkpoint of {name!r} is not shipped "
                                  f"(shipped: {[os.path.basename(p) for p in shipped_checkpoints()]})")
        return path
    checkpoint = os.fspath(checkpoint)
    if os.path.exists(checkpoint):
        return checkpoint
    shipped = {os.path.basename(p): p for p in shipped_checkpoints()}
    for key in (checkpoint, checkpoint + ".pt"):
        if key in shipped:
            return shipped[key]
    return checkpoint  # load_checkpoint reports "no such file" with the path given


class LearnedPolicy(MRTAgentPolicy):
    """An :class:`~mrta_ros.core.rl.networks.MRTAgentPolicy` loaded from a checkpoint, under
    its registry name: the one learned-policy wrapper, with where it came from attached.

    Greedy by default (the most probable LA slot, then the most probable
    eligible robot); ``deterministic=False`` samples from ``seed``.
    Attributes besides MRTAgentPolicy's: ``name``, ``checkpoint`` (absolute path),
    ``meta`` and ``config`` from the file. A file whose networks do not match its
    feature spec raises CheckpointError.
    """

    def __init__(self, name: str, checkpoint: str, deterministic: bool = True, seed: int = 0,
                 engine: str = "numpy"):
        planner, executor, spec, config, meta = load_checkpoint(checkpoint)
        try:
            super().__init__(planner, executor, spec, deterministic=deterministic, seed=seed, engine=engine)
        except ValueError as e:
            raise CheckpointError(f"checkpoint {checkpoint}: {e}") from None
        self.name = name
        self.checkpoint = os.path.abspath(checkpoint)
        self.config = config
        self.meta = meta


def load_policy(name: str = "mrtagent", checkpoint: Optional[str] = None, *, deterministic: bool = True,
                seed: int = 0) -> LearnedPolicy:
    """The learned policy ``name`` ("mrtagent" | "mrtagent-paper" | "mrtagent-ppo") from ``checkpoint`` or
    the shipped default."""
    if name not in DEFAULT_CHECKPOINTS:
        raise ValueError(f"unknown learned policy {name!r} (choose from {sorted(DEFAULT_CHECKPOINTS)})")
    return LearnedPolicy(name, resolve_checkpoint(name, checkpoint), deterministic=deterministic, seed=seed)


__all__ = ["load_policy", "LearnedPolicy", "shipped_checkpoints", "checkpoint_dir", "resolve_checkpoint",
           "DEFAULT_CHECKPOINTS", "TRAINED", "PREVIOUS_DEFAULT", "CheckpointError"]
