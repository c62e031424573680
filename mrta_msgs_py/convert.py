"""Conversions between numpy / Python values and common_interfaces messages.

Plain functions in the manner of common_interfaces' sensor_msgs_py: no Node,
no ``rclpy.init``; message classes come from the installed ROS 2 Python
packages. Every time is simulation time in seconds [s] (a float) on our side
and ``builtin_interfaces/Time`` on the wire.

Conventions
-----------
- Planar poses: position (x, y, 0) [m]; yaw [rad] about +z as the unit
  quaternion q = (x, y, z, w) = (0, 0, sin(yaw/2), cos(yaw/2)), and back
  yaw = atan2(2 (w z + x y), 1 - 2 (y^2 + z^2)), in (-pi, pi].
- nav_msgs/Odometry (REP 105): pose in ``frame_id`` ``<robot_id>/odom``
  (``topics.odom_frame``; ground truth, so it coincides with ``map``), twist in
  ``child_frame_id`` ``<robot_id>/base_link`` (``topics.base_frame``), so the world
  velocity (vx, vy) is rotated by -yaw into the body frame. With the default
  yaw = 0 (the simulator's discs have no heading) the two coincide.
- sensor_msgs/BatteryState: ``percentage`` is SOC on the message's own 0..1
  scale; quantities the simulator does not model (voltage, current, charge,
  capacity, temperature) are NaN, which that message defines as "unmeasured".
- Robots travel in index order: row i of every array is robot i.
"""
from __future__ import annotations

import math
from typing import Dict, Mapping, Optional, Tuple, Union

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray, Quaternion
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import BatteryState
from std_msgs.msg import Header

__all__ = [
    "s_to_time",
    "time_to_s",
    "header",
    "yaw_to_quaternion",
    "quaternion_to_yaw",
    "poses_to_pose_array",
    "pose_array_to_xy",
    "pose_array_to_yaw",
    "METRICS_KEYS",
    "odometry",
    "odometry_to_state",
    "battery_state",
    "battery_to_soc",
    "clock",
    "metrics_array",
    "metrics_values",
]

_NS_PER_S = 1_000_000_000
_MAX_SEC = 2**31 - 1  # builtin_interfaces/Time.sec is int32


# --------------------------------------------------------------------------
# time
# --------------------------------------------------------------------------

def s_to_time(stamp_s: float) -> Time:
    """Seconds [s] -> builtin_interfaces/Time, rounded to the nearest nanosecond.

    sec = floor(s), nanosec = round((s - sec) 1e9) with the carry when that
    rounds to 1e9. ``s - floor(s)`` is exact in binary floating point, so
    the only rounding is the final one to whole nanoseconds. Raises
    ``ValueError`` for a negative, non-finite or > int32 seconds value.
    """
    s = float(stamp_s)
    if not math.isfinite(s) or s < 0.0:
        raise ValueError(f"stamp_s must be finite and >= 0 [s], got {stamp_s!r}")
    sec = math.floor(s)
    nanosec = round((s - sec) * _NS_PER_S)
    if nanosec >= _NS_PER_S:
        sec, nanosec = sec + 1, nanosec - _NS_PER_S
    if sec > _MAX_SEC:
        raise ValueError(f"stamp_s {stamp_s!r} exceeds builtin_interfaces/Time range ({_MAX_SEC} s)")
    return Time(sec=int(sec), nanosec=int(nanosec))


def time_to_s(stamp: Time) -> float:
    """builtin_interfaces/Time -> seconds [s]: (sec 1e9 + nanosec) / 1e9, one rounding.

    Exact inverse of ``s_to_time`` on the nanosecond grid while the float's
    spacing is below 1 ns: ``s_to_time(time_to_s(t)) == t`` for every t
    below 2^23 s (8388608 s, about 97 days of sim time); later the float's
    own resolution (2^-52 relative) is the limit.
    """
    return (int(stamp.sec) * _NS_PER_S + int(stamp.nanosec)) / _NS_PER_S


def header(stamp_s: float, frame_id: str) -> Header:
    """std_msgs/Header at ``stamp_s`` [s] in ``frame_id``."""
    return Header(stamp=s_to_time(stamp_s), frame_id=frame_id)


def clock(stamp_s: float) -> Clock:
    """rosgraph_msgs/Clock at ``stamp_s`` [s] (what /clock carries)."""
    return Clock(clock=s_to_time(stamp_s))


# --------------------------------------------------------------------------
# poses
# --------------------------------------------------------------------------

def yaw_to_quaternion(yaw_rad: float) -> Quaternion:
    """Rotation by ``yaw_rad`` about +z: q = (0, 0, sin(yaw/2), cos(yaw/2))."""
    half = 0.5 * float(yaw_rad)
    return Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def quaternion_to_yaw(q: Quaternion) -> float:
    """Yaw [rad] of a quaternion: atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _as_xy(xy, what: str) -> np.ndarray:
    arr = np.asarray(xy, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{what} must have shape (N, 2) [m], got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} has non-finite entries")
    return arr


def poses_to_pose_array(xy, yaw, stamp_s: float, frame_id: str = "map") -> PoseArray:
    """geometry_msgs/PoseArray of N planar poses, robot i at ``poses[i]``.

    ``xy`` (N, 2) [m]; ``yaw`` (N,) [rad] or None for identity orientations;
    ``stamp_s`` [s]. The quaternion components are computed vectorised;
    building the N Pose objects is the one unavoidable loop.
    """
    pts = _as_xy(xy, "xy")
    n = pts.shape[0]
    if yaw is None:
        qz, qw = np.zeros(n), np.ones(n)
    else:
        half = 0.5 * np.asarray(yaw, dtype=np.float64)
        if half.shape != (n,):
            raise ValueError(f"yaw must have shape ({n},) [rad] to match xy, got {half.shape}")
        if not np.all(np.isfinite(half)):
            raise ValueError("yaw has non-finite entries")
        qz, qw = np.sin(half), np.cos(half)
    msg = PoseArray(header=header(stamp_s, frame_id))
    poses = []
    for (x, y), z, w in zip(pts.tolist(), qz.tolist(), qw.tolist(), strict=True):
        pose = Pose()
        pose.position.x, pose.position.y = x, y
        pose.orientation.z, pose.orientation.w = z, w
        poses.append(pose)
    msg.poses = poses
    return msg


def pose_array_to_xy(msg: PoseArray) -> np.ndarray:
    """(N, 2) float64 positions [m] of a PoseArray, row i = poses[i] (exact)."""
    if not msg.poses:
        return np.zeros((0, 2))
    return np.array([(p.position.x, p.position.y) for p in msg.poses], dtype=np.float64)


def pose_array_to_yaw(msg: PoseArray) -> np.ndarray:
    """(N,) yaw [rad] in (-pi, pi] of a PoseArray's orientations (vectorised atan2)."""
    if not msg.poses:
        return np.zeros(0)
    q = np.array([(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
                  for p in msg.poses], dtype=np.float64)
    x, y, z, w = q.T
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


# --------------------------------------------------------------------------
# odometry, battery
# --------------------------------------------------------------------------

def odometry(robot_id: str, x: float, y: float, vx: float, vy: float, stamp_s: float,
             frame_id: Optional[str] = None, child_frame_id: Optional[str] = None,
             yaw: float = 0.0) -> Odometry:
    """nav_msgs/Odometry of one robot, REP 105 frames.

    Pose (x, y) [m] and ``yaw`` [rad] in ``frame_id`` (default ``<robot_id>/odom``, which
    coincides with ``map``: the simulator is ground truth); world velocity
    (vx, vy) [m/s] rotated into ``child_frame_id`` (default
    ``<robot_id>/base_link``): v_body = R(-yaw) v_world. Covariances are
    zero (the simulator's state is ground truth).
    """
    vals = (x, y, vx, vy, yaw)
    if not all(math.isfinite(float(v)) for v in vals):
        raise ValueError(f"odometry of [{robot_id}]: x, y, vx, vy, yaw must be finite, got {vals!r}")
    msg = Odometry(header=header(stamp_s, frame_id if frame_id is not None else f"{robot_id}/odom"))
    msg.child_frame_id = child_frame_id if child_frame_id is not None else f"{robot_id}/base_link"
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(x), float(y)
    msg.pose.pose.orientation = yaw_to_quaternion(yaw)
    c, s = math.cos(float(yaw)), math.sin(float(yaw))
    msg.twist.twist.linear.x = c * float(vx) + s * float(vy)
    msg.twist.twist.linear.y = -s * float(vx) + c * float(vy)
    return msg


def odometry_to_state(msg: Odometry) -> Tuple[float, float, float, float]:
    """(x, y, vx, vy) in the pose frame [m, m/s]: v_world = R(yaw) v_body."""
    yaw = quaternion_to_yaw(msg.pose.pose.orientation)
    c, s = math.cos(yaw), math.sin(yaw)
    bx, by = msg.twist.twist.linear.x, msg.twist.twist.linear.y
    return (msg.pose.pose.position.x, msg.pose.pose.position.y, c * bx - s * by, s * bx + c * by)


def battery_state(soc: float, charging: bool, stamp_s: float, robot_id: str,
                  frame_id: Optional[str] = None) -> BatteryState:
    """sensor_msgs/BatteryState for a robot: percentage = SOC in [0, 1].

    present = True; power_supply_status CHARGING or DISCHARGING; location =
    ``robot_id``; header frame ``<robot_id>/base_link`` unless given;
    unmodelled quantities NaN. Raises ``ValueError`` unless 0 <= soc <= 1.
    """
    soc = float(soc)
    if not (0.0 <= soc <= 1.0):
        raise ValueError(f"battery of [{robot_id}]: soc must be in [0, 1], got {soc!r}")
    nan = float("nan")
    msg = BatteryState(header=header(stamp_s, frame_id if frame_id is not None else f"{robot_id}/base_link"))
    msg.voltage = msg.temperature = msg.current = nan
    msg.charge = msg.capacity = msg.design_capacity = nan
    msg.percentage = soc
    msg.power_supply_status = (BatteryState.POWER_SUPPLY_STATUS_CHARGING if charging
                               else BatteryState.POWER_SUPPLY_STATUS_DISCHARGING)
    msg.power_supply_health = BatteryState.POWER_SUPPLY_HEALTH_UNKNOWN
    msg.power_supply_technology = BatteryState.POWER_SUPPLY_TECHNOLOGY_UNKNOWN
    msg.present = True
    msg.location = robot_id
    return msg


def battery_to_soc(msg: BatteryState) -> Tuple[float, bool]:
    """(soc, charging) of a BatteryState. Note: ``percentage`` is float32 on
    the wire, so a SOC comes back within 2^-24 relative of what was sent."""
    return float(msg.percentage), msg.power_supply_status == BatteryState.POWER_SUPPLY_STATUS_CHARGING


# --------------------------------------------------------------------------
# metrics
# --------------------------------------------------------------------------

def _metric_text(key: str, value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))  # shortest text that round-trips exactly
    if isinstance(value, str):
        return value
    raise ValueError(f"metric {key!r}: value must be float, int, bool or str, got {type(value).__name__}")


#: The keys of the ``mrta`` status on /mrta/metrics (``BufferSession.metrics``), in the
#: order docs/topics.md lists them (a test holds the three equal):
#: now_s [s sim], cost (sum TRTO [m] + alpha sum TTGT [s]), sum_trto_m [m], sum_ttgt_s [s],
#: buffer_len (tasks waiting), lookahead_len (tasks in the look-ahead), tasks (known),
#: assigned, delivered, utilisation (busy share of robot time), epoch (last announced),
#: finished.
METRICS_KEYS = ("now_s", "cost", "sum_trto_m", "sum_ttgt_s", "buffer_len", "lookahead_len", "tasks",
                "assigned", "delivered", "utilisation", "epoch", "finished")


def metrics_array(values: Mapping[str, Union[float, int, str]], stamp_s: float,
                  name: str = "mrta", message: str = "", hardware_id: str = "") -> DiagnosticArray:
    """diagnostic_msgs/DiagnosticArray with one OK status ``name`` holding
    ``values`` as key/value strings in key order: ints as decimal, floats as
    ``repr`` (round-trips exactly; ``nan``/``inf`` allowed), bools as
    ``true``/``false``, strings unchanged."""
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name=name, message=message,
                              hardware_id=hardware_id)
    status.values = [KeyValue(key=str(k), value=_metric_text(str(k), values[k])) for k in sorted(values)]
    return DiagnosticArray(header=header(stamp_s, ""), status=[status])


def _metric_value(text: str):
    if text in ("true", "false"):
        return text == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def metrics_values(msg: DiagnosticArray, name: str = "mrta") -> Dict[str, Union[float, int, bool, str]]:
    """Inverse of ``metrics_array``: the values of status ``name``, parsed
    back to int, float, bool or str. Raises ``KeyError`` if there is none."""
    for status in msg.status:
        if status.name == name:
            return {kv.key: _metric_value(kv.value) for kv in status.values}
    raise KeyError(f"no diagnostic status named {name!r} (have {[s.name for s in msg.status]})")
