"""runtime.common.RecordPublisher over real DDS (in this process, the test's own domain): held
records go out only once the writer has matched the ``wait_for`` node's reader, and a reader
that can never match (incompatible QoS) holds them at most MATCH_GRACE_S. And the record
subscriptions (``runtime.common.create_subscription``): no QoS event handler in the executor's
wait set, and an incompatible publisher still warned of, by the node's ``QosWatch``."""
import json
import time

import pytest
from conftest import wait_for


def _graph(domain, durability):
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from mrta_msgs_py import topics
    from mrta_ros.runtime.common import RecordPublisher

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    sender = rclpy.create_node("task_buffer", context=ctx)
    rec = rclpy.create_node("recorder", context=ctx)
    got = []
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=durability)
    rec.create_subscription(String, topics.TASK_EVENTS, lambda m: got.append(m.data), qos)
    pub = RecordPublisher(sender, topics.TASK_EVENTS, wait_for=("recorder",))
    return ctx, sender, rec, pub, got


def _event(k):
    return {"stamp": float(k), "task_id": f"t{k}", "event": "queued"}


@pytest.mark.ros
def test_held_records_all_arrive_once_the_reader_is_matched(ros_domain):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy

    ctx, sender, rec, pub, got = _graph(ros_domain, DurabilityPolicy.VOLATILE)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(sender)
    ex.add_node(rec)
    try:
        for k in range(50):  # from the first instant: before any discovery
            pub.publish(_event(k))
        wait_for(lambda: (ex.spin_once(timeout_sec=0.05), len(got) >= 50)[1], 60, "all 50 records")
        assert list(range(50)) == [int(json.loads(d)["stamp"]) for d in got]
        assert pub.pub.get_subscription_count() == 1
    finally:
        ex.shutdown()
        sender.destroy_node()
        rec.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
def test_a_reader_that_never_matches_holds_records_only_for_the_grace_period(ros_domain):
    import rclpy
    from rclpy.qos import DurabilityPolicy

    from mrta_ros.runtime import common

    ctx, sender, rec, pub, got = _graph(ros_domain, DurabilityPolicy.TRANSIENT_LOCAL)  # writer is volatile
    try:
        wait_for(lambda: "recorder" in {i.node_name for i in
                                        sender.get_subscriptions_info_by_topic(pub.topic)}, 60, "the graph")
        assert not pub.matched  # listed, but the writer cannot match a transient-local reader
        seen = time.monotonic()
        assert pub.pub.get_subscription_count() == 0
        wait_for(lambda: pub.matched, 60, "the grace period to end")
        assert time.monotonic() - seen >= common.MATCH_GRACE_S - 0.1
    finally:
        sender.destroy_node()
        rec.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
def test_a_record_subscription_has_no_event_handlers_and_an_incompatible_publisher_is_warned_of(ros_domain):
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from mrta_msgs_py import topics
    from mrta_ros.runtime.common import ErrorReporter, record_subscription

    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    node = rclpy.create_node("task_buffer", context=ctx)
    other = rclpy.create_node("someone", context=ctx)
    got = []
    before = len(list(node.waitables))
    sub = record_subscription(node, topics.TASK_EVENTS, lambda rec, text: got.append(rec), ErrorReporter(node, "t"))
    assert list(sub.event_handlers) == [] and len(list(node.waitables)) == before
    spec = topics.TOPICS[topics.TASK_EVENTS].qos
    assert spec.reliability == ReliabilityPolicy.RELIABLE  # a best-effort writer cannot serve it
    good = other.create_publisher(String, topics.TASK_EVENTS, spec)
    bad = other.create_publisher(String, topics.TASK_EVENTS, QoSProfile(
        depth=10, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE))
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(other)
    try:
        good.publish(String(data='{"stamp": 1.0, "task_id": "t1", "event": "queued"}'))
        wait_for(lambda: (ex.spin_once(timeout_sec=0.05), got and node.qos_watch.incompatible)[1], 60,
                 "the record and the warning")
        assert [r["task_id"] for r in got] == ["t1"]
        ((topic, who, reason),) = node.qos_watch.incompatible  # the bad one only, once
        assert topic == topics.TASK_EVENTS and who == "/someone" and "best effort publisher" in reason.lower()
        node.qos_watch.check()
        assert len(node.qos_watch.incompatible) == 1
        assert bad.get_subscription_count() == 0
    finally:
        ex.shutdown()
        node.destroy_node()
        other.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
def test_drop_event_handlers_empties_the_wait_set_of_rclpys_own_handlers(ros_domain):
    """rclpy's /parameter_events publisher and the use_sim_time /clock subscription come with two
    QoS event handlers each; ``drop_event_handlers`` takes them out of the node's waitables,
    and the node is destroyed cleanly after."""
    import rclpy
    from rclpy.context import Context

    from mrta_ros.runtime.common import drop_event_handlers, use_sim_time

    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    node = rclpy.create_node("task_buffer", context=ctx)
    try:
        use_sim_time(node)
        assert len(list(node.waitables)) == 4
        assert drop_event_handlers(node) == 4
        assert list(node.waitables) == []
        assert all(list(e.event_handlers) == [] for e in (*node.publishers, *node.subscriptions))
        assert drop_event_handlers(node) == 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
