"""nmpc_node: the CBF-NMPC (ballbot_control/nmpc.py) on the ROS graph.

Subscribes ``ballbot/estimate`` (JointState: position q_hat_1, velocity q_hat_2, effort q_hat_3),
``ballbot/obstacles`` (MarkerArray, :mod:`ballbot_msgs_py.obstacle_markers`) and the reference
inputs of :mod:`ballbot_control.reference_inputs` (``ballbot/plan`` nav_msgs/Path, transient
local, whose pose stamps are the times to be there; goal and cmd_vel). Publishes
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

Usage::

    python -m ballbot_control.nmpc_node --params-file config/model.yaml \\
        --params-file config/nmpc_node.yaml [-p nmpc.use_cbf:=false] [--ros-args -r __ns:=/r1]
"""

from __future__ import annotations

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

from ballbot_control.nmpc import Nmpc, NmpcConfig, StateEstimate
from ballbot_control.reference_inputs import ReferenceInputs, ReferenceInputsConfig
from ballbot_msgs_py import obstacle_markers, topics
from ballbot_msgs_py.config import require
from ballbot_msgs_py.conversions import (MessageError, diagnostic_array, diagnostic_status,
                                         parse_state, path_msg, torque_cmd_msg)
from ballbot_msgs_py.node_runtime import run_node
from ballbot_msgs_py.qos import DIAGNOSTICS, STREAM
from ballbot_sim.dynamics import BallbotModel, ModelParams

NODE_NAME = "nmpc_node"
NS = 1_000_000_000
MODES = ("lockstep", "realtime")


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
        require(self.diagnostics_period > 0.0, "diagnostics_period",
                f"must be > 0 s, got {self.diagnostics_period}")

    @property
    def period_ns(self) -> int:
        return int(round(NS / self.control_rate))

    def controller_config(self) -> NmpcConfig:
        """The core's config with this node's control period and mode-dependent budget."""
        budget = self.time_budget if self.mode == "realtime" else None
        return self.nmpc.replace(control_period=self.period_ns / NS, time_budget=budget)


class NmpcNode(Node):
    """ROS wrapper of :class:`~ballbot_control.nmpc.Nmpc`."""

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
        self.create_subscription(JointState, topics.ESTIMATE, self._on_estimate, STREAM)
        self.create_subscription(MarkerArray, topics.OBSTACLES, self._on_obstacles, STREAM)
        self.obstacles: dict[int, list] = {}        # stamp_ns -> obstacles (recent few)
        self.latest_obstacles: tuple[int, list] = (-1, [])
        self.pending: tuple[StateEstimate, float] | None = None
        self.last: tuple[int, JointState] | None = None
        self.result = None
        self.counts = {"commands": 0, "resent": 0, "dropped_estimates": 0, "off_grid": 0,
                       "dropped_obstacles": 0, "obstacle_timeouts": 0, "rejected_obstacles": 0}
        self._next_diag_ns: int | None = None
        # wall clock: the lockstep obstacle wait times out even while sim time stands still,
        # and no timer callback rides on every /clock message
        self._timer = self.create_timer(0.02, self._check_pending,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._age_min = math.inf        # realtime: smallest (wall - stamp) seen [s]
        self._solve_ema = 0.004         # realtime: running solve time [s]
        self.counts["stale_estimates"] = 0
        self.controller.warm_up()
        cfg = self.controller.config
        self.get_logger().info(
            f"NMPC {cfg.solver}/{cfg.qp_solver}, horizon {cfg.horizon:g} s in {cfg.stages} x "
            f"{cfg.step:g} s, control {config.control_rate:g} Hz, cbf {cfg.use_cbf}, "
            f"disturbance compensation {cfg.use_disturbance_compensation}, {config.mode}")

    def _warn(self, text: str) -> None:
        self.get_logger().warning(text, throttle_duration_sec=1.0)

    # ---- inputs ---------------------------------------------------------------------------
    def _on_obstacles(self, msg: MarkerArray) -> None:
        try:
            decoded = obstacle_markers.decode(msg)
        except (AttributeError, IndexError, TypeError, ValueError) as exc:
            self.counts["dropped_obstacles"] += 1
            self._warn(f"dropped obstacle message: {exc}")
            return
        if decoded.rejected:
            self.counts["rejected_obstacles"] += len(decoded.rejected)
            self._warn(f"rejected {len(decoded.rejected)} obstacles: {decoded.rejected[0].reason}")
        stamps = {ob.stamp_ns for ob in decoded.obstacles}
        stamp = stamps.pop() if len(stamps) == 1 else None
        if stamp is None:   # empty (or mixed) set: the markers' header stamp, if any
            stamp = (msg.markers[0].header.stamp.sec * NS + msg.markers[0].header.stamp.nanosec
                     if msg.markers else self.latest_obstacles[0])
        if stamp >= self.latest_obstacles[0]:
            self.latest_obstacles = (stamp, decoded.obstacles)
        self.obstacles[stamp] = decoded.obstacles
        while len(self.obstacles) > 8:
            del self.obstacles[min(self.obstacles)]
        if self.pending is not None and self.pending[0].stamp_ns in self.obstacles:
            self._solve(self.pending[0], self.obstacles[self.pending[0].stamp_ns])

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
        if self.pending is not None and stamp == self.pending[0].stamp_ns:
            return                                      # still waiting for its obstacles
        if self.last is not None and stamp < self.last[0]:
            self.counts["dropped_estimates"] += 1
            self._warn(f"dropped out-of-order estimate at {stamp} ns (last {self.last[0]} ns)")
            return
        x = np.concatenate([q, qd])
        d_hat = q3 - self.model.known_acceleration(x)
        estimate = StateEstimate(stamp, x, d_hat)
        if self.config.mode == "lockstep" and stamp not in self.obstacles \
                and self.count_publishers(topics.OBSTACLES) > 0:
            self.pending = (estimate, time.monotonic() + self.config.obstacle_timeout)
            return
        self._solve(estimate, self.obstacles.get(stamp, self.latest_obstacles[1]))

    def _check_pending(self) -> None:
        if self.pending is not None and time.monotonic() >= self.pending[1]:
            estimate = self.pending[0]
            self.counts["obstacle_timeouts"] += 1
            self._warn(f"no obstacle message stamped {estimate.stamp_ns} ns within "
                       f"{self.config.obstacle_timeout:g} s; using the latest "
                       f"({self.latest_obstacles[0]} ns)")
            self._solve(estimate, self.latest_obstacles[1])

    # ---- the control step -----------------------------------------------------------------
    def _realtime_delay(self, stamp_ns: int) -> float | None:
        """Real time: the expected delay [s] from ``stamp_ns`` until the torque acts, or None
        when the estimate is stale (it waited behind a slow solve; a newer one is queued).

        ``age = wall - stamp`` holds a clock offset plus the transport latency; its running
        floor is the best-case latency, ``age - floor`` the extra lag of this estimate. The
        floor creeps up by 2 ms per control step, so a sim that runs persistently behind the
        wall clock (a loaded machine) is absorbed within a few steps; only a sudden backlog
        counts as stale.
        """
        age = time.monotonic() - stamp_ns / NS
        self._age_min = min(self._age_min + 0.002, age)
        lag = age - self._age_min
        if lag > self.config.stale_after:
            return None
        if not self.config.latency_compensation:
            return 0.0
        return min(self.config.command_delay + lag + self._solve_ema, self.period_ns / NS)

    def _solve(self, estimate: StateEstimate, obstacles) -> None:
        self.pending = None
        reference = self.reference.current(estimate.stamp_ns, estimate.x[:5])
        delay = 0.0
        if self.config.mode == "realtime":
            delay = self._realtime_delay(estimate.stamp_ns)
        if delay is None:
            self.counts["stale_estimates"] += 1
            result = self.controller.fallback_step(estimate, "stale estimate (real time)")
        else:
            result = self.controller.step(estimate, reference, obstacles, delay=delay)
            self._solve_ema += 0.1 * (result.solve_time - self._solve_ema)
        self.result = result
        cmd = torque_cmd_msg(estimate.stamp_ns, result.u)
        self.cmd_pub.publish(cmd)
        self.last = (estimate.stamp_ns, cmd)
        self.counts["commands"] += 1
        states = result.states
        if np.all(np.isfinite(states)):
            dt_ns = int(round(self.controller.problem.dt * NS))
            times = [estimate.stamp_ns + k * dt_ns for k in range(states.shape[0])]
            self.path_pub.publish(path_msg(times, states[:, 0:2], self.config.frame_id,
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
                       "iterations": r.iterations, "slack_max": r.slack_max, "min_h": r.min_h,
                       "active_obstacles": r.active_obstacles, "fallback": r.fallback,
                       "fallback_count": r.fallback_count, "solver": self.controller.config.solver,
                       "stamp_ns": stamp_ns})
        values.update(self.reference.diagnostic_values())
        level = "OK" if r.success else "WARN"
        if r.slack_max > 1e-6 and math.isfinite(r.slack_max):
            level = "WARN"
        status = diagnostic_status(f"{self.get_name()}: cbf-nmpc", values, level=level,
                                   message=r.status, hardware_id="ballbot")
        self.diag_pub.publish(diagnostic_array(stamp_ns, [status]))


def make_node(config: NmpcNodeConfig, ros_args: list[str]) -> NmpcNode:
    return NmpcNode(config)


def main(argv: list[str] | None = None) -> int:
    return run_node(NODE_NAME, __doc__.splitlines()[0], NmpcNodeConfig, make_node, argv)


if __name__ == "__main__":
    sys.exit(main())
