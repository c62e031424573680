"""Recorder node: every mrta_ros topic into a rosbag2-layout MCAP bag.

Output (the layout ``ros2 bag record -s mcap`` writes on Jazzy)::

    <output_dir>/
        <name>_0.mcap     name = basename of output_dir
        metadata.yaml     rosbag2_bagfile_information, version 9

A recorder restarted on a directory whose recording was cut short (killed: an
``.mcap`` but no metadata.yaml) records on into the next file, ``<name>_1.mcap``;
metadata.yaml then describes that file and names the earlier ones in
``custom_data.cut_short_files``.

The MCAP file has profile ``ros2``; one schema per message type with encoding
``ros2msg`` (the .msg text plus every dependency, see ``message_definition``);
one channel per topic with message encoding ``cdr`` and rosbag2's channel
metadata (``offered_qos_profiles`` as a YAML string, ``topic_type_hash``); chunked, zstd (or
lz4, or none) compressed; and at close a ``rosbag2`` metadata record holding
the same document as metadata.yaml, as rosbag2's MCAP plugin does.

Messages arrive through ``raw=True`` subscriptions: rclpy hands over the CDR
bytes, which are written unchanged (no deserialise/serialise round-trip).
Times per message, as rosbag2 records them:

    log_time_ns     = wall clock when the recorder's callback runs (receive time)
    publish_time_ns = the publisher's source timestamp from the message info
                      (receive time when the middleware gives none)

Both are system (wall) time even under ``use_sim_time``; sim time is in the
recorded /clock and in message headers.

Parameters (``config/recorder.yaml``):
    output_dir (string)           bag directory; '' = ./rosbag2_<YYYY_MM_DD-HH_MM_SS>
    robot_ids (string[])          robots whose /fleet/<id>/{odom,battery} are recorded
    robot_namespaces (bool)       also their /<id>/odom and /<id>/battery_state
    topics (string[])             extra topic names; mrta topics resolve through
                                  mrta_msgs_py.topics, others by type from the graph
    compression (string)          zstd | lz4 | none (MCAP chunk compression)
    chunk_size_bytes (int)        MCAP chunk size [bytes]
    max_duration_s (double)       stop after this long [s of wall time]; 0 = no limit
    max_bytes (int)               stop once the .mcap reaches this size [bytes]; 0 = no limit
    discovery_period_s (double)   how often unresolved extra topics are looked up [s]
    drain_timeout_s (double)      on a stop after the run's end, how long to wait for the
                                  task events still in flight [s of wall time]

SIGINT/SIGTERM (or a limit) ends the spin loop; callbacks already waiting in
the middleware are drained. If the run has ended (the final /mrta/summary was
recorded), the recorder first waits, at most ``drain_timeout_s``, until it holds
as many /mrta/task_events records as that summary says the task buffer published
(``task_events``): DDS keeps order within a topic, not across topics, so the
summary can arrive before the last events (the dispatcher also stops the
recorder only after every other node has exited). Then the MCAP file is
finished and metadata.yaml written, and the process exits 0. The writer is closed in ``finally``, so an
exception still leaves a readable bag of what was written.
"""
from __future__ import annotations

import os
import re
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence

import rclpy
import yaml
from mcap.writer import CompressionType, Writer
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from mrta_msgs_py import topics as _topics
from mrta_ros.runtime.common import run_node, steady_timer, use_sim_time
from mrta_ros.runtime.params import declare_parameters, watch_parameters

__all__ = [
    "ROS_DISTRO",
    "METADATA_VERSION",
    "DELIMITER",
    "package_share_dir",
    "message_definition",
    "msg_dependencies",
    "qos_profiles",
    "qos_profiles_yaml",
    "BagWriter",
    "Recorder",
    "main",
]

#: Written into metadata.yaml (``ros_distro``) and the MCAP ``rosbag2`` record.
ROS_DISTRO = "jazzy"

#: rosbag2_bagfile_information version that Jazzy's rosbag2 writes: ``files`` (v5+),
#: ``custom_data`` (v6+), ``type_description_hash`` (v7+), ``ros_distro`` (v8+), and
#: ``offered_qos_profiles`` as a YAML list of mappings with the policies spelled as
#: names (``keep_last``, ``reliable``, ``transient_local``, ``automatic``; v9). Up to
#: v8 it was one YAML string with the policies as rmw integers.
METADATA_VERSION = 9

#: First line of the two-line ros2msg delimiter before each dependency.
DELIMITER = "=" * 80

_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring"})

#: A field's type at the start of a line: ``foo_msgs/Bar`` in ``foo_msgs/Bar[] bar``
#: (rosbag2_cpp's MSG_FIELD_TYPE_REGEX; comment lines start with '#' and never match,
#: bounded strings ``string<=5`` fail on '<' and are primitive anyway).
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}

#: rmw's "infinite" duration as ROS endpoint info reports it [ns].
_INFINITE_NS = 9223372036854775807


# --------------------------------------------------------------------------------------
# Message definitions (pure: files only)


def package_share_dir(package: str) -> str:
    """``<prefix>/share/<package>``: from the ament index when ``AMENT_PREFIX_PATH``
    is set, else ``sys.prefix/share/<package>`` (the venv that holds the pip-installed
    ROS wheels). ``LookupError`` naming the package if neither has it."""
    try:
        from ament_index_python.packages import get_package_share_directory
        return get_package_share_directory(package)
    except (LookupError, OSError, ValueError):
        pass
    candidate = os.path.join(sys.prefix, "share", package)
    if os.path.isdir(candidate):
        return candidate
    raise LookupError(f"no share directory for ROS package {package!r} (not in the ament index "
                      f"of AMENT_PREFIX_PATH={os.environ.get('AMENT_PREFIX_PATH', '')!r}, "
                      f"nor at {candidate})")


def _split_type(msg_type: str):
    """``pkg/msg/Name`` or ``pkg/Name`` -> (pkg, 'msg', Name)."""
    parts = msg_type.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[1], parts[2]
    raise ValueError(f"message type must look like 'pkg/msg/Name' or 'pkg/Name', got {msg_type!r}")


def msg_dependencies(text: str, package: str) -> List[str]:
    """The non-primitive field types of a .msg text, sorted and distinct, as rosbag2
    spells them: qualified names as written (``std_msgs/Header``), unqualified
    ones prefixed with the enclosing package (``Point`` in geometry_msgs ->
    ``geometry_msgs/Point``)."""
    deps = set()
    for match in _FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in _PRIMITIVES:
            continue
        deps.add(name if "/" in name else f"{package}/{name}")
    return sorted(deps)


def message_definition(msg_type: str, *,
                       share_dir: Callable[[str], str] = package_share_dir,
                       max_depth: int = 50) -> str:
    """The complete ``ros2msg`` definition of ``msg_type`` (``pkg/msg/Type``), as
    rosbag2_cpp's LocalMessageDefinitionSource builds it::

        text(T) + for each dependency D of T not yet emitted (sorted, depth first):
                  "\\n" + "=" * 80 + "\\n" + "MSG: " + D + "\\n" + full_text(D)

    where text(T) is ``<share_dir(pkg)>/msg/Type.msg`` verbatim and D is spelled as
    in the .msg file (``std_msgs/Header``). Each dependency appears once.
    ``FileNotFoundError`` names the missing .msg; ``RecursionError`` past
    ``max_depth`` levels."""
    texts: Dict[str, str] = {}
    seen: set = set()

    def load(name: str) -> str:
        if name not in texts:
            pkg, ns, leaf = _split_type(name)
            path = os.path.join(share_dir(pkg), ns, leaf + ".msg")
            try:
                with open(path, encoding="utf-8") as fh:
                    texts[name] = fh.read()
            except FileNotFoundError:
                raise FileNotFoundError(
                    f"no .msg definition for {name!r} (needed by {msg_type!r}) at {path}") from None
        return texts[name]

    def full_text(name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"message definition of {msg_type!r} nests deeper than {max_depth}")
        text = load(name)
        out = [text]
        for dep in msg_dependencies(text, _split_type(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out.append(f"\n{DELIMITER}\nMSG: {dep}\n")
                out.append(full_text(dep, depth - 1))
        return "".join(out)

    return full_text(msg_type, max_depth)


# --------------------------------------------------------------------------------------
# QoS as rosbag2 serialises it (pure: reads QoSProfile attributes)


def _duration_yaml(duration) -> dict:
    """rmw_time_t {sec, nsec} of an rclpy Duration (or None = unspecified = 0)."""
    ns = 0 if duration is None else int(duration.nanoseconds)
    if ns < 0 or ns >= _INFINITE_NS:
        ns = _INFINITE_NS
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _policy_name(policy) -> str:
    """rmw's name of a QoS policy value (``keep_last``, ``best_effort``, ``system_default``)."""
    return str(policy.short_key) if hasattr(policy, "short_key") else str(policy).lower()


def qos_profiles(profiles: Sequence) -> List[dict]:
    """The ``offered_qos_profiles`` of one topic as rosbag2 v9 writes it into metadata.yaml:
    a list with one mapping per publisher, policies as rmw names (history keep_last /
    keep_all; reliability reliable / best_effort; durability transient_local / volatile;
    liveliness automatic / manual_by_topic; ``system_default`` / ``unknown`` where the
    offer says so), durations as {sec, nsec} (rmw's infinite = 2^63 - 1 ns)."""
    return [{
        "history": _policy_name(p.history),
        "depth": int(p.depth),
        "reliability": _policy_name(p.reliability),
        "durability": _policy_name(p.durability),
        "deadline": _duration_yaml(p.deadline),
        "lifespan": _duration_yaml(p.lifespan),
        "liveliness": _policy_name(p.liveliness),
        "liveliness_lease_duration": _duration_yaml(p.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(p.avoid_ros_namespace_conventions),
    } for p in profiles]


def qos_profiles_yaml(profiles) -> str:
    """The same list as one YAML string: what the MCAP channel metadata
    ``offered_qos_profiles`` holds (a channel's metadata is a string map). ``profiles`` are
    QoS profiles or the mappings of :func:`qos_profiles`; '' for none."""
    if not profiles:
        return ""
    docs = [p if isinstance(p, dict) else qos_profiles([p])[0] for p in profiles]
    return yaml.safe_dump(docs, sort_keys=False, default_flow_style=False)


# --------------------------------------------------------------------------------------
# The bag (pure: mcap + yaml, no rclpy)


@dataclass
class _Topic:
    name: str
    msg_type: str
    offered_qos_profiles: List[dict] = field(default_factory=list)
    type_description_hash: str = ""
    channel_id: Optional[int] = None
    message_count: int = 0


@dataclass
class _Stats:
    message_count: int = 0
    first_ns: Optional[int] = None
    last_ns: Optional[int] = None
    opened_ns: int = field(default_factory=time.time_ns)


class BagWriter:
    """One rosbag2-layout MCAP bag: ``output_dir/<name>_0.mcap`` + ``metadata.yaml``.

    ``add_topic`` declares a topic (it appears in metadata.yaml even with no
    messages); ``write`` appends one serialized message, registering the
    topic's schema and channel on its first message; ``close`` finishes the
    MCAP file (summary, indexes) and writes metadata.yaml. ``close`` is
    idempotent. Not thread-safe: call from one thread (the executor's).
    """

    def __init__(self, output_dir: str, *, compression: str = "zstd",
                 chunk_size_bytes: int = 1 << 20,
                 share_dir: Callable[[str], str] = package_share_dir):
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, got {compression!r}")
        if chunk_size_bytes <= 0:
            raise ValueError(f"chunk_size_bytes must be > 0, got {chunk_size_bytes}")
        self.output_dir = os.path.abspath(output_dir)
        name = os.path.basename(os.path.normpath(self.output_dir))
        self.metadata_path = os.path.join(self.output_dir, "metadata.yaml")
        os.makedirs(self.output_dir, exist_ok=True)
        if os.path.exists(self.metadata_path):
            raise FileExistsError(f"refusing to overwrite an existing bag: {self.metadata_path} exists "
                                  f"(with {name}_0.mcap)")
        # A recording cut short (the recorder killed: no metadata.yaml) is left as it is; a
        # restarted recorder goes on in the next file, <name>_1.mcap, ...
        index = 0
        while os.path.exists(os.path.join(self.output_dir, f"{name}_{index}.mcap")):
            index += 1
        #: earlier files of a recording cut short (not in this bag's metadata.yaml)
        self.cut_short = [f"{name}_{k}.mcap" for k in range(index)]
        self.file_name = f"{name}_{index}.mcap"
        self.path = os.path.join(self.output_dir, self.file_name)
        self._share_dir = share_dir
        self._topics: Dict[str, _Topic] = {}
        self._schemas: Dict[str, int] = {}
        self._stats = _Stats()
        self._closed = False
        self._stream = open(self.path, "wb")
        self._writer = Writer(self._stream, chunk_size=int(chunk_size_bytes),
                              compression=_COMPRESSION[compression])
        self._writer.start(profile="ros2", library="mrta_ros recorder (mcap python)")

    # -- declaration -------------------------------------------------------------------
    def add_topic(self, name: str, msg_type: str, *, offered_qos_profiles: Sequence = (),
                  type_description_hash: str = "") -> None:
        """Declare ``name`` with ROS type ``msg_type``; ``offered_qos_profiles`` are the
        publishers' QoS profiles (or :func:`qos_profiles` mappings). Re-declaring with the
        same type fills in QoS/hash still empty; a different type is a ``ValueError``."""
        _split_type(msg_type)
        offered_qos_profiles = [p if isinstance(p, dict) else qos_profiles([p])[0] for p in offered_qos_profiles]
        topic = self._topics.get(name)
        if topic is None:
            self._topics[name] = _Topic(name, msg_type, offered_qos_profiles, type_description_hash)
            return
        if topic.msg_type != msg_type:
            raise ValueError(f"topic {name!r} is recorded as {topic.msg_type}, not {msg_type}")
        if not topic.offered_qos_profiles:
            topic.offered_qos_profiles = offered_qos_profiles
        if not topic.type_description_hash:
            topic.type_description_hash = type_description_hash

    def msg_type(self, name: str) -> str:
        """The ROS type of declared topic ``name`` (``KeyError`` if undeclared)."""
        return self._topics[name].msg_type

    def has_channel(self, name: str) -> bool:
        """True once ``name`` has had its first message (schema and channel are in the file)."""
        topic = self._topics.get(name)
        return topic is not None and topic.channel_id is not None

    @property
    def topics(self) -> List[str]:
        return list(self._topics)

    @property
    def message_count(self) -> int:
        return self._stats.message_count

    @property
    def bytes_written(self) -> int:
        """Size of the .mcap so far [bytes] (compressed chunks already flushed)."""
        return self._stream.tell() if not self._closed else os.path.getsize(self.path)

    # -- writing -----------------------------------------------------------------------
    def _channel(self, topic: _Topic) -> int:
        if topic.channel_id is None:
            schema_id = self._schemas.get(topic.msg_type)
            if schema_id is None:
                text = message_definition(topic.msg_type, share_dir=self._share_dir)
                schema_id = self._writer.register_schema(
                    name=topic.msg_type, encoding="ros2msg", data=text.encode("utf-8"))
                self._schemas[topic.msg_type] = schema_id
            topic.channel_id = self._writer.register_channel(
                topic=topic.name, message_encoding="cdr", schema_id=schema_id,
                metadata={"offered_qos_profiles": qos_profiles_yaml(topic.offered_qos_profiles),
                          "topic_type_hash": topic.type_description_hash})
        return topic.channel_id

    def write(self, name: str, data: bytes, log_time_ns: int,
              publish_time_ns: Optional[int] = None) -> None:
        """Append one CDR-serialized message on declared topic ``name``."""
        if self._closed:
            raise RuntimeError(f"bag {self.path} is closed; cannot write {name!r}")
        topic = self._topics.get(name)
        if topic is None:
            raise KeyError(f"topic {name!r} was not declared with add_topic")
        channel_id = self._channel(topic)
        self._writer.add_message(channel_id=channel_id, log_time=int(log_time_ns), data=bytes(data),
                                 publish_time=int(log_time_ns if publish_time_ns is None
                                                  else publish_time_ns),
                                 sequence=topic.message_count)
        topic.message_count += 1
        stats = self._stats
        stats.message_count += 1
        if stats.first_ns is None or log_time_ns < stats.first_ns:
            stats.first_ns = int(log_time_ns)
        if stats.last_ns is None or log_time_ns > stats.last_ns:
            stats.last_ns = int(log_time_ns)

    # -- metadata ----------------------------------------------------------------------
    def metadata(self) -> dict:
        """The metadata.yaml document (``rosbag2_bagfile_information``) for what is written."""
        stats = self._stats
        start_ns = stats.opened_ns if stats.first_ns is None else stats.first_ns
        duration_ns = 0 if stats.first_ns is None else stats.last_ns - stats.first_ns
        topics = [{
            "topic_metadata": {
                "name": t.name,
                "type": t.msg_type,
                "serialization_format": "cdr",
                "offered_qos_profiles": t.offered_qos_profiles,
                "type_description_hash": t.type_description_hash,
            },
            "message_count": t.message_count,
        } for t in self._topics.values()]
        return {"rosbag2_bagfile_information": {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration_ns},
            "starting_time": {"nanoseconds_since_epoch": start_ns},
            "message_count": stats.message_count,
            "topics_with_message_count": topics,
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [{
                "path": self.file_name,
                "starting_time": {"nanoseconds_since_epoch": start_ns},
                "duration": {"nanoseconds": duration_ns},
                "message_count": stats.message_count,
            }],
            "custom_data": ({"cut_short_files": ",".join(self.cut_short)} if self.cut_short else {}),
            "ros_distro": ROS_DISTRO,
        }}

    def close(self) -> dict:
        """Finish the MCAP file and write metadata.yaml (atomically: temp file, then
        rename). Returns the metadata document. A second call does nothing but
        return it again."""
        doc = self.metadata()
        if self._closed:
            return doc
        self._closed = True
        text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=False)
        try:
            self._writer.add_metadata("rosbag2", {"serialized_metadata": text,
                                                  "ROS_DISTRO": ROS_DISTRO})
            self._writer.finish()
        finally:
            self._stream.close()
            tmp = self.metadata_path + ".tmp"
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(text)
            os.replace(tmp, self.metadata_path)
        return doc

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------------------
# The node


#: QoS for extra topics that are not mrta topics: reliable if every publisher
#: offers reliable, transient-local if every one offers it (rosbag2's
#: adapt_request_to_offers rule), depth 1000.
_EXTRA_DEPTH = 1000


def _adapted_qos(endpoints) -> QoSProfile:
    """rosbag2's request QoS for a set of publisher endpoints."""
    profiles = [e.qos_profile for e in endpoints]
    reliable = bool(profiles) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in profiles)
    latched = bool(profiles) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=_EXTRA_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class Recorder(Node):
    """Subscribes raw to every topic of ``topics.expand(robot_ids)`` plus extra
    ``topics`` and writes them into a ``BagWriter``. See the module docstring for
    the parameters and the bag layout."""

    def __init__(self, **kwargs):
        super().__init__("recorder", **kwargs)
        use_sim_time(self)  # message times stay wall time (below); its timers are wall-clock ones
        declare_parameters(self, "recorder")

        output_dir = self.get_parameter("output_dir").value or time.strftime(
            "rosbag2_%Y_%m_%d-%H_%M_%S")
        robot_ids = [_topics.check_robot_id(r) for r in self._string_list("robot_ids")]
        extra = self._string_list("topics")
        self._max_duration_s = float(self.get_parameter("max_duration_s").value)  # [s]
        self._max_bytes = int(self.get_parameter("max_bytes").value)  # [bytes]
        if self._max_duration_s < 0 or self._max_bytes < 0:
            raise ValueError("max_duration_s and max_bytes must be >= 0 (0 = no limit)")

        self.bag = BagWriter(output_dir, compression=self.get_parameter("compression").value,
                             chunk_size_bytes=int(self.get_parameter("chunk_size_bytes").value))
        #: Set when a limit is reached; main() then stops spinning.
        self.done = False
        self.drain_timeout_s = float(self.get_parameter("drain_timeout_s").value)  # [s]
        #: task_events records the final summary says were published (None: no final summary yet)
        self.events_expected: Optional[int] = None
        self.events_received = 0
        self._started_s = time.monotonic()  # [s]
        self._subscriptions_by_topic: Dict[str, object] = {}
        self._pending: List[str] = []

        namespaced = bool(self.get_parameter("robot_namespaces").value)
        for name, spec in _topics.expand(robot_ids, namespaced=namespaced).items():
            self._subscribe(name, spec.msg_type, spec.qos)
        for name in extra:
            if name in self._subscriptions_by_topic:
                continue
            try:
                spec = _topics.spec_for(name)
            except KeyError:
                self._pending.append(name)
                continue
            self._subscribe(name, spec.msg_type, spec.qos)

        period_s = float(self.get_parameter("discovery_period_s").value)
        if self._pending:
            self._discovery_timer = steady_timer(self, period_s, self._discover)
        self._limit_timer = None
        if self._max_duration_s > 0 or self._max_bytes > 0:
            self._limit_timer = steady_timer(self, min(period_s, 0.5), self._check_limits)
        watch_parameters(self, "recorder", self._apply_parameter)
        if self.bag.cut_short:
            self.get_logger().warning(f"{', '.join(self.bag.cut_short)} in {output_dir} are from a recording "
                                      f"cut short (no metadata.yaml); recording on into {self.bag.file_name}")
        self.get_logger().info(
            f"recording {len(self._subscriptions_by_topic)} topics into {self.bag.path}"
            + (f"; waiting for types of {self._pending}" if self._pending else ""))

    def _string_list(self, name: str) -> List[str]:
        """A STRING_ARRAY parameter declared without a default: [] when not given
        (an empty-list default would make rclpy infer BYTE_ARRAY)."""
        try:
            return list(self.get_parameter(name).value or [])
        except ParameterUninitializedException:
            return []

    # -- subscriptions -----------------------------------------------------------------
    def _subscribe(self, name: str, msg_type: str, qos: QoSProfile) -> None:
        self.bag.add_topic(name, msg_type)
        cls = _topics.msg_class(msg_type)

        def callback(data: bytes, info: dict, _name: str = name) -> None:
            self._on_message(_name, data, info)

        self._subscriptions_by_topic[name] = self.create_subscription(
            cls, name, callback, qos, raw=True)

    def _discover(self) -> None:
        """Resolve pending extra topics whose type has appeared in the graph."""
        if not self._pending:
            return
        known = dict(self.get_topic_names_and_types())
        for name in list(self._pending):
            types = known.get(name)
            if not types:
                continue
            if len(types) > 1:
                self.get_logger().warning(f"[{name}] has several types {types}; recording {types[0]}")
            endpoints = self.get_publishers_info_by_topic(name)
            self._subscribe(name, types[0], _adapted_qos(endpoints))
            self._pending.remove(name)
            self.get_logger().info(f"[{name}] recording as {types[0]}")

    def _capture_offers(self, name: str) -> None:
        """Fill the topic's offered QoS and type hash from its publishers (once, on the
        first message; rosbag2 records the same from the graph)."""
        try:
            endpoints = self.get_publishers_info_by_topic(name)
        except Exception as exc:  # graph query failing must not lose the message
            self.get_logger().warning(f"[{name}] could not query publishers: {exc}")
            return
        hashes = [str(e.topic_type_hash) for e in endpoints
                  if getattr(e, "topic_type_hash", None) is not None]
        self.bag.add_topic(name, self.bag.msg_type(name),
                           offered_qos_profiles=[e.qos_profile for e in endpoints],
                           type_description_hash=hashes[0] if hashes else "")

    def _on_message(self, name: str, data: bytes, info: dict) -> None:
        log_time_ns = time.time_ns()
        if not self.bag.has_channel(name):
            self._capture_offers(name)
        publish_ns = info.get("source_timestamp") if isinstance(info, dict) else None
        self.bag.write(name, data, log_time_ns, publish_ns if publish_ns else None)
        if name == _topics.TASK_EVENTS:
            self.events_received += 1
        elif name == _topics.SUMMARY:
            self._on_summary(data)

    def _on_summary(self, data: bytes) -> None:
        """Note how many task events the final summary says were published."""
        import json

        from rclpy.serialization import deserialize_message
        from std_msgs.msg import String

        try:
            rec = json.loads(deserialize_message(bytes(data), String).data)
        except (ValueError, TypeError):
            return
        if isinstance(rec, dict) and rec.get("final") and isinstance(rec.get("task_events"), int):
            self.events_expected = int(rec["task_events"])

    @property
    def complete(self) -> bool:
        """True once the final summary and every task event it counts are recorded."""
        return self.events_expected is not None and self.events_received >= self.events_expected

    # -- limits and shutdown -----------------------------------------------------------
    def _apply_parameter(self, name: str, value) -> None:
        """A live set: max_duration_s, max_bytes, drain_timeout_s."""
        if name == "drain_timeout_s":
            self.drain_timeout_s = float(value)
            return
        if name == "max_duration_s":
            self._max_duration_s = float(value)
        else:
            self._max_bytes = int(value)
        if self._limit_timer is None and (self._max_duration_s > 0 or self._max_bytes > 0):
            self._limit_timer = steady_timer(self, 0.5, self._check_limits)

    def _check_limits(self) -> None:
        elapsed_s = time.monotonic() - self._started_s
        if self._max_duration_s > 0 and elapsed_s >= self._max_duration_s:
            self.get_logger().info(f"max_duration_s={self._max_duration_s} reached; stopping")
            self.done = True
        if self._max_bytes > 0 and self.bag.bytes_written >= self._max_bytes:
            self.get_logger().info(f"max_bytes={self._max_bytes} reached; stopping")
            self.done = True

    def close_bag(self) -> None:
        """Finish the bag (idempotent) and log what it holds."""
        doc = self.bag.close()["rosbag2_bagfile_information"]
        self.get_logger().info(f"wrote {doc['message_count']} messages on "
                               f"{len(doc['topics_with_message_count'])} topics to {self.bag.path}")

    def destroy_node(self):
        try:
            self.close_bag()
        finally:
            result = super().destroy_node()
        return result


def _drain(executor, *, quiet_s: float = 0.1, max_callbacks: int = 100000) -> None:
    """Run callbacks whose messages are already waiting, until none has come for ``quiet_s``
    [s wall]. Not 0: a sample the middleware has acknowledged to its publisher can reach the
    wait set a moment later (a full make test lost the last of three acknowledged messages
    on SIGTERM with a zero timeout)."""
    for _ in range(max_callbacks):
        try:
            handler, _, _ = executor.wait_for_ready_callbacks(timeout_sec=quiet_s)
        except Exception:  # ShutdownException, TimeoutException: nothing left to run
            return
        handler()
        if handler.exception() is not None:
            raise handler.exception()


def _record(node: "Recorder", stop) -> None:
    """Spin until ``stop`` (SIGINT / SIGTERM) or a limit, then drain what is queued while the
    context is still valid and, after the run's end, wait (at most ``drain_timeout_s``) for
    the task events the final summary counts; ``run_node`` then destroys the node, which
    closes the bag."""
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    while not stop.is_set() and not node.done and rclpy.ok():
        executor.spin_once(timeout_sec=0.1)
    if not rclpy.ok():
        return
    _drain(executor)
    if node.events_expected is None or node.complete:
        return
    deadline = time.monotonic() + node.drain_timeout_s
    while not node.complete and time.monotonic() < deadline and rclpy.ok():
        executor.spin_once(timeout_sec=0.05)
    if not node.complete:
        node.get_logger().warning(
            f"recorded {node.events_received} task events, the final summary counts "
            f"{node.events_expected}; gave up waiting after drain_timeout_s={node.drain_timeout_s}")


def main(argv: Optional[List[str]] = None) -> int:
    """``python -m mrta_ros.nodes.recorder --ros-args -p output_dir:=DIR ...``.

    ``common.run_node`` (the Jazzy main() shape, with rclpy's signal handlers replaced by ones
    that only set a flag) with the recorder's own loop, :func:`_record`."""
    return run_node(Recorder, argv, loop=_record, name="recorder")


if __name__ == "__main__":
    raise SystemExit(main())
