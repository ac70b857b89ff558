"""Bag format without a ROS graph: schema text, QoS forms, what BagWriter writes, and how
BagReader and the CLI treat damaged input. Checked with independent readers (mcap + mcap_ros2,
rosbags) wherever a file is involved."""

from __future__ import annotations

import os
import subprocess
import sys
import time
import zlib
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ballbot_msgs_py.bag import offered_qos as bag_qos
from ballbot_msgs_py.bag.reader import BagReader, format_info
from ballbot_msgs_py.bag.writer import BagWriter
from ballbot_msgs_py.errors import BagError
from ballbot_msgs_py.bag.msg_definitions import (DELIMITER, find_definition_file, message_definition,
                                             type_hash)
from tests.bag_checks import (REAL_BAGS, check_bag_independently, decode_with_mcap_ros2,
                              mcap_file_of)

REPO = Path(__file__).resolve().parent.parent
ORCH = [sys.executable, str(REPO / "orchestrate.py")]


# --- schema text (rosbag2's ros2msg) ----------------------------------------------------------

def _sections(text: str) -> list[tuple[str, str]]:
    """[(type named by the delimiter or "" for the root, section text)]."""
    parts = text.split("\n" + DELIMITER)
    out = [("", parts[0])]
    for part in parts[1:]:
        head, _, body = part.partition("\n")
        assert head.startswith("MSG: "), head
        out.append((head[5:], body))
    return out


def test_schema_is_msg_text_then_dependencies_depth_first_once():
    d = message_definition("nav_msgs/msg/Odometry")
    assert d.encoding == "ros2msg"
    sections = _sections(d.text)
    assert sections[0][1] == find_definition_file("nav_msgs/msg/Odometry", ".msg").read_text()
    names = [n for n, _ in sections[1:]]
    # rosbag2 visits the dependencies of each file in sorted order, depth first
    assert names == ["geometry_msgs/PoseWithCovariance", "geometry_msgs/Pose",
                     "geometry_msgs/Point", "geometry_msgs/Quaternion",
                     "geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist",
                     "geometry_msgs/Vector3", "std_msgs/Header", "builtin_interfaces/Time"]
    assert len(names) == len(set(names))
    for name, body in sections[1:]:
        assert body == find_definition_file(name, ".msg").read_text()
    assert ("\n" + "=" * 80 + "\nMSG: builtin_interfaces/Time\n") in d.text


def test_schema_structure_matches_a_real_rosbag2_bag():
    """Same delimiters and dependency order as rosbag2 wrote (only the .msg comments differ)."""
    from mcap.reader import make_reader

    path = REAL_BAGS / "rosbag2_lone_mcap_parameter_events_service_events" / "only_topics.mcap"
    if not path.exists():
        pytest.skip(f"{path} not present")
    with open(path, "rb") as f:
        schemas = make_reader(f).get_summary().schemas.values()
    for schema in schemas:
        if schema.name.startswith("rosbag2_interfaces/"):
            continue  # not installed here
        ours = _sections(message_definition(schema.name).text)
        theirs = _sections(schema.data.decode())
        assert [n for n, _ in ours] == [n for n, _ in theirs], schema.name


def test_unknown_type_has_unknown_encoding_and_type_hash_comes_from_json():
    assert message_definition("nobody_msgs/msg/Nothing").encoding == "unknown"
    assert type_hash("sensor_msgs/msg/JointState").startswith("RIHS01_")
    assert type_hash("nobody_msgs/msg/Nothing") == ""


# --- QoS forms --------------------------------------------------------------------------------

V8 = ("- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: "
      "9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n"
      "  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
      "  avoid_ros_namespace_conventions: false")


def test_v8_integer_enums_and_v9_strings_parse_the_same():
    v8 = bag_qos.parse_profiles(V8)
    assert v8 == [{"history": "unknown", "depth": 0, "reliability": "reliable",
                   "durability": "volatile", "deadline": bag_qos.INFINITE,
                   "lifespan": bag_qos.INFINITE, "liveliness": "automatic",
                   "liveliness_lease_duration": bag_qos.INFINITE,
                   "avoid_ros_namespace_conventions": False}]
    v9_text = bag_qos.dump_profiles(v8)
    assert v9_text == V8.replace("history: 3", "history: unknown").replace(
        "reliability: 1", "reliability: reliable").replace(
        "durability: 2", "durability: volatile").replace("liveliness: 1", "liveliness: automatic")
    assert bag_qos.parse_profiles(v9_text) == v8
    assert bag_qos.parse_profiles(yaml.safe_load(v9_text)) == v8   # metadata.yaml v9: a list


def test_foxy_infinities_become_infinite_and_offers_combine():
    foxy = V8.replace("9223372036", "2147483647").replace("854775807", "4294967295")
    assert bag_qos.parse_profiles(foxy)[0]["deadline"] == bag_qos.INFINITE
    reliable_tl = dict(bag_qos.default_profile(), durability="transient_local")
    best_effort = dict(bag_qos.default_profile(), reliability="best_effort")
    assert bag_qos.combine_offers([reliable_tl])["durability"] == "transient_local"
    both = bag_qos.combine_offers([reliable_tl, best_effort])
    assert (both["reliability"], both["durability"]) == ("best_effort", "volatile")
    with pytest.raises(BagError):
        bag_qos.parse_profiles("- history: [")


# --- writing ----------------------------------------------------------------------------------

def _joint_state(i: int, *, effort: bool = False) -> bytes:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    msg = JointState(name=["x", "y"], position=[float(i), 2.0], effort=[1.0] if effort else [])
    msg.header.stamp.sec = i
    return serialize_message(msg)


def _odometry(i: int) -> bytes:
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    msg = Odometry()
    msg.header.stamp.sec = i
    return serialize_message(msg)


def write_bag(path: Path, n: int = 600, chunk_size: int = 8192, **kw) -> list[tuple]:
    """A bag with /js (n), /odom (n/2) and /empty (0); returns the written (topic, log, pub,
    data) in write order."""
    profiles = [dict(bag_qos.default_profile(), durability="transient_local")]
    written = []
    with BagWriter(path, chunk_size=chunk_size, **kw) as w:
        w.add_topic("/js", "sensor_msgs/msg/JointState", offered_qos_profiles=profiles)
        w.add_topic("/odom", "nav_msgs/Odometry")
        w.add_topic("/empty", "nav_msgs/msg/Path")
        t0 = 1_700_000_000_000_000_000
        for i in range(n):
            item = ("/js", t0 + i * 1_000_000, t0 + i * 1_000_000 - 777, _joint_state(i))
            w.write(item[0], item[3], item[1], item[2])
            written.append(item)
            if i % 2 == 0:
                item = ("/odom", t0 + i * 1_000_000 + 5, t0 + i * 1_000_000, _odometry(i))
                w.write(item[0], item[3], item[1], item[2])
                written.append(item)
    return written


def test_written_bag_is_read_by_mcap_ros2_and_rosbags_with_consistent_counts(tmp_path):
    write_bag(tmp_path / "bag")
    # payloads from serialize_message: up to 8 bytes of its size estimate after the CDR
    counts = check_bag_independently(tmp_path / "bag", strict=False)
    assert counts == {"/js": 600, "/odom": 300, "/empty": 0}


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_compressed_chunks_are_read_by_independent_readers(tmp_path, compression):
    write_bag(tmp_path / "bag", n=200, compression=compression)
    assert check_bag_independently(tmp_path / "bag", strict=False) == {
        "/js": 200, "/odom": 100, "/empty": 0}


def test_rosbag2_layout_and_records(tmp_path):
    from mcap.reader import make_reader

    written = write_bag(tmp_path / "mybag")
    assert sorted(p.name for p in (tmp_path / "mybag").iterdir()) == ["metadata.yaml",
                                                                       "mybag_0.mcap"]
    meta = yaml.safe_load((tmp_path / "mybag" / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["mybag_0.mcap"]
    assert info["message_count"] == 900
    js = next(t for t in info["topics_with_message_count"] if t["topic_metadata"]["name"] == "/js")
    qos = js["topic_metadata"]["offered_qos_profiles"]
    assert isinstance(qos, list) and qos[0]["durability"] == "transient_local"
    assert qos[0]["history"] == "keep_last" and qos[0]["reliability"] == "reliable"
    assert js["topic_metadata"]["type_description_hash"] == type_hash("sensor_msgs/msg/JointState")
    with open(tmp_path / "mybag" / "mybag_0.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        channel = next(c for c in summary.channels.values() if c.topic == "/js")
        assert bag_qos.parse_profiles(channel.metadata["offered_qos_profiles"]) == \
            [bag_qos.normalize_profile(q) for q in qos]
        assert len(summary.chunk_indexes) > 5
        assert all(ci.message_index_offsets for ci in summary.chunk_indexes)
        records = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert len(records) == 1
        assert yaml.safe_load(records[0].metadata["serialized_metadata"]) == info
        got = [(ch.topic, m.log_time, m.publish_time, m.data)
               for _, ch, m in reader.iter_messages(log_time_order=False)]
    assert got == written  # bytes and both times untouched


def test_summary_crc_is_valid(tmp_path):
    import struct

    write_bag(tmp_path / "bag", n=50)
    data = mcap_file_of(tmp_path / "bag").read_bytes()
    footer = data[-8 - 29:-8]
    opcode, length, summary_start, offset_start, crc = struct.unpack("<BQQQI", footer)
    assert (opcode, length) == (0x02, 20)
    expected = zlib.crc32(data[summary_start:-8 - 29 + 1 + 8 + 16])
    assert crc == expected


def test_chunks_reach_the_disk_while_writing(tmp_path):
    """What a SIGKILL leaves: every flushed chunk is readable from the unfinished file."""
    w = BagWriter(tmp_path / "bag", chunk_size=4096, flush_interval=60)
    w.add_topic("/js", "sensor_msgs/msg/JointState")
    for i in range(400):
        w.write("/js", _joint_state(i), 1000 + i)
    assert w.stats.chunks_flushed >= 10
    reader = BagReader(tmp_path / "bag")
    assert reader.info.damaged
    n = reader.info.message_count
    assert 400 - n < 4096 // 60  # only the open chunk is missing
    assert [m.log_time for m in reader.messages()] == [1000 + i for i in range(n)]
    # the time-based flush: an idle chunk goes out once it is flush_interval old
    w.flush_interval = 0.05
    time.sleep(0.06)
    w.poll()
    assert BagReader(tmp_path / "bag").info.message_count == 400
    w.close()
    assert not BagReader(tmp_path / "bag").info.damaged


def test_writer_refuses_a_non_empty_directory(tmp_path):
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "x").write_text("x")
    with pytest.raises(BagError, match="not empty"):
        BagWriter(tmp_path / "bag")


# --- reading ----------------------------------------------------------------------------------

def test_reader_orders_by_log_time_and_filters(tmp_path):
    write_bag(tmp_path / "bag", n=100)
    reader = BagReader(tmp_path / "bag")
    times = [m.log_time for m in reader.messages()]
    assert times == sorted(times) and len(times) == 150
    js = list(reader.messages(topics=["/js"], start_ns=times[50]))
    assert all(m.topic == "/js" and m.log_time >= times[50] for m in js)
    assert reader.info.topic("/js").type == "sensor_msgs/msg/JointState"
    assert reader.info.topic("/js").offered_qos_profiles[0]["durability"] == "transient_local"
    text = format_info(reader.info)
    assert "Messages:          150" in text and "Count: 100" in text


@pytest.fixture(scope="module")
def sample_mcap(tmp_path_factory) -> tuple[bytes, list[tuple[int, int]]]:
    """A bag's bytes and, per chunk, (end offset of the chunk record, messages up to it)."""
    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    d = tmp_path_factory.mktemp("sample")
    write_bag(d / "bag", n=300, chunk_size=2048)
    path = mcap_file_of(d / "bag")
    cumulative, total = [], 0
    with open(path, "rb") as f:
        for ci in make_reader(f).get_summary().chunk_indexes:
            f.seek(ci.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(f))
            total += sum(isinstance(r, Message) for r in breakup_chunk(chunk))
            cumulative.append((ci.chunk_start_offset + ci.chunk_length, total))
    return path.read_bytes(), cumulative


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fraction=st.floats(min_value=0.0, max_value=1.0))
def test_any_truncation_gives_bag_error_or_the_complete_chunks(tmp_path, sample_mcap, fraction):
    data, chunks = sample_mcap
    cut = int(len(data) * fraction)
    path = tmp_path / f"cut_{cut}.mcap"
    path.write_bytes(data[:cut])
    try:
        reader = BagReader(path)
    except BagError as exc:
        assert cut < 8 + 30, (cut, exc)   # only when not even the header survives
        return
    complete = max([n for end, n in chunks if end <= cut] + [0])
    if cut < len(data):
        assert reader.info.damaged
    assert reader.info.message_count == complete or cut >= chunks[-1][0]
    assert sum(1 for _ in reader.messages()) == reader.info.message_count


def test_flipped_byte_is_found_by_verify_and_bad_chunk_skipped(tmp_path):
    write_bag(tmp_path / "bag", n=300, chunk_size=2048)
    path = mcap_file_of(tmp_path / "bag")
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0xFF
    path.write_bytes(bytes(data))
    info = BagReader(path, verify=True).info
    assert info.damaged and any("corrupt chunk" in p for p in info.problems)
    assert 300 < info.message_count < 450
    with pytest.raises(BagError, match="corrupt chunk"):
        sum(1 for _ in BagReader(path).messages())


@pytest.mark.parametrize("make, expected", [
    (lambda d: (d / "f.mcap").write_bytes(b""), "empty file"),
    (lambda d: (d / "f.mcap").write_bytes(os.urandom(5000)), "not an MCAP file"),
    (lambda d: (d / "f.mcap").write_bytes(b"\x89MCA"), "truncated"),
    (lambda d: (d / "f.mcap").mkdir(), "not a bag"),
    (lambda d: None, "no such file"),
])
def test_unreadable_inputs_raise_one_line_bag_errors(tmp_path, make, expected):
    make(tmp_path)
    with pytest.raises(BagError, match=expected) as err:
        BagReader(tmp_path / "f.mcap")
    assert "\n" not in str(err.value)


def test_bad_metadata_yaml_and_missing_files(tmp_path):
    write_bag(tmp_path / "bag", n=10)
    meta = tmp_path / "bag" / "metadata.yaml"
    good = meta.read_text()
    meta.write_text("rosbag2_bagfile_information: [")
    with pytest.raises(BagError, match="invalid YAML"):
        BagReader(tmp_path / "bag")
    meta.write_text(good.replace("storage_identifier: mcap", "storage_identifier: sqlite3"))
    with pytest.raises(BagError, match="sqlite3"):
        BagReader(tmp_path / "bag")
    meta.write_text(good.replace("version: 9", "version: 12"))
    with pytest.raises(BagError, match="unsupported metadata version"):
        BagReader(tmp_path / "bag")
    meta.write_text(good)
    mcap_file_of(tmp_path / "bag").rename(tmp_path / "elsewhere.mcap")
    with pytest.raises(BagError, match="missing"):
        BagReader(tmp_path / "bag")


def test_directory_without_metadata_reads_its_own_mcap(tmp_path):
    write_bag(tmp_path / "bag", n=10)
    (tmp_path / "bag" / "metadata.yaml").unlink()
    info = BagReader(tmp_path / "bag").info
    assert info.message_count == 15 and not info.damaged
    assert any("metadata.yaml missing" in p for p in info.problems)


# --- the info CLI on damaged input ------------------------------------------------------------

def _cli(*args, timeout=60):
    return subprocess.run(ORCH + list(args), capture_output=True, text=True, timeout=timeout,
                          cwd=REPO)


def _one_error_line(res, expected: str):
    lines = [l for l in res.stderr.splitlines() if l.strip()]
    assert len(lines) == 1, res.stderr
    assert "error:" in lines[0] and expected in lines[0], lines[0]
    assert "Traceback" not in res.stderr + res.stdout


def test_info_cli_on_truncated_random_empty_and_empty_dir(tmp_path):
    write_bag(tmp_path / "bag", n=600, chunk_size=4096)
    data = mcap_file_of(tmp_path / "bag").read_bytes()
    (tmp_path / "trunc.mcap").write_bytes(data[: len(data) // 2])
    (tmp_path / "random.mcap").write_bytes(os.urandom(20000))
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "emptydir").mkdir()

    res = _cli("info", str(tmp_path / "trunc.mcap"))
    assert res.returncode == 1
    _one_error_line(res, "truncated")
    assert "Readable part:" in res.stdout and "complete chunk(s)" in res.stdout
    readable = BagReader(tmp_path / "trunc.mcap").info.message_count
    assert 0 < readable < 900 and f"Messages:          {readable}" in res.stdout

    for name, expected in (("random.mcap", "not an MCAP file"), ("empty.mcap", "empty file"),
                           ("emptydir", "not a bag"), ("missing", "no such file")):
        res = _cli("info", str(tmp_path / name))
        assert res.returncode == 2, (name, res.stderr)
        _one_error_line(res, expected)
        assert res.stdout == ""


def test_info_cli_on_a_good_bag(tmp_path):
    write_bag(tmp_path / "bag", n=100)
    res = _cli("info", str(tmp_path / "bag"))
    assert res.returncode == 0, res.stderr
    assert "Messages:          150" in res.stdout
    assert "Topic: /js" in res.stdout and "Count: 100" in res.stdout
    assert "Type: sensor_msgs/msg/JointState" in res.stdout


def test_play_cli_refuses_damaged_and_unreadable_bags_without_ros(tmp_path):
    (tmp_path / "random.mcap").write_bytes(os.urandom(1000))
    res = _cli("play", str(tmp_path / "random.mcap"))
    assert res.returncode == 1
    _one_error_line(res, "not an MCAP file")
    res = _cli("play", str(tmp_path / "nothing"))
    assert res.returncode == 1
    _one_error_line(res, "no such file")


def test_record_cli_refuses_a_non_empty_output_dir(tmp_path):
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "x").write_text("x")
    res = _cli("record", "-o", str(tmp_path / "bag"), "--all")
    assert res.returncode == 1
    _one_error_line(res, "not empty")


@pytest.mark.parametrize("command", ["record", "play", "info"])
def test_bag_commands_have_help(command):
    res = _cli(command, "--help")
    assert res.returncode == 0 and "usage:" in res.stdout


def test_decode_helper_sees_every_message(tmp_path):
    write_bag(tmp_path / "bag", n=20)
    assert decode_with_mcap_ros2(mcap_file_of(tmp_path / "bag")) == {"/js": 20, "/odom": 10}


def test_serialize_message_leaves_8_bytes_after_an_empty_float64_sequence():
    # The bytes on the wire are exact (live bags pass rosbags' strict check); the 8 extra bytes
    # are rclpy.serialization.serialize_message's: its buffer is sized by rmw's estimate.
    from rclpy.serialization import serialize_message
    from rosbags.serde import SerdeError
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import JointState

    from tests.bag_checks import rosbags_deserialize

    ts = get_typestore(Stores.ROS2_JAZZY)
    raw = serialize_message(JointState(name=["a"], position=[1.0, 2.0, 3.0]))
    with pytest.raises(SerdeError):
        rosbags_deserialize(ts, raw, "sensor_msgs/msg/JointState")
    message = rosbags_deserialize(ts, raw, "sensor_msgs/msg/JointState", strict=False)
    exact = ts.serialize_cdr(message, "sensor_msgs/msg/JointState")
    assert len(raw) - len(exact) == 8
    full = serialize_message(JointState(name=["a"], position=[1.0], velocity=[2.0], effort=[3.0]))
    assert rosbags_deserialize(ts, full, "sensor_msgs/msg/JointState").effort.tolist() == [3.0]
    # the same message through the middleware (publisher -> raw subscription) is exact
    assert len(_through_the_middleware(JointState(name=["a"], position=[1.0, 2.0, 3.0]))) == \
        len(exact)


def _through_the_middleware(msg) -> bytes:
    import time

    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("cdr_probe", context=context)
    got: list[bytes] = []
    try:
        pub = node.create_publisher(type(msg), "/cdr_probe", 10)
        node.create_subscription(type(msg), "/cdr_probe", got.append, 10, raw=True)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 20.0
        while not got and time.monotonic() < deadline:
            pub.publish(msg)
            executor.spin_once(timeout_sec=0.1)
        assert got, "no message came back through the middleware"
        return got[0]
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_take_until_quiet_waits_for_quiet_and_is_bounded():
    from ballbot_msgs_py.bag.recorder import take_until_quiet

    now = [0.0]

    def sleep(seconds):
        now[0] += seconds

    arrivals = iter([3, 0, 0, 2, 0] + [0] * 100)   # a late pair after 10 ms of quiet
    total = take_until_quiet(lambda: next(arrivals), quiet=0.05, limit=0.5,
                             clock=lambda: now[0], sleep=sleep, poll=0.005)
    assert total == 5
    assert 0.015 + 0.05 - 1e-9 <= now[0] <= 0.015 + 0.05 + 0.005 + 1e-9  # quiet after the last

    now[0] = 0.0                                     # a stream that never goes quiet
    assert take_until_quiet(lambda: 1, quiet=0.05, limit=0.5, clock=lambda: now[0],
                            sleep=sleep, poll=0.005) == 101
    assert now[0] == pytest.approx(0.5)
