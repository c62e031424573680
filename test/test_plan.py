"""The planning engine equals DispatchEnv; the plan policy is legal, deterministic and scored
by the engine exactly as the environment would score its candidates."""
import copy
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrta_ros.core.config import ModelConfig
from mrta_ros.core.env import DeadlockError, DispatchEnv, Fault
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.plan import engine as E
from mrta_ros.core.plan.planner import PlanConfig, PlanPolicy, root_candidates
from mrta_ros.core.policies import BFOPolicy
from mrta_ros.core.registry import make_policy
from mrta_ros.core.rl.teacher import clone_env
from mrta_ros.core.scenario import generate_scenario

FAULT = st.tuples(st.floats(0, 600), st.sampled_from(["fail", "recover", "add", "remove", "cancel"]),
                  st.integers(0, 7))


def small_battery(q: int, la: int, pick: float) -> ModelConfig:
    """Small batteries so that charging, dock contention and the reserve rule all happen."""
    return ModelConfig(battery_capacity_m=400.0, charge_threshold=0.4, charge_rate_factor=4.0,
                       reserve_soc=0.05, max_unstarted=q, la_length=la, pickup_s=pick, dropoff_s=pick)


def random_pair(obs, rng):
    slot = int(rng.choice(np.flatnonzero(obs.task_mask)))
    return slot, int(rng.choice(np.flatnonzero(obs.elig[slot])))


def setup(seed, n_robots, n_tasks, raw, q, la, pick, low_soc, warm):
    """An env at an open epoch after every scheduled fault has happened; None if it ended."""
    sc = generate_scenario(dist="uniform" if seed % 2 else "gaussian", n_tasks=n_tasks,
                           n_robots=n_robots, seed=seed)
    rng = np.random.default_rng(seed)
    sc.robot_soc = np.where(rng.random(n_robots) < low_soc, rng.uniform(0.1, 0.45, n_robots), 1.0)
    faults = [Fault(t, k, (f"t{i}" if k == "cancel" else (f"x{i}" if k == "add" else f"r{i}")))
              for t, k, i in raw]
    faults = [f for f in faults if f.target != "r0" or f.kind in ("recover", "cancel")]
    env = DispatchEnv(sc, small_battery(q, la, pick), faults=faults)
    try:
        obs = env.reset()
        while obs is not None and (env.faults or warm > 0):
            warm -= 1
            obs, _, _ = env.step(*random_pair(obs, rng))
    except DeadlockError:
        return None, None, rng
    return env, obs, rng


def lockstep(env, obs, rng, policy):
    """Drive env and the engine (full future) with the same choices; compare every epoch."""
    sn = E.snapshot(env, future="scenario")
    sn.advance()  # the snapshot is at the open epoch: this re-derives it (nothing changes)
    total_env = total_eng = 0.0
    n = 0
    while obs is not None:
        assert sn.nla > 0
        assert sn.now == env.now
        real = obs.task_real
        assert list(sn.la_tasks()) == list(obs.la_tasks[real])
        np.testing.assert_array_equal(sn.elig[:sn.nla], obs.elig[real])
        np.testing.assert_allclose(sn.pick[:sn.nla][sn.elig[:sn.nla]],
                                   obs.pickup_at[real][obs.elig[real]], rtol=0, atol=1e-9)
        slot, robot = policy(obs)
        f = E.bfo_pair(sn.nla, sn.n_robots, sn.pick, sn.elig)
        if policy is bfo:
            assert (slot, robot) == (f // sn.n_robots, f % sn.n_robots)
        c = sn.commit(slot, robot)
        try:
            obs, reward, _ = env.step(slot, robot)
        except DeadlockError:
            assert sn.advance() == E.ADV_DEADLOCK
            return n
        assert c == pytest.approx(-reward, abs=1e-9)
        total_env -= reward
        total_eng += c
        n += 1
        sn.advance()
    assert sn.nla == E.ADV_DONE
    assert sn.cost == pytest.approx(total_env, rel=1e-12, abs=1e-9)
    return n


def bfo(obs):
    p = BFOPolicy()
    s = p.choose_task(obs)
    return s, p.choose_robot(obs, s)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n_robots=st.integers(1, 6), n_tasks=st.integers(1, 50),
       raw=st.lists(FAULT, max_size=5), q=st.integers(1, 2), la=st.integers(1, 5),
       pick=st.sampled_from([0.0, 2.5]), low_soc=st.floats(0, 1), warm=st.integers(0, 20),
       use_bfo=st.booleans())
def test_engine_equals_env_decision_for_decision(seed, n_robots, n_tasks, raw, q, la, pick, low_soc,
                                                 warm, use_bfo):
    env, obs, rng = setup(seed, n_robots, n_tasks, raw, q, la, pick, low_soc, warm)
    if obs is None:
        return
    lockstep(env, obs, rng, bfo if use_bfo else (lambda o: random_pair(o, rng)))


def test_engine_bfo_rollout_equals_a_full_bfo_episode():
    cfg = small_battery(1, 5, 0.0)
    sc = generate_scenario(dist="gaussian", n_tasks=120, n_robots=6, seed=3)
    env = DispatchEnv(sc, cfg)
    env.reset()
    cost = E.snapshot(env, future="scenario").bfo_rollout()
    r = run_episode(sc, BFOPolicy(), cfg)
    assert r["charges"] > 0  # the small battery makes robots charge
    assert cost == pytest.approx(r["cost"], rel=1e-12)


def known_work_cost(env, slot, robot):
    """J1 by the environment itself: commit, then BFO until the known buffer is done (the
    future is moved to t = inf, so the environment ends in DeadlockError once it is)."""
    sc = copy.copy(env.scenario)
    sc.task_arrival = env.scenario.task_arrival.copy()
    sc.task_arrival[env.next_arrival:] = math.inf
    e = clone_env(env, scenario=sc)
    total = 0.0
    pair = (slot, robot)
    try:
        while pair is not None:
            total -= e.commit(*pair)["reward"]
            obs = e._advance_to_epoch()
            pair = bfo(obs) if obs is not None else None
    except DeadlockError:
        assert not e.buffer
    return total


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n_robots=st.integers(2, 6), n_tasks=st.integers(10, 60),
       warm=st.integers(0, 40))
def test_level1_scores_are_the_envs_known_work_cost(seed, n_robots, n_tasks, warm):
    env, obs, rng = setup(seed, n_robots, n_tasks, [], 1, 5, 0.0, 0.3, warm)
    if obs is None:
        return
    cands = root_candidates(obs, 4)
    sn = E.snapshot(env)
    s1, s2 = np.zeros(len(cands)), np.zeros(len(cands))
    E.score_candidates(sn.fl, sn.pend, sn.npend, sn.failed, sn.dk, sn.tk, sn.la, sn.st, sn.sc, sn.si,
                       sn.cf, sn.la_idx, np.array([c[0] for c in cands]), np.array([c[1] for c in cands]),
                       1, 3, 0, s1, s2, np.zeros(1, dtype=np.int64), 0)
    for c, j in zip(cands, s1, strict=True):
        assert j == pytest.approx(known_work_cost(env, *c), rel=1e-12, abs=1e-9)
    assert np.all(np.isnan(s2))


def test_plan_is_legal_deterministic_and_beats_bfo_here():
    sc = generate_scenario(dist="gaussian", n_tasks=150, n_robots=5, seed=12)
    runs = [run_episode(sc, PlanPolicy(PlanConfig(budget_ms=5))) for _ in range(2)]
    assert runs[0]["assignments"] == runs[1]["assignments"]
    assert runs[0]["delivered"] == sc.n_tasks
    b = run_episode(sc, BFOPolicy())
    assert runs[0]["cost"] < b["cost"]


def test_plan_registered_and_options_checked():
    p = make_policy("plan")
    assert isinstance(p, PlanPolicy) and p.cfg == PlanConfig()
    q = make_policy("plan", checkpoint="budget_ms=10,depth=1,mode=wall")
    assert (q.cfg.budget_ms, q.cfg.depth, q.cfg.mode) == (10.0, 1, "wall")
    with pytest.raises(ValueError, match="budget_ms"):
        make_policy("plan", checkpoint="budget_ms=-1")
    with pytest.raises(ValueError, match="KEY=VALUE"):
        make_policy("plan", checkpoint="horizon=3")


def test_plan_runs_under_lqr_apf_from_the_fleets_estimates():
    sc = generate_scenario(dist="uniform", n_tasks=12, n_robots=3, seed=5)
    r = run_episode(sc, make_policy("plan", checkpoint="budget_ms=2"), motion="lqr_apf")
    assert r["delivered"] == sc.n_tasks


def test_lookahead_record_carries_the_plan_view_exactly():
    from mrta_msgs_py.records import decode, encode
    from mrta_ros.protocol.codec import lookahead_record, plan_view_from_lookahead

    env, obs, rng = setup(10, 3, 60, [(100.0, "fail", 2)], 2, 3, 0.0, 0.5, 25)
    assert env.fleet.failed.any() and env.fleet.n_pending.any()
    assert obs is not None and len(env.buffer) > env.cfg.la_length
    rec = decode("lookahead", encode("lookahead", lookahead_record(env, obs, epoch=1, plan_view=True)))
    got, want = plan_view_from_lookahead(rec), E.view_from_env(env)
    for name in want.__dataclass_fields__:
        a, b = getattr(got, name), getattr(want, name)
        if isinstance(b, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:
            assert a == b, name
    with pytest.raises(ValueError, match="lookahead_buffer"):
        plan_view_from_lookahead(lookahead_record(env, obs, epoch=1))


def test_plan_with_resampled_futures_is_seeded():
    sc = generate_scenario(dist="uniform", n_tasks=40, n_robots=3, seed=4)
    opts = "future=resample,future_s=60,samples=2,budget_ms=3,dist=uniform"
    runs = [run_episode(sc, make_policy("plan", checkpoint=opts)) for _ in range(2)]
    assert runs[0]["assignments"] == runs[1]["assignments"]
    assert runs[0]["delivered"] == sc.n_tasks


def test_plan_wall_mode_runs_and_the_budget_caps_level_two():
    sc = generate_scenario(dist="gaussian", n_tasks=60, n_robots=4, seed=9)
    wall = make_policy("plan", checkpoint="mode=wall,budget_ms=2")
    assert run_episode(sc, wall)["delivered"] == sc.n_tasks
    none = make_policy("plan", checkpoint="budget_ms=0")  # level 1 only: no nested decision
    lots = make_policy("plan", checkpoint="budget_ms=1000")
    run_episode(sc, none)
    run_episode(sc, lots)
    assert none.stats["nested"] == 0 < lots.stats["nested"]
    assert none.stats["steps"] < lots.stats["steps"]


def long_buffer_epoch(n_buffer: int):
    """A kinematic env at an open epoch with more than ``n_buffer`` tasks in its buffer (BFO)."""
    env = DispatchEnv(generate_scenario(dist="gaussian", n_tasks=200, n_robots=4, seed=21))
    obs = env.reset()
    while obs is not None and len(env.buffer) <= n_buffer:
        obs, _, _ = env.step(*bfo(obs))
    assert obs is not None
    return env, obs


def test_window_view_keeps_the_first_tasks_of_the_buffer():
    env, obs = long_buffer_epoch(12)
    view = E.view_from_env(env)
    assert E.window_view(view, 0) is view and E.window_view(view, len(view.ids)) is view
    w = E.window_view(view, 12)
    assert w.ids == view.ids[:12]
    for name in ("origin", "dest", "near_dock_m", "la_entry"):
        np.testing.assert_array_equal(getattr(w, name), getattr(view, name)[:12], err_msg=name)
    for name in ("free_time", "free_pos", "free_soc", "dock_free"):  # the fleet is unchanged
        np.testing.assert_array_equal(getattr(w, name), getattr(view, name), err_msg=name)
    assert E.snapshot_view(w, env.cfg).tk.shape[0] == 12


def test_windowed_future_snapshot_is_the_first_tasks_of_buffer_then_arrivals():
    """snapshot(future="scenario", window=n): the first n tasks in the order buffer (LA first),
    then the not-yet-arrived ones by arrival; every row as in the whole-future snapshot."""
    for n_buffer in (3, 25):  # a buffer shorter than the window (arrivals fill it) and longer
        env, _ = long_buffer_epoch(n_buffer)
        assert env.next_arrival < env.scenario.n_tasks  # arrivals still to come
        full = E.snapshot(env, future="scenario")
        w = E.snapshot(env, future="scenario", window=20)
        nb = len(env.buffer)
        want = (list(env.buffer) + list(range(env.next_arrival, env.scenario.n_tasks)))[:20]
        assert w.task_of.tolist() == want and w.tk.shape[0] == 20
        assert (nb < 20) == (n_buffer == 3)
        np.testing.assert_array_equal(w.tk, full.tk[:20])
        np.testing.assert_array_equal(w.st, full.st[:20])
        np.testing.assert_array_equal(w.la, full.la[:20])
        np.testing.assert_array_equal(w.si, np.r_[min(nb, 20), full.si[1:]])
        for name in ("fl", "pend", "npend", "dk", "sc", "cf"):
            np.testing.assert_array_equal(getattr(w, name), getattr(full, name), err_msg=name)
    # no future: the buffer's window, as window_view's snapshot
    env, _ = long_buffer_epoch(25)
    a, b = E.snapshot(env, window=12), E.snapshot_view(E.window_view(E.view_from_env(env), 12), env.cfg)
    np.testing.assert_array_equal(a.tk, b.tk)
    assert a.task_of.tolist() == list(env.buffer)[:12]


def test_plan_window_auto_is_the_same_finite_window_on_every_fleet():
    """Session 7: auto (-1, the default) is AUTO_WINDOW = 20 tasks on the exact kinematic fleet
    too (before: the whole buffer there), chosen on the validation seeds (docs/planning.md);
    window=0 keeps the whole buffer."""
    from mrta_ros.core.plan.planner import AUTO_WINDOW, resolve_window

    assert AUTO_WINDOW == 20 and PlanConfig().window == -1
    sc = generate_scenario(dist="gaussian", n_tasks=40, n_robots=3, seed=2)
    p = PlanPolicy()
    assert p.window_for(DispatchEnv(sc)) == AUTO_WINDOW  # KinematicFleet: exact commitments
    assert p.window_for(DispatchEnv(sc, motion="lqr_apf")) == AUTO_WINDOW  # estimates
    assert p.window_for(None) == AUTO_WINDOW  # a view from the nodes (SimFleet's estimates)
    assert PlanPolicy(PlanConfig(window=7)).window_for(DispatchEnv(sc)) == 7
    assert PlanPolicy(PlanConfig(window=0)).window_for(DispatchEnv(sc)) == 0  # the old behaviour
    assert PlanPolicy(PlanConfig(window=0)).window_for(None) == 0
    assert [resolve_window(w) for w in (-1, 0, 1, 35)] == [AUTO_WINDOW, 0, 1, 35]
    with pytest.raises(ValueError, match="window"):
        PlanConfig(window=-2)
    with pytest.raises(ValueError, match="window"):
        resolve_window(-2)


def test_plan_default_scores_the_auto_window_on_the_kinematic_fleet():
    """The default's J1 are the scores of the first AUTO_WINDOW buffer tasks (window=20 given
    explicitly gives the same), not the whole buffer's (window=0)."""
    from mrta_ros.core.plan.planner import AUTO_WINDOW

    env, obs = long_buffer_epoch(AUTO_WINDOW + 10)
    runs = {}
    for name, cfg in (("default", PlanConfig(budget_ms=0)), ("explicit", PlanConfig(budget_ms=0, window=AUTO_WINDOW)),
                      ("whole", PlanConfig(budget_ms=0, window=0))):
        p = PlanPolicy(cfg).attach(env)
        runs[name] = (p.decide(obs), p.last[1])
    np.testing.assert_array_equal(runs["default"][1], runs["explicit"][1])
    assert runs["default"][0] == runs["explicit"][0]
    assert not np.array_equal(runs["default"][1], runs["whole"][1])


def test_plan_with_a_window_scores_the_first_tasks_only():
    env, obs = long_buffer_epoch(15)
    p = PlanPolicy(PlanConfig(budget_ms=0, window=10)).attach(env)  # level 1 only
    p.decide(obs)
    cands, j1, _ = p.last
    sn = E.snapshot_view(E.window_view(E.view_from_env(env), 10), env.cfg)
    s1, s2 = np.zeros(len(cands)), np.zeros(len(cands))
    E.score_candidates(sn.fl, sn.pend, sn.npend, sn.failed, sn.dk, sn.tk, sn.la, sn.st, sn.sc, sn.si,
                       sn.cf, sn.la_idx, np.array([c[0] for c in cands]), np.array([c[1] for c in cands]),
                       1, 3, 0, s1, s2, np.zeros(1, dtype=np.int64), 0)
    np.testing.assert_array_equal(j1, s1)
    full = PlanPolicy(PlanConfig(budget_ms=0, window=0)).attach(env)
    full.decide(obs)
    assert not np.array_equal(full.last[1], j1)  # the tasks behind the window count there
