"""numpy <-> ROS message conversions of the ballbot graph, with validation.

Every parser checks names, sizes and finiteness and raises :class:`MessageError` (a
``ValueError``) on a malformed message, so a node can drop it with one ``except`` and keep
running. Conventions (see ``docs/ARCHITECTURE.md``):

* Generalized coordinates ``q = [x, y, phi_x, phi_y, phi_z]`` [m, m, rad, rad, rad]; state
  ``x = [q, q_dot]``.
* Attitude ``R = Rx(phi_x) Ry(phi_y) Rz(phi_z)`` (body -> world), i.e. the intrinsic x-y'-z''
  sequence (scipy's ``Rotation.from_euler("XYZ", ...)``).
* Odometry (nav_msgs/Odometry: "the twist ... in the coordinate frame given by the
  child_frame_id"): pose = ball centre and body attitude in ``odom``; twist in ``base_link``:
  linear = ``R^T (x_dot, y_dot, 0)``, angular = body angular velocity ``omega = vee(R^T R_dot)``.
  Covariances as the caller states them (docs/TF.md: ground truth zeros, ESO from its residual).
* Stamps are integer nanoseconds of sim time.

JointState messages whose name list is a permutation of the expected names are accepted and
reordered, as JointState consumers address joints by name.
"""

from __future__ import annotations

import array
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TransformStamped
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import JointState

from ballbot_msgs_py.cdr import path_positions
from ballbot_msgs_py.errors import MessageError
from ballbot_msgs_py.stamps import split_ns, stamp_to_ns
from ballbot_msgs_py.topics import BASE_FRAME, COORDINATE_NAMES, ODOM_FRAME, WHEEL_NAMES


# ---- time -------------------------------------------------------------------------------------
def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds (>= 0) -> builtin_interfaces/Time (:func:`~ballbot_msgs_py.stamps.split_ns`).

    The inverse is :func:`ballbot_msgs_py.stamps.stamp_to_ns` (importable from here too).
    """
    sec, nanosec = split_ns(ns)
    return Time(sec=sec, nanosec=nanosec)


# ---- arrays -------------------------------------------------------------------------------------
def _to_array(values: Any, size: int, what: str) -> array.array:
    a = np.ascontiguousarray(values, dtype=np.float64).ravel()
    if a.size != size:
        raise MessageError(f"{what}: expected {size} values, got {a.size}")
    out = array.array("d")
    out.frombytes(a.tobytes())
    return out


_EMPTY = np.zeros(0)


def _from_field(values: Sequence[float], size: int, what: str,
                order: list[int] | None) -> np.ndarray:
    if len(values) != size:
        raise MessageError(f"{what}: expected {size} values, got {len(values)}")
    if not size:
        return _EMPTY.copy()
    a = np.array(values, dtype=np.float64)
    if not np.isfinite(a).all():
        raise MessageError(f"{what}: non-finite value")
    return a if order is None else a[order]


def _name_order(names: Sequence[str], expected: tuple[str, ...]) -> list[int] | None:
    """None if ``names`` equals ``expected``; else the permutation mapping them onto it."""
    names = tuple(names)
    if names == expected:
        return None
    if len(names) != len(expected) or sorted(names) != sorted(expected):
        raise MessageError(f"names {list(names)} are not {list(expected)}")
    return [names.index(n) for n in expected]


def joint_state(stamp_ns: int, names: Sequence[str], position: Any = None, velocity: Any = None,
                effort: Any = None, frame_id: str = "") -> JointState:
    """Build a JointState; each of position/velocity/effort is None (empty) or an array.

    JointState requires each non-empty field to have one value per name; the builders below
    keep to that (the wheel torques travel on their own JointState, ``joint_states``).
    """
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    if position is not None:
        msg.position = _to_array(position, np.size(position), "position")
    if velocity is not None:
        msg.velocity = _to_array(velocity, np.size(velocity), "velocity")
    if effort is not None:
        msg.effort = _to_array(effort, np.size(effort), "effort")
    return msg


def parse_joint_state(msg: JointState, names: tuple[str, ...], position: int = 0,
                      velocity: int = 0, effort: int = 0
                      ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """Validate a JointState and return ``(stamp_ns, position, velocity, effort)``.

    Parameters
    ----------
    msg : sensor_msgs/JointState
    names : tuple of str
        Expected joint names (any order accepted; values come back in this order when the
        field has ``len(names)`` entries).
    position, velocity, effort : int
        Required size of each field; 0 means the field must be empty.

    Raises
    ------
    MessageError
        Wrong names, sizes, a non-finite value or a bad stamp.
    """
    stamp = stamp_to_ns(msg.header.stamp)
    order = _name_order(msg.name, names)
    out = []
    for field, size in (("position", position), ("velocity", velocity), ("effort", effort)):
        values = getattr(msg, field)
        field_order = order if size == len(names) else None
        if order is not None and size not in (0, len(names)):
            raise MessageError(f"{field}: cannot reorder {size} values by {len(names)} names")
        out.append(_from_field(values, size, field, field_order))
    return stamp, out[0], out[1], out[2]


# ---- measurement, estimate, ground-truth state, torque command ---------------------------------
def measurement_msg(stamp_ns: int, q: Any) -> JointState:
    """``ballbot/measurement``: positions q (5,) only."""
    return joint_state(stamp_ns, COORDINATE_NAMES, position=checked_vector(q, 5, "q"))


def parse_measurement(msg: JointState) -> tuple[int, np.ndarray]:
    """``ballbot/measurement`` -> (stamp_ns, q (5,))."""
    stamp, q, _, _ = parse_joint_state(msg, COORDINATE_NAMES, position=5)
    return stamp, q


def state_msg(stamp_ns: int, q: Any, q_dot: Any, effort: Any = None) -> JointState:
    """Estimate (effort = q_hat_3, (5,)) or ground truth (no effort: None)."""
    return joint_state(stamp_ns, COORDINATE_NAMES, position=checked_vector(q, 5, "q"),
                       velocity=checked_vector(q_dot, 5, "q_dot"),
                       effort=None if effort is None else checked_vector(effort, 5, "effort"))


def wheel_joint_state(stamp_ns: int, angle: Any, speed: Any, torque: Any) -> JointState:
    """``joint_states``: wheel_1..3 angle [rad], speed [rad/s], applied torque [N m], (3,) each."""
    return joint_state(stamp_ns, WHEEL_NAMES, position=checked_vector(angle, 3, "angle"),
                       velocity=checked_vector(speed, 3, "speed"),
                       effort=checked_vector(torque, 3, "torque"))


def parse_wheel_joint_state(msg: JointState) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """``joint_states`` -> (stamp_ns, angle (3,), speed (3,), torque (3,))."""
    return parse_joint_state(msg, WHEEL_NAMES, position=3, velocity=3, effort=3)


def parse_state(msg: JointState, effort_size: int = 5
                ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """State JointState -> (stamp_ns, q (5,), q_dot (5,), effort (effort_size,)).

    Use ``effort_size=5`` for ``ballbot/estimate`` and 0 for ``ballbot/ground_truth/state``.
    """
    return parse_joint_state(msg, COORDINATE_NAMES, position=5, velocity=5, effort=effort_size)


def torque_cmd_msg(stamp_ns: int, u: Any) -> JointState:
    """``ballbot/wheel_torque_cmd``: name wheel_1..3, effort = u (3,) [N m]."""
    return joint_state(stamp_ns, WHEEL_NAMES, effort=checked_vector(u, 3, "u"))


def parse_torque_cmd(msg: JointState) -> tuple[int, np.ndarray]:
    """Wheel-torque command -> (stamp_ns, u (3,)); position and velocity must be empty."""
    stamp, _, _, u = parse_joint_state(msg, WHEEL_NAMES, effort=3)
    return stamp, u


def checked_vector(values: Any, size: int, what: str) -> np.ndarray:
    """``values`` as a float array of exactly ``size`` entries, else MessageError on ``what``."""
    a = np.asarray(values, dtype=np.float64).ravel()
    if a.size != size:
        raise MessageError(f"{what}: expected {size} values, got {a.size}")
    return a


# ---- attitude -----------------------------------------------------------------------------------
def euler_to_quaternion(phi_x: float, phi_y: float, phi_z: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of ``R = Rx(phi_x) Ry(phi_y) Rz(phi_z)`` [rad]."""
    cx, sx = math.cos(phi_x / 2), math.sin(phi_x / 2)
    cy, sy = math.cos(phi_y / 2), math.sin(phi_y / 2)
    cz, sz = math.cos(phi_z / 2), math.sin(phi_z / 2)
    # q = qx * qy * qz (Hamilton product), written out
    w = cx * cy * cz - sx * sy * sz
    x = sx * cy * cz + cx * sy * sz
    y = cx * sy * cz - sx * cy * sz
    z = cx * cy * sz + sx * sy * cz
    return x, y, z, w


def quaternion_to_euler(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """Inverse of :func:`euler_to_quaternion`: (phi_x, phi_y, phi_z) in (-pi, pi], [-pi/2, pi/2].

    The quaternion is normalised first; a zero or non-finite quaternion raises MessageError.
    """
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or n < 1e-9:
        raise MessageError("quaternion is zero or non-finite")
    x, y, z, w = x / n, y / n, z / n, w / n
    r02 = 2.0 * (x * z + w * y)
    r12 = 2.0 * (y * z - w * x)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    r01 = 2.0 * (x * y - w * z)
    r00 = 1.0 - 2.0 * (y * y + z * z)
    phi_y = math.asin(max(-1.0, min(1.0, r02)))
    return math.atan2(-r12, r22), phi_y, math.atan2(-r01, r00)


def euler_rate_matrix(phi_x: float, phi_y: float, phi_z: float) -> np.ndarray:
    """E with ``omega_body = E(phi) phi_dot`` for ``R = Rx Ry Rz``, (3, 3)."""
    cy, sy = math.cos(phi_y), math.sin(phi_y)
    cz, sz = math.cos(phi_z), math.sin(phi_z)
    return np.array([[cy * cz, sz, 0.0], [-cy * sz, cz, 0.0], [sy, 0.0, 1.0]])


def rotation_matrix(phi_x: float, phi_y: float, phi_z: float) -> np.ndarray:
    """``R = Rx(phi_x) Ry(phi_y) Rz(phi_z)`` (body -> odom), (3, 3)."""
    ca, sa = math.cos(phi_x), math.sin(phi_x)
    cb, sb = math.cos(phi_y), math.sin(phi_y)
    cc, sc = math.cos(phi_z), math.sin(phi_z)
    return np.array([[cb * cc, -cb * sc, sb],
                     [ca * sc + sa * sb * cc, ca * cc - sa * sb * sc, -sa * cb],
                     [sa * sc - ca * sb * cc, sa * cc + ca * sb * sc, ca * cb]])


# ---- odometry -----------------------------------------------------------------------------------
def odometry_values(x: Any) -> tuple[float, ...]:
    """The 13 numbers of state x (10,)'s Odometry: position (3), orientation (x, y, z, w), the
    linear twist in the body frame ``R^T (x_dot, y_dot, 0)`` (3) and the body angular velocity
    (3); the one home of that conversion (:func:`odometry_msg`, ``ballbot_msgs_py.message_cdr``)."""
    x = checked_vector(x, 10, "x")
    phi_x, phi_y, phi_z = float(x[2]), float(x[3]), float(x[4])
    qx, qy, qz, qw = euler_to_quaternion(phi_x, phi_y, phi_z)
    r = rotation_matrix(phi_x, phi_y, phi_z)
    vx, vy = float(x[5]), float(x[6])
    # omega = euler_rate_matrix(phi) @ phi_dot, written out (this runs at 100 Hz per robot)
    cy, sy = math.cos(phi_y), math.sin(phi_y)
    cz, sz = math.cos(phi_z), math.sin(phi_z)
    dx, dy, dz = float(x[7]), float(x[8]), float(x[9])
    return (float(x[0]), float(x[1]), 0.0, qx, qy, qz, qw,
            r[0, 0] * vx + r[1, 0] * vy, r[0, 1] * vx + r[1, 1] * vy, r[0, 2] * vx + r[1, 2] * vy,
            cy * cz * dx + sz * dy, -cy * sz * dx + cz * dy, sy * dx + dz)


def odometry_msg(stamp_ns: int, x: Any, frame_id: str = ODOM_FRAME,
                 child_frame_id: str = BASE_FRAME, pose_covariance: Any = None,
                 twist_covariance: Any = None) -> Odometry:
    """Odometry of state x (10,): pose = ball centre + attitude, twist in ``child_frame_id``.

    ``pose_covariance`` / ``twist_covariance``: 36 values (row-major 6x6 over x, y, z, rotation
    about X, Y, Z) or None for all zeros.
    """
    v = odometry_values(x)
    msg = Odometry()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    pos = msg.pose.pose.position
    pos.x, pos.y, pos.z = v[0:3]
    ori = msg.pose.pose.orientation
    ori.x, ori.y, ori.z, ori.w = v[3:7]
    if pose_covariance is not None:
        msg.pose.covariance = _to_array(pose_covariance, 36, "pose_covariance")
    if twist_covariance is not None:
        msg.twist.covariance = _to_array(twist_covariance, 36, "twist_covariance")
    lin = msg.twist.twist.linear
    lin.x, lin.y, lin.z = v[7:10]
    ang = msg.twist.twist.angular
    ang.x, ang.y, ang.z = v[10:13]
    return msg


def odometry_transform(odom: Odometry, child_frame_id: str | None = None) -> TransformStamped:
    """The TF transform ``header.frame_id -> child_frame_id`` of an Odometry's pose (same stamp)."""
    tf = TransformStamped()
    tf.header = odom.header
    tf.child_frame_id = child_frame_id or odom.child_frame_id
    p, t = odom.pose.pose.position, tf.transform.translation
    t.x, t.y, t.z = p.x, p.y, p.z
    tf.transform.rotation = odom.pose.pose.orientation
    return tf


def pose_covariance_from_q(q_variance: Any) -> np.ndarray:
    """Odometry pose covariance (36,) from the variances (5,) of ``q = [x, y, phi_x, phi_y, phi_z]``.

    Diagonal: x, y from q; z = 0 (the ball centre stays at its height: a constraint, known
    exactly); the rotations about X, Y, Z from the Euler angles' variances (equal to first order
    in the tilt, which stays within a few degrees). Cross terms are not estimated: 0.
    """
    v = checked_vector(q_variance, 5, "q_variance")
    cov = np.zeros((6, 6))
    cov[0, 0], cov[1, 1] = v[0], v[1]
    cov[3, 3], cov[4, 4], cov[5, 5] = v[2], v[3], v[4]
    return cov.ravel()


def parse_odometry(msg: Odometry) -> tuple[int, np.ndarray]:
    """Odometry -> (stamp_ns, x (10,)); Euler rates from the body rate (fails at phi_y = +-90 deg).

    The twist is read in ``child_frame_id`` (the message's definition) and rotated to odom.
    """
    stamp = stamp_to_ns(msg.header.stamp)
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    raw = np.array([p.x, p.y, o.x, o.y, o.z, o.w, lin.x, lin.y, lin.z, ang.x, ang.y, ang.z])
    if not np.isfinite(raw).all():
        raise MessageError("odometry: non-finite value")
    phi = quaternion_to_euler(o.x, o.y, o.z, o.w)
    e = euler_rate_matrix(*phi)
    if abs(np.linalg.det(e)) < 1e-9:
        raise MessageError("odometry: attitude at the Euler singularity (phi_y = +-90 deg)")
    phi_dot = np.linalg.solve(e, raw[9:12])
    v_odom = rotation_matrix(*phi) @ raw[6:9]
    return stamp, np.concatenate([[p.x, p.y], phi, v_odom[:2], phi_dot])


# ---- path ---------------------------------------------------------------------------------------
def path_msg(times_ns: Sequence[int], positions: Any, frame_id: str = ODOM_FRAME,
             stamp_ns: int = 0) -> Path:
    """nav_msgs/Path: pose i at ``positions[i]`` ((N, 2) or (N, 3) [m]), stamped ``times_ns[i]``.

    Orientations are the identity.
    """
    pos = path_positions(times_ns, positions)
    msg = Path()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    for t, p in zip(times_ns, pos):
        pose = PoseStamped()
        pose.header.stamp = ns_to_stamp(t)
        pose.header.frame_id = frame_id
        position = pose.pose.position
        position.x, position.y, position.z = float(p[0]), float(p[1]), float(p[2])
        pose.pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


def parse_path(msg: Path, dim: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Path -> (times_ns (N,) int64, positions (N, dim)); non-finite positions raise."""
    if dim not in (2, 3):
        raise ValueError("dim must be 2 or 3")
    times = np.array([stamp_to_ns(p.header.stamp) for p in msg.poses], dtype=np.int64)
    pos = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                    for p in msg.poses], dtype=np.float64).reshape(-1, 3)
    if not np.isfinite(pos).all():
        raise MessageError("path: non-finite position")
    return times, pos[:, :dim]


# ---- diagnostics --------------------------------------------------------------------------------
_LEVELS = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN,
           "ERROR": DiagnosticStatus.ERROR, "STALE": DiagnosticStatus.STALE}


def _format_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def diagnostic_status(name: str, values: Mapping[str, Any], level: str = "OK",
                      message: str = "", hardware_id: str = "") -> DiagnosticStatus:
    """DiagnosticStatus with ``level`` in OK/WARN/ERROR/STALE; floats written with repr()."""
    if level not in _LEVELS:
        raise ValueError(f"level must be one of {sorted(_LEVELS)}, got {level!r}")
    status = DiagnosticStatus(level=_LEVELS[level], name=name, message=message,
                              hardware_id=hardware_id)
    status.values = [KeyValue(key=str(k), value=_format_value(v)) for k, v in values.items()]
    return status


def diagnostic_array(stamp_ns: int, statuses: Sequence[DiagnosticStatus]) -> DiagnosticArray:
    """DiagnosticArray stamped ``stamp_ns`` holding ``statuses``."""
    msg = DiagnosticArray()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.status = list(statuses)
    return msg


def diagnostic_values(status: DiagnosticStatus) -> dict[str, str]:
    """The key/value pairs of a DiagnosticStatus as a dict of strings."""
    return {kv.key: kv.value for kv in status.values}


def diagnostic_level(status: DiagnosticStatus) -> str:
    """The level of a DiagnosticStatus as OK/WARN/ERROR/STALE."""
    for name, value in _LEVELS.items():
        if status.level == value:
            return name
    raise MessageError(f"unknown diagnostic level {status.level!r}")
