"""The fleet adapter's pure session (nav2_adapter.session): no rclpy, no DDS.

A scripted "robot" answers each goal by reporting poses; the tests check when legs end
(tolerance + speed), dwell, the charging end rule read from the battery, stale / stuck
faults, bad data and late join, through the same (kind, record) outputs the node publishes.
"""
import dataclasses
import math

import numpy as np
import pytest
from conftest import scenario_doc

from mrta_msgs_py.records import robot_rows
from mrta_ros.core.config import ModelConfig
from mrta_ros.core.scenario import scenario_from_dict
from nav2_adapter.session import AdapterParams, Nav2Fleet, Nav2Session, RobotConfig, robot_configs

P = AdapterParams(pos_tol_m=0.25, speed_tol_mps=0.15, stale_s=5.0, join_s=5.0, stuck_s=20.0, progress_m=0.5,
                  goal_resend_s=4.0, error_every_s=1.0, degraded_s=10.0)


def make(robots=((1.0, 1.0), (10.0, 10.0)), docks=((0.0, 6.0),), cfg=None, configs=(), params=P):
    sc = scenario_from_dict(scenario_doc(list(robots), [], list(docks)))
    cfg = cfg or ModelConfig()
    fleet = Nav2Fleet(sc, cfg, list(configs), params)
    s = Nav2Session(fleet, sc.robot_ids, list(configs), params=params)
    return s


def kinds(out, kind):
    return [rec for k, rec in out if k == kind]


def goals(out):
    return {g["robot_id"]: (g["x"], g["y"]) for g in kinds(out, "goal")}


def assign(s, seq, task, robot, origin, dest):
    return s.on_assignment({"seq": seq, "epoch": seq, "task_id": task, "robot_id": robot, "origin": list(origin),
                            "destination": list(dest), "stamp": s.now, "policy": "test"})


def events(state):
    return [(e["event"], e["task_id"]) for e in state.get("events", [])]


def report_all(s, now, speed=0.0):
    """Every robot reports where the session believes it is (keeps them fresh)."""
    out = []
    for j, rid in enumerate(s.robot_ids):
        x, y = s.fleet.dyn.state[j, :2]
        out += s.on_pose(rid, x, y, speed, 0.0, now, now)
    return out


def test_leg_ends_within_tolerance_and_below_speed_only():
    s = make()
    s.start(0.0)
    st = assign(s, 0, "t0", "r0", (5.0, 1.0), (5.0, 5.0))
    assert ("started", "t0") in events(st)
    assert goals(s.pop()) == {"r0": (5.0, 1.0)}
    report_all(s, 1.0)
    # near the origin but too fast: the leg goes on
    s.on_pose("r0", 4.9, 1.0, 0.5, 0.0, 2.0, 2.0)
    out = s.tick(2.0)
    assert not kinds(out, "fleet_state") and s.fleet.phase[0] == 1  # TO_ORIGIN
    # slow but just outside the tolerance: still on the leg
    s.on_pose("r0", 5.0 - 0.26, 1.0, 0.0, 0.0, 3.0, 3.0)
    assert not kinds(s.tick(3.0), "fleet_state")
    # within 0.25 m and below 0.15 m/s: picked up (dwell 0), the next leg's goal goes out
    s.on_pose("r0", 5.0 - 0.2, 1.0, 0.1, 0.0, 4.0, 4.0)
    out = s.tick(4.0)
    (st,) = kinds(out, "fleet_state")
    assert ("picked_up", "t0") in events(st)
    assert goals(out) == {"r0": (5.0, 5.0)}
    s.on_pose("r0", 5.0, 5.0, 0.0, 0.0, 5.0, 5.0)
    (st,) = kinds(s.tick(5.0), "fleet_state")
    ev = {e["event"]: e for e in st["events"]}
    assert ev["delivered"]["stamp"] == 5.0 and robot_rows(st)[0]["state"] == "idle"


def test_dwell_per_robot():
    s = make(configs=[RobotConfig("r0", pickup_s=3.0, dropoff_s=2.0)])
    s.start(0.0)
    assign(s, 0, "t0", "r0", (1.0, 1.0), (1.0, 4.0))  # origin where it stands
    out = s.tick(0.5)
    assert not [e for st in kinds(out, "fleet_state") for e in events(st) if e[0] == "picked_up"]
    report_all(s, 3.4)
    assert not kinds(s.tick(3.4), "fleet_state")  # dwell until 0.5 + 3
    out = s.tick(3.6)
    (st,) = kinds(out, "fleet_state")
    assert ("picked_up", "t0") in events(st) and st["events"][0]["stamp"] == 3.6
    s.on_pose("r0", 1.0, 4.0, 0.0, 0.0, 5.0, 5.0)
    s.tick(5.0)
    report_all(s, 6.9)
    assert not kinds(s.tick(6.9), "fleet_state")
    (st,) = kinds(s.tick(7.1), "fleet_state")
    assert ("delivered", "t0") in events(st)


def test_robot_config_from_parameters():
    (rc,) = robot_configs(["r0"], {"r0.namespace": "/fleet_a/r0", "r0.pose_source": "amcl_pose",
                                   "r0.pickup_s": 2, "r1.namespace": "/x"})
    assert rc == RobotConfig("r0", namespace="/fleet_a/r0", pose_source="amcl_pose", pickup_s=2.0)
    with pytest.raises(ValueError, match="unknown setting 'speed'"):
        robot_configs(["r0"], {"r0.speed": 1.0})
    with pytest.raises(ValueError, match="pose_source"):
        RobotConfig("r0", pose_source="gps")


def test_charging_ends_when_the_battery_reads_full():
    cfg = ModelConfig()
    s = make(robots=((1.0, 1.0, 0.2), (10.0, 10.0)), cfg=cfg)  # r0 below the threshold: start() plans a charge
    s.start(0.0)
    out = s.pop()
    assert goals(out) == {"r0": (0.0, 6.0)}  # to the dock
    s.on_pose("r0", 0.0, 6.0, 0.0, 0.0, 3.0, 3.0)
    s.on_battery("r0", 0.25, False, 3.0, 3.0)
    s.tick(3.0)
    assert s.fleet.state_names()[0] == "charging"
    for t, soc in ((4.0, 0.6), (5.0, 0.998)):
        s.on_pose("r0", 0.0, 6.0, 0.0, 0.0, t, t)
        s.on_battery("r0", soc, True, t, t)
        s.tick(t)
        assert s.fleet.state_names()[0] == "charging", soc
    s.on_battery("r0", 0.9995, True, 6.0, 6.0)  # >= full_soc 0.999: the model's rule (to 1.0)
    s.tick(6.0)
    assert s.fleet.state_names()[0] != "charging"
    assert s.fleet.charge_log and s.fleet.charge_log[-1][-1] == 6.0


def test_stale_pose_fails_the_robot_and_fresh_poses_recover_it():
    s = make()
    s.start(0.0)
    assign(s, 0, "t0", "r0", (5.0, 1.0), (5.0, 5.0))
    report_all(s, 4.0)
    s.on_pose("r1", 10.0, 10.0, 0.0, 0.0, 9.5, 9.5)
    out = s.tick(9.5)  # r0: last pose at 4.0, 5.5 s > stale_s
    assert kinds(out, "fleet_command") == [{"command": "fail", "robot_id": "r0"}]
    assert any("no valid pose for 5.5 s" in e["reason"] for e in kinds(out, "error"))
    assert not kinds(s.tick(9.6), "fleet_command")  # asked once
    # the task buffer orders the fail (with seq): the fleet gives the task back
    st = s.on_command({"command": "fail", "robot_id": "r0", "seq": 1, "stamp": 9.6})
    assert st["answer"]["tasks"] == [{"task_id": "t0", "state": "before_pickup", "position": [1.0, 1.0]}]
    s.on_pose("r0", 1.0, 1.0, 0.0, 0.0, 10.0, 10.0)
    out = s.tick(10.0)
    assert kinds(out, "fleet_command") == [{"command": "recover", "robot_id": "r0"}]
    s.on_command({"command": "recover", "robot_id": "r0", "seq": 2, "stamp": 10.0})
    s.tick(10.1)
    assert not s.fleet.failed[0] and s.health_report(10.1)[0] == ("r0", 0, "ok")


def test_stuck_robot_fails_and_recovers_when_it_moves():
    s = make()
    s.start(0.0)
    assign(s, 0, "t0", "r0", (11.5, 1.0), (11.5, 5.0))
    s.pop()
    t, x = 0.0, 1.0
    while t < 10.0:  # progress: 1 m/s, the last at t = 10 (0.5 m short of the origin)
        t += 1.0
        x += 1.0
        s.on_pose("r0", x, 1.0, 1.0, 0.0, t, t)
        s.on_pose("r1", 10.0, 10.0, 0.0, 0.0, t, t)
        assert not kinds(s.tick(t), "fleet_command")
    resent = 0
    while t < 10.0 + P.stuck_s + 0.5:  # stands still, fresh poses (not stale): stuck
        t += 0.5
        s.on_pose("r0", x, 1.0, 0.0, 0.0, t, t)
        s.on_pose("r1", 10.0, 10.0, 0.0, 0.0, t, t)
        out = s.tick(t)
        resent += len(goals(out))
        if kinds(out, "fleet_command"):
            break
    assert kinds(out, "fleet_command") == [{"command": "fail", "robot_id": "r0"}]
    assert t == pytest.approx(10.0 + P.stuck_s + 0.5)  # last progress at 10 s; first sample > stuck_s later
    assert resent >= 3  # goal_resend_s 4: the robot at rest got its goal again meanwhile
    s.on_command({"command": "fail", "robot_id": "r0", "seq": 1, "stamp": t})
    s.on_pose("r0", x + 0.2, 1.0, 0.0, 0.0, t + 1, t + 1)
    assert not kinds(s.tick(t + 1), "fleet_command")  # moved less than progress_m
    s.on_pose("r0", x + 0.6, 1.0, 0.0, 0.0, t + 2, t + 2)
    s.on_pose("r1", 10.0, 10.0, 0.0, 0.0, t + 2, t + 2)
    assert kinds(s.tick(t + 2), "fleet_command") == [{"command": "recover", "robot_id": "r0"}]


@pytest.mark.parametrize("bad,reason", [
    (dict(x=math.nan), "not finite"),
    (dict(y=-5.0), "off the floor"),
    (dict(vx=math.inf), "not finite"),
    (dict(stamp=1.0), "went backwards"),
])
def test_bad_pose_is_dropped_with_an_error_and_degrades(bad, reason):
    s = make()
    s.start(0.0)
    s.on_pose("r0", 2.0, 1.0, 0.0, 0.0, 2.0, 2.0)
    before = s.fleet.dyn.state[0].copy()
    kw = dict(x=3.0, y=1.0, vx=0.0, vy=0.0, stamp=3.0)
    kw.update(bad)
    out = s.on_pose("r0", kw["x"], kw["y"], kw["vx"], kw["vy"], kw["stamp"], 3.0)
    (err,) = kinds(out, "error")
    assert reason in err["reason"] and err["reason"].startswith("[r0]") and err["input"]
    assert np.array_equal(s.fleet.dyn.state[0], before)  # nothing accepted changed
    assert s.health_report(3.0)[0][1] == 1 and s.degraded(3.0) == ["r0"]
    assert s.degraded(3.0 + P.degraded_s + 0.1) == []
    # a flood is reported at most every error_every_s, with the count
    for k in range(5):
        s.on_pose("r0", kw["x"], kw["y"], kw["vx"], kw["vy"], kw["stamp"], 3.1 + 0.1 * k)
    out = s.on_pose("r0", kw["x"], kw["y"], kw["vx"], kw["vy"], kw["stamp"], 4.2)
    (err,) = kinds(out, "error")
    assert "(5 more since the last report)" in err["reason"]


def test_bad_battery_keeps_the_last_valid_soc():
    s = make()
    s.start(0.0)
    s.on_battery("r1", 0.7, False, 1.0, 1.0)
    for p in (1.5, -0.1, math.nan):
        out = s.on_battery("r1", p, False, 2.0 + p if math.isfinite(p) else 3.0, 3.0)
        s._out.clear()
        s.health["r1"].errors.clear()
    out = s.on_battery("r1", 1.2, False, 4.0, 4.0)
    assert "outside [0, 1]" in kinds(out, "error")[0]["reason"]
    assert s.fleet.soc[1] == 0.7 and "r1" in s.degraded(4.0)


def test_all_garbage_poses_go_stale_and_fail():
    s = make()
    s.start(0.0)
    for k in range(1, 14):
        t = 0.5 * k
        s.on_pose("r0", math.nan, 1.0, 0.0, 0.0, t, t)
        s.on_pose("r1", 10.0, 10.0, 0.0, 0.0, t, t)
        out = s.tick(t)
        if kinds(out, "fleet_command"):
            break
    assert kinds(out, "fleet_command") == [{"command": "fail", "robot_id": "r0"}]
    assert t == 5.5  # never a valid pose: stale from the start after join_s (5 s here)


def test_a_robot_never_seen_fails_after_join_s_a_seen_one_after_stale_s():
    s = make(params=dataclasses.replace(P, stale_s=2.0, join_s=7.0))
    s.start(0.0)
    failed_at = {}
    for k in range(1, 40):
        t = 0.25 * k
        if t <= 1.0:
            s.on_pose("r1", 10.0, 10.0, 0.0, 0.0, t, t)  # r1 seen until 1.0, then silent; r0 never seen
        for cmd in kinds(s.tick(t), "fleet_command"):
            failed_at.setdefault(cmd["robot_id"], t)
    assert failed_at == {"r1": 3.25, "r0": 7.25}  # 1.0 + 2.0 (first tick past), 0 + 7.0


def test_late_joiner_is_added_at_its_first_valid_pose():
    s = make(configs=[RobotConfig("r9", v_max_mps=1.0, pickup_s=1.0)])
    s.start(0.0)
    report_all(s, 1.0)
    assert s.health_report(1.0)[-1] == ("r9", 1, "configured, not yet in the fleet")
    out = s.on_pose("r9", 6.0, 6.0, 0.0, 0.0, 2.0, 2.0)
    assert kinds(out, "fleet_command") == [{"command": "add", "robot_id": "r9", "x": 6.0, "y": 6.0}]
    assert not kinds(s.on_pose("r9", 6.0, 6.0, 0.0, 0.0, 2.5, 2.5), "fleet_command")  # once
    st = s.on_command({"command": "add", "robot_id": "r9", "x": 6.0, "y": 6.0, "soc": 1.0, "seq": 0, "stamp": 3.0})
    assert st["answer"]["found"] and [r["id"] for r in robot_rows(st)] == ["r0", "r1", "r9"]
    assert robot_rows(st)[2]["v_max"] == 1.0 and (robot_rows(st)[2]["x"], robot_rows(st)[2]["y"]) == (6.0, 6.0)
    assert s.fleet.pickup_s[2] == 1.0
    assign(s, 1, "t0", "r9", (7.0, 6.0), (7.0, 8.0))
    assert goals(s.pop()) == {"r9": (7.0, 6.0)}


def test_goal_heading_and_amcl_velocity_estimate():
    s = make()
    s.start(0.0)
    s.on_pose("r0", 1.0, 1.0, None, None, 1.0, 1.0, topic="amcl_pose")
    s.on_pose("r0", 2.0, 1.0, None, None, 2.0, 2.0, topic="amcl_pose")
    assert tuple(s.fleet.dyn.state[0, 2:]) == (1.0, 0.0)  # 1 m in 1 s
    assign(s, 0, "t0", "r0", (2.0, 5.0), (3.0, 5.0))
    (g,) = kinds(s.pop(), "goal")
    assert g["yaw"] == pytest.approx(math.pi / 2)


# --- the Nav2 stand-in (sim_node/nav2_iface.py) ------------------------------------------

def standin(robots=((1.0, 1.0, 0.5),), docks=((6.0, 1.0),), faults=None):
    from sim_node.nav2_iface import Nav2StandIn

    sc = scenario_from_dict(scenario_doc(list(robots), [], list(docks)))
    return Nav2StandIn(sc, ModelConfig(), faults=faults)


def test_standin_drives_to_a_goal_drains_and_charges_on_a_dock():
    cfg = ModelConfig()
    s = standin()
    s.on_goal("r0", 6.0, 1.0)
    s.run_for(20.0)
    x, y, vx, vy, stamp = s.odom(0)
    assert math.hypot(x - 6.0, y - 1.0) < 0.1 and math.hypot(vx, vy) < 0.1 and stamp == pytest.approx(20.0)
    driven = s.dyn.distance_m[0]
    assert driven == pytest.approx(5.0, abs=0.2)
    soc, charging, _ = s.battery(0)
    assert charging  # at rest on the dock
    # SOC: 0.5 - driven / capacity, plus the model's rate while standing on the dock
    rate = cfg.charge_rate_factor * cfg.v_max_mps / cfg.battery_capacity_m
    s.run_for(5.0)
    assert s.battery(0)[0] == pytest.approx(soc + 5.0 * rate, abs=rate * 0.06)
    s.run_for(100.0)
    assert s.battery(0)[0] == 1.0
    s.on_goal("r0", 1.0, 1.0)
    s.run_for(1.0)
    assert not s.battery(0)[1]  # driving away: discharging


def test_standin_faults():
    from sim_node.nav2_iface import parse_nav2_faults

    assert parse_nav2_faults("silent:r3@200, garbage:r4@150.5") == {"r3": ("silent", 200.0), "r4": ("garbage", 150.5)}
    for bad in ("silent:r3", "noise:r1@3", "silent:r1@-1", "silent@3"):
        with pytest.raises(ValueError, match="nav2_faults item"):
            parse_nav2_faults(bad)
    s = standin(robots=((1.0, 1.0), (3.0, 3.0)), faults={"r0": ("silent", 1.0), "r1": ("garbage", 1.0)})
    assert s.odom(0) is not None
    s.run_for(1.0)
    assert s.odom(0) is None
    bad = [s.odom(1) for _ in range(3)]
    assert sum(math.isnan(o[0]) for o in bad) == 1 and sum(o[0] == -50.0 for o in bad) == 1
    assert sum(o[4] < s.now for o in bad) == 1
    assert s.battery(1)[0] == 1.7


def test_adapter_and_standin_close_the_loop_in_one_process():
    """Nav2Session's goals drive the stand-in; its odom and battery feed the session back:
    one task is started, picked up and delivered at the right places."""
    from sim_node.nav2_iface import Nav2StandIn

    sc = scenario_from_dict(scenario_doc([(1.0, 1.0)], [], [(0.0, 6.0)]))
    robot = Nav2StandIn(sc, ModelConfig())
    s = Nav2Session(Nav2Fleet(sc, ModelConfig(), [], P), sc.robot_ids, params=P)
    s.start(0.0)
    assign(s, 0, "t0", "r0", (5.0, 2.0), (9.0, 9.0))
    seen, out = [], s.pop()
    for _ in range(1, 400):
        for kind, rec in out:
            if kind == "goal":
                robot.on_goal(rec["robot_id"], rec["x"], rec["y"])
            elif kind == "fleet_state":
                seen += [(e["event"], e["stamp"]) for e in rec["events"]]
            assert kind in ("goal", "fleet_state"), (kind, rec)
        if any(e == "delivered" for e, _ in seen):
            break
        robot.run_for(0.25)
        x, y, vx, vy, stamp = robot.odom(0)
        out = s.on_pose("r0", x, y, vx, vy, stamp, robot.now)
        soc, charging, stamp = robot.battery(0)
        out += s.on_battery("r0", soc, charging, stamp, robot.now)
        out += s.tick(robot.now)
    assert [e for e, _ in seen] == ["picked_up", "delivered"]
    assert math.hypot(*(robot.dyn.state[0, :2] - np.array([9.0, 9.0]))) < P.pos_tol_m
    d = math.hypot(4.0, 1.0) + math.hypot(4.0, 7.0)
    assert s.fleet.distance_m[0] == pytest.approx(d, rel=0.05)


def test_separation_only_between_poses_of_the_same_instant():
    s = make(robots=((1.0, 1.0), (5.0, 1.0)))
    s.start(0.0)
    s.on_pose("r0", 3.0, 1.0, 2.0, 0.0, 1.0, 1.0)
    s.on_pose("r1", 3.5, 1.0, 0.0, 0.0, 2.0, 2.0)  # 0.5 m apart, but sampled a second apart
    s.tick(2.0)
    assert s.fleet.dyn.collisions == 0 and not math.isfinite(s.fleet.dyn.min_separation_m)
    s.on_pose("r0", 4.0, 1.0, 0.0, 0.0, 2.0, 2.1)  # now both at stamp 2.0: 0.5 m < 2 x 0.5 m
    s.tick(2.1)
    assert s.fleet.dyn.collisions == 1 and s.fleet.dyn.min_separation_m == pytest.approx(0.5)
    s.on_pose("r1", 3.5, 1.0, 0.0, 0.0, 3.0, 3.0)  # r1 alone at a new instant: the pair is not re-judged
    s.tick(3.0)
    s.on_pose("r0", 4.0, 1.0, 0.0, 0.0, 3.0, 3.0)  # still touching: the same contact
    s.tick(3.0)
    assert s.fleet.dyn.collisions == 1
    for t, x in ((4.0, 6.0), (5.0, 4.0)):  # apart, then touching again: a second contact
        s.on_pose("r0", x, 1.0, 0.0, 0.0, t, t)
        s.on_pose("r1", 3.5, 1.0, 0.0, 0.0, t, t)
        s.tick(t)
    assert s.fleet.dyn.collisions == 2
    assert s.fleet.extra_summary()["collisions"] == 2


def test_standin_floor_is_walled():
    """The stand-in's walls are inside its dynamics (FleetDynamics floor_m = the scenario's
    floor, issue 13; the contact cases are in test_dynamics.py): a goal past the top wall is
    clipped onto it and a robot heading there at full speed stops on the wall, never past
    it; a robot far from every wall moves exactly as it would without walls; the excursion
    (0 up to rounding) is in the diagnostics."""
    from sim_node.dynamics import FleetDynamics

    s = standin(robots=((6.0, 6.0), (2.0, 2.0)), docks=())
    assert list(s.dyn.floor_m) == [12.0, 12.0]
    free = FleetDynamics(s.dyn.state[:, :2].copy(), params=s.params, v_max_mps=s.v_max, a_max_mps2=s.a_max,
                         radius_m=s.radius)
    s.dyn.state[0] = free.state[0] = (6.0, 8.5, 0.0, 2.0)   # 3.5 m from the wall, stopping distance 2 m
    s.on_goal("r0", 6.0, 40.0)
    s.on_goal("r1", 3.0, 2.0)
    assert list(s.dyn.goals[0]) == [6.0, 12.0]
    free.set_goals([1], [[3.0, 2.0]])
    for _ in range(300):
        s.step()
        free.step()
        assert s.dyn.state[0, 1] <= 12.0
        assert list(s.dyn.state[1]) == list(free.state[1])   # robot 1 is never near a wall
    assert s.dyn.state[0, 1] == pytest.approx(12.0, abs=0.1) and not s.dyn.en_route[0]
    assert 0.0 <= s.max_off_floor_m <= 1e-12
    assert s.diagnostics()["max_off_floor_m"] == s.max_off_floor_m
    assert (s.diagnostics()["stalls"], s.diagnostics()["deadlocks_broken"]) == (s.dyn.stalls, 0)


def test_standin_goal_gaps_time_arrival_to_next_goal():
    """goal_gap_stats: sim time from a robot's arrival (centre first within GAP_TOL_M of its
    goal) to its next new goal; a repeated goal and a goal replacing one not yet reached are
    counted apart; the first goal has no gap."""
    from sim_node.nav2_iface import GAP_TOL_M

    s = standin()
    s.on_goal("r0", 4.0, 1.0)
    s.run_for(1.0)
    s.on_goal("r0", 4.0, 1.0)            # the same goal again: a resend
    s.on_goal("r0", 6.0, 1.0)            # not there yet: before arrival
    t_arrival = None
    for _ in range(2000):
        s.step()
        if math.hypot(*(s.dyn.state[0, :2] - (6.0, 1.0))) <= GAP_TOL_M:
            t_arrival = s.now
            break
    assert t_arrival is not None
    s.run_for(3.0)
    s.on_goal("r0", 2.0, 1.0)
    g = s.diagnostics()
    assert (g["goal_gaps"], g["goal_resends"], g["goals_before_arrival"]) == (1, 1, 1)
    assert g["goal_gap_p50_s"] == pytest.approx(s.now - t_arrival)
    assert g["goal_gap_p50_s"] == pytest.approx(3.0, abs=0.06)
    assert math.isnan(standin().diagnostics()["goal_gap_p50_s"])


def test_standin_stuck_robot_stands_and_is_driven_clear_when_freed():
    from sim_node.nav2_iface import UNWEDGE_M, parse_nav2_faults

    assert parse_nav2_faults("stuck:r0@2-6") == {"r0": ("stuck", 2.0, 6.0)}
    for bad in ("stuck:r0@6-2", "stuck:r0@2-x"):
        with pytest.raises(ValueError, match="nav2_faults item"):
            parse_nav2_faults(bad)
    s = standin(robots=((1.0, 1.0),), docks=(), faults=parse_nav2_faults("stuck:r0@2-6"))
    s.on_goal("r0", 10.0, 1.0)
    s.run_for(2.0)
    x2 = s.odom(0)[0]
    assert x2 > 1.5  # driving before the fault
    s.run_for(4.0)  # wedged: it brakes and stands; its odom goes on
    x6, _, vx, vy, stamp = s.odom(0)
    assert math.hypot(vx, vy) < 1e-6 and stamp == pytest.approx(6.0) and x6 - x2 < 3.0
    s.run_for(20.0)
    x, y = s.odom(0)[:2]
    # freed: driven UNWEDGE_M towards the floor's centre (6, 6), clear of where it stood
    c = (6.0 - x6, 6.0 - 1.0)
    n = math.hypot(*c)
    assert math.hypot(x - (x6 + UNWEDGE_M * c[0] / n), y - (1.0 + UNWEDGE_M * c[1] / n)) < 0.1
    s.on_goal("r0", 10.0, 1.0)  # then it obeys goals again
    s.run_for(20.0)
    assert math.hypot(s.odom(0)[0] - 10.0, s.odom(0)[1] - 1.0) < 0.1


# --- waiting its turn is not stuck (Nav2Session.goal_holders) -------------------------------
# The default scenario's flake (test_ros_nav2, failed_robots 3 in 1 of 4 runs): robots sent to
# a pick-up point, a dock or a waiting spot that another robot's body covered (one charging,
# queued or resting there) stood beside it, short of the goal, for more than stuck_s and were
# failed as stuck. A robot whose goal another robot holds waits its turn; a robot that makes
# no progress for any other reason is still failed after stuck_s.

def stand(s, t, poses):
    """Report every robot of ``poses`` {id: (x, y)} at rest at time t, then tick."""
    for rid, (x, y) in poses.items():
        s.on_pose(rid, x, y, 0.0, 0.0, t, t)
    return s.tick(t)


def watch(s, t0, t1, poses, dt=0.5):
    """Robots standing at ``poses`` from t0 to t1: (first time a fail was requested or None,
    every output)."""
    t, out, first = t0, [], None
    while t < t1 - 1e-9:
        t += dt
        o = stand(s, t, poses)
        out += o
        if first is None and kinds(o, "fleet_command"):
            first = t
    return first, out


def test_robot_beside_a_robot_on_its_goal_waits_its_turn_and_the_watch_restarts_when_it_leaves():
    """r1 idles on r0's pick-up point (its body covers it: 0.6 m < r0 + r1 = 1.0 m); r0
    stands beside r1 (1.1 m apart), 0.5 m short of its goal, for 5 x stuck_s: not failed
    (one log line names the holder). r1 leaves at t=100; r0 still stands: it is failed at
    the first sample more than stuck_s after the first without r1 there."""
    s = make(robots=((1.0, 1.0), (6.0, 0.0)), docks=((11.0, 0.0),))
    s.start(0.0)
    assign(s, 0, "t0", "r0", (6.0, 0.6), (6.0, 8.0))
    r0 = (6.0 - math.sqrt(1.1 ** 2 - 0.6 ** 2), 0.6)  # 1.1 m from r1, 0.92 m short of the goal
    first, out = watch(s, 0.0, 100.0, {"r0": r0, "r1": (6.0, 0.0)})
    assert first is None and not s.fleet.failed.any()
    logs = [text for kind, text in out if kind == "log"]
    assert logs == ["[r0] waits 0.92 m from its goal, held by r1 (idle)"]
    assert s.goal_holders().tolist() == [1, -1]
    first, out = watch(s, 100.0, 100.0 + 2 * P.stuck_s, {"r0": r0, "r1": (10.0, 10.0)})
    assert s.goal_holders().tolist() == [-1, -1]
    assert first == pytest.approx(100.5 + P.stuck_s + 0.5)  # the watch restarted at 100.5; first sample past
    assert kinds(out, "fleet_command")[0] == {"command": "fail", "robot_id": "r0"}


def test_robot_waiting_its_turn_finishes_its_leg_once_the_spot_is_free():
    s = make(robots=((1.0, 1.0), (6.0, 0.0)), docks=((11.0, 0.0),))
    s.start(0.0)
    assign(s, 0, "t0", "r0", (6.0, 0.6), (6.0, 8.0))
    first, _ = watch(s, 0.0, 3 * P.stuck_s, {"r0": (5.1, 0.6), "r1": (6.0, 0.0)})
    assert first is None
    stand(s, 61.0, {"r1": (9.0, 3.0)})  # r1 drives off ...
    (st,) = kinds(stand(s, 62.0, {"r0": (6.0, 0.6)}), "fleet_state")  # ... and r0 takes the spot
    assert ("picked_up", "t0") in events(st)


def test_robot_beside_a_robot_that_does_not_cover_its_goal_is_still_stuck():
    """r1 stands next to r0 (1.1 m), but 1.0 m = r0 + r1 from r0's goal: the goal is free,
    r0 could reach it; it makes no progress, so it is failed after stuck_s."""
    s = make(robots=((1.0, 1.0), (6.0, 0.0)), docks=((11.0, 0.0),))
    s.start(0.0)
    assign(s, 0, "t0", "r0", (6.0, 1.0), (6.0, 8.0))
    first, out = watch(s, 0.0, 2 * P.stuck_s, {"r0": (5.0, 0.55), "r1": (6.0, 0.0)})
    assert s.goal_holders().tolist() == [-1, -1]
    assert first == pytest.approx(0.5 + P.stuck_s + 0.5)  # watched from the first sample; first sample past
    assert kinds(out, "fleet_command")[0] == {"command": "fail", "robot_id": "r0"}


def test_a_robot_passing_over_the_goal_does_not_hold_it():
    """r1 covers r0's goal but reports 1 m/s (driving through, above speed_tol_mps): it holds
    nothing, and r0, standing without progress, is failed after stuck_s."""
    s = make(robots=((1.0, 1.0), (6.0, 0.0)), docks=((11.0, 0.0),))
    s.start(0.0)
    assign(s, 0, "t0", "r0", (6.0, 0.6), (6.0, 8.0))
    t, first = 0.0, None
    while first is None and t < 2 * P.stuck_s:
        t += 0.5
        s.on_pose("r0", 5.1, 0.6, 0.0, 0.0, t, t)
        s.on_pose("r1", 6.0, 0.0, 1.0, 0.0, t, t)
        if kinds(s.tick(t), "fleet_command"):
            first = t
    assert s.goal_holders().tolist() == [-1, -1]
    assert first == pytest.approx(0.5 + P.stuck_s + 0.5)


def test_two_robots_each_on_the_others_goal_are_a_deadlock_and_both_reported():
    s = make(robots=((1.0, 1.0), (10.0, 1.0)), docks=((11.0, 11.0),))
    s.start(0.0)
    assign(s, 0, "t0", "r0", (6.4, 6.0), (1.0, 11.0))
    assign(s, 1, "t1", "r1", (6.8, 6.0), (11.0, 1.0))
    first, out = watch(s, 0.0, 2 * P.stuck_s, {"r0": (6.05, 6.0), "r1": (7.15, 6.0)})
    assert s.goal_holders().tolist() == [-1, -1]
    assert first == pytest.approx(0.5 + P.stuck_s + 0.5)  # watched from the first sample; first sample past
    assert sorted(c["robot_id"] for c in kinds(out, "fleet_command")) == ["r0", "r1"]


def queue_for_one_dock():
    """r0 and r1 below the charge threshold, one dock at (0, 6): start() sends r0 to the dock
    and queues r1 at the waiting spot 2.5 m from it, (0, 3.5)."""
    s = make(robots=((1.0, 6.0, 0.2), (1.0, 1.0, 0.2), (10.0, 10.0)))
    s.start(0.0)
    assert goals(s.pop()) == {"r0": (0.0, 6.0), "r1": (0.0, 3.5)}
    for rid in ("r0", "r1"):
        s.on_battery(rid, 0.2, rid == "r0", 0.0, 0.0)
    stand(s, 1.0, {"r0": (0.0, 6.0), "r1": (0.0, 3.5), "r2": (10.0, 10.0)})
    assert s.fleet.state_names()[:2] == ["charging", "waiting_dock"]
    return s


def test_robot_queued_at_its_waiting_spot_for_a_busy_dock_is_not_stuck():
    """r1 waits at its spot while r0 charges for 5 x stuck_s (the battery reads 0.2): it
    has reached its goal (the spot), nothing is stuck; when r0 is full, r1 docks."""
    s = queue_for_one_dock()
    first, _ = watch(s, 1.0, 1.0 + 5 * P.stuck_s, {"r0": (0.0, 6.0), "r1": (0.0, 3.5), "r2": (10.0, 10.0)})
    assert first is None and s.fleet.state_names()[:2] == ["charging", "waiting_dock"]
    s.on_battery("r0", 1.0, True, 102.0, 102.0)
    out = stand(s, 102.0, {"r0": (0.0, 6.0)})
    assert goals(out) == {"r0": (3.0, 4.5), "r1": (0.0, 6.0)}  # r0 is full: to its rest spot; r1 docks
    assert s.fleet.state_names()[1] == "to_dock"


def test_robot_queued_for_a_dock_whose_waiting_spot_is_taken_waits_its_turn():
    """As above, but r2 idles on r1's waiting spot: r1 stands beside r2, 1.1 m short of the
    spot, for 5 x stuck_s while r0 charges: not failed (queued near its spot, and the spot
    held by r2)."""
    s = queue_for_one_dock()
    poses = {"r0": (0.0, 6.0), "r1": (0.0, 2.4), "r2": (0.0, 3.5)}
    first, out = watch(s, 1.0, 1.0 + 5 * P.stuck_s, poses)
    assert first is None and not s.fleet.failed.any()
    assert s.goal_holders()[1] == 2 and s.queued_at_spot()[1]
    logs = [text for kind, text in out if kind == "log"]
    assert logs == ["[r1] queued for a busy dock, 1.10 m from its waiting spot"]


def closed_loop(s, robot, steps, *, dt=0.25, on_step=None):
    """Run Nav2Session and the stand-in together for ``steps`` x ``dt``: goals to the robots,
    odom back; ``on_step(k, t)`` may act between steps. Returns (events (name, task, robot, stamp),
    fleet_command requests, errors)."""
    seen, cmds, errors = [], [], []
    out = s.pop()
    for k in range(steps):
        for kind, rec in out:
            if kind == "goal":
                robot.on_goal(rec["robot_id"], rec["x"], rec["y"])
            elif kind == "fleet_state":
                seen += [(e["event"], e["task_id"], e["robot_id"], e["stamp"]) for e in rec["events"]]
            elif kind == "fleet_command":
                cmds.append(rec)
            elif kind == "error":
                errors.append(rec["reason"])
        if on_step is not None:
            on_step(k, robot.now)
        robot.run_for(dt)
        out = []
        for j, rid in enumerate(robot.robot_ids):
            x, y, vx, vy, stamp = robot.odom(j)
            out += s.on_pose(rid, x, y, vx, vy, stamp, robot.now)
        out += s.tick(robot.now)
    return seen, cmds, errors


def test_standin_robot_short_of_a_pickup_point_held_at_the_wall_waits_and_then_delivers():
    """The flake's geometry, in one process on the stand-in's dynamics: r1 idles on a dock at
    the wall (8, 0); r0's pick-up point (8, 0.6) is 0.6 m from r1's centre. r0 drives there and
    stands 1.1 m from r1 (the discs plus the stand-in's 0.1 m margin), 0.49 m short of its
    goal: beyond pos_tol_m (0.25), within the stand-in's subgoal_tol_m (0.5: its stall
    detector is silent there, as for a goal reached), and r1, parked against the wall, cannot
    yield far enough. Before the fix the adapter failed r0 after stuck_s; now r0 waits
    10 x stuck_s, and when r1 is sent elsewhere r0 picks up and delivers."""
    from sim_node.nav2_iface import Nav2StandIn

    sc = scenario_from_dict(scenario_doc([(3.0, 8.0), (8.0, 0.0)], [], [(8.0, 0.0)], floor=(16.0, 16.0)))
    robot = Nav2StandIn(sc, ModelConfig())
    s = Nav2Session(Nav2Fleet(sc, ModelConfig(), [], P), sc.robot_ids, params=P)
    s.start(0.0)
    assign(s, 0, "t0", "r0", (8.0, 0.6), (3.0, 12.0))
    short, t_free = [], 10 * P.stuck_s

    def step(k, t):
        if k == int(t_free / 0.25):
            assign(s, 1, "t1", "r1", (14.0, 2.0), (14.0, 8.0))
        elif 2 * P.stuck_s < t < t_free:
            assert s.fleet.state_names()[0] == "to_origin"
            short.append(math.hypot(*(robot.dyn.state[0, :2] - (8.0, 0.6))))

    seen, cmds, errors = closed_loop(s, robot, int(t_free / 0.25) + 200, on_step=step)
    assert not cmds and not errors
    assert P.pos_tol_m < min(short) and max(short) <= robot.dyn.params.subgoal_tol_m
    done = {(e[0], e[1]): e[3] for e in seen if e[0] in ("picked_up", "delivered")}
    assert set(done) == {("picked_up", "t0"), ("delivered", "t0"), ("picked_up", "t1"), ("delivered", "t1")}
    assert t_free < done["picked_up", "t0"] < done["delivered", "t0"]


def test_standin_deadlock_latch_short_of_pos_tol_still_finishes():
    """Two pick-up points 0.4 m apart, approached head-on at the same time: the robots stand
    0.35 m short of each (beyond pos_tol_m, within subgoal_tol_m) and the stand-in's deadlock
    breaker latches one where it stands (its goal becomes its position: reached for the
    stand-in, not for the adapter). The adapter resends that robot's goal (at rest short of
    it, goal_resend_s at the default 10 s, longer than the stand-in's 4 s stall time), so
    it drives on once the other has moved; nothing is failed, both tasks are delivered, and
    the one latched waited its turn while the other stood on its goal."""
    from sim_node.nav2_iface import Nav2StandIn

    p = dataclasses.replace(P, goal_resend_s=10.0)
    sc = scenario_from_dict(scenario_doc([(2.4, 6.0), (10.8, 6.0)], [], [(6.0, 0.0)]))
    robot = Nav2StandIn(sc, ModelConfig())
    s = Nav2Session(Nav2Fleet(sc, ModelConfig(), [], p), sc.robot_ids, params=p)
    s.start(0.0)
    assign(s, 0, "t0", "r0", (6.4, 6.0), (2.0, 11.0))
    assign(s, 1, "t1", "r1", (6.8, 6.0), (6.8, 6.0))  # r1 delivers where it picks up and idles there
    logs = []
    s_pop = s.pop

    def pop():
        out = s_pop()
        logs.extend(text for kind, text in out if kind == "log")
        return out

    s.pop = pop
    seen, cmds, errors = closed_loop(s, robot, 200)
    assert robot.dyn.deadlocks_broken >= 1
    assert not cmds and not errors
    assert {e[1] for e in seen if e[0] == "delivered"} == {"t0", "t1"}
    assert any(text.startswith("[r0] waits") and "held by r1" in text for text in logs), logs


def test_robot_queued_for_a_dock_pushed_off_its_spot_by_a_robot_it_blocks_waits_for_the_dock():
    """r1 is queued (r0 charges) but stands 0.8 m off its waiting spot (0, 3.5), pushed there
    by r2, which stands on the spot on its way to a pick-up point (0, 2.9) that r1's body
    covers: each covers the other's goal, but r1 waits for the dock, not for r2 (within
    2 r + progress_m = 1.5 m of its spot), so neither is failed in 5 x stuck_s; when r0 is
    full, r1 docks and r2's goal is free."""
    s = queue_for_one_dock()
    assign(s, 0, "t0", "r2", (0.0, 2.9), (10.0, 10.0))
    poses = {"r0": (0.0, 6.0), "r1": (0.0, 2.7), "r2": (0.0, 3.8)}
    first, out = watch(s, 1.0, 1.0 + 5 * P.stuck_s, poses)
    assert first is None and not s.fleet.failed.any()
    assert s.queued_at_spot().tolist() == [False, True, False] and s.goal_holders().tolist() == [-1, -1, 1]
    assert [text for kind, text in out if kind == "log"] == [
        "[r1] queued for a busy dock, 0.80 m from its waiting spot",
        "[r2] waits 0.90 m from its goal, held by r1 (waiting_dock)"]
    s.on_battery("r0", 1.0, True, 102.0, 102.0)
    stand(s, 102.0, poses)
    assert s.fleet.state_names()[1] == "to_dock"


def test_robot_queued_for_a_dock_far_from_its_waiting_spot_is_still_stuck():
    """Queued, but wedged 3 m short of its waiting spot (on its way there): failed after
    stuck_s like any robot on a leg."""
    s = queue_for_one_dock()
    first, _ = watch(s, 1.0, 1.0 + 2 * P.stuck_s, {"r0": (0.0, 6.0), "r1": (0.0, 0.5), "r2": (10.0, 10.0)})
    assert s.queued_at_spot().tolist() == [False, False, False]
    assert first == pytest.approx(1.5 + P.stuck_s + 0.5)
