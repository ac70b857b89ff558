"""Test helper for tests/test_netns.py: the controller side's listener, run inside a namespace.

``python -m tests.netns_peer SCENARIO.yaml OUT.json --duration S [--lqr]``

Publishes the scenario's plan (latched) and the scenario text through the orchestrator's own
:class:`~ballbot_msgs_py.orchestrator.run_monitor.RunMonitor`, records ground truth, estimates and diagnostics
until the ground truth reaches ``duration`` (or ``--timeout`` wall seconds pass), then writes the
orchestrator's ``summary.json`` metrics to OUT.json, plus ``truth_samples`` and ``all_finite``.
With ``--lqr`` it also answers every estimate on the 20 ms grid with a discrete LQR (u = -K x_hat),
a stand-in controller that needs no NMPC. (No ``-m ballbot_`` marker: the test stops it itself.)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.netns_peer")
    parser.add_argument("scenario")
    parser.add_argument("out")
    parser.add_argument("--duration", type=float, required=True)
    parser.add_argument("--timeout", type=float, default=300.0)
    parser.add_argument("--lqr", action="store_true")
    args = parser.parse_args(argv)

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from ballbot_msgs_py import conversions as cv
    from ballbot_msgs_py import topics
    from ballbot_msgs_py.qos import STREAM
    from ballbot_msgs_py.analysis.run_metrics import build_summary
    from ballbot_msgs_py.orchestrator.run_monitor import RunMonitor
    from ballbot_msgs_py.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    rclpy.init()
    monitor = RunMonitor(scenario, Path(args.scenario).read_text())
    executor = SingleThreadedExecutor()
    executor.add_node(monitor)
    if args.lqr:
        from ballbot_sim.dynamics import BallbotModel
        from tests.bench_eso import discrete_lqr
        gain = discrete_lqr(BallbotModel())
        answered: dict[int, np.ndarray] = {}
        pub = monitor.create_publisher(JointState, topics.WHEEL_TORQUE_CMD, STREAM)

        def on_estimate(msg: JointState) -> None:
            stamp, q, qd, _ = cv.parse_state(msg, effort_size=5)
            if stamp % 20_000_000 == 0:
                if stamp not in answered:
                    answered[stamp] = -gain @ np.concatenate([q, qd])
                pub.publish(cv.torque_cmd_msg(stamp, answered[stamp]))
        monitor.create_subscription(JointState, topics.ESTIMATE, on_estimate, STREAM)

    end = args.duration - 1e-6
    wall0 = time.monotonic()
    last_republish = 0.0
    try:
        while time.monotonic() - wall0 < args.timeout and monitor.sim_time() < end:
            executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            if monitor.sim_time() == 0.0 and now - last_republish > 1.0:
                monitor.republish_plans()          # for volatile readers that came late
                last_republish = now
        deadline = time.monotonic() + 1.0          # the last messages
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    except KeyboardInterrupt:
        pass
    truth, est, diags = monitor.snapshot()
    wall = time.monotonic() - (monitor.first_truth_wall or wall0)
    summary = build_summary(scenario, truth, est, diags, wall)
    samples = sum(len(v[0]) for v in truth.values())
    summary["truth_samples"] = samples
    summary["all_finite"] = bool(all(np.isfinite(v[1]).all() and np.isfinite(v[2]).all()
                                     for v in truth.values()))
    Path(args.out).write_text(json.dumps(summary, indent=2) + "\n")
    executor.shutdown(timeout_sec=1.0)
    monitor.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
