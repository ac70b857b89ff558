"""Test helper node: hosts :class:`ballbot_control.reference.inputs.ReferenceInputs` on its own.

Every 20 ms of wall time it asks for the reference at "now" for a fixed estimate
(``q = [0.5, -0.5, 0, 0, 0]``) and publishes it on ``reference_probe`` as a nav_msgs/Path: header
stamp = now, header frame_id = the active source's kind (none, hold, path, goal, cmd_vel, stop),
poses = the reference positions at now + PROBE_OFFSETS s, in that order, each pose stamped with
its time and its orientation.z carrying the reference x-velocity, orientation.w the y-velocity.
It also publishes, on ``reference_counts`` (diagnostic_msgs/DiagnosticArray), the inputs'
accepted/refused counters and the number of incompatible-QoS events its subscriptions saw.
Run as ``python -m tests.reference_host [--ros-args -p nominal_speed:=0.5 ...]``.
"""

from __future__ import annotations

import sys

import numpy as np
from nav_msgs.msg import Path
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node

from ballbot_control.reference.inputs import ReferenceInputs, ReferenceInputsConfig
from ballbot_msgs_py.node_runtime import run_node
from ballbot_msgs_py.conversions import diagnostic_array, diagnostic_status
from ballbot_msgs_py.qos import STREAM, qos_watch
from diagnostic_msgs.msg import DiagnosticArray

PROBE_OFFSETS = (0.0, 0.5, 1.0, 2.0, 4.0, 8.0)
Q_HAT = np.array([0.5, -0.5, 0.0, 0.0, 0.0])


class ReferenceHost(Node):
    def __init__(self, config: ReferenceInputsConfig):
        super().__init__("reference_host")
        self.inputs = ReferenceInputs(self, config)
        self.pub = self.create_publisher(Path, "reference_probe", STREAM)
        self.counts_pub = self.create_publisher(DiagnosticArray, "reference_counts", STREAM)
        self.create_timer(0.02, self._tick)

    def _tick(self) -> None:
        t_ns = self.get_clock().now().nanoseconds
        source = self.inputs.current(t_ns, Q_HAT)
        times = t_ns * 1e-9 + np.asarray(PROBE_OFFSETS)
        states = source.sample(times)
        msg = Path()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        msg.header.frame_id = self.inputs.kind
        for t, s in zip(times, states):
            pose = PoseStamped()
            ns = int(round(t * 1e9))
            pose.header.stamp.sec, pose.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            pose.pose.position.x, pose.pose.position.y = float(s[0]), float(s[1])
            pose.pose.orientation.z, pose.pose.orientation.w = float(s[5]), float(s[6])
            msg.poses.append(pose)
        self.pub.publish(msg)
        values = self.inputs.diagnostic_values()
        values["incompatible_qos_events"] = qos_watch(self).total
        self.counts_pub.publish(diagnostic_array(t_ns, [diagnostic_status("reference_host",
                                                                          values)]))


def main(argv=None) -> int:
    return run_node("reference_host", "Host ReferenceInputs and publish probes (test helper).",
                    ReferenceInputsConfig, lambda config, _ros_args: ReferenceHost(config), argv)


if __name__ == "__main__":
    sys.exit(main())
