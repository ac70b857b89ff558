"""One real `orchestrate.py run --bag` checked for ROS conventions other stacks rely on.

* nav_msgs/Odometry: the twist is in ``child_frame_id``. Rotated to odom by the pose's own
  orientation, it matches the time derivative of the position (central differences of the
  recorded poses, an independent truth) and has no vertical part (the ball rolls on the floor),
  while in base_link the tilted body sees a vertical component.
* TF: ``/tf`` carries odom -> base_link at every estimate, equal to the ESO odometry's pose of the
  same stamp, and odom -> base_link_ground_truth at every ground-truth instant; the bag stores
  the complete tf2_msgs/TFMessage definition (schema text), as rosbag2 would.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from tests.ros_harness import REPO

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DURATION = 2.0


@pytest.fixture(scope="module")
def run_bag(tmp_path_factory):
    base = tmp_path_factory.mktemp("interop_run")
    bag = base / "bag"
    proc = subprocess.run(
        [sys.executable, str(REPO / "orchestrate.py"), "run",
         str(REPO / "config" / "scenarios" / "paper_moving.yaml"), "--duration", str(DURATION),
         "--bag", str(bag), "--out", str(base / "out"), "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    from ballbot_msgs_py.bag.reader import BagReader
    return BagReader(bag)


def _messages(reader, topic, cls):
    from rclpy.serialization import deserialize_message
    return [deserialize_message(m.data, cls) for m in reader.messages([topic])]


def _odometry(reader, topic):
    """Unique stamps (N,) [ns], states (N, 10), body-frame linear twists (N, 3)."""
    from nav_msgs.msg import Odometry

    from ballbot_msgs_py.conversions import parse_odometry
    rows = {}
    for msg in _messages(reader, topic, Odometry):
        assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
        stamp, x = parse_odometry(msg)
        lin = msg.twist.twist.linear
        rows[stamp] = (x, np.array([lin.x, lin.y, lin.z]))
    stamps = np.array(sorted(rows))
    return (stamps, np.array([rows[s][0] for s in stamps]),
            np.array([rows[s][1] for s in stamps]))


@pytest.mark.parametrize("topic, tolerance", [("/ballbot/ground_truth/odom", 0.02),
                                              ("/ballbot/odom", 0.04)])
def test_odometry_twist_is_in_the_child_frame(run_bag, topic, tolerance):
    from ballbot_msgs_py.conversions import rotation_matrix
    stamps, states, body = _odometry(run_bag, topic)
    assert len(stamps) > 50
    t = stamps * 1e-9
    derivative = (states[2:, :2] - states[:-2, :2]) / (t[2:] - t[:-2])[:, None]
    in_odom = np.array([rotation_matrix(*x[2:5]) @ v for x, v in zip(states, body)])[1:-1]
    assert np.abs(derivative).max() > 0.2                      # the robot moved
    np.testing.assert_allclose(in_odom[:, :2], derivative, atol=tolerance)
    np.testing.assert_allclose(in_odom[:, 2], 0.0, atol=1e-9)  # rolling on the floor
    assert np.abs(body[:, 2]).max() > 0.01                     # the tilted body's frame


def test_tf_in_the_bag_matches_the_odometry(run_bag):
    from tf2_msgs.msg import TFMessage
    transforms = [tf for msg in _messages(run_bag, "/tf", TFMessage) for tf in msg.transforms]
    by_child: dict[str, dict[int, object]] = {}
    for tf in transforms:
        stamp = tf.header.stamp.sec * 1_000_000_000 + tf.header.stamp.nanosec
        by_child.setdefault(tf.child_frame_id, {})[stamp] = tf
        expected_parent = (tf.child_frame_id.replace("_link", "_mount")
                           if tf.child_frame_id.startswith("wheel_") else "odom")
        assert tf.header.frame_id == expected_parent, tf
    assert set(by_child) == {"base_link", "base_link_ground_truth",
                             "wheel_1_link", "wheel_2_link", "wheel_3_link"}
    from nav_msgs.msg import Odometry
    for child, topic in (("base_link", "/ballbot/odom"),
                         ("base_link_ground_truth", "/ballbot/ground_truth/odom")):
        odoms = {m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec: m
                 for m in _messages(run_bag, topic, Odometry)}
        assert set(by_child[child]) == set(odoms), child        # one transform per odometry
        for stamp, tf in by_child[child].items():
            pose = odoms[stamp].pose.pose
            tr, rot = tf.transform.translation, tf.transform.rotation
            assert (tr.x, tr.y, tr.z) == (pose.position.x, pose.position.y, pose.position.z)
            assert (rot.x, rot.y, rot.z, rot.w) == (pose.orientation.x, pose.orientation.y,
                                                    pose.orientation.z, pose.orientation.w)
    # at the control rate or faster: 50 Hz estimates over DURATION s
    assert len(by_child["base_link"]) >= int(DURATION * 50)
    info = {t.name: t for t in run_bag.topics}["/tf"]
    assert info.type == "tf2_msgs/msg/TFMessage" and info.schema_encoding == "ros2msg"
    assert info.schema_text.startswith("geometry_msgs/TransformStamped[] transforms")
    assert "MSG: geometry_msgs/TransformStamped" in info.schema_text
    assert "MSG: builtin_interfaces/Time" in info.schema_text


def test_robot_model_and_joint_states_in_the_bag(run_bag):
    """Recorded by default: the latched URDF and fixed frames, and the wheel joint states."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from tf2_msgs.msg import TFMessage

    from ballbot_msgs_py.conversions import parse_wheel_joint_state
    (urdf,) = _messages(run_bag, "/robot_description", String)
    (static,) = _messages(run_bag, "/tf_static", TFMessage)
    assert "<robot name=\"ballbot\">" in urdf.data
    assert {tf.child_frame_id for tf in static.transforms} == {
        "ball", "body", "wheel_1_mount", "wheel_2_mount", "wheel_3_mount"}
    joints = [parse_wheel_joint_state(m) for m in _messages(run_bag, "/joint_states", JointState)]
    assert len(joints) >= int(DURATION * 100)              # every ground-truth instant
    assert np.abs(np.array([j[3] for j in joints])).max() > 0.0   # torques applied
    qos = {t.name: t.offered_qos_profiles for t in run_bag.topics}
    assert qos["/tf_static"][0]["durability"] == "transient_local"
    assert qos["/robot_description"][0]["durability"] == "transient_local"


def test_robot_description_and_joint_states_reach_a_late_subscriber(tmp_path):
    """A viewer that joins a running run gets the URDF and the fixed frames (latched, sent long
    before it existed) and the wheels' joint_states, whose names are the URDF's joints."""
    import os
    import signal
    import time
    import xml.etree.ElementTree as ET

    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from tf2_msgs.msg import TFMessage

    from ballbot_sim.dynamics import ModelParams, wheel_directions
    log = open(tmp_path / "run.log", "wb")
    run = subprocess.Popen(
        [sys.executable, str(REPO / "orchestrate.py"), "run",
         str(REPO / "config" / "scenarios" / "paper_static.yaml"), "--duration", "60",
         "--out", str(tmp_path / "out"), "--domain-id", os.environ["ROS_DOMAIN_ID"]],
        cwd=REPO, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("late_viewer", context=context)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        running = []
        node.create_subscription(JointState, "/ballbot/ground_truth/state",
                                 running.append, QoSProfile(depth=10))
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and len(running) < 50 and run.poll() is None:
            executor.spin_once(timeout_sec=0.1)
        assert len(running) >= 50, (tmp_path / "run.log").read_text()[-3000:]
        # the run has been going for a while: now a viewer subscribes
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        got: dict[str, object] = {}
        node.create_subscription(String, "/robot_description",
                                 lambda m: got.setdefault("urdf", m.data), latched)
        node.create_subscription(TFMessage, "/tf_static",
                                 lambda m: got.setdefault("static", m), latched)
        node.create_subscription(JointState, "/joint_states",
                                 lambda m: got.setdefault("joints", m), QoSProfile(depth=10))
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and len(got) < 3:
            executor.spin_once(timeout_sec=0.1)
        assert set(got) == {"urdf", "static", "joints"}, (tmp_path / "run.log").read_text()[-3000:]
        robot = ET.fromstring(got["urdf"])
        params = ModelParams()
        links = {link.get("name") for link in robot.iter("link")}
        assert links == {"base_link", "ball", "body", *(f"wheel_{i}{suffix}" for i in (1, 2, 3)
                                                        for suffix in ("_mount", "_link"))}
        assert [float(s.get("radius")) for s in robot.iter("sphere")] == [params.r_b]
        movable = {j.get("name") for j in robot.iter("joint") if j.get("type") != "fixed"}
        assert list(got["joints"].name) == sorted(movable) == ["wheel_1", "wheel_2", "wheel_3"]
        frames = {tf.child_frame_id: tf for tf in got["static"].transforms}
        for i, (n_i, _, _) in enumerate(wheel_directions(params), start=1):
            t = frames[f"wheel_{i}_mount"].transform.translation
            # the wheel touches the ball: its centre at r_b + r_c along the contact direction
            np.testing.assert_allclose([t.x, t.y, t.z], (params.r_b + params.r_c) * n_i,
                                       atol=1e-12)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
        for sig, wait in ((signal.SIGINT, 20.0), (signal.SIGKILL, 5.0)):
            if run.poll() is None:
                os.killpg(run.pid, sig)
                try:
                    run.wait(wait)
                except subprocess.TimeoutExpired:
                    pass
        log.close()
