"""sim_node on a real ROS graph: separate process, isolated domain, this test as the controller."""

from __future__ import annotations

import math
import random
import subprocess
import sys
import time

import numpy as np
import pytest

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from ballbot_msgs_py import conversions as cv  # noqa: E402
from ballbot_msgs_py.qos import DIAGNOSTICS, STREAM  # noqa: E402
from ballbot_sim.sim_core import SimConfig, SimCore  # noqa: E402
from tests.ros_harness import REPO, NodeProcess  # noqa: E402

CTRL_NS = 20_000_000
RUN_TIMEOUT = 90.0


@pytest.fixture(scope="module", autouse=True)
def ros_context():
    for disturbance in ("paper", "none"):  # compile (or load) the integrators before any run
        SimCore(SimConfig(disturbance=disturbance)).warm(True)
        SimCore(SimConfig(disturbance=disturbance)).warm(False)
    rclpy.init()
    yield
    rclpy.try_shutdown()


def sim_args(*overrides: str) -> list[str]:
    args = ["--ros-args"]   # the node loads config/model.yaml and config/sim_node.yaml itself
    for o in overrides:
        args += ["-p", o]
    return args


class Controller:
    """Answers each control instant of every namespace with ``policy(t_ns, q) -> u or None``."""

    def __init__(self, policy, namespaces=("",), chaos: random.Random | None = None):
        self.node = rclpy.create_node(f"test_controller_{id(self)}")
        self.policy, self.chaos = policy, chaos
        self.gt: dict[str, list[bytes]] = {ns: [] for ns in namespaces}
        self.joints: dict[str, list[bytes]] = {ns: [] for ns in namespaces}
        self.measurement_stamps: dict[str, list[int]] = {ns: [] for ns in namespaces}
        self.gt_wall: dict[str, list[float]] = {ns: [] for ns in namespaces}  # arrival [s]
        self.diagnostics: list[dict[str, str]] = []
        self.pubs = {}
        self.skipped: set[tuple[str, int]] = set()
        for ns in namespaces:
            pre = f"{ns}/" if ns else ""
            self.pubs[ns] = self.node.create_publisher(JointState, pre + "ballbot/wheel_torque_cmd",
                                                       STREAM)
            self.node.create_subscription(JointState, pre + "ballbot/measurement",
                                          lambda m, ns=ns: self._on_measurement(ns, m), STREAM)
            self.node.create_subscription(JointState, pre + "ballbot/ground_truth/state",
                                          lambda b, ns=ns: self._on_truth(ns, b), STREAM,
                                          raw=True)
            self.node.create_subscription(JointState, pre + "joint_states",
                                          self.joints[ns].append, STREAM, raw=True)
        self.node.create_subscription(
            DiagnosticArray, "/diagnostics",
            lambda m: self.diagnostics.append(cv.diagnostic_values(m.status[0])), DIAGNOSTICS)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)

    def _on_truth(self, ns: str, data: bytes) -> None:
        self.gt[ns].append(data)
        self.gt_wall[ns].append(time.monotonic())

    def _on_measurement(self, ns: str, msg: JointState) -> None:
        t, q = cv.parse_measurement(msg)
        self.measurement_stamps[ns].append(t)
        if t % CTRL_NS:
            return
        if self.chaos is not None:
            if self.chaos.random() < 0.05 and (ns, t) not in self.skipped:
                self.skipped.add((ns, t))  # no answer: the sim must re-send this measurement
                return
            time.sleep(self.chaos.uniform(0.0, 0.003))
            bad = cv.torque_cmd_msg(t, [0.1, 0.2, 0.3])
            bad.effort[1] = math.nan
            self.pubs[ns].publish(bad)                                  # dropped
            self.pubs[ns].publish(cv.torque_cmd_msg(t + CTRL_NS, [5.0, 5.0, 5.0]))  # ignored
        u = self.policy(t, q)
        if u is not None:
            self.pubs[ns].publish(cv.torque_cmd_msg(t, u))

    def spin_until_exit(self, proc: NodeProcess, timeout: float = RUN_TIMEOUT) -> int:
        deadline = time.monotonic() + timeout
        while proc.alive() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        for _ in range(20):  # drain what is still queued
            self.executor.spin_once(timeout_sec=0.01)
        assert not proc.alive(), f"sim did not finish within {timeout} s:\n{proc.logs()[-2000:]}"
        return proc.popen.returncode

    def states(self, ns: str = "") -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
        return [cv.parse_state(deserialize_message(b, JointState), effort_size=0)
                for b in self.gt[ns]]

    def wheels(self, ns: str = "") -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
        """``joint_states``: (stamp, wheel angle, speed, applied torque) of each message."""
        return [cv.parse_wheel_joint_state(deserialize_message(b, JointState))
                for b in self.joints[ns]]

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def run_sim(tmp_path, name, policy, overrides, namespaces=("",), chaos=None):
    ctl = Controller(policy, namespaces, chaos)
    proc = NodeProcess("ballbot_sim.sim_node", sim_args(*overrides), tmp_path, name=name)
    try:
        code = ctl.spin_until_exit(proc)
    finally:
        proc.stop()
        ctl.close()
    return ctl, proc, code


def tilt_deg(q: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(q[2]) * math.cos(q[3])))))


@pytest.mark.ros
def test_zero_command_falls_and_run_ends_cleanly(tmp_path):
    ctl, proc, code = run_sim(tmp_path, "sim_fall", lambda t, q: np.zeros(3), [
        "duration:=1.5", "disturbance:=none", "initial_state:=[0.0, 0.0, 0.035, 0.0, 0.0]"])
    assert code == 0, proc.logs()[-2000:]
    states = ctl.states()
    stamps = [s[0] for s in states]
    assert stamps == list(range(0, 1_500_000_001, 10_000_000))  # every ground-truth instant
    assert tilt_deg(states[0][1]) == pytest.approx(math.degrees(0.035), abs=1e-9)
    assert max(tilt_deg(s[1]) for s in states) > 30.0
    wheels = ctl.wheels()
    assert [w[0] for w in wheels] == stamps                    # joint_states beside the truth
    assert all(np.array_equal(w[3], np.zeros(3)) for w in wheels)  # zero torque applied
    # the wheel speeds are the dynamics' wheel Jacobian on the true state (independent model
    # build), and the angles their integral
    from ballbot_sim.dynamics import BallbotModel
    model = BallbotModel()
    for s, w in zip(states[::20], wheels[::20]):
        np.testing.assert_allclose(w[2], model.wheel_speeds(np.concatenate([s[1], s[2]])),
                                   atol=1e-9)
    speeds = np.array([w[2] for w in wheels])
    angles = np.array([w[1] for w in wheels])
    np.testing.assert_allclose(angles[-1], np.trapezoid(speeds, dx=0.01, axis=0), atol=1e-9)
    assert np.abs(angles[-1]).max() > 0.1                      # the falling body spun the wheels
    assert ctl.diagnostics and ctl.diagnostics[-1]["state"] == "finished"
    assert ctl.diagnostics[-1]["sim_time"] == "1.5"


def _policy(t_ns: int, q: np.ndarray) -> np.ndarray:
    """A deterministic function of the measurement (a crude tilt feedback, saturating)."""
    phi = q[2:5]
    return np.array([40.0 * phi[1] - 3.0 * phi[2], -20.0 * phi[1] + 34.6 * phi[0] - 3.0 * phi[2],
                     -20.0 * phi[1] - 34.6 * phi[0] - 3.0 * phi[2]])


@pytest.mark.ros
def test_lockstep_repeated_runs_are_bit_identical(tmp_path):
    overrides = ["duration:=1.0", "torque_limit:=3.0", "resend_timeout:=0.2",
                 "initial_state:=[0.1, -0.2, 0.03, -0.02, 0.1]"]
    first, proc1, code1 = run_sim(tmp_path, "sim_a", _policy, overrides)
    # second run: random wall delays, skipped answers (resends), NaN and wrongly stamped commands
    second, proc2, code2 = run_sim(tmp_path, "sim_b", _policy, overrides, chaos=random.Random(3))
    assert code1 == 0 and code2 == 0, proc2.logs()[-2000:]
    assert len(first.gt[""]) == 101
    assert first.gt[""] == second.gt[""]  # serialized messages, byte for byte
    assert second.skipped, "the chaotic controller never skipped an instant"
    final = second.diagnostics[-1]
    assert int(final["resends"]) >= len(second.skipped)
    assert int(final["dropped_commands"]) >= 50 and int(final["saturations"]) > 0
    assert first.diagnostics[-1]["dropped_commands"] == "0"


@pytest.mark.ros
def test_malformed_commands_are_dropped_with_a_warning_and_the_run_goes_on(tmp_path):
    seen: set[int] = set()

    def policy(t_ns, q):
        k = t_ns // CTRL_NS
        first = k not in seen
        seen.add(k)
        if k == 2 and first:
            return [0.0, math.inf, 0.0]  # non-finite, the only answer: the sim must re-send
        if k == 4:
            msg = cv.torque_cmd_msg(t_ns, [0.0, 0.0, 0.0])
            msg.effort = [0.0, 0.0]      # wrongly sized, followed by a valid answer
            controller.pubs[""].publish(msg)
        if k == 6:
            controller.pubs[""].publish(cv.torque_cmd_msg(t_ns + 10 * CTRL_NS, [1.0, 1.0, 1.0]))
        return np.zeros(3)

    controller = Controller(policy)
    proc = NodeProcess("ballbot_sim.sim_node", sim_args("duration:=0.2", "resend_timeout:=0.3"),
                       tmp_path, name="sim_bad")
    try:
        code = controller.spin_until_exit(proc)
    finally:
        proc.stop()
        controller.close()
    log = proc.logs()
    assert code == 0, log[-2000:]
    assert "dropped wheel_torque_cmd" in log and "non-finite" in log, log[-2000:]
    assert "expected 3 values, got 2" in log, log[-2000:]
    assert "in the future" in log, log[-2000:]
    assert len(controller.gt[""]) == 21          # the run reached its end
    final = controller.diagnostics[-1]
    assert final["state"] == "finished" and int(final["dropped_commands"]) == 3
    assert int(final["resends"]) >= 1
    assert all(np.all(np.isfinite(np.concatenate(s[1:]))) for s in controller.states())


@pytest.mark.ros
def test_two_plants_in_one_process_share_the_clock(tmp_path):
    ctl, proc, code = run_sim(
        tmp_path, "sim_two", lambda t, q: np.zeros(3),
        ["duration:=0.4", "robot_namespaces:=['robot1', 'robot2']",
         "initial_states:=[0.0, 0.0, 0.02, 0.0, 0.0, 1.0, 2.0, 0.0, -0.02, 0.0]"],
        namespaces=("robot1", "robot2"))
    assert code == 0, proc.logs()[-2000:]
    s1, s2 = ctl.states("robot1"), ctl.states("robot2")
    assert [s[0] for s in s1] == [s[0] for s in s2] == list(range(0, 400_000_001, 10_000_000))
    assert s1[0][1][2] == 0.02 and s2[0][1][:2].tolist() == [1.0, 2.0]


@pytest.mark.ros
def test_realtime_counts_deadline_misses_without_commands(tmp_path):
    ctl, proc, code = run_sim(tmp_path, "sim_rt", lambda t, q: None,
                              ["mode:=realtime", "duration:=0.6"])
    assert code == 0, proc.logs()[-2000:]
    final = ctl.diagnostics[-1]
    assert final["state"] == "finished" and final["mode"] == "realtime"
    assert int(final["deadline_misses"]) == 30   # every control period of 0.6 s at 50 Hz
    assert len(ctl.measurement_stamps[""]) >= 0.6 * 200 * 0.9   # 200 Hz (sim_node.yaml), paced


@pytest.mark.ros
def test_realtime_holds_t0_until_the_controller_answers(tmp_path):
    """first_command_timeout: the plant is not left unactuated while the chain is silent at
    the start. The controller answers t = 0 only after 0.5 s of wall time; the sim re-sends the
    t = 0 measurement meanwhile, then runs in real time without a deadline miss, and the plant
    did not move while held (tilted start, no disturbance: it would fall 1.7 deg in 0.5 s)."""
    started = []

    def late_at_first(t, q):
        if not started:
            started.append(time.monotonic())
        if t == 0 and time.monotonic() - started[0] < 0.5:
            return None
        return np.zeros(3)

    ctl, proc, code = run_sim(tmp_path, "sim_hold", late_at_first, [
        "mode:=realtime", "duration:=0.4", "first_command_timeout:=5.0", "disturbance:=none",
        "initial_state:=[0.0, 0.0, 0.01, 0.0, 0.0]"])
    assert code == 0, proc.logs()[-2000:]
    stamps = ctl.measurement_stamps[""]
    held = stamps[:stamps.index(5_000_000)]
    assert held == [0] * len(held) and len(held) >= 4        # t = 0 re-sent while held
    line = next(ln for ln in proc.logs().splitlines() if "answered t = 0" in ln)
    assert float(line.split("within ")[1].split(" ms")[0]) >= 500.0
    final = ctl.diagnostics[-1]
    assert final["state"] == "finished" and int(final["deadline_misses"]) == 0
    states = ctl.states()
    assert states[0][0] == 0 and states[1][0] == 10_000_000
    # 10 ms after the release, not 0.5 s after t = 0: the held plant had not started to fall
    assert tilt_deg(states[0][1]) == pytest.approx(math.degrees(0.01), abs=1e-9)
    assert tilt_deg(states[1][1]) < math.degrees(0.01) + 0.05
    # t = 0's ground truth goes out at the release: 0.4 s of sim time take 0.4 s of wall time
    # from it, and a run's real-time factor does not count the hold
    assert 0.38 <= ctl.gt_wall[""][-1] - ctl.gt_wall[""][0] <= 0.5


@pytest.mark.ros
def test_realtime_hold_fails_when_no_controller_answers(tmp_path):
    ctl, proc, code = run_sim(tmp_path, "sim_hold_silent", lambda t, q: None, [
        "mode:=realtime", "duration:=0.4", "first_command_timeout:=1.0"])
    assert code == 1, proc.logs()[-2000:]
    assert "no command for t = 0 on ['/ballbot/wheel_torque_cmd'] within first_command_timeout" \
        " = 1 s" in proc.logs()
    assert set(ctl.measurement_stamps[""]) == {0}              # the plant never ran


@pytest.mark.ros
def test_realtime_start_waits_for_every_measurement_subscriber_it_needs(tmp_path):
    """With min_measurement_subscribers 2 (the orchestrator's ESO + recorder) one matched
    subscriber is not enough: t = 0 is held until the second matches, and both see it. A
    recorder alone once let a real-time run start before its ESO could see the measurements."""
    ctl = Controller(lambda t, q: np.zeros(3))
    proc = NodeProcess("ballbot_sim.sim_node",
                       sim_args("mode:=realtime", "duration:=0.4", "min_measurement_subscribers:=2"),
                       tmp_path, name="sim_wait")
    late = rclpy.create_node("test_late_measurement_subscriber")
    late_stamps: list[int] = []
    try:
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            ctl.executor.spin_once(timeout_sec=0.05)
        assert proc.alive(), proc.logs()[-2000:]
        assert ctl.measurement_stamps[""] == [] and ctl.gt[""] == []
        late.create_subscription(JointState, "ballbot/measurement",
                                 lambda m: late_stamps.append(cv.parse_measurement(m)[0]), STREAM)
        ctl.executor.add_node(late)
        code = ctl.spin_until_exit(proc)
    finally:
        proc.stop()
        ctl.close()
        late.destroy_node()
    assert code == 0, proc.logs()[-2000:]
    assert ctl.measurement_stamps[""][0] == 0 and late_stamps[0] == 0


@pytest.mark.parametrize("override, key", [
    ("bogus:=1", "bogus"),
    ("model.m_a:=-1.0", "model.m_a"),
    ("control_rate:=0.0", "control_rate"),
    ("control_rate:=30.0", "control_rate"),   # 33.3 ms is not a whole number of ns
])  # the other fields' errors are covered in-process by tests/test_sim_core.py
def test_bad_config_exits_2_with_one_line_naming_the_key(override, key):
    result = subprocess.run([sys.executable, "-m", "ballbot_sim.sim_node", *sim_args(override)],
                            cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in result.stderr, result.stderr
