"""fleet_sim's per-robot odometry / battery topics over real DDS (in this process, the test's own
domain): ``FleetSimNode._listened`` lists exactly the publishers whose writer has matched a
subscription (``get_subscription_count``, the rule before), and asks only the publishers whose
topic some node of the graph subscribes to (``_subscribed_topics``), hidden nodes included."""
import pytest
from conftest import wait_for


def _exact(sim) -> list:
    """The rule without the graph filter: every publisher asked."""
    out = []
    for j in range(len(sim.robot_ids)):
        odom = [p for p in (sim.odom_pubs[j],) if p.get_subscription_count()]
        battery = [p for p in (sim.battery_pubs[j],) if p.get_subscription_count()]
        if odom or battery:
            out.append((j, odom, battery))
    return out


@pytest.mark.ros
def test_listened_lists_the_matched_publishers_and_asks_only_those_with_a_subscriber(ros_domain, tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from mrta_msgs_py import topics
    from mrta_ros.core.scenario import generate_scenario
    from sim_node.node import FleetSimNode

    sc = generate_scenario(dist="gaussian", n_tasks=3, n_robots=6, seed=1)
    path = tmp_path / "scenario.json"
    sc.save(str(path))
    rclpy.init(domain_id=ros_domain, args=["fleet_sim", "--ros-args", "-p", f"scenario:={path}",
                                            "-p", "lockstep:=true"])
    sim = FleetSimNode()
    listener = rclpy.create_node("_hidden_listener")  # hidden, as `ros2 topic echo`'s node
    ex = SingleThreadedExecutor()
    ex.add_node(sim)
    ex.add_node(listener)
    asked = []
    for pubs in (sim.odom_pubs, sim.battery_pubs):
        for p in pubs:
            count = p.get_subscription_count
            p.get_subscription_count = lambda count=count, p=p: (asked.append(p), count())[1]
    try:
        odom_spec, battery_spec = topics.TOPICS[topics.ODOM_TEMPLATE], topics.TOPICS[topics.BATTERY_TEMPLATE]
        subs = [listener.create_subscription(odom_spec.msg_class, topics.odom_topic(sc.robot_ids[2]),
                                             lambda m: None, odom_spec.qos),
                listener.create_subscription(battery_spec.msg_class, topics.battery_topic(sc.robot_ids[4]),
                                             lambda m: None, battery_spec.qos)]
        want = [(2, [sim.odom_pubs[2]], []), (4, [], [sim.battery_pubs[4]])]

        def listened():
            ex.spin_once(timeout_sec=0.05)
            sim._listened_cache = None  # ask again now
            return sim._listened()

        wait_for(lambda: listened() == want, 60, "the two subscribed publishers listed")
        assert _exact(sim) == want
        asked.clear()
        assert listened() == want
        assert sorted(map(id, asked)) == sorted([id(sim.odom_pubs[2]), id(sim.battery_pubs[4])])
        for s in subs:
            listener.destroy_subscription(s)
        wait_for(lambda: listened() == [], 60, "no publisher listed once the subscriptions are gone")
        assert _exact(sim) == []
    finally:
        ex.shutdown()
        listener.destroy_node()
        sim.destroy_node()
        rclpy.try_shutdown()
