"""Latency of one control round trip over DDS: JointState out to another process and back."""

from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def run(quick: bool = False) -> dict:
    import rclpy
    from sensor_msgs.msg import JointState

    from ballbot_msgs_py.node_runtime import make_executor
    from tests.ros_harness import NodeProcess, wait_until

    count = 200 if quick else 2000
    log_dir = Path(tempfile.mkdtemp(prefix="bench_messaging_"))
    echo = NodeProcess("tests.ros_echo", ["bench/ping", "bench/pong"], log_dir, name="echo")
    rclpy.init()
    node = rclpy.create_node("bench_messaging")
    received = {}
    event = threading.Event()

    def on_pong(msg):
        received[msg.header.frame_id] = time.perf_counter_ns()
        event.set()

    pub = node.create_publisher(JointState, "bench/ping", 100)
    node.create_subscription(JointState, "bench/pong", on_pong, 100)
    executor = make_executor()
    executor.add_node(node)
    spinning = threading.Event()
    spinning.set()

    def spin():   # spin_once: the EventsExecutor's spin() never dispatches (node_runtime)
        while spinning.is_set():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    try:
        wait_until(lambda: pub.get_subscription_count() > 0 and node.count_publishers("bench/pong") > 0, 20)
        rtts = []
        msg = JointState()
        msg.name = ["x", "y", "phi_x", "phi_y", "phi_z"]
        msg.position = [0.0] * 5
        for i in range(count + 50):
            event.clear()
            msg.header.frame_id = str(i)
            sent = time.perf_counter_ns()
            pub.publish(msg)
            if not event.wait(1.0):
                continue
            if i >= 50:  # warm-up excluded
                rtts.append((received[str(i)] - sent) / 1e6)
        rtts = np.array(rtts)
        figures = {
            "round_trips": int(rtts.size), "lost": int(count - rtts.size),
            "rtt_median_ms": round(float(np.median(rtts)), 3),
            "rtt_p95_ms": round(float(np.percentile(rtts, 95)), 3),
            "rtt_max_ms": round(float(rtts.max()), 3),
        }
    finally:
        spinning.clear()
        spinner.join(timeout=2.0)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        echo.stop()
    print("| figure | value |\n|---|---|")
    for key, value in figures.items():
        print(f"| {key} | {value} |")
    return figures
