"""The obstacle MarkerArray read from CDR bytes agrees with rclpy's deserializer plus decode()."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("visualization_msgs")

from geometry_msgs.msg import Point  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_msgs.msg import ColorRGBA  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray, UVCoordinate  # noqa: E402

from ballbot_msgs_py import obstacle_markers as om  # noqa: E402
from ballbot_msgs_py.errors import MessageError  # noqa: E402
from ballbot_msgs_py.obstacle_cdr import decode_cdr, read_markers  # noqa: E402
from ballbot_msgs_py.stamps import to_ns  # noqa: E402
from ballbot_obstacles.fast_markers import TemplateEncoder  # noqa: E402

STAMP = 7_250_000_000


def _obstacles(n, seed=0):
    rng = np.random.default_rng(seed)
    return [om.ObstacleEstimate(i * 5 + 1, rng.uniform(-9, 9, 2), rng.uniform(-2, 2, 2) * (i % 3 > 0),
                                rng.uniform(0.05, 1.5), STAMP) for i in range(n)]


def _reference(data: bytes, frame_id=None):
    """rclpy's deserializer, then decode(): the independent reading."""
    msg = deserialize_message(data, MarkerArray)
    decoded = om.decode(msg, frame_id=frame_id)
    return decoded, (to_ns(msg.markers[0].header.stamp) if msg.markers else None)


def _assert_same(data: bytes, frame_id=None):
    (want, want_rejected), want_stamp = _reference(data, frame_id)
    got = decode_cdr(data, frame_id=frame_id)
    assert got.rejected == want_rejected
    assert got.stamp_ns == want_stamp
    assert [o.id for o in got.obstacles] == [o.id for o in want]
    for a, b in zip(got.obstacles, want):
        # the same doubles, read from the same bytes: equal, not close
        assert a.position.tolist() == b.position.tolist()
        assert a.velocity.tolist() == b.velocity.tolist()
        assert (a.radius, a.stamp_ns) == (b.radius, b.stamp_ns)
    return got


@pytest.mark.parametrize("n", [0, 1, 2, 7, 40])
def test_template_encoder_bytes_read_as_rclpy_reads_them(n):
    obs = _obstacles(n, seed=n)
    enc = TemplateEncoder()
    data = enc.encode_bytes([o.id for o in obs], np.array([o.position for o in obs]).reshape(-1, 2),
                            np.array([o.velocity for o in obs]).reshape(-1, 2),
                            np.array([o.radius for o in obs]), STAMP, (3, 4) if n else ())
    got = _assert_same(data, frame_id="odom")
    assert len(got.obstacles) == n and got.rejected == []


def test_rejections_and_frames_match_decode():
    msg = om.encode(_obstacles(6), STAMP, "odom", deleted_ids=[99])
    by = {(m.ns, m.id): m for m in msg.markers}
    by[(om.NS_OBSTACLES, 1)].pose.position.x = math.nan
    by[(om.NS_OBSTACLES, 6)].scale.y = 0.123
    by[(om.NS_VELOCITIES, 11)].points = [Point(x=0.0), Point(x=1.0), Point(x=2.0)]
    by[(om.NS_VELOCITIES, 16)].header.stamp.nanosec = 1
    by[(om.NS_OBSTACLES, 21)].header.frame_id = "map"
    data = serialize_message(msg)
    got = _assert_same(data, frame_id="odom")
    assert {r.id for r in got.rejected} == {1, 6, 11, 16, 21}
    _assert_same(data)   # no frame required: only "map" is no longer a reason


def test_every_field_of_a_foreign_marker_is_walked():
    """A publisher of its own may fill text, colours, textures, meshes and uv coordinates."""
    msg = om.encode(_obstacles(3), STAMP, "odom")
    for k, m in enumerate(msg.markers):
        m.text = "é" * k
        m.mesh_resource = "package://x/mesh.dae"[:k * 3]
        m.colors = [ColorRGBA(r=0.5)] * k
        m.texture_resource = "t" * (k % 4)
        m.texture.format = "png"
        m.texture.data = bytes(range(k))
        m.texture.header.frame_id = "cam" * (k % 2)
        m.uv_coordinates = [UVCoordinate(u=0.1, v=0.2)] * (k % 3)
        m.mesh_file.filename = "f" * (k % 5)
        m.mesh_file.data = bytes(k % 7)
        m.frame_locked = bool(k % 2)
        m.mesh_use_embedded_materials = bool(k % 3)
    extra = Marker(ns="someone_elses", id=5, type=Marker.SPHERE_LIST)
    extra.points = [Point(x=float(i)) for i in range(13)]
    msg.markers.insert(2, extra)
    got = _assert_same(serialize_message(msg), frame_id="odom")
    assert len(got.obstacles) == 3
    fields = read_markers(serialize_message(msg))
    assert [(f.ns, f.id, f.type) for f in fields] == [(m.ns, m.id, m.type) for m in msg.markers]


def test_truncated_or_foreign_bytes_raise_message_error_only():
    data = serialize_message(om.encode(_obstacles(3), STAMP, "odom"))
    for cut in range(0, len(data) - 1, 7):
        with pytest.raises(MessageError):
            decode_cdr(data[:cut])
    with pytest.raises(MessageError, match="little-endian"):
        decode_cdr(b"\x00\x00" + data[2:])
    huge = bytearray(data)
    huge[4:8] = (2**31).to_bytes(4, "little")        # 2^31 markers claimed
    with pytest.raises(MessageError):
        decode_cdr(bytes(huge))
    rng = np.random.default_rng(1)
    for _ in range(300):   # flipped bytes: a reading, or one MessageError, never another error
        bad = bytearray(data)
        for i in rng.integers(4, len(bad), 3):
            bad[i] = int(rng.integers(0, 256))
        try:
            decode_cdr(bytes(bad))
        except MessageError:
            pass
