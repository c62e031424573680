"""The environment against the independent reference (test/reference_model.py, math only)
over the whole model, not just its defaults.

test_env_properties compares FIFO and BFO on generated scenarios, where every robot starts
at SOC 1.0 with the model's limits and the model's L, Q, alpha and dwell times. Here
hypothesis draws all of those: a random starting SOC per robot (below the charge threshold
too, so robots charge before their first task), per-robot v_max / a_max, and random
L, Q, alpha, pick-up / drop-off dwell, battery capacity, threshold, charge rate and reserve.
Pairs, totals and each task's TRTO / TTGT / execution start must agree (to rounding).
"""
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reference_model import reference_run

from mrta_ros.core.config import ModelConfig
from mrta_ros.core.env import DispatchEnv
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.policies import BFOPolicy, FIFOPolicy
from mrta_ros.core.scenario import generate_scenario, scenario_from_dict

configs = st.builds(
    ModelConfig,
    v_max_mps=st.floats(0.5, 3.0), a_max_mps2=st.floats(0.3, 2.0),
    battery_capacity_m=st.floats(400.0, 2500.0), charge_threshold=st.floats(0.15, 0.7),
    charge_rate_factor=st.floats(1.0, 16.0), reserve_soc=st.floats(0.0, 0.1),
    la_length=st.integers(1, 7), max_unstarted=st.integers(1, 3),
    pickup_s=st.sampled_from([0.0, 0.5, 3.0, 12.5]), dropoff_s=st.sampled_from([0.0, 1.0, 7.25]),
    alpha=st.sampled_from([0.0, 0.25, 1.0, 2.5]))


@st.composite
def documents(draw):
    """A generated scenario, then per robot: SOC in [0, 1] (often below the threshold) and,
    for some robots, their own v_max / a_max."""
    sc = generate_scenario(dist=draw(st.sampled_from(["gaussian", "uniform"])), n_tasks=draw(st.integers(0, 40)),
                           n_robots=draw(st.integers(1, 6)), seed=draw(st.integers(0, 2**31 - 1)))
    doc = sc.to_dict()
    for r in doc["robots"]:
        r["soc"] = draw(st.one_of(st.just(1.0), st.floats(0.0, 1.0)))
        if draw(st.booleans()):
            r["v_max"] = draw(st.floats(0.4, 3.5))
        if draw(st.booleans()):
            r["a_max"] = draw(st.floats(0.2, 2.5))
    return doc


def _check(doc, cfg, pol):
    log = {}
    cost, trto, ttgt, pairs = reference_run(doc, cfg, pol, log)
    env = DispatchEnv(scenario_from_dict(doc), cfg)
    r = run_episode(env.scenario, {"fifo": FIFOPolicy, "bfo": BFOPolicy}[pol](), cfg, env=env)
    assert [p[:2] for p in r["assignments"]] == pairs
    assert r["cost"] == pytest.approx(cost, rel=1e-12, abs=1e-9)
    assert r["trto"] == pytest.approx(trto, rel=1e-12, abs=1e-9)
    assert r["ttgt"] == pytest.approx(ttgt, rel=1e-12, abs=1e-9)
    t = env.task_table()
    for i, tid in enumerate(env.scenario.task_ids):
        robot, trto_i, ttgt_i, start_i = log[tid]
        assert env.scenario.robot_ids[t["robot"][i]] == robot
        assert t["trto"][i] == pytest.approx(trto_i, rel=1e-12, abs=1e-9), tid
        assert t["ttgt"][i] == pytest.approx(ttgt_i, rel=1e-12, abs=1e-9), tid
        assert t["exec_start"][i] == pytest.approx(start_i, rel=1e-12, abs=1e-9), tid
    return r


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(doc=documents(), cfg=configs, pol=st.sampled_from(["fifo", "bfo"]))
def test_matches_reference_over_the_whole_model(doc, cfg, pol):
    _check(doc, cfg, pol)


def _low_soc_doc(soc0):
    """One robot at (2, 2) and SOC ``soc0``, one dock at (0, 2), one task at t=0 2 m away."""
    return {"floor": [20.0, 20.0], "robots": [{"id": "r0", "x": 2.0, "y": 2.0, "soc": soc0}],
            "docks": [{"id": "d0", "x": 0.0, "y": 2.0}],
            "tasks": [{"id": "t0", "arrival": 0.0, "origin": [2.0, 4.0], "destination": [6.0, 4.0]}]}


CFG1 = ModelConfig(v_max_mps=1.0, a_max_mps2=1.0, battery_capacity_m=100.0, charge_threshold=0.3,
                   charge_rate_factor=1.0, reserve_soc=0.05)


def test_a_robot_below_the_threshold_charges_before_its_first_task():
    """SOC 0.2 < 0.3: at t=0 it drives 2 m to d0 (t(2) = 3 s, SOC 0.18), charges 0.82 / 0.01
    = 82 s (rate 1 * 1 m/s / 100 m), so it is free at 85 s at (0, 2) with SOC 1. Then t0:
    TRTO = |(0,2)-(2,4)| = 2 sqrt2, TTGT = 85 s. At SOC 0.3 (not below) it takes t0 at once
    (TRTO 2, TTGT 0): the threshold is strict."""
    r = run_episode(scenario_from_dict(_low_soc_doc(0.2)), FIFOPolicy(), CFG1)
    assert r["charges"] == 1
    assert r["trto"] == pytest.approx(2 * math.sqrt(2), abs=1e-12)
    assert r["ttgt"] == pytest.approx(85.0, abs=1e-12)
    assert r["cost"] == pytest.approx(2 * math.sqrt(2) + 85.0, abs=1e-12)
    r = run_episode(scenario_from_dict(_low_soc_doc(0.3)), FIFOPolicy(), CFG1)
    assert r["trto"] == pytest.approx(2.0, abs=1e-12) and r["ttgt"] == 0.0
    # t0 costs 2 + 4 = 6 m: 0.3 - 0.06 = 0.24 < 0.3, so it charges after delivery
    assert r["charges"] == 1


def test_charge_after_delivery_exactly_at_the_threshold_is_not_taken():
    """Delivered with SOC exactly at the threshold: no charge (the rule is SOC < threshold).

    Binary fractions keep the arithmetic exact: capacity 64 m, SOC 0.5, t0 costs
    2 + 6 = 8 m (1/8 of the battery): 0.375 left, equal to the threshold 0.375. A
    threshold a hair above it (0.376) does send the robot charging."""
    doc = _low_soc_doc(0.5)
    doc["tasks"][0]["destination"] = [8.0, 4.0]
    cfg = CFG1.replace(battery_capacity_m=64.0, charge_threshold=0.375)
    env = DispatchEnv(scenario_from_dict(doc), cfg)
    r = run_episode(env.scenario, FIFOPolicy(), cfg, env=env)
    assert env.fleet.free_soc[0] == 0.375
    assert r["charges"] == 0
    cfg = cfg.replace(charge_threshold=0.376)
    assert run_episode(scenario_from_dict(doc), FIFOPolicy(), cfg)["charges"] == 1
