"""Test helper: a delaying relay. ``python -m tests.delay_relay IN OUT DELAY_MS``

Every sensor_msgs/JointState received on IN is published on OUT ``DELAY_MS`` wall milliseconds
later, in order: a FIFO served by a thread that sleeps until the head is due (a 1 kHz timer
instead cost the 2-core test machine a busy process beside the graph it loads). Used with
``--ros-args -r`` remapping on the consumer to add latency on the measurement (or estimate)
path. (No ``-m ballbot_`` marker: the tests stop it themselves.) It prints
``delay_relay: matched`` once it has a subscriber on OUT (its input's publisher waits for the
relay's subscription itself).
"""

from __future__ import annotations

import collections
import sys
import threading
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
    due = threading.Condition()
    stopping = threading.Event()

    def on_msg(msg: JointState) -> None:
        with due:
            fifo.append((time.monotonic() + delay, msg))
            due.notify()

    def serve() -> None:
        while not stopping.is_set():
            with due:
                if not fifo:
                    due.wait(0.1)
                    continue
                wait = fifo[0][0] - time.monotonic()
                if wait > 0.0:
                    due.wait(wait)
                    continue
                msg = fifo.popleft()[1]
            try:
                pub.publish(msg)
            except Exception:
                if rclpy.ok():
                    raise
                return                  # the node went down under a late message

    def report_match() -> None:
        if pub.get_subscription_count() > 0:
            print("delay_relay: matched", flush=True)
            match_timer.cancel()

    node.create_subscription(JointState, sys.argv[1], on_msg, STREAM)
    match_timer = node.create_timer(0.05, report_match)
    worker = threading.Thread(target=serve, name="delay_relay", daemon=True)
    worker.start()
    try:
        return spin_node_until_shutdown(node)
    finally:
        stopping.set()


if __name__ == "__main__":
    sys.exit(main())
