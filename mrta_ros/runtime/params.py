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
