"""A watcher the namespace test (test_ros_netns.py) runs inside one network namespace, where the
test process itself cannot reach DDS: it reports through files in ``out_dir``.

    python netns_monitor.py OUT_DIR TIMEOUT_S

* ``recorder_seen``: written once a subscriber of /mrta/fleet_state (the recorder, in another
  namespace) is discovered, so the test starts the graph only when the recording is complete;
* ``progress.json``: the latest /mrta/metrics values (replaced atomically on each message);
* ``summary.json``: the final /mrta/summary record; then the script exits 0 (1 on timeout).
"""
import json
import os
import sys
import time

import rclpy
from std_msgs.msg import String

from mrta_msgs_py import topics
from mrta_msgs_py.convert import metrics_values
from mrta_msgs_py.records import decode


def _write(path, doc):
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(doc, f)
    os.replace(tmp, path)


def main(out_dir: str, timeout_s: float) -> int:
    rclpy.init()
    node = rclpy.create_node("netns_monitor")
    spec = topics.TOPICS
    done = {}

    def on_summary(msg):
        rec = decode("summary", msg.data)
        if rec.get("final"):
            done["summary"] = rec

    def on_metrics(msg):
        try:
            _write(os.path.join(out_dir, "progress.json"), {"t_wall": time.time(), **metrics_values(msg, "mrta")})
        except KeyError:
            pass

    node.create_subscription(String, topics.SUMMARY, on_summary, spec[topics.SUMMARY].qos)
    node.create_subscription(topics.msg_class(spec[topics.METRICS].msg_type), topics.METRICS, on_metrics,
                             spec[topics.METRICS].qos)
    deadline = time.monotonic() + timeout_s
    seen = False
    try:
        while "summary" not in done and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
            if not seen and node.count_subscribers(topics.FLEET_STATE) >= 1:
                seen = True
                _write(os.path.join(out_dir, "recorder_seen"), {"t_wall": time.time()})
        if "summary" in done:
            _write(os.path.join(out_dir, "summary.json"), done["summary"])
            return 0
        return 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], float(sys.argv[2])))
