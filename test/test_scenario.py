"""Scenario files: generator, round trip, and one clear error per kind of defect."""
import copy
import json
import os

import numpy as np
import pytest
from conftest import REPO, scenario_doc
from hypothesis import given, settings
from hypothesis import strategies as st

from mrta_ros.core.config import (
    GeneratorConfig,
    ModelConfig,
    load_generator_config,
    load_model_config,
    read_ros_parameters,
)
from mrta_ros.core.scenario import ScenarioError, generate_scenario, load_scenario, parse_scenario, scenario_from_dict

GOOD = scenario_doc(robots=[(1, 1), (2, 2)], docks=[(6, 0)],
                    tasks=[(0.0, (1, 2), (3, 4)), (5.0, (4, 4), (5, 5))])


def bad(mutate):
    doc = copy.deepcopy(GOOD)
    mutate(doc)
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(doc, source="s.json")
    return str(exc.value)


def test_good_document_loads():
    sc = scenario_from_dict(GOOD)
    assert sc.n_robots == 2 and sc.n_tasks == 2 and sc.task_ids == ["t0", "t1"]


@pytest.mark.parametrize("mutate, expected", [
    (lambda d: d.pop("robots"), "robots: missing"),
    (lambda d: d["tasks"][1].pop("origin"), "tasks[1]: missing key 'origin'"),
    (lambda d: d["robots"][0].update(x="3"), "robots[0].x: expected a number, got str"),
    (lambda d: d["robots"][1].update(soc=1.5), "robots[1].soc: must be in [0, 1]"),
    (lambda d: d["tasks"][0].update(arrival=float("nan")), "tasks[0].arrival: must be finite"),
    (lambda d: d["tasks"][0].update(destination=[3, float("inf")]), "tasks[0].destination[1]: must be finite"),
    (lambda d: d["tasks"][1].update(origin=[13.0, 1.0]), "tasks[1].origin: (13.0, 1.0) is off the floor"),
    (lambda d: d["robots"][0].update(y=-0.1), "robots[0]: (1.0, -0.1) is off the floor"),
    (lambda d: d["docks"][0].update(x=99), "docks[0]: (99.0, 0.0) is off the floor"),
    (lambda d: d["robots"][1].update(id="r0"), "robots[1].id: duplicate id 'r0'"),
    (lambda d: d["tasks"][1].update(id="t0"), "tasks[1].id: duplicate id 't0'"),
    (lambda d: d["tasks"][1].update(arrival=-1.0), "tasks[1].arrival: must be >= 0"),
    (lambda d: d["tasks"][0].update(arrival=9.0), "tasks[1].arrival: 5.0 is before the previous"),
    (lambda d: d.update(robots=[]), "robots: must not be empty"),
    (lambda d: d.update(floor=[64]), "floor: expected [W, H]"),
    (lambda d: d["tasks"][0].update(origin=[1, 2, 3]), "tasks[0].origin: expected [x, y]"),
    (lambda d: d["robots"][0].update(speed=3), "robots[0]: unknown key(s) ['speed']"),
    (lambda d: d["robots"][0].update(v_max=0), "robots[0].v_max: must be positive"),
    (lambda d: d["tasks"][0].update(id=""), "tasks[0].id: id must be 1..64 characters"),
    (lambda d: d["robots"][1].update(x=1.5, y=1.2), "robots[1]: overlaps robots[0]"),
])
def test_each_defect_has_its_own_error(mutate, expected):
    message = bad(mutate)
    assert message.startswith("s.json: ")
    assert expected in message


def test_nan_literal_in_file_is_refused(tmp_path):
    p = tmp_path / "nan.json"
    p.write_text(json.dumps(GOOD).replace('"arrival": 5.0', '"arrival": NaN'))
    with pytest.raises(ScenarioError, match="NaN"):
        load_scenario(str(p))


def test_broken_json_and_missing_file(tmp_path):
    p = tmp_path / "broken.json"
    p.write_text('{"floor": [64, 64], "robots": [')
    with pytest.raises(ScenarioError, match=r"broken.json: not valid JSON: .* line 1"):
        load_scenario(str(p))
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(str(tmp_path / "nope.json"))


def test_not_an_object():
    with pytest.raises(ScenarioError, match="document: expected a JSON object, got list"):
        parse_scenario("[1, 2]")


@settings(max_examples=50, deadline=None)
@given(dist=st.sampled_from(["gaussian", "uniform"]), n=st.integers(0, 80),
       m=st.integers(1, 12), seed=st.integers(0, 2**32 - 1))
def test_generated_scenarios_round_trip_exactly(dist, n, m, seed):
    sc = generate_scenario(dist=dist, n_tasks=n, n_robots=m, seed=seed)
    again = parse_scenario(sc.to_json())
    assert again.to_dict() == sc.to_dict()
    assert np.all(np.diff(sc.task_arrival) >= 0) and np.all(sc.task_arrival >= 0)
    assert np.all((sc.task_origin >= 0) & (sc.task_origin <= 64))


@settings(max_examples=100, deadline=None)
@given(st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=5),
                    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=5),
                    max_leaves=20))
def test_junk_is_refused_cleanly(junk):
    """Anything at all either loads or raises ScenarioError: never another exception."""
    try:
        scenario_from_dict(junk)
    except ScenarioError:
        pass


def test_generator_is_seeded_and_follows_the_distributions():
    a = generate_scenario(dist="gaussian", n_tasks=505, n_robots=10, seed=1)
    b = generate_scenario(dist="gaussian", n_tasks=505, n_robots=10, seed=1)
    assert a.to_dict() == b.to_dict()
    assert a.task_ids[0] == "t0" and a.n_tasks == 505 and a.n_robots == 10
    assert abs(a.task_arrival.mean() - 600) < 10 and abs(a.task_arrival.std() - 50) < 8
    u = generate_scenario(dist="uniform", n_tasks=2000, n_robots=10, seed=2)
    assert 0 <= u.task_arrival.min() and u.task_arrival.max() <= 1000
    assert abs(u.task_arrival.mean() - 500) < 25
    assert np.all(u.robot_soc == 1.0) and len(u.dock_ids) == 4
    from scipy.spatial.distance import pdist

    crowded = generate_scenario(dist="uniform", n_tasks=1, n_robots=100, seed=3)
    assert pdist(crowded.robot_xy).min() >= 1.5
    assert u.dock_xy.tolist() == [[8, 0], [24, 0], [40, 0], [56, 0]]


def test_shipped_config_equals_spec_defaults():
    assert load_model_config(os.path.join(REPO, "config", "model.yaml")) == ModelConfig()
    assert load_generator_config(os.path.join(REPO, "config", "scenario.yaml")) == GeneratorConfig()
    # the installed copy is the one the code finds by default
    assert load_model_config() == ModelConfig()


def test_config_errors_name_the_key(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("/**:\n  ros__parameters:\n    la_lenght: 3\n")
    with pytest.raises(ValueError, match="unknown parameter.*la_lenght"):
        load_model_config(str(p))
    p.write_text("/**:\n  ros__parameters:\n    v_max_mps: -1\n")
    with pytest.raises(ValueError, match="v_max_mps=-1.0 must be a positive"):
        load_model_config(str(p))
    p.write_text("/**:\n  ros__parameters:\n    la_length: 2\nplanner:\n  ros__parameters:\n    la_length: 3\n")
    assert read_ros_parameters(str(p), "planner") == {"la_length": 3}
