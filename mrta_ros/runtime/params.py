"""Every node's ROS parameters and their defaults, in one place (the one way they are declared).

``config/<node>.yaml`` (installed to share/mrta_ros/config, passed by the dispatcher with
``--params-file``) lists the ones an operator tunes, with comments; ``test_params.py`` checks
that every value there equals the default here, so a node started without the file behaves as
one started with it. A default of ``STRING_ARRAY`` declares a string array without a default
(read as [] when not given).
"""
from __future__ import annotations

from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter

__all__ = ["NODE_PARAMETERS", "STRING_ARRAY", "declare_parameters"]

STRING_ARRAY = Parameter.Type.STRING_ARRAY

_POLICY_NODE = {
    "policy": "mrtagent",  # mrtagent | fifo | bfo | matching | ... (core.registry.POLICY_NAMES)
    "checkpoint": "",  # "" = the shipped checkpoint of a learned policy
    "fallback_policy": "bfo",  # used (and logged) if the policy cannot be loaded
    "model_config": "",
    "executor": "single_threaded",
}

#: node name -> {parameter: default}
NODE_PARAMETERS = {
    "planner": dict(_POLICY_NODE),
    "executor": dict(_POLICY_NODE),
    "task_buffer": {
        "scenario": "", "model_config": "", "lockstep": True, "expect_requests": False,
        "idle_advance_s": 1.0, "retry_s": 2.0, "metrics_period_s": 0.25, "inject": "", "store": "",
        "executor": "single_threaded", "lookahead_buffer": False,
    },
    "fleet_sim": {
        "scenario": "", "model_config": "", "lockstep": True, "rtf": 1.0, "state_period_s": 0.1,
        "publish_period_s": 0.1, "max_chunk_wall_s": 0.02, "frame_id": "map",
        "executor": "single_threaded",
        # interface nav2: the robots speak Nav2's per-robot topics (sim_node/nav2_iface.py)
        "interface": "direct", "nav2_odom_period_s": 0.5, "nav2_battery_period_s": 1.0, "nav2_faults": "",
        "dock_tol_m": 0.3,
    },
    "fleet_adapter": {  # nav2_adapter/node.py; tolerances and timeouts: nav2_adapter.session.AdapterParams
        "scenario": "", "model_config": "", "frame_id": "map", "state_period_s": 0.1,
        "pos_tol_m": 0.25, "speed_tol_mps": 0.15, "full_soc": 0.999, "stale_s": 10.0, "stuck_s": 120.0,
        "progress_m": 0.5, "goal_resend_s": 10.0, "off_floor_m": 1.0, "degraded_s": 30.0,
        "error_every_s": 5.0, "tick_s": 0.05, "robots": STRING_ARRAY, "executor": "single_threaded",
    },
    "markers": {
        "scenario": "", "model_config": "", "rate_hz": 2.0, "wait_red_s": 120.0, "frame_id": "map",
        "executor": "single_threaded",
    },
    "recorder": {
        "output_dir": "", "robot_ids": STRING_ARRAY, "topics": STRING_ARRAY, "compression": "zstd",
        "chunk_size_bytes": 1 << 20, "max_duration_s": 0.0, "max_bytes": 0, "discovery_period_s": 0.5,
    },
}


def declare_parameters(node, name: str) -> dict:
    """Declare node ``name``'s parameters (those not declared yet) with their defaults from
    :data:`NODE_PARAMETERS`; returns {parameter: value} (None for an unset string array)."""
    out = {}
    for key, default in NODE_PARAMETERS[name].items():
        if not node.has_parameter(key):
            node.declare_parameter(key, default)
        try:
            out[key] = node.get_parameter(key).value
        except ParameterUninitializedException:  # a STRING_ARRAY not given
            out[key] = None
    return out
