"""The orchestrator's own rclpy node: publishes each robot's plan, listens to the run.

It publishes

* ``ballbot/plan`` (nav_msgs/Path, transient local) per robot: the scenario's reference sampled
  with :meth:`ballbot_msgs_py.scenario.WaypointReference.positions`; pose stamps = the sim times
  at which to be there. This is exactly what an external planner sends. The controller
  subscribes volatile (it accepts volatile planners too, docs/QOS.md), so it gets no latched
  history: the plan is published again whenever a new subscription matches, whatever the start
  order (a restarted controller included); the controller ignores a repeat of its active plan.
* ``ballbot/scenario`` (std_msgs/String, transient local): the scenario file's text, so that a
  bag of the run is self-contained for ``orchestrate.py report``.

and records, for ``summary.json``, each robot's ground truth and estimate and every
``/diagnostics`` status. Callbacks only append to lists under a lock.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from rosgraph_msgs.msg import Clock
from visualization_msgs.msg import MarkerArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ballbot_msgs_py import topics
from ballbot_msgs_py.qos import subscribe
from ballbot_msgs_py.stamps import seconds_to_ns, set_stamp, to_ns

SCENARIO_TOPIC = "/ballbot/scenario"
#: Node-name prefix of ballbot_msgs_py.bag.recorder's node.
RECORDER_PREFIX = "ballbot_bag_recorder"
LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
ANNOUNCE = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
#: Deep reliable queue: a busy orchestrator must not lose ground-truth samples.
STREAM = QoSProfile(depth=5000, history=HistoryPolicy.KEEP_LAST,
                    reliability=ReliabilityPolicy.RELIABLE)


def robot_topic(namespace: str, name: str) -> str:
    """Absolute topic of ``name`` (relative, e.g. ``ballbot/plan``) for a robot namespace."""
    ns = namespace.strip("/")
    return f"/{ns}/{name}" if ns else f"/{name}"


def plan_samples(reference, step: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Times (K,) [s] and positions (K, 2) [m] of a waypoint reference for its Path.

    The times are the waypoint arrival times plus a grid of ``step`` s, so the Path is exact under
    linear interpolation in time whatever the consumer does between poses.
    """
    w = np.asarray(reference.waypoints, dtype=float)
    arrivals = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(w, axis=0), axis=1))))
    arrivals = arrivals / reference.speed
    times = np.union1d(np.round(arrivals, 9), np.round(np.arange(0.0, arrivals[-1], step), 9))
    return times, reference.positions(times)


def make_path(times: np.ndarray, positions: np.ndarray, frame_id: str = topics.ODOM_FRAME) -> Path:
    """nav_msgs/Path with pose stamps = ``times`` [s] and identity orientations."""
    path = Path()
    path.header.frame_id = frame_id
    for t, (x, y) in zip(times, positions):
        pose = PoseStamped()
        set_stamp(pose.header.stamp, seconds_to_ns(t))
        pose.header.frame_id = frame_id
        pose.pose.position.x = float(x)
        pose.pose.position.y = float(y)
        pose.pose.orientation.w = 1.0
        path.poses.append(pose)
    return path


class _Track:
    """Stamped JointState samples of one topic: stamps [ns], position, velocity, effort."""

    def __init__(self):
        self.stamps: list[int] = []
        self.position: list[tuple] = []
        self.velocity: list[tuple] = []
        self.effort: list[tuple] = []
        #: time.monotonic_ns() at which each sample arrived (same length as ``stamps``)
        self.arrivals: list[int] = []

    def add(self, msg: JointState) -> None:
        if len(msg.position) != 5:
            return
        self.arrivals.append(time.monotonic_ns())
        self.stamps.append(to_ns(msg.header.stamp))
        self.position.append(tuple(msg.position))
        self.velocity.append(tuple(msg.velocity) if len(msg.velocity) == 5 else (np.nan,) * 5)
        self.effort.append(tuple(msg.effort))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unique stamps (resends dropped) (N,), q (N, 5), q_dot (N, 5)."""
        if not self.stamps:
            return np.zeros(0, np.int64), np.zeros((0, 5)), np.zeros((0, 5))
        s = np.asarray(self.stamps, dtype=np.int64)
        _, first = np.unique(s, return_index=True)
        return s[first], np.asarray(self.position)[first], np.asarray(self.velocity)[first]


class RunMonitor(Node):
    """Plan publisher and run listener; see the module docstring.

    Parameters
    ----------
    scenario : ballbot_msgs_py.scenario.Scenario
    scenario_text : str
        The scenario file's content, re-published on ``ballbot/scenario``.
    """

    def __init__(self, scenario, scenario_text: str):
        super().__init__("orchestrator")
        self.scenario = scenario
        self._lock = threading.Lock()
        self.truth: dict[str, _Track] = {}
        self.estimate: dict[str, _Track] = {}
        self.diagnostics: list[tuple[int, str, dict[str, str]]] = []
        #: time.monotonic() when the first ground truth arrived (the run's wall-clock start).
        self.first_truth_wall: float | None = None
        self._latched = []
        pub = self.create_publisher(String, SCENARIO_TOPIC, LATCHED)
        pub.publish(String(data=scenario_text))
        self._latched.append(pub)
        self.plan_topics: dict[str, str] = {}
        self._plans: list[tuple] = []
        for spec in scenario.robot_specs:
            ns = spec.namespace
            self.truth[ns] = _Track()
            self.estimate[ns] = _Track()
            if spec.reference is not None:
                topic = robot_topic(ns, topics.PLAN)
                plan = make_path(*plan_samples(spec.reference))
                pub = self.create_publisher(Path, topic, LATCHED)
                pub.publish(plan)
                self._plans.append((pub, plan))
                self.plan_topics[ns] = topic
            subscribe(self, JointState, robot_topic(ns, topics.GROUND_TRUTH_STATE),
                      self._adder(self.truth[ns], truth=True), STREAM)
            subscribe(self, JointState, robot_topic(ns, topics.ESTIMATE),
                      self._adder(self.estimate[ns]), STREAM)
        subscribe(self, DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, STREAM)
        # A subscriber with the default (volatile) QoS gets no history from this transient-local
        # publisher: each plan goes out again whenever a new subscriber has matched, in any order.
        self._plan_matches = [0] * len(self._plans)
        self.create_timer(0.1, self._republish_on_match)

    def _republish_on_match(self) -> None:
        for i, (pub, plan) in enumerate(self._plans):
            matched = pub.get_subscription_count()
            if matched > self._plan_matches[i]:
                pub.publish(plan)
            self._plan_matches[i] = matched

    def _adder(self, track: _Track, truth: bool = False):
        def callback(msg: JointState) -> None:
            with self._lock:
                if truth and self.first_truth_wall is None:
                    self.first_truth_wall = time.monotonic()
                track.add(msg)
        return callback

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        stamp = to_ns(msg.header.stamp)
        with self._lock:
            for status in msg.status:
                self.diagnostics.append(
                    (stamp, status.name, {kv.key: kv.value for kv in status.values}))

    def truth_timing(self) -> tuple[float, float, float | None]:
        """(sim span [s], wall span [s], RTF) between the first and the last ground truth heard
        (:func:`ballbot_msgs_py.analysis.run_metrics.real_time_factor`), over every robot."""
        from ballbot_msgs_py.analysis.run_metrics import real_time_factor
        with self._lock:
            stamps = [s for t in self.truth.values() for s in t.stamps]
            arrivals = [a for t in self.truth.values() for a in t.arrivals]
        return real_time_factor(stamps, arrivals)

    def sim_time(self) -> float:
        """Latest ground-truth stamp heard [s] (0 before the first)."""
        with self._lock:
            latest = [t.stamps[-1] for t in self.truth.values() if t.stamps]
        return max(latest) * 1e-9 if latest else 0.0

    def plan_subscribers(self, namespace: str, node_name: str) -> bool:
        """True when a node called ``node_name`` subscribes to this robot's plan."""
        topic = self.plan_topics.get(namespace)
        if topic is None:
            return True
        return any(info.node_name == node_name
                   for info in self.get_subscriptions_info_by_topic(topic))

    def estimate_published(self, namespace: str) -> bool:
        """True when this robot's ESO publishes its estimate (as this node's graph sees it)."""
        topic = self.resolve_topic_name(robot_topic(namespace, topics.ESTIMATE))
        return self.count_publishers(topic) > 0

    def scenario_recorded(self) -> bool:
        """True when some other node (the recorder) subscribes to the scenario topic."""
        return any(info.node_name != self.get_name()
                   for info in self.get_subscriptions_info_by_topic(SCENARIO_TOPIC))

    def recorded(self, topic: str) -> bool:
        """True when the bag recorder subscribes to ``topic``."""
        return any(info.node_name.startswith(RECORDER_PREFIX)
                   for info in self.get_subscriptions_info_by_topic(topic))

    def announce_topics(self) -> list[str]:
        """Create silent publishers on every topic of the run, so a recorder subscribes early.

        The recorder subscribes to a topic once it has a publisher (to learn its QoS). These
        placeholders (reliable, volatile: the nodes' profile) let it subscribe before the nodes
        exist, so it misses none of their first messages. They never publish; drop them with
        :meth:`drop_announcements` before the nodes start. Returns the topic names.
        """
        kinds = [(topics.CLOCK, Clock), (topics.DIAGNOSTICS, DiagnosticArray)]
        for spec in self.scenario.robot_specs:
            kinds += [(robot_topic(spec.namespace, name), cls) for name, cls in (
                (topics.MEASUREMENT, JointState), (topics.GROUND_TRUTH_STATE, JointState),
                (topics.GROUND_TRUTH_ODOM, Odometry), (topics.WHEEL_TORQUE_CMD, JointState),
                (topics.ESTIMATE, JointState), (topics.ODOM, Odometry),
                (topics.OBSTACLES, MarkerArray), (topics.PREDICTED_PATH, Path))]
        from tf2_msgs.msg import TFMessage
        for spec in self.scenario.robot_specs:
            kinds += [(robot_topic(spec.namespace, topics.TF), TFMessage),
                      (robot_topic(spec.namespace, topics.JOINT_STATES), JointState)]
        self._announced = [self.create_publisher(cls, name, ANNOUNCE) for name, cls in kinds]
        return [name for name, _ in kinds]

    def drop_announcements(self) -> None:
        for pub in getattr(self, "_announced", []):
            self.destroy_publisher(pub)
        self._announced = []

    def republish_plans(self) -> None:
        """Publish every plan again, for subscribers that are not transient local."""
        for pub, plan in self._plans:
            pub.publish(plan)

    def snapshot(self):
        """(truth, estimate, diagnostics) copies: {ns: (stamps, q, qd)}, {ns: ...}, list."""
        with self._lock:
            truth = {ns: t.arrays() for ns, t in self.truth.items()}
            est = {ns: t.arrays() for ns, t in self.estimate.items()}
            diags = list(self.diagnostics)
        return truth, est, diags
