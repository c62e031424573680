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


@pytest.fixture
def repo_root():
    return REPO
