"""executor node: at each decision epoch, the robot for the planner's task (the paper's executor).

Caches /mrta/lookahead by epoch; on the planner's half of the decision
(/mrta/planner_selection) for a cached epoch it asks
``policy.choose_robot(obs, slot)`` and publishes the complete selection
``{epoch, slot, task_id, robot_id, policy}`` on /mrta/selection: the
assignment request the task_buffer validates and commits. A planner
selection that arrives before its lookahead waits for it.

The two halves travel on two topics so that each message wakes only the node
that acts on it (on one topic the task_buffer decoded and dropped every
planner half, and the executor its own complete selections).

The plan policy plans here too, from the same lookahead and with the same deterministic
work budget, so it completes the planner's slot with the robot of the same planned pair
(the selection wire format and the rule "the robot is the executor's choice" stay as they
are; the price is the planning done twice, once per node).

Parameters: policy, checkpoint, fallback_policy, model_config (as the planner).
"""
from __future__ import annotations

from collections import OrderedDict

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

CACHE_EPOCHS = 16  # lookaheads kept: an epoch is decided within a few messages


class ExecutorNode(Node):
    """The executor agent on the graph: the planner's half in, the complete /mrta/selection out.

    Caches lookahead records by epoch and completes each planner selection with the policy's
    ``choose_robot``; parameters in ``runtime.params.NODE_PARAMETERS["executor"]``.
    """

    def __init__(self, **node_kwargs):  # node_kwargs: rclpy Node options (cli_args in composed mode)
        super().__init__("executor", **node_kwargs)
        declare_policy_node(self, "executor")
        self.cache: OrderedDict = OrderedDict()  # epoch -> (record, Observation, robot ids)
        self.waiting: dict = {}  # epoch -> planner selection that came before its lookahead
        self.selection_pub = RecordPublisher(self, topics.SELECTION, wait_for=("task_buffer",) + self.recorder_wait)
        self.la_sub = record_subscription(self, topics.LOOKAHEAD, self.on_lookahead, self.errors)
        self.sel_sub = record_subscription(self, topics.PLANNER_SELECTION, self.on_selection, self.errors)

    def on_lookahead(self, rec: dict, text: str) -> None:
        obs = lookahead_observation(self, rec, text)
        if obs is None:
            return
        self.cache[rec["epoch"]] = (rec, obs, list(self.la_ids))
        while len(self.cache) > CACHE_EPOCHS:
            self.cache.popitem(last=False)
        early = self.waiting.pop(rec["epoch"], None)
        if early is not None:
            self.on_selection(early, "")

    def on_selection(self, rec: dict, text: str) -> None:
        if "robot_id" in rec:
            self.errors(f"a planner selection names a robot ({rec['robot_id']!r}) at epoch {rec['epoch']}: "
                        f"the robot is the executor's choice; ignored", text)
            return
        cached = self.cache.get(rec["epoch"])
        if cached is None:
            self.waiting[rec["epoch"]] = rec
            for old in [e for e in self.waiting if e < rec["epoch"] - CACHE_EPOCHS]:
                del self.waiting[old]
            return
        la, obs, ids = cached
        slot = rec["slot"]
        if slot >= obs.n_slots or not obs.task_mask[slot]:
            self.errors(f"planner chose LA slot {slot} at epoch {rec['epoch']}, not a valid slot", text,
                        la["stamp"])
            return
        plan_from_lookahead(self, obs, la, "")
        robot = int(decide_or_fall_back(self, lambda p: p.choose_robot(obs, slot), obs, la, text))
        self.selection_pub.publish({"epoch": rec["epoch"], "slot": slot, "task_id": rec["task_id"],
                                    "robot_id": ids[robot],
                                    "policy": getattr(self.policy, "name", self.policy_name)})


def main(argv=None) -> int:
    return run_node(ExecutorNode, argv, name="executor")


if __name__ == "__main__":
    raise SystemExit(main())
