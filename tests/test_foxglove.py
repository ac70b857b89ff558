"""Foxglove interop, checked with Foxglove's own libraries (npm, run in Node):

* a lockstep run's bag is read with ``@mcap/core`` and every message decoded with
  ``@foxglove/rosmsg2-serialization`` (schemas parsed by ``@foxglove/rosmsg``);
* during that run, a ``@foxglove/ws-protocol`` client connected to ``--foxglove`` receives
  ground truth and obstacle markers that decode to exactly the bag's messages of the same stamps;
* every topic and message path of docs/foxglove_layout.json exists in that bag;
* the bridge holds a ROS subscription only while a client watches the topic.

Skipped, with the reason, where Node or npm is missing; the npm packages are installed by
``npm ci`` into tests/js/node_modules (git-ignored) the first time.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from tests.bag_checks import mcap_file_of, metadata_counts
from tests.foxglove_js import JS, evaluate, free_port, node_or_skip, plottable, split_path
from tests.ros_harness import REPO, wait_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DURATION = 4.0
WATCHED = ("/ballbot/ground_truth/odom", "/ballbot/obstacles")
LAYOUT = REPO / "docs" / "foxglove_layout.json"


@pytest.fixture(scope="module")
def node_js():
    return node_or_skip()


@pytest.fixture(scope="module")
def live_run(node_js, tmp_path_factory):
    """A lockstep paper_moving run with a bag and the bridge, watched by a Node client."""
    base = tmp_path_factory.mktemp("foxglove")
    port = free_port()
    with open(base / "client.jsonl", "w") as out, open(base / "client.err", "w") as err:
        client = subprocess.Popen([node_js, str(JS / "live_client.mjs"),
                                   f"ws://127.0.0.1:{port}", "300", *WATCHED],
                                  stdout=out, stderr=err, cwd=JS)
        try:
            run = subprocess.run(
                [sys.executable, str(REPO / "orchestrate.py"), "run",
                 str(REPO / "config" / "scenarios" / "paper_moving.yaml"),
                 "--duration", str(DURATION), "--bag", str(base / "bag"),
                 "--out", str(base / "out"), "--foxglove", str(port), "--quiet"],
                cwd=REPO, capture_output=True, text=True, timeout=600)
            client.wait(timeout=30)          # it exits when the bridge closes the connection
        finally:
            if client.poll() is None:
                client.kill()
                client.wait()
    assert run.returncode == 0, run.stderr[-2000:]
    assert client.returncode == 0, (base / "client.err").read_text()[-2000:]
    lines = [json.loads(line) for line in (base / "client.jsonl").read_text().splitlines()]
    return base / "bag", lines


def _decoded_bag(bag, topics=None):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(mcap_file_of(bag), "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        yield from ((channel.topic, schema.name, msg)
                    for schema, channel, _m, msg in reader.iter_decoded_messages(topics=topics))


def _checksum(schema_name, msg) -> float:
    """What read_bag.mjs sums per message (its checksumOf), from mcap_ros2's decoding."""
    total = 0.0
    if hasattr(msg, "header"):
        total += msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    if schema_name == "sensor_msgs/msg/JointState" and len(msg.position):
        total += msg.position[0]
    if schema_name == "nav_msgs/msg/Odometry":
        total += msg.pose.pose.position.x
    if schema_name == "visualization_msgs/msg/MarkerArray":
        total += sum(m.pose.position.x for m in msg.markers)
    if schema_name == "rosgraph_msgs/msg/Clock":
        total += msg.clock.sec + msg.clock.nanosec * 1e-9
    return total


def test_foxglove_libraries_decode_every_message_of_a_run_bag(live_run, node_js):
    bag, _ = live_run
    res = subprocess.run([node_js, str(JS / "read_bag.mjs"), str(mcap_file_of(bag))],
                         capture_output=True, text=True, timeout=300, cwd=JS)
    assert res.returncode == 0, res.stderr[-2000:]
    read = json.loads(res.stdout)
    counts = {topic: entry["count"] for topic, entry in read["topics"].items()}
    # a topic the recorder discovered but that carried nothing (e.g. /parameter_events, which
    # depends on discovery timing) is in metadata.yaml with 0 messages and has no messages to
    # decode: every topic with messages must agree exactly
    assert ({t: n for t, n in counts.items() if n}
            == {t: n for t, n in metadata_counts(bag).items() if n})
    assert {t: n for t, n in read["statistics"].items() if n} == {t: n for t, n in counts.items() if n}
    assert counts["/ballbot/ground_truth/state"] == int(round(DURATION * 100)) + 1
    for topic in ("/tf", "/tf_static", "/robot_description", "/ballbot/obstacles"):
        assert counts.get(topic, 0) > 0, topic
    sums: dict[str, float] = {}
    for topic, schema_name, msg in _decoded_bag(bag):
        sums[topic] = sums.get(topic, 0.0) + _checksum(schema_name, msg)
    for topic, entry in read["topics"].items():
        assert entry["checksum"] == pytest.approx(sums.get(topic, 0.0), rel=1e-12, abs=1e-9), topic


def test_live_client_receives_the_bag_s_messages_during_the_run(live_run):
    bag, lines = live_run
    live = {topic: {} for topic in WATCHED}
    for line in lines:
        stamp = line["stamp"][0] * 1_000_000_000 + line["stamp"][1]
        live[line["topic"]].setdefault(stamp, line["message"])
    recorded = {topic: {} for topic in WATCHED}
    for topic, _, msg in _decoded_bag(bag, topics=list(WATCHED)):
        head = msg.header if topic.endswith("odom") else msg.markers[0].header
        recorded[topic].setdefault(head.stamp.sec * 1_000_000_000 + head.stamp.nanosec, msg)
    # best effort to the viewer: it may lose samples under load, never alter them. Niced below
    # a lockstep run that keeps both cores busy (2.2 s of wall for 4 s), the bridge may also
    # discover the sim's topics late (ground truth from t = 2.1-3.9 s in 3 of 18 runs,
    # measured), so the share is counted from the viewer's first message of each topic on
    for topic in WATCHED:
        assert live[topic], (topic, "nothing reached the viewer")
        assert set(live[topic]) <= set(recorded[topic]), topic
        first = min(live[topic])
        since_first = [s for s in recorded[topic] if s >= first]
        assert len(live[topic]) >= 0.5 * len(since_first), (topic, len(live[topic]),
                                                              len(since_first))
    odom = live["/ballbot/ground_truth/odom"]
    assert max(odom) == int(DURATION * 1e9)
    for stamp, got in odom.items():
        want = recorded["/ballbot/ground_truth/odom"][stamp]
        assert got["child_frame_id"] == want.child_frame_id
        for axis in "xyz":
            assert got["pose"]["pose"]["position"][axis] == getattr(want.pose.pose.position, axis)
            assert got["twist"]["twist"]["linear"][axis] == getattr(want.twist.twist.linear, axis)
        for axis in "xyzw":
            assert got["pose"]["pose"]["orientation"][axis] == getattr(
                want.pose.pose.orientation, axis)
    for stamp, got in live["/ballbot/obstacles"].items():
        want = recorded["/ballbot/obstacles"][stamp]
        assert [(m["ns"], m["id"]) for m in got["markers"]] == [(m.ns, m.id) for m in want.markers]
        for g, w in zip(got["markers"], want.markers):
            assert (g["pose"]["position"]["x"], g["pose"]["position"]["y"]) == (
                w.pose.position.x, w.pose.position.y)
            assert [(p["x"], p["y"]) for p in g["points"]] == [(p.x, p.y) for p in w.points]


def _layout_paths(layout):
    """(topic-or-path, panel id) of every 3D topic and every plot path of the layout."""
    for panel_id, config in layout["configById"].items():
        for topic in config.get("topics", {}):
            yield topic, panel_id
        for series in config.get("paths", []):
            yield series["value"], panel_id


def _leaves(node, seen):
    if isinstance(node, str):
        seen.append(node)
        return
    assert set(node) <= {"first", "second", "direction", "splitPercentage"}, node
    assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
    _leaves(node["first"], seen)
    _leaves(node["second"], seen)


def test_layout_is_a_foxglove_layout_whose_every_path_exists_in_the_bag(live_run):
    bag, _ = live_run
    layout = json.loads(LAYOUT.read_text())
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig",
                           "layout"}
    leaves: list[str] = []
    _leaves(layout["layout"], leaves)
    assert sorted(leaves) == sorted(layout["configById"])       # each panel placed once
    kinds = {panel_id.split("!")[0] for panel_id in leaves}
    assert kinds == {"3D", "Plot"}
    for config in layout["configById"].values():
        for series in config.get("paths", []):
            assert series["timestampMethod"] == "headerStamp" and series["enabled"] is True
    messages: dict[str, list] = {}
    for topic, _, msg in _decoded_bag(bag):
        messages.setdefault(topic, []).append(msg)
    wanted = {"/ballbot/obstacles", "/ballbot/nmpc/predicted_path", "/ballbot/plan",
              "/ballbot/ground_truth/odom", "/robot_description", "/tf", "/tf_static"}
    panel_topics = {path for path, panel in _layout_paths(layout) if panel.startswith("3D")}
    assert wanted <= panel_topics
    for path, panel in _layout_paths(layout):
        topic, rest = split_path(path, messages)
        assert messages[topic], f"{panel}: {topic} has no message in the bag"
        if rest:
            values = [v for msg in messages[topic] for v in evaluate(msg, rest)]
            assert values and all(plottable(v) for v in values), f"{panel}: {path}"


def test_bridge_subscribes_only_while_a_client_watches(node_js, tmp_path):
    import rclpy
    from std_msgs.msg import String

    port = free_port()
    bridge = subprocess.Popen([sys.executable, "-m", "ballbot_msgs_py.bridge.foxglove_bridge",
                               "--port", str(port), "--poll-interval", "0.2"],
                              cwd=REPO, stderr=open(tmp_path / "bridge.err", "w"))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("probe_publisher", context=context)
    client = None
    try:
        pub = node.create_publisher(String, "/probe", 10)

        def bridge_subscribed() -> bool:
            return any(i.node_name == "foxglove_bridge"
                       for i in node.get_subscriptions_info_by_topic("/probe"))

        assert wait_until(lambda: "serving" in (tmp_path / "bridge.err").read_text(), 60)
        time.sleep(2.0)                    # ten discovery polls: /probe is advertised by now
        assert not bridge_subscribed(), "subscribed with no client"
        with open(tmp_path / "client.jsonl", "w") as out:
            client = subprocess.Popen([node_js, str(JS / "live_client.mjs"),
                                       f"ws://127.0.0.1:{port}", "8", "/probe"],
                                      stdout=out, stderr=subprocess.DEVNULL, cwd=JS)
            assert wait_until(bridge_subscribed, 20), "no subscription once a client watches"
            k = 0
            while client.poll() is None:
                pub.publish(String(data=f"hello {k}"))
                k += 1
                time.sleep(0.05)
        got = [json.loads(line) for line in (tmp_path / "client.jsonl").read_text().splitlines()]
        assert got and all(g["message"]["data"].startswith("hello ") for g in got)
        assert wait_until(lambda: not bridge_subscribed(), 20), "still subscribed after the client"
    finally:
        if client is not None and client.poll() is None:
            client.kill()
        bridge.terminate()
        bridge.wait(timeout=10)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert bridge.returncode == 0, (tmp_path / "bridge.err").read_text()[-1000:]
