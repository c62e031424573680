"""Shared test helpers. Tests import the *installed* package (make test runs from test/)."""
import os

import pytest

os.environ.setdefault("ROS_LOG_DIR", os.path.join(os.environ.get("TMPDIR", "/tmp"), "mrta_ros_test_logs"))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def scenario_doc(robots, tasks, docks, floor=(12.0, 12.0)):
    """A scenario document from compact tuples: robots (x, y[, soc]), tasks (arrival, o, d)."""
    return {
        "floor": list(floor),
        "robots": [{"id": f"r{i}", "x": r[0], "y": r[1], "soc": r[2] if len(r) > 2 else 1.0}
                   for i, r in enumerate(robots)],
        "docks": [{"id": f"d{k}", "x": d[0], "y": d[1]} for k, d in enumerate(docks)],
        "tasks": [{"id": f"t{i}", "arrival": a, "origin": list(o), "destination": list(d)}
                  for i, (a, o, d) in enumerate(tasks)],
    }


def live_processes(environ_entry: str, cmd_contains=()) -> list:
    """Pids of live (not zombie) processes other than this one whose environment holds
    ``environ_entry`` (``"NAME=value"``) and, if ``cmd_contains`` is given, whose command line
    contains one of those byte strings. They are found even after being re-parented."""
    mark, me, found = environ_entry.encode(), str(os.getpid()), []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or pid == me:
            continue
        try:
            with open(f"/proc/{pid}/stat", "rb") as f:
                state = f.read().rsplit(b")", 1)[1].split()[0]
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = f.read()
            with open(f"/proc/{pid}/environ", "rb") as f:
                environ = f.read().split(b"\0")
        except (OSError, IndexError):
            continue
        if state != b"Z" and mark in environ and (not cmd_contains or any(c in cmd for c in cmd_contains)):
            found.append(int(pid))
    return found


@pytest.fixture
def repo_root():
    return REPO
