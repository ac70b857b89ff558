"""What the Foxglove bridge serves and how it subscribes: pure decisions, no rclpy, no server.

* :func:`plan_channels`: which graph topics to advertise or withdraw, from one poll of
  ``get_topic_names_and_types`` and the publisher counts. A topic is advertised once it has a
  publisher and one type whose definition is known; it stays while it is on the graph (a
  publisher that restarts, or the orchestrator's placeholders giving way to the nodes, keeps
  the channel and a viewer's subscription) and is withdrawn when it leaves the graph or
  changes type.
* :class:`SubscriberCounts`: client subscriptions per channel. The bridge holds a ROS
  subscription only while the count is above zero, so with no client it costs nothing.
* :func:`bridge_qos`: the QoS of the bridge's own subscription. Volatile topics are read best
  effort: a slow viewer can then only lose its own samples, never hold back a reliable
  publisher in the control loop. Topics whose every publisher is transient local (plans,
  ``robot_description``, ``/tf_static``) are read reliable and transient local, so a viewer that
  connects late still gets the latched message.
* :func:`check_host`: loopback only unless asked; anything wider is a warning.
"""

from __future__ import annotations

import dataclasses
import ipaddress
from collections.abc import Iterable, Mapping

from ballbot_msgs_py.errors import ConfigError

#: Depth of the bridge's best-effort subscriptions: a viewer needs the latest samples only.
VOLATILE_DEPTH = 10


@dataclasses.dataclass(frozen=True)
class ChannelPlan:
    """One poll's decisions: topics to advertise ``{name: type}`` and topics to withdraw."""

    advertise: dict
    withdraw: tuple


def plan_channels(graph: Iterable[tuple[str, list[str]]], publishers: Mapping[str, int],
                  served: Mapping[str, str], known_type=lambda type_name: True) -> ChannelPlan:
    """Decide the channel changes after one graph poll.

    Parameters
    ----------
    graph : ``(topic, [type, ...])`` as ``Node.get_topic_names_and_types`` returns them.
    publishers : topic -> number of publishers (other than the bridge, which publishes none).
    served : topic -> type of the channels advertised now.
    known_type : predicate: True when a type's definition (schema) can be built.

    Returns
    -------
    ChannelPlan
        ``advertise``: topics with a publisher and a single known type, not served yet (or
        served with another type); ``withdraw``: served topics that left the graph or changed
        type.
    """
    listed = {name: list(types) for name, types in graph}
    advertise, withdraw = {}, []
    for name, type_name in served.items():
        if listed.get(name) != [type_name]:
            withdraw.append(name)
    for name, types in sorted(listed.items()):
        if len(types) != 1 or publishers.get(name, 0) == 0:
            continue
        if served.get(name) == types[0] and name not in withdraw:
            continue
        if known_type(types[0]):
            advertise[name] = types[0]
    return ChannelPlan(advertise=advertise, withdraw=tuple(sorted(withdraw)))


class SubscriberCounts:
    """Clients subscribed per channel; says when the first arrives and the last leaves."""

    def __init__(self):
        self._clients: dict[int, set[int]] = {}

    def subscribe(self, channel_id: int, client_id: int) -> bool:
        """Record a subscription; True when it is the channel's first."""
        clients = self._clients.setdefault(channel_id, set())
        first = not clients
        clients.add(client_id)
        return first

    def unsubscribe(self, channel_id: int, client_id: int) -> bool:
        """Drop a subscription; True when it was the channel's last."""
        clients = self._clients.get(channel_id)
        if not clients or client_id not in clients:
            return False
        clients.discard(client_id)
        if clients:
            return False
        del self._clients[channel_id]
        return True

    def forget(self, channel_id: int) -> None:
        """The channel is gone (withdrawn)."""
        self._clients.pop(channel_id, None)

    def count(self, channel_id: int) -> int:
        return len(self._clients.get(channel_id, ()))


def bridge_qos(offered: list[dict]) -> dict:
    """``{"reliability", "durability", "depth"}`` of the bridge's subscription to one topic.

    Parameters
    ----------
    offered : the publishers' offered profiles, version-9 dicts
        (:func:`ballbot_msgs_py.bag.ros_types.profile_from_qos`).
    """
    latched = bool(offered) and all(p.get("durability") == "transient_local" for p in offered)
    if latched:
        reliable = all(p.get("reliability") == "reliable" for p in offered)
        depth = max([int(p.get("depth") or 0) for p in offered] + [1])
        return {"reliability": "reliable" if reliable else "best_effort",
                "durability": "transient_local", "depth": depth}
    return {"reliability": "best_effort", "durability": "volatile", "depth": VOLATILE_DEPTH}


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (127.0.0.0/8, ::1)."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip()).is_loopback
    except ValueError:
        return False


def check_host(host: str) -> str | None:
    """Validate the bind address; return a warning line when it is not loopback, else None.

    Raises
    ------
    ConfigError
        For an empty host.
    """
    if not host or not host.strip():
        raise ConfigError("--host: empty address")
    if is_loopback(host):
        return None
    return (f"warning: serving every ROS topic without authentication on {host}: any host "
            "that reaches this port can watch the robot (docs/RELIABILITY.md)")


def check_port(port: int) -> int:
    """A TCP port in 1..65535 (0 asks the system for a free one)."""
    if not isinstance(port, int) or isinstance(port, bool) or not 0 <= port <= 65535:
        raise ConfigError(f"--port: must be in 0..65535, got {port!r}")
    return port
