"""QoS matrix over a real ROS graph: each input, published with the profiles other stacks use.

For every input a node subscribes to from outside the ballbot graph, this process publishes with

* ``default``: rclpy's default (reliable, volatile, keep last 10): Nav2, RViz, most planners;
* ``sensor``: ``qos_profile_sensor_data`` (best effort, volatile, keep last 5);
* ``latched``: reliable, transient local, depth 1 (a latched plan, the orchestrator's own);

and checks, from the receiving node's own counters, that what docs/QOS.md promises happens:

* Path and goal (ReferenceInputs, the controller's subscription code, hosted by
  ``tests/reference_host.py``): default and latched accepted; sensor refused by DDS
  (reliability), and the node logs that once, naming the topic and the policy, and counts it;
* ``cmd_vel`` and ``cmd_vel_stamped``: all three accepted;
* other robots' odometry (the real obstacles_node, driven by a best-effort ``/clock``): all three
  accepted, seen as tracked robots in its MarkerArray.
"""

from __future__ import annotations

import time

import pytest

from tests.ros_harness import CONFIG, NodeProcess, probe_node, spin_until

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped  # noqa: E402
from nav_msgs.msg import Odometry, Path  # noqa: E402
from rclpy.qos import (DurabilityPolicy, QoSProfile, ReliabilityPolicy,  # noqa: E402
                       qos_profile_sensor_data)
from rosgraph_msgs.msg import Clock  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from ballbot_msgs_py import obstacle_markers  # noqa: E402
from ballbot_msgs_py.conversions import diagnostic_values, odometry_msg  # noqa: E402

pytestmark = pytest.mark.ros

PROFILES = {
    "default": QoSProfile(depth=10),
    "sensor": qos_profile_sensor_data,
    "latched": QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL),
}
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def ros_node():
    with probe_node("qos_matrix_test") as pair:
        yield pair


def _path() -> Path:
    msg = Path()
    msg.header.frame_id = "odom"
    for x in (0.5, 1.0):
        pose = PoseStamped()
        pose.header.frame_id = "odom"
        pose.pose.position.x, pose.pose.position.y = x, -0.5
        pose.pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


def _goal() -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = "odom"
    msg.pose.position.x, msg.pose.orientation.w = 1.0, 1.0
    return msg


def _stamped() -> TwistStamped:
    msg = TwistStamped()
    msg.header.frame_id = "base_link"
    msg.twist.linear.x = 0.1
    return msg


#: input -> (type, topic, message factory, counter key, profiles that must be accepted)
INPUTS = {
    "plan": (Path, "/ballbot/plan", _path, "reference_path_accepted", {"default", "latched"}),
    "goal": (PoseStamped, "/goal_pose", _goal, "reference_goal_accepted", {"default", "latched"}),
    "cmd_vel": (Twist, "/ballbot/cmd_vel", lambda: Twist(), "reference_cmd_vel_accepted",
                set(PROFILES)),
    "cmd_vel_stamped": (TwistStamped, "/ballbot/cmd_vel_stamped", _stamped,
                        "reference_cmd_vel_accepted", set(PROFILES)),
}


def test_reference_inputs_qos_matrix(ros_node, node_processes, tmp_path):
    node, executor = ros_node
    host = NodeProcess("tests.reference_host", ["--ros-args", "-p", "warning_period:=0.01"], tmp_path)
    node_processes.append(host)
    counts: list[dict[str, str]] = []
    node.create_subscription(DiagnosticArray, "/reference_counts",
                             lambda m: counts.append(diagnostic_values(m.status[0])), RELIABLE)
    assert spin_until(executor, lambda: bool(counts), 60.0), host.logs()

    def counter(key: str) -> int:
        return int(counts[-1][key])

    results = {}
    for name, (msg_type, topic, make, key, accepted) in INPUTS.items():
        for profile_name, profile in PROFILES.items():
            pub = node.create_publisher(msg_type, topic, profile)
            before = counter(key)
            events_before = counter("incompatible_qos_events")
            if profile_name in accepted:
                assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 10.0), (
                    f"{name}/{profile_name}: no match\n{host.logs()}")
            else:   # the host's subscription must see the publisher and refuse it
                assert spin_until(executor, lambda: counter("incompatible_qos_events")
                                  > events_before, 10.0), f"{name}/{profile_name}\n{host.logs()}"
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and counter(key) == before:
                pub.publish(make())
                spin_until(executor, lambda: counter(key) > before, 0.1)
            results[(name, profile_name)] = counter(key) > before
            node.destroy_publisher(pub)
    expected = {(name, p): p in spec[4] for name, spec in INPUTS.items() for p in PROFILES}
    assert results == expected, host.logs()
    # refused by DDS, and said so: one line per (topic, policy), though 2 publishers were refused
    logs = host.logs()
    for topic in ("/ballbot/plan", "/goal_pose"):
        lines = [line for line in logs.splitlines() if f"incompatible QoS on {topic}:" in line]
        assert len(lines) == 1, logs
        assert "RELIABILITY" in lines[0], lines[0]
    assert counter("incompatible_qos_events") == 2, counts[-1]


def test_tracked_odometry_qos_matrix(ros_node, node_processes, tmp_path):
    """The real obstacles_node tracks three robots whose odometry comes with the three profiles."""
    node, executor = ros_node
    names = list(PROFILES)
    topics = [f"/{p}_robot/ballbot/odom" for p in names]
    obstacles = NodeProcess("ballbot_obstacles.obstacles_node", [
        "--ros-args", "-p", f"scenario_file:={CONFIG / 'scenarios' / 'paper_static.yaml'}",
        "-p", "include_scenario_obstacles:=false",
        "-p", f"tracked_odometry_topics:=[{','.join(topics)}]",
        "-p", "tracked_radii:=[0.2,0.2,0.2]", "-p", "tracked_timeout:=100.0"], tmp_path)
    node_processes.append(obstacles)
    markers: list[MarkerArray] = []
    node.create_subscription(MarkerArray, "/ballbot/obstacles", markers.append, RELIABLE)
    clock = node.create_publisher(Clock, "/clock", qos_profile_sensor_data)
    pubs = [node.create_publisher(Odometry, t, PROFILES[p]) for t, p in zip(topics, names)]
    assert spin_until(executor, lambda: all(p.get_subscription_count() > 0 for p in pubs)
                      and clock.get_subscription_count() > 0, 60.0), obstacles.logs()
    seen: set[int] = set()
    t_ns = 0
    deadline = time.monotonic() + 15.0
    while time.monotonic() < deadline and len(seen) < 3:
        t_ns += 20_000_000
        for i, pub in enumerate(pubs):
            x = [float(i), 1.0, 0, 0, 0, 0, 0, 0, 0, 0]
            pub.publish(odometry_msg(t_ns, x))
        spin_until(executor, lambda: False, 0.02)
        clock.publish(Clock(clock=odometry_msg(t_ns, [0] * 10).header.stamp))
        spin_until(executor, lambda: False, 0.02)
        for msg in markers:
            seen |= {ob.id for ob in obstacle_markers.decode(msg).obstacles}
        markers.clear()
    assert seen == {1000, 1001, 1002}, (seen, obstacles.logs())
    assert "incompatible QoS" not in obstacles.logs()


def test_example_planner_uses_only_default_qos():
    """examples/external_planner.py (driven in closed loop by
    tests/test_planner_ros.py::test_external_planner_closed_loop: Path, then goal, then cmd_vel)
    creates every publisher and subscription with rclpy's default QoS (depth 10), as a plain
    Nav2-style planner would."""
    import ast

    from tests.ros_harness import REPO
    tree = ast.parse((REPO / "examples" / "external_planner.py").read_text())
    calls = [node for node in ast.walk(tree) if isinstance(node, ast.Call)
             and isinstance(node.func, ast.Attribute)
             and node.func.attr in ("create_publisher", "create_subscription")]
    assert len(calls) == 4                 # plan, goal, cmd_vel publishers; odom subscription
    for call in calls:
        qos_arg = call.args[-1]
        assert isinstance(qos_arg, ast.Constant) and qos_arg.value == 10, ast.dump(call)
    assert "QoSProfile" not in (REPO / "examples" / "external_planner.py").read_text()


def test_orchestrator_plan_reaches_late_and_restarted_volatile_subscribers(ros_node):
    """The controller's plan subscription is volatile (it must accept volatile planners), so a
    latched plan's history never reaches it: the orchestrator's monitor re-sends the plan on
    every new match. Checked with the monitor spun by the EventsExecutor (as in a run) and a
    subscriber created late, twice (a restarted controller)."""
    import threading

    from ballbot_msgs_py.node_runtime import make_executor
    from ballbot_msgs_py.orchestrator.run_monitor import RunMonitor
    from ballbot_msgs_py.qos import RELIABLE_INPUT
    from ballbot_msgs_py.scenario import load_scenario
    node, executor = ros_node
    path = CONFIG / "scenarios" / "paper_static.yaml"
    monitor = RunMonitor(load_scenario(path), path.read_text())
    monitor_executor = make_executor()
    monitor_executor.add_node(monitor)
    stop = threading.Event()
    spinner = threading.Thread(target=lambda: [monitor_executor.spin_once(timeout_sec=0.05)
                                               for _ in iter(stop.is_set, True)], daemon=True)
    spinner.start()
    try:
        expected = len(monitor._plans[0][1].poses)
        spin_until(executor, lambda: False, 1.0)          # the plan was published long ago
        for attempt in range(2):
            got: list[Path] = []
            sub = node.create_subscription(Path, "/ballbot/plan", got.append, RELIABLE_INPUT)
            assert spin_until(executor, lambda: bool(got), 10.0), f"attempt {attempt}"
            assert len(got[0].poses) == expected
            node.destroy_subscription(sub)
            spin_until(executor, lambda: False, 0.5)
    finally:
        stop.set()
        spinner.join(2.0)
        monitor_executor.shutdown()
        monitor.destroy_node()
