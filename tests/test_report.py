"""``orchestrate.py report`` on a bag written by an independent writer (rosbags, MCAP storage)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ballbot_msgs_py.obstacle_markers import ObstacleEstimate, encode
from ballbot_msgs_py.orchestrator.run_monitor import make_path, plan_samples
from ballbot_msgs_py.scenario import scenario_from_mapping
from tests.ros_harness import REPO

SCENARIO = """\
name: synthetic
duration: 5.0
robot_radius: 0.1
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0]
reference: {waypoints: [[0.0, 0.0], [3.0, 0.0]], speed: 1.0}
obstacles:
  - {position: [1.5, 0.6], velocity: [0.0, 0.0], radius: 0.3}
  - {position: [0.0, -1.0], velocity: [0.5, 0.2], radius: 0.2}
"""


def _stamp(msg, ns):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(ns), 1_000_000_000)
    return msg


def _write_bag(path, scenario):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    period = 10_000_000                                    # 100 Hz
    stamps = np.arange(0, 5_000_000_001, period)
    t = stamps * 1e-9
    ref = scenario.reference.positions(t)
    y_off = np.where(t < 3.0, 0.1 * np.sin(math.pi * t / 3.0), 0.02)
    phi_x = np.radians(6.0) * np.sin(2 * t)                # peak 6 deg
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {name: writer.add_connection(name, kind, typestore=ts) for name, kind in (
            ("/ballbot/scenario", "std_msgs/msg/String"), ("/ballbot/plan", "nav_msgs/msg/Path"),
            ("/ballbot/ground_truth/state", "sensor_msgs/msg/JointState"),
            ("/ballbot/estimate", "sensor_msgs/msg/JointState"),
            ("/ballbot/wheel_torque_cmd", "sensor_msgs/msg/JointState"),
            ("/joint_states", "sensor_msgs/msg/JointState"),
            ("/ballbot/obstacles", "visualization_msgs/msg/MarkerArray"),
            ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"))}
        writer.write(conns["/ballbot/scenario"], 0, serialize_message(String(data=SCENARIO)))
        writer.write(conns["/ballbot/plan"], 0,
                     serialize_message(make_path(*plan_samples(scenario.reference))))
        pos, vel, rad = scenario.obstacle_arrays()
        for k, ns in enumerate(stamps):
            q = [ref[k, 0], ref[k, 1] + y_off[k], phi_x[k], 0.0, 0.0]
            gt = _stamp(JointState(name=list("abcde"), position=q, velocity=[0.0] * 5), ns)
            writer.write(conns["/ballbot/ground_truth/state"], int(ns), serialize_message(gt))
            wheels = _stamp(JointState(name=["wheel_1", "wheel_2", "wheel_3"], position=[0.0] * 3,
                                       velocity=[0.0] * 3, effort=[1.0, -1.0, 0.5]), ns)
            writer.write(conns["/joint_states"], int(ns), serialize_message(wheels))
            est = _stamp(JointState(position=[q[0], q[1], q[2] + math.radians(0.5), 0.0, 0.0],
                                    velocity=[0.0] * 5, effort=[0.0] * 5), ns)
            writer.write(conns["/ballbot/estimate"], int(ns), serialize_message(est))
            if k % 2 == 0:                                 # 50 Hz grid
                obs = [ObstacleEstimate(i, pos[i] + vel[i] * t[k], vel[i], rad[i], int(ns))
                       for i in range(len(rad))]
                writer.write(conns["/ballbot/obstacles"], int(ns),
                             serialize_message(encode(obs, int(ns))))
                cmd = _stamp(JointState(effort=[1.0, -1.0, 0.5]), ns)
                writer.write(conns["/ballbot/wheel_torque_cmd"], int(ns), serialize_message(cmd))
                diag = _stamp(DiagnosticArray(status=[DiagnosticStatus(
                    name="nmpc_node: solver", values=[
                        KeyValue(key="solve_time_ms", value=str(2.0 + (k // 2) % 5)),
                        KeyValue(key="fallback_count", value="0")])]), ns)
                writer.write(conns["/diagnostics"], int(ns), serialize_message(diag))
    return t, ref, y_off, phi_x


def test_report_figures_and_metrics_from_the_bag_alone(tmp_path):
    scenario = scenario_from_mapping(__import__("yaml").safe_load(SCENARIO))
    bag = tmp_path / "bag"
    t, ref, y_off, phi_x = _write_bag(bag, scenario)
    out = tmp_path / "report"
    res = subprocess.run([sys.executable, str(REPO / "orchestrate.py"), "report", str(bag),
                          "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    for name in ("trajectory", "xy_time", "cbf", "euler", "torques", "solve_time"):
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    from ballbot_msgs_py.analysis.run_data import read_run
    wheels = read_run(bag).wheels[""]                  # the applied torques: joint_states
    np.testing.assert_array_equal(wheels.effort, np.tile([1.0, -1.0, 0.5], (len(t), 1)))
    s = json.loads((out / "summary.json").read_text())
    assert s["scenario"] == "synthetic" and s["sim_time_s"] == pytest.approx(5.0)
    assert s["final_error_m"] == pytest.approx(0.02, abs=1e-9)
    assert s["tracking_rmse_m"] == pytest.approx(math.sqrt(np.mean(y_off ** 2)), rel=1e-9)
    assert s["max_tilt_deg"] == pytest.approx(6.0, abs=1e-3)
    assert s["eso_rmse"]["angles_deg"] == pytest.approx(0.5 / math.sqrt(2), rel=1e-6)
    # clearance by hand: static obstacle (1.5, 0.6) r 0.3 + robot 0.1; the robot passes
    # x = 1.5 at t = 1.5 with y = 0.1 -> 0.5 - 0.4 = 0.1 (the moving one stays farther away).
    assert s["min_clearance_m"] == pytest.approx(0.1, abs=2e-3) and s["collision"] is False
    assert s["nmpc_solve_ms"]["median"] == 4.0 and s["nmpc_solve_ms"]["max"] == 6.0
    assert s["solver_fallbacks"] == 0


def test_report_with_a_scenario_file_overrides_the_recorded_one(tmp_path):
    scenario = scenario_from_mapping(__import__("yaml").safe_load(SCENARIO))
    bag = tmp_path / "bag"
    _write_bag(bag, scenario)
    other = tmp_path / "other.yaml"
    other.write_text(SCENARIO.replace("name: synthetic", "name: renamed")
                     .replace("radius: 0.3}", "radius: 0.55}"))
    out = tmp_path / "report"
    res = subprocess.run([sys.executable, str(REPO / "orchestrate.py"), "report", str(bag),
                          "--scenario", str(other), "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["scenario"] == "renamed"
    assert s["min_clearance_m"] == pytest.approx(0.5 - 0.65, abs=2e-3) and s["collision"] is True
