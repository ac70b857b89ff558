"""Test helper processes for the bag tests: a paced multi-topic publisher and a counting subscriber.

    python -m tests.bag_graph pub --topic /js:sensor_msgs/msg/JointState:1000:3000 ... \
        [--wait-subscribers 10] [--reliable|--best-effort] [--depth 1000] [--out pub.json]
    python -m tests.bag_graph sub --topic /js:sensor_msgs/msg/JointState ... --expect 3000 ... \
        --out sub.json [--timeout 60]

The publisher sends COUNT messages at RATE Hz per topic (all topics interleaved on one wall-time
schedule), each carrying its index (header stamp sec = index, Clock.sec = index, String data =
index), after every publisher has matched a subscriber. It writes ``{topic: published}`` as JSON.
The subscriber writes ``{topic: [sha1 of each message's bytes, in arrival order]}`` once every
topic has its expected count (or at the timeout), so a test can compare the arrival sequence with
a bag's byte for byte. It prints ``READY`` once its subscriptions exist.
"""

from __future__ import annotations

import argparse
import hashlib
import heapq
import json
import signal
import sys
import time


def make_message(type_name: str, index: int, size: int = 5):
    """A message of ``type_name`` that carries ``index`` (JointState: ``size`` positions)."""
    from builtin_interfaces.msg import Time

    stamp = Time(sec=index, nanosec=0)
    if type_name == "sensor_msgs/msg/JointState":
        from sensor_msgs.msg import JointState
        if size == 5:
            msg = JointState(name=["x", "y", "phi_x", "phi_y", "phi_z"],
                             position=[0.1 * index, 0.2, 0.3, 0.4, 0.5])
        else:
            msg = JointState(position=[float(index)] * size)
        msg.header.stamp = stamp
        msg.header.frame_id = "odom"
        return msg
    if type_name == "nav_msgs/msg/Odometry":
        from nav_msgs.msg import Odometry
        msg = Odometry()
        msg.header.stamp = stamp
        msg.header.frame_id = "odom"
        msg.child_frame_id = "base_link"
        msg.pose.pose.position.x = float(index)
        msg.pose.pose.orientation.w = 1.0
        return msg
    if type_name == "visualization_msgs/msg/MarkerArray":
        from visualization_msgs.msg import Marker, MarkerArray
        markers = []
        for k in range(3):
            m = Marker(ns="obstacles", id=k, type=Marker.CYLINDER, action=Marker.ADD)
            m.header.stamp = stamp
            m.header.frame_id = "odom"
            m.pose.position.x = float(k)
            m.pose.orientation.w = 1.0
            m.scale.x = m.scale.y = 0.5
            m.scale.z = 1.0
            m.color.a = 1.0
            markers.append(m)
        return MarkerArray(markers=markers)
    if type_name == "rosgraph_msgs/msg/Clock":
        from rosgraph_msgs.msg import Clock
        return Clock(clock=stamp)
    if type_name == "std_msgs/msg/String":
        from std_msgs.msg import String
        return String(data=str(index))
    raise SystemExit(f"bag_graph: unsupported type {type_name}")


def _class(type_name: str):
    from ballbot_msgs_py.bag.ros_types import import_message_class
    cls = import_message_class(type_name)
    if cls is None:
        raise SystemExit(f"bag_graph: type {type_name} not installed")
    return cls


def _qos(args):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=args.depth,
                      reliability=(ReliabilityPolicy.BEST_EFFORT if args.best_effort
                                   else ReliabilityPolicy.RELIABLE),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if args.transient_local
                                  else DurabilityPolicy.VOLATILE))


def run_pub(args) -> int:
    import rclpy
    from rclpy.serialization import serialize_message

    rclpy.init()
    node = rclpy.create_node("bag_graph_pub")
    specs = []
    for spec in args.topic:
        name, type_name, rate, count = spec.rsplit(":", 3)
        pub = node.create_publisher(_class(type_name), name, _qos(args))
        distinct = min(int(count), args.distinct) if args.distinct else int(count)
        payloads = [serialize_message(make_message(type_name, i, args.size))
                    for i in range(distinct)]
        specs.append((name, pub, float(rate), payloads, int(count)))
    deadline = time.monotonic() + args.wait_subscribers
    while any(pub.get_subscription_count() == 0 for _, pub, _, _, _ in specs):
        if time.monotonic() > deadline:
            print("bag_graph pub: no subscriber matched", file=sys.stderr)
            break
        time.sleep(0.02)
    time.sleep(args.settle)
    published = {name: 0 for name, _, _, _, _ in specs}
    t0 = time.monotonic()
    events = [(t0, k, 0) for k in range(len(specs))]
    heapq.heapify(events)
    while events:
        due, k, i = heapq.heappop(events)
        delay = due - time.monotonic()
        if delay > 0.0005:
            time.sleep(delay - 0.0003)
        while time.monotonic() < due:
            pass
        name, pub, rate, payloads, count = specs[k]
        pub.publish(payloads[i % len(payloads)])
        published[name] += 1
        if i + 1 < count:
            heapq.heappush(events, (t0 + (i + 1) / rate, k, i + 1))
    elapsed = time.monotonic() - t0
    for _, pub, _, _, _ in specs:
        pub.wait_for_all_acked(rclpy.duration.Duration(seconds=args.linger))
    time.sleep(0.2)
    result = {"published": published, "seconds": elapsed}
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f)
    print(json.dumps(result), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def run_sub(args) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))
    rclpy.init()
    node = rclpy.create_node("bag_graph_sub")
    expect = [int(e) for e in args.expect] if args.expect else []
    seen: dict[str, list[str]] = {}
    subs = {}

    def callback_for(name):
        digests = seen.setdefault(name, [])

        def cb(data, _info):
            digests.append(hashlib.sha1(data).hexdigest())
            sub = subs[name]
            with sub.handle:
                while True:
                    taken = sub.handle.take_message(sub.msg_type, True)
                    if taken is None:
                        break
                    digests.append(hashlib.sha1(taken[0]).hexdigest())
        return cb

    for spec in args.topic:
        name, type_name = spec.rsplit(":", 1)
        subs[name] = node.create_subscription(_class(type_name), name, callback_for(name),
                                              _qos(args), raw=True)
    print("READY", flush=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    names = [spec.rsplit(":", 1)[0] for spec in args.topic]
    deadline = time.monotonic() + args.timeout
    try:
        while not stop["flag"] and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            if expect and all(len(seen[n]) >= e for n, e in zip(names, expect)):
                # keep listening a little so that duplicates or extras would show up
                end = time.monotonic() + args.grace
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.05)
                break
    except KeyboardInterrupt:
        pass
    with open(args.out, "w") as f:
        json.dump(seen, f)
    print(json.dumps({n: len(v) for n, v in seen.items()}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="bag_graph")
    sub = parser.add_subparsers(dest="cmd", required=True)
    for name in ("pub", "sub"):
        p = sub.add_parser(name)
        p.add_argument("--topic", action="append", required=True)
        p.add_argument("--best-effort", action="store_true")
        p.add_argument("--transient-local", action="store_true")
        p.add_argument("--depth", type=int, default=1000)
        p.add_argument("--out")
    p = sub.choices["pub"]
    p.add_argument("--wait-subscribers", type=float, default=15.0)
    p.add_argument("--settle", type=float, default=0.3)
    p.add_argument("--linger", type=float, default=5.0)
    p.add_argument("--size", type=int, default=5, help="JointState: number of positions")
    p.add_argument("--distinct", type=int, default=0,
                   help="cycle through this many distinct payloads (0: all distinct)")
    p = sub.choices["sub"]
    p.add_argument("--expect", action="append")
    p.add_argument("--timeout", type=float, default=60.0)
    p.add_argument("--grace", type=float, default=0.5)
    args = parser.parse_args(argv)
    if args.cmd == "sub" and not args.out:
        parser.error("sub needs --out")
    return run_pub(args) if args.cmd == "pub" else run_sub(args)


if __name__ == "__main__":
    sys.exit(main())
