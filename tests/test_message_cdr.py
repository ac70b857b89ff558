"""JointState, Odometry and TF CDR encoders against rclpy's own serializer and deserializer."""

from __future__ import annotations

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState
from rclpy.serialization import deserialize_message, serialize_message
from tf2_msgs.msg import TFMessage
from geometry_msgs.msg import TransformStamped

from ballbot_msgs_py import conversions as cv
from ballbot_msgs_py.errors import MessageError
from ballbot_msgs_py.message_cdr import (joint_state_cdr, measurement_cdr, odometry_cdr,
                                         pose_transform, state_msg_cdr, tf_cdr,
                                         torque_cmd_cdr, wheel_joint_state_cdr)


def _same_bytes(expected: bytes, got: bytes, trailing: int = 0) -> None:
    # rclpy leaves the alignment padding uninitialized; ours is zero. After an empty float64[]
    # serialize_message also appends up to ``trailing`` bytes (rmw's size estimate), which a
    # message sent over DDS does not carry
    assert len(got) <= len(expected) <= len(got) + trailing
    assert all(a == b or b == 0 for a, b in zip(expected, got))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("frames", [("odom", "base_link"), ("", "b"), ("map", "robot_1/base_link")])
def test_odometry_bytes_match_rclpy_serialization(seed, frames):
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 1.0, 10)
    stamp = int(rng.integers(0, 10**15))
    cov = None if seed % 2 else rng.normal(0.0, 1.0, 36)
    expected = serialize_message(cv.odometry_msg(stamp, x, *frames, pose_covariance=cov))
    got = odometry_cdr(stamp, cv.odometry_values(x), *frames, pose_covariance=cov)
    _same_bytes(expected, got)
    back = deserialize_message(got, Odometry)
    assert back == cv.odometry_msg(stamp, x, *frames, pose_covariance=cov)


def test_tf_bytes_match_the_message_of_the_same_transforms():
    rng = np.random.default_rng(4)
    x = rng.normal(0.0, 0.3, 10)
    stamp = 123_456_789_012
    odom = cv.odometry_msg(stamp, x)
    body = cv.odometry_transform(odom, "base_link_ground_truth")
    wheels = []
    for k in range(1, 4):
        tf = TransformStamped(child_frame_id=f"wheel_{k}_link")
        tf.header.stamp, tf.header.frame_id = odom.header.stamp, f"wheel_{k}_mount"
        tf.transform.rotation.z, tf.transform.rotation.w = np.sin(0.1 * k), np.cos(0.1 * k)
        wheels.append(tf)
    expected = serialize_message(TFMessage(transforms=[body, *wheels]))
    got = tf_cdr(stamp, [pose_transform(cv.odometry_values(x), "odom", "base_link_ground_truth")]
                 + [(f"wheel_{k}_mount", f"wheel_{k}_link", (0.0, 0.0, 0.0),
                     (0.0, 0.0, np.sin(0.1 * k), np.cos(0.1 * k))) for k in range(1, 4)])
    _same_bytes(expected, got)
    assert deserialize_message(got, TFMessage) == TFMessage(transforms=[body, *wheels])
    assert deserialize_message(tf_cdr(stamp, []), TFMessage) == TFMessage()


def test_odometry_bytes_refuse_what_the_message_refuses():
    def from_state(stamp, x, **covariances):
        return odometry_cdr(stamp, cv.odometry_values(x), **covariances)

    for encode in (from_state, cv.odometry_msg):
        with pytest.raises(MessageError, match="x: expected 10"):
            encode(0, np.zeros(9))
        with pytest.raises(MessageError, match="pose_covariance"):
            encode(0, np.zeros(10), pose_covariance=np.zeros(35))


@pytest.mark.parametrize("seed", range(4))
def test_joint_state_bytes_match_rclpy_serialization(seed):
    rng = np.random.default_rng(seed)
    stamp = int(rng.integers(0, 10**15))
    q, qd, q3 = (rng.normal(0.0, 1.0, 5) for _ in range(3))
    u, w = rng.normal(0.0, 1.0, 3), rng.normal(0.0, 1.0, 3)
    for msg, data in [
            (cv.measurement_msg(stamp, q), measurement_cdr(stamp, q)),
            (cv.state_msg(stamp, q, qd, q3), state_msg_cdr(stamp, q, qd, q3)),
            (cv.state_msg(stamp, q, qd), state_msg_cdr(stamp, q, qd)),
            (cv.torque_cmd_msg(stamp, u), torque_cmd_cdr(stamp, u)),
            (cv.wheel_joint_state(stamp, u, w, q[:3]), wheel_joint_state_cdr(stamp, u, w, q[:3])),
            (cv.joint_state(stamp, ("a", "bb", "ccc"), position=u, frame_id="f" * seed),
             joint_state_cdr(stamp, ("a", "bb", "ccc"), position=u, frame_id="f" * seed))]:
        empty = not (len(msg.position) and len(msg.velocity) and len(msg.effort))
        _same_bytes(serialize_message(msg), data, trailing=8 if empty else 0)
        assert deserialize_message(data, JointState) == msg
    # what the controller reads back from them
    assert cv.parse_torque_cmd(deserialize_message(torque_cmd_cdr(stamp, u), JointState))[0] == stamp


def test_joint_state_bytes_refuse_what_the_messages_refuse():
    for encode in (measurement_cdr, cv.measurement_msg):
        with pytest.raises(MessageError, match="q: expected 5"):
            encode(0, np.zeros(4))
    for encode in (torque_cmd_cdr, cv.torque_cmd_msg):
        with pytest.raises(MessageError, match="u: expected 3"):
            encode(0, np.zeros(5))
