"""The hand-written CDR encoders against rclpy's own serializer and deserializer."""

from __future__ import annotations

import numpy as np
import pytest
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message

from ballbot_msgs_py.cdr import path_cdr
from ballbot_msgs_py.conversions import parse_path, path_msg
from ballbot_msgs_py.errors import MessageError


@pytest.mark.parametrize("frame_id", ["", "m", "odom", "odom_", "map_frame", "a/b/c/d/e/f/g"])
@pytest.mark.parametrize("count, dim", [(0, 2), (1, 2), (11, 2), (11, 3), (40, 3)])
def test_path_bytes_match_rclpy_serialization(frame_id, count, dim):
    rng = np.random.default_rng(count * 7 + dim + len(frame_id))
    times = [int(t) for t in np.sort(rng.integers(0, 2 * 10**18, count))]
    positions = rng.normal(0.0, 50.0, (count, dim))
    stamp = int(rng.integers(0, 10**12))
    expected = serialize_message(path_msg(times, positions, frame_id, stamp))
    got = path_cdr(times, positions, frame_id, stamp)
    # rclpy leaves the alignment padding uninitialized (seen: 0x7f, 0xa0); ours is zero
    assert len(got) == len(expected)
    assert all(a == b or b == 0 for a, b in zip(expected, got))
    back = deserialize_message(got, Path)
    assert back.header.frame_id == frame_id
    assert back.header.stamp.sec * 10**9 + back.header.stamp.nanosec == stamp
    got_times, got_positions = parse_path(back, dim)
    assert got_times.tolist() == times
    np.testing.assert_array_equal(got_positions, positions)
    assert all(p.pose.orientation.w == 1.0 and p.header.frame_id == frame_id for p in back.poses)


@pytest.mark.parametrize("times, positions, match", [
    ([0, 1], np.zeros((3, 2)), "shape"),
    ([0], np.zeros((1, 4)), "shape"),
    ([0, 1], np.array([[0.0, np.nan], [1.0, 1.0]]), "non-finite"),
])
def test_path_bytes_refuse_what_the_message_refuses(times, positions, match):
    for encode in (path_cdr, path_msg):
        with pytest.raises(MessageError, match=match):
            encode(times, positions, "odom", 0)
