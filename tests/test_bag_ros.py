"""Bags against a live ROS graph: every process is real (recorder, publishers, player,
subscriber), in the test session's private domain. Counts prove nothing is dropped; byte-for-byte
sequences prove order; a SIGKILLed recording is still readable up to its last chunk."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from ballbot_msgs_py.bag.reader import BagReader
from ballbot_msgs_py.bag.msg_definitions import type_hash
from tests.bag_checks import check_bag_independently, mcap_file_of
from tests.ros_harness import NodeProcess, wait_until

pytestmark = pytest.mark.ros

#: The demo graph's streams (topics.py) at their rates, plus a 1 kHz stream.
GRAPH = [
    ("/clock", "rosgraph_msgs/msg/Clock", 1000),
    ("/ballbot/measurement", "sensor_msgs/msg/JointState", 500),
    ("/ballbot/ground_truth/state", "sensor_msgs/msg/JointState", 500),
    ("/ballbot/ground_truth/odom", "nav_msgs/msg/Odometry", 500),
    ("/ballbot/estimate", "sensor_msgs/msg/JointState", 500),
    ("/ballbot/odom", "nav_msgs/msg/Odometry", 500),
    ("/ballbot/wheel_torque_cmd", "sensor_msgs/msg/JointState", 50),
    ("/ballbot/obstacles", "visualization_msgs/msg/MarkerArray", 50),
]


def _pub_args(streams, seconds: float, out: Path) -> list[str]:
    args = ["pub", "--out", str(out)]
    for name, type_name, rate in streams:
        args += ["--topic", f"{name}:{type_name}:{rate}:{int(rate * seconds)}"]
    return args


def _recorder(tmp_path: Path, name: str, *args: str) -> NodeProcess:
    return NodeProcess("orchestrate", ["record", "-o", str(tmp_path / name), *args],
                       tmp_path / "logs", name=f"recorder_{name}")


def _wait_file(path: Path, proc: NodeProcess, timeout: float) -> dict:
    assert wait_until(lambda: path.exists() or not proc.alive(), timeout), proc.logs()
    assert path.exists(), proc.logs()
    time.sleep(0.1)
    return json.loads(path.read_text())


def _indexes(bag: Path, topic: str) -> list[int]:
    """The index each recorded message carries (tests/bag_graph.py), in log-time order."""
    from rclpy.serialization import deserialize_message

    from ballbot_msgs_py.bag.ros_types import import_message_class

    reader = BagReader(bag)
    cls = import_message_class(reader.info.topic(topic).type)
    out = []
    for m in reader.messages(topics=[topic]):
        msg = deserialize_message(m.data, cls)
        stamp = (msg.clock if hasattr(msg, "clock") else
                 msg.markers[0].header.stamp if hasattr(msg, "markers") else msg.header.stamp)
        out.append(stamp.sec)
    return out


def test_record_the_demo_graph_without_drops(tmp_path, node_processes):
    recorder = _recorder(tmp_path, "bag", "--all")
    node_processes.append(recorder)
    seconds = 4.0
    pub = NodeProcess("tests.bag_graph", _pub_args(GRAPH, seconds, tmp_path / "pub.json"),
                      tmp_path / "logs", name="pub")
    node_processes.append(pub)
    sent = _wait_file(tmp_path / "pub.json", pub, 90)["published"]
    time.sleep(0.5)
    assert recorder.stop(timeout=20) == 0, recorder.logs()
    assert "Traceback" not in recorder.logs()

    # tests.bag_graph publishes bytes made by serialize_message (serialized once, for the
    # rate), so rmw's 8 extra bytes after an empty float64[] travel with its JointStates
    counts = check_bag_independently(tmp_path / "bag", strict=False)
    for name, _type, rate in GRAPH:
        assert sent[name] == int(rate * seconds)
        assert counts[name] == sent[name], (name, counts[name], sent[name])
        # in order, none missing, none twice
        assert _indexes(tmp_path / "bag", name) == list(range(sent[name])), name

    info = BagReader(tmp_path / "bag").info
    js = info.topic("/ballbot/measurement")
    assert js.offered_qos_profiles and js.offered_qos_profiles[0]["reliability"] == "reliable"
    assert js.type_hash == type_hash("sensor_msgs/msg/JointState")
    # log time = receive time: after the send time, and close to it on one machine
    first = next(BagReader(tmp_path / "bag").messages(topics=["/ballbot/measurement"]))
    assert 0 <= first.log_time - first.publish_time < 2_000_000_000


def test_topics_appearing_later_are_discovered(tmp_path, node_processes):
    recorder = _recorder(tmp_path, "bag", "--topics", "/late/a", "/late/b", "--poll-interval",
                         "0.2")
    node_processes.append(recorder)
    time.sleep(2.0)  # recording, nothing published yet
    pubs = []
    for k, name in enumerate(("/late/a", "/late/b")):
        streams = [(name, "sensor_msgs/msg/JointState", 200)]
        pubs.append(NodeProcess("tests.bag_graph", _pub_args(streams, 2.0, tmp_path / f"{k}.json"),
                                tmp_path / "logs", name=f"pub{k}"))
        node_processes.append(pubs[-1])
        time.sleep(1.0)
    sent = [_wait_file(tmp_path / f"{k}.json", p, 60)["published"] for k, p in enumerate(pubs)]
    assert recorder.stop(timeout=20) == 0, recorder.logs()
    counts = check_bag_independently(tmp_path / "bag", strict=False)  # serialize_message bytes
    assert counts == {"/late/a": sent[0]["/late/a"], "/late/b": sent[1]["/late/b"]} == \
        {"/late/a": 400, "/late/b": 400}


def test_sigterm_finalizes_and_duration_stops(tmp_path, node_processes):
    recorder = _recorder(tmp_path, "bag", "--topics", "/t", "--duration", "3")
    node_processes.append(recorder)
    pub = NodeProcess("tests.bag_graph", _pub_args([("/t", "std_msgs/msg/String", 100)], 1.0,
                                                   tmp_path / "p.json"),
                      tmp_path / "logs", name="pub")
    node_processes.append(pub)
    _wait_file(tmp_path / "p.json", pub, 60)
    assert wait_until(lambda: not recorder.alive(), 30), "--duration did not stop the recorder"
    assert recorder.popen.returncode == 0, recorder.logs()
    assert check_bag_independently(tmp_path / "bag") == {"/t": 100}

    recorder = _recorder(tmp_path, "bag2", "--all")
    node_processes.append(recorder)
    assert wait_until(lambda: (tmp_path / "bag2").exists(), 30)
    time.sleep(1.0)
    os.killpg(recorder.pid, signal.SIGTERM)
    assert wait_until(lambda: not recorder.alive(), 20)
    assert recorder.popen.returncode == 0, recorder.logs()
    assert (tmp_path / "bag2" / "metadata.yaml").exists()
    assert not BagReader(tmp_path / "bag2").info.damaged


def test_sigkill_leaves_everything_up_to_the_last_chunk(tmp_path, node_processes):
    """Chunks are flushed every 0.5 s (or 256 KiB): a kill -9 loses at most the open chunk."""
    recorder = _recorder(tmp_path, "bag", "--topics", "/k")
    node_processes.append(recorder)
    pub = NodeProcess("tests.bag_graph", _pub_args([("/k", "sensor_msgs/msg/JointState", 1000)],
                                                   8.0, tmp_path / "p.json"),
                      tmp_path / "logs", name="pub")
    node_processes.append(pub)
    assert wait_until(lambda: "subscribed to /k" in recorder.logs(), 60), recorder.logs()
    time.sleep(3.0)
    killed_at = time.time_ns()
    os.killpg(recorder.pid, signal.SIGKILL)
    assert wait_until(lambda: not recorder.alive(), 10)

    reader = BagReader(tmp_path / "bag")
    info = reader.info
    assert info.damaged
    n = info.topic("/k").message_count
    assert n > 1000, n
    # a contiguous prefix of what was published, in order
    assert _indexes(tmp_path / "bag", "/k") == list(range(n))
    last = max(m.log_time for m in reader.messages())
    # lost: the open chunk (<= 0.5 s, the flush interval) plus whatever the recorder had not yet
    # taken from its queue; on an idle machine the gap is ~0.5 s, 3 s leaves room for a busy CI
    assert killed_at - last < 3e9, (killed_at - last) / 1e9

    res = subprocess.run(
        [sys.executable, "orchestrate.py", "info", str(tmp_path / "bag")],
        capture_output=True, text=True, cwd=Path(__file__).resolve().parent.parent, timeout=60)
    assert res.returncode == 1
    assert f"Count: {n}" in res.stdout and "Readable part:" in res.stdout
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr


def test_replay_with_clock_delivers_every_message_in_order(tmp_path, node_processes):
    # a bag of a live graph
    recorder = _recorder(tmp_path, "bag", "--all")
    node_processes.append(recorder)
    streams = GRAPH[:2] + GRAPH[6:]   # clock 1 kHz, measurement 500 Hz, torque, obstacles
    pub = NodeProcess("tests.bag_graph", _pub_args(streams, 3.0, tmp_path / "p.json"),
                      tmp_path / "logs", name="pub")
    node_processes.append(pub)
    _wait_file(tmp_path / "p.json", pub, 60)
    time.sleep(0.5)
    assert recorder.stop(timeout=20) == 0
    bag = tmp_path / "bag"
    chosen = ["/ballbot/measurement", "/ballbot/wheel_torque_cmd", "/ballbot/obstacles"]
    expected = {t: [hashlib.sha1(m.data).hexdigest()
                    for m in BagReader(bag).messages(topics=[t])] for t in chosen}
    types = {t.name: t.type for t in BagReader(bag).info.topics}

    sub_args = ["sub", "--out", str(tmp_path / "sub.json"), "--timeout", "60"]
    for t in chosen:
        sub_args += ["--topic", f"{t}:{types[t]}", "--expect", str(len(expected[t]))]
    sub_args += ["--topic", "/clock:rosgraph_msgs/msg/Clock", "--expect", "1"]
    sub = NodeProcess("tests.bag_graph", sub_args, tmp_path / "logs", name="sub")
    node_processes.append(sub)
    assert wait_until(lambda: "READY" in sub.logs(), 60), sub.logs()
    # /clock is asked for too: with --clock the player's clock replaces the recorded one
    player = NodeProcess("orchestrate", ["play", str(bag), "--clock", "--topics", *chosen,
                                         "/clock", "--wait-for-subscribers", "30"],
                         tmp_path / "logs", name="player")
    node_processes.append(player)
    assert wait_until(lambda: not player.alive(), 90), player.logs()
    assert player.popen.returncode == 0, player.logs()
    assert "/clock from the bag is not replayed" in player.logs()
    got = _wait_file(tmp_path / "sub.json", sub, 60)
    for t in chosen:
        assert got[t] == expected[t], (t, len(got[t]), len(expected[t]))
    # ~100 Hz over 3 s of bag time, not the 3000 recorded /clock messages
    assert 150 < len(got["/clock"]) < 1000, len(got["/clock"])


def test_player_options_rate_offset_loop(tmp_path, node_processes):
    """--start-offset skips the start; --loop plays it again; --rate is accepted."""
    from tests.test_bag_format import write_bag

    write_bag(tmp_path / "bag", n=200)   # /js 200 at 1 ms spacing, /odom 100
    reader = BagReader(tmp_path / "bag")
    js = [hashlib.sha1(m.data).hexdigest() for m in reader.messages(topics=["/js"])]
    sub = NodeProcess("tests.bag_graph", ["sub", "--out", str(tmp_path / "s.json"), "--topic",
                                          "/js:sensor_msgs/msg/JointState", "--expect", "250",
                                          "--timeout", "40", "--grace", "1"],
                      tmp_path / "logs", name="sub")
    node_processes.append(sub)
    assert wait_until(lambda: "READY" in sub.logs(), 60)
    player = NodeProcess("orchestrate", ["play", str(tmp_path / "bag"), "--topics", "/js",
                                         "--start-offset", "0.1", "--loop", "--rate", "2",
                                         "--wait-for-subscribers", "30"],
                         tmp_path / "logs", name="player")
    node_processes.append(player)
    got = _wait_file(tmp_path / "s.json", sub, 60)["/js"]
    player.stop()
    tail = js[100:]                      # 0.1 s offset at 1 ms spacing
    assert got[:100] == tail and got[100:200] == tail   # looped


def test_recorder_class_in_process(tmp_path, node_processes):
    """The orchestrator can embed BagRecorder in its own node and executor."""
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from ballbot_msgs_py.bag.recorder import BagRecorder, RecorderOptions

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("embedding_node", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    recorder = BagRecorder(node, RecorderOptions(output=tmp_path / "bag", topics=["/emb"]),
                           log=lambda line: None)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        pub = NodeProcess("tests.bag_graph", _pub_args([("/emb", "std_msgs/msg/String", 200)],
                                                       1.0, tmp_path / "p.json"),
                          tmp_path / "logs", name="pub")
        node_processes.append(pub)
        _wait_file(tmp_path / "p.json", pub, 60)
    finally:
        executor.shutdown()
        recorder.close()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert recorder.counts() == {"/emb": 200}
    assert check_bag_independently(tmp_path / "bag") == {"/emb": 200}
    assert Counter(m.topic for m in BagReader(tmp_path / "bag").messages()) == {"/emb": 200}
    assert mcap_file_of(tmp_path / "bag").name == "bag_0.mcap"


def test_drain_all_without_an_executor_keeps_every_message_in_receive_order(tmp_path,
                                                                          node_processes):
    """The CLI's loop (no executor): discover and drain by hand, two streams at once."""
    import rclpy

    from ballbot_msgs_py.bag.recorder import BagRecorder, RecorderOptions

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("draining_node", context=context)
    recorder = BagRecorder(node, RecorderOptions(output=tmp_path / "bag", topics=["/a", "/b"]),
                           log=lambda line: None)
    drained = []
    try:
        pub = NodeProcess("tests.bag_graph", _pub_args([("/a", "std_msgs/msg/String", 500),
                                                        ("/b", "std_msgs/msg/String", 100)],
                                                       1.0, tmp_path / "p.json"),
                          tmp_path / "logs", name="pub")
        node_processes.append(pub)
        while not (tmp_path / "p.json").exists() and pub.alive():
            recorder.discover()
            drained.append(recorder.drain_all())
            time.sleep(0.02)
        time.sleep(0.2)
        drained.append(recorder.drain_all())
    finally:
        recorder.close()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert recorder.counts() == {"/a": 500, "/b": 100}
    assert max(drained) > 1  # a drain takes a burst, not one message per wake-up
    assert check_bag_independently(tmp_path / "bag") == {"/a": 500, "/b": 100}
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String

    messages = list(BagReader(tmp_path / "bag").messages())
    for topic, count in (("/a", 500), ("/b", 100)):
        indexes = [int(deserialize_message(m.data, String).data)
                   for m in messages if m.topic == topic]
        assert indexes == list(range(count))


def test_player_paces_by_log_time_and_rate(tmp_path):
    """In-process: a 0.6 s bag takes ~0.3 s at --rate 2 and ~0.6 s at rate 1 (no subscriber)."""
    import threading

    import rclpy

    from ballbot_msgs_py.bag.player import BagPlayer, PlayerOptions
    from tests.test_bag_format import write_bag

    write_bag(tmp_path / "bag", n=600)   # 1 ms spacing: 0.6 s
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("pacing_node", context=context)
    try:
        durations = {}
        for rate in (1.0, 2.0):
            player = BagPlayer(node, BagReader(tmp_path / "bag"),
                               PlayerOptions(rate=rate, clock=True, ack_timeout=0.1),
                               log=lambda line: None)
            t0 = time.monotonic()
            stats = player.play(threading.Event())
            durations[rate] = time.monotonic() - t0
            player.close()
            assert stats.published == {"/js": 600, "/odom": 300, "/empty": 0}
            assert stats.clock_messages >= 55   # 100 Hz over 0.6 s of bag time
        assert 0.55 < durations[1.0] < 2.0, durations   # paced: never faster than the bag
        assert 0.27 < durations[2.0] < durations[1.0], durations
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_use_sim_time_logs_clock_time(tmp_path, node_processes):
    """--use-sim-time: log times come from /clock (here 1 s of sim time per message)."""
    recorder = _recorder(tmp_path, "bag", "--topics", "/clock", "/st", "--use-sim-time")
    node_processes.append(recorder)
    streams = [("/clock", "rosgraph_msgs/msg/Clock", 200), ("/st", "std_msgs/msg/String", 100)]
    pub = NodeProcess("tests.bag_graph", _pub_args(streams, 2.0, tmp_path / "p.json"),
                      tmp_path / "logs", name="pub")
    node_processes.append(pub)
    _wait_file(tmp_path / "p.json", pub, 60)
    time.sleep(0.3)
    assert recorder.stop(timeout=20) == 0, recorder.logs()
    assert "sim time /clock found" in recorder.logs()
    messages = list(BagReader(tmp_path / "bag").messages())
    assert messages
    # sim time runs from 0 to 399 s here; wall-clock times would be ~1.7e18 ns
    assert all(m.log_time <= 400 * 10**9 for m in messages)
    assert max(m.log_time for m in messages) > 300 * 10**9
    assert all(m.publish_time > 10**18 for m in messages)   # send time stays wall time
