"""The repository as a ROS 2 workspace: ``colcon build``, the installed executables, ROS parameters.

One ``colcon build`` per session (the ``colcon_workspace`` fixture of tests/conftest.py). The four
INSTALLED executables are started from ``install/<pkg>/lib/<pkg>/`` with nothing but
``--ros-args``, in the reverse of the orchestrator's order, in the environment
``install/setup.bash`` sets. A separate plain-rclpy node plays the planner: it publishes one
nav_msgs/Path with the default QoS (reliable, volatile, depth 10) once the controller has matched
it. The ground truth (the sim's odometry) must reach the path's end upright. The standard
parameter services of every node (what ``ros2 param list/get/describe`` call) must show every
key of its config with its description, type and read-only flag, at the values in force.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time

import pytest

from ballbot_control.eso_node import EsoNodeConfig
from ballbot_control.nmpc_node import NmpcNodeConfig
from ballbot_msgs_py.param_specs import parameter_specs
from ballbot_obstacles.obstacles_node import ObstaclesNodeConfig
from ballbot_sim.sim_core import SimConfig
from tests.colcon_workspace import EXECUTABLES, PACKAGES
from tests.ros_harness import NodeProcess, spin_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]

CONFIGS = {"sim_node": SimConfig, "eso_node": EsoNodeConfig, "nmpc_node": NmpcNodeConfig,
           "obstacles_node": ObstaclesNodeConfig}
PACKAGE_OF = {"sim_node": "ballbot_sim", "eso_node": "ballbot_control",
              "nmpc_node": "ballbot_control", "obstacles_node": "ballbot_obstacles"}
#: The planner's path: (0, 0) -> GOAL, pose i to be reached at T0 + i * DT of sim time.
GOAL = (0.8, 0.8)
T0, DT, POSES = 1.0, 0.25, 33            # the end at t = 9 s
SIM_DURATION = 13.0
GOAL_TOLERANCE_M = 0.1
TILT_LIMIT_DEG = 10.0


def test_colcon_build_installs_the_ament_layout(colcon_workspace):
    install = colcon_workspace.install
    for package in PACKAGES:
        share = install / package / "share" / package
        assert (share / "package.xml").is_file(), package
        assert (install / package / "share" / "ament_index" / "resource_index" / "packages"
                / package).is_file(), package
        for name in EXECUTABLES[package]:
            exe = colcon_workspace.executable(package, name)
            assert exe.is_file() and exe.stat().st_mode & 0o111, exe
    for package, files in {"ballbot_sim": ("model.yaml", "sim_node.yaml"),
                           "ballbot_control": ("model.yaml", "eso_node.yaml", "nmpc_node.yaml"),
                           "ballbot_obstacles": ("obstacles_node.yaml",)}.items():
        for name in files:
            assert (install / package / "share" / package / "config" / name).is_file(), name
    scenarios = install / "ballbot_msgs_py" / "share" / "ballbot_msgs_py" / "config" / "scenarios"
    assert (scenarios / "paper_static.yaml").is_file()
    # the installed packages serve the imports, not the source checkout
    env = colcon_workspace.env()
    where = subprocess.run(
        [sys.executable, "-c",
         "import ballbot_sim, ballbot_msgs_py.resources as r; print(ballbot_sim.__file__); "
         "print(r.config_file('sim_node.yaml', 'ballbot_sim'))"],
        env=env, capture_output=True, text=True, check=True).stdout.split()
    assert all(str(install) in line for line in where), where


@pytest.mark.parametrize("command", ["run", "report", "demo", "record", "play", "info"])
def test_installed_ballbot_command_has_every_subcommand(colcon_workspace, command):
    exe = colcon_workspace.executable("ballbot_msgs_py", "ballbot")
    out = subprocess.run([str(exe), command, "--help"], env=colcon_workspace.env(),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "usage:" in out.stdout, out.stderr


def test_installed_ballbot_runs_a_scenario_from_the_install_space(colcon_workspace, tmp_path):
    """``ballbot run`` of the install, in the environment of ``install/setup.bash`` (the source
    checkout is not on PYTHONPATH; test_colcon_build_installs_the_ament_layout checks that the
    imports come from the install space there), runs a scenario to completion."""
    import json

    exe = colcon_workspace.executable("ballbot_msgs_py", "ballbot")
    scenario = (colcon_workspace.install / "ballbot_msgs_py" / "share" / "ballbot_msgs_py"
                / "config" / "scenarios" / "paper_static.yaml")
    out = subprocess.run([str(exe), "run", str(scenario), "--duration", "2", "--out",
                          str(tmp_path), "--quiet"], env=colcon_workspace.env(), cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "completed", summary


def _planner_path(t0: float = T0):
    """nav_msgs/Path built by hand, as any planner would (no ballbot code); pose i at
    ``t0 + i * DT`` [s of sim time]."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path

    msg = Path()
    msg.header.frame_id = "odom"
    for i in range(POSES):
        pose = PoseStamped()
        pose.header.frame_id = "odom"
        t_ns = int(round((t0 + i * DT) * 1e9))
        pose.header.stamp.sec, pose.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        s = i / (POSES - 1)
        pose.pose.position.x, pose.pose.position.y = GOAL[0] * s, GOAL[1] * s
        pose.pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


@pytest.fixture(scope="module")
def installed_graph(colcon_workspace, tmp_path_factory):
    """The four installed nodes, started sim first and controller last, each with --ros-args
    only; a plain rclpy planner and ground-truth listener. Yields a dict of what it saw."""
    import rclpy
    from nav_msgs.msg import Odometry, Path
    from rclpy.executors import SingleThreadedExecutor

    log_dir = tmp_path_factory.mktemp("installed_graph")
    env = colcon_workspace.env()
    scenario = (colcon_workspace.install / "ballbot_msgs_py" / "share" / "ballbot_msgs_py"
                / "config" / "scenarios" / "external_reference.yaml")
    args = {"sim_node": ["-p", f"scenario_file:={scenario}"],        # runs until stopped
            "obstacles_node": ["-p", f"scenario_file:={scenario}"],
            "eso_node": ["-p", "diagnostics_period:=0.5"],
            "nmpc_node": []}
    procs = {}
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("plain_planner", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    odom: list = []
    node.create_subscription(Odometry, "/ballbot/ground_truth/odom", odom.append, 100)
    planner = node.create_publisher(Path, "/ballbot/plan", 10)     # rclpy's default QoS
    seen = {"odom": odom, "procs": procs, "node": node, "executor": executor}
    try:
        for name in ("sim_node", "obstacles_node", "eso_node", "nmpc_node"):
            exe = colcon_workspace.executable(PACKAGE_OF[name], name)
            procs[name] = NodeProcess(name, ["--ros-args", *args[name]], log_dir, name=name,
                                      env=env, command=[str(exe)])
        assert spin_until(executor, lambda: planner.get_subscription_count() > 0, 180), \
            procs["nmpc_node"].logs()[-3000:]
        # a planner times its path from the clock it sees: sim time has run on while the
        # nodes and the match came up (lockstep paces it, not the wall clock)
        assert spin_until(executor, lambda: bool(odom), 120), procs["sim_node"].logs()[-2000:]
        seen["t0"] = max(T0, _stamp(odom[-1]) + T0)
        planner.publish(_planner_path(seen["t0"]))
        seen["published_wall"] = time.monotonic()
        yield seen
    finally:
        for proc in procs.values():
            proc.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _tilt_deg(msg) -> float:
    q = msg.pose.pose.orientation
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (q.x * q.x + q.y * q.y)))))


def _stamp(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def test_installed_nodes_follow_a_default_qos_path_upright(installed_graph):
    odom = installed_graph["odom"]
    t0 = installed_graph["t0"]
    done = t0 - T0 + SIM_DURATION
    spin_until(installed_graph["executor"], lambda: odom and _stamp(odom[-1]) >= done, 300)
    for name, proc in installed_graph["procs"].items():
        assert proc.alive(), f"{name} died:\n{proc.logs()[-2000:]}"
    assert odom and _stamp(odom[-1]) >= done, \
        installed_graph["procs"]["sim_node"].logs()[-2000:]
    end = odom[-1].pose.pose.position
    error = math.hypot(end.x - GOAL[0], end.y - GOAL[1])
    tilt = max(_tilt_deg(m) for m in odom)   # from t = 0: balancing before the path counts
    print(f"\ninstalled graph: end ({end.x:.3f}, {end.y:.3f}) m, {error:.3f} m from the path's "
          f"end, max tilt {tilt:.2f} deg, {len(odom)} odometry messages")
    assert error < GOAL_TOLERANCE_M
    assert tilt < TILT_LIMIT_DEG
    # it followed the path, not a straight dash: halfway in time, near halfway in space
    mid = min(odom, key=lambda m: abs(_stamp(m) - (t0 + DT * (POSES - 1) / 2)))
    p = mid.pose.pose.position
    assert math.hypot(p.x - GOAL[0] / 2, p.y - GOAL[1] / 2) < 0.25


def _call(node, executor, srv_type, name: str, request):
    client = node.create_client(srv_type, name)
    try:
        assert client.wait_for_service(timeout_sec=60.0), f"{name}: no service"
        future = client.call_async(request)
        assert spin_until(executor, future.done, 30.0), f"{name}: no answer"
        return future.result()
    finally:
        node.destroy_client(client)


@pytest.mark.parametrize("node_name", list(CONFIGS))
def test_parameter_services_show_every_key_with_its_description(installed_graph, node_name):
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters

    node, executor = installed_graph["node"], installed_graph["executor"]
    listed = _call(node, executor, ListParameters, f"/{node_name}/list_parameters",
                   ListParameters.Request(depth=0)).result.names
    specs = parameter_specs(CONFIGS[node_name])
    names = [s.name for s in specs]
    missing = sorted(set(names) - set(listed))
    assert not missing, f"{node_name} does not list {missing}"
    described = _call(node, executor, DescribeParameters, f"/{node_name}/describe_parameters",
                      DescribeParameters.Request(names=names)).descriptors
    kinds = {"double": ParameterType.PARAMETER_DOUBLE, "integer": ParameterType.PARAMETER_INTEGER,
             "bool": ParameterType.PARAMETER_BOOL, "string": ParameterType.PARAMETER_STRING,
             "double_array": ParameterType.PARAMETER_DOUBLE_ARRAY,
             "string_array": ParameterType.PARAMETER_STRING_ARRAY}
    for spec, descriptor in zip(specs, described):
        assert descriptor.name == spec.name
        if spec.name == "use_sim_time":
            continue                                 # rclpy's own declaration
        assert descriptor.description == spec.description() and descriptor.description, spec.name
        assert descriptor.type == kinds[spec.kind], spec.name
        assert descriptor.read_only, spec.name
        bounds = spec.doc.bounds()
        if bounds is not None and spec.kind == "double":
            assert descriptor.floating_point_range, spec.name
            assert descriptor.floating_point_range[0].from_value == pytest.approx(
                max(bounds[0], -1.8e308)), spec.name
    values = _call(node, executor, GetParameters, f"/{node_name}/get_parameters",
                   GetParameters.Request(names=names)).values
    got = dict(zip(names, values))
    assert all(v.type != ParameterType.PARAMETER_NOT_SET for v in values)
    expected = {"sim_node": {"control_rate": 50.0, "model.m_a": 4.65, "duration": 0.0,
                             "disturbance": "none"},       # from the scenario file
                "eso_node": {"diagnostics_period": 0.5, "torque_limit": 10.0,
                             "measurement_rate": 200.0},   # -p, then model.yaml's shared keys
                "nmpc_node": {"nmpc.horizon": 1.0, "control_rate": 50.0,
                              "reference.plan_topic": "ballbot/plan"},
                "obstacles_node": {"publish_rate": 50.0, "use_sim_time": True}}[node_name]
    for key, value in expected.items():
        v = got[key]
        actual = {ParameterType.PARAMETER_DOUBLE: v.double_value,
                  ParameterType.PARAMETER_STRING: v.string_value,
                  ParameterType.PARAMETER_BOOL: v.bool_value}[v.type]
        assert actual == value, (node_name, key, actual)
