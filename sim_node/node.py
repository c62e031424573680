"""fleet_sim node: the LQR + APF fleet (``sim_node.fleet.SimFleet``) on the ROS graph.

The thin rclpy wrapper around ``sim_node.session.SimSession``:

- lockstep: time moves only when the task_buffer asks (/mrta/step_done
  ``until`` / ``finish`` / neither = send the state); every answer is one
  /mrta/fleet_state;
- real time: a wall timer advances the simulation by ``rtf`` x the wall time
  elapsed (``rtf`` 0 = as fast as possible, in chunks of ``max_chunk_wall_s``),
  publishing a state at every event (a robot idle or starting a task) and
  every ``state_period_s`` [s wall];
- /mrta/assignments and /mrta/fleet_commands with a seq (the task buffer's
  orders: charge, fail / recover / add / remove / withdraw, restore) are applied
  once each, in seq order, and echoed by a state with ``applied`` = seq; a fault
  order's echo carries the fleet's ``answer`` (the tasks it gives back).
  Commands without seq are requests for the task buffer and are ignored here;
- every state carries ``boot`` (this process's incarnation), so a task buffer
  notices a restarted simulator and restores it (``restore``; in real time with the
  work under way, which it continues); a real-time simulator publishes a state as
  soon as the task buffer subscribes, unasked; a ``resync`` step request is answered
  with the whole task history.

Also publishes /fleet/poses, /fleet/<id>/odom, /fleet/<id>/battery (at most
every ``publish_period_s`` of sim time, each only while it has a subscriber) and
/clock (with every state whose time differs from the last one sent); with
``robot_namespaces`` also the same odometry and battery as /<id>/odom and /<id>/battery_state
(``topics.ROBOT_NS_TOPICS``, Nav2's per-robot layout). Odometry frames follow REP 105:
``<id>/odom`` -> ``<id>/base_link``.
With ``wait_for_recorder`` (the dispatcher sets it with ``--record``) time stands until the
recorder has subscribed to every topic this node publishes: requests that come earlier wait
(in order) and the first fleet_state is held, so the bag has the odometry from t=0 (a short
lockstep run under load was once over before the recorder's odometry subscriptions had been
discovered: a bag without /fleet/<id>/odom).
Parameters: scenario (robots and docks; required), model_config, lockstep,
rtf, state_period_s, publish_period_s, frame_id (of /fleet/poses), robot_namespaces, wait_for_recorder, interface
(``direct``, or ``nav2``: the robots speak Nav2's per-robot topics instead, see
``sim_node/nav2_iface.py``).
"""
from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node, NodeNameNonExistentError

from mrta_msgs_py import topics
from mrta_msgs_py.convert import battery_state, clock, odometry, poses_to_pose_array
from mrta_msgs_py.records import encode_built
from mrta_ros.core.config import load_model_config
from mrta_ros.core.scenario import load_scenario
from mrta_ros.protocol.delta import FleetStateEncoder
from mrta_ros.runtime.common import (
    ErrorReporter,
    RecordPublisher,
    create_publisher,
    record_subscription,
    run_node,
    steady_timer,
    use_sim_time,
)
from mrta_ros.runtime.params import declare_parameters, watch_parameters

from .fleet import CHARGING, SimFleet
from .session import SimSession

#: [s wall] how often fleet_sim asks DDS which /fleet/<id>/{odom,battery} have a subscriber
#: (a new subscriber gets its robot's messages from the next pose publish after that).
SUBSCRIBERS_RECHECK_S = 0.5


class FleetSimNode(Node):
    """The simulated fleet on the graph: orders in, /mrta/fleet_state and /fleet/* out.

    Decodes the task buffer's records, calls the pure ``SimSession`` and publishes the
    states it returns, plus poses / odometry / battery for visualisation. Parameters:
    ``runtime.params.NODE_PARAMETERS["fleet_sim"]``.
    """

    def __init__(self):
        super().__init__("fleet_sim")
        use_sim_time(self)  # its clock is the /clock it publishes itself, as with any simulator
        self.params = declare_parameters(self, "fleet_sim")
        self.nav2 = None
        interface = self.params["interface"]
        if interface not in ("direct", "nav2"):
            raise ValueError(f"fleet_sim: parameter 'interface' must be 'direct' or 'nav2', got {interface!r}")
        if interface == "nav2" and self.params["robot_namespaces"]:
            raise ValueError("fleet_sim: parameter 'robot_namespaces' is for interface direct; with interface "
                             "nav2 the robots already publish <ns>/odom and <ns>/battery_state")
        if interface == "nav2":  # robots that speak Nav2's per-robot topics (sim_node/nav2_iface.py)
            from .nav2_iface import Nav2Wire

            self.nav2 = Nav2Wire(self, self.params)
            return
        path = self.params["scenario"]
        if not path:
            raise ValueError("fleet_sim: parameter 'scenario' (robots and docks) is required")
        self.cfg = load_model_config(self.params["model_config"] or None)
        self.lockstep = self.params["lockstep"]
        self.rtf = float(self.params["rtf"])
        self.state_period_s = float(self.params["state_period_s"])
        self.publish_period_s = float(self.params["publish_period_s"])
        self.max_chunk_wall_s = float(self.params["max_chunk_wall_s"])
        self.frame_id = self.params["frame_id"]
        self.robot_namespaces = bool(self.params["robot_namespaces"])
        watch_parameters(self, "fleet_sim", self._apply_parameter)  # rtf and the periods, live
        sc = load_scenario(path)
        self.session = SimSession(SimFleet(sc, self.cfg), sc.robot_ids, sc.task_ids, lockstep=self.lockstep)
        self.robot_ids = list(sc.robot_ids)
        self.errors = ErrorReporter(self, "fleet_sim")
        self.wait_for_recorder = bool(self.params["wait_for_recorder"])
        # encode_built: the same text as records.encode without re-validating the states this
        # node builds itself (its docstring: tests validate every one; the receivers do too)
        self.state_pub = RecordPublisher(self, topics.FLEET_STATE, encoder=encode_built,
                                         wait_for=("task_buffer",) + (("recorder",) if self.wait_for_recorder else ()))
        msg = topics.msg_class
        spec = topics.TOPICS
        self.clock_pub = create_publisher(self, msg(spec[topics.CLOCK].msg_type), topics.CLOCK, spec[topics.CLOCK].qos)
        self.poses_pub = create_publisher(self, msg(spec[topics.POSES].msg_type), topics.POSES, spec[topics.POSES].qos)
        self.odom_pubs, self.battery_pubs = [], []
        self.ns_odom_pubs, self.ns_battery_pubs = [], []
        self._odom_named, self._battery_named = [], []  # per robot [(publisher, topic name)]: _listened
        self._robot_publishers()
        self._last_pose_t = -np.inf
        #: [s sim] the last time sent on /clock. In lockstep half the states (the answers to
        #: assignments) repeat the time of the one before; every node of the graph (use_sim_time)
        #: woke for each of those /clock messages (1000 robots x 300 tasks: 613 -> 311 per node).
        self._clock_s = None
        self._listened_cache = None  # (wall s, robots, [(j, odom pubs, battery pubs)]): ``_listened``
        self.subs = [
            record_subscription(self, topics.STEP_DONE, self.on_step, self.errors, stamp=self._now),
            record_subscription(self, topics.ASSIGNMENTS, self.on_assignment, self.errors, stamp=self._now),
            record_subscription(self, topics.FLEET_COMMANDS, self.on_command, self.errors, stamp=self._now),
        ]
        self._last_state_wall = 0.0
        # keyframes and deltas on /mrta/fleet_state (protocol.delta): a repeated answer,
        # a resync and the final state are keyframes
        self.fs_encoder = FleetStateEncoder()
        self._last_tick = time.perf_counter()
        #: requests that came before the recorder had subscribed to all our topics (wait_for_recorder)
        self._early: list = []
        self._recorder_ready = not self.wait_for_recorder
        if not self._recorder_ready:
            self._gate_timer = steady_timer(self, 0.01, self._release_early)
        self.started = self.lockstep  # real time: the clock starts with the buffer's first request
        if not self.lockstep:
            self.timer = steady_timer(self, min(self.state_period_s, 0.01), self.on_tick)
            # Real time: say who we are at once (a new boot), without waiting to be asked: a
            # restarted simulator is then restored by the task buffer, which may be waiting for
            # states and asking nothing (held until the task buffer subscribes; no /clock).
            self.state_pub.publish(self.fs_encoder.encode(self.session.state()))
        mode = "lockstep" if self.lockstep else f"real time, rtf {self.rtf or 'max'}"
        self.get_logger().info(f"fleet_sim: {len(self.robot_ids)} robots, {mode}")

    def _robot_publishers(self) -> None:
        """Odometry and battery publishers for every robot (added robots get theirs here), and
        per robot its ``[(publisher, resolved topic name)]`` for ``_listened``."""
        msg, spec = topics.msg_class, topics.TOPICS
        for rid in self.session.robot_ids[len(self.odom_pubs):]:
            self.odom_pubs.append(create_publisher(self, msg(spec[topics.ODOM_TEMPLATE].msg_type),
                                                   topics.odom_topic(rid), spec[topics.ODOM_TEMPLATE].qos))
            self.battery_pubs.append(create_publisher(self, msg(spec[topics.BATTERY_TEMPLATE].msg_type),
                                                      topics.battery_topic(rid), spec[topics.BATTERY_TEMPLATE].qos))
            if self.robot_namespaces:
                ns = topics.ROBOT_NS_TOPICS
                self.ns_odom_pubs.append(create_publisher(self, msg(ns[topics.NS_ODOM_TEMPLATE].msg_type),
                                                          topics.ns_odom_topic(rid), ns[topics.NS_ODOM_TEMPLATE].qos))
                self.ns_battery_pubs.append(create_publisher(
                    self, msg(ns[topics.NS_BATTERY_TEMPLATE].msg_type), topics.ns_battery_topic(rid),
                    ns[topics.NS_BATTERY_TEMPLATE].qos))
        ns = self.robot_namespaces
        for j in range(len(self._odom_named), len(self.odom_pubs)):
            odom = (self.odom_pubs[j], self.ns_odom_pubs[j]) if ns else (self.odom_pubs[j],)
            battery = (self.battery_pubs[j], self.ns_battery_pubs[j]) if ns else (self.battery_pubs[j],)
            self._odom_named.append([(p, p.topic_name) for p in odom])
            self._battery_named.append([(p, p.topic_name) for p in battery])
        self.robot_ids = list(self.session.robot_ids)

    def _apply_parameter(self, name: str, value) -> None:
        """A live set (runtime.params.NODE_SPECS["fleet_sim"]): rtf and the periods."""
        setattr(self, name, float(value))
        if name == "rtf":
            self.get_logger().info(f"rtf set to {self.rtf or 'max'}")

    def _now(self) -> float:
        return self.session.now

    def _publish(self, state) -> None:
        if state is None:
            return
        self.state_pub.publish(self.fs_encoder.encode(state, arrays=self.session.arrays_of(state)))
        self._last_state_wall = time.perf_counter()
        stamp = float(state["stamp"])
        if stamp != self._clock_s:  # /clock only when the time moved: a repeat says nothing new
            self._clock_s = stamp
            self.clock_pub.publish(clock(stamp))
        if stamp - self._last_pose_t >= self.publish_period_s or state.get("done"):
            self._last_pose_t = stamp
            self._publish_poses(stamp)

    def _listened(self) -> list:
        """``[(j, odom publishers, battery publishers)]`` of the robots someone listens to,
        asked of DDS at most every ``SUBSCRIBERS_RECHECK_S`` of wall time: at 1000 robots
        asking each publisher at every pose publish cost ~2000 calls per state (~4 ms).

        A publisher counts as listened to when its writer has matched a subscription
        (``get_subscription_count``, as before), asked only of the publishers whose topic some
        node of the graph subscribes to (:meth:`_subscribed_topics`: one graph query per node,
        ~0.2 ms, in place of 2005 matched-subscription counts of ~2 us each, none of which is
        non-zero unless something records or shows the per-robot topics)."""
        wall = time.perf_counter()
        cache = self._listened_cache
        if cache is None or wall - cache[0] >= SUBSCRIBERS_RECHECK_S or cache[1] != len(self.robot_ids):
            subscribed = self._subscribed_topics()
            out = []
            for j in range(len(self.robot_ids)):
                odom = [p for p, name in self._odom_named[j] if (subscribed is None or name in subscribed)
                        and p.get_subscription_count()]
                battery = [p for p, name in self._battery_named[j] if (subscribed is None or name in subscribed)
                           and p.get_subscription_count()]
                if odom or battery:
                    out.append((j, odom, battery))
            cache = self._listened_cache = (wall, len(self.robot_ids), out)
        return cache[2]

    def _subscribed_topics(self):
        """The topics any node of the graph subscribes to (``get_subscriber_names_and_types_by_node``
        for each node listed, this one included), or None (then every publisher is asked, as
        before) when the list cannot be trusted to be complete: two nodes of one name (the query
        finds one of them), or a node gone between the listing and its query."""
        nodes = self.get_node_names_and_namespaces()
        if len(set(nodes)) != len(nodes):
            return None
        out = set()
        for name, ns in nodes:
            try:
                out.update(t for t, _ in self.get_subscriber_names_and_types_by_node(name, ns))
            except NodeNameNonExistentError:
                return None
        return out

    def _publish_poses(self, stamp: float) -> None:
        f = self.session.fleet
        if len(self.session.robot_ids) != len(self.odom_pubs):
            self._robot_publishers()
        # Only topics someone listens to: they are VOLATILE, so a message without a matched
        # subscriber reaches nobody, and building one costs ~30 us (100 robots: ~6 ms per state).
        xy = f.positions
        vel = f.dyn.state[:, 2:4]
        if self.poses_pub.get_subscription_count():
            self.poses_pub.publish(poses_to_pose_array(xy, None, stamp, self.frame_id))
        charging = f.phase == CHARGING
        soc = np.clip(f.soc, 0.0, 1.0)
        for j, odom_pubs, battery_pubs in self._listened():
            rid = self.robot_ids[j]
            if odom_pubs:
                odom = odometry(rid, xy[j, 0], xy[j, 1], vel[j, 0], vel[j, 1], stamp,
                                topics.odom_frame(rid), topics.base_frame(rid))
                for p in odom_pubs:
                    p.publish(odom)
            if battery_pubs:
                battery = battery_state(soc[j], bool(charging[j]), stamp, rid)
                for p in battery_pubs:
                    p.publish(battery)

    def _guard(self, fn, rec, text):
        try:
            self._publish(fn(rec))
        except (ValueError, KeyError) as exc:
            self.errors(f"{type(exc).__name__}: {exc}", text, self._now())
            if self.session.last_state is None or "seq" in rec:
                # answer with the current state, so that the sender sees who answers (a
                # restarted simulator has a new boot) and what was applied
                self._publish(self.session.state())

    # --- the recorder gate (wait_for_recorder) ---------------------------------------
    def _recorded_publishers(self) -> list:
        pubs = [self.clock_pub, self.poses_pub, self.state_pub.pub, *self.odom_pubs, *self.battery_pubs]
        return pubs + (self.ns_odom_pubs + self.ns_battery_pubs if self.robot_namespaces else [])

    def _ready(self) -> bool:
        """True once the recorder has subscribed to every topic we publish: until then, time
        stands (requests wait in ``_early``), so the bag has the odometry from the first state
        (VOLATILE topics: what goes out before a subscription matches reaches nobody)."""
        if not self._recorder_ready:
            self._recorder_ready = all(
                p.get_subscription_count() and any(i.node_name == "recorder" for i in
                                                   self.get_subscriptions_info_by_topic(p.topic_name))
                for p in self._recorded_publishers())
        return self._recorder_ready

    def _gated(self, fn, rec: dict, text: str) -> bool:
        """Queue a request while the recorder is not ready; True if queued."""
        if self._early or not self._ready():
            self._early.append((fn, rec, text))
            return True
        return False

    def _release_early(self) -> None:
        if not self._ready():
            return
        self.destroy_timer(self._gate_timer)
        early, self._early = self._early, []
        for fn, rec, text in early:
            fn(rec, text)

    # --- callbacks -------------------------------------------------------------------
    def on_step(self, rec: dict, text: str) -> None:
        if rec["node"] != "task_buffer":
            return  # other nodes' step_done reports are for the recorder
        if self._gated(self.on_step, rec, text):
            return
        if not self.lockstep and ("until" in rec or rec.get("finish")):
            self.errors("advance / finish requests are for lockstep mode; sending the state only", text,
                        self._now())
            rec = {k: v for k, v in rec.items() if k not in ("until", "finish")}
        if not self.started:
            self.started = True
            self._last_tick = time.perf_counter()
        self._guard(self.session.on_step, rec, text)

    def on_assignment(self, rec: dict, text: str) -> None:
        if self._gated(self.on_assignment, rec, text):
            return
        self._start_clock()
        self._guard(self.session.on_assignment, rec, text)

    def on_command(self, rec: dict, text: str) -> None:
        if self._gated(self.on_command, rec, text):
            return
        if "seq" in rec:
            self._start_clock()
        n = len(self.session.robot_ids)
        self._guard(self.session.on_command, rec, text)
        if len(self.session.robot_ids) != n:
            self._robot_publishers()

    def _start_clock(self) -> None:
        if not self.started:
            self.started = True
            self._last_tick = time.perf_counter()

    def on_tick(self) -> None:
        """Real time: advance by rtf x wall time (rtf 0: as much as max_chunk_wall_s allows)."""
        if not self.started:
            return
        now_wall = time.perf_counter()
        elapsed, self._last_tick = now_wall - self._last_tick, now_wall
        s = self.session
        if self.rtf > 0:
            for state in s.run_for(self.rtf * elapsed):
                self._publish(state)
        else:
            t_end = now_wall + self.max_chunk_wall_s
            while time.perf_counter() < t_end:
                for state in s.run_for(20 * s.fleet.dt):
                    self._publish(state)
        if time.perf_counter() - self._last_state_wall >= self.state_period_s:
            self._publish(s.state())


    def on_shutdown(self) -> None:
        if self.nav2 is not None:
            self.nav2.on_shutdown()


def main(argv=None) -> int:
    return run_node(FleetSimNode, argv, name="fleet_sim")


if __name__ == "__main__":
    raise SystemExit(main())
