"""The user-facing commands not covered by test_cli.py, run as a user would, on tiny inputs:
evaluate --inject / --model-config / --motion lqr_apf / the embedded default scenario /
the mrtagent, pairscore and rollout-uniform policies; compare -p NAME=PATH; mrta cem;
mrta plot (episode and training); mrta run --offline. Each result is checked against the
library called in this process (the same numbers), and the policies' figures where an
exact answer exists."""
import json

import pytest
from test_cli import mrta
from test_train import check_png

from mrta_ros.cli import default_scenario_path
from mrta_ros.core.config import load_model_config
from mrta_ros.core.env import DispatchEnv, parse_faults
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.registry import make_policy
from mrta_ros.core.scenario import generate_scenario, load_scenario

FIGURES = ("cost", "trto", "ttgt", "delivered", "makespan", "charges", "distance")


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "s.json"
    generate_scenario(dist="gaussian", n_tasks=30, n_robots=3, seed=12).save(str(path))
    return str(path)


def evaluate(*args):
    return json.loads(mrta("evaluate", *args, "--json").stdout)


def same(row, offline, keys=FIGURES):
    assert {k: row[k] for k in keys} == {k: offline[k] for k in keys}


def test_evaluate_inject_equals_the_library(small):
    spec = "fail:r1@560,recover:r1@650,add:r3@580,remove:r2@600,cancel:t20@570,fail:r9@590"
    row = evaluate("--scenario", small, "--policy", "bfo", "--inject", spec)
    cfg = load_model_config()
    env = DispatchEnv(load_scenario(small), cfg, faults=parse_faults(spec))
    offline = run_episode(env.scenario, make_policy("bfo"), cfg, env=env)
    same(row, offline, FIGURES + ("failed_robots", "reassigned", "cancelled", "rejected_inputs"))
    assert row["failed_robots"] == 1 and row["cancelled"] == 1 and row["rejected_inputs"] == 1
    bad = mrta("evaluate", "--scenario", small, "--inject", "melt:r1@5", check=False)
    assert bad.returncode == 2 and "unknown kind 'melt'" in bad.stderr and "Traceback" not in bad.stderr


def test_evaluate_model_config_is_used(small, tmp_path):
    """Non-default L, Q, alpha and dwell times from a model YAML change the run as the library
    says (and differ from the defaults)."""
    yml = tmp_path / "model.yaml"
    yml.write_text("/**:\n  ros__parameters:\n    la_length: 2\n    max_unstarted: 2\n    alpha: 0.5\n"
                   "    pickup_s: 4.0\n    dropoff_s: 2.5\n")
    cfg = load_model_config(str(yml))
    assert (cfg.la_length, cfg.max_unstarted, cfg.alpha, cfg.pickup_s, cfg.dropoff_s) == (2, 2, 0.5, 4.0, 2.5)
    row = evaluate("--scenario", small, "--policy", "fifo", "--model-config", str(yml))
    same(row, run_episode(load_scenario(small), make_policy("fifo"), cfg))
    assert row["cost"] != evaluate("--scenario", small, "--policy", "fifo")["cost"]
    yml.write_text("/**:\n  ros__parameters:\n    la_length: 0\n")
    bad = mrta("evaluate", "--scenario", small, "--model-config", str(yml), check=False)
    assert bad.returncode == 2 and "la_length" in bad.stderr and "Traceback" not in bad.stderr


def test_evaluate_lqr_apf_equals_the_library(small):
    row = evaluate("--scenario", small, "--policy", "bfo", "--motion", "lqr_apf")
    offline = run_episode(load_scenario(small), make_policy("bfo"), load_model_config(), motion="lqr_apf")
    same(row, offline, FIGURES + ("collisions",))
    assert row["delivered"] == 30 and row["collisions"] == 0


def test_evaluate_without_scenario_uses_the_embedded_one():
    row = evaluate("--policy", "bfo")
    sc = load_scenario(default_scenario_path())
    assert (sc.n_tasks, sc.n_robots) == (505, 10)
    same(row, run_episode(sc, make_policy("bfo"), load_model_config()))


@pytest.mark.parametrize("policy", ["mrtagent", "rollout-uniform"])
def test_evaluate_learned_and_rollout_policies(small, policy):
    row = evaluate("--scenario", small, "--policy", policy)
    same(row, run_episode(load_scenario(small), make_policy(policy), load_model_config()))
    assert row["delivered"] == 30


def test_cem_then_pairscore_evaluate_and_compare(small, tmp_path):
    """mrta cem on a tiny search writes cem.json; evaluate --policy pairscore and compare
    -p pairscore=PATH use those weights (the library's numbers)."""
    out = tmp_path / "cem"
    p = mrta("cem", "--dist", "gaussian", "--out", str(out), "--robots", "3", "--scenarios", "1",
             "--generations", "1", "--popsize", "2", "--elite", "1", "--no-progress")
    doc = json.loads((out / "cem.json").read_text())
    assert len(doc["weights"]) == 6 and len(doc["history"]) == 1 and str(out / "cem.json") in p.stdout
    row = evaluate("--scenario", small, "--policy", "pairscore", "--checkpoint", str(out / "cem.json"))
    same(row, run_episode(load_scenario(small), make_policy("pairscore", checkpoint=str(out / "cem.json")),
                          load_model_config()))
    cmp = json.loads(mrta("compare", "--scenario", small, "-p", "bfo", "-p", f"pairscore={out / 'cem.json'}",
                          "--json", "--no-progress").stdout)
    label = f"pairscore={out / 'cem.json'}"
    assert [r["policy"] for r in cmp["rows"]] == ["bfo", label]
    assert cmp["costs"][label] == [row["cost"]]
    bad = mrta("cem", "--dist", "gaussian", "--out", str(out), "--popsize", "1", "--elite", "2", check=False)
    assert bad.returncode == 2 and "elite" in bad.stderr


@pytest.mark.slow  # the episode plot runs the simulator with a trace: about a minute
def test_plot_episode_and_training(small, tmp_path):
    png = tmp_path / "ep.png"
    mrta("plot", "--scenario", small, "--policy", "bfo", "-o", str(png))
    check_png(png, (715, 1540))  # 14 x 6.5 in at 110 dpi
    run = tmp_path / "run"
    run.mkdir()
    rows = ["episode,agent,charts/episode_cost"] + [f"{k},{'planner' if k < 5 else 'executor'},{2000 - k}"
                                                    for k in range(10)]
    (run / "log.csv").write_text("\n".join(rows) + "\n")
    curve = tmp_path / "curve.png"
    mrta("plot", "training", str(run), "-o", str(curve))
    check_png(curve, (504, 960))
    bad = mrta("plot", "training", "-o", str(curve), check=False)
    assert bad.returncode == 2 and "at least one run directory" in bad.stderr
    bad = mrta("plot", "training", str(tmp_path), "-o", str(curve), check=False)
    assert bad.returncode == 2 and "no training log" in bad.stderr
    bad = mrta("plot", "--scenario", small, "--motion", "kinematic", "-o", str(png), check=False)
    assert bad.returncode == 2 and "need the simulator" in bad.stderr


def test_run_offline_prints_the_three_baselines_on_the_embedded_scenario():
    text = mrta("run", "--offline").stdout
    assert "offline evaluation of the embedded default scenario" in text
    sc = load_scenario(default_scenario_path())
    for policy in ("fifo", "bfo", "matching"):
        cost = run_episode(sc, make_policy(policy), load_model_config())["cost"]
        assert f"{cost / 1e3:.3f}" in text or f"{cost / 1e3:.2f}" in text, (policy, cost)
