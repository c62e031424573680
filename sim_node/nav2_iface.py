"""A Nav2 stand-in: the simulated robots behave as Nav2 robots on the wire.

``fleet_sim`` with ``interface: nav2`` runs :class:`Nav2StandIn` instead of the
dispatch protocol: no task logic at all, only what a Nav2 robot offers under its
namespace ``<ns>`` (``/<robot_id>``):

- subscribes ``<ns>/goal_pose`` (geometry_msgs/PoseStamped, frame ``map``): the
  robot drives there (the same LQR + APF dynamics as the direct interface,
  ``FleetDynamics``), as bt_navigator would after turning it into a NavigateToPose;
- publishes ``<ns>/odom`` (nav_msgs/Odometry, pose in ``map``) every
  ``nav2_odom_period_s`` and ``<ns>/battery_state`` (sensor_msgs/BatteryState)
  every ``nav2_battery_period_s`` [s sim];
- walls: the floor [0, W] x [0, H] is walled, as a warehouse is (and as Nav2's costmap
  keeps a robot on its map): the dynamics run with ``floor_m=(W, H)``, so the
  braking-distance safety filter keeps every centre on the floor with the walls as fixed
  obstacles, next to the neighbours it already respects (sim_node/dynamics.py, "Walls");
  nothing is put back after a step. The largest excursion past a wall is reported with the
  ground truth (``max_off_floor_m``, 0 up to rounding; the direct interface has no walls,
  and its robots leave the floor by a few cm at most on the default scenario);
- battery: SOC falls by the distance driven / capacity; a robot at rest within
  ``dock_tol_m`` of a dock charges at the model's rate up to 1.0 (status CHARGING),
  as a robot on a charging contact does;
- /clock with every tick (Gazebo's role), /diagnostics every second of wall time:
  the ground truth the adapter cannot see (collisions, minimum separation).

Test knobs (``nav2_faults``, e.g. ``silent:r3@200,garbage:r4@150,stuck:r1@50-600``, sim
seconds; ``@t0`` from t0 on, ``@t0-t1`` from t0 until t1): ``silent`` stops a robot's odom
(the robot still drives); ``garbage`` makes it publish bad data, cycling through a NaN
pose, an off-floor pose, a stamp 100 s in the past and a battery percentage of 1.7;
``stuck`` wedges it (it brakes and stands, its odom goes on; goals it gets meanwhile are
kept), and at t1 it is freed and driven ``UNWEDGE_M`` towards the floor's centre, as an
operator would drive it clear (a robot the adapter failed was sent a goal where it stood,
so it would not move of itself), then it obeys goals again.
"""
from __future__ import annotations

import math
import time

import numpy as np

from mrta_ros.core.fleet import robot_limits
from mrta_ros.core.kinematics import charge_rate_per_s

from .dynamics import DynamicsParams, FleetDynamics

__all__ = ["Nav2StandIn", "parse_nav2_faults", "Nav2Wire"]

FAULT_KINDS = ("silent", "garbage", "stuck")
UNWEDGE_M = 1.5  # [m] how far a freed ``stuck`` robot is driven clear
GAP_TOL_M = 0.25  # [m] "arrived" for the goal-gap figures: the fleet_adapter's default pos_tol_m


def parse_nav2_faults(text: str) -> dict:
    """``"silent:r3@200,stuck:r1@50-600"`` -> {robot_id: (kind, t0_s)} or, with an end,
    {robot_id: (kind, t0_s, t1_s)}: active on [t0, t1)."""
    out = {}
    for item in filter(None, (p.strip() for p in (text or "").split(","))):
        try:
            kind, rest = item.split(":", 1)
            rid, t = rest.split("@", 1)
            times = tuple(float(v) for v in t.split("-", 1))
        except ValueError:
            raise ValueError(f"nav2_faults item {item!r} is not kind:robot@seconds[-seconds]") from None
        if (kind not in FAULT_KINDS or not all(math.isfinite(v) for v in times) or times[0] < 0
                or len(times) == 2 and times[1] <= times[0]):
            raise ValueError(f"nav2_faults item {item!r}: kind must be one of {FAULT_KINDS}, "
                             "times >= 0, an end after its start")
        out[rid] = (kind, *times)
    return out


class Nav2StandIn:
    """Simulated robots answering goals (see the module docstring). Pure: no rclpy."""

    def __init__(self, scenario, cfg, *, params: DynamicsParams | None = None, dock_tol_m: float = 0.3,
                 faults: dict | None = None):
        self.cfg = cfg
        self.robot_ids = list(scenario.robot_ids)
        self.params = params or DynamicsParams()
        self.v_max, self.a_max, self.radius = robot_limits(scenario, cfg)
        self.floor = np.asarray(scenario.floor, dtype=float)
        self.dyn = FleetDynamics(scenario.robot_xy.astype(float), params=self.params, v_max_mps=self.v_max,
                                 a_max_mps2=self.a_max, radius_m=self.radius, floor_m=self.floor)
        self.dock_xy = scenario.dock_xy.astype(float).reshape(-1, 2)
        self.soc = scenario.robot_soc.astype(float).copy()
        self.rate = charge_rate_per_s(cfg, self.v_max)
        self.charging = np.zeros(len(self.robot_ids), dtype=bool)
        self.dock_tol_m = float(dock_tol_m)
        self.faults = dict(faults or {})
        self._last_dist = np.zeros(len(self.robot_ids))
        self._garbage_k = 0
        self._stuck = [j for j, rid in enumerate(self.robot_ids) if self.faults.get(rid, ("",))[0] == "stuck"]
        # goal gaps (diagnostics): sim time from a robot's arrival (its centre first within
        # GAP_TOL_M of its goal) to the next new goal_pose for it [s]
        self._arrived_s = np.full(len(self.robot_ids), np.nan)
        self._has_goal = np.zeros(len(self.robot_ids), dtype=bool)
        self.goal_gaps_s: list = []
        self.goals_before_arrival = 0   # a new goal before the robot came within GAP_TOL_M
        self.goal_resends = 0           # the goal it already had

    @property
    def max_off_floor_m(self) -> float:
        """The largest distance a robot centre has been past a wall [m] (FleetDynamics)."""
        return self.dyn.max_off_floor_m

    @property
    def now(self) -> float:
        return self.dyn.time_s

    def on_goal(self, robot_id: str, x: float, y: float) -> None:
        j = self.robot_ids.index(robot_id)
        xy = np.clip(np.array([x, y], dtype=float), 0.0, self.floor)
        d = self.dyn
        if self._has_goal[j] and np.array_equal(xy, d.goals[j]):
            self.goal_resends += 1
            d.set_goal(j, xy)
            return
        if np.isfinite(self._arrived_s[j]):
            self.goal_gaps_s.append(self.now - float(self._arrived_s[j]))
        elif self._has_goal[j]:
            self.goals_before_arrival += 1
        self._arrived_s[j] = np.nan
        self._has_goal[j] = True
        d.set_goal(j, xy)

    def run_for(self, sim_s: float) -> None:
        """Advance by ``sim_s`` [s] (whole steps)."""
        target = self.now + float(sim_s)
        while self.now + self.dyn.params.dt_s <= target + 1e-9:
            self.step()

    def step(self) -> None:
        d = self.dyn
        self._wedge()
        d.step()
        open_ = self._has_goal & np.isnan(self._arrived_s)
        if open_.any():
            e = d.state[:, :2] - d.goals
            arrived = open_ & (e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] <= GAP_TOL_M * GAP_TOL_M)
            self._arrived_s[arrived] = self.now
        moved = d.distance_m - self._last_dist
        self._last_dist = d.distance_m.copy()
        self.soc = np.maximum(0.0, self.soc - moved / self.cfg.battery_capacity_m)
        if len(self.dock_xy):
            p = d.state[:, :2]
            near = (np.linalg.norm(p[:, None, :] - self.dock_xy[None, :, :], axis=2) <= self.dock_tol_m).any(1)
            slow = np.hypot(d.state[:, 2], d.state[:, 3]) < 0.1
            self.charging = near & slow
            self.soc[self.charging] = np.minimum(1.0, self.soc[self.charging]
                                                 + self.rate[self.charging] * d.params.dt_s)

    def _wedge(self) -> None:
        """``stuck`` faults: frozen while active; freed, a robot is driven UNWEDGE_M towards
        the floor's centre (p + UNWEDGE_M (c - p) / |c - p|, on the floor)."""
        d = self.dyn
        for j in self._stuck:
            stuck = self._fault(j) == "stuck"
            if stuck != bool(d.frozen[j]):
                d.set_frozen(j, stuck)
                if not stuck:
                    p = d.state[j, :2]
                    away = self.floor / 2.0 - p
                    norm = float(np.hypot(*away))
                    step = away / norm if norm > 1e-9 else np.array([1.0, 0.0])
                    d.set_goal(j, np.clip(p + UNWEDGE_M * step, 0.0, self.floor))

    def _fault(self, j: int):
        f = self.faults.get(self.robot_ids[j])
        active = f is not None and self.now >= f[1] and (len(f) < 3 or self.now < f[2])
        return f[0] if active else None

    def odom(self, j: int):
        """(x, y, vx, vy, stamp_s) to publish for robot j, or None (silent)."""
        x, y, vx, vy = (float(v) for v in self.dyn.state[j])
        t = self.now
        kind = self._fault(j)
        if kind == "silent":
            return None
        if kind == "garbage":
            self._garbage_k += 1
            k = self._garbage_k % 3
            if k == 0:
                return (math.nan, y, vx, vy, t)
            if k == 1:
                return (-50.0, y, vx, vy, t)
            return (x, y, vx, vy, max(0.0, t - 100.0))
        return (x, y, vx, vy, t)

    def battery(self, j: int):
        """(percentage, charging, stamp_s) to publish for robot j, or None."""
        kind = self._fault(j)
        if kind == "garbage":
            return (1.7, False, self.now)
        return (float(min(1.0, max(0.0, self.soc[j]))), bool(self.charging[j]), self.now)

    def diagnostics(self) -> dict:
        d = self.dyn
        return {"collisions": int(d.collisions),
                "min_separation_m": float(d.min_separation_m) if np.isfinite(d.min_separation_m) else -1.0,
                "sim_time_s": float(self.now), "robots": len(self.robot_ids),
                "max_off_floor_m": float(self.max_off_floor_m), "stalls": int(d.stalls),
                "deadlocks_broken": int(d.deadlocks_broken), **self.goal_gap_stats()}

    def goal_gap_stats(self) -> dict:
        """How long robots took from arriving to their next goal [s sim]: count, p50, p90,
        mean of goal_gaps_s (arrival: the centre first within GAP_TOL_M of the goal); goals
        that came before that or repeated the goal held are counted apart. With zero dwell
        (the model's default) the gap is the round trip odom -> fleet_adapter (-> task
        buffer, planner, executor for a new task) -> goal_pose, in sim time: rtf x its wall
        time, plus the time to settle below the adapter's speed tolerance, plus any idle
        time without a task."""
        g = np.asarray(self.goal_gaps_s, dtype=float)
        q = np.percentile(g, [50, 90]) if g.size else (math.nan, math.nan)
        return {"goal_gaps": int(g.size), "goal_gap_p50_s": float(q[0]), "goal_gap_p90_s": float(q[1]),
                "goal_gap_mean_s": float(g.mean()) if g.size else math.nan,
                "goals_before_arrival": int(self.goals_before_arrival), "goal_resends": int(self.goal_resends)}


class Nav2Wire:
    """The rclpy side: fleet_sim's node with ``interface: nav2`` (built by FleetSimNode with its
    declared parameters, ``runtime.params.NODE_PARAMETERS["fleet_sim"]``)."""

    def __init__(self, node, params: dict):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        from geometry_msgs.msg import PoseStamped

        from mrta_msgs_py import topics
        from mrta_msgs_py.convert import battery_state, clock, odometry, time_to_s
        from mrta_ros.core.config import load_model_config
        from mrta_ros.core.scenario import load_scenario
        from mrta_ros.runtime.common import ErrorReporter, create_publisher, steady_timer

        self._conv = (battery_state, clock, odometry, time_to_s)
        self._diag_types = (DiagnosticArray, DiagnosticStatus, KeyValue)
        self.node = node
        path = params["scenario"]
        if not path:
            raise ValueError("fleet_sim: parameter 'scenario' (robots and docks) is required")
        cfg = load_model_config(params["model_config"] or None)
        self.rtf = float(params["rtf"])
        if not self.rtf > 0:
            raise ValueError("fleet_sim interface nav2: rtf must be > 0 (robots run in real time)")
        self.odom_period_s = float(params["nav2_odom_period_s"])
        self.battery_period_s = float(params["nav2_battery_period_s"])
        self.frame_id = params["frame_id"]
        faults = parse_nav2_faults(params["nav2_faults"])
        sc = load_scenario(path)
        self.sim = Nav2StandIn(sc, cfg, dock_tol_m=float(params["dock_tol_m"]), faults=faults)
        self.errors = ErrorReporter(node, "fleet_sim")
        spec, nav = topics.TOPICS, topics.NAV2_TOPICS
        msg = topics.msg_class
        self.clock_pub = create_publisher(node, msg(spec[topics.CLOCK].msg_type), topics.CLOCK, spec[topics.CLOCK].qos)
        self.diag_pub = create_publisher(node, DiagnosticArray, topics.DIAGNOSTICS, spec[topics.DIAGNOSTICS].qos)
        self.odom_pubs, self.battery_pubs, self.subs = [], [], []
        for rid in self.sim.robot_ids:
            ns = topics.robot_namespace(rid)
            self.odom_pubs.append(create_publisher(node, msg(nav[topics.NAV2_ODOM].msg_type),
                                                   topics.nav2_odom_topic(ns), nav[topics.NAV2_ODOM].qos))
            self.battery_pubs.append(create_publisher(node, msg(nav[topics.NAV2_BATTERY].msg_type),
                                                      topics.battery_state_topic(ns), nav[topics.NAV2_BATTERY].qos))
            self.subs.append(node.create_subscription(
                PoseStamped, topics.goal_pose_topic(ns), lambda m, rid=rid: self.on_goal(rid, m),
                nav[topics.NAV2_GOAL].qos))
        self._last_odom = self._last_batt = -math.inf
        self._last_diag_wall = 0.0
        self._last_tick = time.perf_counter()
        self._tick_wall_s: list = []   # wall time between ticks [s] (the closing line's figures)
        self.timer = steady_timer(node, 0.01, self.on_tick)
        node.get_logger().info(f"fleet_sim: {len(self.sim.robot_ids)} Nav2 stand-in robots, rtf {self.rtf}"
                               + (f", faults {faults}" if faults else ""))

    def on_goal(self, rid: str, msg) -> None:
        p = msg.pose.position
        if msg.header.frame_id != self.frame_id or not (math.isfinite(p.x) and math.isfinite(p.y)):
            self.errors(f"[{rid}] goal_pose refused: frame {msg.header.frame_id!r} (want {self.frame_id!r}), "
                        f"position ({p.x}, {p.y})", "", self.sim.now)
            return
        self.sim.on_goal(rid, p.x, p.y)

    def on_tick(self) -> None:
        battery_state, clock, odometry, _ = self._conv
        now_wall = time.perf_counter()
        elapsed, self._last_tick = now_wall - self._last_tick, now_wall
        self._tick_wall_s.append(elapsed)
        s = self.sim
        s.run_for(self.rtf * min(elapsed, 0.5))
        t = s.now
        self.clock_pub.publish(clock(t))
        if t - self._last_odom >= self.odom_period_s:
            self._last_odom = t
            for j, rid in enumerate(s.robot_ids):
                o = s.odom(j)
                if o is None:
                    continue
                x, y, vx, vy, stamp = o
                msg = odometry(rid, 0.0, 0.0, 0.0, 0.0, stamp, self.frame_id)
                msg.pose.pose.position.x, msg.pose.pose.position.y = x, y  # garbage passes through
                msg.twist.twist.linear.x, msg.twist.twist.linear.y = vx, vy
                self.odom_pubs[j].publish(msg)
        if t - self._last_batt >= self.battery_period_s:
            self._last_batt = t
            for j, rid in enumerate(s.robot_ids):
                soc, charging, stamp = s.battery(j)
                msg = battery_state(0.5, charging, stamp, rid)
                msg.percentage = soc
                self.battery_pubs[j].publish(msg)
        if now_wall - self._last_diag_wall >= 1.0:
            self._last_diag_wall = now_wall
            self.diag_pub.publish(self.diagnostics_msg())

    def diagnostics_msg(self):
        from mrta_msgs_py.convert import header

        DiagnosticArray, DiagnosticStatus, KeyValue = self._diag_types

        values = self.sim.diagnostics()
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name="fleet_sim", message="nav2 stand-in",
                                  hardware_id="fleet_sim",
                                  values=[KeyValue(key=k, value=repr(v)) for k, v in sorted(values.items())])
        return DiagnosticArray(header=header(self.sim.now, ""), status=[status])

    def on_shutdown(self) -> None:
        d = self.sim.diagnostics()
        tick = np.asarray(self._tick_wall_s, dtype=float) * 1e3
        tq = np.percentile(tick, [50, 99]) if tick.size else (math.nan, math.nan)
        self.node.get_logger().info(f"fleet_sim (nav2 stand-in): collisions {d['collisions']}, "
                                    f"min separation {d['min_separation_m']:.3f} m at t={d['sim_time_s']:.1f} s, "
                                    f"largest excursion past a wall {d['max_off_floor_m']:.3f} m; "
                                    f"goal gaps (arrival -> next goal_pose, s sim) n {d['goal_gaps']} "
                                    f"p50 {d['goal_gap_p50_s']:.2f} p90 {d['goal_gap_p90_s']:.2f} "
                                    f"mean {d['goal_gap_mean_s']:.2f}, before arrival {d['goals_before_arrival']}, "
                                    f"resends {d['goal_resends']}; wall time between ticks p50 {tq[0]:.1f} "
                                    f"p99 {tq[1]:.1f} max {float(tick.max(initial=0.0)):.1f} ms (x rtf {self.rtf:g} "
                                    "in sim time, odom at most once a tick)")
        self.diag_pub.publish(self.diagnostics_msg())
