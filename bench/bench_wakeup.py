"""CPU time of one executor wake-up against what the node has (session 11, docs/scale.md "s11-arch").

    flock /tmp/mrta-dds.lock env ROS_DOMAIN_ID=<yours> ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_LOG_DIR=<dir> \\
        nice -n 5 .venv/bin/python bench/bench_wakeup.py [--spins 3000] [--rounds 3]

(rclpy nodes: run it under the DDS lock.) Each case is one node in this process with a timer of
period 0, so every ``spin_once`` of the executor runs exactly one callback (the timer is always
ready, so the wait that rclpy's guard condition triggers after each callback is not an empty
one); the figure is the main thread's CPU time (``time.thread_time``) per ``spin_once``, the
minimum over ``--rounds`` interleaved rounds (the machine's other load only adds). Cases: a
node as rclpy makes it (6 parameter services and the type-description service, the QoS event
handlers dropped as ``runtime.common.run_nodes`` does), without the type-description service,
without the parameter services, with neither, and with 3 more timers; then the stock executor
against the EventsExecutor on the default node. It measures the executor's per-wake-up cost
and what each kind of entity adds to it, not any node's work.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spins", type=int, default=3000, help="timed spin_once calls per case and round")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter

    from mrta_ros.runtime.common import drop_event_handlers

    rclpy.init()
    no_td = [Parameter("start_type_description_service", value=False)]

    def node(name, extra_timers=0, **kw):
        n = rclpy.create_node(name, **kw)
        drop_event_handlers(n)
        for _ in range(extra_timers):
            n.create_timer(100.0, lambda: None)
        return n

    cases = {
        "stock: default node (6 parameter + 1 type-description services)": (SingleThreadedExecutor, lambda: node("a")),
        "stock: no type-description service (6 services)": (SingleThreadedExecutor,
                                                             lambda: node("b", parameter_overrides=no_td)),
        "stock: no parameter services (1 service)": (SingleThreadedExecutor,
                                                     lambda: node("c", start_parameter_services=False)),
        "stock: no services": (SingleThreadedExecutor,
                               lambda: node("d", start_parameter_services=False, parameter_overrides=no_td)),
        "stock: default node + 3 timers": (SingleThreadedExecutor, lambda: node("e", extra_timers=3)),
        "events: default node": (EventsExecutor, lambda: node("f")),
    }
    res: dict = {k: [] for k in cases}
    for _ in range(args.rounds):
        for label, (executor_class, make) in cases.items():
            n = make()
            ex = executor_class()
            ex.add_node(n)
            n.create_timer(0.0, lambda: None)
            for _ in range(200):  # warm up
                ex.spin_once(timeout_sec=0.25)
            c0 = time.thread_time()
            for _ in range(args.spins):
                ex.spin_once(timeout_sec=0.25)
            res[label].append((time.thread_time() - c0) / args.spins * 1e6)
            ex.remove_node(n)
            ex.shutdown()
            n.destroy_node()
    for label, v in res.items():
        print(f"{min(v):7.1f} us CPU per spin_once (rounds: {', '.join(f'{x:.1f}' for x in v)})  {label}")
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
