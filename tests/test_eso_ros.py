"""eso_node in its own process on a real ROS graph.

1. Driven by this test process (acting as sim and controller): the estimates must equal the pure
   core's for the same measurements paired with the right commands (lockstep hold, saturation),
   resends are answered, malformed / out-of-order input is dropped without stopping the node.
2. With the sim node as a third process in lockstep and this process as the controller (discrete
   LQR on the estimate), the estimate tracks ``ballbot/ground_truth/state``.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from tests.ros_harness import NodeProcess, wait_until

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from ballbot_control.eso.observer import EsoConfig, ExtendedStateObserver  # noqa: E402
from ballbot_msgs_py import topics  # noqa: E402
from ballbot_msgs_py.conversions import parse_odometry, rotation_matrix  # noqa: E402
from ballbot_sim.dynamics import BallbotModel  # noqa: E402

pytestmark = pytest.mark.ros

MS = 1_000_000
# the protocol tests below step a 2 ms (500 Hz) measurement grid
ESO_ARGS = ["--ros-args", "-p", "measurement_rate:=500.0"]   # defaults load by themselves


def _joint_state(stamp_ns: int, names, position=(), effort=()) -> JointState:
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    msg.name = list(names)
    msg.position = [float(v) for v in position]
    msg.effort = [float(v) for v in effort]
    return msg


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


class Probe:
    """This process's node: publishers for the ESO's inputs, recorders for its outputs."""

    def __init__(self, name: str):
        self.node = rclpy.create_node(name)
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.estimates: list[JointState] = []
        self.odoms: list[Odometry] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.truth: list[JointState] = []
        self.measurements: list[JointState] = []
        self.node.create_subscription(JointState, topics.ESTIMATE, self.estimates.append, reliable)
        self.node.create_subscription(Odometry, topics.ODOM, self.odoms.append, reliable)
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self.diagnostics.append,
                                      reliable)
        self.cmd_pub = self.node.create_publisher(JointState, topics.WHEEL_TORQUE_CMD, reliable)
        self.reliable = reliable
        self.executor = rclpy.executors.SingleThreadedExecutor()
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.005)
        return bool(predicate())

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def probe():
    rclpy.init()
    probes: list[Probe] = []

    def make(name: str) -> Probe:
        probes.append(Probe(name))
        return probes[-1]

    yield make
    for p in probes:
        p.close()
    rclpy.try_shutdown()


def _q_at(t_ns: int) -> np.ndarray:
    t = t_ns * 1e-9
    return np.array([0.1 * t, -0.05 * t, 0.02 * math.sin(7 * t), -0.01 * math.cos(5 * t), 0.3 * t])


def test_eso_node_pairs_holds_resends_and_drops(probe, node_processes, tmp_path):
    p = probe("eso_protocol_probe")
    meas_pub = p.node.create_publisher(JointState, topics.MEASUREMENT, p.reliable)
    eso_proc = NodeProcess("ballbot_control.eso_node", ESO_ARGS + ["-p", "diagnostics_period:=0.002"],
                           tmp_path, name="eso_node")
    node_processes.append(eso_proc)
    assert p.spin_until(lambda: meas_pub.get_subscription_count() > 0
                        and p.cmd_pub.get_subscription_count() > 0
                        and p.node.count_publishers(topics.ESTIMATE) > 0, 30.0), eso_proc.logs()
    p.spin_until(lambda: False, 0.5)  # let the node's side match our subscriptions too

    def send(t_ns, q=None, names=topics.COORDINATE_NAMES):
        meas_pub.publish(_joint_state(t_ns, names, _q_at(t_ns) if q is None else q))

    def estimate_count(n):
        return lambda: len(p.estimates) >= n

    send(0)
    assert p.spin_until(estimate_count(1), 10.0), eso_proc.logs()
    # two measurements after the control instant 0: held until its command arrives
    send(2 * MS)
    send(4 * MS)
    p.spin_until(lambda: False, 0.3)
    held = len(p.estimates)
    p.cmd_pub.publish(_joint_state(0, topics.WHEEL_NAMES, effort=[12.0, -1.0, 0.5]))
    assert p.spin_until(estimate_count(3), 10.0), eso_proc.logs()
    # resend of the last measurement: the same estimate again
    send(4 * MS)
    assert p.spin_until(estimate_count(4), 10.0), eso_proc.logs()
    # malformed, non-finite and out-of-order inputs are dropped; the node keeps going
    send(6 * MS, q=[0.0, 0.0, math.nan, 0.0, 0.0])
    send(6 * MS, q=[0.0, 0.0, 0.0])
    send(6 * MS, names=("a", "b", "c", "d", "e"))
    send(3 * MS)
    p.cmd_pub.publish(_joint_state(0, topics.WHEEL_NAMES, effort=[math.inf, 0.0, 0.0]))
    send(6 * MS)
    assert p.spin_until(estimate_count(5), 10.0), eso_proc.logs()
    assert p.spin_until(lambda: any(
        kv.key == "dropped_measurements" and int(kv.value) >= 4
        for d in p.diagnostics for s in d.status for kv in s.values), 10.0)
    assert eso_proc.alive()

    stamps = [_stamp(m) for m in p.estimates]
    assert stamps == [0, 2 * MS, 4 * MS, 4 * MS, 6 * MS]
    assert held <= 1  # nothing was estimated past t = 0 before the command of t = 0
    # independent re-computation with the pure core: command of t = 0, saturated to the 10 N m limit
    eso = ExtendedStateObserver(BallbotModel(), EsoConfig())
    expected = [eso.update(_q_at(0), np.zeros(3))]
    for t in (2, 4, 6):
        expected.append(eso.update(_q_at(t * MS), np.array([10.0, -1.0, 0.5]), 0.002))
    expected.insert(3, expected[2])
    for msg, est in zip(p.estimates, expected):
        assert list(msg.name) == list(topics.COORDINATE_NAMES)
        assert np.allclose(msg.position, est.q1, rtol=1e-12, atol=1e-12)
        assert np.allclose(msg.velocity, est.q2, rtol=1e-12, atol=1e-12)
        assert np.allclose(msg.effort, est.q3, rtol=1e-12, atol=1e-9)
    assert p.spin_until(lambda: len(p.odoms) >= 5, 5.0)
    odom = p.odoms[-1]
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
    assert _stamp(odom) == 6 * MS
    assert math.isclose(odom.pose.pose.position.x, expected[-1].q1[0], abs_tol=1e-12)
    # the twist is in base_link: rotated back to odom it is the estimated velocity
    _, x_odom = parse_odometry(odom)
    np.testing.assert_allclose(x_odom[5:7], expected[-1].q2[:2], atol=1e-12)
    lin = odom.twist.twist.linear
    body = rotation_matrix(*expected[-1].q1[2:5]).T @ [*expected[-1].q2[:2], 0.0]
    np.testing.assert_allclose([lin.x, lin.y, lin.z], body, atol=1e-12)
    assert eso_proc.stop() == 0, eso_proc.logs()


def test_realtime_mode_uneven_stamps_and_decimation(probe, node_processes, tmp_path):
    """Realtime: no waiting for commands, uneven periods handled; estimate_rate 100 Hz decimates
    to the first measurement of each 10 ms bucket."""
    p = probe("eso_realtime_probe")
    meas_pub = p.node.create_publisher(JointState, topics.MEASUREMENT, p.reliable)
    eso_proc = NodeProcess("ballbot_control.eso_node", ESO_ARGS + [
        "-p", "mode:=realtime", "-p", "estimate_rate:=100.0"], tmp_path, name="eso_node_rt")
    node_processes.append(eso_proc)
    assert p.spin_until(lambda: meas_pub.get_subscription_count() > 0
                        and p.node.count_publishers(topics.ESTIMATE) > 0, 30.0), eso_proc.logs()
    p.spin_until(lambda: False, 0.5)
    stamps_ms = [0, 2, 4, 7, 10, 13, 21, 22, 30]
    for t in stamps_ms:
        meas_pub.publish(_joint_state(t * MS, topics.COORDINATE_NAMES, _q_at(t * MS)))
    assert p.spin_until(lambda: len(p.estimates) >= 4, 10.0), eso_proc.logs()
    p.spin_until(lambda: False, 0.3)
    assert [_stamp(m) for m in p.estimates] == [0, 10 * MS, 21 * MS, 30 * MS]
    eso = ExtendedStateObserver(BallbotModel(), EsoConfig())
    expected = {}
    previous = None
    for t in stamps_ms:
        dt = None if previous is None else (t - previous) * 1e-3
        expected[t] = eso.update(_q_at(t * MS), np.zeros(3), dt)
        previous = t
    for msg in p.estimates:
        est = expected[_stamp(msg) // MS]
        assert np.allclose(msg.position, est.q1, rtol=1e-12, atol=1e-12)
        assert np.allclose(msg.effort, est.q3, rtol=1e-12, atol=1e-9)
    assert eso_proc.stop() == 0, eso_proc.logs()


# ---- lockstep with the sim node -------------------------------------------------------------
SIM_DURATION = 3.0


def test_lockstep_estimate_tracks_ground_truth(probe, node_processes, tmp_path, record_property):
    """sim_node + eso_node as processes; this process answers each control instant with
    u = -K x_hat (discrete LQR, 20 ms, on the ESO estimate), stamped with the estimate's stamp."""
    from ballbot_msgs_py import conversions as cv
    from tests.bench_eso import discrete_lqr

    gain = discrete_lqr(BallbotModel())
    p = probe("eso_lockstep_controller")
    answered: dict[int, np.ndarray] = {}

    def on_estimate(msg: JointState) -> None:
        stamp, q, qd, _ = cv.parse_state(msg, effort_size=5)
        if stamp % (20 * MS):
            return
        if stamp not in answered:  # a resend gets the same command again
            answered[stamp] = -gain @ np.concatenate([q, qd])
        p.cmd_pub.publish(cv.torque_cmd_msg(stamp, answered[stamp]))

    p.node.create_subscription(JointState, topics.ESTIMATE, on_estimate, p.reliable)
    p.node.create_subscription(JointState, topics.GROUND_TRUTH_STATE, p.truth.append, p.reliable)
    eso = NodeProcess("ballbot_control.eso_node", [], tmp_path, name="eso_node")
    node_processes.append(eso)
    sim = NodeProcess("ballbot_sim.sim_node", [   # both at the configured (default) rate
        "--ros-args", "-p", f"duration:={SIM_DURATION}", "-p", "min_ground_truth_subscribers:=1",
        "-p", "initial_state:=[0.0, 0.0, 0.03, -0.02, 0.0]"],
        tmp_path, name="sim_node")
    node_processes.append(sim)
    end_ns = int(SIM_DURATION * 1e9)
    done = p.spin_until(lambda: not sim.alive() or (
        p.truth and _stamp(p.truth[-1]) >= end_ns and len(p.estimates) and
        _stamp(p.estimates[-1]) >= end_ns), 240.0)
    p.spin_until(lambda: not sim.alive(), 10.0)
    assert done and sim.popen.returncode == 0, sim.logs() + eso.logs()
    assert eso.alive(), eso.logs()

    estimates = {}
    for msg in p.estimates:
        stamp, q, qd, f = cv.parse_state(msg, effort_size=5)
        estimates[stamp] = (q, qd)
    pairs = []
    for msg in p.truth:
        stamp, q, qd, _ = cv.parse_state(msg, effort_size=0)
        if stamp >= 500 * MS and stamp in estimates:
            pairs.append((q, qd, *estimates[stamp]))
    assert len(pairs) >= 0.9 * (SIM_DURATION - 0.5) * 100  # truth at 100 Hz, matched by stamp
    e_q = np.array([qh - q for q, _, qh, _ in pairs])
    e_v = np.array([vh - v for _, v, _, vh in pairs])
    tilt_rms = math.degrees(np.sqrt(np.mean(e_q[:, 2:4] ** 2)))
    rate_rms = math.degrees(np.sqrt(np.mean(e_v[:, 2:4] ** 2)))
    true_tilt = max(abs(q[2:4]).max() for q, _, _, _ in pairs)
    record_property("ros_tilt_rms_deg", tilt_rms)
    record_property("ros_tilt_rate_rms_deg_s", rate_rms)
    print(f"\nlockstep ROS: tilt RMS {tilt_rms:.4g} deg, tilt-rate RMS {rate_rms:.4g} deg/s over "
          f"{len(pairs)} ground-truth samples, max true tilt {math.degrees(true_tilt):.3g} deg")
    assert tilt_rms < 0.2
    assert rate_rms < 5.0
    assert math.degrees(true_tilt) < 2.0  # the loop through three processes is stable
    # every control instant was answered exactly once per stamp, in order
    assert sorted(answered) == [k * 20 * MS for k in range(len(answered))]
    assert len(answered) >= SIM_DURATION / 0.02
