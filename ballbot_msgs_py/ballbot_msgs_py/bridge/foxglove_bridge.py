"""``foxglove_bridge``: the ROS graph served to Foxglove over its WebSocket protocol.

    foxglove_bridge [--port 8765] [--host 127.0.0.1] [--poll-interval 1.0]
    ballbot run SCENARIO.yaml --foxglove [PORT]      (the orchestrator starts it)

Built on ``foxglove-sdk`` rather than the older ``foxglove-websocket``: the SDK is the
maintained server (its Rust core sends from its own threads, so forwarding costs one call per
message here), and its channels take any schema and message encoding, so raw CDR with
``ros2msg`` schemas needs no conversion. One channel per ROS topic, schema encoding ``ros2msg`` with the complete concatenated definition (the text rosbag2
stores in bags, :func:`ballbot_msgs_py.bag.msg_definitions.message_definition`), message
encoding ``cdr``. Messages are forwarded as the raw CDR bytes the middleware delivered
(``raw=True``): nothing is deserialized or re-serialized.

Topics are discovered by polling the graph (``get_topic_names_and_types``) every
``poll_interval`` s, so any topic appears, the user's own too; what to advertise, and with which
QoS to subscribe, is decided in :mod:`ballbot_msgs_py.bridge.policy`. The bridge subscribes to
a topic only while at least one client subscribes to its channel: the server's listener
callbacks (on the SDK's threads) queue the request, and a timer of the node takes it every
:data:`REQUEST_PERIOD` s, so all rclpy calls stay on the spinning thread. (A guard condition
would wake it at once, but the EventsExecutor has none in rclpy 7.1.6, and it is the executor
that forwards each message at the lowest cost.)

Exit codes: 0 stopped by SIGINT/SIGTERM, 2 bad arguments or the port cannot be bound.
"""

from __future__ import annotations

import argparse
import queue
import sys
import time
from collections.abc import Sequence

from ballbot_msgs_py.bridge.policy import (SubscriberCounts, bridge_qos, check_host, check_port,
                                           plan_channels)
from ballbot_msgs_py.errors import BallbotError

DEFAULT_PORT = 8765
#: How often client (un)subscriptions are carried onto the ROS thread [s].
REQUEST_PERIOD = 0.05
NODE_NAME = "foxglove_bridge"


def _say(line: str) -> None:
    print(f"foxglove_bridge: {line}", file=sys.stderr, flush=True)


def schema_for(type_name: str):
    """``foxglove.Schema`` of a ROS type (``ros2msg``/``ros2idl``), or None when unknown."""
    import foxglove

    from ballbot_msgs_py.bag.msg_definitions import message_definition, normalize_type_name
    try:
        definition = message_definition(type_name)
    except (LookupError, ValueError, OSError):
        return None
    if definition.encoding not in ("ros2msg", "ros2idl") or not definition.text:
        return None
    return foxglove.Schema(name=normalize_type_name(type_name), encoding=definition.encoding,
                           data=definition.text.encode())


class _Listener:
    """Server listener: client (un)subscriptions, queued for the ROS thread."""

    def __init__(self, requests: queue.SimpleQueue):
        self._requests = requests

    def on_subscribe(self, client, channel) -> None:
        self._requests.put(("subscribe", client.id, channel.id))

    def on_unsubscribe(self, client, channel) -> None:
        self._requests.put(("unsubscribe", client.id, channel.id))


class FoxgloveBridge:
    """Serve ``node``'s graph on a Foxglove WebSocket server. ``node`` must be spun."""

    def __init__(self, node, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 poll_interval: float = 1.0):
        import foxglove
        from foxglove.websocket import Capability  # noqa: F401 - the SDK's server module

        self.node = node
        self._context = foxglove.Context()
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._counts = SubscriberCounts()
        self.channels: dict[str, object] = {}           # topic -> foxglove.Channel
        self._types: dict[str, str] = {}                # topic -> type
        self._by_id: dict[int, str] = {}                # channel id -> topic
        self.subscriptions: dict[str, object] = {}      # topic -> rclpy subscription
        self._unknown: set[str] = set()
        self.server = foxglove.start_server(
            name="ballbot", host=host, port=port, context=self._context,
            server_listener=_Listener(self._requests))
        self._timer = node.create_timer(poll_interval, self.discover)
        self._request_timer = node.create_timer(REQUEST_PERIOD, self._handle_requests)
        self.discover()

    @property
    def port(self) -> int:
        return int(self.server.port)

    def _known(self, type_name: str) -> bool:
        if type_name in self._unknown:
            return False
        from ballbot_msgs_py.bag.ros_types import import_message_class
        if schema_for(type_name) is None or import_message_class(type_name) is None:
            self._unknown.add(type_name)
            _say(f"warning: not serving topics of type {type_name}: no definition or class")
            return False
        return True

    def discover(self) -> None:
        """Advertise new topics, withdraw those whose publishers left."""
        import foxglove

        graph = self.node.get_topic_names_and_types()
        publishers = {name: self.node.count_publishers(name) for name, _ in graph}
        plan = plan_channels(graph, publishers, self._types, self._known)
        for name in plan.withdraw:
            self._withdraw(name)
        for name, type_name in plan.advertise.items():
            channel = foxglove.Channel(name, schema=schema_for(type_name),
                                       message_encoding="cdr", context=self._context)
            self.channels[name] = channel
            self._types[name] = type_name
            self._by_id[channel.id()] = name

    def _withdraw(self, name: str) -> None:
        self._unsubscribe_ros(name)
        channel = self.channels.pop(name, None)
        self._types.pop(name, None)
        if channel is not None:
            self._by_id.pop(channel.id(), None)
            self._counts.forget(channel.id())
            channel.close()

    def _handle_requests(self) -> None:
        while True:
            try:
                kind, client_id, channel_id = self._requests.get_nowait()
            except queue.Empty:
                return
            name = self._by_id.get(channel_id)
            if name is None:
                continue
            if kind == "subscribe" and self._counts.subscribe(channel_id, client_id):
                self._subscribe_ros(name)
            elif kind == "unsubscribe" and self._counts.unsubscribe(channel_id, client_id):
                self._unsubscribe_ros(name)

    def _subscribe_ros(self, name: str) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        from ballbot_msgs_py.bag.ros_types import import_message_class, profile_from_qos

        if name in self.subscriptions:
            return
        offered = [profile_from_qos(i.qos_profile)
                   for i in self.node.get_publishers_info_by_topic(name)]
        choice = bridge_qos(offered)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=choice["depth"],
            reliability=(ReliabilityPolicy.RELIABLE if choice["reliability"] == "reliable"
                         else ReliabilityPolicy.BEST_EFFORT),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL
                        if choice["durability"] == "transient_local"
                        else DurabilityPolicy.VOLATILE))
        channel = self.channels[name]
        log = channel.log

        def forward(data: bytes) -> None:
            log(data, log_time=time.time_ns())

        cls = import_message_class(self._types[name])
        self.subscriptions[name] = self.node.create_subscription(cls, name, forward, qos,
                                                                 raw=True)

    def _unsubscribe_ros(self, name: str) -> None:
        sub = self.subscriptions.pop(name, None)
        if sub is not None:
            self.node.destroy_subscription(sub)

    def close(self) -> None:
        """Stop the server and drop every subscription. Idempotent."""
        for name in list(self.subscriptions):
            self._unsubscribe_ros(name)
        if self.server is not None:
            self.server.stop()
            self.server = None


def parser(prog: str = "foxglove_bridge") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog, description="Serve every ROS topic of the graph to Foxglove (desktop or "
        "web: open a 'Foxglove WebSocket' connection to ws://HOST:PORT) with ros2msg schemas "
        "and raw CDR messages. A topic is subscribed only while a client watches it.",
        epilog="Exit codes: 0 stopped by SIGINT/SIGTERM; 2 bad arguments or the port is taken.")
    p.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help=f"TCP port (default {DEFAULT_PORT}; 0: any free port)")
    p.add_argument("--host", default="127.0.0.1",
                   help="bind address (default 127.0.0.1: this machine only). Anything wider "
                   "serves the robot's topics unauthenticated: see docs/RELIABILITY.md")
    p.add_argument("--poll-interval", type=float, default=1.0, metavar="S",
                   help="graph discovery period [s] (default 1.0)")
    return p


def main(argv: Sequence[str] | None = None, prog: str = "foxglove_bridge") -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from ballbot_msgs_py.node_runtime import make_executor

    args_in = list(sys.argv[1:] if argv is None else argv)
    ros_args = args_in[args_in.index("--ros-args"):] if "--ros-args" in args_in else []
    args = parser(prog).parse_args(args_in[:len(args_in) - len(ros_args)])
    try:
        check_port(args.port)
        warning = check_host(args.host)
        if not args.poll_interval > 0:
            raise BallbotError(f"--poll-interval: must be > 0 s, got {args.poll_interval}")
    except BallbotError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    if warning:
        _say(warning)
    rclpy.init(args=["foxglove_bridge"] + ros_args)
    node = bridge = None
    try:
        node = rclpy.create_node(NODE_NAME, enable_rosout=False,
                                 start_parameter_services=False)
        try:
            bridge = FoxgloveBridge(node, args.host, args.port, args.poll_interval)
        except RuntimeError as exc:     # the SDK's error for a port that cannot be bound
            print(f"{prog}: error: cannot serve on {args.host}:{args.port}: {exc}",
                  file=sys.stderr)
            return 2
        _say(f"serving ws://{args.host}:{bridge.port}")
        executor = make_executor()
        executor.add_node(node)
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass                            # SIGINT/SIGTERM: rclpy's handlers shut the context down
    finally:
        if bridge is not None:
            bridge.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
