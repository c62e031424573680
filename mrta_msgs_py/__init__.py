"""mrta_msgs_py: the wire contract of mrta_ros.

- ``mrta_msgs_py.topics``: every topic name, message type, QoS and record kind
  (``TOPICS``, ``odom_topic(robot_id)``, ...).
- ``mrta_msgs_py.qos``: the QoS profiles and why.
- ``mrta_msgs_py.records``: JSON records on std_msgs/String: ``decode``,
  ``encode``, ``WireError``, schemas in ``schemas/*.json``. Needs no ROS.
- ``mrta_msgs_py.convert``: numpy <-> PoseArray, Odometry, BatteryState,
  Clock, Time, DiagnosticArray. Needs the message packages, not rclpy.init.

The commonly used names are re-exported here, imported on first access so
that ``from mrta_msgs_py import decode`` does not load ROS message modules.
"""
import importlib

_EXPORTS = {
    "WireError": "records", "KINDS": "records", "MAX_PAYLOAD_BYTES": "records",
    "decode": "records", "encode": "records", "validate": "records", "schema": "records",
    "to_string_msg": "records", "from_string_msg": "records",
    "task_request_tasks": "records", "error_record": "records",
    "s_to_time": "convert", "time_to_s": "convert", "clock": "convert",
    "poses_to_pose_array": "convert", "pose_array_to_xy": "convert", "pose_array_to_yaw": "convert",
    "odometry": "convert", "odometry_to_state": "convert",
    "battery_state": "convert", "battery_to_soc": "convert",
    "metrics_array": "convert", "metrics_values": "convert",
    "TOPICS": "topics", "TopicSpec": "topics", "odom_topic": "topics", "battery_topic": "topics",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mrta_msgs_py' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
