"""A safe stop that stops for the reference inputs, on a real lockstep graph.

* A stale ``cmd_vel``: the robot drives on velocity commands, the commands stop; it must be
  below 0.05 m/s within 3 s of the command going stale, then hold within 0.1 m, upright and
  clear of the obstacles, until a new command arrives; then it drives again.
* A timed Path whose timing has run out with the robot still away from its end (here: a path
  that arrives late, every stamp already past): the same, reported as ``brake_and_hold``
  ("timed path expired"), instead of a dash to its end; a new path resumes, and the robot
  reaches its end.

Speeds are ground-truth mean velocities over 0.5 s (tests/safe_stop_check.py). The obstacle-node
loss is tests/test_faults_nodes.py::test_obstacle_node_loss_stops_holds_and_resumes.
"""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from tests.test_faults_messages import NS, check_truth, probe  # noqa: F401 (fixture)
from tests.test_faults_nodes import PAPER_STATIC, _nmpc_diags, _start_graph, _wait_end, _wait_for

pytestmark = [pytest.mark.faults, pytest.mark.ros, pytest.mark.slow]
SINCE = re.compile(r" at (\d+) ns$")


def _stop_since(diags, word: str, after_ns: int = 0) -> int:
    """Start [ns] of the first safe stop whose reason contains ``word``, after ``after_ns``."""
    for d in diags:
        m = SINCE.search(d.get("safe_stop", ""))
        if word in d.get("safe_stop", "") and m and int(m.group(1)) > after_ns:
            return int(m.group(1))
    raise AssertionError(f"no safe stop for {word!r}: {[d.get('safe_stop') for d in diags]}")


def _obstacles():
    from ballbot_msgs_py.scenario import load_scenario
    centres, _, radii = load_scenario(PAPER_STATIC).obstacle_arrays()[:3]
    return centres, radii


def _drive(p, pub, vx: float, until_ns: int) -> None:
    """Publish body-frame velocity commands every 50 ms of wall time until sim ``until_ns``."""
    from geometry_msgs.msg import Twist
    msg = Twist()
    msg.linear.x = vx
    deadline = time.monotonic() + 120.0
    while p.sim_time_ns() < until_ns and time.monotonic() < deadline:
        pub.publish(msg)
        time.sleep(0.05)


def test_stale_cmd_vel_stops_holds_and_resumes(probe, node_processes, tmp_path, record_property):
    from geometry_msgs.msg import Twist
    from ballbot_msgs_py import topics
    from tests.safe_stop_check import clearance, stop_figures

    p = probe("safe_stop_cmd_vel", attacker=False)
    pub = p.node.create_publisher(Twist, topics.CMD_VEL, 10)
    # sim time starts once the controller has matched the commands' publisher: with the graph
    # at an RTF of 4-6, a match a wall second late lost the whole first drive (seen in CI)
    procs = _start_graph(tmp_path, p, PAPER_STATIC, 14.0, plan=False,
                         ready=lambda: pub.get_subscription_count() > 0)
    node_processes += list(procs.values())
    assert _wait_for(lambda: p.sim_time_ns() >= 1 * NS, 240), procs["sim"].logs()
    _drive(p, pub, -0.3, 4 * NS)                 # -x in base_link (yaw 0): away from obstacles
    assert _wait_for(lambda: p.sim_time_ns() >= 9 * NS, 120), procs["sim"].logs()
    resume_ns = p.sim_time_ns()
    _drive(p, pub, 0.2, 11 * NS)
    _wait_end(procs, 120.0)
    assert procs["sim"].popen.returncode == 0, procs["sim"].logs() + procs["nmpc"].logs()
    truth = check_truth(p, 14 * NS)
    diags = _nmpc_diags(p)
    stale = _stop_since(diags, "cmd_vel stale")
    assert stale < resume_ns, (stale, resume_ns)
    with p.lock:
        samples = sorted(p.truth, key=lambda r: r[0])
    fig = stop_figures(samples, stale, resume_ns)
    clear = clearance(samples, *_obstacles())
    x_resume = next(r[1][0] for r in samples if r[0] >= resume_ns)
    moved = max(r[1][0] for r in samples if r[0] >= resume_ns) - x_resume
    record_property("safe_stop", {"stop_delay_s": fig.stop_delay, "hold_drift_m": fig.hold_drift,
                                  "speed_before": fig.speed_before, "resumed_m": moved})
    print(f"\ncmd_vel stale at {stale / NS:.2f} s: {fig.line()}; clearance {clear:.3f} m; "
          f"moved {moved:.2f} m on the new command; max tilt {truth['max_tilt_deg']:.2f} deg")
    assert fig.speed_before > 0.2, fig.line()    # it was driving when the command went stale
    assert fig.stop_delay <= 3.0, fig.line()
    assert fig.hold_drift <= 0.1, fig.line()
    assert fig.max_tilt_deg < 15.0 and clear >= 0.0, (fig.line(), clear)
    assert moved > 0.2, f"did not drive again on a new command: {moved:.3f} m"
    # a stale command is not a fault: no fallback reported for it
    assert all(d.get("fallback") == "none" for d in diags), [d.get("fallback") for d in diags]


def test_expired_timed_path_stops_holds_and_a_new_path_resumes(probe, node_processes, tmp_path,
                                                               record_property):
    from ballbot_msgs_py import conversions as cv
    from tests.safe_stop_check import clearance, stop_figures

    p = probe("safe_stop_path", attacker=False)
    procs = _start_graph(tmp_path, p, PAPER_STATIC, 16.0, plan=False,
                         ready=lambda: p.plan_pub.get_subscription_count() > 0)
    node_processes += list(procs.values())
    assert _wait_for(lambda: p.sim_time_ns() >= 1 * NS, 240), procs["sim"].logs()
    # a slow path (0.2 m/s), then one whose timing ran out before it arrived (a late planner):
    # its end is 0.8 m to the side, where holding its end would send the robot
    grid = 20 * 1_000_000
    t0 = (p.sim_time_ns() // grid + 10) * grid
    p.plan_pub.publish(cv.path_msg([t0, t0 + 10 * NS], np.array([[0.0, 0.0], [-2.0, 0.0]])))
    assert _wait_for(lambda: p.sim_time_ns() >= t0 + 3 * NS, 120), procs["sim"].logs()
    now = p.sim_time_ns()
    with p.lock:
        late_start = max(p.truth, key=lambda r: r[0])[1][:2]
    late_end = late_start + np.array([0.0, 0.8])
    p.plan_pub.publish(cv.path_msg([now - 2 * NS, now - NS], np.array([late_start, late_end])))
    assert _wait_for(lambda: p.sim_time_ns() >= now + 5 * NS, 120), procs["sim"].logs()
    resume_ns = p.sim_time_ns()
    with p.lock:
        here = max(p.truth, key=lambda r: r[0])[1][:2]
    end = here + np.array([-0.5, 0.0])
    t1 = (resume_ns // grid + 10) * grid
    p.plan_pub.publish(cv.path_msg([t1, t1 + 3 * NS], np.array([here, end])))
    _wait_end(procs, 120.0)
    assert procs["sim"].popen.returncode == 0, procs["sim"].logs() + procs["nmpc"].logs()
    truth = check_truth(p, 16 * NS)
    diags = _nmpc_diags(p)
    expired = _stop_since(diags, "timed path expired")
    # (the probe's sim time is the last ground truth it received: never ahead of the graph)
    assert now <= expired < resume_ns, (now, expired, resume_ns)
    during = [d for d in diags if expired < int(d["stamp_ns"]) < resume_ns]
    assert during and all(d.get("fallback") == "brake_and_hold" for d in during), during[-1:]
    with p.lock:
        samples = sorted(p.truth, key=lambda r: r[0])
    fig = stop_figures(samples, expired, resume_ns)
    clear = clearance(samples, *_obstacles())
    final = samples[-1][1][:2]
    final_error = float(np.hypot(*(final - end)))
    record_property("safe_stop", {"stop_delay_s": fig.stop_delay, "hold_drift_m": fig.hold_drift,
                                  "speed_before": fig.speed_before, "final_error_m": final_error})
    print(f"\ntimed path expired at {expired / NS:.2f} s: {fig.line()}; clearance {clear:.3f} m; "
          f"new path's end reached within {final_error:.3f} m; max tilt "
          f"{truth['max_tilt_deg']:.2f} deg")
    assert fig.speed_before > 0.1, fig.line()    # it was moving when the late path came
    assert fig.stop_delay <= 3.0, fig.line()
    assert fig.hold_drift <= 0.1, fig.line()
    assert fig.max_tilt_deg < 15.0 and clear >= 0.0, (fig.line(), clear)
    side = max(abs(r[1][1] - late_start[1]) for r in samples if expired <= r[0] < resume_ns)
    assert side < 0.1, f"went {side:.3f} m towards the expired path's end"
    assert final_error < 0.1, f"did not follow the new path: {final_error:.3f} m from its end"
    assert diags[-1].get("fallback") == "none", diags[-1]
