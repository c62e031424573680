"""Dispatch on the LQR + APF simulator (SimFleet): realised episodes, safety, docks."""
import numpy as np
import pytest

from mrta_ros.core.config import ModelConfig
from mrta_ros.core.env import DispatchEnv
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.policies import BFOPolicy, FIFOPolicy
from mrta_ros.core.scenario import Scenario, generate_scenario
from sim_node.dynamics import DynamicsParams
from sim_node.fleet import SimulationError

# Realised cost under lqr_apf over the kinematic model's, same scenario and policy. The two
# runs may commit different pairs (realised free times differ), so the cost moves either way:
# measured by this test (record_property "realised_over_kinematic") 0.995 (10 robots) and
# 1.018 (30 robots). The bound stated here: within 5 %.
REALISED_TOLERANCE = 0.05


@pytest.mark.slow
@pytest.mark.parametrize("n_robots", [10, 30])
def test_100_task_episode_all_delivered_no_collisions(n_robots, record_property):
    sc = generate_scenario(dist="uniform", n_tasks=100, n_robots=n_robots, seed=21)
    kin = run_episode(sc, BFOPolicy())
    env = DispatchEnv(sc, motion="lqr_apf")
    sim = run_episode(sc, BFOPolicy(), env=env)
    assert sim["delivered"] == sim["assigned"] == 100
    assert sim["collisions"] == 0
    assert sim["min_separation"] >= 2 * 0.5
    assert sim["max_speed"] <= 2.0 + 1e-9
    assert sim["max_accel"] <= 1.0 + 1e-9
    assert sim["sim_steps"] > 0 and sim["sim_seconds"] > 0
    ratio = sim["cost"] / kin["cost"]
    record_property("realised_over_kinematic", ratio)
    assert 1.0 - REALISED_TOLERANCE < ratio < 1.0 + REALISED_TOLERANCE, ratio
    # realised execution never starts before its task arrived, and trips take time
    t = env.task_table()
    assert np.all(t["exec_start"] >= t["la_entry"]) and np.all(t["la_entry"] >= sc.task_arrival)
    assert np.all(t["pickup"] > t["exec_start"] - 1e-9) and np.all(t["delivery"] > t["pickup"])
    # LQR trips take at least the trapezoid's time (test_dynamics): measured 1.0006 and 1.0007
    assert np.isfinite(sim["makespan"]) and 1.0 <= sim["makespan"] / kin["makespan"] < 1.0 + REALISED_TOLERANCE


def test_charging_with_dock_contention_in_simulation():
    """Small batteries: robots charge, one robot per dock at a time, all tasks delivered."""
    cfg = ModelConfig(battery_capacity_m=300.0, charge_threshold=0.5, charge_rate_factor=8.0)
    sc = generate_scenario(dist="gaussian", n_tasks=60, n_robots=6, seed=5)
    sc.dock_xy = sc.dock_xy[:2]
    sc.dock_ids = sc.dock_ids[:2]
    env = DispatchEnv(sc, cfg, motion="lqr_apf")
    r = run_episode(sc, FIFOPolicy(), cfg, env=env)
    assert r["delivered"] == 60 and r["collisions"] == 0
    log = env.fleet.charge_log
    assert r["charges"] >= 4 and len(log) == r["charges"]
    for k in range(2):
        spans = sorted((start, end) for (_, dock, _, start, end) in log if dock == k)
        for (_s0, e0), (s1, _e1) in zip(spans, spans[1:], strict=False):
            assert s1 >= e0 - 1e-9, "two robots charged at one dock at once"
    assert np.all(env.fleet.soc >= 0.0)


def test_idle_robot_estimates_are_its_live_state():
    sc = generate_scenario(dist="uniform", n_tasks=5, n_robots=3, seed=2)
    env = DispatchEnv(sc, motion="lqr_apf")
    obs = env.reset()
    f = env.fleet
    idle = f.idle(env.now)
    assert idle.any()
    assert np.allclose(f.free_pos[idle], f.positions[idle])
    assert np.allclose(f.free_time[idle], env.now)
    assert np.allclose(obs.robots[idle, 2], 0.0)


def test_goals_closer_than_two_bodies_do_not_hang_the_episode():
    """Two tasks whose origins are 0.74 m apart (< r_i + r_j + margin = 1.1 m, like t475 /
    t482 of the default scenario), reached at the same time from opposite sides: without
    the dynamics' deadlock breaker both robots stand en route for ever, each on the other's
    origin (the simulation passes its time limit); with it (the default) one counts as
    arrived where it stands and both tasks are delivered."""
    nan2 = np.full(2, np.nan)
    sc = Scenario(floor=(50.0, 40.0), robot_ids=["r0", "r1"],
                  robot_xy=np.array([[10.0, 20.0], [30.74, 20.0]]), robot_soc=np.ones(2),
                  robot_v_max=nan2, robot_a_max=nan2, robot_radius=nan2, dock_ids=["d0"],
                  dock_xy=np.array([[0.0, 0.0]]), task_ids=["t0", "t1"], task_arrival=np.zeros(2),
                  task_origin=np.array([[20.0, 20.0], [20.74, 20.0]]),
                  task_dest=np.array([[20.0, 5.0], [20.74, 35.0]]), name="goal-deadlock")

    def env(breaker):
        return DispatchEnv(sc, motion="lqr_apf", sim_options={
            "params": DynamicsParams(break_deadlocks=breaker), "max_sim_s": 600.0})

    stuck = env(False)
    with pytest.raises(SimulationError, match="to_origin"):
        run_episode(sc, BFOPolicy(), env=stuck)
    assert stuck.fleet.dyn.en_route.all()
    fixed = env(True)
    r = run_episode(sc, BFOPolicy(), env=fixed)
    assert r["delivered"] == 2 and r["collisions"] == 0
    assert fixed.fleet.dyn.deadlocks_broken == 1
