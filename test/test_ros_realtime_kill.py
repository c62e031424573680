"""SIGKILL of each node in a real-time run, over real DDS (issue 14, points 1 and 5).

``dispatcher --rtf 10 --record``; task_buffer, planner, executor, fleet_sim and recorder are
each SIGKILLed once while work is under way. The dispatcher restarts each; the run ends by
itself; every task is delivered exactly once (the buffer's store); the restarted fleet_sim is
rebuilt with the work under way; ``restarts`` in --json is 5. its own ROS_DOMAIN_ID from
conftest.new_domain_id: run it under the DDS lock.
"""
import collections
import json
import os
import signal
import subprocess
import sys
import time

import conftest
import pytest
from conftest import delivered_in_store, new_domain_id, node_children

from mrta_ros.core.scenario import generate_scenario

PY = sys.executable
DOMAIN = new_domain_id()  # this module's own id in the caller's block (conftest)
N_TASKS = 40

pytestmark = pytest.mark.ros


def ros_env(tmp_path) -> dict:
    """This module's node environment (conftest.ros_env on its domain, logs under tmp_path)."""
    return conftest.ros_env(DOMAIN, tmp_path / "roslog")


def test_sigkill_of_each_node_in_real_time_loses_nothing_and_the_run_ends(tmp_path):
    """Point 1 (and 5): a real-time run (rtf 10, recorded) where task_buffer, planner, executor,
    fleet_sim and recorder are each SIGKILLed once, while work is under way: the dispatcher
    restarts each, the run ends by itself, every task is delivered exactly once (the store),
    a restarted fleet_sim is rebuilt with the work under way, and --json's restarts is 5."""
    from mrta_ros.protocol.store import TaskStore

    path = str(tmp_path / "u40.json")
    generate_scenario(dist="uniform", n_tasks=N_TASKS, n_robots=4, seed=3).save(path)
    store = str(tmp_path / "store.sqlite")
    summary_file = tmp_path / "summary.json"
    cmd = [PY, "-m", "mrta_ros.launch.dispatcher", "--scenario", path, "--policy", "bfo", "--rtf", "10",
           "--store", store, "--record", str(tmp_path / "bag"), "--json", "--summary-file", str(summary_file),
           "--max-restarts", "2", "--timeout-s", "400"]
    proc = subprocess.Popen(cmd, env=ros_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    plan = [("fleet_sim", 3), ("task_buffer", 9), ("planner", 15), ("executor", 21), ("recorder", 27)]
    killed = []
    try:
        deadline = time.monotonic() + 400
        last_kill = 0.0
        while plan and proc.poll() is None and time.monotonic() < deadline:
            name, at = plan[0]
            kids = node_children(proc.pid)
            # one at a time: the previous victim's replacement must be up first
            if delivered_in_store(store) >= at and len(kids) == 5 and time.monotonic() - last_kill > 4.0:
                os.kill(kids[name], signal.SIGKILL)
                killed.append((name, delivered_in_store(store)))
                last_kill = time.monotonic()
                plan.pop(0)
            time.sleep(0.05)
        out, err = proc.communicate(timeout=420)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert [k for k, _ in killed] == ["fleet_sim", "task_buffer", "planner", "executor", "recorder"], \
        (killed, err[-3000:])
    assert proc.returncode == 0, out[-2000:] + err[-4000:]
    for name, _ in killed:
        assert f"node {name} died with exit code -9; restarting it" in err, name
    last = json.loads(out.strip().splitlines()[-1])
    assert last["restarts"] == 5, err[-3000:]
    assert last["delivered"] == N_TASKS
    st = TaskStore(store)
    counts = collections.Counter(e["task_id"] for e in st.events("delivered"))
    assert len(st.tasks()) == N_TASKS and set(counts.values()) == {1} and len(counts) == N_TASKS
    logs = "".join(p.read_text(errors="replace") for p in (tmp_path / "bag" / "logs").glob("*.log"))
    assert "rebuilding it at t=" in logs  # the restarted fleet_sim took up the work under way
