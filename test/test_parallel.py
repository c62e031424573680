"""The parallel map (mrta_ros/core/parallel.py) and the commands built on it: `mrta compare` and
`mrta cem` give the same answers with --workers N and on Ray as with one worker."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from mrta_ros.core import parallel
from mrta_ros.core.episodes import evaluate_job
from mrta_ros.core.parallel import parallel_map
from mrta_ros.core.rl.pairscore import CEMConfig, cem_search, episode_cost
from mrta_ros.core.scenario import generate_scenario

BIN = os.path.dirname(sys.executable)
# make test installs the Ray extra (make setup-ray) and sets this: there the Ray tests must run
REQUIRE_RAY = os.environ.get("MRTA_REQUIRE_RAY") == "1"


def mrta(*args):
    p = subprocess.run([os.path.join(BIN, "mrta"), *args], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    return p.stdout


@pytest.fixture(scope="module")
def scenario_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("sc")
    for seed in (1, 2, 3):
        generate_scenario(dist="gaussian" if seed % 2 else "uniform", n_tasks=50, n_robots=4,
                          seed=seed).save(str(d / f"s{seed}.json"))
    return d


def _costs(rows):
    return [r["cost"] for r in rows]


def test_workers_map_is_the_loop_in_order(scenario_dir):
    files = sorted(str(p) for p in scenario_dir.iterdir())
    items = [(f, pol, None, "kinematic", None) for pol in ("fifo", "bfo", "matching") for f in files]
    serial = [evaluate_job(x) for x in items]
    two = parallel_map(evaluate_job, items, workers=2)
    assert _costs(two) == _costs(serial)          # bit-identical and in the order of the items
    assert len(set(_costs(serial))) == len(items)  # distinct answers: a reordering would show
    assert [r["delivered"] for r in two] == [50] * len(items)
    # the kept pool answers a second call the same
    assert _costs(parallel_map(evaluate_job, items[::-1], workers=2)) == _costs(serial)[::-1]
    parallel.shutdown()
    assert parallel._POOLS == {}


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_bad_workers_is_a_clear_error(bad):
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        parallel_map(abs, [1], workers=bad)


def test_ray_missing_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ValueError, match="Ray is not installed.*make setup-ray"):
        parallel_map(abs, [1], ray="auto")


def test_compare_workers_equals_one_worker(scenario_dir):
    args = ["compare", "--scenario", str(scenario_dir), "-p", "bfo", "-p", "matching", "-p", "fifo",
            "--json", "--no-progress"]
    one = json.loads(mrta(*args))
    two = json.loads(mrta(*args, "--workers", "2"))
    assert two == one
    assert len(one["costs"]["bfo"]) == 3 and one["rows"][0]["policy"] == "bfo"


def test_compare_rejects_bad_workers(scenario_dir):
    p = subprocess.run([os.path.join(BIN, "mrta"), "compare", "--scenario", str(scenario_dir), "-p", "bfo",
                        "--workers", "0"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "--workers: must be an integer >= 1, got '0'" in p.stderr


def _cem_doc(out):
    with open(os.path.join(out, "cem.json")) as f:
        doc = json.load(f)
    for row in doc["history"]:
        row.pop("wall_s")  # the only wall-clock field
    return doc


def test_cem_workers_equals_one_worker(tmp_path):
    common = ["cem", "--dist", "uniform", "--seed", "4", "--robots", "3", "--scenarios", "2",
              "--generations", "2", "--popsize", "4", "--elite", "2", "--no-progress"]
    mrta(*common, "--out", str(tmp_path / "w1"))
    mrta(*common, "--out", str(tmp_path / "w2"), "--workers", "2")
    one, two = _cem_doc(tmp_path / "w1"), _cem_doc(tmp_path / "w2")
    assert two == one
    assert one["weights"] != [0.0] * 6 and len(one["history"]) == 2


def _ray():
    if REQUIRE_RAY:
        import ray
    else:
        ray = pytest.importorskip("ray", reason="Ray is an optional extra (make setup-ray); "
                                                "make test installs it and runs this test")
    return ray


def test_ray_cem_and_map_equal_one_worker(scenario_dir):
    """A local Ray with 2 CPUs, started here: the same episodes and the same CEM search."""
    ray = _ray()
    cfg = CEMConfig(dist="gaussian", n_tasks=60, n_robots=3, n_scenarios=2, generations=2, popsize=4,
                    elite=2, seed=1)
    files = sorted(str(p) for p in scenario_dir.iterdir())
    items = [(f, pol, None, "kinematic", None) for pol in ("bfo", "matching") for f in files]
    serial_rows = [evaluate_job(x) for x in items]
    serial_cem = cem_search(cfg)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        assert _costs(parallel_map(evaluate_job, items, ray="auto")) == _costs(serial_rows)
        on_ray = cem_search(cfg, ray="auto")
        sc = generate_scenario(dist="uniform", n_tasks=30, n_robots=2, seed=9)
        assert parallel_map(episode_cost, [(None, sc, None)], ray="auto") == [episode_cost((None, sc, None))]
    finally:
        ray.shutdown()
    for r in serial_cem["history"] + on_ray["history"]:
        r.pop("wall_s")
    assert on_ray == serial_cem
    assert np.isfinite(serial_cem["cost"])


def test_ray_local_from_the_command_line(scenario_dir):
    """`mrta compare --ray local --workers 2` starts its own Ray and answers as one worker does."""
    _ray()
    args = ["compare", "--scenario", str(scenario_dir), "-p", "bfo", "-p", "matching", "--json", "--no-progress"]
    assert json.loads(mrta(*args, "--ray", "local", "--workers", "2")) == json.loads(mrta(*args))
