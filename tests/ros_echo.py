"""A tiny echo node for benchmarks and tests: republishes every JointState from IN on OUT.

``python -m tests.ros_echo IN OUT`` (the ``-m ballbot_`` marker is absent on purpose; the harness
still stops it). Uses the EventsExecutor, as the project's nodes do.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from sensor_msgs.msg import JointState

from ballbot_msgs_py.node_runtime import make_executor, spin_until_shutdown


def main() -> int:
    if len(sys.argv) != 3 or sys.argv[1] in ("-h", "--help"):
        print("usage: python -m tests.ros_echo IN_TOPIC OUT_TOPIC")
        return 0 if len(sys.argv) > 1 and sys.argv[1] in ("-h", "--help") else 2
    rclpy.init()
    node = rclpy.create_node("ros_echo")
    pub = node.create_publisher(JointState, sys.argv[2], 100)
    node.create_subscription(JointState, sys.argv[1], pub.publish, 100)
    executor = make_executor()
    executor.add_node(node)
    try:
        spin_until_shutdown(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
