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


@pytest.mark.ros
def test_a_node_whose_clock_is_read_in_callbacks_is_not_woken_by_clock(ros_domain):
    """``use_sim_time(node, wake=False)`` spun by ``common.spin`` (stock executor): rclpy's /clock
    subscription is out of the wait set, so a /clock message alone runs nothing (the clock still
    reads the time taken last, a second later); a callback made by ``common`` first takes the
    waiting /clock, so it reads the latest time sent before its record (5 s, then 7 s).
    ``use_sim_time`` reads true throughout; set false, the clock is system time again and the
    callbacks go on (rclpy destroyed the subscription: ``sync_clock`` stops)."""
    import threading

    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    from mrta_msgs_py import convert
    from mrta_msgs_py.qos import CLOCK
    from mrta_ros.runtime.common import create_subscription, spin, use_sim_time

    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    sim = rclpy.create_node("fleet_sim", context=ctx)
    node = rclpy.create_node("planner", context=ctx)
    stop = threading.Event()
    spinner = None
    try:
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        clock_pub = sim.create_publisher(Clock, "/clock", CLOCK)
        rec_pub = sim.create_publisher(String, "/mrta_test/clock_probe", qos)
        use_sim_time(node, wake=False)
        seen = []
        create_subscription(node, String, "/mrta_test/clock_probe",
                            lambda m: seen.append(node.get_clock().now().nanoseconds), qos)
        node.qos_watch._timer.cancel()  # its 2 s poll is a callback too: it would take the /clock
        waitables = len(list(node.waitables))  # the /clock subscription's two QoS event handlers among them
        spinner = threading.Thread(target=spin, args=(node, stop), daemon=True)
        spinner.start()
        wait_for(lambda: clock_pub.get_subscription_count() >= 1 and rec_pub.get_subscription_count() >= 1,
                 60, "the node's /clock and probe subscriptions to match")
        assert node.mrta_clock_sub is not None  # spin took it out of the wait set
        # with its QoS event handlers: left in the wait set, an untaken /clock sample made every
        # wait return at once (a busy loop)
        assert list(node.mrta_clock_sub.event_handlers) == []
        assert len(list(node.waitables)) == waitables - 2
        for k, stamp_s in enumerate((5.0, 7.0)):
            clock_pub.publish(convert.clock(stamp_s))
            time.sleep(1.0)
            assert node.get_clock().now().nanoseconds == (0 if k == 0 else 5_000_000_000), \
                "a /clock message alone ran a callback"
            rec_pub.publish(String(data="probe"))
            wait_for(lambda k=k: len(seen) > k, 30, "the probe record")
            assert seen[k] == int(stamp_s * 1e9)
        assert node.get_parameter("use_sim_time").value is True
        stop.set()
        spinner.join(10)
        node.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, False)])
        stop.clear()
        spinner = threading.Thread(target=spin, args=(node, stop), daemon=True)
        spinner.start()
        rec_pub.publish(String(data="probe"))
        wait_for(lambda: len(seen) > 2, 30, "the probe record after use_sim_time false")
        assert node.mrta_clock_sub is None
        assert seen[2] > 1_000_000_000 * 1_000_000_000  # system time (ns since 1970), not 7 s
    finally:
        stop.set()
        if spinner is not None:
            spinner.join(10)
        node.destroy_node()
        sim.destroy_node()
        rclpy.try_shutdown(context=ctx)
