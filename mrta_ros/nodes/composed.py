"""composed: the decision side (task_buffer, planner, executor) as three Node objects in one
process, spun by one executor (``mrta-dispatcher --compose``).

    python -m mrta_ros.nodes.composed --nodes-json '{"task_buffer": ["--ros-args", ...],
                                                     "planner": [...], "executor": [...]}'

rclpy has no component container, but nodes of one process share one context and one DDS
participant, and Fast DDS delivers between them without a socket or shared-memory segment
(intra-process); one executor serves all three, so a decision's four callbacks run back to back
in one thread instead of waking three processes. Each node gets its own ROS arguments
(``--params-file config/<node>.yaml -p ...``, exactly what the dispatcher gives the separate
process; rclpy ``Node(cli_args=...)``), so parameters do not leak from one node to another.
The executor is the one the task_buffer's ``executor`` parameter names (``common.spin``).

The trade: a crash of any of the three stops all three (separate processes isolate it); the
dispatcher restarts the composed process as a whole, and the task_buffer resumes from its
store as it does after its own crash (docs/architecture.md).
"""
from __future__ import annotations

import argparse
import json
import sys

#: The composable nodes, in start order: name -> (module, class).
COMPOSABLE = {
    "task_buffer": ("mrta_ros.nodes.task_buffer", "TaskBufferNode"),
    "planner": ("mrta_ros.nodes.planner", "PlannerNode"),
    "executor": ("mrta_ros.nodes.executor", "ExecutorNode"),
}


def parse_nodes(text: str) -> dict:
    """``{name: [ros args]}`` from ``--nodes-json``, or a ValueError naming what is wrong."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--nodes-json is not JSON: {exc}") from None
    if not isinstance(doc, dict) or not doc:
        raise ValueError("--nodes-json must be an object {node name: [ROS arguments]}")
    for name, args in doc.items():
        if name not in COMPOSABLE:
            raise ValueError(f"--nodes-json: {name!r} is not a composable node ({', '.join(COMPOSABLE)})")
        if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
            raise ValueError(f"--nodes-json: the arguments of {name!r} must be a list of strings")
    return {name: doc[name] for name in COMPOSABLE if name in doc}  # start order


def main(argv=None) -> int:
    import importlib

    from mrta_ros.runtime.common import run_nodes

    p = argparse.ArgumentParser(prog="mrta-composed", description=__doc__.splitlines()[0])
    p.add_argument("--nodes-json", required=True, help="{node name: [ROS arguments of that node]}")
    args, rest = p.parse_known_args(sys.argv[1:] if argv is None else argv)
    try:
        nodes = parse_nodes(args.nodes_json)
    except ValueError as exc:
        p.error(str(exc))

    def maker(name, cli_args):
        module, cls = COMPOSABLE[name]
        node_class = getattr(importlib.import_module(module), cls)
        return lambda: node_class(cli_args=cli_args)

    return run_nodes([maker(n, a) for n, a in nodes.items()], rest)


if __name__ == "__main__":
    raise SystemExit(main())
