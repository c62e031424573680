"""task_buffer node: the single owner of task state (buffer, look-ahead, epochs, commits).

Hosts a ``DispatchEnv`` (open-ended) whose fleet is a ``RemoteFleet`` built
from the fleet_sim's /mrta/fleet_state, and runs ``protocol.buffer_session.BufferSession``,
the handshake of docs/architecture.md:

- fleet_state (answering what was asked) -> ``env.poll()``: an epoch ->
  /mrta/lookahead; a time -> (lockstep) /mrta/step_done ``until``; nothing
  left -> ``finish``; the done state -> /mrta/summary (latched);
- the executor's complete /mrta/selection -> validated, ``env.commit`` ->
  /mrta/assignments ``{seq, ...}``; a charging stop -> /mrta/fleet_commands ``charge``;
- /mrta/task_requests -> schema, finite, on the floor, new id -> accepted
  (``env.add_task``) or an error record and a ``rejected`` event;
- task life-cycle events on /mrta/task_events, running figures on /mrta/metrics
  (both held while an epoch is open, at most HOLD_MAX_S: ``protocol.holdback.HoldBack``).

- /mrta/fleet_commands without seq (fail / recover / add / remove) and
  /mrta/cancel -> scheduled as faults in the env's plan (with ``inject``, the
  ``--inject`` plan); each is applied at its time by ordering the fleet
  (fleet_command with seq) and requeueing what the fleet gives back.

Crash safety: with ``store`` (a sqlite file, ``store.TaskStore``) every
accepted task and state change is committed before the outputs that announce
it are published. Restarted on a non-empty store, the node asks the simulator
for its whole task history (step_done ``resync``) and rebuilds its state from
the store and that answer (``BufferSession.resume``). A restarted simulator
(new ``boot``) is restored from the latest fleet snapshot.

An unanswered request is repeated after ``retry_s``, counted from the moment it
was actually sent: a record that waits for its subscribers to match (a node still
starting) is not repeated, so a slow start-up never puts two copies of one request
(or look-ahead) on the wire.

Every summary it publishes carries ``task_events``: how many task-event records
this run published before it (kept in the store across a restart), so that a
recorder can tell when it holds them all. Two figures have one source each:
``rejected_inputs`` is the number of records on /mrta/errors (every node's: the
node counts other nodes' on its subscription, its own as it publishes them), and
``restarts`` the node restarts of the run: every node incarnation replaced (a new endpoint
GID of a node already seen in the ROS graph: planner, executor, recorder, markers, the Nav2
stand-in; ``PEERS``; a new ``boot`` of the fleet node in its fleet states), plus its own
restarts (kept in the store). The dispatcher's
``--json`` reports this figure as it is; its supervisor keeps no count of its own beyond
``--max-restarts``.

Parameters: scenario (path; '' = requests only, robots taken from the first
fleet state), model_config ('' = shipped), lockstep, expect_requests,
idle_advance_s, retry_s, metrics_period_s, inject (fault plan), store,
wait_for_recorder (every record this node publishes waits until the recorder has subscribed
to it as well: the dispatcher sets it with ``--record`` on every node, so the bag holds the
whole run; a look-ahead held means time stands. Events alone were not enough: a recorder in
another network namespace, discovered late, missed the first 66 deliveries' assignments).
lookahead_buffer (lookaheads also carry the plan policy's view: the tasks behind the LA, dock reservations,
unstarted commitments; mrta-dispatcher sets it for --policy plan). fleet_node (the
name of the node driving the fleet: fleet_sim, or fleet_adapter under ``--fleet nav2``).
Each request waits for the node it is for (look-ahead: planner and executor; orders and
step requests: the fleet_node), by node name.
"""
from __future__ import annotations

from rclpy.node import Node
from std_msgs.msg import String

from mrta_msgs_py import topics
from mrta_msgs_py.convert import metrics_array
from mrta_msgs_py.qos import STATE
from mrta_msgs_py.records import task_request_tasks
from mrta_ros.core.config import load_model_config
from mrta_ros.core.env import DispatchEnv, parse_faults
from mrta_ros.core.scenario import load_scenario
from mrta_ros.protocol.buffer_session import BufferSession
from mrta_ros.protocol.codec import scenario_from_fleet_state
from mrta_ros.protocol.delta import FleetStateDecoder
from mrta_ros.protocol.holdback import HoldBack
from mrta_ros.protocol.remote_fleet import RemoteFleet
from mrta_ros.protocol.store import StoreError, TaskStore, persist_outputs
from mrta_ros.runtime.common import (
    ErrorReporter,
    RecordPublisher,
    create_publisher,
    create_subscription,
    record_subscription,
    run_node,
    steady_timer,
    use_sim_time,
)
from mrta_ros.runtime.params import declare_parameters, watch_parameters

_EXPECTS_REPLY = ("lookahead", "assignment", "fleet_command", "step_done")
#: How the task buffer sees each node's incarnation in the ROS graph: node -> (endpoint kind,
#: topic); a new endpoint GID is a new incarnation. The fleet node (``fleet_node``) is not
#: among them: its incarnations are the ``boot`` ids of its fleet states, which come with the
#: records themselves (the graph's node names lag behind them: a fleet_sim restarted 1.8 s
#: before the final summary was not yet in it). fleet_sim by its /clock when it is not the
#: fleet node (the Nav2 stand-in under ``--fleet nav2``).
PEERS = {"planner": ("publisher", topics.PLANNER_SELECTION), "executor": ("publisher", topics.SELECTION),
         "recorder": ("subscription", topics.SUMMARY), "markers": ("publisher", topics.MARKERS)}
PEER_POLL_S = 0.5  # [s wall] how often the graph is looked at for new incarnations
HOLD_MAX_S = 0.05  # task events are held while an epoch is open, but never longer (protocol.holdback.HoldBack)
#: [s wall] the kick timer's period while the kick may have work within it (:meth:`TaskBufferNode._kick_period_s`)
KICK_S = 0.05


class TaskBufferNode(Node):
    """The single owner of task state: decodes records, calls ``BufferSession``, publishes its outputs.

    All decisions are made by the pure session (``protocol.buffer_session``); this node only
    moves records between topics and the session, holds informational outputs while an epoch
    is open (``HoldBack``) and persists them to the store. Parameters:
    ``runtime.params.NODE_PARAMETERS["task_buffer"]``.
    """

    def __init__(self, **node_kwargs):  # node_kwargs: rclpy Node options (cli_args in composed mode)
        super().__init__("task_buffer", **node_kwargs)
        self.params = declare_parameters(self, "task_buffer")
        use_sim_time(self, wake=False)  # reads no clock: its times are the records' stamps
        self.scenario_path = self.params["scenario"]
        self.cfg = load_model_config(self.params["model_config"] or None)
        self.lockstep = self.params["lockstep"]
        self.expect_requests = self.params["expect_requests"]
        self.idle_advance_s = self.params["idle_advance_s"]
        self.lookahead_buffer = self.params["lookahead_buffer"]  # the plan policy's view
        self.retry_s = self.params["retry_s"]
        metrics_period_s = self.params["metrics_period_s"]
        inject = self.params["inject"]
        try:
            self.faults = parse_faults(inject) if inject else []
        except ValueError as exc:
            raise ValueError(f"task_buffer: parameter 'inject': {exc}") from None
        recorder = ("recorder",) if self.params["wait_for_recorder"] else ()
        fleet = self.params["fleet_node"].strip()
        if not fleet:
            raise ValueError("task_buffer: parameter 'fleet_node' (the node driving the fleet) must not be empty")
        self.fleet_node = fleet
        self.peers = dict(PEERS, **({"fleet_sim": ("publisher", topics.CLOCK)} if fleet != "fleet_sim" else {}))
        self.errors = ErrorReporter(self, "task_buffer", wait_for=recorder)
        self.errors.on_report = self._count_error
        self.pubs = {
            "lookahead": RecordPublisher(self, topics.LOOKAHEAD, wait_for=("planner", "executor") + recorder),
            "assignment": RecordPublisher(self, topics.ASSIGNMENTS, wait_for=(fleet,) + recorder),
            "fleet_command": RecordPublisher(self, topics.FLEET_COMMANDS, wait_for=(fleet,) + recorder),
            "step_done": RecordPublisher(self, topics.STEP_DONE, wait_for=(fleet,) + recorder),
            "task_event": RecordPublisher(self, topics.TASK_EVENTS, wait_for=recorder),
            "summary": RecordPublisher(self, topics.SUMMARY, wait_for=recorder, on_send=self._current_restarts),
            "error": self.errors.pub,
        }
        self.metrics_pub = create_publisher(self, topics.msg_class(topics.TOPICS[topics.METRICS].msg_type),
                                            topics.METRICS, STATE)
        self.session = None
        self.hold = HoldBack(HOLD_MAX_S)
        self._metrics_due = False
        self._last_reply = []
        self.fs_decoder = FleetStateDecoder()
        self._last_reply_wall = -1e9
        self._pending_tasks = []
        self._pending_inputs = []  # commands / cancels before the world is known
        store_path = self.params["store"]
        try:
            self.store = TaskStore(store_path) if store_path else None
        except StoreError as exc:
            raise ValueError(f"parameter 'store': {exc}") from None
        self.resuming = self.store is not None and not self.store.is_empty
        self._written: dict = {}
        meta = self.store.all_meta() if self.resuming else {}
        #: task-event records published in this run (all incarnations: kept in the store)
        self.events_published = int(meta.get("events_published", 0))
        #: records seen on /mrta/errors (the summary's rejected_inputs)
        self.error_records = int(meta.get("error_records", 0))
        #: endpoint GIDs seen per peer node (a new one = a restart), and our own restarts
        self.incarnations = {k: list(v) for k, v in meta.get("incarnations", {}).items()}
        self.own_restarts = int(meta.get("own_restarts", -1)) + 1 if self.resuming else 0
        if self.store is not None:
            self.store.set_meta("own_restarts", self.own_restarts)
        if self.resuming:
            self.get_logger().warning(f"task_buffer: resuming from the store {store_path} "
                                      f"({len(self.store.tasks())} tasks recorded)")
        elif self.scenario_path:
            self._start(load_scenario(self.scenario_path))
        self.state_sub = record_subscription(self, topics.FLEET_STATE, self.on_fleet_state, self.errors,
                                             stamp=self._now)
        self.sel_sub = record_subscription(self, topics.SELECTION, self.on_selection, self.errors,
                                           stamp=self._now)
        self.req_sub = record_subscription(self, topics.TASK_REQUESTS, self.on_request, self.errors,
                                           stamp=self._now)
        self.cmd_sub = record_subscription(self, topics.FLEET_COMMANDS, self.on_command, self.errors,
                                           stamp=self._now)
        self.cancel_sub = record_subscription(self, topics.CANCEL, self.on_cancel, self.errors,
                                              stamp=self._now)
        self.errors_sub = create_subscription(self, String, topics.ERRORS, self.on_error_record,
                                              topics.TOPICS[topics.ERRORS].qos)
        self.peer_timer = steady_timer(self, PEER_POLL_S, self.observe_peers)
        self.kick_timer = steady_timer(self, KICK_S, self._kicked)
        self._arm_kick(replied=False)
        self.metrics_timer = steady_timer(self, metrics_period_s, self.publish_metrics)
        self._last_metrics = None
        watch_parameters(self, "task_buffer", self._apply_parameter)
        self.get_logger().info(f"task_buffer: {'lockstep' if self.lockstep else 'real time'}, scenario "
                               f"{self.scenario_path or '(requests only)'}")

    # --- setup -----------------------------------------------------------------------
    def _start(self, scenario) -> None:
        env = DispatchEnv(scenario, self.cfg, fleet=RemoteFleet, motion="lqr_apf", faults=self.faults)
        self.session = BufferSession(env, lockstep=self.lockstep, expect_requests=self.expect_requests,
                                     idle_advance_s=self.idle_advance_s, wall=self._wall,
                                     plan_view=self.lookahead_buffer,
                                     keyframe_every=int(self.params["keyframe_every"]),
                                     behind_max=int(self.params["lookahead_behind_max"]))
        if self.store is not None:
            s = env.scenario
            with self.store.transaction():
                self.store.add_tasks(zip(s.task_ids, s.task_origin.tolist(), s.task_dest.tolist(),
                                         s.task_arrival.tolist(), strict=True), replayed=True)
                self.store.set_meta("scenario_name", s.name)
        self._emit(self.session.sync_request())

    def _resume(self, rec: dict) -> None:
        st = self.store
        self.session, out = BufferSession.resume(
            rec, st.tasks(), st.all_meta(), self.cfg, faults=self.faults, lockstep=self.lockstep,
            expect_requests=self.expect_requests, idle_advance_s=self.idle_advance_s, wall=self._wall)
        self.resuming = False
        env = self.session.env
        self.get_logger().warning(
            f"task_buffer: resumed at t={env.now:.3f} s: {len(env.buffer)} waiting, "
            f"{int(sum(env.robot_of >= 0))} with the fleet, order seq {self.session.order_seq}, "
            f"epoch {self.session.epoch}")
        self._emit(out)
        tasks, self._pending_tasks = self._pending_tasks, []
        for t, raw in tasks:
            self._emit(self.session.on_tasks(t, raw))
        self._emit(self.session.turn())

    def _apply_parameter(self, name: str, value) -> None:
        """A live set: retry_s, idle_advance_s (runtime.params.NODE_SPECS["task_buffer"])."""
        setattr(self, name, float(value))
        if name == "idle_advance_s" and self.session is not None:
            self.session.idle_advance_s = float(value)

    def _wall(self) -> float:
        import time

        return time.perf_counter()

    def _now(self) -> float:
        return self.session.env.now if self.session is not None else 0.0

    def _emit(self, outputs) -> None:
        outputs = list(outputs)
        if self.store is not None and self.session is not None and outputs:
            try:
                persist_outputs(self.store, self.session, outputs, self._written)  # durable before announced
            except KeyError as exc:
                self.get_logger().error(f"store: {exc}")
            n_events = sum(1 for kind, _ in outputs if kind == "task_event")
            if n_events:  # announced: published now or, held back, soon
                announced = self._written.get("events_published", self.events_published) + n_events
                self._written["events_published"] = announced
                self.store.set_meta("events_published", announced)
        replies = []
        # What another node waits on (lookahead, assignment, ...) goes out first; the rest
        # (task events, errors, summary) after it. Each topic keeps its own order.
        outputs.sort(key=lambda out: out[0] not in _EXPECTS_REPLY)
        # While a decision is in flight, task events and summaries are held back (HoldBack).
        for kind, rec in self.hold.route(outputs, deciding=self._deciding(), now=self._wall()):
            if kind == "log":
                self.get_logger().info(rec)
                continue
            self._publish(kind, rec)
            if kind in _EXPECTS_REPLY:
                replies.append((kind, rec))
        if self._metrics_due and not self._deciding():
            self.publish_metrics()
        if replies:
            self._last_reply = replies
            self._last_reply_wall = self._wall()
        self._arm_kick(replied=bool(replies))

    def _kick_period_s(self) -> float:
        """[s wall] The kick timer's period: ``KICK_S`` while :meth:`on_kick` may have work within
        it (no world yet: it asks for a fleet state; real time, or requests expected: it polls the
        env; task events held back: they go out ``HOLD_MAX_S`` after the first at most; a reply
        still waiting for its subscribers: the wait for its answer starts when it goes out).
        Otherwise, in lockstep, the kick's only work is to repeat a reply unanswered for
        ``retry_s``, so the period is ``retry_s`` and the timer restarts at each reply
        (:meth:`_arm_kick`): the repeat comes ``retry_s`` after the reply, as with a ``KICK_S``
        poll (which came up to ``KICK_S`` later), without waking the node 20 times a second
        (docs/scale.md, session 11)."""
        s = self.session
        if s is None or not self.lockstep or s.expect_requests or self.hold.held:
            return KICK_S
        if any(self.pubs[kind].holding for kind, _ in self._last_reply):
            return KICK_S
        return max(KICK_S, self.retry_s)

    def _arm_kick(self, replied: bool) -> None:
        """Give the kick timer the period :meth:`_kick_period_s` asks for (restarted when it
        changes), and restart a ``retry_s`` one at a reply (``replied``), so that it fires
        ``retry_s`` after the last reply."""
        timer = getattr(self, "kick_timer", None)
        if timer is None:  # _start from __init__, before the timer exists
            return
        period_ns = int(self._kick_period_s() * 1e9)
        if timer.timer_period_ns != period_ns:
            timer.timer_period_ns = period_ns
            timer.reset()
        elif replied and period_ns != int(KICK_S * 1e9):
            timer.reset()

    def _deciding(self) -> bool:
        return self.session is not None and self.session.open_epoch is not None

    def _publish(self, kind: str, rec: dict) -> None:
        if kind == "task_event":
            self.events_published += 1
        elif kind == "error":
            self._count_error()
        elif kind == "summary":
            rec = dict(rec, task_events=self.events_published, rejected_inputs=self.error_records)
        self.pubs[kind].publish(rec)
        if kind == "error":
            self.get_logger().warning(f"[task_buffer] {rec['reason']}")
        elif kind == "summary" and rec.get("final"):
            self.get_logger().info(f"summary: cost {rec['cost']:.3f}, delivered {rec['delivered']}, "
                                   f"decisions {rec['decisions']}")
            self._last_metrics = None  # the final figures always go out on /mrta/metrics too
            self.publish_metrics()

    # --- callbacks -------------------------------------------------------------------
    def on_fleet_state(self, rec: dict, text: str) -> None:
        full = self.fs_decoder.apply(rec)  # keyframes and deltas (protocol.delta)
        if full is None:  # a lost delta: the repeat of our request (retry_s) is a keyframe
            self.get_logger().warning(self.fs_decoder.reason)
            return
        rec = full
        if rec.get("boot") is not None:
            self._note_incarnation(self.fleet_node, str(rec["boot"]))
        if self.resuming:
            if rec.get("history"):
                self._resume(rec)
            return
        if self.session is None:
            self._start(scenario_from_fleet_state(rec))
            tasks, self._pending_tasks = self._pending_tasks, []
            for t, raw in tasks:
                self._emit(self.session.on_tasks(t, raw))
            inputs, self._pending_inputs = self._pending_inputs, []
            for fn, r, raw in inputs:
                self._emit(getattr(self.session, fn)(r, raw))
        try:
            self._emit(self.session.on_fleet_state(rec))
        except ValueError as exc:
            self.errors(f"fleet_state seq {rec.get('seq')}: {exc}", text[:200], self._now())

    def on_selection(self, rec: dict, text: str) -> None:
        if self.session is not None:
            self._emit(self.session.on_selection(rec, text))

    def on_request(self, rec: dict, text: str) -> None:
        tasks = task_request_tasks(rec, default_arrival_s=max(0.0, self._now()))
        if self.session is None:
            self._pending_tasks.append((tasks, text))
            return
        self._emit(self.session.on_tasks(tasks, text))

    def on_command(self, rec: dict, text: str) -> None:
        if self.session is None:
            if "seq" not in rec:
                self._pending_inputs.append(("on_command", rec, text))
            return
        self._emit(self.session.on_command(rec, text))

    def on_cancel(self, rec: dict, text: str) -> None:
        if self.session is None:
            self._pending_inputs.append(("on_cancel", rec, text))
            return
        self._emit(self.session.on_cancel(rec, text))

    def on_kick(self) -> None:
        if self.hold.due(self._wall()):
            self._release_held()
        s = self.session
        if s is None:  # requests only / resuming: the world comes with a fleet state, so ask for one
            if self.pubs["step_done"].holding:
                self._last_reply_wall = self._wall()
                return
            if self._wall() - self._last_reply_wall > (self.retry_s if self._last_reply_wall > 0 else 0.2):
                self._last_reply_wall = self._wall()
                req = {"stamp": 0.0, "node": "task_buffer", "epoch": 0}
                if self.resuming:
                    req["resync"] = True
                self.pubs["step_done"].publish(req)
            return
        if s.busy:
            if any(self.pubs[kind].holding for kind, _ in self._last_reply):
                self._last_reply_wall = self._wall()  # not sent yet: the wait starts when it is
                return
            if self._last_reply and self._wall() - self._last_reply_wall > self.retry_s:
                self.get_logger().info(f"no answer in {self.retry_s} s: repeating {[k for k, _ in self._last_reply]}")
                # a lookahead is repeated as a keyframe: a receiver that lost a delta, or
                # joined late, has every robot again (protocol.delta)
                self._emit([("lookahead", s.lookahead_keyframe()) if kind == "lookahead" and s.open_epoch is not None
                            else (kind, rec) for kind, rec in self._last_reply])
            return
        if not self.lockstep or s.expect_requests:
            self._emit(s.idle_kick())

    def _kicked(self) -> None:
        """The kick timer's callback: :meth:`on_kick`, then the timer's period for what is left."""
        self.on_kick()
        self._arm_kick(replied=False)

    def on_shutdown(self) -> None:
        """On a clean stop (``common.run_node``, context still valid): publish the task events
        and summaries held back for an epoch still open, so a subscriber sees every event."""
        self._release_held()

    def _release_held(self) -> None:
        for kind, rec in self.hold.release():
            self._publish(kind, rec)

    def on_error_record(self, msg) -> None:
        """Every record on /mrta/errors is one rejected input: another node's are counted here,
        ours when we publish them (:meth:`_count_error`, so that a summary right after an error
        counts it)."""
        import json

        try:
            source = json.loads(msg.data).get("source")
        except (ValueError, AttributeError):
            source = None
        if source != "task_buffer":
            self._count_error()

    def _count_error(self) -> None:
        self.error_records += 1
        if self.store is not None:
            self.store.set_meta("error_records", self.error_records)

    def _current_restarts(self, rec: dict) -> dict:
        """The summary as it goes out (held for the recorder, maybe restarted meanwhile):
        ``restarts`` counted then."""
        self.observe_peers()
        return dict(rec, restarts=self.restarts)

    @property
    def restarts(self) -> int:
        """Node restarts in this run (the summary's ``restarts``): ours, and every peer's new
        incarnation."""
        return self.own_restarts + sum(max(0, len(g) - 1) for g in self.incarnations.values())

    def observe_peers(self) -> None:
        """Note the endpoint GID of each peer node (``PEERS``); a GID not seen before, from a
        node already seen, is a restart of that node."""
        for name, (kind, topic) in self.peers.items():
            infos = (self.get_publishers_info_by_topic(topic) if kind == "publisher"
                     else self.get_subscriptions_info_by_topic(topic))
            for info in infos:
                if info.node_name == name:
                    self._note_incarnation(name, bytes(info.endpoint_gid).hex())

    def _note_incarnation(self, name: str, key: str) -> None:
        """``key`` (an endpoint GID, a fleet boot) not seen before from ``name``: a new
        incarnation; after the first, a restart. Kept in the store."""
        seen = self.incarnations.setdefault(name, [])
        if key in seen:
            return
        seen.append(key)
        if len(seen) > 1:
            self.get_logger().warning(f"[{name}] restarted (incarnation {len(seen)})")
        if self.store is not None:
            self.store.set_meta("incarnations", self.incarnations)

    def publish_metrics(self) -> None:
        if self.session is None:
            return
        self._metrics_due = self._deciding()
        if self._metrics_due:
            return  # when the epoch closes (_emit)
        values = self.session.metrics()
        if values == self._last_metrics:
            return
        self._last_metrics = values
        self.metrics_pub.publish(metrics_array(values, max(0.0, self._now()), name="mrta"))


def main(argv=None) -> int:
    return run_node(TaskBufferNode, argv, name="task_buffer")


if __name__ == "__main__":
    raise SystemExit(main())
