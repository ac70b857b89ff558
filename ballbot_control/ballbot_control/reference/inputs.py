"""The ROS side of the reference sources: planner, goal and velocity-command subscriptions.

Used by ``nmpc_node``. :class:`ReferenceInputs` subscribes to

* ``plan_topic`` (default ``ballbot/plan``): nav_msgs/Path;
* ``goal_topic`` (default ``/goal_pose``, graph-global as RViz and Nav2 publish it; a namespaced
  robot takes its own, e.g. ``goal_pose`` -> ``/robot1/goal_pose``): geometry_msgs/PoseStamped;
* ``cmd_vel_topic`` (default ``ballbot/cmd_vel``): geometry_msgs/Twist, in ``base_link``;
* ``cmd_vel_stamped_topic`` (default ``ballbot/cmd_vel_stamped``): geometry_msgs/TwistStamped,
  in its header's frame (``""``/``base_link``, ``odom`` or ``map``).

QoS (docs/QOS.md): the plan and the goal are reliable + volatile
(:data:`~ballbot_msgs_py.qos.RELIABLE_INPUT`), which matches reliable publishers whether
volatile (rclpy's and Nav2's default) or transient local (the orchestrator's latched plan, re-sent
once the controller subscribes); the velocity commands are best effort
(:data:`~ballbot_msgs_py.qos.STREAM_INPUT`), which also matches sensor-data publishers.

An empty topic name disables that input. Each message is converted, validated by
:class:`~ballbot_control.reference.sources.ReferenceManager` and stamped with its arrival time
(the node's clock: sim time). A refused message is dropped with a rate-limited warning and the
last valid reference stays active. At each control instant the node calls :meth:`current`, which
logs every switch of reference at info level.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable

import numpy as np
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Path

from ballbot_control.reference.pacing import PacingConfig
from ballbot_control.reference.sources import ReferenceManager, ReferenceSourcesConfig
from ballbot_msgs_py import topics
from ballbot_msgs_py.config import require
from ballbot_msgs_py.errors import MessageError
from ballbot_msgs_py.qos import RELIABLE_INPUT, STREAM_INPUT, subscribe
from ballbot_msgs_py.stamps import stamp_to_ns
from ballbot_msgs_py.param_specs import ParamDoc, describe
TWIST_STAMPED = "ballbot/cmd_vel_stamped"


@dataclasses.dataclass(frozen=True)
class ReferenceInputsConfig:
    """Reference-input parameters (``reference.*`` of nmpc_node). Units: m/s, s, m/s^2, rad/s.

    The first five are those of :class:`~ballbot_control.reference.sources.ReferenceSourcesConfig`,
    the ``pacing_*`` three those of its :class:`~ballbot_control.reference.pacing.PacingConfig`;
    the topics may be relative (to the node's namespace) or absolute, and ``""`` disables one.
    ``warning_period`` is the minimum wall time between two warnings about one input kind [s].
    """

    nominal_speed: float = 0.3
    cmd_vel_timeout: float = 0.5
    stop_deceleration: float = 0.5
    max_cmd_speed: float = 0.6
    max_cmd_yaw_rate: float = 1.0
    pacing_free_lag: float = PacingConfig.free_lag
    pacing_stop_lag: float = PacingConfig.stop_lag
    pacing_min_rate: float = PacingConfig.min_rate
    plan_topic: str = topics.PLAN
    goal_topic: str = topics.GOAL_POSE
    cmd_vel_topic: str = topics.CMD_VEL
    cmd_vel_stamped_topic: str = TWIST_STAMPED
    warning_period: float = 1.0

    def __post_init__(self):
        require(self.warning_period > 0.0, "warning_period",
                f"must be > 0 s, got {self.warning_period}")
        self.sources_config()

    def sources_config(self) -> ReferenceSourcesConfig:
        """The pure core's config."""
        return ReferenceSourcesConfig(self.nominal_speed, self.cmd_vel_timeout,
                                      self.stop_deceleration, self.max_cmd_speed,
                                      self.max_cmd_yaw_rate,
                                      PacingConfig(self.pacing_free_lag, self.pacing_stop_lag,
                                                   self.pacing_min_rate))


describe(ReferenceInputsConfig, {
    "nominal_speed": ParamDoc("speed towards a goal and along a plan without pose stamps",
                              "m/s", "(0, inf)"),
    "cmd_vel_timeout": ParamDoc("a velocity command older than this stops the robot", "s",
                                "(0, inf)"),
    "stop_deceleration": ParamDoc("deceleration of a stop", "m/s^2", "(0, inf)"),
    "max_cmd_speed": ParamDoc("velocity commands are clipped to this speed", "m/s",
                              "(0, inf)"),
    "max_cmd_yaw_rate": ParamDoc("velocity commands are clipped to this yaw rate", "rad/s",
                                 "[0, inf)"),
    "pacing_free_lag": ParamDoc("a path or goal keeps its timing while the robot lags it by "
                                "up to this, along its direction", "m", "[0, inf)"),
    "pacing_stop_lag": ParamDoc("at this lag its clock runs at pacing_min_rate; 0 turns "
                                "pacing off", "m", "[0, inf)"),
    "pacing_min_rate": ParamDoc("slowest clock rate of a paced path", "", "(0, 1]"),
    "plan_topic": ParamDoc("nav_msgs/Path to follow (pose stamps = when to be there); "
                           "\"\" disables it"),
    "goal_topic": ParamDoc("geometry_msgs/PoseStamped goal; \"\" disables it"),
    "cmd_vel_topic": ParamDoc("geometry_msgs/Twist velocity command in base_link; \"\" "
                              "disables it"),
    "cmd_vel_stamped_topic": ParamDoc("geometry_msgs/TwistStamped velocity command; \"\" "
                                      "disables it"),
    "warning_period": ParamDoc("least time between two warnings about one input kind",
                               "wall s", "(0, inf)"),
})


class MalformedReference(ValueError):
    """A reference message that cannot even be converted (bad stamp, non-finite pose field)."""


def _ns(stamp) -> int:
    try:
        return stamp_to_ns(stamp)
    except MessageError as exc:
        raise MalformedReference(f"invalid stamp: {exc}") from None


def _pose_values(pose) -> tuple[float, ...]:
    p, o = pose.position, pose.orientation
    return (p.x, p.y, p.z, o.x, o.y, o.z, o.w)


def path_from_msg(msg: Path) -> tuple[str, np.ndarray, np.ndarray, tuple[str, ...]]:
    """nav_msgs/Path -> (frame, pose stamps (K,) [ns], xy (K, 2) [m], pose frames).

    Raises MalformedReference on an invalid stamp or a non-finite pose field.
    """
    stamps = np.zeros(len(msg.poses), dtype=np.int64)
    xy = np.zeros((len(msg.poses), 2))
    for i, pose in enumerate(msg.poses):
        stamps[i] = _ns(pose.header.stamp)
        if not all(math.isfinite(v) for v in _pose_values(pose.pose)):
            raise MalformedReference(f"path pose {i} has a non-finite value")
        xy[i] = pose.pose.position.x, pose.pose.position.y
    return msg.header.frame_id, stamps, xy, tuple(p.header.frame_id for p in msg.poses)


def goal_from_msg(msg: PoseStamped) -> tuple[str, np.ndarray]:
    """geometry_msgs/PoseStamped -> (frame, xy (2,) [m]); non-finite fields are refused."""
    if not all(math.isfinite(v) for v in _pose_values(msg.pose)):
        raise MalformedReference("goal pose has a non-finite value")
    return msg.header.frame_id, np.array([msg.pose.position.x, msg.pose.position.y])


def twist_values(msg: Twist) -> tuple[np.ndarray, float]:
    """geometry_msgs/Twist -> (planar velocity (2,) [m/s], yaw rate [rad/s]).

    The unused components (linear.z, angular.x/y) must be finite too, else MalformedReference.
    """
    values = (msg.linear.x, msg.linear.y, msg.linear.z, msg.angular.x, msg.angular.y,
              msg.angular.z)
    if not all(math.isfinite(v) for v in values):
        raise MalformedReference("cmd_vel has a non-finite component")
    return np.array([msg.linear.x, msg.linear.y]), float(msg.angular.z)


class ReferenceInputs:
    """Subscriptions feeding a :class:`ReferenceManager`; see the module docstring.

    Parameters
    ----------
    node : rclpy.node.Node
        The controller node (its logger, clock and subscriptions).
    config : ReferenceInputsConfig
    clock_ns : callable, optional
        Arrival time of a message [ns]; default the node's clock (sim time under use_sim_time).
    callback_group : rclpy callback group, optional
    """

    def __init__(self, node, config: ReferenceInputsConfig,
                 clock_ns: Callable[[], int] | None = None, callback_group=None):
        self.node = node
        self.config = config
        self.manager = ReferenceManager(config.sources_config())
        self._clock_ns = clock_ns or (lambda: node.get_clock().now().nanoseconds)
        self._lock = threading.Lock()
        self.accepted = {"path": 0, "goal": 0, "cmd_vel": 0}
        self.rejected = {"path": 0, "goal": 0, "cmd_vel": 0}
        self.last_reject = ""
        self._last_warning: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self.subscriptions = []
        specs = [(Path, config.plan_topic, self._on_path, RELIABLE_INPUT),
                 (PoseStamped, config.goal_topic, self._on_goal, RELIABLE_INPUT),
                 (Twist, config.cmd_vel_topic, self._on_twist, STREAM_INPUT),
                 (TwistStamped, config.cmd_vel_stamped_topic, self._on_twist_stamped,
                  STREAM_INPUT)]
        for msg_type, topic, callback, qos in specs:
            if topic:
                self.subscriptions.append(subscribe(
                    node, msg_type, topic, callback, qos, callback_group=callback_group))

    # ---- callbacks ----------------------------------------------------------------------------
    def _submit(self, what: str, submit: Callable[[], str | None]) -> None:
        try:
            with self._lock:
                reason = submit()
        except MalformedReference as exc:
            reason = str(exc)
        if reason is None:
            self.accepted[what] += 1
            return
        self.rejected[what] += 1
        self.last_reject = reason
        # rate-limited per input kind (rclpy's throttle is per call site, shared by all kinds)
        now = time.monotonic()
        last = self._last_warning.get(what)
        if last is not None and now - last < self.config.warning_period:
            self._suppressed[what] = self._suppressed.get(what, 0) + 1
            return
        self._last_warning[what] = now
        more = self._suppressed.pop(what, 0)
        extra = f" ({more} more refused since the last warning)" if more else ""
        self.node.get_logger().warning(
            f"refused {what}: {reason}; keeping the last valid reference{extra}")

    def _on_path(self, msg: Path) -> None:
        def submit():
            frame, stamps, xy, frames = path_from_msg(msg)
            return self.manager.submit_path(frame, stamps, xy, self._clock_ns(), frames)
        self._submit("path", submit)

    def _on_goal(self, msg: PoseStamped) -> None:
        def submit():
            frame, xy = goal_from_msg(msg)
            return self.manager.submit_goal(frame, xy, self._clock_ns())
        self._submit("goal", submit)

    def _on_twist(self, msg: Twist) -> None:
        def submit():
            v, w = twist_values(msg)
            return self.manager.submit_velocity(v, w, self._clock_ns(), frame="")
        self._submit("cmd_vel", submit)

    def _on_twist_stamped(self, msg: TwistStamped) -> None:
        def submit():
            v, w = twist_values(msg.twist)
            return self.manager.submit_velocity(v, w, self._clock_ns(), frame=msg.header.frame_id)
        self._submit("cmd_vel", submit)

    # ---- the control instant --------------------------------------------------------------------
    def current(self, t_ns: int, q_hat):
        """Active reference at control instant ``t_ns`` for estimate ``q_hat``; logs switches.

        Returns an object with ``sample(times) -> (K, 10)`` (times in s), as NmpcController.step
        takes it.
        """
        with self._lock:
            source, events = self.manager.current(int(t_ns), q_hat)
        for event in events:
            self.node.get_logger().info(str(event))
        return source

    def pace(self, t_ns: int, q_hat, follow: bool = True):
        """The active reference, paced (see :meth:`ReferenceManager.pace`)."""
        with self._lock:
            return self.manager.pace(int(t_ns), q_hat, follow)

    def postpone(self, t_ns: int, delay_ns: int) -> None:
        """Resume the active path or goal ``delay_ns`` later than planned (see
        :meth:`ReferenceManager.postpone`); logs it."""
        with self._lock:
            event = self.manager.postpone(int(t_ns), int(delay_ns))
        if event is not None:
            self.node.get_logger().info(str(event))

    @property
    def kind(self) -> str:
        """Kind of the active reference: none, hold, path, goal, cmd_vel or stop."""
        return self.manager.kind

    @property
    def timed_end(self) -> tuple[int, np.ndarray] | None:
        """(last stamp [ns], last pose (2,) [m]) of the active timed path, else None."""
        return self.manager.timed_end

    def diagnostic_values(self) -> dict[str, str]:
        """Key/values for the controller's /diagnostics status."""
        out = {"reference_source": self.manager.kind}
        for what in self.accepted:
            out[f"reference_{what}_accepted"] = str(self.accepted[what])
            out[f"reference_{what}_rejected"] = str(self.rejected[what])
        out["reference_last_reject"] = self.last_reject
        return out
