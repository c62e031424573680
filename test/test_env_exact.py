"""Hand-computed episodes: FIFO and BFO costs asserted exactly (SPEC.md arithmetic).

Model for all episodes here: v_max = 1 m/s, a_max = 1 m/s^2, so v^2/a = 1 m and
t(d) = d + 1 for d >= 1, 2 sqrt(d) below. Capacity 20 m, threshold 0.5,
charge rate factor 1 (0.05 SOC/s), reserve 0.05, L = 5, Q = 1, alpha = 1.
"""
import math

import pytest
from conftest import scenario_doc

from mrta_ros.core.config import ModelConfig
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.policies import BFOPolicy, FIFOPolicy, MatchingPolicy
from mrta_ros.core.scenario import scenario_from_dict

CFG = ModelConfig(v_max_mps=1.0, a_max_mps2=1.0, battery_capacity_m=20.0, charge_threshold=0.5,
                  charge_rate_factor=1.0, reserve_soc=0.05)
S17 = math.sqrt(17.0)
T = 25.0 + 2.0 * S17  # r0's charge at d0 ends: 13 + (sqrt17 + 1) + (0.55 + sqrt17/20) / 0.05


def charging_episode():
    """Two robots, one dock, four tasks.

    t=0: t0 -> r0 (pickup 2 vs 4), t1 -> r1; both deliver at 13 with SOC 0.45 < 0.5
    and charge at the only dock d0 (6, 0): r0 arrives 13 + sqrt17 + 1, charges
    until T = 25 + 2 sqrt17; r1 arrives at 19 but the dock is reserved until T
    (contention), so it charges T .. T + 16. t2 (arrival 20) and t3 (arrival 21)
    wait: no robot is idle until T.
    """
    return scenario_from_dict(scenario_doc(
        robots=[(0, 0), (0, 4)],
        docks=[(6, 0)],
        tasks=[(0.0, (0, 1), (10, 1)), (0.0, (0, 3), (10, 3)),
               (20.0, (6, 8), (6, 7)), (21.0, (6, 2), (6, 6))]))


def test_fifo_charging_episode():
    """FIFO at T gives t2 to r0 (trto 8, ttgt T - 20); delivered at T + 11 with SOC 0.55.

    At T + 11 r0 is idle but the reserve rule forbids t3 for it (0.55 - (5 + 4 + 6)/20 < 0.05),
    so t3 goes to the busy r1: it starts at r1's charge end T + 16 (trto 2, ttgt T + 16 - 21).
    """
    r = run_episode(charging_episode(), FIFOPolicy(), CFG)
    assert r["assignments"] == [("t0", "r0", 0.0), ("t1", "r1", 0.0), ("t2", "r0", T),
                                ("t3", "r1", pytest.approx(T + 11))]
    assert r["trto"] == pytest.approx(1 + 1 + 8 + 2, abs=1e-12)
    assert r["ttgt"] == pytest.approx((T - 20) + (T + 16 - 21), abs=1e-12)
    assert r["cost"] == pytest.approx(37 + 4 * S17, abs=1e-12)
    assert r["charges"] == 2
    assert r["delivered"] == 4
    assert r["makespan"] == pytest.approx(T + 24, abs=1e-12)  # t3: T+16 + t(2)=3 + t(4)=5


def test_bfo_charging_episode():
    """BFO at T: pairs pick up at t2/r0 T+9, t2/r1 T+25, t3/r0 T+3, t3/r1 T+19 -> (t3, r0).

    r0 delivers t3 at T + 8 (SOC 0.7), then takes t2 (pickup T + 11 < r1's T + 25).
    """
    r = run_episode(charging_episode(), BFOPolicy(), CFG)
    assert r["assignments"] == [("t0", "r0", 0.0), ("t1", "r1", 0.0), ("t3", "r0", T),
                                ("t2", "r0", pytest.approx(T + 8))]
    assert r["trto"] == pytest.approx(1 + 1 + 2 + 2, abs=1e-12)
    assert r["ttgt"] == pytest.approx((T - 21) + (T + 8 - 20), abs=1e-12)
    assert r["cost"] == pytest.approx(23 + 4 * S17, abs=1e-12)
    assert r["makespan"] == pytest.approx(T + 13, abs=1e-12)
    assert r["charges"] == 2


def test_bfo_tie_goes_to_earlier_slot_then_lower_robot():
    """Robots 2 m either side of a shared origin: all four pick-ups tie at t(2) = 3 s.

    BFO takes slot 0 and r0; then t1 goes to the idle r1 (r0 is busy until 7 s).
    """
    sc = scenario_from_dict(scenario_doc(
        robots=[(2, 5), (6, 5)], docks=[(6, 0)],
        tasks=[(0.0, (4, 5), (4, 8)), (0.0, (4, 5), (4, 2))]))
    r = run_episode(sc, BFOPolicy(), CFG)
    assert r["assignments"][:2] == [("t0", "r0", 0.0), ("t1", "r1", 0.0)]
    assert r["cost"] == pytest.approx(4.0)


def test_busy_robot_can_be_chosen_when_sooner():
    """r1 is busy until 4 but next to the new task; the idle r0 is 9 m away.

    t0 (arrival 0) goes to r1 (pickup t(1)=2 vs t(9)=10); delivered at 2 + t(2)=3 -> 5.
    t1 arrives at 1 with origin at t0's destination; r0 is idle: FIFO compares
    r0: 1 + t(sqrt(81+4))... and r1: 5 + 0 = 5, and takes the busy r1.
    """
    sc = scenario_from_dict(scenario_doc(
        robots=[(0, 0), (10, 0)], docks=[(6, 0)],
        tasks=[(0.0, (9, 0), (9, 2)), (1.0, (9, 2), (9, 4))]))
    r = run_episode(sc, FIFOPolicy(), CFG)
    assert [a[:2] for a in r["assignments"]] == [("t0", "r1"), ("t1", "r1")]
    assert r["assignments"][1][2] == 1.0  # committed on arrival, while r1 is busy
    assert r["ttgt"] == pytest.approx(0.0 + (5.0 - 1.0))
    assert r["trto"] == pytest.approx(1.0 + 0.0)


def test_step_rewards_by_hand_with_alpha_two():
    """The FIFO charging episode stepped by hand, alpha = 2 (FIFO's choices do not use alpha):
    (t0, r0) TRTO 1, TTGT 0; (t1, r1) 1, 0; (t2, r0) at T: from d0 (6, 0) to (6, 8) = 8 m,
    TTGT T - 20; (t3, r1) at T + 11: from d0 to (6, 2) = 2 m, starts at r1's charge end
    T + 16, TTGT T + 16 - 21. Reward = -(TRTO + 2 TTGT)."""
    from mrta_ros.core.env import DispatchEnv

    cfg = CFG.replace(alpha=2.0)
    env = DispatchEnv(charging_episode(), cfg)
    obs, pol, rewards = env.reset(), FIFOPolicy(), []
    while obs is not None:
        slot = pol.choose_task(obs)
        obs, reward, _ = env.step(slot, pol.choose_robot(obs, slot))
        rewards.append(reward)
    want = [-1.0, -1.0, -(8.0 + 2 * (T - 20)), -(2.0 + 2 * (T + 16 - 21))]
    assert rewards == [pytest.approx(w, abs=1e-12) for w in want]
    assert env.summary()["cost"] == pytest.approx(-sum(want), abs=1e-12)


def test_step_ttgt_counts_from_look_ahead_entry_not_arrival():
    """L = 1, one robot at (0, 0): t0 (arrival 0, (1, 0) -> (5, 0)) is served at once,
    pick-up at t(1) = 2, delivery at 2 + t(4) = 7 at (5, 0). t1 arrives at 1 and enters the
    LA at once; t2 arrives at 2 but waits outside the LA (L = 1) until t1 is committed at 7
    (robot idle again): t1 -> r0 at 7 (from (5, 0) to (5, 1): TRTO 1, TTGT 7 - 1 = 6,
    reward -7), delivered at 7 + t(1) + t(2) = 12. t2 enters the LA at 7 (not at its
    arrival 2) and is committed when the robot is idle at 12: TRTO 0 (it starts at t1's
    destination), TTGT 12 - 7 = 5, reward -5 (from arrival it would be -10)."""
    from mrta_ros.core.env import DispatchEnv

    sc = scenario_from_dict(scenario_doc(
        robots=[(0, 0)], docks=[(0, 6)],
        tasks=[(0.0, (1, 0), (5, 0)), (1.0, (5, 1), (5, 3)), (2.0, (5, 3), (5, 5))]))
    cfg = CFG.replace(la_length=1, battery_capacity_m=1000.0)
    env = DispatchEnv(sc, cfg)
    obs, pol, steps = env.reset(), FIFOPolicy(), []
    while obs is not None:
        slot = pol.choose_task(obs)
        obs, reward, info = env.step(slot, pol.choose_robot(obs, slot))
        steps.append((info["task"], env.commit_time[info["task"]], info["ttgt"], reward, info["trto"],
                      info["robot"]))
    assert [s[0] for s in steps] == [0, 1, 2]
    assert [s[1] for s in steps] == [0.0, 7.0, 12.0]
    assert env.la_entry.tolist() == [0.0, 1.0, 7.0]
    assert [(s[2], s[3]) for s in steps] == [(0.0, -1.0), (6.0, -7.0), (5.0, -5.0)]
    assert [s[4] for s in steps] == [1.0, 1.0, 0.0]  # the step's TRTO
    assert [s[5] for s in steps] == [0, 0, 0]  # the robot
    from mrta_ros.core.env import InvalidAction

    env = DispatchEnv(sc, cfg)
    env.reset()
    with pytest.raises(InvalidAction, match=r"LA slot 3 is not a valid choice \(valid: \[0\]\)"):
        env.step(3, 0)
    with pytest.raises(InvalidAction, match=r"robot 1 is not eligible for LA slot 0"):
        env.step(0, 1)


def test_build_observation_exactly():
    """Two real LA tasks padded to L = 3 (slot 2 repeats slot 0), two robots; every field."""
    from mrta_ros.core.env import build_observation

    cfg = CFG.replace(la_length=3, max_unstarted=1)
    o = build_observation(now=10.0, cfg=cfg, floor=(12, 12), la_tasks=[4, 7], origin=[[0, 0], [3, 4]],
                          dest=[[0, 2], [3, 0]], la_entry=[2.0, 6.0], near_dock_m=[1.0, 2.0],
                          free_pos=[[0, 1], [3, 0]], free_time=[8.0, 15.0], free_soc=[1.0, 0.3],
                          n_pending=[0, 0], failed=[False, False], idle=[True, False], v_max=[1.0, 1.0],
                          a_max=[1.0, 1.0])
    assert o.la_tasks.tolist() == [4, 7, 4] and o.task_real.tolist() == [True, True, False]
    # columns: origin x, y, destination x, y, origin-destination distance, wait since LA entry
    assert o.tasks.tolist() == [[0, 0, 0, 2, 2, 8], [3, 4, 3, 0, 4, 4], [0, 0, 0, 2, 2, 8]]
    assert o.robots.tolist() == [[0, 1, 0, 1.0], [3, 0, 5, 0.3]]  # free position, time until free, SOC
    assert o.exec_start.tolist() == [10.0, 15.0]
    # TRTO: |(0,1)-(0,0)| = 1, |(3,0)-(0,0)| = 3, |(0,1)-(3,4)| = 3 sqrt2, |(3,0)-(3,4)| = 4
    s2 = 3 * math.sqrt(2)
    assert o.trto_m.tolist() == [[1, 3], [pytest.approx(s2), 4], [1, 3]]
    # pick-up at exec start + t(d): t(1) = 2, t(3) = 4, t(3 sqrt2) = 3 sqrt2 + 1, t(4) = 5
    assert o.pickup_at.tolist() == [[12, 19], [pytest.approx(11 + s2), 20], [12, 19]]
    assert o.pickup_s.tolist() == [[2, 9], [pytest.approx(1 + s2), 10], [2, 9]]
    assert o.ttgt_s.tolist() == [[8, 13], [4, 9], [8, 13]]  # exec start - LA entry
    # SOC need (d1 + od + near dock) / 20: r1 at 0.3 fails the reserve for both tasks
    assert o.elig.tolist() == [[True, False], [True, False], [True, False]]
    assert o.task_mask.tolist() == [True, True, False] and o.idle.tolist() == [True, False]
    assert o.floor.tolist() == [12.0, 12.0] and o.alpha == cfg.alpha and o.now == 10.0


@pytest.mark.parametrize("n_real", [0, 4])
def test_build_observation_without_a_real_la_task_or_over_l_is_a_clear_error(n_real):
    """No real LA task is not a decision epoch (it was an IndexError from the padding), and
    more than L tasks cannot be an observation of L slots (it was a broadcasting error)."""
    from mrta_ros.core.env import build_observation

    cfg = CFG.replace(la_length=3)
    with pytest.raises(ValueError, match=rf"{n_real} look-ahead tasks; an observation needs 1 to la_length=3"):
        build_observation(now=0.0, cfg=cfg, floor=(12, 12), la_tasks=list(range(n_real)),
                          origin=[[0, 0]] * n_real, dest=[[0, 2]] * n_real, la_entry=[0.0] * n_real,
                          near_dock_m=[1.0] * n_real, free_pos=[[0, 1]], free_time=[0.0], free_soc=[1.0],
                          n_pending=[0], failed=[False], idle=[True], v_max=[1.0], a_max=[1.0])



def test_matching_commits_earliest_matched_pair():
    """r0 (0, 0) and r1 (6, 0) idle at t=0; t0 from (4, 0) to (4, 10), t1 from (9, 0) to
    (9, 10), both arriving at 0 (TTGT 0, so a pair costs its TRTO). BFO takes the earliest
    pick-up, t0/r1 (2 m, t(2) = 3), then t1 -> r0 (9 m): TRTO 11. The matching is
    {t0-r0 4, t1-r1 3} = 7 < {t0-r1 2, t1-r0 9} = 11 (no tie); of its pairs it commits the
    earlier pick-up, t1/r1 at t(3) = 4 (t0/r0: t(4) = 5), then t0: r0 (4 m, TTGT 0) against
    the busy r1 (free at 4 + t(10) = 15 at (9, 10): hypot(5, 10) + 15). TRTO 7, cost 7."""
    sc = scenario_from_dict(scenario_doc(
        robots=[(0, 0), (6, 0)], docks=[(20, 0)], floor=(30, 30),
        tasks=[(0.0, (4, 0), (4, 10)), (0.0, (9, 0), (9, 10))]))
    cfg = CFG.replace(battery_capacity_m=1000.0)
    r = run_episode(sc, MatchingPolicy(), cfg)
    assert r["assignments"] == [("t1", "r1", 0.0), ("t0", "r0", 0.0)]
    assert r["trto"] == 7.0 and r["ttgt"] == 0.0 and r["cost"] == 7.0
    b = run_episode(sc, BFOPolicy(), cfg)
    assert b["assignments"] == [("t0", "r1", 0.0), ("t1", "r0", 0.0)] and b["cost"] == 11.0
    # the rejected alternative commit rule (cheapest matched pair first) takes t1/r1 (3 m) too
    assert run_episode(sc, MatchingPolicy("cheapest"), cfg)["assignments"] == r["assignments"]
