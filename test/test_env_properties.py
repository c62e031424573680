"""Property tests of the dispatch environment over random scenarios (hypothesis)."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reference_model import reference_run

from mrta_ros.core.config import ModelConfig
from mrta_ros.core.env import DispatchEnv
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.kinematics import distance, nearest_dock_distance
from mrta_ros.core.policies import BFOPolicy, FIFOPolicy, MatchingPolicy
from mrta_ros.core.scenario import generate_scenario, scenario_from_dict

# Small batteries so that charging, dock contention and the reserve rule all happen.
CFG = ModelConfig(battery_capacity_m=400.0, charge_threshold=0.4, charge_rate_factor=4.0,
                  reserve_soc=0.05)


class RandomPolicy:
    """Uniform over valid choices: exercises paths the baselines never take."""

    name = "random"

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def choose_task(self, obs):
        return int(self.rng.choice(np.flatnonzero(obs.task_mask)))

    def choose_robot(self, obs, slot):
        return int(self.rng.choice(np.flatnonzero(obs.elig[slot])))


scenarios = st.builds(
    lambda dist, n_tasks, n_robots, seed: generate_scenario(
        dist=dist, n_tasks=n_tasks, n_robots=n_robots, seed=seed),
    st.sampled_from(["gaussian", "uniform"]), st.integers(0, 60), st.integers(1, 6),
    st.integers(0, 2**31 - 1))
policies = st.sampled_from(["fifo", "bfo", "matching", "random"])


def make(name, seed=0):
    return {"fifo": FIFOPolicy, "bfo": BFOPolicy, "matching": MatchingPolicy}.get(
        name, lambda: RandomPolicy(seed))()


def play(sc, policy, cfg=CFG):
    """Run an episode and check, at every commit, that the choice was allowed and that the
    reward is -(TRTO + alpha TTGT) of that pair from first principles: TRTO the distance from
    where the robot is free to the origin, TTGT from the task's LA entry to max(now, the
    robot's free time). Returns the environment and the rewards."""
    env = DispatchEnv(sc, cfg)
    obs = env.reset()
    rewards = []
    while obs is not None:
        slot = policy.choose_task(obs)
        robot = policy.choose_robot(obs, slot)
        assert obs.task_mask[slot] and obs.elig[slot, robot]
        # eligibility from first principles: fewer than Q unstarted commitments ...
        f = env.fleet
        assert f.n_pending[robot] < cfg.max_unstarted
        # ... and the battery reserve after the task and the trip to the nearest dock
        task = obs.la_tasks[slot]
        need = (distance(f.free_pos[robot], sc.task_origin[task])
                + distance(sc.task_origin[task], sc.task_dest[task])
                + nearest_dock_distance(sc.task_dest[task], sc.dock_xy)) / cfg.battery_capacity_m
        assert f.free_soc[robot] - need >= cfg.reserve_soc
        assert obs.idle.any()
        x0, y0 = f.free_pos[robot]
        ox, oy = sc.task_origin[task]
        trto = math.hypot(ox - x0, oy - y0)
        ttgt = max(env.now, float(f.free_time[robot])) - float(env.la_entry[task])
        obs, reward, info = env.step(slot, robot)
        assert reward == pytest.approx(-(trto + cfg.alpha * ttgt), rel=1e-12, abs=1e-9)
        rewards.append(reward)
    return env, rewards


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sc=scenarios, pol=policies, seed=st.integers(0, 1000))
def test_every_task_assigned_once_and_delivered(sc, pol, seed):
    env, rewards = play(sc, make(pol, seed))
    t = env.task_table()
    assert len(env.assignments) == sc.n_tasks
    assert sorted(a[0] for a in env.assignments) == sorted(sc.task_ids)
    assert np.all(np.isfinite(t["delivery"]))
    # execution start never before arrival / LA entry / commit
    assert np.all(t["la_entry"] >= sc.task_arrival)
    assert np.all(t["commit"] >= t["la_entry"])
    assert np.all(t["exec_start"] >= t["commit"])
    assert np.all(t["ttgt"] >= 0)
    s = env.summary()
    assert s["delivered"] == s["assigned"] == sc.n_tasks
    # the episode cost (summed from the realised task table) is minus the sum of the rewards
    # (each computed at its commit): under the kinematic model the two must agree
    assert s["cost"] == pytest.approx(-sum(rewards), rel=1e-9, abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(sc=scenarios, pol=policies, seed=st.integers(0, 1000))
def test_soc_never_below_reserve(sc, pol, seed):
    """Rebuild each robot's SOC from the task table and the charge log."""
    env, _ = play(sc, make(pol, seed))
    t, f = env.task_table(), env.fleet
    for j in range(sc.n_robots):
        events = [(t["exec_start"][i], 0, i) for i in np.flatnonzero(t["robot"] == j)]
        events += [(start, 1, k) for (r, k, _, start, _) in f.charge_log if r == j]
        soc = sc.robot_soc[j]
        pos = sc.robot_xy[j]
        for _, kind, i in sorted(events):
            if kind == 1:
                soc -= distance(pos, sc.dock_xy[i]) / CFG.battery_capacity_m
                assert soc >= -1e-9
                soc, pos = 1.0, sc.dock_xy[i]
                continue
            soc -= (distance(pos, sc.task_origin[i]) + distance(sc.task_origin[i], sc.task_dest[i])
                    ) / CFG.battery_capacity_m
            pos = sc.task_dest[i]
            assert soc - nearest_dock_distance(pos, sc.dock_xy) / CFG.battery_capacity_m \
                >= CFG.reserve_soc - 1e-9


@settings(max_examples=40, deadline=None)
@given(sc=scenarios, pol=st.sampled_from(["fifo", "bfo"]))
def test_matches_independent_reference(sc, pol):
    """FIFO and BFO agree with a plain re-implementation of the SPEC, pair by pair."""
    doc = sc.to_dict()
    cost, trto, ttgt, pairs = reference_run(doc, CFG, pol)
    r = run_episode(scenario_from_dict(doc), make(pol), CFG)
    assert [p[:2] for p in r["assignments"]] == pairs
    assert r["cost"] == pytest.approx(cost, rel=1e-12, abs=1e-9)
    assert r["trto"] == pytest.approx(trto, rel=1e-12, abs=1e-9)


@settings(max_examples=25, deadline=None)
@given(sc=scenarios, pol=st.sampled_from(["fifo", "bfo", "matching"]), seed=st.integers(0, 99))
def test_costs_invariant_to_renaming_and_reordering_robots(sc, pol, seed):
    """Renaming never matters. Reordering does not either for FIFO/BFO (ties between robots
    need equal pick-up times, which random positions never give); matching among several
    equal-cost assignments (robots sharing a dock position) keeps scipy's column order, so it
    is only checked for renaming."""
    doc = sc.to_dict()
    base = run_episode(scenario_from_dict(doc), make(pol), CFG)
    perm = np.random.default_rng(seed).permutation(sc.n_robots)
    if pol == "matching":
        perm = np.arange(sc.n_robots)
    doc2 = dict(doc, robots=[dict(doc["robots"][p], id=f"robot-{p}") for p in perm])
    other = run_episode(scenario_from_dict(doc2), make(pol), CFG)
    assert other["cost"] == pytest.approx(base["cost"], rel=1e-9)
    back = {f"robot-{p}": doc["robots"][p]["id"] for p in perm}
    renamed = [(a[0], back[a[1]]) for a in other["assignments"]]
    if np.array_equal(perm, np.arange(sc.n_robots)):  # renaming only: the very same decisions
        assert renamed == [a[:2] for a in base["assignments"]]
    else:  # two robots parked at one dock tie exactly; the lower index wins, so only the
        # task order and the cost are invariant
        assert [a[0] for a in renamed] == [a[0] for a in base["assignments"]]


def test_deterministic():
    sc = generate_scenario(dist="gaussian", n_tasks=505, n_robots=10, seed=7)
    for pol in ("fifo", "bfo", "matching"):
        a, b = run_episode(sc, make(pol)), run_episode(sc, make(pol))
        a.pop("decide_seconds"), b.pop("decide_seconds")
        assert a == b


def test_paper_scale_episode_sanity():
    """505 tasks, 10 robots, SPEC defaults: every task delivered, BFO below FIFO."""
    sc = generate_scenario(dist="gaussian", n_tasks=505, n_robots=10, seed=3)
    fifo = run_episode(sc, FIFOPolicy())
    bfo = run_episode(sc, BFOPolicy())
    assert fifo["delivered"] == bfo["delivered"] == 505
    assert bfo["cost"] < fifo["cost"]
    assert math.isfinite(bfo["makespan"]) and bfo["charges"] > 0


def test_tasks_added_while_running_match_a_scenario_that_had_them():
    """add_task after reset (the task_buffer's requests) gives the same episode as the full file."""
    full = generate_scenario(dist="uniform", n_tasks=40, n_robots=3, seed=11)
    doc = full.to_dict()
    env = DispatchEnv(scenario_from_dict(dict(doc, tasks=doc["tasks"][:1])), CFG)
    pol = BFOPolicy()
    obs = env.reset()  # first epoch at t0's arrival, before any other task has arrived
    for t in doc["tasks"][1:]:
        assert t["arrival"] >= env.now
        env.add_task(t["id"], t["origin"], t["destination"], t["arrival"])
    while obs is not None:
        slot = pol.choose_task(obs)
        obs, _, _ = env.step(slot, pol.choose_robot(obs, slot))
    assert env.scenario.task_ids == full.task_ids
    ref = run_episode(scenario_from_dict(doc), BFOPolicy(), CFG)
    assert env.assignments == ref["assignments"]
    assert env.summary()["cost"] == ref["cost"]
    with pytest.raises(ValueError, match="duplicate task id 't3'"):
        env.add_task("t3", (1, 1), (2, 2), 0.0)


def test_tasks_added_out_of_order_are_inserted_in_arrival_order():
    """Future arrivals added in shuffled order (inserted in the middle, not appended) give the
    same scenario, index and episode as the full file."""
    full = generate_scenario(dist="gaussian", n_tasks=30, n_robots=3, seed=12)
    doc = full.to_dict()
    env = DispatchEnv(scenario_from_dict(dict(doc, tasks=doc["tasks"][:1])), CFG)
    obs = env.reset()
    rest = doc["tasks"][1:]
    for k in np.random.default_rng(0).permutation(len(rest)):
        t = rest[k]
        env.add_task(t["id"], t["origin"], t["destination"], t["arrival"])
    s = env.scenario
    assert s.task_ids == full.task_ids
    np.testing.assert_array_equal(s.task_origin, full.task_origin)
    np.testing.assert_array_equal(s.task_arrival, full.task_arrival)
    assert all(env.task_index(tid) == i for i, tid in enumerate(s.task_ids))
    pol = BFOPolicy()
    while obs is not None:
        slot = pol.choose_task(obs)
        obs, _, _ = env.step(slot, pol.choose_robot(obs, slot))
    assert env.assignments == run_episode(scenario_from_dict(doc), BFOPolicy(), CFG)["assignments"]
