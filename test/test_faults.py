"""Faults offline: robot failure / recovery, a changing fleet, cancellation (both fleets)."""
import collections
import math

import numpy as np
import pytest
from conftest import scenario_doc
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrta_ros.core.config import ModelConfig
from mrta_ros.core.env import DispatchEnv, Fault, parse_faults
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.policies import BFOPolicy, FIFOPolicy
from mrta_ros.core.scenario import generate_scenario, scenario_from_dict

CFG1 = ModelConfig(v_max_mps=1.0, a_max_mps2=1.0)  # t(d) = d + 1 for d >= 1


def test_parse_faults():
    f = parse_faults("recover:r3@700,fail:r3@400,add:r10@500/12.5/40,cancel:t7@3.5")
    assert f == [Fault(3.5, "cancel", "t7"), Fault(400.0, "fail", "r3"),
                 Fault(500.0, "add", "r10", (12.5, 40.0)), Fault(700.0, "recover", "r3")]
    for bad, msg in [("fail:r3", "expected KIND:ID@TIME"), ("melt:r3@4", "unknown kind 'melt'"),
                     ("fail:r3@-1", "time must be"), ("fail:r3@nan", "time must be"),
                     ("add:r9@5/1", "expected KIND:ID@TIME")]:
        with pytest.raises(ValueError, match=msg):
            parse_faults(bad)


def test_parse_faults_error_messages_exactly():
    """Each refusal names the item's position (1-based, empty items skipped), the item, and
    the rule; found by mutation testing (a wrong position or kind list survived)."""
    kinds = "fail, recover, add, remove, cancel"
    for spec, msg in [
            ("fail:r1@1, ,fail:r3", f"fault #2 'fail:r3': expected KIND:ID@TIME (or add:ID@TIME/X/Y), "
                                    f"KIND one of {kinds}"),
            ("fail:r1@1,melt:r3@4", f"fault #2 'melt:r3@4': unknown kind 'melt' (one of {kinds})"),
            ("fail:r1@1,fail:r3@-1", "fault #2 'fail:r3@-1': time must be a finite number >= 0 and the id "
                                     "non-empty"),
            ("fail:@4", "fault #1 'fail:@4': time must be a finite number >= 0 and the id non-empty"),
            # an id may not hold '@': the first '@' starts the time
            ("fail:r@1@5", "fault #1 'fail:r@1@5': expected KIND:ID@TIME")]:
        with pytest.raises(ValueError) as err:
            parse_faults(spec)
        assert str(err.value).startswith(msg), (spec, str(err.value))


def test_parse_faults_time_boundaries():
    # time 0 and fractions below 1 s are valid (a fault at the start of the episode)
    assert parse_faults("fail:r0@0,cancel:t1@0.5") == [Fault(0.0, "fail", "r0"), Fault(0.5, "cancel", "t1")]


_ID = st.text(alphabet="abcrt0123456789_:", min_size=1, max_size=8)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["fail", "recover", "add", "remove", "cancel"]), _ID,
                          st.floats(0, 1e6, allow_nan=False), st.none() | st.tuples(st.floats(-1e3, 1e3),
                                                                                    st.floats(-1e3, 1e3))),
                max_size=6))
def test_parse_faults_reads_back_what_was_written(items):
    """Property: a plan written as KIND:ID@TIME[/X/Y] reads back as the same faults, sorted
    by time (stable: equal times keep their order)."""
    spec = ",".join(f"{k}:{i}@{t!r}" + (f"/{xy[0]!r}/{xy[1]!r}" if xy else "") for k, i, t, xy in items)
    want = sorted((Fault(t, k, i, xy) for k, i, t, xy in items), key=lambda f: f.time)
    assert parse_faults(spec) == want


def test_check_robot_fault_messages_exactly():
    from mrta_ros.core.faults import check_robot_fault, on_floor

    ids, failed, removed = ["r0", "r1"], np.array([False, True]), np.array([False, False])
    cases = [(("add", "r0"), dict(xy=(1.0, 1.0), floor=(10, 10)), "robot 'r0' already exists"),
             (("add", "r9"), dict(xy=(2.5, 13.0), floor=(10, 12)), r"robot 'r9': \(2.5, 13.0\) is off the floor"),
             (("fail", "r7"), {}, "unknown robot 'r7'"),
             (("melt", "r0"), {}, "unknown fault kind 'melt'"),
             (("fail", "r1"), {}, "robot 'r1' has already failed"),
             (("recover", "r0"), {}, "robot 'r0' has not failed")]
    for (kind, rid), extra, msg in cases:
        with pytest.raises(ValueError, match=rf"\A{msg}\Z"):
            check_robot_fault(kind, rid, ids, failed=failed, removed=removed, **extra)
    with pytest.raises(ValueError, match=r"\Arobot 'r1' has been removed\Z"):
        check_robot_fault("recover", "r1", ids, failed=failed, removed=np.array([False, True]))
    assert check_robot_fault("fail", "r0", ids, failed=failed) == 0
    assert check_robot_fault("recover", "r1", {"r0": 0, "r1": 1}, failed=failed) == 1
    assert check_robot_fault("remove", "r1", ids, failed=failed, removed=removed) == 1
    assert check_robot_fault("add", "r9", ids, failed=failed, xy=(0.0, 12.0), floor=(10, 12)) is None
    # the floor [0, W] x [0, H] with its edges, on a non-square floor (W != H)
    for xy, inside in [((0, 0), True), ((10, 12), True), ((10, 0), True), ((0, 12), True), ((0.5, 0.5), True),
                       ((-1e-9, 5), False), ((5, -1e-9), False), ((10.000001, 5), False), ((5, 12.000001), False),
                       ((11, 5), False)]:
        assert on_floor(xy, (10, 12)) is inside, xy


def two_robot_line():
    """r0 at (0,0), r1 at (20,0); one task from (10,0) to (10,10) at t=0 -> r0 (pickup at 11)."""
    return scenario_from_dict(scenario_doc(robots=[(0, 0), (20, 1)], docks=[(30, 0)],
                                           tasks=[(0.0, (10, 0), (10, 10))], floor=(40, 20)))


def test_failure_before_pickup_redispatches_from_the_origin():
    env = DispatchEnv(two_robot_line(), CFG1, faults=[Fault(5.0, "fail", "r0")])
    r = run_episode(env.scenario, FIFOPolicy(), CFG1, env=env)
    assert [a[:2] for a in r["assignments"]] == [("t0", "r0"), ("t0", "r1")]
    assert r["assignments"][1][2] == 5.0
    t = env.task_table()
    assert env.scenario.task_origin[0].tolist() == [10, 0]  # unchanged
    assert t["trto"][0] == pytest.approx(math.hypot(10, 1))  # from r1's start
    assert t["ttgt"][0] == pytest.approx(5.0)  # waits since its LA entry at 0
    assert r["reassigned"] == 1 and r["failed_robots"] == 1 and r["delivered"] == 1
    # r0 stopped 5 s into a trapezoid of 10 m at v=1, a=1: 0.5 + 1 * 4 = 4.5 m driven
    assert env.fleet.free_pos[0] == pytest.approx([4.5, 0.0])
    assert env.fleet.distance_m[0] == pytest.approx(4.5)
    assert env.fleet.empty_m[0] == pytest.approx(4.5)  # all of it on the way to the origin (no load)
    assert env.events[0][1:] == ("reassigned", "t0", "r0", "before_pickup")
    assert env.fleet.task_time_s[0] == pytest.approx(5.0)  # from its start (0) to the failure


def test_failure_in_the_cruise_phase():
    """v = 2, a = 1: 10 m to the origin is a trapezoid (v^2 / a = 4 m), accelerating for
    ta = 2 s over 2 m, then cruising. Failed at 4 s: 0.5 v ta + v (4 - ta) = 2 + 4 = 6 m."""
    cfg = ModelConfig(v_max_mps=2.0, a_max_mps2=1.0)
    env = DispatchEnv(two_robot_line(), cfg, faults=[Fault(4.0, "fail", "r0")])
    run_episode(env.scenario, FIFOPolicy(), cfg, env=env)
    assert env.fleet.free_pos[0] == pytest.approx([6.0, 0.0], abs=1e-12)


def test_failure_in_the_braking_half_of_a_short_trip():
    """0.64 m < v^2 / a = 1 m: a triangle profile of 2 sqrt(0.64) = 1.6 s. Failed at 1.2 s,
    0.4 s before the end: 0.64 - 0.5 * 0.4^2 = 0.56 m done."""
    sc = scenario_from_dict(scenario_doc(robots=[(0, 0), (20, 1)], docks=[(30, 0)],
                                         tasks=[(0.0, (0.64, 0), (0.64, 10))], floor=(40, 20)))
    env = DispatchEnv(sc, CFG1, faults=[Fault(1.2, "fail", "r0")])
    run_episode(env.scenario, FIFOPolicy(), CFG1, env=env)
    assert env.fleet.free_pos[0] == pytest.approx([0.56, 0.0], abs=1e-12)
    assert env.fleet.distance_m[0] == pytest.approx(0.56, abs=1e-12)


def test_failure_while_charging_and_of_an_idle_robot():
    """Capacity 20 m, threshold 0.5, charge factor 1 (0.05 SOC/s), v = a = 1: r0 (0, 0) takes
    t0 (0, 1) -> (0, 12), delivered at t(1) + t(11) = 2 + 12 = 14 with SOC 1 - 12/20 = 0.4 <
    0.5, so it drives 2 m to d0 (0, 14), arriving at 14 + t(2) = 17 with SOC 0.3, and charges
    0.7 / 0.05 = 14 s, until 31. Failed at 24 (half-way): it stays at the dock with SOC
    0.3 + 0.7 / 2 = 0.65; the charge had started, so it stays in the log and is counted.
    r1 (idle, never used) fails where it stands."""
    cfg = CFG1.replace(battery_capacity_m=20.0, charge_threshold=0.5, charge_rate_factor=1.0, reserve_soc=0.0)
    sc = scenario_from_dict(scenario_doc(robots=[(0, 0), (20, 19)], docks=[(0, 14)],
                                         tasks=[(0.0, (0, 1), (0, 12))], floor=(40, 20)))
    env = DispatchEnv(sc, cfg, faults=[Fault(24.0, "fail", "r0"), Fault(25.0, "fail", "r1")])
    r = run_episode(env.scenario, FIFOPolicy(), cfg, env=env)
    f = env.fleet
    assert r["assignments"] == [("t0", "r0", 0.0)] and r["delivered"] == 1
    assert f.free_pos[0].tolist() == [0.0, 14.0]
    assert f.free_soc[0] == pytest.approx(0.65, abs=1e-12)
    assert [(c[0], c[1], c[3]) for c in f.charge_log] == [(0, 0, 17.0)] and r["charges"] == 1
    assert f.empty_m[0] == pytest.approx(1.0 + 2.0, abs=1e-12)  # to the origin, then to the dock
    assert f.free_pos[1].tolist() == [20.0, 19.0] and f.free_soc[1] == 1.0
    # failed at 12, during the task (to (0, 12) from (0, 1), 11 m from 2 s: t(11) = 12 s, so
    # 10 s in: 0.5 + 9 = 9.5 m done): the charge planned for after it is dropped and uncounted;
    # r1, placed at (2, 12) this time, takes the recovery task from (0, 10.5)
    env = DispatchEnv(scenario_from_dict(scenario_doc(robots=[(0, 0), (2, 12)], docks=[(0, 14)],
                                                      tasks=[(0.0, (0, 1), (0, 12))], floor=(40, 20))),
                      cfg, faults=[Fault(12.0, "fail", "r0")])
    r = run_episode(env.scenario, FIFOPolicy(), cfg, env=env)
    assert [a[:2] for a in r["assignments"]] == [("t0", "r0"), ("t0", "r1")] and r["delivered"] == 1
    assert env.fleet.free_pos[0].tolist() == [0.0, pytest.approx(10.5, abs=1e-12)]
    assert env.fleet.charge_log == [] and env.fleet.charges == 0
    # failed at 40, idle at the dock after its charge (ended 31): where it rests, full
    env = DispatchEnv(scenario_from_dict(scenario_doc(robots=[(0, 0), (20, 19)], docks=[(0, 14)],
                                                      tasks=[(0.0, (0, 1), (0, 12))], floor=(40, 20))),
                      cfg, faults=[Fault(40.0, "fail", "r0")])
    run_episode(env.scenario, FIFOPolicy(), cfg, env=env)
    assert env.fleet.free_pos[0].tolist() == [0.0, 14.0] and env.fleet.free_soc[0] == 1.0
    assert env.fleet.charges == 1


def test_a_full_robot_that_can_serve_nothing_is_a_deadlock():
    """Capacity 20 m, reserve 0.05: from (0, 0) the task at (19, 0) -> (19, 1) needs
    19 + 1 + sqrt2 (to the dock) > 19 m. The robot is full, so charging cannot help: the
    episode ends in a DeadlockError naming the task (it is not sent to the dock to wait)."""
    from mrta_ros.core.env import DeadlockError

    cfg = CFG1.replace(battery_capacity_m=20.0, reserve_soc=0.05)
    sc = scenario_from_dict(scenario_doc(robots=[(0, 0)], docks=[(18, 0)], tasks=[(0.0, (19, 0), (19, 1))],
                                         floor=(20, 20)))
    with pytest.raises(DeadlockError, match=r"tasks \['t0'\]"):
        run_episode(sc, FIFOPolicy(), cfg)


def test_failure_after_pickup_is_a_recovery_task_from_where_it_stopped():
    # r0 picks up at 11 s, then drives 10 m up; at 13 s it has done 0.5 + 1 = 1.5 m
    env = DispatchEnv(two_robot_line(), CFG1, faults=[Fault(13.0, "fail", "r0")])
    r = run_episode(env.scenario, FIFOPolicy(), CFG1, env=env)
    assert [a[:2] for a in r["assignments"]] == [("t0", "r0"), ("t0", "r1")]
    assert env.scenario.task_origin[0] == pytest.approx([10.0, 1.5])
    assert env.events[0][1:4] == ("reassigned", "t0", "r0") and env.events[0][4] == "after_pickup"
    assert r["delivered"] == 1


def test_failed_robot_is_masked_until_it_recovers():
    sc = generate_scenario(dist="uniform", n_tasks=80, n_robots=3, seed=4)
    env = DispatchEnv(sc, faults=parse_faults("fail:r1@100,recover:r1@600"))
    r = run_episode(sc, BFOPolicy(), env=env)
    assert r["delivered"] == 80
    r1 = [c for (task, rob, c) in r["assignments"] if rob == "r1"]
    assert r1 and not any(100 <= c < 600 for c in r1)
    assert any(c >= 600 for c in r1)


def test_cancellation_outcomes():
    """At a moment with a waiting, an unstarted committed, an under-way and a delivered task:
    dropped, withdrawn, stopped, and two refusals; then the episode ends with the rest."""
    sc = generate_scenario(dist="gaussian", n_tasks=60, n_robots=3, seed=2)
    env = DispatchEnv(sc)
    obs = env.reset()
    pol = BFOPolicy()
    f = env.fleet

    def moment():
        unstarted = [c[0] for j in range(3) for c in f.commitments[j] if c[1] > env.now]
        under_way = [c[0] for j in range(3) for c in f.commitments[j] if c[1] <= env.now < c[3]]
        delivered = [i for i in range(sc.n_tasks) if f.delivery_time[i] <= env.now]
        return unstarted, under_way, delivered

    while obs is not None and not (env.buffer and all(moment())):
        slot = pol.choose_task(obs)
        obs, _, _ = env.step(slot, pol.choose_robot(obs, slot))
    unstarted, under_way, delivered = moment()
    assert obs is not None and env.buffer and unstarted and under_way and delivered, "no such moment"
    waiting = env.scenario.task_ids[env.buffer[-1]]
    assert env.cancel(waiting) == "dropped"
    j = next(j for j in range(3) for c in f.commitments[j] if c[0] == unstarted[0])
    assert env.cancel(sc.task_ids[unstarted[0]]) == "withdrawn"
    assert unstarted[0] not in [c[0] for c in f.commitments[j]]  # out of the robot's plan
    assert np.isnan(f.exec_start[unstarted[0]]) and env.robot_of[unstarted[0]] == -1
    assert env.cancel(sc.task_ids[under_way[0]]) == "stopped"
    with pytest.raises(ValueError, match="already delivered"):
        env.cancel(sc.task_ids[delivered[0]])
    with pytest.raises(ValueError, match="unknown task 'nope'"):
        env.cancel("nope")
    with pytest.raises(ValueError, match="already cancelled"):
        env.cancel(waiting)
    while obs is not None:
        slot = pol.choose_task(obs)
        obs, _, _ = env.step(slot, pol.choose_robot(obs, slot))
    s = env.summary()
    assert s["cancelled"] == 3 and s["delivered"] == 57
    assert [e[4] for e in env.events if e[1] == "cancelled"] == ["dropped", "withdrawn", "stopped"]
    gone = {waiting, sc.task_ids[unstarted[0]], sc.task_ids[under_way[0]]}
    assert {tid for i, tid in enumerate(sc.task_ids) if np.isfinite(f.delivery_time[i])} == set(sc.task_ids) - gone


def test_remove_fault_exactly():
    """r0 (0, 0) takes t0 (pick-up at t(10) = 11, delivery at 22 at (10, 10)); at 1 s it also
    takes t1 from (10, 11) (unstarted, pick-up at 22 + t(1) = 24 against r1's 1 + t(30.68)).
    remove:r0@5: r0 finishes t0, t1 goes back and r1 (39, 1) takes it at 5 s: TRTO
    hypot(29, 10), TTGT 5 - 1 = 4, delivered at 5 + t(hypot(29, 10)) + t(4) = 11 + hypot(29, 10)."""
    d1 = math.hypot(29.0, 10.0)
    sc = scenario_from_dict(scenario_doc(robots=[(0, 0), (39, 1)], docks=[(30, 0)],
                                         tasks=[(0.0, (10, 0), (10, 10)), (1.0, (10, 11), (10, 15))],
                                         floor=(40, 20)))
    env = DispatchEnv(sc, CFG1, faults=parse_faults("remove:r0@5"))
    r = run_episode(env.scenario, FIFOPolicy(), CFG1, env=env)
    assert r["assignments"] == [("t0", "r0", 0.0), ("t1", "r0", 1.0), ("t1", "r1", 5.0)]
    t = env.task_table()
    assert t["delivery"].tolist() == [22.0, pytest.approx(11.0 + d1, abs=1e-12)]
    assert r["trto"] == pytest.approx(10.0 + d1, abs=1e-12) and r["ttgt"] == pytest.approx(4.0, abs=1e-12)
    assert r["reassigned"] == 1 and r["failed_robots"] == 0 and r["delivered"] == 2
    assert [e[1:] for e in env.events] == [("reassigned", "t1", "r0", "unstarted"), ("removed", "", "r0", "")]
    f = env.fleet
    assert f.removed[0] and f.failed[0] and f.free_pos[0].tolist() == [10.0, 10.0]
    assert f.distance_m[0] == pytest.approx(20.0, abs=1e-12)  # t0 only: the plan for t1 is gone
    assert f.empty_m.tolist() == [10.0, pytest.approx(d1, abs=1e-12)]
    # task time: r0 only t0 (0 .. 22), r1 t1 (5 .. 11 + d1); utilisation over 2 robots x makespan
    assert f.task_time_s.tolist() == [22.0, pytest.approx(6.0 + d1, abs=1e-12)]
    assert r["makespan"] == pytest.approx(11.0 + d1, abs=1e-12)
    assert r["utilisation"] == pytest.approx((28.0 + d1) / (2 * (11.0 + d1)), abs=1e-12)
    assert r["delivery_wait_p95"] == pytest.approx(np.percentile([22.0, 10.0 + d1], 95), abs=1e-12)
    assert t["arrival"].tolist() == [0.0, 1.0]
    assert r["delivery_wait_mean"] == pytest.approx((22.0 + 10.0 + d1) / 2, abs=1e-12)
    assert (r["robots"], r["tasks"], r["restarts"], r["cancelled"]) == (2, 2, 0, 0)
    with pytest.raises(ValueError, match="has been removed"):
        env.apply_fault("recover", "r0")


def test_added_robot_placement():
    """add without a place: the 2 m grid point nearest the floor centre at least 2 m from every
    robot (ties in grid order); with /X/Y: exactly there; off the floor: refused."""
    sc = scenario_from_dict(scenario_doc(robots=[(9, 9)], docks=[(0, 0)],
                                         tasks=[(0.0, (2, 2), (3, 3))], floor=(20, 20)))
    env = DispatchEnv(sc, CFG1)
    env.reset()
    env.apply_fault("add", "a1")  # (9, 9) is taken; (11, 9) is the next of the four at sqrt 2
    env.apply_fault("add", "a2", xy=(3.0, 4.0))
    assert env.scenario.robot_ids == ["r0", "a1", "a2"]
    assert env.scenario.robot_xy.tolist() == [[9.0, 9.0], [11.0, 9.0], [3.0, 4.0]]
    assert env.fleet.free_pos.tolist() == [[9.0, 9.0], [11.0, 9.0], [3.0, 4.0]]
    assert env.fleet.free_soc.tolist()[1:] == [1.0, 1.0] and env.fleet.free_time.tolist()[1:] == [0.0, 0.0]
    for name in ("distance_m", "empty_m", "task_time_s"):
        assert getattr(env.fleet, name).tolist() == [0.0, 0.0, 0.0], name
    env.apply_fault("add", "a3")  # (11, 9) now taken too: (9, 11)
    assert env.scenario.robot_xy[-1].tolist() == [9.0, 11.0]
    with pytest.raises(ValueError, match="off the floor"):
        env.apply_fault("add", "a4", xy=(21.0, 3.0))
    with pytest.raises(ValueError, match="already exists"):
        env.apply_fault("add", "a2", xy=(5.0, 5.0))
    assert env.scenario.n_robots == 4
    # no grid point 2 m clear of every robot: the floor centre
    full = scenario_from_dict(scenario_doc(robots=[(1, 1), (3, 1), (1, 3), (3, 3)], docks=[(0, 0)],
                                           tasks=[(0.0, (2, 1), (2, 3))], floor=(4, 4)))
    env = DispatchEnv(full, CFG1)
    env.reset()
    env.apply_fault("add", "c")
    assert env.scenario.robot_xy[-1].tolist() == [2.0, 2.0]


def test_injected_add_place_rejections_and_cancel_before_arrival():
    """add:a5@1/3/4 puts the robot at (3, 4) ('added' event); a cancel of an unknown task and a
    fail of an unknown robot are rejected with the target in the task / robot field; a task
    cancelled before it arrives (the very next arrival) is dropped."""
    sc = scenario_from_dict(scenario_doc(robots=[(9, 9)], docks=[(0, 0)],
                                         tasks=[(0.0, (2, 2), (3, 3)), (30.0, (5, 5), (6, 6)),
                                                (40.0, (5, 6), (6, 7))], floor=(20, 20)))
    env = DispatchEnv(sc, CFG1, faults=parse_faults("add:a5@1/3/4,cancel:zz@2,fail:r9@3,cancel:t1@4"))
    r = run_episode(env.scenario, FIFOPolicy(), CFG1, env=env)
    assert env.scenario.robot_xy[-1].tolist() == [3.0, 4.0]
    events = [e[1:4] for e in env.events]
    assert events == [("added", "", "a5"), ("rejected", "zz", ""), ("rejected", "", "r9"), ("cancelled", "t1", "")]
    assert [e[4] for e in env.events if e[1] == "cancelled"] == ["dropped"]
    assert r["cancelled"] == 1 and r["rejected_inputs"] == 2 and r["delivered"] == 2


def test_a_robot_that_cannot_serve_goes_charging_first():
    """SOC 0.35 >= threshold 0.3, but the task needs (2 + 18 + |(20, 4) - (0, 2)|) / 100 > 0.3
    above the reserve: the idle robot goes charging at once: 2 m to d0 (t(2) = 3 s, SOC 0.33),
    0.67 / 0.01 = 67 s, free at 70 at (0, 2); then TRTO hypot(2, 2), TTGT 70."""
    cfg = CFG1.replace(battery_capacity_m=100.0, charge_threshold=0.3, charge_rate_factor=1.0, reserve_soc=0.05)
    doc = scenario_doc(robots=[(2, 2, 0.35)], docks=[(0, 2)], tasks=[(0.0, (2, 4), (20, 4))], floor=(30, 10))
    r = run_episode(scenario_from_dict(doc), FIFOPolicy(), cfg)
    assert r["charges"] == 1 and r["trto"] == pytest.approx(math.hypot(2, 2), abs=1e-12)
    assert r["ttgt"] == pytest.approx(70.0, abs=1e-12)


def test_fault_ids_may_contain_colons():
    assert parse_faults("cancel:ns:t1@3,fail:a:b@4") == [Fault(3.0, "cancel", "ns:t1"), Fault(4.0, "fail", "a:b")]


FAULT = st.tuples(st.floats(0, 1200), st.sampled_from(["fail", "recover", "add", "remove", "cancel"]),
                  st.integers(0, 7))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n_robots=st.integers(2, 6), n_tasks=st.integers(5, 60),
       raw=st.lists(FAULT, max_size=8))
def test_every_accepted_task_delivered_exactly_once_under_faults(seed, n_robots, n_tasks, raw):
    sc = generate_scenario(dist="uniform", n_tasks=n_tasks, n_robots=n_robots, seed=seed)
    faults = [Fault(t, k, (f"t{i}" if k == "cancel" else (f"x{i}" if k == "add" else f"r{i}")))
              for t, k, i in raw]
    # keep at least one robot that never fails or leaves, so that the episode can end
    faults = [f for f in faults if f.target != "r0" or f.kind in ("recover", "cancel")]
    env = DispatchEnv(sc, faults=faults)
    r = run_episode(sc, BFOPolicy(), env=env)
    t = env.task_table()
    live = ~env.cancelled
    assert np.all(np.isfinite(t["delivery"][live]))
    assert r["delivered"] == live.sum()
    # exactly once: a task is committed once, plus once more per time it came back
    # (reassigned); a cancelled one was still held (withdrawn / stopped) or was not (dropped)
    commits = collections.Counter(task for task, _, _ in r["assignments"])
    back = collections.Counter(task for (_, event, task, _, _) in env.events if event == "reassigned")
    held_at_cancel = {task for (_, event, task, _, d) in env.events if event == "cancelled" and d != "dropped"}
    for i, tid in enumerate(sc.task_ids):
        assert commits[tid] == back[tid] + (1 if live[i] or tid in held_at_cancel else 0), tid
    # the last commitment of every live task is the robot that delivered it
    last = {task: robot for task, robot, _ in r["assignments"]}
    assert {tid: last[tid] for i, tid in enumerate(sc.task_ids) if live[i]} == \
        {tid: env.scenario.robot_ids[env.robot_of[i]] for i, tid in enumerate(sc.task_ids) if live[i]}
    # no commitment to a robot while it was failed or after it was removed
    down = {}
    for (time_s, event, _task, robot, _) in env.events:
        if event in ("failed", "removed"):
            down.setdefault(robot, []).append([time_s, math.inf if event == "removed" else None])
        if event == "recovered":
            down[robot][-1][1] = time_s
    for task, robot, c in r["assignments"]:
        for start, end in down.get(robot, []):
            assert not (start <= c < (end if end is not None else math.inf)), (task, robot, c)
    # the counters are the event log's
    events = collections.Counter(e[1] for e in env.events)
    assert r["reassigned"] == events["reassigned"] and r["rejected_inputs"] == events["rejected"]
    assert r["failed_robots"] == events["failed"] and r["cancelled"] == events["cancelled"] == (~live).sum()


def test_faults_under_the_simulator():
    sc = generate_scenario(dist="gaussian", n_tasks=60, n_robots=5, seed=8)
    faults = parse_faults("fail:r1@590,add:r5@600,remove:r2@620,recover:r1@700,cancel:t50@610")
    env = DispatchEnv(sc, motion="lqr_apf", faults=faults)
    r = run_episode(sc, BFOPolicy(), env=env)
    assert r["delivered"] == 59 and r["cancelled"] == 1
    assert r["collisions"] == 0 and r["failed_robots"] == 1
    assert any(rob == "r5" for _, rob, _ in r["assignments"])
