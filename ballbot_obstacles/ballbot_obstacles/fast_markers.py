"""Serialized obstacle MarkerArrays at 50 Hz with hundreds of obstacles, by patching a template.

Building 600 Marker objects in Python and serializing them costs ~60 ms for 200 obstacles, far
over a 20 ms period. The message layout only changes when the *set* of obstacle ids changes, so
:class:`TemplateEncoder` serializes the message once with sentinel values (through the reference
:func:`ballbot_msgs_py.obstacle_markers.encode` and rclpy's serializer), finds where each
sentinel landed, checks the result against a fresh reference encoding with random values, and
from then on writes positions, velocities, radii, colours and stamps straight into the bytes with
numpy. The bytes are published with ``Publisher.publish(bytes)``; they deserialize to exactly
the message ``encode(...)`` builds for the same obstacles (tested; only CDR padding bytes, which
the serializer leaves undefined, may differ).
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import MarkerArray

from ballbot_msgs_py import obstacle_markers as om
from ballbot_msgs_py.stamps import split_ns

_SEC = 0x5EC0DE01
_NSEC = 987_654_321


class _Template:
    """One serialized layout: bytes plus where each value goes."""

    def __init__(self, data: bytes, n: int, n_points: int):
        self.size = len(data)
        padded = len(data) + (-len(data)) % 8 + 8
        self.buf = np.zeros(padded, dtype=np.uint8)
        self.buf[:len(data)] = np.frombuffer(data, dtype=np.uint8)
        self.n = n
        self.n_points = n_points
        self.f64_slots: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (view, dst, src)
        self.color_slots: tuple[np.ndarray, np.ndarray] | None = None          # (f32 idx, obstacle)
        self.stamp_slots = np.zeros(0, dtype=np.int64)

    def views(self):
        b = self.buf
        return (b[0:len(b) - 8].view(np.float64), b[4:len(b) - 4].view(np.float64))


class TemplateEncoder:
    """Encode obstacles to serialized MarkerArray bytes, fast.

    Parameters
    ----------
    frame_id, horizon, prediction_points, height
        As for :func:`ballbot_msgs_py.obstacle_markers.encode`.
    cache_size : int
        Number of layouts (sets of ids and deletions) kept.
    """

    def __init__(self, frame_id: str = "odom", horizon: float = 2.0, prediction_points: int = 11,
                 height: float = 0.1, cache_size: int = 4):
        self.frame_id = frame_id
        self.horizon = float(horizon)
        self.prediction_points = max(int(prediction_points), 2)
        self.height = float(height)
        self.taus = np.linspace(0.0, self.horizon, self.prediction_points)
        self._cache: OrderedDict[tuple, _Template] = OrderedDict()
        self._cache_size = cache_size
        self.templates_built = 0

    # -- values written into the template -------------------------------------------------
    def _values(self, pos: np.ndarray, vel: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Per obstacle: x, y, x+vx, y+vy, x+vx*tau (P), y+vy*tau (P), diameter -> (M, 5+2P)."""
        x, y, vx, vy = pos[:, 0:1], pos[:, 1:2], vel[:, 0:1], vel[:, 1:2]
        return np.hstack([x, y, x + vx, y + vy, x + vx * self.taus, y + vy * self.taus,
                          2.0 * radii[:, None]])

    def _reference(self, ids, pos, vel, radii, stamp_ns, deleted) -> bytes:
        obs = [om.ObstacleEstimate(i, p, v, r, stamp_ns) for i, p, v, r in zip(ids, pos, vel, radii)]
        return serialize_message(om.encode(obs, stamp_ns, self.frame_id, self.horizon,
                                           prediction_points=self.prediction_points,
                                           height=self.height, deleted_ids=deleted))

    def _build(self, ids: tuple[int, ...], deleted: tuple[int, ...]) -> _Template:
        m = len(ids)
        k = np.arange(m, dtype=float)
        pos = np.stack([1000.0 + 7.123 * k + 1.234567e-4, -1000.0 - 7.123 * k - 1.234567e-4], 1)
        vel = np.stack([1e-3 * (k + 1) + 1.1e-7, 2e-3 * (k + 1) + 1.3e-7], 1)
        radii = 0.5 * (9e6 + k + 0.5)
        stamp = _SEC * 1_000_000_000 + _NSEC
        data = self._reference(ids, pos, vel, radii, stamp, deleted)
        tpl = _Template(data, m, self.prediction_points)
        values = self._values(pos, vel, radii).ravel()
        order = np.argsort(values)
        sorted_vals = values[order]
        for view in tpl.views():
            idx = np.searchsorted(sorted_vals, view)
            idx = np.clip(idx, 0, sorted_vals.size - 1) if sorted_vals.size else idx
            hit = (sorted_vals[idx] == view) if sorted_vals.size else np.zeros(view.size, bool)
            dst = np.nonzero(hit)[0]
            tpl.f64_slots.append((dst, order[idx[dst]]))
        f32 = tpl.buf[:len(tpl.buf) - 8].view(np.float32)
        moving = np.array(om._MOVING_COLOR, dtype=np.float32)
        cand = np.nonzero((f32[:-3] == moving[0]) & (f32[1:-2] == moving[1])
                          & (f32[2:-1] == moving[2]) & (f32[3:] == moving[3]))[0]
        tpl.color_slots = cand
        u32 = tpl.buf[:len(tpl.buf) - 8].view(np.uint32)
        tpl.stamp_slots = np.nonzero((u32[:-1] == _SEC) & (u32[1:] == _NSEC))[0]
        if cand.size != m or tpl.stamp_slots.size != 3 * (m + len(deleted)):
            raise RuntimeError("marker template: sentinel search failed")
        # verify against the reference encoder with random values, incl. some static obstacles
        rng = np.random.default_rng(len(ids))
        pos2 = rng.uniform(-50, 50, (m, 2))
        vel2 = rng.uniform(-1, 1, (m, 2))
        vel2[::3] = 0.0
        radii2 = rng.uniform(0.05, 2.0, m)
        stamp2 = 123_456_789_012
        got = self._patch(tpl, pos2, vel2, radii2, stamp2)
        want = self._reference(ids, pos2, vel2, radii2, stamp2, deleted)
        if deserialize_message(got, MarkerArray) != deserialize_message(want, MarkerArray):
            raise RuntimeError("marker template: patched bytes differ from the reference encoding")
        self.templates_built += 1
        return tpl

    def _patch(self, tpl: _Template, pos, vel, radii, stamp_ns: int) -> bytes:
        values = self._values(pos, vel, radii).ravel()
        for view, (dst, src) in zip(tpl.views(), tpl.f64_slots):
            view[dst] = values[src]
        f32 = tpl.buf[:len(tpl.buf) - 8].view(np.float32)
        moving = np.any(vel != 0.0, axis=1)
        colors = np.where(moving[:, None], np.array(om._MOVING_COLOR, dtype=np.float32),
                          np.array(om._STATIC_COLOR, dtype=np.float32)).astype(np.float32)
        for j in range(4):
            f32[tpl.color_slots + j] = colors[:, j]
        u32 = tpl.buf[:len(tpl.buf) - 8].view(np.uint32)
        sec, nsec = split_ns(stamp_ns)
        u32[tpl.stamp_slots] = sec
        u32[tpl.stamp_slots + 1] = nsec
        return tpl.buf[:tpl.size].tobytes()

    def encode_bytes(self, ids, positions, velocities, radii, stamp_ns: int,
                     deleted_ids=()) -> bytes:
        """Serialized MarkerArray for obstacles ``ids`` (M,) with centres (M, 2) [m] at
        ``stamp_ns``, velocities (M, 2) [m/s] and radii (M,) [m]; deserializes to ``encode(...)``."""
        ids = tuple(int(i) for i in ids)
        deleted = tuple(int(i) for i in deleted_ids)
        key = (ids, deleted)
        tpl = self._cache.get(key)
        if tpl is None:
            tpl = self._build(ids, deleted)
            self._cache[key] = tpl
            if len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        pos = np.asarray(positions, dtype=float).reshape(len(ids), 2)
        vel = np.asarray(velocities, dtype=float).reshape(len(ids), 2)
        rad = np.asarray(radii, dtype=float).reshape(len(ids))
        return self._patch(tpl, pos, vel, rad, stamp_ns)
