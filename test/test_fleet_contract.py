"""The fleet contract (mrta_ros.core.fleet.Fleet): every fleet implements it, and faults are
checked once (mrta_ros.core.faults.check_robot_fault) with the same messages everywhere."""
import inspect

import numpy as np
import pytest

from mrta_ros.core.config import ModelConfig
from mrta_ros.core.env import DispatchEnv
from mrta_ros.core.faults import check_robot_fault
from mrta_ros.core.fleet import FLEET_ATTRIBUTES, MOTION_MODELS, Fleet, KinematicFleet, motion_fleet
from mrta_ros.core.scenario import generate_scenario
from mrta_ros.protocol.codec import fleet_state_record
from mrta_ros.protocol.remote_fleet import RemoteFleet
from sim_node.fleet import SimFleet

METHODS = [name for name, _ in inspect.getmembers(Fleet, inspect.isfunction) if not name.startswith("_")]


@pytest.fixture(scope="module")
def sc():
    return generate_scenario(dist="uniform", n_tasks=12, n_robots=3, seed=4)


def _fleets(sc):
    cfg = ModelConfig()
    sim = SimFleet(sc, cfg)
    remote = RemoteFleet(sc, cfg)
    remote.update(fleet_state_record(sim, robot_ids=sc.robot_ids, task_ids=sc.task_ids, stamp=0.0, seq=0,
                                     applied=0))
    return {"kinematic": KinematicFleet(sc, cfg), "sim": sim, "remote": remote}


@pytest.mark.parametrize("which", ["kinematic", "sim", "remote"])
def test_every_fleet_implements_the_protocol(sc, which):
    fleet = _fleets(sc)[which]
    assert isinstance(fleet, Fleet)
    for name in FLEET_ATTRIBUTES:
        assert hasattr(fleet, name), name
    for name in METHODS:
        assert callable(getattr(fleet, name)), name
    n, m = sc.n_robots, sc.n_tasks
    assert fleet.free_pos.shape == (n, 2) and fleet.delivery_time.shape == (m,)
    assert fleet.idle(0.0).dtype == bool and fleet.idle(0.0).shape == (n,)


def test_the_protocol_lists_what_the_environment_calls():
    assert {"idle", "start", "commit", "plan_charge", "next_event_after", "advance", "finish", "fail",
            "recover", "remove", "withdraw", "add_robot"} <= set(METHODS)
    assert not isinstance(object(), Fleet)


def test_motion_models_name_their_fleets(sc):
    assert motion_fleet("kinematic") is KinematicFleet and motion_fleet("lqr_apf") is SimFleet
    assert set(MOTION_MODELS) == {"kinematic", "lqr_apf"}
    assert isinstance(DispatchEnv(sc, motion="lqr_apf").fleet, SimFleet)
    with pytest.raises(ValueError, match="unknown motion model 'warp' \\(kinematic \\| lqr_apf\\)"):
        DispatchEnv(sc, motion="warp")


@pytest.mark.parametrize("kind, robot, failed, removed, xy, message", [
    ("fail", "r9", [False], [False], None, "unknown robot 'r9'"),
    ("fail", "r0", [True], [False], None, "robot 'r0' has already failed"),
    ("recover", "r0", [False], [False], None, "robot 'r0' has not failed"),
    ("remove", "r0", [False], [True], None, "robot 'r0' has been removed"),
    ("add", "r0", [False], [False], (1.0, 1.0), "robot 'r0' already exists"),
    ("add", "r1", [False], [False], (-1.0, 1.0), r"robot 'r1': \(-1.0, 1.0\) is off the floor"),
    ("jump", "r0", [False], [False], None, "unknown fault kind 'jump'"),
])
def test_check_robot_fault_names_what_is_wrong(kind, robot, failed, removed, xy, message):
    with pytest.raises(ValueError, match=f"^{message}$"):
        check_robot_fault(kind, robot, ["r0"], failed=np.array(failed), removed=np.array(removed), xy=xy,
                          floor=(10.0, 10.0))


def test_check_robot_fault_returns_the_index():
    ok = dict(failed=np.array([False, True]), removed=np.array([False, False]))
    assert check_robot_fault("fail", "b", {"a": 0, "b": 1}, **{**ok, "failed": np.array([False, False])}) == 1
    assert check_robot_fault("recover", "b", ["a", "b"], **ok) == 1
    assert check_robot_fault("add", "c", ["a", "b"], **ok, xy=(0.0, 10.0), floor=(10.0, 10.0)) is None


def test_env_and_simulator_reject_a_fault_with_the_same_message(sc):
    """The same impossible command, sent to the env and to the fleet simulator's session."""
    from sim_node.session import SimSession

    cfg = ModelConfig()
    env = DispatchEnv(sc, cfg)
    sim = SimSession(SimFleet(sc, cfg), list(sc.robot_ids), sc.task_ids, lockstep=True)
    rid = sc.robot_ids[0]
    env.apply_fault("fail", rid)
    sim._fault("fail", {"robot_id": rid}, 0.0)
    for kind in ("fail", "add"):
        with pytest.raises(ValueError) as offline:
            env.apply_fault(kind, rid, xy=(1.0, 1.0))
        with pytest.raises(ValueError) as live:
            sim._fault(kind, {"robot_id": rid, "x": 1.0, "y": 1.0}, 0.0)
        assert str(offline.value) == str(live.value)


def test_a_fault_the_remote_fleet_cannot_answer_yet_is_an_explicit_outcome(sc):
    """RemoteFleet without the fleet's answer: poll() returns AwaitFleet (the order to send, the
    fault), having changed nothing and put the fault back; with the answer held, poll applies it."""
    import copy

    from mrta_ros.core.faults import Fault
    from mrta_ros.core.fleet import AwaitFleet

    cfg = ModelConfig()
    fault = Fault(0.0, "fail", sc.robot_ids[1])
    env = DispatchEnv(copy.deepcopy(sc), cfg, fleet=RemoteFleet, faults=[fault])
    env.open_ended = True
    env.fleet.index_of = env.task_index
    r = env.poll()
    assert r == AwaitFleet({"command": "fail", "robot": 1, "now": 0.0}, fault=fault)
    assert env.faults == [fault] and env.events == [] and env.counters["failed_robots"] == 0
    assert not env.fleet.failed.any() and env.next_arrival == 0  # poll stopped before admitting
    assert env.poll() == r  # asking again without an answer: the same outcome, still nothing changed
    sim = SimFleet(env.scenario, cfg)
    sim.fail(1, 0.0)
    rec = fleet_state_record(sim, robot_ids=sc.robot_ids, task_ids=sc.task_ids, stamp=0.0, seq=1, applied=0)
    env.fleet.set_answer({"seq": 0, "command": "fail", "tasks": [], "found": True}, rec)
    r = env.poll()
    assert not isinstance(r, AwaitFleet)
    assert env.faults == [] and [e[1] for e in env.events] == ["failed"] and env.counters["failed_robots"] == 1
    assert env.fleet.failed[1] and not env.fleet.failed[0]


def test_offline_stepping_refuses_a_fleet_that_must_be_asked(sc):
    import copy

    from mrta_ros.core.faults import Fault

    env = DispatchEnv(copy.deepcopy(sc), ModelConfig(), fleet=RemoteFleet,
                      faults=[Fault(0.0, "fail", sc.robot_ids[0])])
    with pytest.raises(RuntimeError, match="'fail' needs the fleet's answer"):
        env.reset()


def test_clone_needs_a_clonable_fleet_and_the_same_task_count(sc):
    assert not hasattr(SimFleet, "clone")
    with pytest.raises(TypeError, match="needs a fleet with clone"):
        DispatchEnv(sc, ModelConfig(), motion="lqr_apf").clone()
    env = DispatchEnv(sc, ModelConfig())
    env.reset()
    other = generate_scenario(dist="uniform", n_tasks=sc.n_tasks + 1, n_robots=3, seed=4)
    with pytest.raises(ValueError, match=f"has {sc.n_tasks + 1} tasks, the environment {sc.n_tasks}"):
        env.clone(scenario=other)
    twin = env.clone()
    assert twin.fleet is not env.fleet and twin.scenario is env.scenario
