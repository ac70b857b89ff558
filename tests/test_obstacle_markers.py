"""The MarkerArray convention: round trips, rejections, and the fast template encoder."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("visualization_msgs")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from ballbot_msgs_py import obstacle_markers as om  # noqa: E402
from ballbot_obstacles.fast_markers import TemplateEncoder  # noqa: E402

STAMP = 12_340_000_000


def _obstacles(n=5, seed=0):
    rng = np.random.default_rng(seed)
    return [om.ObstacleEstimate(i * 3, rng.uniform(-5, 5, 2), rng.uniform(-1, 1, 2) * (i % 2),
                                rng.uniform(0.1, 1.0), STAMP) for i in range(n)]


def _same(a, b):
    assert [o.id for o in a] == [o.id for o in b]
    for x, y in zip(a, b):
        np.testing.assert_allclose(x.position, y.position, rtol=0, atol=1e-12)
        np.testing.assert_allclose(x.velocity, y.velocity, rtol=0, atol=1e-12)
        assert x.radius == y.radius and x.stamp_ns == y.stamp_ns


def test_encode_then_decode_gives_the_same_obstacles_through_the_wire():
    obs = _obstacles()
    msg = om.encode(obs, STAMP, "odom", horizon=2.0, deleted_ids=[99])
    wire = deserialize_message(serialize_message(msg), MarkerArray)
    decoded, rejected = om.decode(wire, frame_id="odom")
    assert rejected == []
    _same(decoded, obs)
    by_key = {(m.ns, m.id): m for m in msg.markers if m.action == Marker.ADD}
    line = by_key[(om.NS_PREDICTIONS, obs[1].id)]
    assert len(line.points) == 11
    end = obs[1].position + obs[1].velocity * 2.0
    assert math.isclose(line.points[-1].x, end[0]) and math.isclose(line.points[-1].y, end[1])
    deletes = [(m.ns, m.id) for m in msg.markers if m.action == Marker.DELETE]
    assert sorted(deletes) == sorted((ns, 99) for ns in om.NAMESPACES)


def _tamper(msg, ns, oid, fn):
    for m in msg.markers:
        if m.ns == ns and m.id == oid:
            fn(m)


@pytest.mark.parametrize("ns, change, reason", [
    (om.NS_OBSTACLES, lambda m: setattr(m.pose.position, "x", math.nan), "non-finite"),
    (om.NS_OBSTACLES, lambda m: (setattr(m.scale, "x", -0.2), setattr(m.scale, "y", -0.2)),
     "radius"),
    (om.NS_OBSTACLES, lambda m: (setattr(m.scale, "x", 0.0), setattr(m.scale, "y", 0.0)), "radius"),
    (om.NS_VELOCITIES, lambda m: setattr(m.points[1], "y", math.inf), "non-finite"),
    (om.NS_VELOCITIES, lambda m: setattr(m, "points", m.points[:1]), "points"),
    (om.NS_VELOCITIES, lambda m: setattr(m, "ns", "other"), "missing velocity arrow"),
    (om.NS_VELOCITIES, lambda m: setattr(m.points[0], "x", m.points[0].x + 1), "start"),
])
def test_malformed_obstacles_are_rejected_and_the_rest_kept(ns, change, reason):
    obs = _obstacles()
    msg = om.encode(obs, STAMP)
    _tamper(msg, ns, obs[2].id, change)
    decoded, rejected = om.decode(msg)
    assert [r.id for r in rejected] == [obs[2].id] and reason in rejected[0].reason
    _same(decoded, [o for o in obs if o.id != obs[2].id])


def test_wrong_frame_is_rejected():
    decoded, rejected = om.decode(om.encode(_obstacles(2), STAMP, "map"), frame_id="odom")
    assert decoded == [] and len(rejected) == 2


@pytest.mark.parametrize("n", [0, 1, 7, 200])
def test_template_encoder_bytes_decode_to_the_reference_message(n):
    enc = TemplateEncoder("odom", 1.5, 6, 0.2)
    for seed in range(3):   # one layout, several value sets
        obs = _obstacles(n, seed)
        ids = [o.id for o in obs]
        args = (ids, np.array([o.position for o in obs]).reshape(n, 2),
                np.array([o.velocity for o in obs]).reshape(n, 2), [o.radius for o in obs])
        stamp = STAMP + seed * 20_000_000
        fast = deserialize_message(enc.encode_bytes(*args, stamp, deleted_ids=[5000]), MarkerArray)
        ref = om.encode([om.ObstacleEstimate(o.id, o.position, o.velocity, o.radius, stamp)
                         for o in obs], stamp, "odom", 1.5, prediction_points=6, height=0.2,
                        deleted_ids=[5000])
        assert fast == deserialize_message(serialize_message(ref), MarkerArray)  # float32 colours
    assert enc.templates_built == 1
