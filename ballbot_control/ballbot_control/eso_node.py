"""eso_node: Extended State Observer (eq. 13) from measurements and the torques in force.

Subscribes ``ballbot/measurement`` (sensor_msgs/JointState, position = q),
``ballbot/wheel_torque_cmd`` (JointState, effort = wheel torques, stamp = control instant) and,
in real time, ``/clock`` (the plant step each command reaches the plant in).
Publishes ``ballbot/estimate`` (JointState: position = q_hat_1, velocity = q_hat_2,
effort = q_hat_3, the total disturbance in generalized accelerations), ``ballbot/odom``
(nav_msgs/Odometry, the ground truth's conventions: twist in ``base_link``) and ``/diagnostics``.

Odometry covariances (docs/TF.md): the pose covariance is diagonal, each coordinate's variance
being the running mean square of the observer's residual ``q - q_hat_1`` (an exponential average
over about 100 measurements): what the observer knows of its own position error. The twist
covariance stays all zeros, "covariance unknown" in the convention of sensor_msgs/Imu: the
observer has no model of its velocity error.

Timing uses message stamps (sim time) only, never the wall clock, so a lockstep run is
reproducible: each measurement is paired with the command of the largest stamp strictly below
its own, and in lockstep mode held until the command of the last control instant before it has
arrived (see :mod:`ballbot_control.eso.sync`). A measurement repeating the last stamp is a
lockstep resend: the estimate for it is published again. Out-of-order, malformed or non-finite
messages are dropped with a rate-limited warning.

Usage (the installed defaults, model.yaml and eso_node.yaml, load by themselves)::

    eso_node [--ros-args [--params-file FILE] [-p mode:=realtime] [-r __ns:=/robot1]]
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import numpy as np

from ballbot_control.eso.observer import HOLDS, EsoConfig, ExtendedStateObserver
from ballbot_control.eso.sync import Arrival, CommandPairing, PairingConfig, SimClockFollower
from ballbot_control.errors import InputError
from ballbot_msgs_py import topics
from ballbot_msgs_py.config import require
from ballbot_msgs_py.conversions import (MessageError, diagnostic_array, diagnostic_status,
                                         odometry_values, parse_measurement, parse_torque_cmd,
                                         pose_covariance_from_q)
from ballbot_msgs_py.node_runtime import run_node
from ballbot_msgs_py.message_cdr import odometry_cdr, pose_transform, state_msg_cdr, tf_cdr
from ballbot_msgs_py.stamps import NS_PER_S, stamp_to_ns
from ballbot_msgs_py.qos import (DIAGNOSTICS, LATCHED, STREAM, STREAM_INPUT, TF, TF_STATIC,
                                 subscribe)
from ballbot_sim.robot_model import fixed_frames, urdf
from geometry_msgs.msg import TransformStamped
from std_msgs.msg import String
from ballbot_msgs_py.param_specs import ParamDoc, describe
from ballbot_msgs_py.resources import config_file
from ballbot_sim.dynamics import BallbotModel, ModelParams
from diagnostic_msgs.msg import DiagnosticArray
from tf2_msgs.msg import TFMessage
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

NODE_NAME = "eso_node"
NS = NS_PER_S
#: A measurement more than this ahead of the newest one is refused (sim time advances in steps of
#: one measurement period; a stamp far ahead would make every later real measurement "old").
MAX_MEASUREMENT_JUMP_NS = NS
#: weight of each new squared residual in the running variance of the odometry pose (~100 samples)
RESIDUAL_AVERAGING = 0.01


@dataclasses.dataclass(frozen=True)
class EsoNodeConfig:
    """Parameters of eso_node (config/eso_node.yaml; the model from config/model.yaml).

    Rates in Hz, times in s, torques in N m. ``estimate_rate = 0`` publishes an estimate for every
    measurement; otherwise its period must be a multiple of the measurement period and divide the
    control period (the controller needs an estimate at every control instant).
    """

    model: ModelParams = dataclasses.field(default_factory=ModelParams)
    # the observer's own defaults (Table 1's gains): one home, in EsoConfig
    alpha_1: float = EsoConfig.alpha_1
    alpha_2: float = EsoConfig.alpha_2
    alpha_3: float = EsoConfig.alpha_3
    epsilon: float = EsoConfig.epsilon
    measurement_hold: str = EsoConfig.measurement_hold
    measurement_rate: float = 200.0
    control_rate: float = 50.0
    estimate_rate: float = 0.0
    mode: str = "lockstep"
    torque_limit: float = 10.0
    max_pending: int = 2000
    compile_model: bool = True
    diagnostics_period: float = 1.0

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


describe(EsoNodeConfig, {
    "alpha_1": ParamDoc("observer gain alpha_1 of eq. (13), Table 1; H of eq. (14) must be "
                        "Hurwitz"),
    "alpha_2": ParamDoc("observer gain alpha_2 of eq. (13)"),
    "alpha_3": ParamDoc("observer gain alpha_3 of eq. (13)"),
    "epsilon": ParamDoc("observer time scale: poles at eig(H) / epsilon", "s", "(0, inf)"),
    "measurement_hold": ParamDoc("foh: q linear between samples (accurate); zoh: q held"),
    "measurement_rate": ParamDoc("the sim's measurement grid (shared, in model.yaml)", "Hz",
                                 "(0, 1e6]"),
    "control_rate": ParamDoc("the controller's grid (shared, in model.yaml); lockstep waits for "
                             "its commands", "Hz", "(0, 1e6]"),
    "estimate_rate": ParamDoc("rate of ballbot/estimate; 0 = one for every measurement", "Hz",
                              "[0, inf)"),
    "mode": ParamDoc("lockstep (waits for the command in force) or realtime (latest command, "
                     "zero before any)"),
    "torque_limit": ParamDoc("the plant's wheel torque saturation, applied to the commands "
                             "(shared with the sim, in model.yaml)", "N m", "(0, inf)"),
    "max_pending": ParamDoc("measurements held while waiting for a command, then dropped", "",
                            "[1, inf)"),
    "compile_model": ParamDoc("compile b(q) u and f_known to C (cached)"),
    "diagnostics_period": ParamDoc("sim time between /diagnostics messages", "s", "(0, inf)"),
})


def default_files() -> list:
    """The installed defaults: the shared model and rates, then eso_node.yaml."""
    return [config_file("model.yaml", "ballbot_control"),
            config_file("eso_node.yaml", "ballbot_control")]


class EsoNode(Node):
    """The ROS side of :class:`~ballbot_control.eso.observer.ExtendedStateObserver`."""

    def __init__(self, config: EsoNodeConfig):
        super().__init__(NODE_NAME)
        self.config = config
        self.model = BallbotModel(config.model)
        self.eso = ExtendedStateObserver(self.model, config.eso_config(),
                                         compile_functions=config.compile_model)
        self.pairing = CommandPairing(config.pairing_config())
        self._est_period = config.estimate_period_ns
        self._diag_period = int(round(config.diagnostics_period * NS))
        self._next_diag_ns: int | None = None
        self._last_bucket: int | None = None
        self._last_published: tuple[int, bytes, bytes | None] | None = None
        self.counts = {"processed": 0, "published": 0, "resent": 0, "dropped_measurements": 0,
                       "dropped_commands": 0, "uneven_periods": 0}
        self._residual_sq = 0.0
        self._residual_n = 0
        self._residual_var = np.zeros(5)     # running mean square per coordinate [m^2, rad^2]
        self._newest_measurement_ns: int | None = None

        self.estimate_pub = self.create_publisher(JointState, topics.ESTIMATE, STREAM)
        self.odom_pub = self.create_publisher(Odometry, topics.ODOM, STREAM)
        # odom -> base_link of every published estimate (the control rate or faster)
        self.tf_pub = self.create_publisher(TFMessage, topics.TF, TF)
        self._publish_robot_model(config.model)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS)
        # real time: a command is paired from the plant step it reached the plant in, which
        # /clock tells (ballbot_control.eso.sync); the /clock period divides the control period,
        # so extrapolating one control period past the newest tick covers a missed one
        self._sim_clock: SimClockFollower | None = None
        if config.mode == "realtime":
            self._sim_clock = SimClockFollower(config.control_period_ns,
                                               config.measurement_period_ns)
            subscribe(self, Clock, topics.CLOCK, self._on_clock, STREAM_INPUT)
        subscribe(self, JointState, topics.WHEEL_TORQUE_CMD, self._on_command, STREAM)
        subscribe(self, JointState, topics.MEASUREMENT, self._on_measurement, STREAM)
        poles = ", ".join(f"{complex(p):.1f}" for p in config.eso_config().poles())
        self.get_logger().info(
            f"ESO poles [{poles}] rad/s, {config.measurement_rate:g} Hz measurements "
            f"({config.measurement_hold}), control {config.control_rate:g} Hz, {config.mode}")

    def _publish_robot_model(self, params) -> None:
        """Latched ``robot_description`` (the URDF) and ``tf_static`` (its fixed frames)."""
        self.description_pub = self.create_publisher(String, topics.ROBOT_DESCRIPTION, LATCHED)
        self.description_pub.publish(String(data=urdf(params)))
        self.tf_static_pub = self.create_publisher(TFMessage, topics.TF_STATIC, TF_STATIC)
        stamp = self.get_clock().now().to_msg()
        static = []
        for child, xyz, quat in fixed_frames(params):
            tf = TransformStamped(child_frame_id=child)
            tf.header.stamp, tf.header.frame_id = stamp, topics.BASE_FRAME
            t, r = tf.transform.translation, tf.transform.rotation
            t.x, t.y, t.z = (float(v) for v in xyz)
            r.x, r.y, r.z, r.w = (float(v) for v in quat)
            static.append(tf)
        self.tf_static_pub.publish(TFMessage(transforms=static))

    # ---- inputs --------------------------------------------------------------------------------
    def _warn(self, text: str) -> None:
        self.get_logger().warning(text, throttle_duration_sec=1.0)

    def _on_command(self, msg: JointState) -> None:
        try:
            stamp, u = parse_torque_cmd(msg)
        except MessageError as exc:
            self.counts["dropped_commands"] += 1
            self._warn(f"dropped wheel_torque_cmd: {exc}")
            return
        newest = self._newest_measurement_ns
        if newest is not None and stamp > newest + self.config.control_period_ns:
            # a command answers an estimate of a measurement already sent; one stamped later
            # would be taken as the latest and make every real command after it "out of order"
            self.counts["dropped_commands"] += 1
            self._warn(f"dropped wheel_torque_cmd stamped {stamp} ns, in the future of the newest "
                       f"measurement ({newest} ns)")
            return
        in_force = None
        if self._sim_clock is not None:
            in_force = self._sim_clock.in_force(time.monotonic_ns())
        if not self.pairing.add_command(stamp, u, in_force):
            latest = self.pairing.latest_command_ns
            if stamp != latest:  # an exact repeat is a controller resend: nothing to do
                self.counts["dropped_commands"] += 1
                self._warn(f"dropped out-of-order command at {stamp} ns (latest {latest} ns)")
            return
        self._process_ready()

    def _on_clock(self, msg: Clock) -> None:
        self._sim_clock.observe(stamp_to_ns(msg.clock), time.monotonic_ns())

    def _on_measurement(self, msg: JointState) -> None:
        try:
            stamp, q = parse_measurement(msg)
        except MessageError as exc:
            self.counts["dropped_measurements"] += 1
            self._warn(f"dropped measurement: {exc}")
            return
        newest = self._newest_measurement_ns
        if newest is not None and stamp > newest + MAX_MEASUREMENT_JUMP_NS:
            self.counts["dropped_measurements"] += 1
            self._warn(f"dropped measurement stamped {stamp} ns: more than "
                       f"{MAX_MEASUREMENT_JUMP_NS / NS:g} s after the newest ({newest} ns)")
            return
        arrival = self.pairing.add_measurement(stamp, q)
        if arrival is Arrival.QUEUED:
            self._newest_measurement_ns = stamp
        if arrival is Arrival.RESEND:
            if self._last_published is not None and self._last_published[0] == stamp:
                self.estimate_pub.publish(self._last_published[1])
                if self._last_published[2] is not None:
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
                    residual_sq = (sample.q - est.q1) ** 2
                    self._residual_sq += float(np.sum(residual_sq))
                    self._residual_n += 1
                    self._residual_var += RESIDUAL_AVERAGING * (residual_sq - self._residual_var)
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
        msg = state_msg_cdr(stamp_ns, est.q1, est.q2, est.q3)   # bytes: ~30 us less to publish
        self.estimate_pub.publish(msg)
        # odom and TF only when someone listens (another robot's obstacle node, a recorder,
        # RViz), and as CDR bytes (ballbot_msgs_py.message_cdr): rclpy's objects for the two
        # cost ~100 us in the lockstep chain (measured)
        odom = None
        want_odom = self.odom_pub.get_subscription_count() > 0
        want_tf = self.tf_pub.get_subscription_count() > 0
        if want_odom or want_tf:
            pose = odometry_values(est.state)        # once for both
            if want_odom:
                odom = odometry_cdr(stamp_ns, pose,
                                    pose_covariance=pose_covariance_from_q(self._residual_var))
                self.odom_pub.publish(odom)
            if want_tf:
                self.tf_pub.publish(tf_cdr(stamp_ns, [
                    pose_transform(pose, topics.ODOM_FRAME, topics.BASE_FRAME)]))
        self._last_published = (stamp_ns, msg, odom)
        self.counts["published"] += 1

    def _maybe_diagnostics(self, stamp_ns: int) -> None:
        if self._next_diag_ns is not None and stamp_ns < self._next_diag_ns:
            return
        self._next_diag_ns = (stamp_ns // self._diag_period + 1) * self._diag_period
        dropped = self.counts["dropped_measurements"] + self.counts["dropped_commands"]
        values: dict = dict(self.counts)
        values["held_measurements"] = self.pairing.pending
        values["last_stamp_ns"] = stamp_ns
        values["latest_command_ns"] = self.pairing.latest_command_ns
        values["mode"] = self.config.mode
        rms = math.sqrt(self._residual_sq / self._residual_n) if self._residual_n else 0.0
        values["residual_rms"] = rms  # |q - q_hat_1| after each update, since the last report
        values["cached_periods"] = len(self.eso.cached_periods)
        self._residual_sq, self._residual_n = 0.0, 0
        status = diagnostic_status(
            f"{self.get_name()}: extended state observer", values,
            level="WARN" if dropped else "OK",
            message=f"{dropped} inputs dropped" if dropped else "ok", hardware_id="ballbot")
        self.diag_pub.publish(diagnostic_array(stamp_ns, [status]))


def make_node(config: EsoNodeConfig, ros_args: list[str]) -> EsoNode:
    return EsoNode(config)


def main(argv: list[str] | None = None) -> int:
    return run_node(NODE_NAME, __doc__.splitlines()[0], EsoNodeConfig, make_node, argv,
                    default_files=default_files)


if __name__ == "__main__":
    sys.exit(main())
