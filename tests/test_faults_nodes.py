"""Fault suite, nodes, stale/late data and solver faults.

* SIGKILL of each node in turn during ``orchestrate.py run``: the orchestrator names the dead
  node, stops the others, exits 1; the bag opens with the ``mcap`` reader; no process survives.
* Loss of the obstacle node in a running graph: the controller falls back to brake-and-hold with
  the last obstacles within one control period and says so; the robot stops within 3 s, holds
  within 0.1 m, upright and clear, and resumes when a new obstacle node publishes.
* A stale ESO estimate (a relay delaying the estimate path well beyond a control period): the
  controller uses its fallback, and says so.
* A delaying relay on the measurement path (5, 10, 20 ms, real-time mode): measured stability.
* Forced infeasibility (an obstacle driven through the robot): finite torques, counted
  fallbacks or CBF slack, recovery once the obstacle has passed.

The graphs (except the orchestrator runs) are started here with tests.ros_harness, the plan
published by this process as the orchestrator would.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.eso_closed_loop import SWEPT_ROBOT
from tests.ros_harness import CONFIG, REPO, NodeProcess, assert_no_leftovers, pids_of
from tests.test_faults_messages import (NS, PROBE_MATCHED, Probe, check_truth,  # noqa: F401
                                        probe)  # (fixture)

pytestmark = [pytest.mark.faults, pytest.mark.ros, pytest.mark.slow]
ORCH = [sys.executable, str(REPO / "orchestrate.py")]
ROS = ["--ros-args"]   # every node loads its installed defaults (config/*.yaml) itself
PAPER_STATIC = CONFIG / "scenarios" / "paper_static.yaml"
CTRL_NS = 20_000_000


def _wait_for(predicate, timeout: float):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    return predicate()


# --- SIGKILL each node during an orchestrated run ----------------------------------------------

@pytest.mark.parametrize("victim", ["ballbot_sim.sim_node", "ballbot_control.eso_node",
                                    "ballbot_control.nmpc_node",
                                    "ballbot_obstacles.obstacles_node"])
def test_sigkill_of_each_node_is_named_and_the_run_stops(tmp_path, victim):
    from mcap.reader import make_reader

    bag = tmp_path / "bag"
    proc = subprocess.Popen(ORCH + ["run", str(PAPER_STATIC), "--bag", str(bag), "--out",
                                    str(tmp_path / "out"), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        log = tmp_path / "out" / "logs" / "sim_node.log"   # the sim starts last
        assert _wait_for(lambda: log.exists() and "starting at t = 0" in log.read_text(), 120), \
            "the simulator never started"
        time.sleep(2.0)                                     # mid-run
        assert proc.poll() is None, proc.communicate()
        pids = pids_of(victim)
        assert len(pids) == 1, pids
        os.kill(pids[0], signal.SIGKILL)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=30)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    name = victim.rsplit(".", 1)[-1]
    assert proc.returncode == 1, err
    assert f"node {name} died (killed by SIGKILL" in err, err
    assert "Traceback" not in err.split("last log lines")[0], err
    time.sleep(0.3)
    assert_no_leftovers()
    files = sorted(bag.glob("*.mcap"))
    assert files, "no bag written"
    with open(files[0], "rb") as f:
        count = sum(1 for _ in make_reader(f).iter_messages())
    assert count > 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "failed" and name in summary["failure"]
    print(f"\nSIGKILL {name}: orchestrator exit 1 after {elapsed:.2f} s, bag {count} messages")


# --- graphs started here ----------------------------------------------------------------------

def _start_graph(tmp_path, probe_node: Probe, scenario: Path, duration: float, mode: str = "lockstep",
                 nmpc_args=(), eso_args=(), sim_args=(), with_obstacles=True,
                 plan: bool = True, relay: NodeProcess | None = None,
                 ready=None) -> dict:
    """Start nmpc, obstacles, ESO and sim nodes (the sim last), the sim once ``ready()`` (if
    given) holds, e.g. the controller has matched a test's input publisher. ``relay``: a
    :mod:`tests.delay_relay` between the sim and the ESO, which the sim's peer wait cannot see
    through; the sim starts only once the ESO has matched the relay's output, else the run starts without
    an observer (its first estimate came 0.3 s late, measured) and the fault injected is not
    the one named."""
    from ballbot_msgs_py import conversions as cv
    from ballbot_msgs_py.orchestrator.run_monitor import plan_samples
    from ballbot_msgs_py.scenario import load_scenario
    procs = {}
    procs["nmpc"] = NodeProcess("ballbot_control.nmpc_node", ROS + [
                                "-p", f"mode:={mode}", *nmpc_args], tmp_path, name="nmpc_node")
    if with_obstacles:
        procs["obstacles"] = _obstacles_node(tmp_path, scenario)
    if with_obstacles:
        # the controller waits for obstacles only once it has discovered their publisher; let
        # discovery settle before t = 0, or a run may start blind to them
        from ballbot_msgs_py import topics as tp
        _wait_for(lambda: probe_node.node.count_publishers(tp.OBSTACLES) > 0
                  and probe_node.node.count_subscribers(tp.OBSTACLES) >= 2, 60)
        time.sleep(1.0)
    sc = load_scenario(scenario)
    times, pts = plan_samples(sc.robot_specs[0].reference)
    if plan:   # else the robot balances where it starts until an input arrives
        # the controller's plan subscription is volatile (default QoS): publish once it matched
        _wait_for(lambda: probe_node.plan_pub.get_subscription_count() > 0, 60)
        probe_node.plan_pub.publish(cv.path_msg([int(round(t * NS)) for t in times], pts))
    init = json.dumps([float(v) for v in sc.robot_specs[0].initial_state])
    procs["eso"] = NodeProcess("ballbot_control.eso_node", ROS + [
        "-p", f"mode:={mode}", *eso_args], tmp_path)
    if relay is not None:
        _wait_for(lambda: "delay_relay: matched" in relay.stdout_text(), 60)
    elif mode == "realtime":
        # the sim waits for its own peers only; in real time a controller that has not yet
        # matched the ESO's estimates leaves the plant unbalanced from t = 0 (seen: its first
        # estimate at t = 2.02 s, and a fall)
        from ballbot_msgs_py import topics as tp
        _wait_for(lambda: probe_node.node.count_publishers(tp.ESTIMATE) > 0
                  and probe_node.node.count_subscribers(tp.ESTIMATE) >= 1, 60)
        time.sleep(1.0)
    if ready is not None:
        assert _wait_for(ready, 60), "the graph's inputs were not matched within 60 s"
        time.sleep(0.5)     # the matched subscription's side of discovery as well
    procs["sim"] = NodeProcess("ballbot_sim.sim_node", ROS + PROBE_MATCHED + [
        "-p", f"duration:={duration}", "-p", f"mode:={mode}", "-p", f"initial_state:={init}",
        *sim_args], tmp_path)
    return procs


def _wait_end(procs, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while procs["sim"].alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)


def _nmpc_diags(p: Probe) -> list[dict]:
    with p.lock:
        return [v for name, v in p.diags if "nmpc" in name]


#: sim time of the obstacle-loss-and-resume run [s]
RESUME_RUN_S = 60.0


def _obstacles_node(tmp_path, scenario: Path, name: str = "obstacles_node") -> NodeProcess:
    return NodeProcess("ballbot_obstacles.obstacles_node", ROS + [
        "-p", f"scenario_file:={scenario}"], tmp_path, name=name)


def _kill_obstacles_at(p: Probe, procs: dict, t_ns: int) -> int:
    """SIGKILL the obstacle node once sim time reaches ``t_ns``; the last obstacle stamp seen."""
    assert _wait_for(lambda: p.sim_time_ns() >= t_ns, 240), procs["sim"].logs()
    procs["obstacles"].popen.send_signal(signal.SIGKILL)
    procs["obstacles"].popen.wait()
    with p.lock:
        return max(p.markers)


def test_obstacle_node_loss_stops_holds_and_resumes(probe, node_processes, tmp_path,
                                                    record_property):
    """Lockstep. Kill obstacles_node at t = 3 s (robot moving along the
    paper's line at ~0.35 m/s): the controller reports ``brake_and_hold`` within one control
    period (+ the lockstep obstacle wait); the robot's speed is below 0.05 m/s within 3 s; it
    then holds within 0.1 m of where it stopped, upright and clear of the last obstacles, until
    a new obstacle node publishes again; then it resumes and reaches the end of its path.

    Speed: the mean ground-truth velocity over 0.5 s (tests/safe_stop_check.py: D(t) shakes the
    ball at 10 Hz, so an instantaneous speed never falls below ~0.05 m/s even at rest)."""
    from ballbot_msgs_py.scenario import load_scenario
    from tests.safe_stop_check import clearance, stop_figures

    p = probe("fault_obstacle_loss", attacker=False)
    # 60 s of sim time: the new obstacle node takes a few wall seconds to start, and lockstep
    # runs the held robot's sim time at the graph's RTF meanwhile (20 s of it at RTF 4); the
    # rest of the path needs about 10 s after that
    procs = _start_graph(tmp_path, p, PAPER_STATIC, RESUME_RUN_S)
    node_processes += list(procs.values())
    last_obstacle = _kill_obstacles_at(p, procs, 3 * NS)
    # hold for at least 4 s of sim time, then bring the obstacle picture back
    assert _wait_for(lambda: p.sim_time_ns() >= last_obstacle + 4 * NS, 120), procs["sim"].logs()
    revived = _obstacles_node(tmp_path, PAPER_STATIC, "obstacles_node_2")
    node_processes.append(revived)
    assert _wait_for(lambda: p.markers and p.markers[-1] > last_obstacle + 4 * NS, 120), \
        revived.logs()
    _wait_end(procs, 120.0)
    assert procs["sim"].popen.returncode == 0, procs["sim"].logs() + procs["nmpc"].logs()
    assert procs["nmpc"].alive(), procs["nmpc"].logs()
    # when the controller had obstacles again (this probe may discover the new node later)
    found = re.search(r"obstacles back at (\d+) ns", procs["nmpc"].logs())
    assert found, procs["nmpc"].logs()[-3000:]
    back = int(found.group(1))
    truth = check_truth(p, int(RESUME_RUN_S * NS))
    diags = _nmpc_diags(p)
    during = [d for d in diags if last_obstacle < int(d.get("stamp_ns", "0")) < back]
    brief = [(int(d["stamp_ns"]) / NS, d.get("fallback"), d.get("fallback_reason"),
              d.get("safe_stop")) for d in during]
    # brake_and_hold, or a fallback of the solver (it names itself first) during the stop
    assert during and all(d.get("fallback") != "none" and "obstacle messages lost"
                          in d.get("safe_stop", "") for d in during), brief
    assert during[-1].get("fallback") == "brake_and_hold", brief
    since = int(during[-1]["fallback_since_ns"])
    assert since - last_obstacle <= CTRL_NS + int(0.5 * NS), (since, last_obstacle)
    after = [d for d in diags if int(d.get("stamp_ns", "0")) > back]
    assert after and after[-1].get("fallback") == "none", [
        (int(d["stamp_ns"]) / NS, d.get("fallback"), d.get("fallback_reason"),
         d.get("safe_stop")) for d in after]
    with p.lock:
        samples = list(p.truth)
    fig = stop_figures(samples, last_obstacle, back)
    sc = load_scenario(PAPER_STATIC)
    centres, _, radii = sc.obstacle_arrays()[:3]
    clear = clearance(samples, centres, radii)
    end = np.array(sc.robot_specs[0].reference.waypoints[-1])
    final = max(samples, key=lambda r: r[0])
    final_error = float(np.hypot(*(final[1][:2] - end)))
    record_property("safe_stop", {"stop_delay_s": fig.stop_delay, "hold_drift_m": fig.hold_drift,
                                  "speed_before": fig.speed_before, "min_clearance_m": clear,
                                  "final_error_m": final_error, "back_s": back / NS})
    print(f"\nobstacle node lost after {last_obstacle / NS:.2f} s, back at {back / NS:.2f} s: "
          f"{fig.line()}; clearance {clear:.3f} m; final error {final_error:.3f} m; "
          f"max tilt {truth['max_tilt_deg']:.2f} deg over the run")
    assert fig.stop_delay <= 3.0, fig.line()
    assert fig.hold_drift <= 0.1, fig.line()
    assert fig.max_tilt_deg < 15.0, fig.line()
    assert clear >= 0.0, f"hit a last-known obstacle: clearance {clear:.3f} m"
    assert final_error < 0.1, f"did not resume: {final_error:.3f} m from the end of the path"


def test_obstacle_node_loss_in_real_time_brakes_within_the_loss_timeout(probe, node_processes,
                                                                         tmp_path):
    """Real time. Kill obstacles_node at t = 3 s: the estimates keep coming, so the newest
    obstacles fall behind them, and the controller brakes and holds once they are more than
    ``obstacle_loss_timeout`` (0.1 s) older than the estimate it plans (plus a period); until
    the kill it never does, and the robot stays upright."""
    p = probe("fault_obstacle_loss_realtime", attacker=False)
    procs = _start_graph(tmp_path, p, PAPER_STATIC, 6.0, mode="realtime")
    node_processes += list(procs.values())
    last_obstacle = _kill_obstacles_at(p, procs, 3 * NS)
    _wait_end(procs)
    assert procs["nmpc"].alive(), procs["nmpc"].logs()
    losses = [int(m) for m in re.findall(r"obstacle messages lost at (\d+) ns",
                                         procs["nmpc"].logs())]
    assert losses, procs["nmpc"].logs()[-3000:]
    assert losses[0] > last_obstacle, (losses, last_obstacle)        # none before the kill
    assert losses[0] - last_obstacle <= int(0.1 * NS) + 2 * CTRL_NS, (losses, last_obstacle)
    diags = [d for d in _nmpc_diags(p) if int(d.get("stamp_ns", "0")) > losses[0]]
    assert diags and diags[-1].get("fallback") == "brake_and_hold", diags[-1:]
    truth = check_truth(p, 6 * NS)
    assert truth["max_tilt_deg"] < 20.0, truth


def test_stale_estimate_makes_the_controller_fall_back(probe, node_processes, tmp_path):
    """Real-time mode, the estimate path delayed by 200 ms (10 control periods) through a relay:
    every estimate is older than the staleness threshold against /clock, so the controller must
    use its fallback, count it, and report the reason; the plant gets finite torques only."""
    p = probe("fault_stale_estimate", attacker=False)
    relay = NodeProcess("tests.delay_relay", ["ballbot/estimate", "ballbot/estimate_delayed",
                                              "200"], tmp_path, name="delay_relay")
    node_processes.append(relay)
    procs = _start_graph(tmp_path, p, PAPER_STATIC, 4.0, mode="realtime",
                         nmpc_args=["-r", "ballbot/estimate:=ballbot/estimate_delayed"])
    node_processes += list(procs.values())
    _wait_end(procs)
    # Fed only 200-ms-old estimates nothing can balance this robot (unstable pole 7.2 rad/s:
    # e^(7.2 * 0.2) = 4.2x growth per delay), so the plant may tumble and the sim stop with
    # "plant state became non-finite" (exit 1). What must hold is below: the controller sees
    # the staleness, answers with its counted fallback, and never sends a non-finite torque.
    assert procs["sim"].popen.returncode in (0, 1), procs["sim"].logs()
    assert procs["nmpc"].alive(), procs["nmpc"].logs()
    with p.lock:
        eff = np.array(p.applied)           # joint_states: the torques the plant received
    assert eff.size and np.isfinite(eff).all()
    diags = _nmpc_diags(p)
    assert diags, "no controller diagnostics"
    last = diags[-1]
    assert int(last.get("stale_estimates", "0")) > 0, last
    assert int(last.get("fallback_count", "0")) > 0, last
    assert any("stale" in d.get("fallback_reason", "") for d in diags), diags[-3:]
    print(f"\nstale estimate (200 ms): {last}")


#: Measurement delay [ms] up to which an upright real-time run must also be clear of the
#: obstacles (docs/RELIABILITY.md, "Measurement latency": the measured limit lies below 20 ms).
CLEAR_UP_TO_MS = 5


@pytest.mark.parametrize("delay_ms", [5, 20])
def test_latency_on_the_measurement_path_realtime(probe, node_processes, tmp_path, delay_ms,
                                                  record_property):
    """Real-time mode with a relay adding ``delay_ms`` between the sim and the ESO, paper_static
    for 8 s: measures the limit (stable, or the limit measured and documented).

    It held in 10 of 10 runs at 20 ms and 4 of 4 at 5 ms once the ESO paired each measurement
    with the torque the plant applied (from /clock); by command stamps alone it fell in 20 of 24
    at 20 ms (docs/RELIABILITY.md). What must hold either way: the controller stays up and
    every torque reaching the plant is finite and within the limit. Up to
    :data:`CLEAR_UP_TO_MS`, an upright run must also be collision-free. At 20 ms, 2 of 8 runs
    of the current code (4 of them at ESO epsilon 0.01) held upright but collided (2026-12-21:
    the measured limit, docs/RELIABILITY.md), so there the clearance is recorded, not required.
    """
    p = probe(f"fault_latency_{delay_ms}", attacker=False)
    relay = NodeProcess("tests.delay_relay", ["ballbot/measurement",
                                              "ballbot/measurement_delayed", str(delay_ms)],
                        tmp_path, name="delay_relay")
    node_processes.append(relay)
    procs = _start_graph(tmp_path, p, PAPER_STATIC, 8.0, mode="realtime",
                         eso_args=["-r", "ballbot/measurement:=ballbot/measurement_delayed"],
                         relay=relay)
    node_processes += list(procs.values())
    _wait_end(procs)
    code = procs["sim"].popen.returncode
    assert code in (0, 1), procs["sim"].logs()
    assert procs["nmpc"].alive(), procs["nmpc"].logs()
    with p.lock:
        truth = list(p.truth)
        eff = np.array(p.applied)           # joint_states: the torques the plant received
    assert eff.size and np.isfinite(eff).all() and np.abs(eff).max() <= 10.0 + 1e-12
    diags = _nmpc_diags(p)
    assert diags, "no controller diagnostics"
    last = diags[-1]
    outcome = {"delay_ms": delay_ms,
               "stale_estimates": int(last.get("stale_estimates", "0")),
               "fallback_count": int(last.get("fallback_count", "0")),
               "sim_end_s": truth[-1][0] / NS if truth else 0.0}
    tilt_max = max((float(np.degrees(np.abs(np.asarray(t[1][2:4])).max())) for t in truth),
                   default=0.0)
    outcome["max_tilt_deg"] = tilt_max
    outcome["held"] = code == 0 and tilt_max <= 20.0
    if not outcome["held"]:
        # the limit: with the mismatch-robust tuning (docs/SAFETY.md) the robot does not always
        # hold 5-20 ms of measurement latency in real time; it falls (non-finite or a tilt past
        # 20 deg) while the controller stays up and every torque it sends stays bounded
        assert code == 0 or "non-finite" in procs["sim"].logs()
    else:
        check_truth(p, 8 * NS)
        from ballbot_msgs_py.scenario import load_scenario
        obstacles = load_scenario(PAPER_STATIC).obstacle_arrays()
        xy = np.array([t[1][:2] for t in truth])
        clearance = min(float((np.linalg.norm(xy - obstacles[0][i], axis=1)
                               - obstacles[2][i]).min()) for i in range(len(obstacles[2])))
        outcome["min_clearance_m"] = clearance
        if delay_ms <= CLEAR_UP_TO_MS:
            assert clearance >= 0.0
    record_property("latency", outcome)
    print(f"\nmeasurement latency {delay_ms} ms (real time): {outcome}")


def test_obstacle_through_the_robot_gives_finite_torques_and_recovers(probe, node_processes,
                                                                      tmp_path):
    """Forced infeasibility: the robot holds at the origin while an obstacle of radius 0.6 m
    sweeps through it at 3 m/s (on top of the robot at t = 1 s; too big and fast to dodge). Torques stay finite and within
    the limit, the controller counts fallbacks or CBF slack while it overlaps, and it recovers
    (no fallback, no slack) once the obstacle has gone."""
    scenario = tmp_path / "through.yaml"
    scenario.write_text(SWEPT_ROBOT)
    p = probe("fault_infeasible", attacker=False)
    procs = _start_graph(tmp_path, p, scenario, 4.0, sim_args=["-p", "disturbance:=none"])
    node_processes += list(procs.values())
    _wait_end(procs)
    assert procs["sim"].popen.returncode == 0, procs["sim"].logs() + procs["nmpc"].logs()
    assert procs["nmpc"].alive(), procs["nmpc"].logs()
    truth = check_truth(p, 4 * NS)
    diags = _nmpc_diags(p)
    assert diags
    during = [d for d in diags if 0.5 * NS <= int(d.get("stamp_ns", "0")) <= 2.0 * NS]
    final = diags[-1]
    stressed = int(final.get("fallback_count", "0")) > 0 or int(final.get("slack_steps", "0")) > 0 or any(
        float(d.get("slack_max", "0")) > 1e-6 for d in during)
    assert stressed, [(d.get("stamp_ns"), d.get("slack_steps"), d.get("active_obstacles"), d.get("min_h"), d.get("fallback_count")) for d in diags]
    assert final.get("fallback") == "none" and float(final.get("slack_max", "0")) < 1e-6, final
    print(f"\nobstacle through the robot: fallbacks {final.get('fallback_count')}, "
          f"max tilt {truth['max_tilt_deg']:.2f} deg, final {final}")
