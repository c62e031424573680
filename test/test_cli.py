"""The `mrta` command line contract, run as a user would (installed console script)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from reference_model import reference_run

from mrta_ros.core.config import load_model_config
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.registry import make_policy
from mrta_ros.core.scenario import load_scenario

BIN = os.path.dirname(sys.executable)
KEYS = {"cost", "trto", "ttgt", "assigned", "delivered", "makespan", "wait_mean", "wait_p95",
        "charges", "distance", "empty_distance", "decisions", "decide_seconds"}


def mrta(*args, check=True):
    exe = os.path.join(BIN, "mrta")
    cmd = [exe] if os.path.exists(exe) else [sys.executable, "-m", "mrta_ros.cli"]
    p = subprocess.run(cmd + list(args), capture_output=True, text=True, timeout=300)
    if check:
        assert p.returncode == 0, p.stderr
    return p


def test_scenario_then_evaluate_json(tmp_path):
    out = tmp_path / "s.json"
    mrta("scenario", "--dist", "uniform", "--tasks", "40", "--robots", "3", "--seed", "5", "-o", str(out))
    doc = json.loads(out.read_text())
    assert len(doc["tasks"]) == 40 and len(doc["robots"]) == 3
    for policy in ("fifo", "bfo", "matching"):
        p = mrta("evaluate", "--scenario", str(out), "--policy", policy, "--json")
        lines = p.stdout.strip().splitlines()
        assert len(lines) == 1, "stdout must be exactly one JSON object"
        row = json.loads(lines[0])
        assert KEYS <= set(row)
        assert row["delivered"] == row["assigned"] == 40
        # the command's figures are the library's; for FIFO / BFO also the independent reference's
        lib = run_episode(load_scenario(str(out)), make_policy(policy), load_model_config())
        assert (row["cost"], row["trto"], row["ttgt"]) == (lib["cost"], lib["trto"], lib["ttgt"])
        if policy != "matching":
            cost, trto, ttgt, _ = reference_run(doc, load_model_config(), policy)
            assert row["cost"] == pytest.approx(cost, rel=1e-12) and row["trto"] == pytest.approx(trto, rel=1e-12)


def test_evaluate_directory_gives_rows_and_mean(tmp_path):
    for seed in (1, 2):
        mrta("scenario", "--dist", "gaussian", "--tasks", "30", "--robots", "4", "--seed", str(seed),
             "-o", str(tmp_path / f"s{seed}.json"))
    row = json.loads(mrta("evaluate", "--scenario", str(tmp_path), "--policy", "bfo", "--json").stdout)
    assert len(row["rows"]) == 2
    assert row["cost"] == pytest.approx((row["rows"][0]["cost"] + row["rows"][1]["cost"]) / 2)
    text = mrta("evaluate", "--scenario", str(tmp_path), "--policy", "fifo").stdout
    assert "s1.json" in text and "s2.json" in text and "mean" in text and "x 10^3" in text


def test_bad_scenario_is_one_clear_line(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"floor": [64, 64], "robots": [], "docks": [], "tasks": []}')
    p = mrta("evaluate", "--scenario", str(bad), "--policy", "bfo", check=False)
    assert p.returncode == 2
    assert p.stderr.strip() == f"mrta evaluate: error: {bad}: robots: must not be empty"
    assert "Traceback" not in p.stderr


def test_scenario_to_stdout_is_the_generator():
    a = json.loads(mrta("scenario", "--dist", "gaussian", "--seed", "3", "-o", "-").stdout)
    assert len(a["tasks"]) == 505 and len(a["robots"]) == 10


def test_rollout_policy_offline_and_its_limits(tmp_path):
    out = tmp_path / "s.json"
    mrta("scenario", "--dist", "gaussian", "--tasks", "40", "--robots", "3", "--seed", "4", "-o", str(out))
    row = json.loads(mrta("evaluate", "--scenario", str(out), "--policy", "rollout", "--json").stdout)
    assert row["delivered"] == row["assigned"] == 40 and row["decide_seconds"] > 0
    p = mrta("evaluate", "--scenario", str(out), "--policy", "rollout", "--motion", "lqr_apf", check=False)
    assert p.returncode == 2 and "plans on the kinematic model" in p.stderr and "Traceback" not in p.stderr


def test_damaged_checkpoint_is_one_clear_line(tmp_path, repo_root):
    src = os.path.join(repo_root, "mrta_ros", "data", "checkpoints", "mrtagent-gaussian-10.pt")
    bad = tmp_path / "trunc.pt"
    bad.write_bytes(open(src, "rb").read()[:300])
    p = mrta("evaluate", "--policy", "mrtagent", "--checkpoint", str(bad), check=False)
    assert p.returncode == 2 and f"checkpoint {bad}" in p.stderr and "Traceback" not in p.stderr


def test_compare_is_paired_against_the_first(tmp_path):
    from mrta_ros.core.evaluate import paired_comparison

    for seed in (1, 2, 3):
        mrta("scenario", "--dist", "gaussian", "--tasks", "30", "--robots", "4", "--seed", str(seed),
             "-o", str(tmp_path / f"s{seed}.json"))
    doc = json.loads(mrta("compare", "--scenario", str(tmp_path), "-p", "bfo", "-p", "fifo", "--json",
                          "--no-progress").stdout)
    assert [r["policy"] for r in doc["rows"]] == ["bfo", "fifo"]
    for name in ("bfo", "fifo"):   # the same numbers as mrta evaluate
        ev = json.loads(mrta("evaluate", "--scenario", str(tmp_path), "--policy", name, "--json").stdout)
        assert doc["costs"][name] == [r["cost"] for r in ev["rows"]]
    assert doc["rows"][0]["diff_pct"] == 0.0 and doc["rows"][0]["lower"] == 0
    text = mrta("compare", "--scenario", str(tmp_path), "-p", "bfo", "-p", "fifo", "--no-progress").stdout
    assert "| fifo |" in text and "vs bfo" in text
    bad = mrta("compare", "--scenario", str(tmp_path), "-p", "bfo", "-p", "nosuch", check=False)
    assert bad.returncode == 2 and "unknown policy 'nosuch'" in bad.stderr
    # exact figures
    rows = paired_comparison({"a": [100.0, 200.0], "b": [90.0, 220.0]}, "a")
    assert rows[1]["diff_pct"] == pytest.approx(0.0) and rows[1]["lower"] == 1
    assert rows[1]["sd_pct"] == pytest.approx(np.std([-10.0, 10.0], ddof=1))
    with pytest.raises(ValueError, match="reference"):
        paired_comparison({"a": [1.0]}, "z")
