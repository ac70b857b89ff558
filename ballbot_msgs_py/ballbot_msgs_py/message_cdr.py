"""The messages of the control chain as CDR bytes: JointState, Odometry and TF.

``Publisher.publish`` takes serialized bytes as they are. A JointState built as rclpy objects
and converted on publish cost 128 us a message here against 95 us for its bytes (one subscriber
in another process, after a 2 ms idle wait, alternating); the sim, the ESO and the controller
send six on the lockstep chain per control period. With a recorder or a viewer listening, the sim publishes its ground-truth odometry and TF (the
body and the three wheels) at every ground-truth instant, and the ESO its odometry and TF at every
estimate. Built as rclpy objects and converted on ``publish`` they cost 40 us (Odometry) and
60 us (TFMessage of four transforms) each with the machine warm, in the lockstep window where
the ESO and the controller want the two cores. These encoders write the bytes of
``rclpy.serialization.serialize_message`` of the messages :mod:`ballbot_msgs_py.conversions`
builds, padding set to zero (see :mod:`ballbot_msgs_py.cdr`; tests/test_message_cdr.py), from the
same numbers (:func:`~ballbot_msgs_py.conversions.odometry_values`, computed once per state).
"""

from __future__ import annotations

import struct
from typing import Any, Sequence

import numpy as np

from ballbot_msgs_py.cdr import ENCAPSULATION, POSE, STAMP, UINT32, encode_string, pad
from ballbot_msgs_py.conversions import checked_vector
from ballbot_msgs_py.stamps import split_ns
from ballbot_msgs_py.topics import BASE_FRAME, COORDINATE_NAMES, ODOM_FRAME, WHEEL_NAMES

_TWIST = struct.Struct("<6d")
_COVARIANCE = struct.Struct("<36d")
_ZERO_COVARIANCE = bytes(_COVARIANCE.size)
#: (frame_id, names) -> their encoded block, which follows the stamp
_NAME_BLOCKS: dict[tuple[str, tuple[str, ...]], bytes] = {}

#: One transform of :func:`tf_cdr`: parent frame, child frame, translation (x, y, z) [m] and
#: rotation (x, y, z, w).
Transform = tuple[str, str, Sequence[float], Sequence[float]]


def _covariance(values: Any, what: str) -> bytes:
    if values is None:
        return _ZERO_COVARIANCE
    return checked_vector(values, 36, what).astype("<f8").tobytes()


def odometry_cdr(stamp_ns: int, values: Sequence[float], frame_id: str = ODOM_FRAME,
                 child_frame_id: str = BASE_FRAME, pose_covariance: Any = None,
                 twist_covariance: Any = None) -> bytes:
    """nav_msgs/Odometry as CDR bytes: :func:`~ballbot_msgs_py.conversions.odometry_msg` of a
    state, serialized, from its :func:`~ballbot_msgs_py.conversions.odometry_values` (computed
    once by a caller that also sends the state's TF: :func:`pose_transform`)."""
    out = bytearray(ENCAPSULATION)
    out += STAMP.pack(*split_ns(int(stamp_ns)))
    out += encode_string(frame_id)
    pad(out, 4)
    out += encode_string(child_frame_id)
    pad(out, 8)
    out += POSE.pack(*values[0:7])
    out += _covariance(pose_covariance, "pose_covariance")
    out += _TWIST.pack(*values[7:13])
    out += _covariance(twist_covariance, "twist_covariance")
    return bytes(out)


def pose_transform(values: Sequence[float], frame_id: str, child_frame_id: str) -> Transform:
    """The TF transform of an odometry pose, from its
    :func:`~ballbot_msgs_py.conversions.odometry_values` (what
    :func:`~ballbot_msgs_py.conversions.odometry_transform` takes from the message)."""
    return frame_id, child_frame_id, values[0:3], values[3:7]


def tf_cdr(stamp_ns: int, transforms: Sequence[Transform]) -> bytes:
    """tf2_msgs/TFMessage as CDR bytes: every transform stamped ``stamp_ns``."""
    stamp = STAMP.pack(*split_ns(int(stamp_ns)))
    out = bytearray(ENCAPSULATION)
    out += UINT32.pack(len(transforms))
    for parent, child, translation, rotation in transforms:
        pad(out, 4)
        out += stamp
        out += encode_string(parent)
        pad(out, 4)
        out += encode_string(child)
        pad(out, 8)
        out += POSE.pack(*translation, *rotation)
    return bytes(out)


def _name_block(frame_id: str, names: tuple[str, ...]) -> bytes:
    block = _NAME_BLOCKS.get((frame_id, names))
    if block is None:
        out = bytearray(ENCAPSULATION + bytes(8))      # stamp placeholder: alignment as sent
        out += encode_string(frame_id)
        pad(out, 4)
        out += UINT32.pack(len(names))
        for name in names:
            pad(out, 4)
            out += encode_string(name)
        block = bytes(out[len(ENCAPSULATION) + 8:])
        if len(_NAME_BLOCKS) < 64:
            _NAME_BLOCKS[(frame_id, names)] = block
    return block


def joint_state_cdr(stamp_ns: int, names: tuple[str, ...], position: Any = None,
                    velocity: Any = None, effort: Any = None, frame_id: str = "") -> bytes:
    """sensor_msgs/JointState as CDR bytes: :func:`~ballbot_msgs_py.conversions.joint_state`,
    serialized; each of position / velocity / effort is None (empty) or an array."""
    out = bytearray(ENCAPSULATION)
    out += STAMP.pack(*split_ns(int(stamp_ns)))
    out += _name_block(frame_id, tuple(names))
    for values in (position, velocity, effort):
        pad(out, 4)
        if values is None:
            out += UINT32.pack(0)
            continue
        a = np.ascontiguousarray(values, dtype=np.float64).ravel()
        out += UINT32.pack(a.size)
        if a.size:
            pad(out, 8)
            out += a.astype("<f8", copy=False).tobytes()
    return bytes(out)


def measurement_cdr(stamp_ns: int, q: Any) -> bytes:
    """:func:`~ballbot_msgs_py.conversions.measurement_msg` as CDR bytes."""
    return joint_state_cdr(stamp_ns, COORDINATE_NAMES, position=checked_vector(q, 5, "q"))


def state_msg_cdr(stamp_ns: int, q: Any, q_dot: Any, effort: Any = None) -> bytes:
    """:func:`~ballbot_msgs_py.conversions.state_msg` as CDR bytes."""
    return joint_state_cdr(stamp_ns, COORDINATE_NAMES, position=checked_vector(q, 5, "q"),
                           velocity=checked_vector(q_dot, 5, "q_dot"),
                           effort=None if effort is None else checked_vector(effort, 5, "effort"))


def torque_cmd_cdr(stamp_ns: int, u: Any) -> bytes:
    """:func:`~ballbot_msgs_py.conversions.torque_cmd_msg` as CDR bytes."""
    return joint_state_cdr(stamp_ns, WHEEL_NAMES, effort=checked_vector(u, 3, "u"))


def wheel_joint_state_cdr(stamp_ns: int, angle: Any, speed: Any, torque: Any) -> bytes:
    """:func:`~ballbot_msgs_py.conversions.wheel_joint_state` as CDR bytes."""
    return joint_state_cdr(stamp_ns, WHEEL_NAMES, position=checked_vector(angle, 3, "angle"),
                           velocity=checked_vector(speed, 3, "speed"), effort=checked_vector(torque, 3, "torque"))
