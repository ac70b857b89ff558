"""Test helper: a delaying relay. ``python -m tests.delay_relay IN OUT DELAY_MS``

Every sensor_msgs/JointState received on IN is published on OUT ``DELAY_MS`` wall milliseconds
later, in order (a FIFO served by a 1 ms timer). Used with ``--ros-args -r`` remapping on the
consumer to add latency on the measurement (or estimate) path. (No ``-m ballbot_`` marker: the
tests stop it themselves.)
"""

from __future__ import annotations

import collections
import sys
import time

import rclpy
from sensor_msgs.msg import JointState

from tests.ros_harness import spin_node_until_shutdown
from ballbot_msgs_py.qos import STREAM


def main() -> int:
    if len(sys.argv) != 4:
        print("usage: python -m tests.delay_relay IN_TOPIC OUT_TOPIC DELAY_MS", file=sys.stderr)
        return 2
    delay = float(sys.argv[3]) / 1e3
    rclpy.init()
    node = rclpy.create_node("delay_relay")
    pub = node.create_publisher(JointState, sys.argv[2], STREAM)
    fifo: collections.deque = collections.deque()

    def on_msg(msg: JointState) -> None:
        fifo.append((time.monotonic() + delay, msg))
        flush()

    def flush() -> None:
        now = time.monotonic()
        while fifo and fifo[0][0] <= now:
            pub.publish(fifo.popleft()[1])

    node.create_subscription(JointState, sys.argv[1], on_msg, STREAM)
    node.create_timer(0.001, flush)
    return spin_node_until_shutdown(node)


if __name__ == "__main__":
    sys.exit(main())
