"""Recorder: ros2msg schema text, the rosbag2-layout bag, and a real recording over DDS.

Layers: pure tests of ``message_definition`` / ``msg_dependencies`` /
``qos_profiles_yaml`` / ``BagWriter`` (no ROS graph; CDR from
rclpy.serialization, which needs no rclpy.init), then one ``ros``
integration test that runs ``python -m mrta_ros.nodes.recorder`` as a
subprocess on a ROS domain of its own (conftest.new_domain_id), publishes every kind of fleet message from
this process, SIGINTs the recorder and reads the bag back with
mcap / mcap_ros2.
"""
import array
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from conftest import ros_env, wait_for
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.reader import read_ros2_messages
from rclpy.serialization import serialize_message

from mrta_msgs_py import convert, qos, records, topics
from mrta_ros.nodes.recorder import (
    DELIMITER,
    METADATA_VERSION,
    BagWriter,
    message_definition,
    msg_dependencies,
    package_share_dir,
    qos_profiles,
    qos_profiles_yaml,
)

HUNG_S = 300.0  # [s wall]: only ends a hung test


def _msg_text(msg_type):
    pkg, _, leaf = msg_type.split("/")
    with open(os.path.join(package_share_dir(pkg), "msg", leaf + ".msg"), encoding="utf-8") as fh:
        return fh.read()


def assert_same(sent, got, path="msg"):
    """Field-by-field equality of an rclpy message and a decoded one (NaN == NaN)."""
    if hasattr(sent, "get_fields_and_field_types"):
        for name in sent.get_fields_and_field_types():
            assert_same(getattr(sent, name), getattr(got, name), f"{path}.{name}")
    elif isinstance(sent, (list, tuple, array.array, np.ndarray)):
        assert len(sent) == len(got), f"{path}: length {len(got)} != {len(sent)}"
        for i, (a, b) in enumerate(zip(sent, got, strict=True)):
            assert_same(a, b, f"{path}[{i}]")
    elif isinstance(sent, float):
        assert (math.isnan(sent) and math.isnan(got)) or sent == got, f"{path}: {got!r} != {sent!r}"
    elif isinstance(sent, bytes) and isinstance(got, int):  # ROS 'byte': rclpy b'\x00', mcap_ros2 0
        assert sent == bytes([got]), f"{path}: {got!r} != {sent!r}"
    else:
        assert sent == got, f"{path}: {got!r} != {sent!r}"


# ---------------------------------------------------------------------------------------
# schema text


def test_odometry_definition_is_rosbag2_concatenation():
    text = message_definition("nav_msgs/msg/Odometry")
    sections = text.split("\n" + DELIMITER + "\n")
    # Top-level text first, verbatim, with no delimiter.
    assert sections[0] == _msg_text("nav_msgs/msg/Odometry")
    # Dependencies sorted per level, depth first, each once (rosbag2_cpp's order).
    expected = ["geometry_msgs/PoseWithCovariance", "geometry_msgs/Pose", "geometry_msgs/Point",
                "geometry_msgs/Quaternion", "geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist",
                "geometry_msgs/Vector3", "std_msgs/Header", "builtin_interfaces/Time"]
    names = [s.split("\n", 1)[0] for s in sections[1:]]
    assert names == [f"MSG: {n}" for n in expected]
    for section, name in zip(sections[1:], expected, strict=True):
        pkg, leaf = name.split("/")
        assert section.split("\n", 1)[1] == _msg_text(f"{pkg}/msg/{leaf}")


@pytest.mark.parametrize("msg", [
    convert.odometry("r0", 1.5, -2.25, 0.5, 0.125, 12.5, yaw=0.75),
    convert.battery_state(0.75, True, 3.0, "r0"),
    convert.poses_to_pose_array([[0.0, 1.0], [2.5, -3.0]], [0.0, 1.0], 4.0),
    convert.clock(7.25),
    convert.metrics_array({"cost": 1.5, "delivered": 3}, 2.0),
], ids=lambda m: type(m).__name__)
def test_definition_decodes_rclpy_cdr(msg):
    """mcap_ros2 builds a decoder from our text that reads rclpy's CDR back exactly."""
    msg_type = f"{type(msg).__module__.split('.')[0]}/msg/{type(msg).__name__}"
    schema_text = message_definition(msg_type)
    from mcap_ros2._dynamic import generate_dynamic
    decode = generate_dynamic(msg_type, schema_text)[msg_type]
    assert_same(msg, decode(serialize_message(msg)))


def _fake_share(tmp_path, files):
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return lambda pkg: str(tmp_path / pkg)


def test_definition_of_toy_packages_exact(tmp_path):
    share = _fake_share(tmp_path, {
        "pkg_a/msg/Outer.msg": "# pkg_z/Nope in a comment\npkg_b/Mid mid\nInner[] inners\n"
                               "uint8 K=1\nstring<=5 s\nint32[3] xs\n",
        "pkg_a/msg/Inner.msg": "pkg_b/Mid[<=2] mids\nfloat64 v\n",
        "pkg_b/msg/Mid.msg": "Leaf leaf\n",
        "pkg_b/msg/Leaf.msg": "bool ok\n",
    })
    text = message_definition("pkg_a/msg/Outer", share_dir=share)
    bar = DELIMITER
    assert text == ("# pkg_z/Nope in a comment\npkg_b/Mid mid\nInner[] inners\nuint8 K=1\nstring<=5 s\n"
                    "int32[3] xs\n"
                    f"\n{bar}\nMSG: pkg_a/Inner\npkg_b/Mid[<=2] mids\nfloat64 v\n"
                    f"\n{bar}\nMSG: pkg_b/Mid\nLeaf leaf\n"
                    f"\n{bar}\nMSG: pkg_b/Leaf\nbool ok\n")


def test_missing_definition_names_the_type(tmp_path):
    share = _fake_share(tmp_path, {"pkg_a/msg/Outer.msg": "pkg_a/Gone g\n"})
    with pytest.raises(FileNotFoundError, match=r"pkg_a/Gone.*pkg_a/msg/Outer"):
        message_definition("pkg_a/msg/Outer", share_dir=share)
    with pytest.raises(ValueError, match="pkg/msg/Name"):
        message_definition("not_a_type", share_dir=share)


def test_cyclic_definition_terminates(tmp_path):
    # .msg files cannot be cyclic in ROS, but a bad tree must not hang the recorder.
    share = _fake_share(tmp_path, {"p/msg/A.msg": "B b\n", "p/msg/B.msg": "A a\n"})
    assert message_definition("p/msg/A", share_dir=share) == (
        f"B b\n\n{DELIMITER}\nMSG: p/B\nA a\n\n{DELIMITER}\nMSG: p/A\nB b\n")


_PRIMS = ["bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
          "int32", "uint32", "int64", "uint64", "string"]
_ident = st.from_regex(r"[a-z][a-z0-9_]{0,8}", fullmatch=True)
_custom = st.tuples(st.sampled_from(["", "other_msgs/"]), st.from_regex(r"[A-Z][A-Za-z0-9]{0,8}",
                                                                        fullmatch=True))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.one_of(st.sampled_from(_PRIMS).map(lambda p: ("", p)), _custom),
                          st.sampled_from(["", "[]", "[4]", "[<=3]"]), _ident), max_size=8))
def test_dependencies_are_exactly_the_custom_field_types(fields):
    text = "# header comment with pkg/Fake x\n" + "".join(
        f"{pkg}{name}{arr} {ident}\n" for (pkg, name), arr, ident in fields)
    expected = sorted({(pkg or "my_msgs/") + name for (pkg, name), _, _ in fields if name not in _PRIMS})
    assert msg_dependencies(text, "my_msgs") == expected


# ---------------------------------------------------------------------------------------
# QoS string and the bag writer


def test_qos_profiles_are_rosbag2_v9_names():
    """metadata.yaml v9 (Jazzy): offered_qos_profiles is a YAML list, policies by name; the
    MCAP channel metadata holds the same list as one YAML string."""
    docs = qos_profiles([qos.LATCHED, qos.STATE])
    assert [(d["history"], d["depth"], d["reliability"], d["durability"]) for d in docs] == [
        ("keep_last", 1, "reliable", "transient_local"), ("keep_last", 10, "reliable", "volatile")]
    assert docs[0]["deadline"] == {"sec": 0, "nsec": 0}
    assert docs[0]["avoid_ros_namespace_conventions"] is False
    assert yaml.safe_load(qos_profiles_yaml([qos.LATCHED, qos.STATE])) == docs
    assert qos_profiles_yaml(docs) == qos_profiles_yaml([qos.LATCHED, qos.STATE])
    assert qos_profiles_yaml([]) == "" and qos_profiles([]) == []


def test_bag_writer_roundtrip_without_ros(tmp_path):
    bag_dir = tmp_path / "run1"
    sent = {"/clock": [convert.clock(float(k)) for k in range(3)],
            "/fleet/r0/odom": [convert.odometry("r0", 1.0, 2.0, 0.0, 0.0, 1.0)]}
    with BagWriter(str(bag_dir), compression="lz4", chunk_size_bytes=64) as bag:
        bag.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        bag.add_topic("/fleet/r0/odom", "nav_msgs/msg/Odometry", offered_qos_profiles=[qos.STATE],
                      type_description_hash="RIHS01_ab")
        bag.add_topic("/fleet/r0/battery", "sensor_msgs/msg/BatteryState")
        t_ns = 1_700_000_000_000_000_000
        for topic in ("/clock", "/fleet/r0/odom"):
            for msg in sent[topic]:
                t_ns += 1000
                bag.write(topic, serialize_message(msg), t_ns, publish_time_ns=t_ns - 7)
        with pytest.raises(KeyError, match="/nope"):
            bag.write("/nope", b"", t_ns)
        with pytest.raises(ValueError, match="/clock"):
            bag.add_topic("/clock", "std_msgs/msg/String")
    assert sorted(os.listdir(bag_dir)) == ["metadata.yaml", "run1_0.mcap"]
    got = {}
    for m in read_ros2_messages(str(bag_dir / "run1_0.mcap")):
        got.setdefault(m.channel.topic, []).append(m)
        assert m.publish_time_ns == m.log_time_ns - 7
    for topic, msgs in sent.items():
        assert [m.sequence_count for m in got[topic]] == list(range(len(msgs)))
        for a, b in zip(msgs, got[topic], strict=True):
            assert_same(a, b.ros_msg)
    info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == METADATA_VERSION and info["storage_identifier"] == "mcap"
    assert info["message_count"] == 4 and info["duration"]["nanoseconds"] == 3000
    assert info["starting_time"]["nanoseconds_since_epoch"] == 1_700_000_000_000_001_000
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts == {"/clock": 3, "/fleet/r0/odom": 1, "/fleet/r0/battery": 0}
    odom = [t["topic_metadata"] for t in info["topics_with_message_count"]][1]
    assert odom == {"name": "/fleet/r0/odom", "type": "nav_msgs/msg/Odometry",
                    "serialization_format": "cdr", "offered_qos_profiles": qos_profiles([qos.STATE]),
                    "type_description_hash": "RIHS01_ab"}
    assert METADATA_VERSION == 9
    assert info["files"] == [{"path": "run1_0.mcap",
                              "starting_time": {"nanoseconds_since_epoch": 1_700_000_000_000_001_000},
                              "duration": {"nanoseconds": 3000}, "message_count": 4}]
    with open(bag_dir / "run1_0.mcap", "rb") as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == "ros2"
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert {c.compression for c in summary.chunk_indexes} == {"lz4"}
    assert yaml.safe_load(meta["rosbag2"]["serialized_metadata"])["rosbag2_bagfile_information"] == info
    channels = {c.topic: c for c in summary.channels.values()}
    assert yaml.safe_load(channels["/fleet/r0/odom"].metadata["offered_qos_profiles"]) == qos_profiles([qos.STATE])
    # A second, independent reader: rosbags (its own metadata.yaml parser, up to version 9).
    assert_rosbags_reads(bag_dir, sent, {"/fleet/r0/odom": [qos.STATE]})
    # Refuses to overwrite the bag it just wrote.
    with pytest.raises(FileExistsError, match="run1_0.mcap"):
        BagWriter(str(bag_dir))


def assert_rosbags_reads(bag_dir, sent, offered=None):
    """rosbags' rosbag2 Reader opens the bag directory (metadata.yaml v9 + the MCAP file) and
    yields the same messages, in order, per topic; QoS profiles as offered."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    got = {}
    with Reader(bag_dir) as reader:
        conns = {c.topic: c for c in reader.connections}
        for conn, _, raw in reader.messages():
            got.setdefault(conn.topic, []).append(store.deserialize_cdr(raw, conn.msgtype))
        for topic, profiles in (offered or {}).items():
            qs = conns[topic].ext.offered_qos_profiles
            assert [(q.history.name.lower(), q.depth, q.reliability.name.lower(), q.durability.name.lower())
                    for q in qs] == [(p.history.short_key, p.depth, p.reliability.short_key,
                                      p.durability.short_key) for p in profiles]
    for topic, msgs in sent.items():
        assert len(got.get(topic, [])) == len(msgs), topic
        for a, b in zip(msgs, got[topic], strict=True):
            assert_same(a, b, topic)
    return got


def test_bag_writer_rejects_bad_options(tmp_path):
    with pytest.raises(ValueError, match="compression"):
        BagWriter(str(tmp_path / "b"), compression="gzip")
    with pytest.raises(ValueError, match="chunk_size_bytes"):
        BagWriter(str(tmp_path / "c"), chunk_size_bytes=0)


# ---------------------------------------------------------------------------------------
# integration: a real recorder process over DDS


def _acked(pub) -> None:
    """Every message ``pub`` (reliable) sent is acknowledged by every matched reader: received
    by the recorder, which drains its queue on SIGINT / SIGTERM."""
    from rclpy.duration import Duration

    assert pub.wait_for_all_acked(Duration(seconds=HUNG_S)), f"hung: {pub.topic_name} not acknowledged"


@pytest.mark.ros
def test_recorder_process_records_every_topic(tmp_path, ros_domain):
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from std_msgs.msg import String

    bag_dir = tmp_path / "bag"
    robot_ids = ["r0", "r1"]
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    node = Node("recorder_test_publisher", context=ctx)
    proc = None
    try:
        expanded = topics.expand(robot_ids)
        pubs = {name: node.create_publisher(spec.msg_class, name, spec.qos)
                for name, spec in expanded.items()}
        # Latched before the recorder exists: it must still get it (transient local).
        summary = String(data='{"late": "joiner"}')
        pubs[topics.SUMMARY].publish(summary)

        proc = subprocess.Popen(
            [sys.executable, "-m", "mrta_ros.nodes.recorder", "--ros-args",
             "-p", f"output_dir:={bag_dir}", "-p", "robot_ids:=['r0','r1']",
             "-p", "compression:=zstd"],
            env=ros_env(ros_domain, tmp_path / "roslog"), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True)
        wanted = [topics.POSES, topics.odom_topic("r0"), topics.battery_topic("r0"), topics.CLOCK,
                  topics.TASK_EVENTS, topics.SUMMARY]
        for n in wanted:
            _wait_matched(pubs[n], proc)

        sent = {
            topics.POSES: [convert.poses_to_pose_array([[1.0, 2.0], [3.5, -4.0]], [0.0, 0.5], 1.0)],
            topics.odom_topic("r0"): [convert.odometry("r0", 1.0, 2.0, 0.25, -0.5, 1.0, yaw=0.5),
                                      convert.odometry("r0", 1.25, 1.5, 0.25, -0.5, 1.5, yaw=0.5)],
            topics.battery_topic("r0"): [convert.battery_state(0.625, False, 1.0, "r0")],
            topics.CLOCK: [convert.clock(k * 0.5) for k in range(4)],
            topics.TASK_EVENTS: [records.to_string_msg("task_event", {
                "task_id": f"t{k}", "event": "requested", "stamp": 0.5 * k}) for k in range(5)]
                + [records.to_string_msg("task_event", {
                    "task_id": "t0", "event": "delivered", "stamp": 9.0, "robot_id": "r0",
                    "trto": 3.5, "ttgt": 2.0, "exec_start": 4.0, "delivery": 9.0})],
        }
        for name, msgs in sent.items():
            for msg in msgs:
                pubs[name].publish(msg)
                time.sleep(0.01)
        for name in list(sent) + [topics.SUMMARY]:
            _acked(pubs[name])
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=HUNG_S)
        assert proc.returncode == 0, out
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.communicate()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)

    sent[topics.SUMMARY] = [summary]
    mcap_path = bag_dir / "bag_0.mcap"
    got = {}
    with open(mcap_path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, _message, ros_msg in reader.iter_decoded_messages():
            assert schema.name == expanded[channel.topic].msg_type
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            got.setdefault(channel.topic, []).append(ros_msg)
    for name, msgs in sent.items():
        assert len(got.get(name, [])) == len(msgs), f"{name}: got {len(got.get(name, []))}, sent {len(msgs)}"
        for a, b in zip(msgs, got[name], strict=True):
            assert_same(a, b, name)
    events = [records.decode("task_event", m.data) for m in got[topics.TASK_EVENTS]]
    assert events[-1]["trto"] == 3.5 and [e["task_id"] for e in events[:5]] == [f"t{k}" for k in range(5)]
    assert set(got) == set(sent)  # nothing recorded that was not sent

    info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == "mcap" and info["relative_file_paths"] == ["bag_0.mcap"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert set(counts) == set(expanded)  # every topic listed, r1's and unpublished ones with 0
    assert counts == {name: len(sent.get(name, [])) for name in expanded}
    assert info["message_count"] == sum(len(m) for m in sent.values()) == info["files"][0]["message_count"]
    metas = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in info["topics_with_message_count"]}
    for name in sent:
        assert metas[name]["type"] == expanded[name].msg_type
        offered = metas[name]["offered_qos_profiles"]  # v9: a list, policies by name
        assert [(p["reliability"], p["durability"]) for p in offered] == [
            ("reliable", "transient_local" if name == topics.SUMMARY else "volatile")]
        assert metas[name]["type_description_hash"].startswith("RIHS01_")
    with open(mcap_path, "rb") as fh:
        summary_rec = make_reader(fh).get_summary()
    starts = [c.message_start_time for c in summary_rec.chunk_indexes]
    assert info["starting_time"]["nanoseconds_since_epoch"] == min(starts)


def _wait_matched(pub, proc):
    def alive():
        assert proc.poll() is None, f"recorder exited early:\n{proc.communicate()[0]}"

    wait_for(lambda: pub.get_subscription_count() > 0, HUNG_S, f"no subscription on {pub.topic_name}",
             check=alive)


@pytest.mark.ros
def test_recorder_extra_topic_sigterm_and_duration_limit(tmp_path, ros_domain):
    """A non-mrta extra topic is found by type in the graph; SIGTERM finalises like
    SIGINT; max_duration_s ends a run by itself with exit 0."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from std_msgs.msg import String

    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    node = Node("recorder_test_extra", context=ctx)
    procs = []
    try:
        chatter = node.create_publisher(String, "/extra/chatter", qos.EVENTS)
        cmd = [sys.executable, "-m", "mrta_ros.nodes.recorder", "--ros-args"]
        proc = subprocess.Popen(cmd + ["-p", f"output_dir:={tmp_path / 'a'}",
                                       "-p", "topics:=['/extra/chatter']"],
                                env=ros_env(ros_domain, tmp_path / "roslog"), stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        procs.append(proc)
        _wait_matched(chatter, proc)
        for k in range(3):
            chatter.publish(String(data=f"hello {k}"))
        _acked(chatter)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=HUNG_S)
        assert proc.returncode == 0, out

        limited = subprocess.Popen(cmd + ["-p", f"output_dir:={tmp_path / 'b'}", "-p", "max_duration_s:=1.0"],
                                   env=ros_env(ros_domain, tmp_path / "roslog"), stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT, text=True)
        procs.append(limited)
        out, _ = limited.communicate(timeout=HUNG_S)
        assert limited.returncode == 0, out
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)

    got = [m.ros_msg.data for m in read_ros2_messages(str(tmp_path / "a" / "a_0.mcap"))
           if m.channel.topic == "/extra/chatter"]
    assert got == [f"hello {k}" for k in range(3)]
    info = yaml.safe_load((tmp_path / "a" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    extra = [t for t in info["topics_with_message_count"] if t["topic_metadata"]["name"] == "/extra/chatter"]
    assert extra[0]["message_count"] == 3 and extra[0]["topic_metadata"]["type"] == "std_msgs/msg/String"
    info_b = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info_b["message_count"] == 0
    assert len(info_b["topics_with_message_count"]) == len(topics.expand([]))
    assert list(read_ros2_messages(str(tmp_path / "b" / "b_0.mcap"))) == []
