"""planner node: at each decision epoch, the LA task (the paper's planner agent).

Subscribes /mrta/lookahead, rebuilds the exact Observation
(``protocol.codec.observation_from_lookahead``), asks ``policy.choose_task(obs)``
and publishes the planner's half of the decision on /mrta/planner_selection:
``{epoch, slot, task_id, policy}`` (no robot_id; the executor completes it).
The plan policy plans from the view the lookahead carries (buffer behind the LA, dock
reservations, unstarted commitments; task_buffer parameter lookahead_buffer).

Parameters: policy (mrtagent | fifo | bfo | matching | plan), checkpoint ('' = the
shipped one; plan: its options KEY=VALUE,...), fallback_policy (used, and logged, when the policy cannot be
loaded), model_config ('' = the shipped model.yaml).
The policy is warmed up (``core.evaluate.warm_up``) before the node subscribes.
"""
from __future__ import annotations

from rclpy.node import Node

from mrta_msgs_py import topics
from mrta_ros.runtime.common import (
    RecordPublisher,
    decide_or_fall_back,
    declare_policy_node,
    lookahead_observation,
    plan_from_lookahead,
    record_subscription,
    run_node,
)


class PlannerNode(Node):
    """The planner agent on the graph: /mrta/lookahead in, /mrta/planner_selection out.

    Rebuilds the Observation from each lookahead record and publishes the policy's
    ``choose_task`` slot; parameters in ``runtime.params.NODE_PARAMETERS["planner"]``.
    """

    def __init__(self, **node_kwargs):  # node_kwargs: rclpy Node options (cli_args in composed mode)
        super().__init__("planner", **node_kwargs)
        declare_policy_node(self, "planner")
        self.selection_pub = RecordPublisher(self, topics.PLANNER_SELECTION,
                                             wait_for=("executor",) + self.recorder_wait)
        self.sub = record_subscription(self, topics.LOOKAHEAD, self.on_lookahead, self.errors)

    def on_lookahead(self, rec: dict, text: str) -> None:
        obs = lookahead_observation(self, rec, text)
        if obs is None:
            return
        plan_from_lookahead(self, obs, rec, text)
        slot = int(decide_or_fall_back(self, lambda p: p.choose_task(obs), obs, rec, text))
        task_id = rec["tasks"][int(obs.la_tasks[slot])]["id"]
        self.selection_pub.publish({"epoch": rec["epoch"], "slot": slot, "task_id": task_id,
                                    "policy": getattr(self.policy, "name", self.policy_name)})


def main(argv=None) -> int:
    return run_node(PlannerNode, argv, name="planner")


if __name__ == "__main__":
    raise SystemExit(main())
