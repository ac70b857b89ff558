"""QoS profiles of the ballbot graph, and their rosbag2 (metadata version 9) description.

* :data:`STREAM` -- measurements, estimates, commands, ground truth, obstacles: reliable, volatile,
  keep the last 100. Lockstep never drops a message, and 100 covers a burst of one control
  period of measurements (4 at the default 200 Hz, 10 at 500 Hz) many times over.
* :data:`CLOCK` -- ``/clock``: reliable, volatile, keep the last 100, so a node driven by sim time
  (the obstacle node) sees every tick. rclpy's own time source subscribes best effort, depth 1,
  which is compatible with a reliable publisher.
* :data:`LATCHED` -- the plan: reliable, transient local, depth 1, so a late subscriber gets it.
* :data:`DIAGNOSTICS` -- ``/diagnostics``: reliable, volatile, keep the last 10.

Inputs from other robots' stacks (docs/QOS.md has the whole table):

* :data:`RELIABLE_INPUT` -- plan and goal subscriptions: reliable, volatile, keep the last 10.
  It matches reliable publishers of either durability (Nav2's and rclpy's default, a latched
  plan), not best-effort ones: a one-shot goal or plan must not be lost on the wire.
* :data:`STREAM_INPUT` -- ``cmd_vel``, other robots' odometry, ``/clock``: best effort, volatile,
  keep the last 10. It matches every publisher (reliable, best effort, volatile, transient
  local); the price is that samples from a reliable publisher are not re-sent when lost, which a
  stream refreshed at 10-100 Hz does not need.
* :data:`TF` / :data:`TF_STATIC` -- ``/tf`` (reliable, volatile, keep the last 100) and
  ``/tf_static`` (reliable, transient local, keep all latched), tf2's own profiles.

:func:`subscribe` creates every subscription of the nodes: it logs an incompatible-QoS event
once per topic and policy (rclpy's default handler logs every event, and nothing summarises
them), and counts them for the node's diagnostics.
"""

from __future__ import annotations

from typing import Any

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy, qos_policy_name_from_kind)

STREAM_DEPTH = 100

STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
                    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
                   reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)

RELIABLE_INPUT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
STREAM_INPUT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.VOLATILE)
TF = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
TF_STATIC = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)


# rmw's string names of the policies (rmw/qos_string_conversions.c), as rosbag2 v9 writes them.
_HISTORY = {HistoryPolicy.SYSTEM_DEFAULT: "system_default", HistoryPolicy.KEEP_LAST: "keep_last",
            HistoryPolicy.KEEP_ALL: "keep_all"}
_RELIABILITY = {ReliabilityPolicy.SYSTEM_DEFAULT: "system_default",
                ReliabilityPolicy.RELIABLE: "reliable", ReliabilityPolicy.BEST_EFFORT: "best_effort"}
_DURABILITY = {DurabilityPolicy.SYSTEM_DEFAULT: "system_default",
               DurabilityPolicy.TRANSIENT_LOCAL: "transient_local",
               DurabilityPolicy.VOLATILE: "volatile"}
_LIVELINESS = {LivelinessPolicy.SYSTEM_DEFAULT: "system_default",
               LivelinessPolicy.AUTOMATIC: "automatic",
               LivelinessPolicy.MANUAL_BY_TOPIC: "manual_by_topic"}


def _duration(duration: Any) -> dict[str, int]:
    sec, nsec = divmod(int(duration.nanoseconds), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def offered_qos_dict(profile: QoSProfile) -> dict[str, Any]:
    """One entry of rosbag2's ``offered_qos_profiles`` (metadata version 9: policies as strings).

    Parameters
    ----------
    profile : rclpy.qos.QoSProfile

    Returns
    -------
    dict
        Keys history, depth, reliability, durability, deadline, lifespan, liveliness,
        liveliness_lease_duration ({sec, nsec}; 0/0 = unspecified) and
        avoid_ros_namespace_conventions, ready for ``yaml.safe_dump([...])``.
    """
    return {
        "history": _HISTORY.get(profile.history, "unknown"),
        "depth": int(profile.depth),
        "reliability": _RELIABILITY.get(profile.reliability, "unknown"),
        "durability": _DURABILITY.get(profile.durability, "unknown"),
        "deadline": _duration(profile.deadline),
        "lifespan": _duration(profile.lifespan),
        "liveliness": _LIVELINESS.get(profile.liveliness, "unknown"),
        "liveliness_lease_duration": _duration(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def describe(profile: QoSProfile) -> str:
    """``reliable/volatile/keep_last(10)``: a profile in one short phrase, for log lines."""
    history = _HISTORY.get(profile.history, "unknown")
    if profile.history == HistoryPolicy.KEEP_LAST:
        history += f"({int(profile.depth)})"
    return (f"{_RELIABILITY.get(profile.reliability, 'unknown')}/"
            f"{_DURABILITY.get(profile.durability, 'unknown')}/{history}")


class QosWatch:
    """Incompatible-QoS events of one node's subscriptions: counted, each (topic, policy) logged once.

    Parameters
    ----------
    logger : rclpy logger
        Where the single warning per (topic, policy) goes.
    """

    def __init__(self, logger):
        self._logger = logger
        #: {(topic, policy name): number of events}
        self.events: dict[tuple[str, str], int] = {}

    def on_incompatible(self, topic: str, profile: QoSProfile, policy: str) -> None:
        """Record one event; the first of its (topic, policy) is logged."""
        key = (topic, policy)
        first = key not in self.events
        self.events[key] = self.events.get(key, 0) + 1
        if first:
            self._logger.warning(
                f"incompatible QoS on {topic}: a publisher's {policy} policy cannot serve this "
                f"subscription ({describe(profile)}); no messages from it. See docs/QOS.md for "
                "the publisher profiles each topic accepts")

    @property
    def total(self) -> int:
        """Number of incompatible-QoS events so far, all topics."""
        return sum(self.events.values())

    def callbacks(self, topic: str, profile: QoSProfile) -> SubscriptionEventCallbacks:
        """Event callbacks for a subscription on ``topic`` with ``profile``."""
        def incompatible(event) -> None:
            self.on_incompatible(topic, profile, qos_policy_name_from_kind(event.last_policy_kind))
        return SubscriptionEventCallbacks(incompatible_qos=incompatible)


def qos_watch(node) -> QosWatch:
    """The :class:`QosWatch` of ``node`` (created at its first :func:`subscribe`)."""
    watch = getattr(node, "_ballbot_qos_watch", None)
    if watch is None:
        watch = QosWatch(node.get_logger())
        node._ballbot_qos_watch = watch
    return watch


def subscribe(node, msg_type, topic: str, callback, profile: QoSProfile, **kwargs):
    """``node.create_subscription`` whose incompatible-QoS events go to :func:`qos_watch`.

    ``kwargs`` (callback_group, raw, ...) pass through. The topic in the log line is the
    resolved name, so a remap or a namespace shows as the graph sees it.
    """
    name = node.resolve_topic_name(topic)
    return node.create_subscription(msg_type, topic, callback, profile,
                                    event_callbacks=qos_watch(node).callbacks(name, profile),
                                    **kwargs)
