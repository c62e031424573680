"""The main job and the dispatcher's remaining flags over real DDS (a domain per test):

- ``mrta run`` (lockstep, recorded to runs/latest) with extra dispatcher flags, among them
  ``--model-config`` with non-default L, Q, alpha and dwell times: the run equals the
  offline lqr_apf run under that model; the recording holds every task's delivery once,
  its start once with the per-task TRTO / TTGT that add up to the summary's, and
  /mrta/metrics as the running account (the model's alpha, the model's L, non-decreasing,
  ending with the final figures: the summary's cost);
- ``--rtf max`` and a real-time run (rtf 1) of a tiny scenario each run to completion.
"""
import json
import os
import subprocess
import sys

import pytest
from conftest import new_domain_id, ros_env

from mrta_ros.core.config import load_model_config
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.registry import make_policy
from mrta_ros.core.scenario import generate_scenario, load_scenario, scenario_from_dict

pytestmark = pytest.mark.ros

HUNG_S = 900  # [s wall] only ends a hung run
BIN = os.path.dirname(sys.executable)


def _mrta():
    exe = os.path.join(BIN, "mrta")
    return [exe] if os.path.exists(exe) else [sys.executable, "-m", "mrta_ros.cli"]


@pytest.fixture(scope="module")
def mrta_run(tmp_path_factory):
    """One ``mrta run`` (lockstep, recorded to runs/latest under a fresh working directory)
    with extra dispatcher flags: a small scenario, bfo, and a model YAML with non-default
    L, Q, alpha and dwell times."""
    tmp = tmp_path_factory.mktemp("mrta_run")
    scenario = tmp / "s.json"
    sc = generate_scenario(dist="gaussian", n_tasks=25, n_robots=3, seed=9)
    sc.save(str(scenario))
    yml = tmp / "model.yaml"
    yml.write_text("/**:\n  ros__parameters:\n    la_length: 2\n    max_unstarted: 2\n    alpha: 0.5\n"
                   "    pickup_s: 3.0\n    dropoff_s: 1.5\n")
    summary_file = tmp / "summary.json"
    (tmp / "runs" / "latest").mkdir(parents=True)
    (tmp / "runs" / "latest" / "stale.txt").write_text("from an earlier run")
    proc = subprocess.run(_mrta() + ["run", "--scenario", str(scenario), "--policy", "bfo", "--json",
                                     "--summary-file", str(summary_file), "--model-config", str(yml)],
                          cwd=tmp, env=ros_env(new_domain_id(), tmp / "roslog"), capture_output=True,
                          text=True, timeout=HUNG_S)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return {"dir": tmp, "sc": sc, "scenario": str(scenario), "cfg": load_model_config(str(yml)),
            "summary": json.loads(summary_file.read_text()), "latest": tmp / "runs" / "latest"}


@pytest.mark.slow
def test_mrta_run_equals_offline_under_the_model_config(mrta_run):
    full, cfg = mrta_run["summary"], mrta_run["cfg"]
    offline = run_episode(load_scenario(mrta_run["scenario"]), make_policy("bfo"), cfg, motion="lqr_apf")
    assert [tuple(a) for a in full["assignments"]] == [tuple(a) for a in offline["assignments"]]
    for key in ("cost", "trto", "ttgt", "delivered", "makespan", "charges", "distance"):
        assert full[key] == offline[key], key
    latest = mrta_run["latest"]
    assert not (latest / "stale.txt").exists()  # the previous latest run is replaced
    assert (latest / "metadata.yaml").is_file() and len(list(latest.glob("*.mcap"))) == 1
    assert (latest / "logs" / "task_buffer.log").is_file()


@pytest.mark.slow
def test_mrta_run_recording_holds_every_delivery_and_the_metrics(mrta_run):
    from mcap_ros2.reader import read_ros2_messages

    from mrta_msgs_py import convert, records, topics

    full, sc = mrta_run["summary"], mrta_run["sc"]
    events, metrics = [], []
    for m in read_ros2_messages(str(next(mrta_run["latest"].glob("*.mcap")))):
        if m.channel.topic == topics.TASK_EVENTS:
            events.append(records.decode("task_event", m.ros_msg.data))
        elif m.channel.topic == topics.METRICS:
            metrics.append(convert.metrics_values(m.ros_msg))
    delivered = [e for e in events if e["event"] == "delivered"]
    assert sorted(e["task_id"] for e in delivered) == sorted(sc.task_ids)  # each exactly once
    # TRTO / TTGT are known when a task starts: its started event carries them (no faults here:
    # one start per task), and its delivery names the same execution start
    started = {e["task_id"]: e for e in events if e["event"] == "started"}
    assert len(started) == len([e for e in events if e["event"] == "started"]) == 25
    assert sum(e["trto"] for e in started.values()) == pytest.approx(full["trto"], rel=1e-9)
    assert sum(e["ttgt"] for e in started.values()) == pytest.approx(full["ttgt"], rel=1e-9)
    for e in delivered:
        assert e["exec_start"] == started[e["task_id"]]["exec_start"] and e["delivery"] == e["stamp"]
    assert metrics, "no /mrta/metrics recorded"
    for m in metrics:  # the running account, under the model's alpha 0.5 and L 2
        assert m["tasks"] == 25 and 0 <= m["delivered"] <= 25 and m["lookahead_len"] <= 2
        assert m["cost"] == pytest.approx(m["sum_trto_m"] + 0.5 * m["sum_ttgt_s"], rel=1e-9, abs=1e-9)
    for a, b in zip(metrics, metrics[1:], strict=False):
        assert b["now_s"] >= a["now_s"] and b["delivered"] >= a["delivered"] and b["cost"] >= a["cost"] - 1e-9
    # the final figures go out on /mrta/metrics with the final summary (task_buffer)
    last = metrics[-1]
    assert last["finished"] and last["delivered"] == last["assigned"] == 25
    assert last["cost"] == pytest.approx(full["cost"], rel=1e-9)


def _tiny(tmp_path):
    """Two robots, four short tasks arriving in the first 2 s: seconds of real time."""
    doc = {"floor": [20.0, 20.0],
           "robots": [{"id": "r0", "x": 2.0, "y": 2.0, "soc": 1.0}, {"id": "r1", "x": 10.0, "y": 2.0, "soc": 1.0}],
           "docks": [{"id": "d0", "x": 0.0, "y": 0.0}],
           "tasks": [{"id": f"t{k}", "arrival": 0.5 * k, "origin": [2.0 + 2 * k, 4.0],
                      "destination": [2.0 + 2 * k, 7.0]} for k in range(4)]}
    scenario_from_dict(doc)
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(doc))
    return str(path)


def test_real_time_default_policy_reads_the_next_tasks_and_answers_each_lookahead_once(tmp_path, ros_domain):
    """The default mrtagent (layout nextt: the dispatcher sends it the buffer, cut to the next 5
    tasks, lookahead_behind_max) in real time, not lockstep: 12 tasks in the first 2 s, so most
    epochs have tasks behind the LA. Every task is delivered and no input is rejected (on a cold
    numba cache, a first decision slow enough to make the buffer repeat its lookahead gave
    rejected stale answers before the policy warm-up; with a warm cache this does not test that)."""
    doc = {"floor": [20.0, 20.0],
           "robots": [{"id": "r0", "x": 2.0, "y": 2.0, "soc": 1.0}, {"id": "r1", "x": 10.0, "y": 2.0, "soc": 1.0}],
           "docks": [{"id": "d0", "x": 0.0, "y": 0.0}],
           "tasks": [{"id": f"t{k}", "arrival": 0.15 * k, "origin": [2.0 + 1.3 * k, 4.0 + (k % 3)],
                      "destination": [2.0 + 1.3 * k, 9.0 + (k % 4)]} for k in range(12)]}
    scenario_from_dict(doc)
    path = tmp_path / "twelve.json"
    path.write_text(json.dumps(doc))
    summary_file = tmp_path / "summary.json"
    proc = subprocess.run([sys.executable, "-m", "mrta_ros.launch.dispatcher", "--scenario", str(path),
                           "--policy", "mrtagent", "--rtf", "max", "--json", "--summary-file", str(summary_file)],
                          env=ros_env(ros_domain, tmp_path / "roslog"), capture_output=True, text=True,
                          timeout=HUNG_S)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    last = json.loads(proc.stdout.strip().splitlines()[-1])
    full = json.loads(summary_file.read_text())
    assert last["delivered"] == full["delivered"] == 12 and full["final"] and not full["lockstep"]
    assert sorted(t for t, _, _ in full["assignments"]) == sorted(f"t{k}" for k in range(12))
    assert last["rejected_inputs"] == 0 and last["collisions"] == 0 and last["restarts"] == 0


@pytest.mark.parametrize("rtf", ["max", "1"])
def test_real_time_runs_to_completion(tmp_path, ros_domain, rtf):
    path = _tiny(tmp_path)
    summary_file = tmp_path / "summary.json"
    proc = subprocess.run([sys.executable, "-m", "mrta_ros.launch.dispatcher", "--scenario", path, "--policy", "bfo",
                           "--rtf", rtf, "--json", "--summary-file", str(summary_file)],
                          env=ros_env(ros_domain, tmp_path / "roslog"), capture_output=True, text=True,
                          timeout=HUNG_S)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    last = json.loads(proc.stdout.strip().splitlines()[-1])
    full = json.loads(summary_file.read_text())
    assert last["delivered"] == full["delivered"] == 4 and full["final"] and not full["lockstep"]
    assert sorted(t for t, _, _ in full["assignments"])[:4] == ["t0", "t1", "t2", "t3"]
    assert last["collisions"] == 0 and last["restarts"] == 0
