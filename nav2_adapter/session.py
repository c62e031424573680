"""Drive a fleet that speaks Nav2's per-robot interface: the fleet adapter's logic, no rclpy.

The fleet_adapter node takes fleet_sim's place in the graph. Everything the task
buffer sees stays the same: :class:`Nav2Session` is a ``SimSession`` (same
orders, seq numbers, fault answers, fleet_state records) whose fleet is a
:class:`Nav2Fleet`, i.e. ``SimFleet``'s job machine (task legs, dwell, dock
reservations and queues, charging stops, the kinematic free-state estimates)
with the LQR + APF physics replaced by a :class:`PoseTracker` fed from the wire:

=======================  ==================================================
SimFleet (simulated)     Nav2Fleet (adapted)
=======================  ==================================================
``dyn.set_goal(j, xy)``  a ``geometry_msgs/PoseStamped`` on ``<ns>/goal_pose``
``dyn.step()``           poses from ``<ns>/odom`` or ``<ns>/amcl_pose``
``dyn.reached()``        ``|p - goal| <= pos_tol_m  and  |v| <= speed_tol_mps``
SOC -= distance / cap    SOC = ``<ns>/battery_state`` ``percentage``
charging ends at 1.0     ends when the battery reads ``percentage >= full_soc``
=======================  ==================================================

Time is the session's: seconds since the task buffer's first request, read
from the node's clock (``/clock`` under ``use_sim_time``). Every call that
changes something returns ``(kind, record)`` outputs, as the other sessions do:

- ``("fleet_state", rec)``  for the task buffer (events, orders applied);
- ``("goal", {"robot_id", "x", "y", "yaw"})``  a leg to send;
- ``("fleet_command", {"command": fail|recover|add, "robot_id", ...})``  a
  request *without* seq to the task buffer, which owns the fault plan and
  orders the fleet back (the same path as an operator's request);
- ``("error", {"reason", "input"})``  rejected robot data (for /mrta/errors);
- ``("log", text)``.

Faults the adapter detects itself (``AdapterParams``):

- stale: no valid pose for ``stale_s`` (``join_s`` for a robot never seen since the start:
  discovery of its topics may take longer) -> fail requested; recover requested
  when valid poses come again (a robot never seen counts from the start);
- stuck: on a leg, the distance to the goal has not fallen by ``progress_m``
  for ``stuck_s`` -> fail requested; recover requested once the robot has
  moved ``progress_m`` from where it stood. A robot *waiting its turn* is not
  stuck: while a standing robot's body covers its goal and it stands beside that
  robot (``Nav2Session.goal_holders``: one charging on the dock it is sent to,
  queued on the waiting spot, idle on the pick-up point), or while it is queued for a
  busy dock near its waiting spot (``queued_at_spot``), its watch restarts; two robots
  on legs each on the other's goal are a deadlock and still reported;
- bad data: a pose that is not finite or is off the floor by more than
  ``off_floor_m``, a stamp older than the previous one on that topic, a
  battery percentage outside [0, 1] or NaN: the message is dropped (nothing
  already accepted changes), an error record says why (per robot and reason
  at most every ``error_every_s``, with the count since the last one) and the
  robot is *degraded* for ``degraded_s`` (``health()``); a robot whose poses
  are all bad goes stale and is failed;
- late join: a robot in the adapter's configuration but not in the task
  buffer's fleet is added (``add`` at its first valid pose).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim_node.fleet import (
    CHARGING,
    DWELL,
    DWELL_DROP,
    DWELL_PICK,
    EMPTY,
    IDLE,
    MOVING,
    PHASE_NAMES,
    TO_DEST,
    TO_ORIGIN,
    WAIT_DOCK,
    SimFleet,
)
from sim_node.session import SimSession

__all__ = ["AdapterParams", "RobotConfig", "PoseTracker", "Nav2Fleet", "Nav2Session", "robot_configs",
           "POSE_SOURCES"]

POSE_SOURCES = ("odom", "amcl_pose")


@dataclass(frozen=True)
class AdapterParams:
    """Tolerances and timeouts (session seconds = sim seconds under use_sim_time)."""

    pos_tol_m: float = 0.25       # a leg ends within this distance of its goal [m] ...
    speed_tol_mps: float = 0.15   # ... at a speed at most this [m/s]
    stale_s: float = 10.0         # no valid pose for this long -> failed [s]
    join_s: float = 60.0          # a robot never seen: no valid pose since the start for this long -> failed [s]
    stuck_s: float = 120.0        # no progress_m towards the goal for this long -> failed [s]
    progress_m: float = 0.5       # [m]
    full_soc: float = 0.999       # charging ends when the battery reads at least this
    goal_resend_s: float = 10.0   # a robot at rest short of its goal gets the goal again [s]
    off_floor_m: float = 1.0      # poses further off the floor are refused [m]
    degraded_s: float = 30.0      # a robot stays degraded this long after bad data [s]
    error_every_s: float = 5.0    # at most one error record per robot and reason per [s]
    tick_s: float = 0.05          # the node's evaluation period (dt_s of the records) [s]

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"fleet adapter parameter {name}={value!r} must be a positive finite number")
        if self.full_soc > 1.0:
            raise ValueError(f"fleet adapter parameter full_soc={self.full_soc!r} must be <= 1")


@dataclass(frozen=True)
class RobotConfig:
    """One robot of the adapted fleet. ``nan`` limits / dwell = the model's (config/model.yaml)."""

    id: str
    namespace: str = ""           # "" -> /<id>
    pose_source: str = "odom"     # odom | amcl_pose
    v_max_mps: float = float("nan")
    a_max_mps2: float = float("nan")
    radius_m: float = float("nan")
    pickup_s: float = float("nan")
    dropoff_s: float = float("nan")

    def __post_init__(self) -> None:
        if self.pose_source not in POSE_SOURCES:
            raise ValueError(f"robot {self.id!r}: pose_source {self.pose_source!r} is not one of {POSE_SOURCES}")
        for name in ("v_max_mps", "a_max_mps2", "radius_m"):
            v = getattr(self, name)
            if not (math.isnan(v) or (math.isfinite(v) and v > 0)):
                raise ValueError(f"robot {self.id!r}: {name}={v!r} must be > 0 (or unset)")
        for name in ("pickup_s", "dropoff_s"):
            v = getattr(self, name)
            if not (math.isnan(v) or (math.isfinite(v) and v >= 0)):
                raise ValueError(f"robot {self.id!r}: {name}={v!r} must be >= 0 (or unset)")


def robot_configs(ids, params: dict) -> list:
    """RobotConfigs for ``ids`` from flat parameters ``{"<id>.namespace": ..., ...}``
    (ROS 2 nested-parameter style, as in the Nav2 configs); unknown keys of a listed robot
    raise ValueError."""
    fields_ = {f for f in RobotConfig.__dataclass_fields__ if f != "id"}
    out = []
    for rid in ids:
        kw = {}
        for key, value in params.items():
            head, _, leaf = key.partition(".")
            if head != rid:
                continue
            if leaf not in fields_:
                raise ValueError(f"robot {rid!r}: unknown setting {leaf!r} (known: {sorted(fields_)})")
            kw[leaf] = float(value) if leaf not in ("namespace", "pose_source") else str(value)
        out.append(RobotConfig(rid, **kw))
    return out


class PoseTracker:
    """What ``SimFleet`` asks of its ``FleetDynamics``, backed by observed poses.

    ``state`` (N, 4) [x, y, vx, vy] is the latest accepted observation; ``goals`` the
    goals set; each new goal (or a stop) is queued in ``sent`` for the node to publish.
    Figures: ``distance_m`` (path length between accepted poses), ``collisions``
    (observed contacts: a pair's distance below r_i + r_j after being above),
    ``min_separation_m``, ``max_speed_mps`` (observed), ``steps`` (evaluations).
    Separations are taken only between poses of the same instant (message stamps within
    ``sync_tol_s``): two robots sampled at different times would seem closer (or further)
    than they ever were.
    """

    sync_tol_s = 1e-3

    def __init__(self, xy, *, v_max, a_max, radius, pos_tol_m: float, speed_tol_mps: float):
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        n = len(xy)
        self.state = np.zeros((n, 4))
        self.state[:, :2] = xy
        self.goals = xy.copy()
        self.frozen = np.zeros(n, dtype=bool)
        self.seen = np.zeros(n, dtype=bool)
        self.v_max_mps = np.asarray(v_max, dtype=float).copy()
        self.a_max_mps2 = np.asarray(a_max, dtype=float).copy()
        self.radius_m = np.asarray(radius, dtype=float).copy()
        self.distance_m = np.zeros(n)
        self.stamp_s = np.full(n, np.nan)  # message stamp of each robot's latest pose
        self.pos_tol_m, self.speed_tol_mps = float(pos_tol_m), float(speed_tol_mps)
        self.t = 0.0
        self.steps = 0
        self.collisions = 0
        self.min_separation_m = np.inf
        self.peak_speed_mps = np.zeros(n)
        self._touching: set = set()
        self.sent: list = []  # (j, x, y) to publish

    @property
    def n(self) -> int:
        return self.state.shape[0]

    @property
    def time_s(self) -> float:
        return self.t

    @property
    def max_speed_mps(self) -> float:
        return float(self.peak_speed_mps.max()) if self.n else 0.0

    @property
    def max_accel_mps2(self) -> float:
        return float("nan")  # not observed (odometry carries no acceleration)

    def set_goal(self, i: int, xy) -> None:
        xy = np.asarray(xy, dtype=float).reshape(2)
        if not np.all(np.isfinite(xy)):
            raise ValueError(f"goal of robot {i} must be finite")
        if np.array_equal(xy, self.goals[i]) and any(j == i for j, _, _ in self.sent):
            return
        changed = not np.array_equal(xy, self.goals[i])
        self.goals[i] = xy
        if changed or not self.reached()[i]:
            self.sent.append((int(i), float(xy[0]), float(xy[1])))

    def set_frozen(self, i: int, frozen: bool) -> None:
        self.frozen[i] = bool(frozen)
        if not frozen:
            self.goals[i] = self.state[i, :2]

    def add_robot(self, xy, *, v_max_mps: float, a_max_mps2: float, radius_m: float) -> int:
        p = np.asarray(xy, dtype=float).reshape(2)
        self.state = np.vstack([self.state, np.r_[p, 0.0, 0.0][None, :]])
        self.goals = np.vstack([self.goals, p[None, :]])
        self.frozen = np.r_[self.frozen, False]
        self.seen = np.r_[self.seen, True]
        self.v_max_mps = np.r_[self.v_max_mps, v_max_mps]
        self.a_max_mps2 = np.r_[self.a_max_mps2, a_max_mps2]
        self.radius_m = np.r_[self.radius_m, radius_m]
        self.distance_m = np.r_[self.distance_m, 0.0]
        self.stamp_s = np.r_[self.stamp_s, np.nan]
        self.peak_speed_mps = np.r_[self.peak_speed_mps, 0.0]
        return self.n - 1

    def reached(self) -> np.ndarray:
        """(N,) bool: |p - goal| <= pos_tol_m and |v| <= speed_tol_mps."""
        e = self.state[:, :2] - self.goals
        v = self.state[:, 2:4]
        return ((np.einsum("ij,ij->i", e, e) <= self.pos_tol_m ** 2)
                & (np.einsum("ij,ij->i", v, v) <= self.speed_tol_mps ** 2))

    def observe(self, j: int, x: float, y: float, vx: float, vy: float, stamp_s: float = math.nan) -> None:
        if self.seen[j]:
            self.distance_m[j] += math.hypot(x - self.state[j, 0], y - self.state[j, 1])
        self.seen[j] = True
        self.state[j] = (x, y, vx, vy)
        self.stamp_s[j] = stamp_s
        self.peak_speed_mps[j] = max(self.peak_speed_mps[j], math.hypot(vx, vy))

    def check_separation(self, active) -> None:
        """Count observed contacts among the robots ``active`` (bool (N,)) that have reported,
        over the pairs whose latest poses are of the same instant."""
        idx = np.flatnonzero(np.asarray(active, bool) & self.seen & np.isfinite(self.stamp_s))
        if len(idx) < 2:
            return
        p = self.state[idx, :2]
        d = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(-1))
        st = self.stamp_s[idx]
        iu = np.triu_indices(len(idx), 1)
        same = np.abs(st[:, None] - st[None, :])[iu] <= self.sync_tol_s
        if not same.any():
            return
        dd = d[iu][same]
        self.min_separation_m = min(self.min_separation_m, float(dd.min()))
        rsum = (self.radius_m[idx][:, None] + self.radius_m[idx][None, :])[iu][same]
        pairs = [(int(idx[a]), int(idx[b])) for a, b in zip(iu[0][same], iu[1][same], strict=True)]
        now = {pair for pair, t in zip(pairs, dd < rsum, strict=True) if t}
        self.collisions += len(now - self._touching)
        self._touching = (self._touching - set(pairs)) | now


class Nav2Fleet(SimFleet):
    """``SimFleet``'s job machine on a fleet of Nav2 robots (see the module docstring).

    ``observe_pose`` / ``observe_battery`` load accepted observations; ``advance(now, t)``
    evaluates the legs at session time t (one evaluation: leg ends, dwell ends, charging
    ends, dock queues). Decision-time estimates are SimFleet's, from the observed state.
    Per-robot dwell (``RobotConfig.pickup_s`` / ``dropoff_s``) is what the robot waits;
    the estimates use the model's pickup_s / dropoff_s.
    """

    def __init__(self, scenario, cfg, robots, params: AdapterParams):
        super().__init__(scenario, cfg)
        self.params = params
        by_id = {r.id: r for r in robots}
        self.robot_cfg = [by_id.get(rid, RobotConfig(rid)) for rid in scenario.robot_ids]
        for j, rc in enumerate(self.robot_cfg):
            for arr, value in ((self.v_max, rc.v_max_mps), (self.a_max, rc.a_max_mps2), (self.radius, rc.radius_m)):
                if not math.isnan(value):
                    arr[j] = value
        self.dyn = PoseTracker(scenario.robot_xy.astype(float), v_max=self.v_max, a_max=self.a_max,
                               radius=self.radius, pos_tol_m=params.pos_tol_m, speed_tol_mps=params.speed_tol_mps)
        self.dt = params.tick_s
        self.pickup_s = np.array([self._dwell(rc.pickup_s, cfg.pickup_s) for rc in self.robot_cfg])
        self.dropoff_s = np.array([self._dwell(rc.dropoff_s, cfg.dropoff_s) for rc in self.robot_cfg])
        self.charging_reported = np.zeros(len(self.robot_cfg), dtype=bool)
        self._last_dist = np.zeros(len(self.robot_cfg))
        self.refresh()

    @staticmethod
    def _dwell(value: float, default: float) -> float:
        return float(default) if math.isnan(value) else float(value)

    # --- observations -------------------------------------------------------------------
    def observe_pose(self, j: int, x: float, y: float, vx: float, vy: float, stamp_s: float = math.nan) -> None:
        self.dyn.observe(j, x, y, vx, vy, stamp_s)

    def observe_battery(self, j: int, soc: float, charging: bool) -> None:
        self.soc[j] = soc
        self.charging_reported[j] = bool(charging)

    # --- the interface SimSession uses ----------------------------------------------------
    def advance(self, now: float, until: float) -> float:
        """Evaluate every robot at session time ``until`` (no physics: the robots move)."""
        self._event = False
        self.dyn.t = max(self.dyn.t, float(until))
        self.dyn.steps += 1
        self._evaluate()
        self.now = max(self.now, float(until))
        self.refresh()
        return self.now

    def finish(self) -> None:
        raise ValueError("a Nav2 fleet runs in real time only: there is nothing to run out")

    def add_robot(self, xy, soc: float, t: float, *, v_max: float, a_max: float, radius: float,
                  config: RobotConfig | None = None) -> int:
        rc = config
        if rc is not None:
            v_max = v_max if math.isnan(rc.v_max_mps) else rc.v_max_mps
            a_max = a_max if math.isnan(rc.a_max_mps2) else rc.a_max_mps2
            radius = radius if math.isnan(rc.radius_m) else rc.radius_m
        j = super().add_robot(xy, soc, t, v_max=v_max, a_max=a_max, radius=radius)
        rc = rc or RobotConfig(f"added{j}")
        self.robot_cfg.append(rc)
        self.pickup_s = np.r_[self.pickup_s, self._dwell(rc.pickup_s, self.cfg.pickup_s)]
        self.dropoff_s = np.r_[self.dropoff_s, self._dwell(rc.dropoff_s, self.cfg.dropoff_s)]
        self.charging_reported = np.r_[self.charging_reported, False]
        return j

    def extra_summary(self) -> dict:
        d = self.dyn
        return {"collisions": int(d.collisions),
                "min_separation": float(d.min_separation_m) if np.isfinite(d.min_separation_m) else None,
                "max_speed": float(d.max_speed_mps), "sim_steps": int(d.steps),
                "sim_seconds": float(self.sim_wall_s), "fleet": "nav2"}

    # --- internals --------------------------------------------------------------------------
    def _evaluate(self) -> None:
        """SimFleet._step without physics: distances and SOC are observed; legs end by
        tolerance + speed, charging by the battery's reading."""
        d = self.dyn
        t = d.time_s
        moved = d.distance_m - self._last_dist
        self._last_dist = d.distance_m.copy()
        self.distance_m += moved
        self.empty_m += np.where(EMPTY[self.phase], moved, 0.0)
        d.check_separation(~self.removed)
        charging = self.phase == CHARGING
        reached = d.reached()
        todo = np.flatnonzero(
            (reached & MOVING[self.phase])
            | (charging & (self.soc >= self.params.full_soc))
            | (DWELL[self.phase] & (self.dwell_until <= t + 1e-9))
            | (self.phase == WAIT_DOCK))
        for j in todo:
            if not self.failed[j]:
                self._on_waypoint(int(j), t, bool(reached[j]))

    def _on_waypoint(self, j: int, t: float, reached: bool) -> None:
        ph = self.phase[j]
        if ph in (TO_ORIGIN, TO_DEST):  # per-robot dwell
            dwell = self.pickup_s[j] if ph == TO_ORIGIN else self.dropoff_s[j]
            self.phase[j] = DWELL_PICK if ph == TO_ORIGIN else DWELL_DROP
            self.dwell_until[j] = t + dwell
            if dwell <= 0:
                super()._on_waypoint(j, t, reached)
            return
        super()._on_waypoint(j, t, reached)


@dataclass
class _Health:
    last_rx: float = 0.0                  # session time of the last valid pose
    last_stamp: dict = field(default_factory=dict)  # topic -> last message stamp [s]
    degraded_until: float = -math.inf
    reason: str = ""                      # why the adapter asked to fail it ("" = not)
    pending: str = ""                     # fail | recover requested, not yet ordered
    pending_at: float = 0.0
    fail_xy: tuple = (0.0, 0.0)
    best_dist: float = math.inf
    best_t: float = 0.0
    goal: tuple = (math.nan, math.nan)
    goal_sent_t: float = -math.inf
    waiting_for: str = ""                 # id of the robot holding its goal ("" = not waiting)
    errors: dict = field(default_factory=dict)  # reason class -> (last report time, suppressed)


class Nav2Session(SimSession):
    """The fleet adapter's side of the handshake (real time), without ROS.

    ``fleet``: a :class:`Nav2Fleet`; ``robots``: every configured robot (those not in the
    fleet join late). ``on_pose`` / ``on_battery`` take one robot message each, ``tick(now)``
    evaluates at session time ``now``; ``on_step`` / ``on_assignment`` / ``on_command`` are
    SimSession's. :meth:`pop` returns the outputs queued since the last call (goals, fault
    requests, errors) and ``health()`` each robot's status.
    """

    def __init__(self, fleet: Nav2Fleet, robot_ids, robots=(), *, params: AdapterParams):
        super().__init__(fleet, robot_ids, lockstep=False)
        self.params = params
        given = {r.id: r for r in robots}
        self.configs = {rid: given.get(rid, RobotConfig(rid)) for rid in self.robot_ids}
        self.configs.update({rid: rc for rid, rc in given.items() if rid not in self.configs})
        self.health = {rid: _Health() for rid in self.configs}
        self.started = False
        self._out: list = []
        self._joining: dict = {}  # robot id -> (x, y) of a configured robot not yet in the fleet
        self._last_events = 0

    # --- outputs ----------------------------------------------------------------------------
    def pop(self) -> list:
        """Queued outputs: goals first (the robots wait on them), then the rest."""
        f = self.fleet
        out = []
        for j, x, y in f.dyn.sent:
            rid = self.robot_ids[j]
            px, py = f.dyn.state[j, :2]
            yaw = math.atan2(y - py, x - px) if math.hypot(x - px, y - py) > 1e-6 else 0.0
            h = self.health.setdefault(rid, _Health(last_rx=self.now))
            if h.goal != (x, y):  # a new goal restarts the progress watch; a resend does not
                h.best_dist, h.best_t = math.inf, self.now
            h.goal, h.goal_sent_t = (x, y), self.now
            out.append(("goal", {"robot_id": rid, "x": x, "y": y, "yaw": yaw}))
        f.dyn.sent.clear()
        out.extend(self._out)
        self._out = []
        return out

    def _error(self, rid: str, cls: str, reason: str, text: str, now: float) -> None:
        h = self.health[rid]
        h.degraded_until = now + self.params.degraded_s
        last, suppressed = h.errors.get(cls, (-math.inf, 0))
        if now - last < self.params.error_every_s:
            h.errors[cls] = (last, suppressed + 1)
            return
        more = f" ({suppressed} more since the last report)" if suppressed else ""
        h.errors[cls] = (now, 0)
        self._out.append(("error", {"reason": f"[{rid}] {reason}{more}; message dropped", "input": text[:1024]}))

    def _request(self, rid: str, command: str, now: float, **extra) -> None:
        h = self.health[rid]
        h.pending, h.pending_at = command, now
        self._out.append(("fleet_command", {"command": command, "robot_id": rid, **extra}))

    # --- robot messages ---------------------------------------------------------------------
    def _check_stamp(self, rid: str, topic: str, stamp_s: float, now: float, text: str) -> bool:
        h = self.health[rid]
        if not math.isfinite(stamp_s):
            self._error(rid, "stamp", f"{topic} stamp {stamp_s!r} is not finite", text, now)
            return False
        last = h.last_stamp.get(topic)
        if last is not None and stamp_s < last:
            self._error(rid, "stamp", f"{topic} stamp went backwards ({last!r} -> {stamp_s!r} s)", text, now)
            return False
        h.last_stamp[topic] = stamp_s
        return True

    def on_pose(self, rid: str, x: float, y: float, vx, vy, stamp_s: float, now: float,
                *, topic: str = "odom", text: str = "") -> list:
        """One pose of robot ``rid`` (x, y [m] in map, world velocity [m/s], message stamp [s]),
        received at session time ``now``. Refused (error, degraded) unless finite, on the
        floor within ``off_floor_m`` and not older than the previous one. ``vx = vy = None``
        (amcl_pose has no twist): the velocity is the difference quotient of the last two
        accepted poses, v = (p_k - p_{k-1}) / (stamp_k - stamp_{k-1})."""
        if rid not in self.health:
            self._out.append(("error", {"reason": f"pose of unknown robot {rid!r}", "input": text[:1024]}))
            return self.pop()
        estimated = vx is None or vy is None
        if estimated:
            vx = vy = 0.0
        vals = (x, y, vx, vy)
        text = text or f"{topic} x={x!r} y={y!r} vx={vx!r} vy={vy!r} stamp={stamp_s!r}"
        if not all(math.isfinite(float(v)) for v in vals):
            self._error(rid, "not_finite", f"{topic} pose/twist not finite: {vals!r}", text, now)
            return self.pop()
        w, hgt = self.fleet.floor
        m = self.params.off_floor_m
        if not (-m <= x <= w + m and -m <= y <= hgt + m):
            self._error(rid, "off_floor", f"{topic} pose ({x!r}, {y!r}) is off the floor [0, {w}] x [0, {hgt}] "
                                     f"by more than {m} m", text, now)
            return self.pop()
        if not self._check_stamp(rid, topic, float(stamp_s), now, text):
            return self.pop()
        h = self.health[rid]
        h.last_rx = now
        j = self._robot_index.get(rid)
        if estimated:
            prev = h.last_stamp.get("_prev")  # (stamp, x, y) of the previous accepted pose
            if prev is not None and stamp_s > prev[0]:
                vx, vy = (x - prev[1]) / (stamp_s - prev[0]), (y - prev[2]) / (stamp_s - prev[0])
            elif prev is not None and j is not None:
                vx, vy = self.fleet.dyn.state[j, 2], self.fleet.dyn.state[j, 3]
            h.last_stamp["_prev"] = (float(stamp_s), float(x), float(y))
        if j is None:
            if rid not in self._joining and h.pending != "add":
                self._joining[rid] = (float(x), float(y))
                self._request(rid, "add", now, x=float(min(max(x, 0.0), w)), y=float(min(max(y, 0.0), hgt)))
            return self.pop()
        self.fleet.observe_pose(j, float(x), float(y), float(vx), float(vy), float(stamp_s))
        return self.pop()

    def on_battery(self, rid: str, percentage: float, charging: bool, stamp_s: float, now: float,
                   *, text: str = "") -> list:
        """One battery_state of robot ``rid``: ``percentage`` must be in [0, 1]."""
        if rid not in self.health:
            self._out.append(("error", {"reason": f"battery of unknown robot {rid!r}", "input": text[:1024]}))
            return self.pop()
        text = text or f"battery_state percentage={percentage!r} charging={charging} stamp={stamp_s!r}"
        p = float(percentage)
        if not (math.isfinite(p) and 0.0 <= p <= 1.0):
            self._error(rid, "battery", f"battery percentage {p!r} is outside [0, 1]", text, now)
            return self.pop()
        if not self._check_stamp(rid, "battery_state", float(stamp_s), now, text):
            return self.pop()
        j = self._robot_index.get(rid)
        if j is not None:
            self.fleet.observe_battery(j, p, bool(charging))
        return self.pop()

    # --- time -------------------------------------------------------------------------------
    def start(self, now: float = 0.0) -> None:
        """The task buffer's first request: session time starts (robots never seen count
        as stale from here)."""
        self.started = True
        for h in self.health.values():
            h.last_rx = max(h.last_rx, now)
            h.best_t = now

    def tick(self, now: float) -> list:
        """Evaluate at session time ``now``: legs, dwell, charging, faults. Returns outputs
        (a fleet_state when a robot event happened, goals, fault requests)."""
        if not self.started:
            return self.pop()
        f = self.fleet
        n_ev = len(f.events)
        self.now = max(self.now, float(now))
        f.advance(self.now, self.now)
        self._watch(self.now)
        out = self.pop()
        if len(f.events) != n_ev:
            out.append(("fleet_state", self.state()))
        return out

    def _watch(self, now: float) -> None:
        """Stale / stuck / recovered robots; goals resent to robots at rest short of them."""
        f, p = self.fleet, self.params
        reached = f.dyn.reached()
        queued = self.queued_at_spot(reached)
        holder = self.goal_holders(reached, queued)
        for j, rid in enumerate(self.robot_ids):
            h = self.health.setdefault(rid, _Health(last_rx=now, best_t=now))
            failed = bool(f.failed[j])
            if h.pending == "fail" and failed or h.pending == "recover" and not failed:
                if h.pending == "recover":
                    h.reason = ""
                h.pending = ""
            if h.pending and now - h.pending_at > 10 * p.stale_s:
                h.pending = ""  # the buffer refused it (its error record says why); re-evaluate
            if f.removed[j] or h.pending:
                continue
            stale = now - h.last_rx > (p.stale_s if f.dyn.seen[j] else p.join_s)
            xy = f.dyn.state[j, :2]
            if failed:
                if h.reason == "stale" and not stale:
                    self._request(rid, "recover", now)
                    self._out.append(("log", f"[{rid}] poses again: recover requested"))
                elif h.reason == "stuck" and math.hypot(xy[0] - h.fail_xy[0], xy[1] - h.fail_xy[1]) >= p.progress_m:
                    self._request(rid, "recover", now)
                    self._out.append(("log", f"[{rid}] moves again: recover requested"))
                continue
            if stale:
                h.reason, h.fail_xy = "stale", (float(xy[0]), float(xy[1]))
                never = "never reported a valid pose" if not f.dyn.seen[j] else \
                    f"no valid pose for {now - h.last_rx:.1f} s (stale_s {p.stale_s:g})"
                self._request(rid, "fail", now)
                self._out.append(("error", {"reason": f"[{rid}] {never}: failed", "input": ""}))
                continue
            if not MOVING[f.phase[j]] or reached[j]:
                h.best_dist, h.best_t = math.inf, now
                h.waiting_for = ""
                continue
            g = f.dyn.goals[j]
            dist = math.hypot(xy[0] - g[0], xy[1] - g[1])
            k = int(holder[j])
            if queued[j] or k >= 0:  # waiting its turn: the watch restarts when the wait ends
                who = "its dock" if queued[j] else self.robot_ids[k]
                if h.waiting_for != who:
                    self._out.append(("log", f"[{rid}] queued for a busy dock, {dist:.2f} m from its waiting spot"
                                      if queued[j] else f"[{rid}] waits {dist:.2f} m from its goal, held by "
                                      f"{who} ({PHASE_NAMES[int(f.phase[k])]})"))
                h.waiting_for = who
                h.best_dist, h.best_t = math.inf, now
            elif dist < h.best_dist - p.progress_m or not math.isfinite(h.best_dist):
                h.waiting_for = ""
                h.best_dist, h.best_t = dist, now
            elif now - h.best_t > p.stuck_s:
                h.reason, h.fail_xy = "stuck", (float(xy[0]), float(xy[1]))
                self._request(rid, "fail", now)
                self._out.append(("error", {"reason": f"[{rid}] no progress towards its goal for "
                                                      f"{now - h.best_t:.1f} s (stuck_s {p.stuck_s:g}): failed",
                                            "input": ""}))
                continue
            v = f.dyn.state[j, 2:4]
            if math.hypot(v[0], v[1]) <= p.speed_tol_mps and now - h.goal_sent_t > p.goal_resend_s:
                f.dyn.sent.append((j, float(g[0]), float(g[1])))

    def queued_at_spot(self, reached=None) -> np.ndarray:
        """(N,) bool: robots queued for a busy dock (``waiting_dock``) that stand near their
        waiting spot g_i without having reached it, |p_i - g_i| < 2 r_i + progress_m (a
        neighbour on the spot keeps a robot about a body's width off it). They wait for
        the dock, not for progress: the watch restarts (``_watch``). A queued robot further
        from its spot is on its way there and watched as on any leg."""
        f, d = self.fleet, self.fleet.dyn
        if reached is None:
            reached = d.reached()
        e = d.state[:, :2] - d.goals
        near = np.einsum("ij,ij->i", e, e) < (2.0 * d.radius_m + self.params.progress_m) ** 2
        return (f.phase == WAIT_DOCK) & ~reached & near & d.seen & ~f.failed & ~f.removed

    def goal_holders(self, reached=None, queued=None) -> np.ndarray:
        """(N,) int: for each robot i on a leg short of its goal g_i, the robot k that holds
        that goal, or -1. Robot k (any robot still in the fleet that has reported, failed
        ones included: a failed robot stands where it is) holds g_i when it stands there,

            |p_k - g_i| < r_i + r_k                       (k's body covers i's goal pose)
            |v_k| <= speed_tol_mps                        (k stands: not one passing by)
            |p_i - p_k| < r_i + r_k + progress_m          (i stands beside k, waiting)

        and k is not itself on a leg blocked by i (the same relations with i and k swapped):
        that pair is a deadlock, which the watch still reports, unless k is queued for its
        dock (``queued_at_spot``): k leaves when the dock is free, so i waits. A robot whose
        goal is held waits its turn (a robot charging on the dock it is sent to, queued at
        the waiting spot it is sent to, resting or idle on its pick-up point): it is not
        stuck, however long the holder stays; ``_watch`` restarts its progress watch while
        it waits. Cost O(M N) for the M robots on a leg."""
        f, p = self.fleet, self.params
        d = f.dyn
        if reached is None:
            reached = d.reached()
        if queued is None:
            queued = self.queued_at_spot(reached)
        out = np.full(d.n, -1, dtype=np.intp)
        on_leg = MOVING[f.phase] & ~reached & ~f.removed & ~f.failed & d.seen
        rows = np.flatnonzero(on_leg)
        vel = d.state[:, 2:4]
        standing = ~f.removed & d.seen & (np.einsum("ij,ij->i", vel, vel) <= p.speed_tol_mps ** 2)
        if rows.size == 0 or not standing.any():
            return out
        pos, goals, r = d.state[:, :2], d.goals, d.radius_m

        def holds(ii):  # (len(ii), N): k holds the goal of robot ii[a]
            reach = r[ii][:, None] + r[None, :]
            covers = np.hypot(*(pos[None, :, :] - goals[ii][:, None, :]).transpose(2, 0, 1)) < reach
            beside = np.hypot(*(pos[None, :, :] - pos[ii][:, None, :]).transpose(2, 0, 1)) < reach + p.progress_m
            h = covers & beside & standing[None, :]
            h[np.arange(len(ii)), ii] = False
            return h

        h = holds(rows)
        cand = np.flatnonzero(h.any(axis=1))
        for a in cand:
            i = int(rows[a])
            for k in np.flatnonzero(h[a]):
                if on_leg[k] and not queued[k] and holds(np.array([k]))[0, i]:
                    continue  # i and k block each other: a deadlock, not a turn
                out[i] = int(k)
                break
        return out

    # --- faults: SimSession's, with the configured robot for a late joiner -----------------------
    def _fault(self, cmd: str, rec: dict, now: float) -> dict:
        rid = rec["robot_id"]
        if cmd != "add" or rid not in self.configs:
            return super()._fault(cmd, rec, now)
        if rid in self._robot_index:
            raise ValueError(f"robot {rid!r} already exists")
        f, cfg = self.fleet, self.fleet.cfg
        x, y = self._joining.pop(rid, (float(rec["x"]), float(rec["y"])))
        j = f.add_robot(np.array([x, y]), 1.0, now, v_max=cfg.v_max_mps, a_max=cfg.a_max_mps2,
                        radius=cfg.robot_radius_m, config=self.configs[rid])
        f.dyn.state[j, :2] = (x, y)
        self._robot_index[rid] = j
        self.robot_ids.append(rid)
        return {"found": True, "robot": int(j)}

    def health_report(self, now: float) -> list:
        """Per robot (id, level, message): level 0 OK, 1 degraded (bad data within degraded_s),
        2 failed (ERROR), as diagnostic_msgs levels."""
        out = []
        for rid, h in self.health.items():
            j = self._robot_index.get(rid)
            if j is None:
                out.append((rid, 1, "configured, not yet in the fleet"))
            elif self.fleet.failed[j]:
                out.append((rid, 2, f"failed ({h.reason or 'by the task buffer'})"))
            elif now < h.degraded_until:
                out.append((rid, 1, "degraded: bad data " + ", ".join(sorted(h.errors))))
            else:
                out.append((rid, 0, "ok"))
        return out

    def degraded(self, now: float) -> list:
        return [rid for rid, level, _ in self.health_report(now) if level == 1]


# SimFleet's phase constants, re-exported for the tests and the markers
PHASES = {"IDLE": IDLE, "TO_ORIGIN": TO_ORIGIN, "DWELL_PICK": DWELL_PICK, "TO_DEST": TO_DEST,
          "DWELL_DROP": DWELL_DROP, "CHARGING": CHARGING, "WAIT_DOCK": WAIT_DOCK}
