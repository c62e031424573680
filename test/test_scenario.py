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
    """Anything at all either loads (and then reads back as itself) or raises ScenarioError
    naming the source and where: never another exception. (It passed with the parser
    replaced by ``return None``; now a refusal must say where and a load must round-trip.)"""
    try:
        sc = scenario_from_dict(junk)
    except ScenarioError as exc:
        assert str(exc).startswith("scenario: ") and str(exc).count(": ") >= 2, str(exc)
    else:
        assert scenario_from_dict(sc.to_dict()).to_dict() == sc.to_dict()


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


# --------------------------------------------------------------------------
# exact messages, boundaries, the round trip and the documented draw order
# (mutation testing of core/scenario.py)
# --------------------------------------------------------------------------

def _doc(**over):
    doc = {"floor": [30.0, 20.0], "name": "wide",
           "robots": [{"id": "r0", "x": 1.0, "y": 2.0, "soc": 0.0, "v_max": 1.5, "a_max": 0.7, "radius": 0.4},
                      {"id": "r1", "x": 30.0, "y": 20.0, "soc": 1.0}],
           "docks": [{"id": "d0", "x": 0.0, "y": 20.0}],
           "tasks": [{"id": "t0", "arrival": 0.0, "origin": [3.0, 4.0], "destination": [29.0, 1.0]},
                     {"id": "t1", "arrival": 5.0, "origin": [30.0, 0.0], "destination": [2.0, 19.0]}]}
    doc.update(over)
    return doc


def _refused(doc, msg, source="scenario"):
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(doc) if source == "scenario" else scenario_from_dict(doc, source=source)
    assert str(err.value) == msg, str(err.value)


def test_round_trip_keeps_every_field_on_a_non_square_floor(tmp_path):
    doc = {k: v for k, v in _doc().items() if k != "name"}  # the name is not written back
    sc = scenario_from_dict(_doc())
    assert sc.to_dict() == doc and sc.name == "wide"
    path = tmp_path / "s.json"
    sc.save(str(path))
    text = path.read_text("utf-8")
    assert text.endswith("}\n") and json.loads(text) == doc
    back = load_scenario(str(path))
    assert back.to_dict() == doc and back.name == str(path)
    assert scenario_from_dict(doc).name == ""
    assert scenario_from_dict(dict(doc, meta={"any": 1})).to_dict() == doc  # meta allowed, not kept


def test_boundaries_that_are_valid():
    # SOC 0 and 1, robots and points exactly on the far edges (x = W, y = H), W and H below 1,
    # an id of exactly MAX_ID_LEN characters, no docks, robots exactly touching (gap 0)
    from mrta_ros.core.scenario import MAX_ID_LEN

    scenario_from_dict(_doc())
    small = {"floor": [0.5, 0.8], "robots": [{"id": "r" * MAX_ID_LEN, "x": 0.5, "y": 0.8, "soc": 1.0}],
             "docks": [], "tasks": []}
    assert scenario_from_dict(small).robot_ids == ["r" * MAX_ID_LEN]
    row = {"floor": [10, 10], "docks": [], "tasks": [],
           "robots": [{"id": f"r{i}", "x": 1.0 + i, "y": 1.0, "soc": 1.0} for i in range(3)]}
    assert scenario_from_dict(row).n_robots == 3  # radii 0.5: 1.0 m apart is touching, not overlapping


def test_refusals_exactly():
    _refused(dict(_doc(), colour=1, extra=2), "scenario: document: unknown top-level key(s) ['colour', 'extra']")
    _refused({k: v for k, v in _doc().items() if k != "floor"}, "scenario: floor: missing")
    _refused(_doc(floor=["a", 1]), "scenario: floor[0]: expected a number, got str 'a'")
    _refused(_doc(floor=[1, None]), "scenario: floor[1]: expected a number, got NoneType None")
    for floor in ([0, 20], [30, 0], [-1, -1]):
        _refused(_doc(floor=floor), f"scenario: floor: W and H must be positive, got {[float(v) for v in floor]}")
    _refused(_doc(robots=[]), "scenario: robots: must not be empty")
    _refused(_doc(robots={}), "scenario: robots: expected a list, got dict")
    _refused(_doc(docks=[3]), "scenario: docks[0]: expected an object, got int")
    r = _doc()["robots"]
    _refused(_doc(robots=[dict(r[0], id=7)]), "scenario: robots[0].id: expected a string id, got int 7")
    _refused(_doc(robots=[r[0], dict(r[1], id="r0")]),
             "scenario: robots[1].id: duplicate id 'r0' (first used at robots[0].id)")
    _refused(_doc(robots=[dict(r[0], y="2")]), "scenario: robots[0].y: expected a number, got str '2'")
    _refused(_doc(robots=[dict(r[0], soc=-0.1)]), "scenario: robots[0].soc: must be in [0, 1], got -0.1")
    _refused(_doc(robots=[dict(r[0], soc="x")]), "scenario: robots[0].soc: expected a number, got str 'x'")
    _refused(_doc(robots=[dict(r[0], radius="x")]), "scenario: robots[0].radius: expected a number, got str 'x'")
    off = "is off the floor [0, 30.0] x [0, 20.0]"
    _refused(_doc(robots=[dict(r[0], x=30.5)]), f"scenario: robots[0]: (30.5, 2.0) {off}")
    _refused(_doc(robots=[dict(r[0], y=20.5)]), f"scenario: robots[0]: (1.0, 20.5) {off}")
    d = _doc()["docks"][0]
    _refused(_doc(docks=[{"x": 1, "y": 1}]), "scenario: docks[0]: missing key 'id'")
    _refused(_doc(docks=[dict(d, id="")]), "scenario: docks[0].id: id must be 1..64 characters, got ''")
    _refused(_doc(docks=[dict(d, x="0")]), "scenario: docks[0].x: expected a number, got str '0'")
    _refused(_doc(docks=[dict(d, y="0")]), "scenario: docks[0].y: expected a number, got str '0'")
    t = _doc()["tasks"]
    _refused(_doc(tasks=[t[0], dict(t[1], origin=["0", 1])]),
             "scenario: tasks[1].origin[0]: expected a number, got str '0'")
    late = [dict(t[0], arrival=1.0), dict(t[1], arrival=9.0), {"id": "t2", "arrival": 4.0, "origin": [1, 1],
                                                               "destination": [2, 2]}]
    _refused(_doc(tasks=late), "scenario: tasks[2].arrival: 4.0 is before the previous task's 9.0 "
                               "(tasks must be sorted by arrival)")
    big = [dict(r[0], radius=2.0, x=3.0), dict(r[1], x=5.0, y=2.0)]  # 2 m apart, radii 2 + 0.5
    _refused(_doc(robots=big), "scenario: robots[1]: overlaps robots[0] ('r1' and 'r0' start 2.000 m apart, "
                               "closer than their radii)")


def test_parse_and_load_name_their_source(tmp_path):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(json.dumps(_doc(robots=[])))
    assert str(err.value) == "scenario: robots: must not be empty"
    with pytest.raises(ScenarioError) as err:
        parse_scenario(json.dumps(_doc(robots=[])), source="x.json")
    assert str(err.value) == "x.json: robots: must not be empty"
    bad = tmp_path / "latin1.json"
    bad.write_bytes(b'{"name": "\xe9"}')
    with pytest.raises(ScenarioError) as err:
        load_scenario(str(bad))
    assert str(err.value) == f"{bad}: not a UTF-8 text file"


def test_generator_refusals_exactly():
    for kw, msg in [(dict(dist="poisson", n_tasks=1, n_robots=1),
                     "dist must be 'gaussian' or 'uniform', got 'poisson'"),
                    (dict(dist="uniform", n_tasks=-1, n_robots=1), "need n_robots >= 1 and n_tasks >= 0, got 1, -1"),
                    (dict(dist="uniform", n_tasks=1, n_robots=0), "need n_robots >= 1 and n_tasks >= 0, got 0, 1")]:
        with pytest.raises(ScenarioError) as err:
            generate_scenario(seed=0, **kw)
        assert str(err.value) == msg
    from mrta_ros.core.config import GeneratorConfig

    tight = GeneratorConfig(floor_w_m=3.0, floor_h_m=2.0, min_robot_separation_m=5.0)
    with pytest.raises(ScenarioError) as err:
        generate_scenario(dist="uniform", n_tasks=0, n_robots=2, seed=0, gen=tight)
    assert str(err.value) == "cannot place 2 robots 5.0 m apart on a 3.0 x 2.0 m floor"


@pytest.mark.parametrize("dist", ["gaussian", "uniform"])
def test_generator_follows_its_documented_draw_order(dist):
    """One robot (nothing to redraw) on a non-square floor: robot position, origins,
    destinations, arrivals from default_rng(seed) in that order, arrivals sorted stably
    (gaussian ones clipped at 0), the generator's docks."""
    from mrta_ros.core.config import GeneratorConfig

    gen = GeneratorConfig(floor_w_m=40.0, floor_h_m=10.0, gaussian_mean_s=5.0, gaussian_std_s=10.0)
    sc = generate_scenario(dist=dist, n_tasks=30, n_robots=1, seed=11, gen=gen)
    rng = np.random.default_rng(11)
    floor = np.array([40.0, 10.0])
    robot = rng.uniform(0.0, 1.0, (1, 2)) * floor
    origin = rng.uniform(0.0, 1.0, (30, 2)) * floor
    dest = rng.uniform(0.0, 1.0, (30, 2)) * floor
    raw = rng.normal(5.0, 10.0, 30) if dist == "gaussian" else rng.uniform(0.0, 1000.0, 30)
    arrival = np.maximum(raw, 0.0)
    order = sorted(range(30), key=lambda i: (arrival[i], i))  # stable
    assert sc.floor == (40.0, 10.0) and sc.robot_xy.tolist() == robot.tolist()
    assert sc.task_origin.tolist() == origin[order].tolist() and sc.task_dest.tolist() == dest[order].tolist()
    assert sc.task_arrival.tolist() == arrival[order].tolist()
    if dist == "gaussian":
        assert (sc.task_arrival == 0.0).sum() >= 2  # clipped ties keep their draw order
    assert sc.dock_xy.tolist() == [[x, y] for x, y in zip(gen.dock_x_m, gen.dock_y_m, strict=True)]
    assert sc.name == f"{dist}-30t-1r-seed11"


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_generated_robots_are_apart_from_the_second_one_on(seed):
    """Property: every pair of generated robots is at least min_robot_separation_m apart,
    also robot 1 from robot 0 (a crowded floor makes redraws common)."""
    from scipy.spatial.distance import pdist

    from mrta_ros.core.config import GeneratorConfig

    gen = GeneratorConfig(floor_w_m=4.0, floor_h_m=3.0, min_robot_separation_m=1.5)
    sc = generate_scenario(dist="uniform", n_tasks=0, n_robots=3, seed=seed, gen=gen)
    assert pdist(sc.robot_xy).min() >= 1.5
    assert (sc.robot_xy >= 0).all() and (sc.robot_xy <= [4.0, 3.0]).all()


def test_default_scenario_path_is_the_packaged_file():
    from mrta_ros.core.scenario import default_scenario_path

    path = default_scenario_path()
    assert os.path.basename(path) == "default_scenario.json" and os.path.basename(os.path.dirname(path)) == "data"
    sc = load_scenario(path)
    assert (sc.n_tasks, sc.n_robots) == (505, 10)


def test_generator_redraws_a_robot_too_close_as_documented():
    """Five robots on a 6 x 4 m floor, 1.5 m apart: the robots are drawn (N, 2) and each one
    closer than 1.5 m to an earlier robot is redrawn, uniformly over the floor (one (x, y)
    pair per draw), in index order, until clear; re-derived here from that description."""
    from mrta_ros.core.config import GeneratorConfig

    gen = GeneratorConfig(floor_w_m=6.0, floor_h_m=4.0, min_robot_separation_m=1.5)
    floor = np.array([6.0, 4.0])
    redraws = 0
    for seed in range(5):
        rng = np.random.default_rng(seed)
        xy = rng.uniform(0.0, 1.0, (5, 2)) * floor
        for j in range(1, 5):
            while np.hypot(*(xy[:j] - xy[j]).T).min() < 1.5:
                xy[j] = rng.uniform(0.0, 1.0, 2) * floor
                redraws += 1
        sc = generate_scenario(dist="uniform", n_tasks=0, n_robots=5, seed=seed, gen=gen)
        assert sc.robot_xy.tolist() == xy.tolist(), seed
    assert redraws >= 5  # the redraw rule really ran
