"""rclpy-side helpers of the bag tools: message classes by type name, QoS <-> bag_qos dicts."""

from __future__ import annotations

import importlib
from functools import lru_cache
from typing import Any

from ballbot_msgs_py.bag import offered_qos as bag_qos
from ballbot_msgs_py.bag.msg_definitions import split_type_name


@lru_cache(maxsize=None)
def import_message_class(type_name: str) -> type | None:
    """The Python class of ``pkg/msg/Type`` (or ``pkg/Type``), or None if it is not installed."""
    try:
        pkg, ns, name = split_type_name(type_name)
        module = importlib.import_module(f"{pkg}.{ns}")
        cls = getattr(module, name)
    except (ValueError, ImportError, AttributeError):
        return None
    # A usable message class has type support: generated classes load it through their metaclass.
    meta = type(cls)
    try:
        if getattr(meta, "_TYPE_SUPPORT", None) is None:
            meta.__import_type_support__()
    except Exception:  # noqa: BLE001 - not a message class, or its type support library is broken
        return None
    return cls if getattr(meta, "_TYPE_SUPPORT", None) is not None else None


def _split_ns(ns: int) -> dict[str, int]:
    ns = int(ns)
    if ns >= 2**63 - 1:
        return dict(bag_qos.INFINITE)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _name(table: tuple[str, ...], value: Any) -> str:
    v = int(value)
    return table[v] if 0 <= v < len(table) else "unknown"


def profile_from_qos(qos) -> dict[str, Any]:
    """An rclpy QoSProfile (e.g. a publisher's offered QoS) -> version-9 profile dict."""
    return {
        "history": _name(bag_qos.HISTORY, qos.history),
        "depth": int(qos.depth),
        "reliability": _name(bag_qos.RELIABILITY, qos.reliability),
        "durability": _name(bag_qos.DURABILITY, qos.durability),
        "deadline": _split_ns(qos.deadline.nanoseconds),
        "lifespan": _split_ns(qos.lifespan.nanoseconds),
        "liveliness": _name(bag_qos.LIVELINESS, qos.liveliness),
        "liveliness_lease_duration": _split_ns(qos.liveliness_lease_duration.nanoseconds),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def qos_from_offers(profiles: list[dict[str, Any]], min_depth: int):
    """A QoSProfile compatible with every recorded offer, keep_last of at least ``min_depth``."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    combined = bag_qos.combine_offers(profiles)
    reliability = (ReliabilityPolicy.RELIABLE if combined["reliability"] == "reliable"
                   else ReliabilityPolicy.BEST_EFFORT)
    durability = (DurabilityPolicy.TRANSIENT_LOCAL if combined["durability"] == "transient_local"
                  else DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST,
                      depth=max(int(min_depth), int(combined["depth"]), 1),
                      reliability=reliability, durability=durability)


def describe_qos(qos) -> str:
    """``reliable/volatile depth 1000`` for log lines."""
    return (f"{_name(bag_qos.RELIABILITY, qos.reliability)}/"
            f"{_name(bag_qos.DURABILITY, qos.durability)} depth {qos.depth}")
