"""Benchmark of the simulator: RK4 steps per second at 1 kHz, and the node's lockstep RTF.

``run(quick)`` returns the figures and prints a markdown table. The node figure uses a trivial
responder (this process answers every control instant with zero torque), so it measures the
sim plus one DDS round trip per control period, not a controller.
"""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np

from ballbot_sim.sim_core import SimConfig, SimCore


def pure_loop(periods: int) -> dict:
    """Integrate ``periods`` control periods in-process (no ROS)."""
    core = SimCore(SimConfig())
    core.warm(True)
    core.apply(0, np.array([0.1, -0.1, 0.05]))
    start = time.perf_counter()
    for _ in range(periods):
        core.advance_control_period()
    wall = time.perf_counter() - start
    return {"steps_per_s": core.steps / wall, "pure_rtf": core.t_ns / 1e9 / wall}


def node_lockstep(duration: float) -> dict:
    """Run sim_node in lockstep for ``duration`` sim seconds against a zero-torque responder."""
    from tests.ros_harness import NodeProcess, isolate_environment
    isolate_environment()
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from ballbot_msgs_py import conversions as cv
    from ballbot_msgs_py.qos import DIAGNOSTICS, STREAM

    rclpy.init()
    node = rclpy.create_node("bench_sim_responder")
    pub = node.create_publisher(JointState, "ballbot/wheel_torque_cmd", STREAM)
    zero = np.zeros(3)
    first = []
    diags = []

    def on_measurement(msg):
        t = cv.stamp_to_ns(msg.header.stamp)
        if not first:
            first.append(time.monotonic())
        if t % 20_000_000 == 0:
            pub.publish(cv.torque_cmd_msg(t, zero))

    node.create_subscription(JointState, "ballbot/measurement", on_measurement, STREAM)
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: diags.append(cv.diagnostic_values(m.status[0])), DIAGNOSTICS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    with tempfile.TemporaryDirectory() as tmp:
        proc = NodeProcess("ballbot_sim.sim_node", [
            "--ros-args", "-p", f"duration:={duration}"], tmp, name="bench_sim")
        try:
            deadline = time.monotonic() + 60 + 10 * duration
            while proc.alive() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            end = time.monotonic()
            for _ in range(10):
                executor.spin_once(timeout_sec=0.01)
        finally:
            proc.stop()
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    wall = end - first[0] if first else float("nan")
    sim_rtf = float(diags[-1]["rtf"]) if diags else float("nan")
    return {"node_lockstep_rtf": duration / wall, "node_reported_rtf": sim_rtf}


def run(quick: bool = False) -> dict:
    """Return the figures; ``quick`` shortens both runs."""
    out = pure_loop(100 if quick else 1000)
    out.update(node_lockstep(2.0 if quick else 10.0))
    print("| figure | value |\n|---|---|")
    print(f"| RK4 steps/s at 1 kHz (pure loop) | {out['steps_per_s']:.0f} |")
    print(f"| pure-loop real-time factor | {out['pure_rtf']:.1f} |")
    print(f"| sim_node lockstep RTF, trivial responder | {out['node_lockstep_rtf']:.2f} |")
    print(f"| RTF reported in the sim's diagnostics | {out['node_reported_rtf']:.2f} |")
    return out


if __name__ == "__main__":
    run(quick=bool(os.environ.get("QUICK")))
