"""Integration over real DDS: the dispatcher drives fleet_sim's Nav2 stand-in through the
fleet_adapter (``mrta-dispatcher --fleet nav2``), real node processes, no mocks of rclpy.

(a) the default scenario at rtf 20: every task delivered once, 0 collisions (the
    adapter's observed count and the stand-in's ground truth), and the realised cost
    within 10 % of the direct interface on the same scenario, policy and rtf;
(b) a robot whose odom stops mid-run is failed by the adapter (stale_s) and a robot
    publishing garbage (NaN / off-floor poses, stamps going backwards, battery 1.7) gets
    error records with the reasons and is failed; every task is still delivered once.

Each run gets its own ROS domain (conftest.new_domain_id). Run under the shared DDS lock.
"""
import glob
import json
import os
import re
import subprocess
import sys

import pytest
from conftest import new_domain_id, ros_env

from mrta_ros.core.scenario import generate_scenario

pytestmark = pytest.mark.ros

PY = sys.executable


def nav2_env(tmp_path) -> dict:
    return ros_env(new_domain_id(), tmp_path / "ros_log")


def dispatch(tmp_path, name, *args, timeout_s=900):
    summary_file = tmp_path / f"{name}.json"
    proc = subprocess.run([PY, "-m", "mrta_ros.launch.dispatcher", "--json", "--summary-file", str(summary_file),
                           "--timeout-s", str(timeout_s - 60), *args],
                          env=nav2_env(tmp_path / name), capture_output=True, text=True, timeout=timeout_s)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    full = json.loads(summary_file.read_text())
    logs = {os.path.basename(p)[:-4]: open(p, encoding="utf-8", errors="replace").read()
            for p in glob.glob(str(tmp_path / name / "ros_log" / "mrta_dispatch_*" / "*.log"))}
    return json.loads(proc.stdout.strip().splitlines()[-1]), full, proc.stderr, logs


def delivered_once(full, n_tasks):
    assert full["delivered"] == n_tasks == full["tasks"]
    assigned = [a[0] for a in full["assignments"]]
    assert len(set(assigned)) == n_tasks  # every task committed (a reassigned one again)
    if not full["reassigned"]:
        assert len(assigned) == n_tasks


def standin_collisions(logs) -> int:
    m = re.search(r"nav2 stand-in\): collisions (\d+), min separation", logs.get("fleet_sim", ""))
    assert m, "fleet_sim's closing line (stand-in ground truth) is missing:\n" + logs.get("fleet_sim", "")[-2000:]
    return int(m.group(1))


def test_default_scenario_nav2_delivers_once_without_collisions_near_direct_cost(tmp_path):
    nav2, full, _, logs = dispatch(tmp_path, "nav2", "--fleet", "nav2", "--rtf", "20", "--policy", "bfo")
    direct, _, _, _ = dispatch(tmp_path, "direct", "--rtf", "20", "--policy", "bfo")
    delivered_once(full, nav2["tasks"])
    assert nav2["fleet"] == "nav2" and nav2["collisions"] == 0 and standin_collisions(logs) == 0
    assert nav2["failed_robots"] == 0 and nav2["rejected_inputs"] == 0
    ratio = nav2["cost"] / direct["cost"]
    print(f"\nrealised cost, default scenario, bfo, rtf 20: nav2 {nav2['cost']:.1f}, "
          f"direct {direct['cost']:.1f}, ratio {ratio:.4f}")
    assert abs(ratio - 1.0) <= 0.10, (nav2["cost"], direct["cost"])


def test_silent_and_garbage_robots_are_failed_and_their_tasks_delivered(tmp_path):
    path = tmp_path / "s30.json"
    generate_scenario(dist="gaussian", n_tasks=30, n_robots=4, seed=7).save(str(path))
    last, full, stderr, logs = dispatch(tmp_path, "faults", "--scenario", str(path), "--fleet", "nav2", "--rtf", "20",
                                        "--policy", "bfo", "--nav2-faults", "silent:r1@600,garbage:r2@610",
                                        timeout_s=600)
    delivered_once(full, 30)
    assert last["failed_robots"] == 2
    adapter = logs.get("fleet_adapter", "") + stderr
    assert re.search(r"\[r1\] no valid pose for \d+\.\d s \(stale_s 40\): failed", adapter), adapter[-3000:]
    for reason in ("pose/twist not finite", "is off the floor", "stamp went backwards", "outside [0, 1]"):
        assert re.search(r"\[fleet_adapter\] \[r2\] [^\n]*" + re.escape(reason), stderr), reason
    assert "requesting fail from the task buffer" in logs.get("fleet_adapter", "")
    # nothing the fleet had accepted was lost: r1 / r2's work went back to the buffer and was delivered
    assert last["reassigned"] >= 1
    assert standin_collisions(logs) == 0

