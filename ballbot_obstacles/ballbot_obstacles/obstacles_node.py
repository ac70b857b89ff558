"""obstacles_node: broadcast the obstacle picture on ``ballbot/obstacles`` on the sim-time grid.

The node reads the obstacles of a scenario file (``scenario_file``), optionally adds seeded
Gaussian position noise and estimates velocities by least squares, tracks other robots from
nav_msgs/Odometry topics, and publishes a visualization_msgs/MarkerArray in the convention of
:mod:`ballbot_msgs_py.obstacle_markers`.

Timing (lockstep item 4 of docs/ARCHITECTURE.md): the node is driven by ``/clock``, not by a
timer. When sim time reaches the next grid instant ``t_k = k * period_ns`` with
``period_ns = round(1e9 / publish_rate)``, it publishes the obstacles at exactly ``t_k``. If the
clock skips several grid instants, only the latest is published. A clock message that repeats
the previous stamp (a lockstep resend) re-sends the last message unchanged. Sim time going
backwards resets the estimators and tracks.

Usage (the installed defaults, obstacles_node.yaml, load by themselves)::

    obstacles_node --ros-args -p scenario_file:=SCENARIO.yaml [--params-file FILE]
        [-p name:=value] [-r __ns:=/robot1]
"""

from __future__ import annotations

import dataclasses
import sys
import time

from ballbot_msgs_py import qos, topics
from ballbot_msgs_py.config import require
from ballbot_msgs_py.errors import ConfigError
from ballbot_msgs_py.node_runtime import run_node
from ballbot_msgs_py.stamps import set_stamp, to_ns
from ballbot_msgs_py.param_specs import ParamDoc, describe
from ballbot_msgs_py.resources import config_file
from ballbot_obstacles.fast_markers import TemplateEncoder
from ballbot_obstacles.prediction import EstimatorConfig
from ballbot_msgs_py.scenario import Scenario, load_scenario
from ballbot_obstacles.world import ObstacleWorld, WorldConfig, rotate_by_quaternion
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from visualization_msgs.msg import MarkerArray

NODE_NAME = "obstacles_node"


@dataclasses.dataclass(frozen=True)
class ObstaclesNodeConfig:
    """Parameters of obstacles_node (config/obstacles_node.yaml). Units: s, m, Hz."""

    scenario_file: str = ""
    publish_rate: float = 50.0
    prediction_horizon: float = 2.0
    prediction_points: int = 11
    marker_height: float = 0.1
    frame_id: str = topics.ODOM_FRAME
    include_scenario_obstacles: bool = True
    position_noise_std: float = 0.0
    noise_seed: int = 0
    use_estimator: bool = False
    estimator_window: float = 1.0
    estimator_max_samples: int = 50
    estimator_sigma: float = 0.0
    tracked_odometry_topics: tuple[str, ...] = ()
    tracked_radii: tuple[float, ...] = ()
    tracked_timeout: float = 1.0
    tracked_id_offset: int = 1000
    tracked_twist_in_child_frame: bool = True
    tracked_velocity_scale: float = 1.0
    diagnostics_period: float = 1.0
    use_sim_time: bool = True

    def __post_init__(self):
        require(bool(self.scenario_file), "scenario_file", "required (a config/scenarios/*.yaml)")
        require(0.0 < self.publish_rate <= 1000.0, "publish_rate",
                f"must be in (0, 1000] Hz, got {self.publish_rate}")
        require(self.prediction_horizon >= 0.0, "prediction_horizon",
                f"must be >= 0 s, got {self.prediction_horizon}")
        require(self.prediction_points >= 2, "prediction_points",
                f"must be >= 2, got {self.prediction_points}")
        require(self.marker_height > 0.0, "marker_height", f"must be > 0, got {self.marker_height}")
        require(bool(self.frame_id), "frame_id", "must not be empty")
        require(len(self.tracked_radii) == len(self.tracked_odometry_topics), "tracked_radii",
                f"needs one radius per tracked_odometry_topics entry "
                f"({len(self.tracked_odometry_topics)}), got {len(self.tracked_radii)}")
        require(all(r > 0.0 for r in self.tracked_radii), "tracked_radii",
                f"every radius must be > 0, got {list(self.tracked_radii)}")
        require(all(bool(t) for t in self.tracked_odometry_topics), "tracked_odometry_topics",
                "topic names must not be empty")
        require(self.diagnostics_period > 0.0, "diagnostics_period",
                f"must be > 0 s, got {self.diagnostics_period}")
        require(self.use_sim_time, "use_sim_time", "obstacles_node runs on sim time only")
        require(self.position_noise_std >= 0.0, "position_noise_std",
                f"must be >= 0 m (0 = the scenario's), got {self.position_noise_std}")
        # the remaining ranges are checked by the configs built from these values
        self.world_config()

    @property
    def period_ns(self) -> int:
        """Broadcast grid spacing [ns]."""
        return int(round(1e9 / self.publish_rate))

    def world_config(self, scenario_noise: float = 0.0) -> WorldConfig:
        """The pure core's config; ``scenario_noise`` applies when position_noise_std is 0."""
        noise = self.position_noise_std if self.position_noise_std > 0.0 else scenario_noise
        return WorldConfig(
            position_noise_std=noise, noise_seed=self.noise_seed,
            use_estimator=self.use_estimator,
            estimator=EstimatorConfig(self.estimator_window, self.estimator_max_samples,
                                      self.estimator_sigma),
            tracked_timeout=self.tracked_timeout, tracked_id_offset=self.tracked_id_offset,
            tracked_velocity_scale=self.tracked_velocity_scale)



describe(ObstaclesNodeConfig, {
    "scenario_file": ParamDoc("scenario YAML whose obstacles are broadcast (required)"),
    "publish_rate": ParamDoc("broadcast grid t_k = k round(1e9 / rate) ns of sim time, driven "
                             "by /clock", "Hz", "(0, 1000]"),
    "prediction_horizon": ParamDoc("time covered by each obstacle_predictions LINE_STRIP", "s",
                                   "[0, inf)"),
    "prediction_points": ParamDoc("points per LINE_STRIP", "", "[2, inf)"),
    "marker_height": ParamDoc("scale.z of the cylinders (display only)", "m", "(0, inf)"),
    "frame_id": ParamDoc("frame of the markers"),
    "include_scenario_obstacles": ParamDoc("false: broadcast only the tracked robots"),
    "position_noise_std": ParamDoc("Gaussian position noise per axis; 0 = the scenario's "
                                   "obstacle_noise_std", "m", "[0, inf)"),
    "noise_seed": ParamDoc("noise at t depends only on (seed, t): reproducible", "",
                         "[0, inf)"),
    "use_estimator": ParamDoc("least-squares positions and velocities instead of the truth"),
    "estimator_window": ParamDoc("samples in the sliding window of the estimator", "s",
                                 "(0, inf)"),
    "estimator_max_samples": ParamDoc("at most this many samples in the window", "", "[2, inf)"),
    "estimator_sigma": ParamDoc("known noise for the standard errors; 0 = from the residuals",
                                "m", "[0, inf)"),
    "tracked_odometry_topics": ParamDoc("nav_msgs/Odometry topics of other robots to broadcast "
                                        "as obstacles"),
    "tracked_radii": ParamDoc("one radius per tracked topic", "m"),
    "tracked_timeout": ParamDoc("a tracked robot without odometry for this long is dropped",
                                "s", "(0, inf)"),
    "tracked_id_offset": ParamDoc("marker id of the first tracked robot", "", "[0, inf)"),
    "tracked_twist_in_child_frame": ParamDoc("true for robots whose twist is in child_frame_id "
                                             "(REP 105)"),
    "tracked_velocity_scale": ParamDoc("factor on the tracked robots' velocity; 0 = static at "
                                       "the latest pose", "", "[0, 1]"),
    "diagnostics_period": ParamDoc("sim time between /diagnostics messages", "s", "(0, inf)"),
    "use_sim_time": ParamDoc("the node runs on sim time only (must be true)"),
})


def default_files() -> list:
    """The installed defaults: obstacles_node.yaml (the node needs no plant model)."""
    return [config_file("obstacles_node.yaml", "ballbot_obstacles")]


class ObstaclesNode(Node):
    """The ROS side: /clock and odometry in, MarkerArray and diagnostics out."""

    def __init__(self, config: ObstaclesNodeConfig, scenario: Scenario):
        super().__init__(NODE_NAME, parameter_overrides=[
            Parameter("use_sim_time", Parameter.Type.BOOL, True)])
        self.config = config
        self.scenario = scenario
        pos, vel, rad = scenario.obstacle_arrays()
        if not config.include_scenario_obstacles:
            pos, vel, rad = pos[:0], vel[:0], rad[:0]
        try:
            self.world = ObstacleWorld(pos, vel, rad, config.tracked_radii,
                                       config.world_config(scenario.obstacle_noise_std))
        except ValueError as exc:
            raise ConfigError(f"tracked_id_offset: {exc}") from None
        self.encoder = TemplateEncoder(config.frame_id, config.prediction_horizon,
                                       config.prediction_points, config.marker_height)
        # build the message template of the scenario obstacles now, not at the first instant
        self.encoder.encode_bytes(range(len(rad)), pos, vel, rad, 0)
        self.period_ns = config.period_ns
        self._diag_every = max(1, int(round(config.diagnostics_period * 1e9 / self.period_ns)))
        self._last_clock_ns: int | None = None
        self._last_k: int | None = None
        self._last_bytes: bytes | None = None
        self._published = 0
        self._resent = 0
        self._dropped_odom = 0
        self._encode_s_max = 0.0
        self._warming = 0
        self._n_obstacles = 0

        # the run's stream depth, so a recorder or a slow controller never loses a snapshot
        self.pub = self.create_publisher(MarkerArray, topics.OBSTACLES, qos.STREAM)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)
        # best effort matches reliable and best-effort /clock and odometry publishers alike
        qos.subscribe(self, Clock, topics.CLOCK, self._on_clock, qos.STREAM_INPUT)
        for index, topic in enumerate(config.tracked_odometry_topics):
            qos.subscribe(self, Odometry, topic, lambda msg, i=index: self._on_odom(i, msg),
                          qos.STREAM_INPUT)
        self.get_logger().info(
            f"{scenario.name}: {len(rad)} obstacles, {len(config.tracked_odometry_topics)} "
            f"tracked robots, {config.publish_rate:g} Hz on the sim-time grid")

    def _on_odom(self, index: int, msg: Odometry) -> None:
        frame = msg.header.frame_id
        p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist.linear
        vel = (tw.x, tw.y, tw.z)
        if self.config.tracked_twist_in_child_frame:
            vel = rotate_by_quaternion((q.x, q.y, q.z, q.w), vel)
        stamp = to_ns(msg.header.stamp)
        topic = self.config.tracked_odometry_topics[index]
        if frame not in ("", self.config.frame_id):
            reason = f"frame {frame!r} is not {self.config.frame_id!r}"
        elif not self.world.add_track_sample(index, stamp, (p.x, p.y), (vel[0], vel[1])):
            reason = "non-finite values or an out-of-order stamp"
        else:
            return
        self._dropped_odom += 1
        self.get_logger().warning(f"dropped odometry on {topic}: {reason}",
                                  throttle_duration_sec=1.0)

    def _on_clock(self, msg: Clock) -> None:
        t_ns = to_ns(msg.clock)
        previous = self._last_clock_ns
        self._last_clock_ns = t_ns
        if previous is not None and t_ns < previous:
            self.get_logger().warning(f"sim time went back from {previous} to {t_ns} ns; "
                                      "resetting estimators and tracks")
            self.world.reset()
            self._last_k = None
            self._last_bytes = None
        k = t_ns // self.period_ns
        if self._last_k is not None and k <= self._last_k:
            if t_ns == previous and k == self._last_k and self._last_bytes is not None \
                    and t_ns == k * self.period_ns:
                self.pub.publish(self._last_bytes)     # lockstep resend of the same instant
                self._resent += 1
            return
        self._broadcast(k)

    # -- output --------------------------------------------------------------------------
    def _broadcast(self, k: int) -> None:
        stamp = k * self.period_ns
        start = time.perf_counter()
        snap = self.world.snapshot(stamp)
        if not self.world.snapshot_is_finite(snap):
            self.get_logger().warning("non-finite obstacle estimate; not published",
                                      throttle_duration_sec=1.0)
            return
        data = self.encoder.encode_bytes(snap.ids, snap.positions, snap.velocities, snap.radii,
                                         stamp, snap.deleted_ids)
        self.pub.publish(data)
        self._encode_s_max = max(self._encode_s_max, time.perf_counter() - start)
        self._last_k, self._last_bytes = k, data
        self._published += 1
        self._warming = snap.warming_up
        self._n_obstacles = len(snap.ids)
        if k % self._diag_every == 0:
            self._publish_diagnostics(stamp)

    def _publish_diagnostics(self, stamp_ns: int) -> None:
        status = DiagnosticStatus(name=f"{self.get_name()}: obstacles", hardware_id="ballbot")
        status.level = DiagnosticStatus.OK
        status.message = "ok"
        if self._warming:
            status.level, status.message = DiagnosticStatus.WARN, "velocity estimator warming up"
        if self._dropped_odom:
            status.level = DiagnosticStatus.WARN
            status.message = f"{self._dropped_odom} malformed odometry messages dropped"
        values = {"obstacles": self._n_obstacles, "published": self._published,
                  "resent": self._resent, "dropped_odometry": self._dropped_odom,
                  "last_stamp_ns": stamp_ns, "max_broadcast_ms": f"{1e3 * self._encode_s_max:.3f}",
                  "templates_built": self.encoder.templates_built,
                  "incompatible_qos_events": qos.qos_watch(self).total}
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        diag = DiagnosticArray()
        set_stamp(diag.header.stamp, stamp_ns)
        diag.status = [status]
        self.diag_pub.publish(diag)


def make_node(config: ObstaclesNodeConfig, ros_args: list[str]):
    """Load the scenario (one-line error if invalid), then build the ROS node."""
    scenario = load_scenario(config.scenario_file)
    return ObstaclesNode(config, scenario)


def main(argv: list[str] | None = None) -> int:
    return run_node(NODE_NAME, __doc__.splitlines()[0], ObstaclesNodeConfig, make_node, argv,
                    default_files=default_files)


if __name__ == "__main__":
    sys.exit(main())
