"""eso_node: Extended State Observer (eq. 13) from measurements and the torques in force.

Subscribes ``ballbot/measurement`` (sensor_msgs/JointState, position = q) and
``ballbot/wheel_torque_cmd`` (JointState, effort = wheel torques, stamp = control instant).
Publishes ``ballbot/estimate`` (JointState: position = q_hat_1, velocity = q_hat_2,
effort = q_hat_3, the total disturbance in generalized accelerations), ``ballbot/odom``
(nav_msgs/Odometry, the ground truth's conventions) and ``/diagnostics``.

Timing uses message stamps (sim time) only, never the wall clock, so a lockstep run is
reproducible: each measurement is paired with the command of the largest stamp strictly below
its own, and in lockstep mode held until the command of the last control instant before it has
arrived (see :mod:`ballbot_control.eso_sync`). A measurement repeating the last stamp is a
lockstep resend: the estimate for it is published again. Out-of-order, malformed or non-finite
messages are dropped with a rate-limited warning.

Usage::

    python -m ballbot_control.eso_node --params-file config/model.yaml \\
        --params-file config/eso_node.yaml [-p mode:=realtime] [--ros-args -r __ns:=/robot1]
"""

from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np

from ballbot_control.eso import HOLDS, EsoConfig, ExtendedStateObserver
from ballbot_control.eso_sync import Arrival, CommandPairing, PairingConfig
from ballbot_control.errors import InputError
from ballbot_msgs_py import topics
from ballbot_msgs_py.config import require, to_flat_dict
from ballbot_msgs_py.node_runtime import run_node
from ballbot_sim.dynamics import BallbotModel, ModelParams
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

NODE_NAME = "eso_node"
NS = 1_000_000_000


@dataclasses.dataclass(frozen=True)
class EsoNodeConfig:
    """Parameters of eso_node (config/eso_node.yaml; the model from config/model.yaml).

    Rates in Hz, times in s, torques in N m. ``estimate_rate = 0`` publishes an estimate for every
    measurement; otherwise its period must be a multiple of the measurement period and divide the
    control period (the controller needs an estimate at every control instant).
    """

    model: ModelParams = dataclasses.field(default_factory=ModelParams)
    alpha_1: float = 4.1
    alpha_2: float = 8.1
    alpha_3: float = 1.5
    epsilon: float = 0.01
    measurement_hold: str = "foh"
    measurement_rate: float = 500.0
    control_rate: float = 50.0
    estimate_rate: float = 0.0
    mode: str = "lockstep"
    torque_limit: float = 5.0
    max_pending: int = 2000
    compile_model: bool = True
    diagnostics_period: float = 1.0
    qos_depth: int = 100

    def __post_init__(self) -> None:
        require(self.measurement_hold in HOLDS, "measurement_hold",
                f"must be one of {', '.join(HOLDS)}, got {self.measurement_hold!r}")
        for name in ("measurement_rate", "control_rate"):
            value = getattr(self, name)
            require(0.0 < value <= 1e6, name, f"must be in (0, 1e6] Hz, got {value}")
        require(self.estimate_rate >= 0.0, "estimate_rate", f"must be >= 0 Hz, got {self.estimate_rate}")
        meas, ctrl = self.measurement_period_ns, self.control_period_ns
        require(ctrl % meas == 0, "control_rate",
                f"control period {ctrl} ns must be a multiple of the measurement period {meas} ns")
        est = self.estimate_period_ns
        require(est % meas == 0 and ctrl % est == 0, "estimate_rate",
                f"estimate period {est} ns must be a multiple of the measurement period {meas} ns "
                f"and divide the control period {ctrl} ns")
        require(self.diagnostics_period > 0.0, "diagnostics_period",
                f"must be > 0 s, got {self.diagnostics_period}")
        require(self.qos_depth >= 1, "qos_depth", f"must be >= 1, got {self.qos_depth}")
        self.eso_config()
        self.pairing_config()

    @property
    def measurement_period_ns(self) -> int:
        return int(round(NS / self.measurement_rate))

    @property
    def control_period_ns(self) -> int:
        return int(round(NS / self.control_rate))

    @property
    def estimate_period_ns(self) -> int:
        if self.estimate_rate == 0.0:
            return self.measurement_period_ns
        return int(round(NS / self.estimate_rate))

    def eso_config(self) -> EsoConfig:
        return EsoConfig(alpha_1=self.alpha_1, alpha_2=self.alpha_2, alpha_3=self.alpha_3,
                         epsilon=self.epsilon, sample_period=self.measurement_period_ns / NS,
                         measurement_hold=self.measurement_hold)

    def pairing_config(self) -> PairingConfig:
        return PairingConfig(control_period_ns=self.control_period_ns, mode=self.mode,
                             torque_limit=self.torque_limit, max_pending=self.max_pending)


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)


def _set_stamp(header, stamp_ns: int) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(int(stamp_ns), NS)


def _vector(values, n: int, names, expected: tuple[str, ...], what: str) -> np.ndarray:
    """(n,) finite array from a JointState field, honouring the names' order if given."""
    if len(values) != n:
        raise InputError(f"{what}: expected {n} values, got {len(values)}")
    arr = np.asarray(values, dtype=float)
    if len(names):
        if sorted(names) != sorted(expected):
            raise InputError(f"{what}: names {list(names)} are not {list(expected)}")
        arr = arr[[list(names).index(name) for name in expected]]
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{what}: non-finite value")
    return arr


def _quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def estimate_to_odometry(stamp_ns: int, q, qd) -> Odometry:
    """Odometry in the ground truth's conventions (docs/ARCHITECTURE.md): frame odom, child
    base_link, position = ball centre, orientation = quaternion of Rx(phi_x) Ry(phi_y) Rz(phi_z),
    twist.linear = (x_dot, y_dot, 0) in odom, twist.angular = body angular velocity in base_link.
    """
    phi_x, phi_y, phi_z = (float(v) for v in q[2:5])
    rate_x, rate_y, rate_z = (float(v) for v in qd[2:5])
    half = [0.5 * phi_x, 0.5 * phi_y, 0.5 * phi_z]
    quat = _quat_mul(_quat_mul((math.cos(half[0]), math.sin(half[0]), 0.0, 0.0),
                               (math.cos(half[1]), 0.0, math.sin(half[1]), 0.0)),
                     (math.cos(half[2]), 0.0, 0.0, math.sin(half[2])))
    # w_body = Rz^T Ry^T [rate_x, 0, 0] + Rz^T [0, rate_y, 0] + [0, 0, rate_z]
    cy, sy, cz, sz = math.cos(phi_y), math.sin(phi_y), math.cos(phi_z), math.sin(phi_z)
    wx, wy, wz = rate_x * cy, 0.0, rate_x * sy  # Ry^T [rate_x, 0, 0]
    wy += rate_y
    w_body = (cz * wx + sz * wy, -sz * wx + cz * wy, wz + rate_z)
    odom = Odometry()
    _set_stamp(odom.header, stamp_ns)
    odom.header.frame_id = topics.ODOM_FRAME
    odom.child_frame_id = topics.BASE_FRAME
    odom.pose.pose.position.x, odom.pose.pose.position.y = float(q[0]), float(q[1])
    o = odom.pose.pose.orientation
    o.w, o.x, o.y, o.z = quat
    odom.twist.twist.linear.x, odom.twist.twist.linear.y = float(qd[0]), float(qd[1])
    a = odom.twist.twist.angular
    a.x, a.y, a.z = w_body
    return odom


class EsoNode(Node):
    """The ROS side of :class:`~ballbot_control.eso.ExtendedStateObserver`."""

    def __init__(self, config: EsoNodeConfig):
        super().__init__(NODE_NAME)
        self.config = config
        self._declare_read_only(config)
        self.model = BallbotModel(config.model)
        self.eso = ExtendedStateObserver(self.model, config.eso_config(),
                                         compile_functions=config.compile_model)
        self.pairing = CommandPairing(config.pairing_config())
        self._est_period = config.estimate_period_ns
        self._diag_period = int(round(config.diagnostics_period * NS))
        self._next_diag_ns: int | None = None
        self._last_bucket: int | None = None
        self._last_published: tuple[int, JointState, Odometry] | None = None
        self.counts = {"processed": 0, "published": 0, "resent": 0, "dropped_measurements": 0,
                       "dropped_commands": 0, "uneven_periods": 0}
        self._innovation_sq = 0.0
        self._innovation_n = 0

        reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=config.qos_depth,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
        self.estimate_pub = self.create_publisher(JointState, topics.ESTIMATE, reliable)
        self.odom_pub = self.create_publisher(Odometry, topics.ODOM, reliable)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        # commands first: a command and the measurement it unblocks are handled in one callback
        self.create_subscription(JointState, topics.WHEEL_TORQUE_CMD, self._on_command, reliable)
        self.create_subscription(JointState, topics.MEASUREMENT, self._on_measurement, reliable)
        poles = ", ".join(f"{complex(p):.1f}" for p in config.eso_config().poles())
        self.get_logger().info(
            f"ESO poles [{poles}] rad/s, {config.measurement_rate:g} Hz measurements "
            f"({config.measurement_hold}), control {config.control_rate:g} Hz, {config.mode}")

    def _declare_read_only(self, config: EsoNodeConfig) -> None:
        descriptor = ParameterDescriptor(read_only=True)
        for name, value in to_flat_dict(config).items():
            self.declare_parameter(name, value, descriptor)

    # ---- inputs --------------------------------------------------------------------------------
    def _warn(self, text: str) -> None:
        self.get_logger().warning(text, throttle_duration_sec=1.0)

    def _on_command(self, msg: JointState) -> None:
        stamp = _stamp_ns(msg.header.stamp)
        try:
            u = _vector(msg.effort, 3, msg.name, topics.WHEEL_NAMES, "wheel_torque_cmd")
        except InputError as exc:
            self.counts["dropped_commands"] += 1
            self._warn(f"dropped command at {stamp} ns: {exc}")
            return
        if not self.pairing.add_command(stamp, u):
            latest = self.pairing.latest_command_ns
            if stamp != latest:  # an exact repeat is a controller resend: nothing to do
                self.counts["dropped_commands"] += 1
                self._warn(f"dropped out-of-order command at {stamp} ns (latest {latest} ns)")
            return
        self._process_ready()

    def _on_measurement(self, msg: JointState) -> None:
        stamp = _stamp_ns(msg.header.stamp)
        try:
            q = _vector(msg.position, 5, msg.name, topics.COORDINATE_NAMES, "measurement")
        except InputError as exc:
            self.counts["dropped_measurements"] += 1
            self._warn(f"dropped measurement at {stamp} ns: {exc}")
            return
        arrival = self.pairing.add_measurement(stamp, q)
        if arrival is Arrival.RESEND:
            if self._last_published is not None and self._last_published[0] == stamp:
                self.estimate_pub.publish(self._last_published[1])
                self.odom_pub.publish(self._last_published[2])
                self.counts["resent"] += 1
            return
        if arrival in (Arrival.OUT_OF_ORDER, Arrival.OVERFLOW):
            self.counts["dropped_measurements"] += 1
            self._warn(f"dropped {arrival.value} measurement at {stamp} ns "
                       f"(last processed {self.pairing.last_processed_ns} ns, "
                       f"{self.pairing.pending} held)")
            return
        self._process_ready()

    # ---- processing ----------------------------------------------------------------------------
    def _process_ready(self) -> None:
        for sample in self.pairing.pop_ready():
            try:
                if sample.dt_ns == 0:
                    est = self.eso.initialize(sample.q)
                else:
                    if sample.dt_ns != self.config.measurement_period_ns:
                        self.counts["uneven_periods"] += 1
                    est = self.eso.update(sample.q, sample.u, sample.dt_ns / NS)
                    self._innovation_sq += float(np.sum((sample.q - est.q1) ** 2))
                    self._innovation_n += 1
            except InputError as exc:
                self.counts["dropped_measurements"] += 1
                self._warn(f"observer refused the measurement at {sample.stamp_ns} ns: {exc}")
                continue
            self.counts["processed"] += 1
            bucket = sample.stamp_ns // self._est_period
            if self._last_bucket is None or bucket > self._last_bucket:
                self._last_bucket = bucket
                self._publish(sample.stamp_ns, est)
            self._maybe_diagnostics(sample.stamp_ns)

    def _publish(self, stamp_ns: int, est) -> None:
        msg = JointState()
        _set_stamp(msg.header, stamp_ns)
        msg.header.frame_id = topics.BASE_FRAME
        msg.name = list(topics.COORDINATE_NAMES)
        msg.position = est.q1.tolist()
        msg.velocity = est.q2.tolist()
        msg.effort = est.q3.tolist()
        odom = estimate_to_odometry(stamp_ns, est.q1, est.q2)
        self.estimate_pub.publish(msg)
        self.odom_pub.publish(odom)
        self._last_published = (stamp_ns, msg, odom)
        self.counts["published"] += 1

    def _maybe_diagnostics(self, stamp_ns: int) -> None:
        if self._next_diag_ns is not None and stamp_ns < self._next_diag_ns:
            return
        self._next_diag_ns = (stamp_ns // self._diag_period + 1) * self._diag_period
        status = DiagnosticStatus(name=f"{self.get_name()}: extended state observer",
                                  hardware_id="ballbot")
        status.level, status.message = DiagnosticStatus.OK, "ok"
        dropped = self.counts["dropped_measurements"] + self.counts["dropped_commands"]
        if dropped:
            status.level, status.message = DiagnosticStatus.WARN, f"{dropped} inputs dropped"
        values = dict(self.counts)
        values["held_measurements"] = self.pairing.pending
        values["last_stamp_ns"] = stamp_ns
        values["latest_command_ns"] = self.pairing.latest_command_ns
        values["mode"] = self.config.mode
        rms = math.sqrt(self._innovation_sq / self._innovation_n) if self._innovation_n else 0.0
        values["residual_rms"] = f"{rms:.3e}"
        values["cached_periods"] = len(self.eso.cached_periods)
        self._innovation_sq, self._innovation_n = 0.0, 0
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        diag = DiagnosticArray()
        _set_stamp(diag.header, stamp_ns)
        diag.status = [status]
        self.diag_pub.publish(diag)


def make_node(config: EsoNodeConfig, ros_args: list[str]) -> EsoNode:
    return EsoNode(config)


def main(argv: list[str] | None = None) -> int:
    return run_node(NODE_NAME, __doc__.splitlines()[0], EsoNodeConfig, make_node, argv)


if __name__ == "__main__":
    sys.exit(main())
