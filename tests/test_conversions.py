"""Round trips of every numpy <-> message conversion, against independent constructions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from scipy.spatial.transform import Rotation

from ballbot_msgs_py import conversions as cv
from ballbot_msgs_py.qos import LATCHED, STREAM, offered_qos_dict
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import JointState

RNG = np.random.default_rng(7)


def _wire(msg):
    """Serialize and deserialize, as a message crossing the graph would be."""
    return deserialize_message(serialize_message(msg), type(msg))


def _rx(a):
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def _rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


@pytest.mark.parametrize("ns", [0, 1, 999_999_999, 1_000_000_000, 20_000_000 * 7919,
                                (2**31 - 1) * 10**9])
def test_stamp_round_trip(ns):
    assert cv.stamp_to_ns(_wire(JointState(header=JointState().header.__class__(
        stamp=cv.ns_to_stamp(ns)))).header.stamp) == ns


def test_stamp_out_of_range():
    with pytest.raises(cv.MessageError):
        cv.ns_to_stamp(-1)


def test_measurement_round_trip_bit_exact():
    q = RNG.normal(size=5)
    stamp, q2 = cv.parse_measurement(_wire(cv.measurement_msg(40_000_000, q)))
    assert stamp == 40_000_000
    assert q2.tobytes() == q.tobytes()


def test_state_round_trip_and_equal_lengths():
    q, qd = RNG.normal(size=5), RNG.normal(size=5)
    e = RNG.normal(size=5)
    stamp, q2, qd2, e2 = cv.parse_state(_wire(cv.state_msg(123, q, qd, e)), effort_size=5)
    assert stamp == 123
    np.testing.assert_array_equal(np.concatenate([q2, qd2, e2]), np.concatenate([q, qd, e]))
    # ground truth: no effort at all (JointState: each non-empty field has one value per name)
    truth = _wire(cv.state_msg(7, q, qd))
    assert len(truth.effort) == 0 and len(truth.name) == len(truth.position) == 5
    stamp, q2, _, e2 = cv.parse_state(truth, effort_size=0)
    assert stamp == 7 and e2.size == 0 and np.array_equal(q2, q)
    with pytest.raises(cv.MessageError):
        cv.state_msg(0, q, qd, [1.0, 2.0, 3.0])           # 3 efforts for 5 names: refused


def test_wheel_joint_state_round_trip():
    angle, speed, torque = RNG.normal(size=3), RNG.normal(size=3), RNG.normal(size=3)
    msg = _wire(cv.wheel_joint_state(9, angle, speed, torque))
    assert list(msg.name) == ["wheel_1", "wheel_2", "wheel_3"]
    stamp, a2, s2, t2 = cv.parse_wheel_joint_state(msg)
    assert stamp == 9
    np.testing.assert_array_equal(np.concatenate([a2, s2, t2]),
                                  np.concatenate([angle, speed, torque]))


def test_torque_round_trip_and_reordered_names():
    u = np.array([0.5, -1.25, 2.0])
    stamp, u2 = cv.parse_torque_cmd(_wire(cv.torque_cmd_msg(20_000_000, u)))
    assert stamp == 20_000_000 and np.array_equal(u, u2)
    msg = cv.torque_cmd_msg(0, u)
    msg.name = ["wheel_3", "wheel_1", "wheel_2"]
    np.testing.assert_array_equal(cv.parse_torque_cmd(msg)[1], [-1.25, 2.0, 0.5])


@pytest.mark.parametrize("mutate, text", [
    (lambda m: setattr(m, "effort", [1.0, math.nan, 0.0]), "non-finite"),
    (lambda m: setattr(m, "effort", [1.0, math.inf, 0.0]), "non-finite"),
    (lambda m: setattr(m, "effort", [1.0, 2.0]), "expected 3"),
    (lambda m: setattr(m, "effort", [1.0, 2.0, 3.0, 4.0]), "expected 3"),
    (lambda m: setattr(m, "name", ["a", "b", "c"]), "names"),
    (lambda m: setattr(m, "name", ["wheel_1", "wheel_1", "wheel_2"]), "names"),
    (lambda m: setattr(m, "position", [0.0, 0.0, 0.0]), "position"),
])
def test_bad_torque_commands_raise_value_error(mutate, text):
    msg = cv.torque_cmd_msg(0, [0.0, 0.0, 0.0])
    mutate(msg)
    with pytest.raises(ValueError, match=text):
        cv.parse_torque_cmd(msg)


def test_quaternion_matches_matrix_product_and_scipy_intrinsic_xyz():
    for _ in range(200):
        phi = RNG.uniform(-math.pi, math.pi, 3)
        phi[1] = RNG.uniform(-1.5, 1.5)
        x, y, z, w = cv.euler_to_quaternion(*phi)
        r_hand = _rx(phi[0]) @ _ry(phi[1]) @ _rz(phi[2])
        np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), r_hand,
                                   atol=1e-12)
        # scipy's upper-case sequence is intrinsic: "XYZ" = Rx Ry Rz; lower case would be Rz Ry Rx.
        np.testing.assert_allclose(Rotation.from_euler("XYZ", phi).as_matrix(), r_hand, atol=1e-12)
        np.testing.assert_allclose(cv.quaternion_to_euler(x, y, z, w), phi, atol=1e-9)


def test_euler_rate_matrix_against_finite_difference_of_r():
    for _ in range(50):
        phi = RNG.uniform(-1.2, 1.2, 3)
        phi_dot = RNG.normal(size=3)
        h = 1e-6

        def rot(p):
            return _rx(p[0]) @ _ry(p[1]) @ _rz(p[2])
        r_dot = (rot(phi + h * phi_dot) - rot(phi - h * phi_dot)) / (2 * h)
        skew = rot(phi).T @ r_dot
        omega = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
        np.testing.assert_allclose(cv.euler_rate_matrix(*phi) @ phi_dot, omega, atol=1e-8)


def test_odometry_round_trip_and_conventions():
    x = np.array([1.0, -2.0, 0.1, -0.2, 0.3, 0.4, -0.5, 0.6, -0.7, 0.8])
    msg = _wire(cv.odometry_msg(5_000_000, x))
    assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
    assert msg.pose.pose.position.z == 0.0
    # nav_msgs/Odometry: the twist is in child_frame_id; the independent rotation (scipy-free,
    # the elementary rotations above) takes it back to the odom velocity (x_dot, y_dot, 0)
    lin = msg.twist.twist.linear
    r = _rx(x[2]) @ _ry(x[3]) @ _rz(x[4])
    np.testing.assert_allclose(r @ [lin.x, lin.y, lin.z], [x[5], x[6], 0.0], atol=1e-12)
    assert abs(lin.z) > 0.02          # tilted body: the body-frame twist has a vertical part
    assert list(msg.pose.covariance) == [0.0] * 36
    cov = np.arange(36.0)
    with_cov = _wire(cv.odometry_msg(0, x, pose_covariance=cov, twist_covariance=-cov))
    np.testing.assert_array_equal(with_cov.pose.covariance, cov)
    np.testing.assert_array_equal(with_cov.twist.covariance, -cov)
    stamp, x2 = cv.parse_odometry(msg)
    assert stamp == 5_000_000
    np.testing.assert_allclose(x2, x, atol=1e-12)
    bad = cv.odometry_msg(0, x)
    bad.twist.twist.angular.x = math.nan
    with pytest.raises(cv.MessageError):
        cv.parse_odometry(bad)


def test_path_round_trip():
    times = [0, 20_000_000, 40_000_000]
    pos = RNG.normal(size=(3, 2))
    t2, p2 = cv.parse_path(_wire(cv.path_msg(times, pos)))
    assert t2.tolist() == times
    np.testing.assert_array_equal(p2, pos)
    pos3 = RNG.normal(size=(3, 3))
    np.testing.assert_array_equal(cv.parse_path(_wire(cv.path_msg(times, pos3)), dim=3)[1], pos3)
    assert isinstance(cv.path_msg([], np.zeros((0, 2))), Path)
    with pytest.raises(cv.MessageError):
        cv.path_msg(times, [[0.0, math.nan]] * 3)


def test_diagnostics_round_trip():
    values = {"steps": 1000, "sim_time": 1.25, "rtf": 0.1 + 0.2, "finished": True, "mode": "lockstep"}
    status = cv.diagnostic_status("sim_node", values, level="WARN", message="x")
    msg = _wire(cv.diagnostic_array(7, [status]))
    assert isinstance(msg, DiagnosticArray) and cv.stamp_to_ns(msg.header.stamp) == 7
    got = cv.diagnostic_values(msg.status[0])
    assert got == {"steps": "1000", "sim_time": "1.25", "rtf": "0.30000000000000004",
                   "finished": "true", "mode": "lockstep"}
    assert float(got["rtf"]) == 0.1 + 0.2
    assert cv.diagnostic_level(msg.status[0]) == "WARN"


def test_qos_dicts():
    assert offered_qos_dict(LATCHED)["durability"] == "transient_local"
    d = offered_qos_dict(STREAM)
    assert (d["history"], d["depth"], d["reliability"]) == ("keep_last", 100, "reliable")
    assert d["deadline"] == {"sec": 0, "nsec": 0}


def test_odometry_type():
    assert isinstance(cv.odometry_msg(0, np.zeros(10)), Odometry)
