"""Closed-loop figures over ROS: lockstep real-time factor of paper_moving (three runs without a
bag, three with one, each after the machine-speed probe of tests/machine_speed.py), and in
--realtime the deadline misses and the command latency (measurement stamp -> command receipt,
wall clock).

The latency is measured by an independent subscriber in this process: for every control instant
t_k it notes the wall time at which the measurement stamped t_k and the command stamped t_k
arrive; the difference is what the ESO + controller chain costs. The real-time leg runs twice:
with the controller's preparation phase (the default) and without it (``nmpc.preparation:
false``), one after the other.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from tests.machine_speed import speed_probe
from tests.ros_harness import REPO

SCENARIO = REPO / "config" / "scenarios" / "paper_moving.yaml"
#: lockstep runs of each kind (without and with a bag), alternating: the machine's speed drifts
LOCKSTEP_RUNS = 3


def _orchestrate(args: list[str], out: Path) -> dict:
    cmd = [sys.executable, str(REPO / "orchestrate.py"), "run", str(SCENARIO), "--out", str(out),
           "--quiet", *args]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    summary_path = out / "summary.json"
    if not summary_path.exists():
        raise RuntimeError(f"orchestrate run failed ({proc.returncode}): {proc.stderr.strip()[-400:]}")
    summary = json.loads(summary_path.read_text())   # a failed run still has a summary: report it
    if proc.returncode != 0:
        summary.setdefault("error", proc.stderr.strip().splitlines()[-1:] or [""])
    return summary


def _latency_listener(stop: threading.Event, samples: list[float]) -> None:
    import rclpy
    from sensor_msgs.msg import JointState

    from ballbot_msgs_py import qos, topics
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("bench_latency", context=context)
    measured: dict[int, float] = {}

    def stamp_ns(msg) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def on_measurement(msg):
        measured.setdefault(stamp_ns(msg), time.perf_counter())

    def on_command(msg):
        sent = measured.pop(stamp_ns(msg), None)
        if sent is not None:
            samples.append((time.perf_counter() - sent) * 1e3)

    node.create_subscription(JointState, topics.MEASUREMENT, on_measurement, qos.STREAM)
    node.create_subscription(JointState, topics.WHEEL_TORQUE_CMD, on_command, qos.STREAM)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


#: nmpc_node parameters that switch the preparation phase off (the comparison leg)
NO_PREPARATION = "nmpc_node:\n  ros__parameters:\n    nmpc:\n      preparation: false\n"


def _realtime_leg(args: list[str], out: Path) -> tuple[dict, np.ndarray]:
    """One ``--realtime`` run with the latency listener beside it: (summary, latencies [ms])."""
    samples: list[float] = []
    stop = threading.Event()
    listener = threading.Thread(target=_latency_listener, args=(stop, samples), daemon=True)
    listener.start()
    time.sleep(1.0)
    try:
        summary = _orchestrate(["--realtime", *args], out)
    finally:
        stop.set()
        listener.join(5)
    return summary, (np.array(samples) if samples else np.array([np.nan]))


def run(quick: bool = False) -> dict:
    out = Path(tempfile.mkdtemp(prefix="bench_closed_loop_"))
    duration = ["--duration", "5"] if quick else []
    repeats = 1 if quick else LOCKSTEP_RUNS
    lockstep_runs, bag_runs = [], []
    for i in range(repeats):
        for bag, runs in ((False, lockstep_runs), (True, bag_runs)):
            probe = speed_probe()
            leg = out / f"lockstep_{'bag_' if bag else ''}{i}"
            summary = _orchestrate([*duration, *(["--bag", str(leg / "bag")] if bag else [])], leg)
            runs.append((summary, probe))
    lockstep = lockstep_runs[0][0]
    params = out / "no_preparation.yaml"
    params.write_text(NO_PREPARATION)
    realtime_probe = speed_probe()
    realtime, lat = _realtime_leg(duration, out / "realtime")
    unprepared, lat_off = _realtime_leg([*duration, "--params", str(params)],
                                        out / "realtime_unprepared")

    def rnd(value, digits):
        return None if value is None else round(value, digits)

    def rtfs(runs) -> list:
        return [rnd(summary.get("real_time_factor"), 2) for summary, _ in runs]

    def median_rtf(runs):
        values = [v for v in rtfs(runs) if v is not None]
        return round(float(np.median(values)), 2) if values else None

    figures = {
        "lockstep_status": [summary.get("status") for summary, _ in lockstep_runs + bag_runs],
        "lockstep_real_time_factor": median_rtf(lockstep_runs),
        "lockstep_real_time_factors": rtfs(lockstep_runs),
        "lockstep_bag_real_time_factor": median_rtf(bag_runs),
        "lockstep_bag_real_time_factors": rtfs(bag_runs),
        "lockstep_speed_probe_ms": [probe for _, probe in lockstep_runs],
        "lockstep_bag_speed_probe_ms": [probe for _, probe in bag_runs],
        "lockstep_sim_s": rnd(lockstep.get("sim_time_s"), 2),
        "lockstep_wall_s": rnd(lockstep.get("wall_time_s"), 2),
        "lockstep_collision": lockstep.get("collision"),
        "lockstep_final_error_m": rnd(lockstep.get("final_error_m"), 4),
        "realtime_status": realtime.get("status"),
        "realtime_speed_probe_ms": realtime_probe,
        "realtime_sim_s": rnd(realtime.get("sim_time_s"), 2),
        "realtime_deadline_misses": realtime.get("deadline_misses"),
        "realtime_solver_fallbacks": realtime.get("solver_fallbacks"),
        "realtime_collision": realtime.get("collision"),
        "realtime_max_tilt_deg": rnd(realtime.get("max_tilt_deg"), 1),
        "realtime_final_error_m": rnd(realtime.get("final_error_m"), 4),
        "realtime_prepared_share": realtime.get("nmpc_prepared_share"),
        "command_latency_samples": int(lat.size),
        "command_latency_median_ms": round(float(np.median(lat)), 2),
        "command_latency_p95_ms": round(float(np.percentile(lat, 95)), 2),
        "command_latency_p99_ms": round(float(np.percentile(lat, 99)), 2),
        "command_latency_max_ms": round(float(np.max(lat)), 2),
        "unprepared_command_latency_median_ms": round(float(np.median(lat_off)), 2),
        "unprepared_command_latency_p99_ms": round(float(np.percentile(lat_off, 99)), 2),
        "unprepared_deadline_misses": unprepared.get("deadline_misses"),
        "unprepared_status": unprepared.get("status"),
        "unprepared_failure": (unprepared.get("failure") or "").split("\n")[0] or None,
        "unprepared_solver_fallbacks": unprepared.get("solver_fallbacks"),
        "nmpc_solve_ms_lockstep": lockstep.get("nmpc_solve_ms"),
        "nmpc_solve_ms_realtime": realtime.get("nmpc_solve_ms"),
        "nmpc_prepare_ms_realtime": realtime.get("nmpc_prepare_ms"),
        "nmpc_solve_ms_realtime_unprepared": unprepared.get("nmpc_solve_ms"),
    }
    print("| figure | value |\n|---|---|")
    for key, value in figures.items():
        print(f"| {key} | {value} |")
    return figures


if __name__ == "__main__":
    from tests.ros_harness import isolate_environment
    isolate_environment()
    run(quick="--quick" in sys.argv)
