"""Benchmark: obstacles_node holds its 50 Hz publish rate with 200 obstacles.

``python -m tests.bench_obstacles [--quick]``. Starts obstacles_node (own process) on
``many_obstacles_200.yaml`` with the estimator on, drives ``/clock`` at 500 Hz paced by the wall
clock, and receives ``ballbot/obstacles`` raw (no deserialization in the probe). Also times the
pure core (snapshot + template encoding) in-process.
"""

from __future__ import annotations

import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tests.ros_harness import CONFIG, NodeProcess, isolate_environment, wait_until

SCENARIO = CONFIG / "scenarios" / "many_obstacles_200.yaml"


def _core_timing(n_iter: int) -> dict:
    from ballbot_obstacles.fast_markers import TemplateEncoder
    from ballbot_obstacles.prediction import EstimatorConfig
    from ballbot_msgs_py.scenario import load_scenario
    from ballbot_obstacles.world import ObstacleWorld, WorldConfig

    pos, vel, rad = load_scenario(SCENARIO).obstacle_arrays()
    world = ObstacleWorld(pos, vel, rad, (), WorldConfig(0.01, 0, True, EstimatorConfig()))
    enc = TemplateEncoder()
    times = []
    for k in range(n_iter):
        t0 = time.perf_counter()
        s = world.snapshot(k * 20_000_000)
        enc.encode_bytes(s.ids, s.positions, s.velocities, s.radii, s.stamp_ns, s.deleted_ids)
        times.append(time.perf_counter() - t0)
    t = np.array(times[1:]) * 1e3   # the first call builds the template
    return {"core_ms_median": float(np.median(t)), "core_ms_p95": float(np.percentile(t, 95))}


def run(quick: bool = False) -> dict:
    isolate_environment()
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from visualization_msgs.msg import MarkerArray

    duration = 3.0 if quick else 10.0
    figures = _core_timing(50 if quick else 300)
    log_dir = Path(tempfile.mkdtemp(prefix="bench_obstacles_"))
    proc = NodeProcess("ballbot_obstacles.obstacles_node", [
        "--ros-args", "-p", f"scenario_file:={SCENARIO}",
        "-p", "use_estimator:=true", "-p", "position_noise_std:=0.01"], log_dir)
    rclpy.init()
    node = rclpy.create_node("bench_obstacles_probe")
    arrivals: list[tuple[float, int]] = []

    def on_raw(data: bytes) -> None:
        sec, nsec = struct.unpack_from("<iI", data, 8)   # first marker's header.stamp
        arrivals.append((time.monotonic(), sec * 1_000_000_000 + nsec))

    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(MarkerArray, "ballbot/obstacles", on_raw, qos, raw=True)
    pub = node.create_publisher(Clock, "/clock", qos)
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    try:
        ok = wait_until(lambda: (executor.spin_once(timeout_sec=0.01) or True)
                        and pub.get_subscription_count() >= 1
                        and node.count_publishers("ballbot/obstacles") >= 1, 20.0)
        if not ok:
            raise RuntimeError("obstacles_node did not start:\n" + proc.logs())
        time.sleep(0.5)
        start = time.monotonic()
        k = 0
        while True:
            now = time.monotonic() - start
            if now > duration:
                break
            while k * 0.002 <= now:
                msg = Clock()
                msg.clock.sec, msg.clock.nanosec = divmod(k * 2_000_000, 1_000_000_000)
                pub.publish(msg)
                k += 1
            executor.spin_once(timeout_sec=0.001)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        proc.stop()
    stamps = [s for _, s in arrivals]
    expected = int(duration * 50) + 1
    arrive = np.array([a for a, _ in arrivals])
    lag = [(a - start) - s * 1e-9 for a, s in arrivals]
    figures.update({
        "obstacles": 200,
        "target_rate_hz": 50.0,
        "published_rate_hz": (len(stamps) - 1) / (arrive[-1] - arrive[0]) if len(stamps) > 1 else 0.0,
        "grid_instants_missed": expected - len(set(stamps)),
        "stamps_on_grid": all(s % 20_000_000 == 0 for s in stamps),
        "latency_ms_p95": float(np.percentile(lag, 95) * 1e3) if lag else float("nan"),
    })
    print("| figure | value |\n|---|---|")
    for key, value in figures.items():
        print(f"| {key} | {value:.3f} |" if isinstance(value, float) else f"| {key} | {value} |")
    return figures


if __name__ == "__main__":
    run(quick="--quick" in sys.argv)
