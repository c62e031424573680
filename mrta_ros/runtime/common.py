"""What every mrta_ros node shares: record publishers/subscribers, timers, policy loading, main().

- :class:`RecordPublisher`: a std_msgs/String publisher of one JSON record kind,
  held back until the nodes it names have subscribed (messages published before
  discovery completes are dropped by DDS), then flushed in order.
- :func:`record_subscription`: decode + validate on receipt; a bad record is
  answered with an ``error`` record on /mrta/errors and the callback never sees it.
- :func:`create_publisher`, :func:`create_subscription`: a publisher / subscription without
  rclpy's default QoS-event handlers (see their docstrings: they made every executor wake-up
  slower); :class:`QosWatch` gives the incompatible-QoS warning instead, by polling the graph.
- :func:`steady_timer`: a wall-clock timer (nodes run with use_sim_time, and a
  sim-time timer would not fire while the lockstep simulator waits).
- :func:`load_policy`: ``make_policy`` with a logged fallback.
- :func:`spin`: the executor loop (rclpy's stock executor, or its EventsExecutor if parameter
  ``executor`` says ``events``), until shutdown or a stop request.
- :func:`use_sim_time` (``wake=False``), :func:`clock_in_callbacks`, :func:`sync_clock`: /clock
  time for nodes that read their clock only in their own callbacks, without a wake-up per /clock.
- :func:`run_node`: the Jazzy ``main()`` (plus ``gc.freeze()`` of the start-up heap, and
  ``process.die_with_parent``).
"""
from __future__ import annotations

import gc
import os
import sys
import threading
import time
from collections import deque

import rclpy
from rclpy.callback_groups import CallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException
from rclpy.parameter import Parameter
from rclpy.qos import QoSCompatibility, qos_check_compatible
from rclpy.signals import SignalHandlerOptions
from rclpy.time_source import TimeSource
from std_msgs.msg import String

from mrta_msgs_py import topics
from mrta_msgs_py.records import WireError, decode, encode, error_record

from .params import declare_parameters, watch_parameters
from .process import EXECUTORS, die_with_parent, stop_on_signals

__all__ = ["RecordPublisher", "record_subscription", "create_publisher", "create_subscription", "QosWatch",
           "drop_event_handlers",
           "steady_timer", "load_policy", "run_node",
           "run_nodes", "spin", "use_sim_time", "clock_in_callbacks", "sync_clock", "ErrorReporter", "STEADY"]

STEADY = Clock(clock_type=ClockType.STEADY_TIME)


def use_sim_time(node, *, wake: bool = True) -> None:
    """Switch the node to /clock time unless the parameter was set on the command line.
    Every node of the graph calls it (task_buffer, planner, executor, fleet_sim, recorder,
    the dispatcher's monitor), so ``use_sim_time`` reads true on each; their timers are
    wall-clock ones (:func:`steady_timer`), so nothing waits on /clock.

    ``wake=False``: the node reads its clock only inside callbacks made by this module
    (:func:`create_subscription`, :func:`record_subscription`, :func:`steady_timer`), so a
    /clock message need not wake it: :func:`spin` (stock executor) then takes rclpy's /clock
    subscription out of the wait set and each of those callbacks first takes the /clock waiting,
    if any (:func:`clock_in_callbacks`, :func:`sync_clock`). The clock then reads, in every such
    callback, the latest /clock the node has received, as it would with the subscription woken
    (or fresher: a woken subscription's /clock that came after the wait had returned was taken
    only at the next wake-up). Under the EventsExecutor nothing changes."""
    if not node.has_parameter("use_sim_time"):
        node.declare_parameter("use_sim_time", True)
    elif not node.get_parameter("use_sim_time").value:
        node.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, True)])
    if not wake:
        node.mrta_clock_in_callbacks = True


class _NotWaited(CallbackGroup):
    """A callback group the executors never run: an entity in it is left out of the stock
    executor's wait set (``Executor.can_execute`` is false), so its messages wake nobody."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


def clock_in_callbacks(node) -> bool:
    """Take the node's use_sim_time /clock subscription (the one rclpy's ``TimeSource`` made)
    out of the stock executor's wait set; from now on :func:`sync_clock`, at the start of each
    callback made by this module, takes the /clock waiting (a best-effort reader of depth 1:
    the latest) and gives it to the ``TimeSource`` as its own callback would. True if the node
    had such a subscription.

    Why: in lockstep every new sim time is one /clock message, and each woke every node with
    ``use_sim_time`` for a callback that only sets the clock, two rebuilds of the executor's wait
    set (rclpy triggers its guard condition after every callback) for a clock that the task
    buffer, planner, executor and the dispatcher's monitor never read (their times are the
    records' stamps):
    in a 1000-robot run 1352 of the planner's 2402 callbacks (docs/scale.md, session 11). If
    ``use_sim_time`` is set false, rclpy destroys the subscription (:func:`sync_clock` then
    stops); set true again, rclpy makes a new one, woken as usual."""
    for sub in node.subscriptions:
        if sub.topic_name == "/clock" and isinstance(getattr(sub.callback, "__self__", None), TimeSource):
            group = _NotWaited()
            group.add_entity(sub)
            sub.callback_group = group
            # Its QoS event handlers go too: left in the wait set, they made Fast DDS's wait
            # return at once for as long as a /clock sample waited untaken (the reader's status
            # condition), a busy loop (seen: the dispatcher's monitor at 100% of a core).
            _drop_handlers(node, sub)
            node.mrta_clock_sub = sub
            return True
    return False


def sync_clock(node) -> None:
    """Give the node's clock the /clock message waiting on its unwaited /clock subscription
    (:func:`clock_in_callbacks`), if any; nothing for a node whose /clock wakes it."""
    sub = getattr(node, "mrta_clock_sub", None)
    if sub is None:
        return
    try:
        with sub.handle:
            taken = sub.handle.take_message(sub.msg_type, sub.raw)
            while taken is not None:
                sub.callback(taken[0])
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
    except InvalidHandle:  # destroyed: use_sim_time was set false
        node.mrta_clock_sub = None


def _synced(node, callback):
    """``callback`` preceded by :func:`sync_clock` (a node whose /clock does not wake it)."""
    def call(*args):
        if node.mrta_clock_sub is not None:
            sync_clock(node)
        return callback(*args)

    if not hasattr(node, "mrta_clock_sub"):
        node.mrta_clock_sub = None
    return call


def create_publisher(node, msg_type, topic: str, qos):
    """``node.create_publisher`` without the default incompatible-QoS / incompatible-type
    event handlers.

    rclpy gives every publisher two such handlers, and its Python executor rebuilds its wait
    set from all of them on every wake-up (then checks each with a linear scan of the list:
    quadratic in their number). A fleet_sim with 100 robots (two publishers each) had ~400,
    and every node paid for its own on each message. A subscriber whose QoS does not match
    still gets the warning, from its own default handler (rclpy, rclcpp, ``ros2 topic echo``):
    the side that would miss the data is the one that warns. Ours are made without such a
    handler too (:func:`create_subscription`); their warning comes from a :class:`QosWatch`.
    """
    return node.create_publisher(msg_type, topic, qos,
                                 event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))


def create_subscription(node, msg_type, topic: str, callback, qos):
    """``node.create_subscription`` without the default incompatible-QoS / incompatible-type
    event handlers, the topic registered with the node's :class:`QosWatch` (made here at the
    node's first subscription), which warns of a publisher with an incompatible QoS instead.

    rclpy gives every subscription two such handlers, each a waitable that its stock executor
    enters, counts, adds to the wait set and scans on every wake-up (the task_buffer had 12 of
    them from its 6 subscriptions, and woke ~15 times per fleet state at 1000 robots:
    docs/scale.md, session 10). The default handler's only effect is a warning in the log;
    the graph poll gives the same warning, within ``QOS_CHECK_S``.
    """
    watch = getattr(node, "qos_watch", None)
    if watch is None:
        watch = node.qos_watch = QosWatch(node)
    watch.add(topic, qos)
    return node.create_subscription(msg_type, topic, _synced(node, callback), qos,
                                    event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))


def drop_event_handlers(node) -> int:
    """Take the QoS event handlers off every publisher and subscription the node has now (out
    of the executor's wait set, then destroyed); returns how many. For those rclpy made itself
    with its defaults: the /parameter_events publisher every node has and the /clock
    subscription of ``use_sim_time`` (two each; ours are made without: :func:`create_publisher`,
    :func:`create_subscription`). :func:`run_nodes` calls it once the nodes are built."""
    return sum(_drop_handlers(node, entity) for entity in (*node.publishers, *node.subscriptions))


def _drop_handlers(node, entity) -> int:
    """:func:`drop_event_handlers` for one publisher or subscription."""
    handlers = list(entity.event_handlers)
    entity.event_handlers.clear()  # so that destroy_publisher / destroy_subscription skip them
    for handler in handlers:
        node.remove_waitable(handler)
        handler.destroy()
    return len(handlers)


#: [s wall] how often a :class:`QosWatch` lists the publishers of its node's topics
QOS_CHECK_S = 2.0


class QosWatch:
    """The warning rclpy's default incompatible-QoS handler gives a subscription, from a poll of
    the graph: every ``period_s`` (a wall-clock timer) the publishers of each watched topic
    (``node.get_publishers_info_by_topic``) not seen before are checked against the
    subscription's QoS with ``rclpy.qos.qos_check_compatible``; each incompatible one is
    warned of once (a publisher that cannot reach this subscription: no message of it will
    arrive) and kept in ``incompatible`` as ``(topic, publisher node, reason)``."""

    def __init__(self, node, period_s: float = QOS_CHECK_S):
        self.node = node
        self.topics: list = []  # (topic, subscription QoS)
        self.incompatible: list = []
        self._seen: set = set()  # (topic, publisher gid) already checked
        self._timer = steady_timer(node, period_s, self.check)

    def add(self, topic: str, qos) -> None:
        self.topics.append((topic, qos))

    def check(self) -> None:
        for topic, qos in self.topics:
            for info in self.node.get_publishers_info_by_topic(topic):
                key = (topic, bytes(info.endpoint_gid))
                if key in self._seen:
                    continue
                self._seen.add(key)
                compatibility, reason = qos_check_compatible(info.qos_profile, qos)
                if compatibility == QoSCompatibility.ERROR:
                    who = f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                    self.incompatible.append((topic, who, reason))
                    self.node.get_logger().warning(
                        f"publisher {who} on {topic} offers a QoS incompatible with this node's "
                        f"subscription: no message of it will arrive ({reason})")


def steady_timer(node, period_s: float, callback):
    return node.create_timer(period_s, _synced(node, callback), clock=STEADY)


MATCH_GRACE_S = 2.0  # [s wall] RecordPublisher.matched: the longest wait for the writer to match
#: [s wall] the longest period of a RecordPublisher's look for its subscribers: the first look
#: is after ``retry_s``, then each wait doubles up to this. A fixed 5 ms look woke the
#: task_buffer ~1300 times (four held publishers) while the other nodes of a 1000-robot graph
#: started; now a held record goes out at most this long after its subscribers matched.
RETRY_MAX_S = 0.05


class RecordPublisher:
    """Publishes ``kind`` records on ``topic`` once the nodes named in ``wait_for`` subscribe.

    Held back, in order, until then (DDS drops what is published before a subscription
    matches). Waiting by node name, not by a count of subscriptions: the recorder, the
    dispatcher or a node's own subscription must not stand in for the node that acts on
    the record (a look-ahead that went out before the planner had subscribed was lost to
    it, and its repeats then made the executor answer one epoch twice)."""

    def __init__(self, node, topic: str, *, wait_for=(), retry_s: float = 0.005, on_send=None, encoder=encode):
        spec = topics.TOPICS[topic]
        #: ``encoder(kind, record) -> text``: ``records.encode`` (validates), or fleet_sim's
        #: ``records.encode_built`` for the states it builds itself (the same text)
        self.encode = encoder
        self.kind = spec.kind
        self.topic = topic
        self.node = node
        self.pub = create_publisher(node, String, topic, spec.qos)
        self.wait_for = frozenset(wait_for)
        #: ``on_send(record) -> record``, applied when a record actually goes out (a held one:
        #: when its subscribers have matched), for figures that must be current then
        self.on_send = on_send
        self._queue: deque = deque()
        self._matched = not self.wait_for
        self._seen_at = None  # [s monotonic] when the wait_for nodes' subscriptions were first listed
        self._timer = steady_timer(node, retry_s, self._flush) if not self._matched else None

    @property
    def holding(self) -> bool:
        """True while records wait for the ``wait_for`` nodes to subscribe (not yet sent)."""
        return bool(self._queue)

    @property
    def matched(self) -> bool:
        """The ``wait_for`` nodes have subscriptions on the topic in the graph, and this
        publisher's writer has matched at least as many readers as the graph lists. The graph
        can list a subscription before the writer has matched its reader; records sent in
        between were lost (a late recorder's bag had 80 of 240 task events). A reader that can
        never match (another subscriber with incompatible QoS) holds records at most
        ``MATCH_GRACE_S`` after the ``wait_for`` nodes appeared."""
        if not self._matched:
            infos = self.node.get_subscriptions_info_by_topic(self.topic)
            if self.wait_for <= {info.node_name for info in infos}:
                now = time.monotonic()
                if self._seen_at is None:
                    self._seen_at = now
                self._matched = (self.pub.get_subscription_count() >= len(infos)
                                 or now - self._seen_at >= MATCH_GRACE_S)
        return self._matched

    def publish(self, record: dict) -> None:
        if self.on_send is None:
            record = self.encode(self.kind, record)  # checked now, by the sender
        if self._queue or not self.matched:
            self._queue.append(record)
            return
        self._send(record)

    def _send(self, record) -> None:
        text = record if self.on_send is None else self.encode(self.kind, self.on_send(record))
        self.pub.publish(String(data=text))

    def _flush(self) -> None:
        if not self.matched:
            timer = self._timer
            if timer is not None and timer.timer_period_ns < RETRY_MAX_S * 1e9:
                timer.timer_period_ns = int(min(2 * timer.timer_period_ns, RETRY_MAX_S * 1e9))
            return
        while self._queue:
            self._send(self._queue.popleft())
        if self._timer is not None:
            self._timer.cancel()
            self.node.destroy_timer(self._timer)
            self._timer = None


class ErrorReporter:
    """Publishes ``error`` records on /mrta/errors and logs them (``wait_for``: as
    :class:`RecordPublisher`)."""

    def __init__(self, node, source: str, *, wait_for=()):
        self.node = node
        self.source = source
        self.pub = RecordPublisher(node, topics.ERRORS, wait_for=wait_for)

    #: called with each record reported (the task buffer counts its own errors this way)
    on_report = None

    def __call__(self, reason: str, input_text: str = "", stamp_s: float = 0.0) -> None:
        self.node.get_logger().warning(f"[{self.source}] {reason}")
        if self.on_report is not None:
            self.on_report()
        self.pub.publish(error_record(self.source, reason, input_text, max(0.0, float(stamp_s))))


def record_subscription(node, topic: str, callback, errors: ErrorReporter, *, stamp=lambda: 0.0):
    """Subscribe to a JSON record topic; ``callback(record, text)`` gets valid records only."""
    spec = topics.TOPICS[topic]

    def on_msg(msg):
        try:
            rec = decode(spec.kind, msg.data)
        except WireError as exc:
            errors(str(exc), msg.data, stamp())
            return
        callback(rec, msg.data)

    return create_subscription(node, String, topic, on_msg, spec.qos)


def load_policy(node, name: str, checkpoint: str, fallback: str):
    """``make_policy(name, checkpoint=)``; on failure log why and use ``fallback``."""
    from mrta_ros.core.registry import make_policy

    try:
        policy = make_policy(name, checkpoint=checkpoint or None)
        node.get_logger().info(f"policy {getattr(policy, 'name', name)}"
                               + (f" from {getattr(policy, 'checkpoint', '')}"
                                  if hasattr(policy, "checkpoint") else ""))
    except Exception as exc:  # noqa: BLE001 - any load failure: report it and fall back
        node.get_logger().error(f"cannot load policy {name!r} ({type(exc).__name__}: {exc}); "
                                f"using fallback_policy {fallback!r} instead")
        policy = make_policy(fallback)
    _warm_up(node, policy)
    return policy


def _warm_up(node, policy) -> None:
    """:func:`mrta_ros.core.evaluate.warm_up`: compiled code is compiled now, not at the first
    look-ahead. A policy that fails on the tiny episode is logged and used as loaded: its real
    decisions go through :func:`decide_or_fall_back` as always."""
    from mrta_ros.core.evaluate import warm_up

    try:
        secs = warm_up(policy, getattr(node, "cfg", None))
    except Exception as exc:  # noqa: BLE001 - a warm-up failure must not stop the node
        node.get_logger().warning(f"policy warm-up failed ({type(exc).__name__}: {exc}); "
                                  "its first decision may be slow")
        return
    node.get_logger().info(f"policy warmed up in {secs:.2f} s (a tiny episode: compiled kernels ready)")


def declare_policy_node(node, source: str) -> None:
    """The planner's and executor's shared parameters and state: ``policy``, ``checkpoint``,
    ``fallback_policy``, ``model_config``; sets ``node.policy_name``, ``node.cfg``,
    ``node.policy`` (through :func:`load_policy`) and ``node.errors``. ``policy``,
    ``checkpoint`` and ``fallback_policy`` can be set live (``ros2 param set``): the next
    decision uses the policy loaded by the same rule."""
    from mrta_ros.core.config import load_model_config

    use_sim_time(node, wake=False)  # the policy nodes read no clock (their times are the lookahead's stamps)
    params = declare_parameters(node, source)
    #: ("recorder",) with wait_for_recorder: the node's selections wait for the recorder too
    node.recorder_wait = ("recorder",) if params["wait_for_recorder"] else ()
    node.policy_name = params["policy"]
    checkpoint = params["checkpoint"]
    fallback = params["fallback_policy"]
    node.cfg = load_model_config(params["model_config"] or None)
    node.policy = load_policy(node, node.policy_name, checkpoint, fallback)
    node.errors = ErrorReporter(node, source, wait_for=node.recorder_wait)

    def apply(name, value):
        """policy / checkpoint / fallback_policy set live: load it now, by the start-up rule
        (a policy that cannot be loaded: fallback_policy, logged)."""
        values = {k: node.get_parameter(k).value for k in ("policy", "checkpoint", "fallback_policy")}
        values[name] = value  # the post-set callback runs with the new value already in place
        node.policy_name = values["policy"]
        node.policy = load_policy(node, values["policy"], values["checkpoint"], values["fallback_policy"])

    watch_parameters(node, source, apply)


def plan_from_lookahead(node, obs, rec: dict, text: str) -> None:
    """Give a planning policy (``set_view``: the plan policy) the view a lookahead carries;
    if the record lacks it, report why on ``node.errors`` (the policy then raises, and the
    node falls back, see :func:`decide_or_fall_back`)."""
    if not hasattr(node.policy, "set_view"):
        return
    from mrta_ros.protocol.codec import plan_view_from_lookahead

    node.policy.cfg_model = node.cfg
    try:
        node.policy.set_view(obs, plan_view_from_lookahead(rec))
    except ValueError as exc:
        node.errors(f"lookahead epoch {rec['epoch']}: {exc}", text, rec["stamp"])


def decide_or_fall_back(node, decide, obs, rec: dict, text: str):
    """``decide()``; if the policy cannot decide this epoch (ValueError: e.g. the plan policy
    without its view), report it and let BFO decide instead, so the fleet never stalls."""
    try:
        return decide(node.policy)
    except ValueError as exc:
        from mrta_ros.core.policies import BFOPolicy

        node.errors(f"epoch {rec['epoch']}: policy {node.policy_name!r} cannot decide ({exc}); "
                    "BFO decides instead", text, rec["stamp"])
        return decide(BFOPolicy())


def lookahead_observation(node, rec: dict, text: str):
    """The Observation of a /mrta/lookahead record (``node.cfg``), or None after reporting why
    it cannot be rebuilt on ``node.errors``. Keyframes and deltas go through the node's
    ``protocol.delta.LookaheadDecoder`` (``node.la_decoder``, made here on first use); a delta
    whose base the node lacks (a lost record, a late join) is logged and skipped: the task
    buffer repeats the epoch as a keyframe after ``retry_s``. ``node.la_ids`` is then the
    robot ids of the table (index -> id)."""
    from mrta_ros.protocol.codec import observation_from_lookahead
    from mrta_ros.protocol.delta import LookaheadDecoder

    decoder = getattr(node, "la_decoder", None)
    if decoder is None:
        decoder = node.la_decoder = LookaheadDecoder()
    table = decoder.apply(rec)
    if table is None:
        node.get_logger().warning(decoder.reason)
        return None
    try:
        obs = observation_from_lookahead(rec, node.cfg, table)
    except ValueError as exc:
        node.errors(f"lookahead epoch {rec['epoch']}: {exc}", text, rec["stamp"])
        return None
    node.la_ids = table.ids
    return obs


#: [s] how long an executor wait lasts at most, so that a stop request is seen this soon
#: (rclpy's own signal handlers are off: see :func:`run_node`)
STOP_POLL_S = 0.25


def executor_class(node):
    """The rclpy executor class the node's ``executor`` parameter names (declared here if the
    node has not); ``ValueError`` naming the parameter for any other value."""
    if not node.has_parameter("executor"):
        node.declare_parameter("executor", "single_threaded")
    name = node.get_parameter("executor").value
    if name not in EXECUTORS:
        raise ValueError(f"parameter 'executor': {name!r} is not one of {', '.join(EXECUTORS)}")
    if name == "single_threaded":
        from rclpy.executors import SingleThreadedExecutor as Executor
    else:
        from rclpy.experimental import EventsExecutor as Executor
    return Executor


def spin(nodes, stop: threading.Event | None = None) -> None:
    """Spin ``nodes`` (one node, or several in one process: composed mode) on one executor, the
    one the first node's ``executor`` parameter names, until the context shuts down or ``stop``
    is set.

    ``single_threaded`` (the default): rclpy's stock ``SingleThreadedExecutor``. A node made with
    ``use_sim_time(node, wake=False)`` has its /clock subscription taken out of the wait set
    first (:func:`clock_in_callbacks`): every wake-up of the stock executor costs two wait-set
    builds (rclpy triggers its guard condition after each callback), ~100 us of CPU on the
    project's machine (``bench/bench_wakeup.py``).

    ``events`` (opt-in, experimental): rclpy's EventsExecutor (``rclpy.experimental``, C++).
    It takes each message from an event queue the middleware fills, where the stock executor
    rebuilds and scans a wait set of every entity on every wake-up. Its floor is lower, its
    tails were not consistently better (docs/architecture.md, "Real-time benchmark"), and
    under load nodes spun by it were once seen to survive the end of a test run, which is why
    it is not the default. Its ``spin()`` busy-loops on Jazzy 7.1 (and ignores SIGTERM), so
    this loops over ``spin_once`` for both and stops on its own flag.
    """
    nodes = list(nodes) if isinstance(nodes, (list, tuple)) else [nodes]
    classes = [executor_class(node) for node in nodes]
    context = nodes[0].context
    executor = classes[0](context=context)
    if classes[0].__name__ == "SingleThreadedExecutor":
        for node in nodes:
            if getattr(node, "mrta_clock_in_callbacks", False):
                clock_in_callbacks(node)
    for node in nodes:
        executor.add_node(node)
    try:
        while context.ok() and not (stop is not None and stop.is_set()):
            executor.spin_once(timeout_sec=STOP_POLL_S)
    finally:
        for node in nodes:
            executor.remove_node(node)
        executor.shutdown()


def _startup_errors() -> tuple:
    """What a node started wrongly raises while it is built: a missing or bad parameter
    (our ``ValueError``s, rclpy's parameter type errors), a file that cannot be read, a bad
    model config, scenario or store."""
    import sqlite3

    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, ParameterException

    return (ValueError, OSError, KeyError, sqlite3.DatabaseError, ParameterException,
            InvalidParameterTypeException, InvalidParameterValueException)


def _program() -> str:
    return os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] not in ("", "-c", "-m") else "mrta_ros"


def run_node(make_node, argv=None, loop=None, *, name: str | None = None) -> int:
    """The Jazzy main(): init, spin, clean shutdown on SIGINT (Ctrl-C), SIGTERM or external
    shutdown. Returns the exit status: 0, or 2 when the node is started wrongly (a missing or
    bad parameter, an unreadable file): then one line ``<name>: error: <what is wrong>`` on
    stderr, no traceback.

    rclpy's signal handlers are replaced by ones that only ask the spin loop to stop, so that
    the context is still valid when it has: then the node's ``on_shutdown()``, if it has one,
    can still publish (the task_buffer sends the task events it was holding back), and only
    then is the node destroyed.

    ``loop(node, stop)`` replaces :func:`spin` (the recorder runs its own loop and drain).
    """
    return run_nodes([make_node], argv, loop=None if loop is None else (lambda nodes, stop: loop(nodes[0], stop)),
                     name=name)


def run_nodes(makers, argv=None, loop=None, *, name: str | None = None) -> int:
    """:func:`run_node` for several nodes in one process (composed mode): each of ``makers``
    makes one node, in order; all are spun on one executor (:func:`spin`); at the end each
    node's ``on_shutdown()`` runs while the context is valid, then all are destroyed.
    ``loop(nodes, stop)`` replaces :func:`spin`. A start-up error: one line, exit status 2."""
    name = name or _program()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        rclpy.init(args=sys.argv if argv is None else [sys.argv[0]] + list(argv),
                   signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - rcl's argument parser: malformed --ros-args
        print(f"{name}: error: bad ROS arguments: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}",
              file=sys.stderr)
        return 2
    nodes = []
    status = 0
    with stop_on_signals() as stop:
        try:
            die_with_parent()  # started by the dispatcher: stop (SIGINT) when it dies, even if it is killed
            try:
                for make in makers:
                    nodes.append(make())
                if loop is None:
                    for node in nodes:
                        executor_class(node)  # a bad 'executor' parameter is a start-up error too
            except _startup_errors() as exc:
                text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                text = text[len(name) + 2:] if text.startswith(f"{name}: ") else text
                print(f"{name}: error: {text}", file=sys.stderr)
                status = 2
                return status
            # Everything built so far (modules, policy, the nodes) lives as long as the process:
            # move it out of the collector's reach, so that a full collection scans only what
            # the run allocates.
            if loop is None:
                for node in nodes:
                    drop_event_handlers(node)
            gc.collect()
            gc.freeze()
            (loop or spin)(nodes, stop)
            for node in nodes:
                on_shutdown = getattr(node, "on_shutdown", None)
                if on_shutdown is not None and node.context.ok():
                    on_shutdown()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            for node in reversed(nodes):
                node.destroy_node()
            rclpy.try_shutdown()
    return status
