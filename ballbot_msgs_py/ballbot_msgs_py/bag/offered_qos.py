"""QoS profiles as rosbag2 stores them: parse every version, write the Jazzy (version 9) form.

A profile is kept as a plain dict in the version-9 shape (string enums)::

    {"history": "keep_last", "depth": 10, "reliability": "reliable",
     "durability": "volatile", "deadline": {"sec": 0, "nsec": 0}, "lifespan": {...},
     "liveliness": "automatic", "liveliness_lease_duration": {...},
     "avoid_ros_namespace_conventions": False}

rosbag2 Jazzy writes, per topic, the list of the publishers' offered profiles: in metadata.yaml
(version 9) as a YAML sequence, and in the MCAP channel metadata ``offered_qos_profiles`` as that
sequence dumped to a YAML string. Versions <= 8 used the integer values of the rmw enums, inside a
YAML string in both places. :func:`parse_profiles` reads all of them; the old "infinite"
durations of Foxy-era RMWs are mapped to the infinite duration. Pure: no rclpy.
"""

from __future__ import annotations

from typing import Any

import yaml

from ballbot_msgs_py.errors import BagError

#: rmw enum values (rmw/types.h) by policy, index = integer value used by metadata <= v8.
HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
LIVELINESS = ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
              "best_available")
_ENUMS = {"history": HISTORY, "reliability": RELIABILITY, "durability": DURABILITY,
          "liveliness": LIVELINESS}
_TIMES = ("deadline", "lifespan", "liveliness_lease_duration")

#: RMW_DURATION_INFINITE as rosbag2 writes it (int64 max nanoseconds).
INFINITE = {"sec": 9223372036, "nsec": 854775807}
_FOXY_INFINITES = ({"sec": 0x7FFFFFFF, "nsec": 0xFFFFFFFF},   # Fast DDS
                   {"sec": 0x7FFFFFFF, "nsec": 0x7FFFFFFF},   # Connext
                   {"sec": 9223372036, "nsec": 854775807})    # Cyclone / current
UNSPECIFIED = {"sec": 0, "nsec": 0}


def default_profile() -> dict[str, Any]:
    """rclcpp's default QoS (keep_last 10, reliable, volatile) in version-9 form."""
    return {"history": "keep_last", "depth": 10, "reliability": "reliable",
            "durability": "volatile", "deadline": dict(UNSPECIFIED),
            "lifespan": dict(UNSPECIFIED), "liveliness": "system_default",
            "liveliness_lease_duration": dict(UNSPECIFIED),
            "avoid_ros_namespace_conventions": False}


def _enum(policy: str, value: Any) -> str:
    names = _ENUMS[policy]
    if isinstance(value, bool):
        raise BagError(f"QoS {policy}: invalid value {value!r}")
    if isinstance(value, int):
        if 0 <= value < len(names):
            return names[value]
        return "unknown"
    if isinstance(value, str):
        v = value.strip().lower()
        if v.isdigit():
            return _enum(policy, int(v))
        return v if v in names else "unknown"
    raise BagError(f"QoS {policy}: invalid value {value!r}")


def _time(value: Any, policy: str) -> dict[str, int]:
    if not isinstance(value, dict) or "sec" not in value or "nsec" not in value:
        raise BagError(f"QoS {policy}: expected {{sec, nsec}}, got {value!r}")
    try:
        t = {"sec": int(value["sec"]), "nsec": int(value["nsec"])}
    except (TypeError, ValueError):
        raise BagError(f"QoS {policy}: expected integers, got {value!r}") from None
    if t in _FOXY_INFINITES:
        return dict(INFINITE)
    return t


def normalize_profile(raw: Any) -> dict[str, Any]:
    """One profile of any version -> version-9 dict. BagError if it is not a profile."""
    if not isinstance(raw, dict):
        raise BagError(f"QoS profile: expected a mapping, got {type(raw).__name__}")
    out = default_profile()
    for key in ("history", "reliability", "durability", "liveliness"):
        if key in raw:
            out[key] = _enum(key, raw[key])
    if "depth" in raw:
        try:
            out["depth"] = int(raw["depth"])
        except (TypeError, ValueError):
            raise BagError(f"QoS depth: invalid value {raw['depth']!r}") from None
    for key in _TIMES:
        if key in raw:
            out[key] = _time(raw[key], key)
    if "avoid_ros_namespace_conventions" in raw:
        out["avoid_ros_namespace_conventions"] = bool(raw["avoid_ros_namespace_conventions"])
    return out


def parse_profiles(value: Any) -> list[dict[str, Any]]:
    """The ``offered_qos_profiles`` of any metadata version (YAML string or sequence)."""
    if value is None or value == "":
        return []
    if isinstance(value, str):
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise BagError(f"offered_qos_profiles is not valid YAML: {first}") from None
        if value is None:
            return []
    if isinstance(value, dict):
        value = [value]
    if not isinstance(value, list):
        raise BagError(f"offered_qos_profiles: expected a list, got {type(value).__name__}")
    return [normalize_profile(v) for v in value]


def dump_profiles(profiles: list[dict[str, Any]]) -> str:
    """The channel-metadata string, formatted as yaml-cpp's ``YAML::Dump`` does in rosbag2."""
    lines: list[str] = []
    for p in profiles:
        p = normalize_profile(p)
        lines.append(f"- history: {p['history']}")
        lines.append(f"  depth: {p['depth']}")
        lines.append(f"  reliability: {p['reliability']}")
        lines.append(f"  durability: {p['durability']}")
        for key in ("deadline", "lifespan"):
            lines += [f"  {key}:", f"    sec: {p[key]['sec']}", f"    nsec: {p[key]['nsec']}"]
        lines.append(f"  liveliness: {p['liveliness']}")
        t = p["liveliness_lease_duration"]
        lines += ["  liveliness_lease_duration:", f"    sec: {t['sec']}", f"    nsec: {t['nsec']}"]
        flag = "true" if p["avoid_ros_namespace_conventions"] else "false"
        lines.append(f"  avoid_ros_namespace_conventions: {flag}")
    return "\n".join(lines) if lines else "[]"


def time_ns(t: dict[str, int]) -> int:
    """``{sec, nsec}`` -> nanoseconds, with the infinite duration kept as int64 max."""
    if t == INFINITE:
        return 2**63 - 1
    return t["sec"] * 1_000_000_000 + t["nsec"]


def combine_offers(profiles: list[dict[str, Any]]) -> dict[str, Any]:
    """One profile compatible with every offer (as rosbag2's adapt_request_to_offers).

    Reliable only if every offer is reliable, transient-local only if every offer is; history is
    keep_last with the largest offered depth (0 when the offers do not say, as DDS discovery
    reports it). Deadline, lifespan and liveliness are left unspecified (always compatible).
    """
    out = default_profile()
    out["liveliness"] = "system_default"
    if not profiles:
        return out
    offers = [normalize_profile(p) for p in profiles]
    out["reliability"] = ("reliable" if all(p["reliability"] == "reliable" for p in offers)
                          else "best_effort")
    out["durability"] = ("transient_local"
                         if all(p["durability"] == "transient_local" for p in offers)
                         else "volatile")
    out["depth"] = max(p["depth"] for p in offers)
    return out
