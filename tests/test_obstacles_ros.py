"""obstacles_node in its own process, driven by /clock from this test process.

Independent truths: the scenario's analytic motion p0 + v t at each message stamp, the sim-time
grid k * 20 ms, and an odometry stream whose straight-line motion we choose here.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from tests.ros_harness import NodeProcess, wait_until

rclpy = pytest.importorskip("rclpy")

from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from ballbot_msgs_py.obstacle_markers import decode  # noqa: E402
from ballbot_msgs_py.scenario import load_scenario  # noqa: E402
from tests.ros_harness import CONFIG  # noqa: E402

pytestmark = pytest.mark.ros

SCENARIO = CONFIG / "scenarios" / "paper_moving.yaml"
ODOM_TOPIC = "/robot2/ballbot/ground_truth/odom"
PERIOD_NS = 20_000_000
NOISE = 0.01
ODOM_P0 = np.array([1.0, 2.0])
ODOM_V = np.array([0.5, -0.2])


def _odom_at(t_ns: int, nan: bool = False) -> Odometry:
    msg = Odometry()
    msg.header.frame_id = "odom"
    msg.child_frame_id = "base_link"
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    p = ODOM_P0 + ODOM_V * (t_ns * 1e-9)
    msg.pose.pose.position.x = math.nan if nan else float(p[0])
    msg.pose.pose.position.y = float(p[1])
    msg.pose.pose.orientation.w = 1.0
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = float(ODOM_V[0]), float(ODOM_V[1])
    return msg


@pytest.fixture
def probe():
    rclpy.init()
    node = rclpy.create_node("obstacles_test_probe")
    received: dict[str, list[MarkerArray]] = {"/ballbot/obstacles": [], "/noisy/ballbot/obstacles": []}
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    for topic, box in received.items():
        node.create_subscription(MarkerArray, topic, box.append, reliable)
    clock_pub = node.create_publisher(Clock, "/clock", reliable)
    odom_pub = node.create_publisher(Odometry, ODOM_TOPIC, reliable)
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    yield node, executor, clock_pub, odom_pub, received
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


def _spin_for(executor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.002)


def test_broadcast_on_clock_grid_with_tracked_odometry(probe, node_processes, tmp_path):
    node, executor, clock_pub, odom_pub, received = probe
    common = ["--ros-args", "-p", f"scenario_file:={SCENARIO}"]
    node_processes.append(NodeProcess("ballbot_obstacles.obstacles_node", common + [
        "-p", f"tracked_odometry_topics:=[{ODOM_TOPIC}]", "-p", "tracked_radii:=[0.25]",
        "-p", "tracked_timeout:=0.5"], tmp_path, name="obstacles_exact"))
    node_processes.append(NodeProcess("ballbot_obstacles.obstacles_node", common + [
        "-p", f"position_noise_std:={NOISE}", "-p", "noise_seed:=7",
        "-r", "__ns:=/noisy"], tmp_path, name="obstacles_noisy"))

    def connected():
        executor.spin_once(timeout_sec=0.01)
        return (clock_pub.get_subscription_count() >= 2 and odom_pub.get_subscription_count() >= 1
                and node.count_publishers("/ballbot/obstacles") >= 1
                and node.count_publishers("/noisy/ballbot/obstacles") >= 1)

    assert wait_until(connected, 20.0), "obstacles nodes did not appear:\n" + "".join(
        p.logs() for p in node_processes)
    _spin_for(executor, 0.5)   # let the matched endpoints finish discovery both ways

    step_ns = 4_000_000        # clock every 4 ms: 4 of 5 clock instants are off the grid
    odom_until_ns = 1_000_000_000
    nan_at_ns = 400_000_000
    end_ns = 2_000_000_000
    for t_ns in range(0, end_ns + 1, step_ns):
        if t_ns % PERIOD_NS == 0 and t_ns <= odom_until_ns:
            odom_pub.publish(_odom_at(t_ns, nan=(t_ns == nan_at_ns)))
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = divmod(t_ns, 1_000_000_000)
        clock_pub.publish(clock)
        _spin_for(executor, 0.003)
    expected_stamps = list(range(0, end_ns + 1, PERIOD_NS))
    wait_until(lambda: (executor.spin_once(timeout_sec=0.01) or True) and
               len(received["/ballbot/obstacles"]) >= len(expected_stamps)
               and len(received["/noisy/ballbot/obstacles"]) >= len(expected_stamps), 10.0)
    for proc in node_processes:
        assert proc.alive(), proc.logs()

    scenario = load_scenario(SCENARIO)
    p0, v, radii = scenario.obstacle_arrays()

    # exact node: every grid instant once, obstacles at p0 + v t_k within 1e-9 m
    msgs = received["/ballbot/obstacles"]
    decoded = [decode(m, frame_id="odom") for m in msgs]
    stamps = [_stamp(m) for m in msgs]
    assert stamps == expected_stamps
    tracked_seen, deleted_tracked_at = [], None
    for msg, (obstacles, rejected), stamp in zip(msgs, decoded, stamps):
        assert rejected == []
        by_id = {o.id: o for o in obstacles}
        for i in range(len(p0)):
            ob = by_id[i]
            assert ob.stamp_ns == stamp
            np.testing.assert_allclose(ob.position, p0[i] + v[i] * stamp * 1e-9, rtol=0, atol=1e-9)
            np.testing.assert_allclose(ob.velocity, v[i], rtol=0, atol=1e-9)
            assert ob.radius == radii[i]
        if 1000 in by_id:
            ob = by_id[1000]
            tracked_seen.append(stamp)
            np.testing.assert_allclose(ob.position, ODOM_P0 + ODOM_V * stamp * 1e-9, atol=1e-9)
            np.testing.assert_allclose(ob.velocity, ODOM_V, atol=1e-9)
            assert ob.radius == 0.25
        if any(m.action == Marker.DELETE and m.id == 1000 for m in msg.markers):
            deleted_tracked_at = stamp
    # the tracked robot is present while odometry flows, through the NaN sample, and is deleted
    # once its last odometry (t = 1 s) is older than tracked_timeout = 0.5 s
    assert tracked_seen and tracked_seen[-1] == 1_500_000_000 and nan_at_ns in tracked_seen
    assert set(range(tracked_seen[0], 1_500_000_001, PERIOD_NS)) == set(tracked_seen)
    assert deleted_tracked_at == 1_520_000_000
    assert "dropped odometry" in node_processes[0].logs()

    # noisy node: within 5 sigma per axis of the analytic position, and actually noisy
    errors = []
    for msg in received["/noisy/ballbot/obstacles"]:
        obstacles, rejected = decode(msg)
        assert rejected == []
        stamp = _stamp(msg)
        for ob in obstacles:
            errors.append(ob.position - (p0[ob.id] + v[ob.id] * stamp * 1e-9))
    errors = np.array(errors)
    assert len(errors) >= 2 * len(expected_stamps)
    assert np.max(np.abs(errors)) < 5 * NOISE
    assert 0.5 * NOISE < np.std(errors) < 1.5 * NOISE


def _stamp(msg: MarkerArray) -> int:
    s = msg.markers[0].header.stamp
    return s.sec * 1_000_000_000 + s.nanosec
