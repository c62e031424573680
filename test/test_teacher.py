"""The rollout teacher (mrta_ros.core.rl.teacher) and its distillation (train.py bc_teacher=rollout)."""
import copy
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

torch = pytest.importorskip("torch")

from mrta_ros.core.config import ConfigError  # noqa: E402
from mrta_ros.core.env import DispatchEnv  # noqa: E402
from mrta_ros.core.evaluate import run_episode  # noqa: E402
from mrta_ros.core.policies import BFOPolicy, MatchingPolicy  # noqa: E402
from mrta_ros.core.rl.features import FeatureSpec  # noqa: E402
from mrta_ros.core.rl.networks import NumpyNet, build_networks  # noqa: E402
from mrta_ros.core.rl.teacher import (  # noqa: E402
    RolloutTeacher,
    TeacherConfig,
    candidate_pairs,
    clone_env,
    resample_future,
    rollout_cost,
    run_teacher_episode,
)
from mrta_ros.core.rl.train import TrainConfig, behaviour_clone, evaluate_greedy  # noqa: E402
from mrta_ros.core.scenario import generate_scenario  # noqa: E402


def _small(seed=3, n_tasks=40, n_robots=4, dist="gaussian"):
    return generate_scenario(dist=dist, n_tasks=n_tasks, n_robots=n_robots, seed=seed)


def _run_from(env, obs, policy):
    """Finish an episode from an open epoch; returns (summary, assignments)."""
    while obs is not None:
        s = policy.choose_task(obs)
        obs, _, _ = env.step(s, policy.choose_robot(obs, s))
    return env.summary(), list(env.assignments)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), cut=st.integers(0, 30), dist=st.sampled_from(["gaussian", "uniform"]))
def test_clone_has_the_same_future_as_the_original(seed, cut, dist):
    """Run BFO for `cut` decisions, clone; both finished with BFO give identical assignments and figures,
    and running the clone does not disturb the original (and vice versa)."""
    env = DispatchEnv(_small(seed, dist=dist))
    obs = env.reset()
    bfo = BFOPolicy()
    for _ in range(cut):
        if obs is None:
            break
        s = bfo.choose_task(obs)
        obs, _, _ = env.step(s, bfo.choose_robot(obs, s))
    twin = clone_env(env)
    deep = copy.deepcopy(env)
    sum_twin, as_twin = _run_from(twin, twin.observation, bfo)
    sum_orig, as_orig = _run_from(env, obs, bfo)
    sum_deep, as_deep = _run_from(deep, deep.observation, bfo)
    assert as_twin == as_orig == as_deep
    for key in ("cost", "trto", "ttgt", "makespan", "charges", "distance", "decisions"):
        assert sum_twin[key] == sum_orig[key] == sum_deep[key], key


def test_clone_of_a_charging_fleet_is_independent():
    """Long episodes on a small battery make the fleet plan dock stops: the clone's docks are its own."""
    from mrta_ros.core.config import ModelConfig

    cfg = dataclasses.replace(ModelConfig(), battery_capacity_m=300.0)
    env = DispatchEnv(_small(5, n_tasks=60, n_robots=3), cfg)
    obs = env.reset()
    bfo = BFOPolicy()
    for _ in range(20):
        s = bfo.choose_task(obs)
        obs, _, _ = env.step(s, bfo.choose_robot(obs, s))
    twin = clone_env(env)
    before = (env.fleet.dock_free.copy(), env.fleet.charges, env.fleet.free_soc.copy())
    sum_twin, _ = _run_from(twin, twin.observation, bfo)
    assert sum_twin["charges"] > before[1]  # the scenario does exercise charging
    np.testing.assert_array_equal(env.fleet.dock_free, before[0])
    assert env.fleet.charges == before[1]
    np.testing.assert_array_equal(env.fleet.free_soc, before[2])
    assert _run_from(env, obs, bfo)[0]["cost"] == sum_twin["cost"]


def test_resample_keeps_the_past_and_draws_after_now():
    sc = _small(7, n_tasks=100)
    rng = np.random.default_rng(0)
    for dist in ("gaussian", "uniform"):
        new = resample_future(sc, 30, 590.0, rng, dist=dist)
        assert new.n_tasks == sc.n_tasks
        np.testing.assert_array_equal(new.task_arrival[:30], sc.task_arrival[:30])
        np.testing.assert_array_equal(new.task_origin[:30], sc.task_origin[:30])
        assert np.all(new.task_arrival[30:] > 590.0)
        assert np.all(np.diff(new.task_arrival[30:]) >= 0)
        assert np.all((new.task_origin >= 0) & (new.task_origin <= 64.0))
        assert not np.array_equal(new.task_origin[30:], sc.task_origin[30:])
    # the original is untouched
    assert np.array_equal(sc.task_arrival, _small(7, n_tasks=100).task_arrival)
    with pytest.raises(ValueError, match="dist"):
        resample_future(sc, 30, 590.0, rng, dist="poisson")


def test_candidates_are_valid_distinct_and_start_with_the_base_choice():
    env = DispatchEnv(_small(11, n_tasks=60, n_robots=5))
    obs = env.reset()
    m, bfo = MatchingPolicy(), BFOPolicy()
    while obs is not None:
        for base, pol in (("matching", m), ("bfo", bfo)):
            c = candidate_pairs(obs, 6, base)
            s0 = pol.choose_task(obs)
            assert c[0] == (s0, pol.choose_robot(obs, s0))
            assert len(set(c)) == len(c) <= 6
            for s, r in c:
                assert obs.task_mask[s] and obs.elig[s, r]
        s = m.choose_task(obs)
        obs, _, _ = env.step(s, m.choose_robot(obs, s))


@pytest.mark.parametrize("future", ["resample", "scenario"])
def test_teacher_makes_only_valid_choices_and_finishes(future):
    sc = _small(13, n_tasks=50, n_robots=4)
    env = DispatchEnv(sc)
    teacher = RolloutTeacher(TeacherConfig(k=4, horizon=5, future=future, seed=1), env)
    obs = env.reset()
    n = 0
    while obs is not None:
        s = teacher.choose_task(obs)
        r = teacher.choose_robot(obs, s)
        assert obs.task_mask[s] and obs.elig[s, r]
        obs, _, _ = env.step(s, r)  # env.step raises InvalidAction on a bad pair
        n += 1
    assert env.summary()["assigned"] == sc.n_tasks == n == teacher.stats["decisions"]


def test_teacher_refuses_an_observation_of_another_environment():
    a, b = DispatchEnv(_small(1)), DispatchEnv(_small(2))
    teacher = RolloutTeacher(TeacherConfig(k=2, horizon=2), a)
    a.reset()
    with pytest.raises(ValueError, match="attach"):
        teacher.choose_task(b.reset())


def test_rollout_cost_with_zero_horizon_is_the_pair_cost_plus_waiting():
    env = DispatchEnv(_small(17))
    obs = env.reset()
    s, r = candidate_pairs(obs, 1)[0]
    j = rollout_cost(clone_env(env), s, r, 0, MatchingPolicy())
    step_cost = obs.trto_m[s, r] + obs.alpha * obs.ttgt_s[s, r]
    twin = clone_env(env)
    twin.step(s, r)
    wait = sum(twin.now - twin.la_entry[i] for i in twin.buffer[:twin.cfg.la_length]
               if np.isfinite(twin.la_entry[i]))
    assert j == pytest.approx(step_cost + obs.alpha * wait, rel=1e-12, abs=1e-9)


def test_teacher_config_errors_name_the_field():
    with pytest.raises(ValueError, match="base"):
        TeacherConfig(base="fifo")
    with pytest.raises(ValueError, match="future"):
        TeacherConfig(future="oracle")
    with pytest.raises(ConfigError, match="teacher_k"):
        TrainConfig(teacher_k=0)
    with pytest.raises(ConfigError, match="bc_dagger"):
        TrainConfig(bc_teacher="rollout", bc_episodes=1, bc_dagger_rounds=1)


@pytest.mark.slow
def test_teacher_is_not_worse_than_its_base_on_average():
    """Policy improvement: over a few small busy scenarios the teacher's mean cost is <= matching's."""
    costs_t, costs_m = [], []
    for seed in range(4):
        sc = _small(100 + seed, n_tasks=80, n_robots=4)
        costs_m.append(run_episode(sc, MatchingPolicy())["cost"])
        costs_t.append(run_teacher_episode(sc, TeacherConfig(k=3, horizon=8, future="scenario"))["cost"])
    assert np.mean(costs_t) <= np.mean(costs_m)


@pytest.mark.slow
def test_tiny_distillation_improves_over_untrained():
    """Clone the rollout teacher (+ one DAgger round) on small scenarios: far better than the initial nets."""
    cfg = TrainConfig(n_tasks=40, n_robots=4, layout="pair", time_scale_s=20.0, bc_teacher="rollout",
                      bc_episodes=3, bc_epochs=15, bc_lr=3e-3, bc_minibatch=32, teacher_k=3,
                      teacher_horizon=4, bc_dagger_rounds=1, bc_dagger_episodes=1, val_episodes=0,
                      progress=False)
    spec = FeatureSpec(layout="pair", time_scale_s=20.0)
    planner, executor = build_networks(spec, seed=0)
    model = cfg.model()
    seeds = [20_000 + i for i in range(3)]
    before = evaluate_greedy({"planner": NumpyNet(planner), "executor": NumpyNet(executor)}, spec, cfg, model,
                             seeds)
    torch.manual_seed(0)
    stats = behaviour_clone(planner, executor, spec, cfg, model, np.random.default_rng(0))
    after = evaluate_greedy({"planner": NumpyNet(planner), "executor": NumpyNet(executor)}, spec, cfg, model,
                            seeds)
    assert stats["bc/samples"] == 4 * 40  # 3 teacher episodes + 1 DAgger episode, 40 decisions each
    assert stats["bc/teacher_decisions"] == 4 * 40
    assert stats["bc/executor_agreement"] > 0.6
    assert after < 0.9 * before


def test_soft_slot_target_exact():
    from mrta_ros.core.rl.teacher import soft_slot_target

    cands = [(2, 0), (0, 1), (2, 3), (4, 1)]
    costs = np.array([30.0, 10.0, 20.0, 10.0 + 5.0 * np.log(3.0)])
    p = soft_slot_target(cands, costs, 5, tau=5.0)
    # slot 0: J 10; slot 2: min(30, 20) = 20; slot 4: 10 + 5 ln 3 -> weights 1, e^-2, 1/3
    w = np.array([1.0, 0.0, np.exp(-2.0), 0.0, 1.0 / 3.0])
    np.testing.assert_allclose(p, w / w.sum(), rtol=1e-12)
    hard = soft_slot_target(cands, costs, 5, tau=0.0)
    np.testing.assert_array_equal(hard, [1, 0, 0, 0, 0])


def test_teacher_records_the_candidates_it_scored():
    env = DispatchEnv(_small(19))
    teacher = RolloutTeacher(TeacherConfig(k=3, horizon=3), env)
    obs = env.reset()
    s, r = teacher.decide(obs)
    cands, costs = teacher.last
    assert (s, r) == cands[int(np.argmin(costs))] and len(cands) == len(costs) <= 3
