"""A bag of a real `orchestrate.py run --bag`: independent readers agree with our
metadata, the counts match what the lockstep grid must produce, and a `--clock` replay delivers
every message of a topic, in order, to a subscriber in another process."""

from __future__ import annotations

import subprocess
import sys
import threading

import pytest

from tests.bag_checks import check_bag_independently, mcap_file_of, stamped_payloads
from tests.ros_harness import REPO, wait_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DURATION = 3.0
NS = 1_000_000_000


@pytest.fixture(scope="module")
def run_bag(tmp_path_factory):
    base = tmp_path_factory.mktemp("run_bag")
    bag, out = base / "bag", base / "out"
    proc = subprocess.run(
        [sys.executable, str(REPO / "orchestrate.py"), "run",
         str(REPO / "config" / "scenarios" / "paper_moving.yaml"), "--duration", str(DURATION),
         "--bag", str(bag), "--out", str(out), "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return bag


def test_orchestrated_bag_is_read_alike_by_independent_readers_with_grid_counts(run_bag):
    counts = check_bag_independently(run_bag)
    instants = int(round(DURATION * 100)) + 1          # 100 Hz ground truth, t = 0 .. 3 s
    assert counts["/ballbot/ground_truth/state"] == instants
    assert counts["/ballbot/ground_truth/odom"] == instants
    # the lockstep grids, each instant exactly once; a lockstep resend repeats an instant (how
    # many depends on the machine's load), and must repeat it byte for byte
    mcap_path = mcap_file_of(run_bag)
    for topic, rate in (("/ballbot/wheel_torque_cmd", 50), ("/ballbot/measurement", 200),
                        ("/clock", 100)):
        messages = stamped_payloads(mcap_path, topic)
        assert counts[topic] == len(messages)
        by_stamp: dict[int, set[bytes]] = {}
        for stamp, payload in messages:
            by_stamp.setdefault(stamp, set()).add(payload)
        grid = [k * NS // rate for k in range(int(round(DURATION * rate)) + 1)]
        assert sorted(by_stamp) == grid, topic
        assert all(len(p) == 1 for p in by_stamp.values()), f"{topic}: a resend differs"
    assert counts["/ballbot/obstacles"] >= int(round(DURATION * 50)) + 1


def test_clock_replay_of_a_run_delivers_every_message_in_order(run_bag):
    import rclpy
    from sensor_msgs.msg import JointState

    from rclpy.qos import QoSProfile, ReliabilityPolicy

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("replay_listener", context=context)
    stamps: list[int] = []
    node.create_subscription(
        JointState, "/ballbot/ground_truth/state",
        lambda m: stamps.append(m.header.stamp.sec * NS + m.header.stamp.nanosec),
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    stop = threading.Event()
    spinner = threading.Thread(
        target=lambda: [executor.spin_once(timeout_sec=0.05) for _ in iter(stop.is_set, True)],
        daemon=True)
    spinner.start()
    try:
        player = subprocess.run(
            [sys.executable, str(REPO / "orchestrate.py"), "play", str(run_bag), "--clock",
             "--rate", "4", "--topics", "/ballbot/ground_truth/state",
             "--wait-for-subscribers", "20"],
            cwd=REPO, capture_output=True, text=True, timeout=120)
        assert player.returncode == 0, player.stderr[-2000:]
        expected = int(round(DURATION * 100)) + 1
        assert wait_until(lambda: len(stamps) >= expected, 10.0), len(stamps)
    finally:
        stop.set()
        spinner.join(2)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert len(stamps) == expected
    assert stamps == sorted(stamps) and stamps[0] == 0 and stamps[-1] == int(DURATION * NS)
