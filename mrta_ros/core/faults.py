"""Faults and cancellations: the record, the parser, and the one validity check every fleet uses.

``check_robot_fault`` is called by ``DispatchEnv.apply_fault`` (offline and in the
task buffer) and by the fleet simulator's ``SimSession`` before it changes
anything, so a command is rejected with the same message wherever it lands.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FAULT_KINDS", "ROBOT_FAULT_KINDS", "Fault", "parse_faults", "on_floor", "check_robot_fault"]

FAULT_KINDS = ("fail", "recover", "add", "remove", "cancel")


@dataclass(frozen=True)
class Fault:
    """A scheduled fault or cancellation: ``kind`` on ``target`` (robot or task id) at ``time``."""

    time: float
    kind: str
    target: str
    xy: tuple | None = None  # add: where the robot joins (default: a free spot near the centre)


def parse_faults(spec: str) -> list:
    """Parse ``fail:r3@400,recover:r3@700,add:r10@500,add:r11@600/12.5/40,remove:r4@800,
    cancel:t7@300`` (times in sim seconds) into sorted :class:`Fault` records."""
    out = []
    for i, item in enumerate(x.strip() for x in spec.split(",") if x.strip()):
        try:
            kind, rest = item.split(":", 1)
            target, when = rest.split("@", 1)
            parts = when.split("/")
            time_s = float(parts[0])
            xy = (float(parts[1]), float(parts[2])) if len(parts) == 3 else None
            if len(parts) not in (1, 3):
                raise ValueError
        except ValueError:
            raise ValueError(f"fault #{i + 1} {item!r}: expected KIND:ID@TIME "
                             f"(or add:ID@TIME/X/Y), KIND one of {', '.join(FAULT_KINDS)}") from None
        if kind not in FAULT_KINDS:
            raise ValueError(f"fault #{i + 1} {item!r}: unknown kind {kind!r} "
                             f"(one of {', '.join(FAULT_KINDS)})")
        if not np.isfinite(time_s) or time_s < 0 or not target:
            raise ValueError(f"fault #{i + 1} {item!r}: time must be a finite number >= 0 and the id "
                             "non-empty")
        out.append(Fault(time_s, kind, target, xy))
    return sorted(out, key=lambda f: f.time)


#: The faults that target a robot (``cancel`` targets a task).
ROBOT_FAULT_KINDS = ("fail", "recover", "add", "remove")


def on_floor(xy, floor) -> bool:
    """True when ``xy`` [m] lies on the floor [0, W] x [0, H] (edges included)."""
    return bool(0.0 <= xy[0] <= floor[0] and 0.0 <= xy[1] <= floor[1])


def check_robot_fault(kind: str, robot_id: str, index, *, failed, removed=None, xy=None, floor=None):
    """Check a robot fault against the fleet's state before anything changes.

    ``index`` maps robot id -> fleet index (a dict, or a sequence of ids); ``failed`` /
    ``removed`` are the fleet's bool arrays; ``xy`` and ``floor`` [m] are needed for
    ``add``. Returns the robot's index (None for ``add``). Raises ValueError naming
    the robot and what is wrong: unknown id, already exists, off the floor, removed,
    already failed, not failed, or an unknown kind.
    """
    if not isinstance(index, dict):
        index = {rid: j for j, rid in enumerate(index)}
    if kind == "add":
        if robot_id in index:
            raise ValueError(f"robot {robot_id!r} already exists")
        if not on_floor(xy, floor):
            raise ValueError(f"robot {robot_id!r}: ({xy[0]}, {xy[1]}) is off the floor")
        return None
    j = index.get(robot_id)
    if j is None:
        raise ValueError(f"unknown robot {robot_id!r}")
    if removed is not None and removed[j]:
        raise ValueError(f"robot {robot_id!r} has been removed")
    if kind not in ROBOT_FAULT_KINDS:
        raise ValueError(f"unknown fault kind {kind!r}")
    if kind == "fail" and failed[j]:
        raise ValueError(f"robot {robot_id!r} has already failed")
    if kind == "recover" and not failed[j]:
        raise ValueError(f"robot {robot_id!r} has not failed")
    return j
