"""nmpc_node: the CBF-NMPC (:mod:`ballbot_control.nmpc`) on the ROS graph.

Subscribes ``ballbot/estimate`` (JointState: position q_hat_1, velocity q_hat_2, effort q_hat_3),
``ballbot/obstacles`` (MarkerArray, :mod:`ballbot_msgs_py.obstacle_markers`) and the reference
inputs of :mod:`ballbot_control.reference.inputs` (``ballbot/plan`` nav_msgs/Path with the
default QoS, whose pose stamps are the times to be there; goal and cmd_vel). Publishes
``ballbot/wheel_torque_cmd`` (JointState wheel_1..3, effort [N m], stamp = the estimate's),
``ballbot/nmpc/predicted_path`` (nav_msgs/Path) and ``/diagnostics``.

Timing (sim time, integer ns): the controller answers estimates whose stamp is on its control
grid (``stamp % period == 0``); others are ignored. ``d_hat = q_hat_3 - f_known(q_hat_1,
q_hat_2)`` is held over the horizon. Obstacles are predicted at constant velocity from each
one's stamp. An exact repeat of the last answered stamp is a lockstep resend: the same command
is published again. Until a plan arrives the robot balances where the first estimate was.

Lockstep (``mode: lockstep``, default): before solving for t_k the node waits, bounded by
``obstacle_timeout`` wall seconds, for the obstacle message stamped exactly t_k (when an
obstacle publisher exists), so its inputs never depend on wall-clock timing; waiting is
event-driven, never blocking the executor. The solver's ``time_budget`` is disabled in
lockstep (a wall-clock test would break reproducibility) and applies in ``realtime`` mode.
Malformed or non-finite messages are dropped with a rate-limited warning.

Usage (the installed defaults, model.yaml and nmpc_node.yaml, load by themselves)::

    nmpc_node [--ros-args [--params-file FILE] [-p nmpc.use_cbf:=false] [-r __ns:=/robot1]]
"""

from __future__ import annotations

import collections
import dataclasses
import math
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from ballbot_control.nmpc.controller import Nmpc, NmpcConfig, StateEstimate
from ballbot_control.nmpc.safe_stop import (PathExpiry, SafeStop, SafeStopConfig, StopCause,
                                            held_obstacles)
from ballbot_control.nmpc.supervision import (EstimateAge, FallbackReport, Freshness,
                                              GateAction, ObstacleGate, ObstacleWatch,
                                              PublisherPresence)
from ballbot_control.reference.inputs import ReferenceInputs, ReferenceInputsConfig
from ballbot_msgs_py import topics
from ballbot_msgs_py.cdr import path_cdr
from ballbot_msgs_py.config import require
from ballbot_msgs_py.conversions import (MessageError, diagnostic_array, diagnostic_status,
                                         parse_state)
from ballbot_msgs_py.message_cdr import torque_cmd_cdr
from ballbot_msgs_py.node_runtime import run_node
from ballbot_msgs_py.obstacle_cdr import decode_cdr
from ballbot_msgs_py.qos import DIAGNOSTICS, STREAM, qos_watch, subscribe
from ballbot_msgs_py.stamps import NS_PER_S
from ballbot_msgs_py.step_log import STEP_LOG_KEY, STEP_LOG_LIMIT, format_step_log
from ballbot_msgs_py.param_specs import ParamDoc, describe
from ballbot_msgs_py.resources import config_file
from ballbot_sim.dynamics import BallbotModel, ModelParams

NODE_NAME = "nmpc_node"
NS = NS_PER_S
MODES = ("lockstep", "realtime")
#: wall time for which a seen obstacle publisher is believed without asking the graph again
PUBLISHER_REFRESH_NS = 100_000_000


@dataclasses.dataclass(frozen=True)
class NmpcNodeConfig:
    """Parameters of nmpc_node (config/nmpc_node.yaml; the model from config/model.yaml).

    Rates in Hz, times in s (``obstacle_timeout`` and ``time_budget`` in wall seconds).
    """

    model: ModelParams = dataclasses.field(default_factory=ModelParams)
    nmpc: NmpcConfig = dataclasses.field(default_factory=NmpcConfig)
    reference: ReferenceInputsConfig = dataclasses.field(default_factory=ReferenceInputsConfig)
    control_rate: float = 50.0
    mode: str = "lockstep"
    obstacle_timeout: float = 0.5
    time_budget: float = 0.012
    diagnostics_period: float = 1.0
    latency_compensation: bool = True
    command_delay: float = 0.004
    stale_after: float = 0.05
    estimate_timeout: float = 0.1
    obstacle_loss_timeout: float = 0.1
    max_future: float = 1.0
    frame_id: str = topics.ODOM_FRAME

    def __post_init__(self):
        require(0.0 < self.control_rate <= 1000.0, "control_rate",
                f"must be in (0, 1000] Hz, got {self.control_rate}")
        require(self.mode in MODES, "mode", f"must be one of {MODES}, got {self.mode!r}")
        require(self.obstacle_timeout >= 0.0, "obstacle_timeout",
                f"must be >= 0 s, got {self.obstacle_timeout}")
        require(self.time_budget > 0.0, "time_budget", f"must be > 0 s, got {self.time_budget}")
        require(0.0 <= self.command_delay < 1.0, "command_delay",
                f"must be in [0, 1) s, got {self.command_delay}")
        require(self.stale_after > 0.0, "stale_after",
                f"must be > 0 s, got {self.stale_after}")
        require(self.estimate_timeout > 0.0, "estimate_timeout",
                f"must be > 0 s, got {self.estimate_timeout}")
        require(self.obstacle_loss_timeout > 0.0, "obstacle_loss_timeout",
                f"must be > 0 s, got {self.obstacle_loss_timeout}")
        require(self.max_future > 0.0, "max_future", f"must be > 0 s, got {self.max_future}")
        require(self.diagnostics_period > 0.0, "diagnostics_period",
                f"must be > 0 s, got {self.diagnostics_period}")

    @property
    def period_ns(self) -> int:
        return int(round(NS / self.control_rate))

    def controller_config(self) -> NmpcConfig:
        """The core's config with this node's control period and mode-dependent budget."""
        budget = self.time_budget if self.mode == "realtime" else None
        return self.nmpc.replace(control_period=self.period_ns / NS, time_budget=budget)


describe(NmpcNodeConfig, {
    "control_rate": ParamDoc("control grid (shared, in model.yaml): estimates stamped on it are "
                             "answered", "Hz", "(0, 1000]"),
    "mode": ParamDoc("lockstep (waits for the obstacles of each instant) or realtime"),
    "obstacle_timeout": ParamDoc("lockstep: wait this long for the obstacle message of t_k",
                                 "wall s", "[0, inf)"),
    "time_budget": ParamDoc("realtime: a later solve is replaced by the fallback", "wall s",
                            "(0, inf)"),
    "diagnostics_period": ParamDoc("sim time between /diagnostics messages", "s", "(0, inf)"),
    "latency_compensation": ParamDoc("realtime: predict the estimate forward by the expected "
                                     "delay"),
    "command_delay": ParamDoc("realtime: best-case estimate-to-plant transport", "wall s",
                              "[0, 1)"),
    "stale_after": ParamDoc("realtime: extra lag after which an estimate is answered by the "
                            "fallback without a solve", "wall s", "(0, inf)"),
    "estimate_timeout": ParamDoc("realtime: an estimate lagging /clock by more gets the LQR "
                                 "fallback", "s", "(0, inf)"),
    "obstacle_loss_timeout": ParamDoc("realtime: newest obstacles this much older than the estimate: the "
                                      "robot brakes and holds", "s", "(0, inf)"),
    "max_future": ParamDoc("estimates and obstacles stamped further past /clock are dropped",
                           "s", "(0, inf)"),
    "frame_id": ParamDoc("frame of the predicted path"),
})


def default_files() -> list:
    """The installed defaults: the shared model and rates, then nmpc_node.yaml."""
    return [config_file("model.yaml", "ballbot_control"),
            config_file("nmpc_node.yaml", "ballbot_control")]


class NmpcNode(Node):
    """ROS wrapper of :class:`~ballbot_control.nmpc.controller.Nmpc`."""

    def __init__(self, config: NmpcNodeConfig):
        super().__init__(NODE_NAME, parameter_overrides=[
            Parameter("use_sim_time", Parameter.Type.BOOL, True)])
        self.config = config
        self.model = BallbotModel(config.model)
        self.controller = Nmpc(config.controller_config(), self.model)
        self.period_ns = config.period_ns
        self.reference = ReferenceInputs(self, config.reference)
        self.cmd_pub = self.create_publisher(JointState, topics.WHEEL_TORQUE_CMD, STREAM)
        self.path_pub = self.create_publisher(Path, topics.PREDICTED_PATH, STREAM)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS)
        subscribe(self, JointState, topics.ESTIMATE, self._on_estimate, STREAM)
        subscribe(self, MarkerArray, topics.OBSTACLES, self._on_obstacles, STREAM, raw=True)
        self.last: tuple[int, bytes] | None = None   # (stamp, the command sent for it)
        self.result = None
        self.counts = {"commands": 0, "resent": 0, "dropped_estimates": 0, "off_grid": 0,
                       "dropped_obstacles": 0, "obstacle_timeouts": 0, "rejected_obstacles": 0,
                       "stale_estimates": 0, "future_estimates": 0, "future_obstacles": 0,
                       "slack_steps": 0}
        self._next_diag_ns: int | None = None
        # the policy (ballbot_control.nmpc.supervision, .safe_stop): pure, unit-tested
        self.gate = ObstacleGate(int(config.obstacle_timeout * NS))
        self.watch = ObstacleWatch(int(config.obstacle_loss_timeout * NS))
        self.obstacle_publisher = PublisherPresence(PUBLISHER_REFRESH_NS)
        self.age = EstimateAge(int(config.estimate_timeout * NS), int(config.stale_after * NS),
                               config.command_delay, self.period_ns / NS,
                               config.latency_compensation)
        cfg = self.controller.config
        self.safe_stop = SafeStop(SafeStopConfig(
            deceleration=config.reference.stop_deceleration,
            obstacle_margin=cfg.robot_radius + cfg.safety_margin,
            extrapolation_ns=int(round(cfg.horizon * NS))))
        self.expiry = PathExpiry(self.safe_stop.config.arrival_tolerance,
                                 self.safe_stop.config.deceleration)
        self.report = FallbackReport()
        # wall clock: the lockstep obstacle wait times out even while sim time stands still,
        # and no timer callback rides on every /clock message
        self._timer = self.create_timer(0.02, self._check_pending,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._slack_period_max = 0.0
        # every step's timings until the next status (ballbot_msgs_py.step_log)
        self._step_log: collections.deque = collections.deque(maxlen=STEP_LOG_LIMIT)
        # real time: start warm (the cold start's 30 SQP iterations outlast a control period)
        self.controller.warm_up(keep=config.mode == "realtime")
        cfg = self.controller.config
        self.get_logger().info(
            f"NMPC {cfg.solver}/{cfg.qp_solver} ({self._qp_binding()}), "
            f"horizon {cfg.horizon:g} s in {cfg.stages} x "
            f"{cfg.step:g} s, control {config.control_rate:g} Hz, cbf {cfg.use_cbf}, "
            f"disturbance compensation {cfg.use_disturbance_compensation}, {config.mode}")

    def _qp_binding(self) -> str:
        """``direct`` or ``casadi`` (how hpipm is called), else the QP plugin's or solver's name."""
        backend = getattr(self.controller.solver, "backend", None)
        return backend.binding if backend is not None else self.controller.config.solver

    def _warn(self, text: str) -> None:
        self.get_logger().warning(text, throttle_duration_sec=1.0)

    def _too_far_ahead(self, stamp_ns: int) -> bool:
        """A stamp more than ``max_future`` s past both /clock and the newest accepted estimate
        (one such message must not make every real one look out of order)."""
        newest = max(self.get_clock().now().nanoseconds, self.last[0] if self.last else -1)
        return newest >= 0 and stamp_ns > newest + int(self.config.max_future * NS)

    # ---- inputs ---------------------------------------------------------------------------
    def _on_obstacles(self, data: bytes) -> None:
        # read from the CDR bytes: rclpy's conversion of a MarkerArray into Python objects
        # took 0.5-0.8 ms per message for two obstacles (ballbot_msgs_py.obstacle_cdr)
        try:
            decoded = decode_cdr(data)
        except MessageError as exc:
            self.counts["dropped_obstacles"] += 1
            self._warn(f"dropped obstacle message: {exc}")
            return
        if decoded.rejected:
            self.counts["rejected_obstacles"] += len(decoded.rejected)
            self._warn(f"rejected {len(decoded.rejected)} obstacles: {decoded.rejected[0].reason}")
        stamps = {ob.stamp_ns for ob in decoded.obstacles}
        stamp = stamps.pop() if len(stamps) == 1 else None
        if stamp is None:   # empty (or mixed) set: the markers' header stamp, if any
            stamp = decoded.stamp_ns if decoded.stamp_ns is not None else self.gate.latest_stamp_ns
        if self._too_far_ahead(stamp):
            self.counts["future_obstacles"] += 1
            self._warn(f"dropped obstacle message stamped {stamp} ns: more than "
                       f"{self.config.max_future:g} s in the future")
            return
        if self.watch.message(stamp):
            self.get_logger().info(f"obstacles back at {stamp} ns: leaving brake_and_hold")
        ready = self.gate.add(stamp, decoded.obstacles)
        if ready is not None:
            self._solve(ready, self.gate.obstacles_for(ready.stamp_ns))

    def _on_estimate(self, msg: JointState) -> None:
        try:
            stamp, q, qd, q3 = parse_state(msg, 5)
        except MessageError as exc:
            self.counts["dropped_estimates"] += 1
            self._warn(f"dropped estimate: {exc}")
            return
        if stamp % self.period_ns:
            self.counts["off_grid"] += 1
            return
        if self.last is not None and stamp == self.last[0]:
            self.cmd_pub.publish(self.last[1])          # lockstep resend
            self.counts["resent"] += 1
            return
        pending = self.gate.pending
        if pending is not None and stamp == pending.stamp_ns:
            return                                      # still waiting for its obstacles
        if self._too_far_ahead(stamp):
            self.counts["future_estimates"] += 1
            self._warn(f"dropped estimate stamped {stamp} ns: more than "
                       f"{self.config.max_future:g} s in the future")
            return
        if self.last is not None and stamp < self.last[0]:
            self.counts["dropped_estimates"] += 1
            self._warn(f"dropped out-of-order estimate at {stamp} ns (last {self.last[0]} ns)")
            return
        x = np.concatenate([q, qd])
        estimate = StateEstimate(stamp, x, q3 - self.controller.known_acceleration(x))
        lockstep = self.config.mode == "lockstep"
        publisher = lockstep and self.obstacle_publisher.present(
            time.monotonic_ns(), lambda: self.count_publishers(topics.OBSTACLES))
        # no newer obstacles for the loss timeout, judged at the estimate's stamp (in lockstep
        # once no obstacle publisher is left to wait for). Not against /clock in real time: a
        # graph running late as a whole has estimates and obstacles equally old, and judging
        # them against /clock flapped brake_and_hold on and off every period until the robot
        # fell (a soak at 592 s); an estimate's own lag is EstimateAge's to answer.
        if not lockstep or not publisher:
            if self.watch.check(stamp, stamp):
                self._log_loss(stamp)
        decision = self.gate.offer(estimate, time.monotonic_ns(),
                                   wait=publisher and not self.watch.lost)
        if decision.action is GateAction.SOLVE:
            self._solve(estimate, decision.obstacles)

    def _check_pending(self) -> None:
        estimate = self.gate.expire(time.monotonic_ns())
        if estimate is None:
            return
        self.counts["obstacle_timeouts"] += 1
        self._warn(f"no obstacle message stamped {estimate.stamp_ns} ns within "
                   f"{self.config.obstacle_timeout:g} s; using the latest "
                   f"({self.gate.latest_stamp_ns} ns)")
        if self.watch.wait_timed_out(estimate.stamp_ns):
            self._log_loss(estimate.stamp_ns)
        self._solve(estimate, self.gate.latest)

    def _log_loss(self, stamp_ns: int) -> None:
        self.get_logger().warning(
            f"obstacle messages lost at {stamp_ns} ns (last {self.gate.latest_stamp_ns} ns): "
            "brake_and_hold with the last obstacles")

    # ---- the control step -----------------------------------------------------------------
    def _stop_causes(self, estimate: StateEstimate) -> list[StopCause]:
        causes = []
        if self.watch.lost:
            causes.append(StopCause.OBSTACLES_LOST)
        if self.reference.kind == "stop":
            causes.append(StopCause.CMD_VEL_STALE)
        # a path paused by the loss is not judged meanwhile (it resumes later)
        end = self.safe_stop.paused_end(self.reference.timed_end, estimate.stamp_ns)
        if not self.watch.lost and self.expiry.check(end, estimate.stamp_ns, estimate.x):
            causes.append(StopCause.PATH_EXPIRED)
        return causes

    def _solve(self, estimate: StateEstimate, obstacles) -> None:
        # take pending inputs first: the stop causes read the active reference's kind
        self.reference.current(estimate.stamp_ns, estimate.x[:5])
        if self.watch.lost:
            obstacles = held_obstacles(obstacles, estimate.stamp_ns,
                                       self.safe_stop.config.extrapolation_ns)
        hold = self.safe_stop.update(self._stop_causes(estimate), estimate.stamp_ns,
                                     estimate.x, obstacles)
        if self.safe_stop.pause_ns and hold is None:
            self.reference.postpone(estimate.stamp_ns, self.safe_stop.pause_ns)
        # a held robot does not pace the path (the pause above already shifts it)
        reference = self.reference.pace(estimate.stamp_ns, estimate.x, follow=hold is None)
        if hold is not None:
            reference = hold
        freshness = Freshness(False)
        if self.config.mode == "realtime":
            freshness = self.age.judge(estimate.stamp_ns, self.get_clock().now().nanoseconds,
                                       time.monotonic_ns())
        if freshness.stale:
            self.counts["stale_estimates"] += 1
            result = self.controller.fallback_step(estimate, freshness.reason)
        else:
            result = self.controller.step(estimate, reference, obstacles, delay=freshness.delay)
        # the command first: everything below is bookkeeping the plant need not wait for
        cmd = torque_cmd_cdr(estimate.stamp_ns, result.u)   # bytes: ~30 us less to publish
        self.cmd_pub.publish(cmd)
        self.last = (estimate.stamp_ns, cmd)
        self.counts["commands"] += 1
        if not freshness.stale:
            self.age.record_solve(result.solve_time)
        self.result = result
        self._step_log.append((estimate.stamp_ns, result.solve_time * 1e3,
                               result.prepare_time * 1e3))
        stop = self.safe_stop
        self.report.update(estimate.stamp_ns, result.fallback, result.status,
                           stop.reason() if stop.fault else "", stop.since_ns)
        if math.isfinite(result.slack_max) and result.slack_max > 1e-6:
            self.counts["slack_steps"] += 1
            self._slack_period_max = max(self._slack_period_max, result.slack_max)
        # the next step's QP while the plant runs: its estimate then waits for the QP alone
        self.controller.prepare(estimate.stamp_ns + self.period_ns
                                + int(round(freshness.delay * NS)), reference, obstacles)
        states = result.states
        # built only when someone listens (RViz, a recorder): it costs the controller's core
        if self.path_pub.get_subscription_count() > 0 and np.isfinite(states).all():
            times = [estimate.stamp_ns + int(round(t * NS))
                     for t in self.controller.problem.node_times]
            self.path_pub.publish(path_cdr(times, states[:, 0:2], self.config.frame_id,
                                           estimate.stamp_ns))
        if result.fallback != "none":
            self._warn(f"NMPC fallback '{result.fallback}' at {estimate.stamp_ns} ns: "
                       f"{result.status}")
        self._maybe_diagnostics(estimate.stamp_ns)

    def _maybe_diagnostics(self, stamp_ns: int) -> None:
        period = int(round(self.config.diagnostics_period * NS))
        if self._next_diag_ns is not None and stamp_ns < self._next_diag_ns:
            return
        self._next_diag_ns = (stamp_ns // period + 1) * period
        r = self.result
        values = dict(self.counts)
        values.update({"solve_time": r.solve_time, "status": r.status, "success": r.success,
                       "iterations": r.iterations, "min_h": r.min_h,
                       # the largest slack since the last diagnostics, so none is missed
                       "slack_max": max(self._slack_period_max,
                                        r.slack_max if math.isfinite(r.slack_max) else 0.0),
                       "active_obstacles": r.active_obstacles, "fallback": self.report.kind,
                       "fallback_reason": self.report.reason,
                       "fallback_since_ns": (-1 if self.report.since_ns is None
                                             else self.report.since_ns),
                       # any safe stop, a stale cmd_vel included (not a fault: no fallback)
                       "safe_stop": self.safe_stop.reason(),
                       "fallback_count": r.fallback_count, "solver": self.controller.config.solver,
                       # QPs that hpipm did not solve and piqp answered (stage-wise layout)
                       "qp_backup_solves": getattr(self.controller.solver, "backup_solves", 0),
                       # how hpipm is called: direct (ctypes, AVX2 BLASFEO) or casadi
                       "qp_binding": self._qp_binding(),
                       # steps answered by the QP prepared a period ahead, and why not the rest
                       **{f"prepared_{k}": v
                          for k, v in self.controller.preparation_counts.items()},
                       "prepare_time": r.prepare_time,
                       "stamp_ns": stamp_ns,
                       STEP_LOG_KEY: format_step_log(self._step_log)})
        self._step_log.clear()
        values.update(self.reference.diagnostic_values())
        # publishers refused by DDS on any input (each (topic, policy) also logged once)
        values["incompatible_qos_events"] = qos_watch(self).total
        self._slack_period_max = 0.0
        level = "OK" if r.success and self.report.kind == "none" else "WARN"
        if r.slack_max > 1e-6 and math.isfinite(r.slack_max):
            level = "WARN"
        status = diagnostic_status(f"{self.get_fully_qualified_name()}: cbf-nmpc", values, level=level,
                                   message=r.status, hardware_id="ballbot")
        self.diag_pub.publish(diagnostic_array(stamp_ns, [status]))


def make_node(config: NmpcNodeConfig, ros_args: list[str]) -> NmpcNode:
    return NmpcNode(config)


def main(argv: list[str] | None = None) -> int:
    return run_node(NODE_NAME, __doc__.splitlines()[0], NmpcNodeConfig, make_node, argv,
                    default_files=default_files)


if __name__ == "__main__":
    sys.exit(main())
