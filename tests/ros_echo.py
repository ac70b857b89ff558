"""A tiny echo node for benchmarks and tests: republishes every JointState from IN on OUT.

``python -m tests.ros_echo IN OUT`` (the ``-m ballbot_`` marker is absent on purpose; the harness
still stops it). Uses the EventsExecutor, as the project's nodes do.
"""

from __future__ import annotations

import sys

import rclpy
from sensor_msgs.msg import JointState

from tests.ros_harness import spin_node_until_shutdown


def main() -> int:
    if len(sys.argv) != 3 or sys.argv[1] in ("-h", "--help"):
        print("usage: python -m tests.ros_echo IN_TOPIC OUT_TOPIC")
        return 0 if len(sys.argv) > 1 and sys.argv[1] in ("-h", "--help") else 2
    rclpy.init()
    node = rclpy.create_node("ros_echo")
    pub = node.create_publisher(JointState, sys.argv[2], 100)
    node.create_subscription(JointState, sys.argv[1], pub.publish, 100)
    return spin_node_until_shutdown(node)


if __name__ == "__main__":
    sys.exit(main())
