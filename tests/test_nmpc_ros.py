"""nmpc_node in its own process on a real ROS graph, driven by this test process as the ESO.

The node must answer every on-grid estimate with one finite command stamped with the estimate's
stamp, equal to the pure core's answer for the same inputs; re-publish the same command for an
exact resend; ignore off-grid estimates; and drop malformed ones with a warning while running on.
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from tests.ros_harness import REPO, NodeProcess

rclpy = pytest.importorskip("rclpy")

from nav_msgs.msg import Path  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from ballbot_control.nmpc.controller import Nmpc, StateEstimate  # noqa: E402
from ballbot_control.nmpc_node import NmpcNodeConfig  # noqa: E402
from ballbot_control.reference.trajectory import HoldPosition  # noqa: E402
from ballbot_msgs_py import topics  # noqa: E402
from ballbot_msgs_py.conversions import state_msg  # noqa: E402
from ballbot_sim.dynamics import BallbotModel  # noqa: E402

pytestmark = pytest.mark.ros

MS = 1_000_000
ARGS = ["--ros-args"]   # the node loads config/model.yaml and config/nmpc_node.yaml itself


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


@pytest.fixture
def probe():
    rclpy.init()
    node = rclpy.create_node("nmpc_probe")
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    box = {"cmds": [], "paths": []}
    node.create_subscription(JointState, topics.WHEEL_TORQUE_CMD, box["cmds"].append, qos)
    node.create_subscription(Path, topics.PREDICTED_PATH, box["paths"].append, qos)
    box["pub"] = node.create_publisher(JointState, topics.ESTIMATE, qos)
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)

    def spin_until(predicate, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not predicate():
            executor.spin_once(timeout_sec=0.005)
        return bool(predicate())

    box["spin_until"] = spin_until
    box["node"] = node
    yield box
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


def test_answers_estimates_with_stamped_finite_commands(probe, node_processes, tmp_path):
    proc = NodeProcess("ballbot_control.nmpc_node", ARGS, tmp_path)
    node_processes.append(proc)
    assert probe["spin_until"](lambda: probe["node"].count_subscribers(topics.ESTIMATE) > 0, 60)
    pub, cmds = probe["pub"], probe["cmds"]
    model = BallbotModel()
    reference = NmpcNodeConfig()
    core = Nmpc(reference.controller_config(), model)
    x = np.zeros(10)
    x[3] = np.radians(2.0)
    hold = HoldPosition([0.0, 0.0])
    expected = []
    for k in range(10):
        stamp = k * 20 * MS
        q3 = model.known_acceleration(x)               # d_hat = 0
        pub.publish(state_msg(stamp, x[:5], x[5:], q3))
        expected.append(core.step(StateEstimate(stamp, x), hold, []).u)
        if k == 3:
            pub.publish(state_msg(stamp + 2 * MS, x[:5], x[5:], q3))      # off grid: ignored
        assert probe["spin_until"](lambda: len(cmds) == k + 1, 20), proc.logs()
        x = model.rk4_step(x, expected[-1], None, 0.02)
    # malformed: wrong sizes, NaN, wrong names -> dropped, the node keeps running
    bad = state_msg(200 * MS, x[:5], x[5:], np.zeros(5))
    bad.position = [0.0, 0.0]
    pub.publish(bad)
    nan = state_msg(220 * MS, np.full(5, np.nan), x[5:], np.zeros(5))
    pub.publish(nan)
    names = state_msg(240 * MS, x[:5], x[5:], np.zeros(5))
    names.name = ["a", "b", "c", "d", "e"]
    pub.publish(names)
    # an exact resend of the last answered stamp gets the same command again
    last_stamp = 9 * 20 * MS
    pub.publish(state_msg(last_stamp, np.zeros(5), np.zeros(5), np.zeros(5)))
    assert probe["spin_until"](lambda: len(cmds) == 11, 20), proc.logs()
    probe["spin_until"](lambda: False, 0.5)
    assert len(cmds) == 11 and proc.alive()
    stamps = [_stamp(c) for c in cmds]
    assert stamps == [k * 20 * MS for k in range(10)] + [last_stamp]
    assert list(cmds[10].effort) == list(cmds[9].effort)
    for c, u in zip(cmds, expected):
        assert list(c.name) == ["wheel_1", "wheel_2", "wheel_3"]
        assert np.all(np.isfinite(c.effort))
        np.testing.assert_allclose(c.effort, u, atol=1e-9)
    assert "dropped estimate" in proc.logs()
    assert probe["paths"] and len(probe["paths"][-1].poses) == 11
    assert proc.stop() == 0


def test_bad_parameter_exits_with_one_line():
    out = subprocess.run([sys.executable, "-m", "ballbot_control.nmpc_node", *ARGS,
                          "-p", "nmpc.solver:=magic"], cwd=REPO, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "nmpc.solver" in out.stderr
