"""``sim_node``: the true ballbot plant(s) on the ROS graph, in lockstep or in real time.

Run (the installed defaults, model.yaml and sim_node.yaml, load by themselves)::

    sim_node [--ros-args [-p scenario_file:=SCENARIO.yaml] [--params-file FILE] [-p name:=value]
             [-r __ns:=/robot1]]

``scenario_file`` sets the initial state(s), the robot namespaces and the disturbance from a
scenario (:mod:`ballbot_msgs_py.scenario`); parameters given explicitly still win.

Publishes ``ballbot/measurement`` at every measurement instant, ``/clock`` at ``clock_rate``
(every control instant is a tick), ``ballbot/ground_truth/{odom,state}`` at the ground-truth rate
and ``/diagnostics``; subscribes
``ballbot/wheel_torque_cmd``. Topic names are relative to each entry of ``robot_namespaces``.

Lockstep (default; ARCHITECTURE.md): at each control instant t_k the sim publishes the measurement
at t_k and waits -- spinning its executor, no wall timer in the loop -- until every plant has a
valid command stamped exactly t_k; it then integrates the whole control period in one call per
plant and publishes the measurements (and ground truth) on the way to t_{k+1}. Nothing came within
``resend_timeout`` wall seconds: the measurement and clock of t_k are sent again. Commands with
an older stamp (duplicate answers to a re-sent measurement) are ignored and counted; malformed
ones, future stamps and stamps more than 1 s stale are dropped with a rate-limited warning.

Real time: a wall timer paces the plant; each valid command is held (zero-order) from the next
measurement instant until a newer one arrives; a control period without a command stamped at or
after its start is a deadline miss. A stale command is held, never replaced by zero torque: keeping
balance is the controller's job. With ``first_command_timeout`` > 0 (the orchestrator's runs) t = 0
is held like a lockstep instant until every plant's controller has answered it; the wall clock
starts and t = 0's ground truth goes out then. No answer within that many wall seconds fails
the run.

``ground_truth/odom``: nav_msgs/Odometry of the true state, twist in ``base_link`` (the
message's definition), covariances all zero: the ground truth is the plant's own state, exact
to float64 (docs/TF.md; a consumer reading zeros as "unknown", as sensor_msgs/Imu's convention
does, loses nothing: this topic is for comparison, not for fusion).

``ground_truth/state``: position q, velocity q_dot (5 names, 5 values each, no effort: JointState
wants one value per name). ``joint_states`` (the robot's wheel joints, as the URDF of
:mod:`ballbot_sim.robot_model` names them, wheel_1..3): angle [rad] (the true wheel speeds
integrated by the trapezoid rule at the ground-truth rate, from 0 at t = 0), speed psi_dot [rad/s]
and effort = the saturated wheel torques applied over the interval ending at the stamp (zero at
t = 0), the pairing convention of the ESO. The wheels' transforms (wheel_i_mount -> wheel_i_link
at that angle) go on ``tf`` with them, as robot_state_publisher would send them.

With ``duration`` > 0 the run ends at that sim time: the sim publishes the final measurement,
ground truth and a diagnostics status "finished", and exits 0.
"""

from __future__ import annotations

import re
import sys
import time

import numpy as np
import rclpy
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState
from diagnostic_msgs.msg import DiagnosticArray
from tf2_msgs.msg import TFMessage

from ballbot_msgs_py import conversions as cv
from ballbot_msgs_py import topics
from ballbot_msgs_py.codegen_cache import BufferedCall
from ballbot_msgs_py.node_runtime import run_node
from ballbot_msgs_py.qos import CLOCK, DIAGNOSTICS, STREAM, TF, subscribe
from ballbot_msgs_py.resources import config_file
from ballbot_msgs_py.scenario import load_scenario
# the messages as CDR bytes: rclpy's objects cost ~30 us more a message (message_cdr)
from ballbot_msgs_py.message_cdr import (Transform, measurement_cdr, odometry_cdr,
                                         pose_transform, state_msg_cdr, tf_cdr,
                                         wheel_joint_state_cdr)
from ballbot_sim.errors import EXIT_SIM_ERROR, SimError
from ballbot_sim.dynamics import BallbotModel
from ballbot_sim.lockstep import LockstepGate, Verdict
from ballbot_sim.robot_model import wheel_quaternion
from ballbot_sim.sim_core import SimConfig, SimCore

NODE_NAME = "sim_node"
WARN_INTERVAL_S = 1.0
#: Wall seconds the last messages get to be acknowledged before the sim exits (see _stop).
FINAL_ACK_WAIT_S = 0.2
_REASON_KEY = re.compile(r"\[.*\]|[-+]?\d[\d.e+-]*")  # a reason without its numbers and name lists


def _topic(namespace: str, name: str) -> str:
    return f"{namespace}/{name}" if namespace else name


class SimNode(Node):
    """ROS side of the simulator: parameters in, messages out; stepping lives in SimCore."""

    def __init__(self, config: SimConfig, core: SimCore | None = None):
        super().__init__(NODE_NAME)
        self.config = config
        self.core = core or SimCore(config)
        self.core.warm(config.mode == "lockstep")
        self.exit_code = 0
        n = self.core.n_robots
        self._clock_pub = self.create_publisher(Clock, topics.CLOCK, CLOCK)
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS)
        self._meas_pubs, self._gt_state_pubs, self._gt_odom_pubs = [], [], []
        self._gt_tf_pubs, self._joint_pubs = [], []
        # the wheel speeds of the true state (the dynamics' wheel Jacobian), integrated to angles
        # every plant's wheel speeds in one buffered evaluation: a plain CasADi call per state
        # was 55 us, four times a control period, in the lockstep window where the ESO, the
        # obstacle node and the controller want the two cores
        self._wheel_speeds = BufferedCall(
            BallbotModel(config.model).wheel_speed_function(self.core.n_robots))
        self._wheel_angle = np.zeros((self.core.n_robots, 3))
        self._wheel_speed: np.ndarray | None = None
        self._wheel_t_ns = 0
        self._cmd_topics = []
        for i, ns in enumerate(config.robot_namespaces):
            self._meas_pubs.append(self.create_publisher(
                JointState, _topic(ns, topics.MEASUREMENT), STREAM))
            self._gt_state_pubs.append(self.create_publisher(
                JointState, _topic(ns, topics.GROUND_TRUTH_STATE), STREAM))
            self._gt_odom_pubs.append(self.create_publisher(
                Odometry, _topic(ns, topics.GROUND_TRUTH_ODOM), STREAM))
            # odom -> base_link_ground_truth, beside the estimate's base_link in a viewer
            self._gt_tf_pubs.append(self.create_publisher(TFMessage, _topic(ns, topics.TF), TF))
            self._joint_pubs.append(self.create_publisher(
                JointState, _topic(ns, topics.JOINT_STATES), STREAM))
            cmd_topic = _topic(ns, topics.WHEEL_TORQUE_CMD)
            subscribe(self, JointState, cmd_topic,
                      lambda msg, i=i: self._on_command(i, msg), STREAM)
            self._cmd_topics.append(self.resolve_topic_name(cmd_topic))
        self._lockstep = config.mode == "lockstep"
        self._gate = LockstepGate(n, int(round(config.resend_timeout * 1e9)))
        self._last_stamp = np.full(n, -1, dtype=np.int64)   # realtime: latest accepted stamp
        self._latest_u: list[np.ndarray | None] = [None] * n
        self._dropped = np.zeros(n, dtype=np.int64)
        self._ignored = np.zeros(n, dtype=np.int64)
        self._misses = np.zeros(n, dtype=np.int64)
        self._resends = 0
        self._warned: dict[str, float] = {}
        self._running = False
        self._holding = False            # real time: t = 0 held until every command came
        self._done = False
        self._wall_start = 0.0
        self._wall_created = time.monotonic()
        self._rt_timer = None
        self._resend_timer = None
        self._start_timer = self.create_timer(0.05, self._try_start)
        self.get_logger().info(
            f"{config.mode} sim of {n} plant(s) {list(config.robot_namespaces)}: "
            f"RK4 {config.integration_rate:g} Hz, measurement {config.measurement_rate:g} Hz, "
            f"control {config.control_rate:g} Hz, torque limit {config.torque_limit:g} N m, "
            f"disturbance {config.disturbance}; waiting for subscribers and command publishers")

    # ---- start --------------------------------------------------------------------------------
    def _peers_ready(self) -> bool:
        need = self.config.min_ground_truth_subscribers  # e.g. the recorder and the monitor
        meas = self.config.min_measurement_subscribers   # the ESO (and a recorder)
        return all(p.get_subscription_count() >= meas for p in self._meas_pubs) and all(
            self.count_publishers(t) > 0 for t in self._cmd_topics) and all(
            p.get_subscription_count() >= need for p in self._gt_state_pubs) and (
            self._clock_pub.get_subscription_count() >= self.config.min_clock_subscribers)

    def _try_start(self) -> None:
        if self._running or self._done:
            return
        if not self._peers_ready():
            waited = time.monotonic() - self._wall_created
            if self.config.start_timeout > 0 and waited > self.config.start_timeout:
                self._fail(f"no measurement subscriber and command publisher for every plant "
                           f"after start_timeout = {self.config.start_timeout:g} s")
            return
        self._start_timer.cancel()
        self._running = True
        self._wall_start = time.monotonic()
        self.get_logger().info("peers found; starting at t = 0")
        # real time holds t = 0 like a lockstep instant until every controller has answered it:
        # a chain that is not there yet (a late match, a stalled first step) would otherwise
        # leave the plant unactuated under the disturbance (0.7 s of it once: the robot fell).
        # Its ground truth goes out at the release, so the run's wall time starts there.
        self._holding = not self._lockstep and self.config.first_command_timeout > 0
        if self._holding:
            self._publish_measurements(0, self.core.x)
            self._gate.sent(time.monotonic_ns())
        else:
            self._publish_instant(0, self.core.x)
        if self._lockstep or self._holding:
            period = min(self.config.resend_timeout / 2, 0.1)
            self._resend_timer = self.create_timer(period, self._check_resend)
        else:
            self._start_clock()

    def _start_clock(self) -> None:
        """Real time: t = 0 is now on the wall clock; pace from here."""
        self._wall_start = time.monotonic()
        self._rt_timer = self.create_timer(self.core.meas_ns / 1e9, self._realtime_tick)

    # ---- publishing ---------------------------------------------------------------------------
    def _publish_instant(self, t_ns: int, states: np.ndarray) -> None:
        """Measurements at t_ns; /clock, ground truth and diagnostics when due."""
        self._publish_measurements(t_ns, states)
        self._publish_truth(t_ns, states)

    def _publish_measurements(self, t_ns: int, states: np.ndarray) -> None:
        """/clock (when due) and the measurements at t_ns: what the control chain waits for."""
        if self.core.is_clock_instant(t_ns):
            self._clock_pub.publish(Clock(clock=cv.ns_to_stamp(t_ns)))
        for i, pub in enumerate(self._meas_pubs):
            pub.publish(measurement_cdr(t_ns, states[i, :5]))

    def _publish_truth(self, t_ns: int, states: np.ndarray) -> None:
        """Ground truth, wheel joint states and diagnostics at t_ns, when due."""
        if self.core.is_ground_truth_instant(t_ns):
            self._advance_wheels(t_ns, states)
            for i in range(self.core.n_robots):
                x = states[i]
                self._gt_state_pubs[i].publish(state_msg_cdr(t_ns, x[:5], x[5:]))
                # like odometry: built only for a listener (robot_state_publisher, a recorder)
                if self._joint_pubs[i].get_subscription_count() > 0:
                    self._joint_pubs[i].publish(wheel_joint_state_cdr(
                        t_ns, self._wheel_angle[i], self._wheel_speed[i], self.core.u[i]))
                # only when someone listens (a recorder, RViz): it is on the lockstep path
                # as CDR bytes (ballbot_msgs_py.message_cdr): with a recorder they go out at every
                # ground-truth instant, and rclpy's objects cost 100 us for the two
                want_odom = self._gt_odom_pubs[i].get_subscription_count() > 0
                want_tf = self._gt_tf_pubs[i].get_subscription_count() > 0
                if want_odom or want_tf:
                    pose = cv.odometry_values(x)     # once for both
                    if want_odom:
                        self._gt_odom_pubs[i].publish(odometry_cdr(t_ns, pose))
                    if want_tf:
                        self._gt_tf_pubs[i].publish(tf_cdr(t_ns, [
                            pose_transform(pose, topics.ODOM_FRAME, topics.GROUND_TRUTH_FRAME),
                            *self._wheel_transforms(i)]))
        if t_ns > 0 and self.core.is_diagnostics_instant(t_ns):
            self._publish_diagnostics("running")
        self._gate.sent(time.monotonic_ns())

    def _advance_wheels(self, t_ns: int, states: np.ndarray) -> None:
        """Wheel speeds of ``states`` at ``t_ns``; angles integrated from the previous instant."""
        speed = self._wheel_speeds(states.ravel()).reshape(len(states), 3)
        if self._wheel_speed is not None and t_ns > self._wheel_t_ns:
            dt = (t_ns - self._wheel_t_ns) / 1e9
            self._wheel_angle += 0.5 * dt * (speed + self._wheel_speed)
        if self._wheel_speed is None or t_ns > self._wheel_t_ns:
            self._wheel_speed, self._wheel_t_ns = speed, t_ns

    def _wheel_transforms(self, robot: int) -> list[Transform]:
        return [(f"wheel_{k}_mount", f"wheel_{k}_link", (0.0, 0.0, 0.0),
                 wheel_quaternion(float(angle)))
                for k, angle in enumerate(self._wheel_angle[robot], start=1)]

    def _publish_diagnostics(self, state: str, level: str = "OK") -> None:
        core = self.core
        wall = max(time.monotonic() - self._wall_start, 1e-9) if self._running else 0.0
        values = {
            "state": state, "mode": self.config.mode, "sim_time": core.t_ns / 1e9,
            "steps": core.steps, "rtf": (core.t_ns / 1e9 / wall) if wall else 0.0,
            "robots": core.n_robots, "dropped_commands": int(self._dropped.sum()),
            "ignored_commands": int(self._ignored.sum()), "resends": self._resends,
            "deadline_misses": int(self._misses.sum()),
            "saturations": int(core.saturations.sum()),
            "max_tilt_deg": float(np.max(core.tilt_deg())),
        }
        if level == "OK" and (self._misses.sum() or self._dropped.sum()):
            level = "WARN"
        status = cv.diagnostic_status(self.get_fully_qualified_name(), values, level, state)
        self._diag_pub.publish(cv.diagnostic_array(core.t_ns, [status]))

    # ---- commands -----------------------------------------------------------------------------
    def _warn(self, key: str, text: str) -> None:
        """Log ``text`` at most once per WARN_INTERVAL_S for each kind of problem ``key``."""
        now = time.monotonic()
        if key not in self._warned and len(self._warned) >= 64:
            key = "other"
        if now - self._warned.get(key, -1e9) >= WARN_INTERVAL_S:
            self._warned[key] = now
            self.get_logger().warning(text)

    def _on_command(self, i: int, msg: JointState) -> None:
        if self._done:
            return
        try:
            stamp, u = cv.parse_torque_cmd(msg)
        except ValueError as exc:
            self._dropped[i] += 1
            reason = str(exc)
            self._warn(f"{i}:{_REASON_KEY.sub('', reason)[:60]}",
                       f"dropped wheel_torque_cmd on {self._cmd_topics[i]}: {reason} "
                       f"({int(self._dropped[i])} dropped so far)")
            return
        if self._lockstep or self._holding:
            self._on_lockstep_command(i, stamp, u)
        else:
            self._on_realtime_command(i, stamp, u)

    def _on_lockstep_command(self, i: int, stamp: int, u: np.ndarray) -> None:
        t_ns = self.core.t_ns
        verdict = self._gate.offer(i, stamp, u, t_ns, self._running)
        if verdict in (Verdict.FUTURE, Verdict.STALE):
            self._dropped[i] += 1  # nobody can answer a measurement not yet sent
            self._warn(f"{i}:stamp", f"dropped wheel_torque_cmd on {self._cmd_topics[i]}: stamp "
                       f"{stamp} ns is {'in the future' if verdict is Verdict.FUTURE else 'stale'}"
                       f" (awaiting {t_ns} ns)")
            return
        if verdict is Verdict.IGNORED:
            self._ignored[i] += 1  # a duplicate answer to a re-sent measurement
            return
        if verdict is not Verdict.COMPLETE:
            return
        for j, p in enumerate(self._gate.take()):
            self.core.apply(j, p)
        if self._holding:
            self._release_hold()
            return
        times, states = self.core.advance_control_period()
        if not self.core.finite():
            self._fail(f"plant state became non-finite before t = {times[-1] / 1e9:g} s")
            return
        # the period's measurements first, then its ground truth: the ESO (and through it the
        # controller, whose command the next period waits for) gets its last measurement
        # without waiting behind the truth messages, which only observers read
        for t_ns, st in zip(times.tolist(), states):
            self._publish_measurements(t_ns, st)
        for t_ns, st in zip(times.tolist(), states):
            self._publish_truth(t_ns, st)
        if self.core.finished():
            self._finish()

    def _on_realtime_command(self, i: int, stamp: int, u: np.ndarray) -> None:
        horizon = self.core.t_ns + self.core.ctrl_ns
        if stamp > horizon:
            self._dropped[i] += 1
            self._warn(f"{i}:future", f"dropped wheel_torque_cmd on {self._cmd_topics[i]}: "
                       f"stamp {stamp} ns is in the future (sim time {self.core.t_ns} ns)")
            return
        if stamp < self._last_stamp[i]:
            self._ignored[i] += 1
            return
        self._last_stamp[i] = stamp
        self._latest_u[i] = u

    def _release_hold(self) -> None:
        self._holding = False
        self._resend_timer.cancel()
        self._last_stamp[:] = 0          # t = 0 answered: no deadline miss for it
        held = time.monotonic() - self._wall_start
        self.get_logger().info(f"every controller answered t = 0 within {held * 1e3:.1f} ms; "
                               "running in real time")
        self._start_clock()
        self._publish_truth(0, self.core.x)

    # ---- loops --------------------------------------------------------------------------------
    def _check_resend(self) -> None:
        if not self._running or self._done:
            return
        if self._holding and time.monotonic() - self._wall_start > self.config.first_command_timeout:
            silent = [self._cmd_topics[i] for i in self._gate.waiting()]
            self._fail(f"no command for t = 0 on {silent} within first_command_timeout = "
                       f"{self.config.first_command_timeout:g} s")
            return
        waiting = self._gate.resend_due(time.monotonic_ns())
        if waiting is None:
            return
        t_ns = self.core.t_ns
        self._resends += 1
        self._clock_pub.publish(Clock(clock=cv.ns_to_stamp(t_ns)))
        for i in waiting:
            self._meas_pubs[i].publish(measurement_cdr(t_ns, self.core.x[i, :5]))
        self._gate.sent(time.monotonic_ns())
        self._warn("resend", f"no command for t = {t_ns / 1e9:.3f} s within "
                   f"{self.config.resend_timeout:g} s; measurement re-sent ({self._resends} so far)")

    def _realtime_tick(self) -> None:
        if self._done:
            return
        core = self.core
        due_ns = int((time.monotonic() - self._wall_start) * 1e9)
        while core.t_ns + core.meas_ns <= due_ns and not self._done:
            for i, u in enumerate(self._latest_u):
                if u is not None:
                    core.apply(i, u)
                    self._latest_u[i] = None
            t_ns = core.advance()
            if not core.finite():
                self._fail(f"plant state became non-finite at t = {t_ns / 1e9:g} s")
                return
            if core.is_control_instant(t_ns):
                self._misses += self._last_stamp < t_ns - core.ctrl_ns
            self._publish_instant(t_ns, core.x)
            if core.finished():
                self._finish()

    # ---- end ----------------------------------------------------------------------------------
    def _stop(self) -> None:
        self._done = True
        for timer in (self._rt_timer, self._resend_timer, self._start_timer):
            if timer is not None:
                timer.cancel()
        # Give reliable subscribers a moment to acknowledge the last messages, bounded by
        # FINAL_ACK_WAIT_S in all. The messages went out at publication (the monitor holds the
        # last ground truth within milliseconds); their acknowledgement waits for each writer's
        # next periodic heartbeat, as the Fast DDS of this rclpy sends none from
        # wait_for_all_acked (period 3 s). The former 1 s budget timed out in every run
        # (measured: ground truth, measurement and diagnostics unacknowledged after 1 s) and
        # cost each run that second.
        deadline = time.monotonic() + FINAL_ACK_WAIT_S
        for pub in [*self._gt_state_pubs, *self._joint_pubs, *self._gt_odom_pubs,
                    *self._meas_pubs, self._clock_pub, self._diag_pub]:
            left = max(deadline - time.monotonic(), 0.0)
            pub.wait_for_all_acked(rclpy.duration.Duration(nanoseconds=int(left * 1e9)))
        rclpy.try_shutdown()

    def _finish(self) -> None:
        self._publish_diagnostics("finished")
        self.get_logger().info(
            f"finished at t = {self.core.t_ns / 1e9:g} s: {self.core.steps} steps, "
            f"{int(self._dropped.sum())} dropped, {int(self._misses.sum())} deadline misses, "
            f"{int(self.core.saturations.sum())} saturated commands")
        self._stop()

    def _fail(self, text: str) -> None:
        self.get_logger().error(text)
        self._publish_diagnostics(f"failed: {text}", level="ERROR")
        self.exit_code = EXIT_SIM_ERROR
        self._stop()


def scenario_parameters(path: str) -> dict:
    """The simulator's parameters a scenario implies: plants, initial states, disturbance."""
    scenario = load_scenario(path)
    specs = scenario.robot_specs
    out: dict = {"disturbance": scenario.disturbance}
    if len(specs) == 1 and not specs[0].namespace:
        out["initial_state"] = [float(v) for v in specs[0].initial_state]
    else:
        out["robot_namespaces"] = [s.namespace.strip("/") for s in specs]
        out["initial_states"] = [float(v) for s in specs for v in s.initial_state]
    return out


def default_files() -> list:
    """The installed defaults: the shared model and rates, then sim_node.yaml."""
    return [config_file("model.yaml", "ballbot_sim"), config_file("sim_node.yaml", "ballbot_sim")]


def main(argv=None) -> int:
    """Entry point; returns the exit code (0 done or stopped, 1 sim failure, 2 bad config)."""
    holder: list[SimNode] = []

    def make(config: SimConfig, _ros_args):
        holder.append(SimNode(config))
        return holder[0]

    code = run_node(NODE_NAME, "Ballbot plant simulator (lockstep or real time).",
                    SimConfig, make, argv, default_files=default_files,
                    scenario_values=scenario_parameters)
    if code == 0 and holder and holder[0].exit_code:
        print(f"{NODE_NAME}: error: simulation failed (see log)", file=sys.stderr)
        return holder[0].exit_code
    return code


if __name__ == "__main__":
    sys.exit(main())

__all__ = ["SimNode", "SimError", "main"]
