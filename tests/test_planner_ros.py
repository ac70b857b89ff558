"""Planner integration over real ROS graphs.

1. ``test_reference_inputs_over_ros``: :class:`ReferenceInputs` hosted in its own process
   (``tests/reference_host.py``) receives Path, PoseStamped, Twist and TwistStamped from this one;
   the references it reports are checked against hand-computed ones, malformed messages are
   refused with a rate-limited warning and the last valid reference is kept.
2. ``test_external_planner_closed_loop`` (slow): ``orchestrate.py run external_reference.yaml``
   with ``examples/external_planner.py`` as the planner, a separate process. From the ground
   truth recorded here: the L-path's end reached within 0.15 m, then the goal, then rest after
   the cmd_vel burst, and clearance >= 0 from the obstacle throughout.
3. ``test_two_robots`` (slow): ``orchestrate.py run two_robots.yaml``: the robots never come
   closer than the sum of their radii, neither hits an obstacle, both reach their goals.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest

from tests.ros_harness import CONFIG, REPO, NodeProcess, probe_node, spin_until

rclpy = pytest.importorskip("rclpy")

from geometry_msgs.msg import PoseStamped, Twist, TwistStamped, Vector3  # noqa: E402
from nav_msgs.msg import Odometry, Path  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from ballbot_msgs_py.conversions import parse_odometry  # noqa: E402
from ballbot_msgs_py.scenario import load_scenario  # noqa: E402
from tests.reference_host import PROBE_OFFSETS, Q_HAT  # noqa: E402

pytestmark = pytest.mark.ros

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
EXTERNAL = CONFIG / "scenarios" / "external_reference.yaml"
TWO_ROBOTS = CONFIG / "scenarios" / "two_robots.yaml"


@pytest.fixture
def ros_node():
    with probe_node("planner_test") as pair:
        yield pair


def make_path(frame, stamps_ns, xy) -> Path:
    msg = Path()
    msg.header.frame_id = frame
    for t, (x, y) in zip(stamps_ns, xy):
        pose = PoseStamped()
        pose.header.frame_id = frame
        pose.header.stamp.sec, pose.header.stamp.nanosec = divmod(int(t), 1_000_000_000)
        pose.pose.position.x, pose.pose.position.y = float(x), float(y)
        pose.pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


def make_goal(frame, x, y) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y = float(x), float(y)
    msg.pose.orientation.w = 1.0
    return msg


def probe_arrays(msg: Path):
    """(kind, positions (P, 2), velocities (P, 2)) of a reference_host probe."""
    xy = np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses])
    v = np.array([[p.pose.orientation.z, p.pose.orientation.w] for p in msg.poses])
    return msg.header.frame_id, xy, v


def test_reference_inputs_over_ros(ros_node, node_processes, tmp_path):
    node, executor = ros_node
    host = NodeProcess("tests.reference_host",
                       ["--ros-args", "-p", "nominal_speed:=0.5", "-p", "cmd_vel_timeout:=0.5",
                        "-p", "stop_deceleration:=0.5", "-p", "warning_period:=5.0",
                        "-p", "goal_topic:=goal_pose"],
                       tmp_path)
    node_processes.append(host)
    probes: list[Path] = []
    node.create_subscription(Path, "/reference_probe", probes.append, RELIABLE)
    plan = node.create_publisher(Path, "/ballbot/plan", LATCHED)
    goal = node.create_publisher(PoseStamped, "/goal_pose", 10)        # relative goal_topic
    twist = node.create_publisher(Twist, "/ballbot/cmd_vel", 10)
    stamped = node.create_publisher(TwistStamped, "/ballbot/cmd_vel_stamped", 10)

    def latest_kind():
        return probes[-1].header.frame_id if probes else None

    def settle(kind, timeout=10.0):
        assert spin_until(executor, lambda: latest_kind() == kind, timeout), (
            f"expected {kind}, got {latest_kind()}\n{host.logs()}")
        n = len(probes)
        spin_until(executor, lambda: len(probes) > n + 2, 5.0)
        return probe_arrays(probes[-1])

    # no reference: hold at the estimate
    kind, xy, v = settle("hold", 30.0)
    np.testing.assert_allclose(xy, np.tile(Q_HAT[:2], (len(PROBE_OFFSETS), 1)))
    # an untimed Path, followed at 0.5 m/s from the estimate (0.5, -0.5): 1 m, at rest after 2 s
    plan.publish(make_path("odom", [0, 0], [[1.0, -0.5], [1.5, -0.5]]))
    kind, xy, v = settle("path")
    np.testing.assert_allclose(xy[-1], [1.5, -0.5], atol=1e-9)            # probe at now + 8 s
    assert 0.0 <= xy[0, 0] - 0.5 <= 1.0 and xy[0, 1] == pytest.approx(-0.5)
    # malformed Paths: the reference stays the path, and one warning per warning_period
    bad = [make_path("base_link", [0], [[0, 0]]), make_path("odom", [], []),
           make_path("odom", [2_000_000_000, 1_000_000_000], [[0, 0], [1, 1]]),
           make_path("odom", [0, 0], [[0, 0], [math.nan, 1]])]
    for msg in bad * 5:
        plan.publish(msg)
        executor.spin_once(timeout_sec=0.01)
    goal.publish(make_goal("odom", math.inf, 0.0))
    n = len(probes)
    spin_until(executor, lambda: len(probes) > n + 25, 5.0)
    assert {probe_arrays(p)[0] for p in probes[n:]} == {"path"}
    np.testing.assert_allclose(probe_arrays(probes[-1])[1][-1], [1.5, -0.5], atol=1e-9)
    assert spin_until(executor, lambda: "refused goal" in host.logs(), 5.0), host.logs()
    logs = host.logs()
    assert logs.count("refused path") == 1, logs                          # rate-limited
    assert "path frame 'base_link'" in logs
    # a goal: straight line at 0.5 m/s from the estimate
    goal.publish(make_goal("odom", 0.5, 1.5))
    kind, xy, v = settle("goal")
    np.testing.assert_allclose(xy[-1], [0.5, 1.5], atol=1e-9)
    np.testing.assert_allclose(v[1], [0.0, 0.5], atol=1e-9)
    # cmd_vel (body frame, yaw 0): a moving reference; silence -> stop after 0.5 s, braking
    for _ in range(5):
        twist.publish(Twist(linear=Vector3(x=0.2)))
        executor.spin_once(timeout_sec=0.05)
    kind, xy, v = probe_arrays(probes[-1])
    assert kind == "cmd_vel", kind
    np.testing.assert_allclose(v, np.tile([0.2, 0.0], (len(PROBE_OFFSETS), 1)), atol=1e-9)
    np.testing.assert_allclose(np.diff(xy[:, 0]), 0.2 * np.diff(PROBE_OFFSETS), atol=1e-9)
    kind, xy, v = settle("stop")
    np.testing.assert_allclose(v[-1], [0.0, 0.0], atol=1e-12)
    # the rest point lies 0.2^2 / (2 * 0.5) = 0.04 m beyond where the reference was at staleness
    np.testing.assert_allclose(xy[-1, 1], -0.5, atol=1e-9)
    assert 0.5 + 0.04 < xy[-1, 0] < 0.5 + 0.04 + 0.2 * 1.0
    # TwistStamped in odom is accepted; in an unknown frame it is refused
    msg = TwistStamped()
    msg.header.frame_id = "world"
    msg.twist.linear.y = 0.1
    stamped.publish(msg)
    assert spin_until(executor, lambda: "refused cmd_vel" in host.logs(), 5.0), host.logs()
    assert latest_kind() == "stop"
    msg.header.frame_id = "odom"
    stamped.publish(msg)
    kind, xy, v = settle("cmd_vel")
    np.testing.assert_allclose(v[0], [0.0, 0.1], atol=1e-9)
    logs = host.logs()
    for switch in ("none -> hold", "hold -> path", "path -> goal", "goal -> cmd_vel",
                   "cmd_vel -> stop", "stop -> cmd_vel"):
        assert f"reference {switch}" in logs, logs


# ---- closed loop ----------------------------------------------------------------------------
def orchestrate(scenario, out_dir, log_path, extra=()):
    """Start ``orchestrate.py run`` as its own process group."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    log = open(log_path, "wb")
    return subprocess.Popen(
        [sys.executable, str(REPO / "orchestrate.py"), "run", str(scenario), "--out", str(out_dir),
         "--domain-id", os.environ["ROS_DOMAIN_ID"], *extra],
        cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True), log


def stop_group(proc, timeout=20.0) -> int | None:
    for sig, wait in ((signal.SIGINT, timeout), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            break
        os.killpg(proc.pid, sig)
        try:
            proc.wait(wait)
        except subprocess.TimeoutExpired:
            continue
    return proc.returncode


class TruthRecorder:
    """Ground-truth odometry of some robots, by namespace: (t [s], x, y, vx, vy) rows."""

    def __init__(self, node, namespaces):
        self.rows = {ns: [] for ns in namespaces}
        for ns in namespaces:
            topic = f"/{ns}/ballbot/ground_truth/odom" if ns else "/ballbot/ground_truth/odom"
            node.create_subscription(Odometry, topic, self._adder(ns), RELIABLE)

    def _adder(self, ns):
        def add(msg):
            stamp, x = parse_odometry(msg)        # the twist comes in base_link
            self.rows[ns].append((stamp * 1e-9, x[0], x[1], x[5], x[6]))
        return add

    def array(self, ns) -> np.ndarray:
        a = np.array(self.rows[ns]).reshape(-1, 5)
        _, first = np.unique(a[:, 0], return_index=True)          # resends repeat a stamp
        return a[first]


def clearance(track, scenario, robot_radius) -> float:
    """min over time and obstacles of ||p - O(t)|| - r - robot_radius [m]."""
    worst = math.inf
    for t, x, y, *_ in track:
        centres = scenario.obstacle_positions(t)
        _, _, radii = scenario.obstacle_arrays()
        d = np.hypot(centres[:, 0] - x, centres[:, 1] - y) - radii - robot_radius
        worst = min(worst, float(d.min()))
    return worst


def at(track, t) -> np.ndarray:
    """Ground-truth row at the first stamp >= t."""
    i = int(np.searchsorted(track[:, 0], t))
    assert i < len(track), f"no ground truth at t={t}"
    return track[i]


@pytest.mark.slow
def test_external_planner_closed_loop(ros_node, tmp_path):
    node, executor = ros_node
    scenario = load_scenario(EXTERNAL)
    truth = TruthRecorder(node, [""])
    orch, orch_log = orchestrate(EXTERNAL, tmp_path / "out", tmp_path / "orchestrate.log")
    planner_log = open(tmp_path / "planner.log", "wb")
    planner = subprocess.Popen(
        [sys.executable, str(REPO / "examples" / "external_planner.py"), "--tolerance", "0.1",
         "--timeout", "150"], cwd=REPO, env=dict(os.environ, PYTHONUNBUFFERED="1"),
        stdout=planner_log, stderr=subprocess.STDOUT, start_new_session=True)
    # While the planner's L-path is active, malformed references reach the real controller:
    # each is refused (rate-limited warning) and the robot keeps following the L (checked below).
    bad_plan = node.create_publisher(Path, "/ballbot/plan", LATCHED)
    bad_goal = node.create_publisher(PoseStamped, "/goal_pose", 10)
    bad = [make_path("base_link", [0], [[0, 0]]), make_path("odom", [], []),
           make_path("odom", [2_000_000_000, 1_000_000_000], [[0, 0], [1, 1]]),
           make_path("odom", [0, 0], [[0, 0], [math.nan, 1]])]

    def sim_time():
        rows = truth.rows[""]
        return rows[-1][0] if rows else 0.0
    injected = 0
    try:
        assert spin_until(executor, lambda: sim_time() > 2.0 or planner.poll() is not None
                          or orch.poll() is not None, 300.0)
        # the controller's subscriptions are volatile: what is sent before discovery matched
        # them is not delivered later, so the injection waits for the match
        assert spin_until(executor, lambda: bad_plan.get_subscription_count() >= 1
                          and bad_goal.get_subscription_count() >= 1, 30.0)
        for msg in bad * 3:
            bad_plan.publish(msg)
            injected += 1
            executor.spin_once(timeout_sec=0.01)
        bad_goal.publish(make_goal("odom", math.nan, 0.0))
        assert spin_until(executor, lambda: planner.poll() is not None or orch.poll() is not None,
                          600.0)
        spin_until(executor, lambda: False, 1.0)
    finally:
        stop_group(planner)
        code = stop_group(orch)
        planner_log.close()
        orch_log.close()
    text = (tmp_path / "planner.log").read_text()
    orch_text = (tmp_path / "orchestrate.log").read_text()
    assert planner.returncode == 0, f"planner failed:\n{text}\norchestrator:\n{orch_text}"
    assert code in (0, 130), orch_text
    phases = {m[1]: float(m[2]) for m in re.finditer(r"phase (\w+) t=([-\d.]+)", text)}
    track = truth.array("")
    start = at(track, phases["path_sent"])[1:3]
    end = start + np.array([1.2, 1.0])
    goal = end - np.array([0.8, 0.0])
    # the L-path's end, then the goal, from the ground truth (the planner judged by the estimate)
    assert np.linalg.norm(at(track, phases["path_done"])[1:3] - end) <= 0.15
    assert np.linalg.norm(at(track, phases["goal_done"])[1:3] - goal) <= 0.15
    # the cmd_vel burst moved the robot forward (+x, body frame at yaw ~0), then it came to rest
    moved = at(track, phases["rest"])[1] - at(track, phases["cmd_vel_start"])[1]
    assert 0.2 < moved < 0.8, moved
    rest = track[track[:, 0] >= phases["rest"] - 1.0]
    assert len(rest) > 10 and np.max(np.hypot(rest[:, 3], rest[:, 4])) < 0.05
    # the stale cmd_vel's safe stop holds a point frozen when it began; in the last second the
    # robot is still settling onto it after the braking (0.031 m of x measured, the same in
    # every run): within the safe stop's 0.1 m hold criterion, here held to half of it
    assert np.ptp(rest[:, 1]) < 0.05 and np.ptp(rest[:, 2]) < 0.05
    # CBF safety throughout
    assert clearance(track, scenario, scenario.robot_radius) >= 0.0
    # the malformed references were refused, with rate-limited warnings (warning_period 1 s wall)
    nmpc_log = (tmp_path / "out" / "logs" / "nmpc_node.log").read_text()
    refused = nmpc_log.count("refused path")
    assert injected == 12 and 1 <= refused <= 3, nmpc_log
    assert "refused goal" in nmpc_log, nmpc_log
    assert "reference path -> goal" in nmpc_log and "reference goal -> cmd_vel" in nmpc_log


@pytest.mark.slow
def test_two_robots(ros_node, tmp_path):
    node, executor = ros_node
    scenario = load_scenario(TWO_ROBOTS)
    names = [r.namespace for r in scenario.robot_specs]
    truth = TruthRecorder(node, names)
    orch, orch_log = orchestrate(TWO_ROBOTS, tmp_path / "out", tmp_path / "orchestrate.log")
    try:
        assert spin_until(executor, lambda: orch.poll() is not None, 900.0)
        spin_until(executor, lambda: False, 0.5)
    finally:
        code = stop_group(orch)
        orch_log.close()
    assert code == 0, (tmp_path / "orchestrate.log").read_text()
    tracks = [truth.array(ns) for ns in names]
    assert all(t[-1, 0] >= scenario.duration - 0.1 for t in tracks)
    # robot-robot distance at common stamps
    t1, t2 = tracks
    common, i1, i2 = np.intersect1d(t1[:, 0], t2[:, 0], return_indices=True)
    assert common.size > 0.9 * len(t1)
    gap = np.hypot(t1[i1, 1] - t2[i2, 1], t1[i1, 2] - t2[i2, 2])
    radii = sum(r.radius for r in scenario.robot_specs)
    assert gap.min() >= radii, (gap.min(), radii)
    for spec, track in zip(scenario.robot_specs, tracks):
        assert clearance(track, scenario, spec.radius) >= 0.0, spec.namespace
        final_goal = np.asarray(spec.reference.waypoints[-1])
        assert np.linalg.norm(track[-1, 1:3] - final_goal) <= 0.1, spec.namespace
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["collision"] is False
