"""QoS profiles of the ballbot graph, and their rosbag2 (metadata version 9) description.

* :data:`STREAM` -- measurements, estimates, commands, ground truth, obstacles: reliable, volatile,
  keep the last 100. Lockstep never drops a message, and 100 covers a burst of one control
  period of measurements (4 at the default 200 Hz, 10 at 500 Hz) many times over.
* :data:`CLOCK` -- ``/clock``: reliable, volatile, keep the last 100, so a node driven by sim time
  (the obstacle node) sees every tick. rclpy's own time source subscribes best effort, depth 1,
  which is compatible with a reliable publisher.
* :data:`LATCHED` -- the plan: reliable, transient local, depth 1, so a late subscriber gets it.
* :data:`DIAGNOSTICS` -- ``/diagnostics``: reliable, volatile, keep the last 10.
"""

from __future__ import annotations

from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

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
