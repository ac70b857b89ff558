"""The obstacle picture at one sim instant: scripted obstacles, noise, estimation, tracked robots.

Pure (numpy). :class:`ObstacleWorld` is the core of ``obstacles_node``: the node converts
messages and calls :meth:`ObstacleWorld.add_track_sample` and :meth:`ObstacleWorld.snapshot`.

Ids: scripted obstacle ``i`` of the scenario has id ``i``; tracked robot ``j`` (the j-th
odometry topic) has id ``tracked_id_offset + j``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ballbot_msgs_py.config import require
from ballbot_obstacles.prediction import EstimatorConfig, SlidingWindowEstimator


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Settings of :class:`ObstacleWorld`.

    Attributes
    ----------
    position_noise_std : float
        Std of the Gaussian noise added to each axis of scripted obstacle positions [m], >= 0.
    noise_seed : int
        Seed; the noise at sim time t depends only on (seed, t), so runs are reproducible.
    use_estimator : bool
        Broadcast least-squares estimates (position and velocity over the window) instead of the
        (noisy) position and the true velocity / the odometry twist.
    estimator : EstimatorConfig
    tracked_timeout : float
        A tracked robot whose latest odometry is older than this is dropped [s], > 0.
    tracked_id_offset : int
        Id of the first tracked robot, >= 0.
    tracked_velocity_scale : float
        Factor in [0, 1] on the broadcast velocity of tracked robots (positions are still
        extrapolated with the full odometry velocity to the broadcast instant). 1: a robot is a
        constant-velocity obstacle. 0: a static obstacle at its latest position, re-sent every
        step; for mutually avoiding robots this avoids the feedback in which each one predicts
        the other's evasive velocity and swerves harder in turn.
    """

    position_noise_std: float = 0.0
    noise_seed: int = 0
    use_estimator: bool = False
    estimator: EstimatorConfig = EstimatorConfig()
    tracked_timeout: float = 1.0
    tracked_id_offset: int = 1000
    tracked_velocity_scale: float = 1.0

    def __post_init__(self):
        require(self.position_noise_std >= 0.0, "position_noise_std",
                f"must be >= 0 m, got {self.position_noise_std}")
        require(self.noise_seed >= 0, "noise_seed", f"must be >= 0, got {self.noise_seed}")
        require(self.tracked_timeout > 0.0, "tracked_timeout",
                f"must be > 0 s, got {self.tracked_timeout}")
        require(self.tracked_id_offset >= 0, "tracked_id_offset",
                f"must be >= 0, got {self.tracked_id_offset}")
        require(0.0 <= self.tracked_velocity_scale <= 1.0, "tracked_velocity_scale",
                f"must be in [0, 1], got {self.tracked_velocity_scale}")


@dataclasses.dataclass(frozen=True)
class Snapshot:
    """The obstacles at one instant (arrays ordered by id).

    Attributes
    ----------
    stamp_ns : int
    ids : numpy.ndarray, shape (M,), int
    positions : numpy.ndarray, shape (M, 2)  [m], centres at ``stamp_ns``
    velocities : numpy.ndarray, shape (M, 2)  [m/s]
    radii : numpy.ndarray, shape (M,)  [m]
    deleted_ids : tuple of int
        Ids present in the previous snapshot and absent now.
    warming_up : int
        Obstacles whose estimator has fewer than two samples (velocity from fallback).
    """

    stamp_ns: int
    ids: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    radii: np.ndarray
    deleted_ids: tuple[int, ...]
    warming_up: int


def rotate_by_quaternion(q_xyzw, v) -> np.ndarray:
    """Rotate 3-vector ``v`` by the unit quaternion ``q = (x, y, z, w)``; returns (3,)."""
    x, y, z, w = (float(c) for c in q_xyzw)
    u = np.array([x, y, z])
    v = np.asarray(v, dtype=float)
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


class _Track:
    def __init__(self, estimator_config: EstimatorConfig):
        self.stamp_ns: int | None = None
        self.position = np.zeros(2)
        self.velocity = np.zeros(2)
        self.estimator = SlidingWindowEstimator(1, estimator_config)


class ObstacleWorld:
    """Scripted obstacles moving ``p0 + v t`` plus robots tracked from odometry.

    Parameters
    ----------
    positions, velocities : array_like, shape (M, 2)
        Scripted obstacles at t = 0 [m] and their velocities [m/s].
    radii : array_like, shape (M,)
        Their radii [m].
    tracked_radii : sequence of float
        One radius [m] per tracked robot.
    config : WorldConfig
    """

    def __init__(self, positions, velocities, radii, tracked_radii=(), config=WorldConfig()):
        self.config = config
        self.p0 = np.asarray(positions, dtype=float).reshape(-1, 2)
        self.v = np.asarray(velocities, dtype=float).reshape(-1, 2)
        self.radii = np.asarray(radii, dtype=float).reshape(-1)
        m = self.p0.shape[0]
        if m >= config.tracked_id_offset and len(tracked_radii):
            raise ValueError(f"tracked_id_offset {config.tracked_id_offset} must exceed the "
                             f"number of scenario obstacles ({m})")
        self.tracked_radii = np.asarray(tracked_radii, dtype=float).reshape(-1)
        self._estimator = SlidingWindowEstimator(m, config.estimator)
        self._tracks = [_Track(config.estimator) for _ in self.tracked_radii]
        self._previous_ids: set[int] = set()

    def reset(self) -> None:
        """Forget estimator windows and tracks (sim time jumped back)."""
        self._estimator.clear()
        for track in self._tracks:
            track.__init__(self.config.estimator)
        self._previous_ids = set()

    def true_positions(self, t_ns: int) -> np.ndarray:
        """Scripted obstacle centres at ``t_ns`` [ns], shape (M, 2) [m], without noise."""
        return self.p0 + self.v * (int(t_ns) * 1e-9)

    def add_track_sample(self, index: int, stamp_ns: int, position, velocity) -> bool:
        """Record odometry of tracked robot ``index``: centre (2,) [m], velocity (2,) [m/s].

        Returns False (and ignores the sample) if a value is not finite or the stamp is older
        than the latest one.
        """
        p = np.asarray(position, dtype=float).reshape(2)
        v = np.asarray(velocity, dtype=float).reshape(2)
        track = self._tracks[index]
        if not (np.isfinite(p).all() and np.isfinite(v).all()):
            return False
        if track.stamp_ns is not None and stamp_ns < track.stamp_ns:
            return False
        track.stamp_ns, track.position, track.velocity = int(stamp_ns), p, v
        track.estimator.add(stamp_ns * 1e-9, p[None])
        return True

    def snapshot(self, t_ns: int) -> Snapshot:
        """The obstacle picture at sim time ``t_ns`` [ns]; call once per broadcast instant."""
        t_ns = int(t_ns)
        t = t_ns * 1e-9
        cfg = self.config
        m = self.p0.shape[0]
        pos = self.true_positions(t_ns)
        vel = self.v.copy()
        warming = 0
        if cfg.position_noise_std > 0.0 and m:
            rng = np.random.default_rng([cfg.noise_seed, t_ns])
            pos = pos + rng.normal(0.0, cfg.position_noise_std, size=pos.shape)
        if cfg.use_estimator and m:
            self._estimator.add(t, pos)
            fit = self._estimator.estimate(t_ref=t)
            if fit is None:
                vel = np.zeros_like(vel)
                warming += m
            else:
                pos, vel = fit.position, fit.velocity
        ids = list(range(m))
        timeout_ns = int(round(cfg.tracked_timeout * 1e9))
        t_pos, t_vel, t_rad = [], [], []
        for j, track in enumerate(self._tracks):
            if track.stamp_ns is None or abs(t_ns - track.stamp_ns) > timeout_ns:
                continue
            fit = track.estimator.estimate(t_ref=t) if cfg.use_estimator else None
            if fit is not None:
                t_pos.append(fit.position[0])
                t_vel.append(fit.velocity[0] * cfg.tracked_velocity_scale)
            else:
                warming += int(cfg.use_estimator)
                t_pos.append(track.position + track.velocity * ((t_ns - track.stamp_ns) * 1e-9))
                t_vel.append(track.velocity * cfg.tracked_velocity_scale)
            t_rad.append(self.tracked_radii[j])
            ids.append(cfg.tracked_id_offset + j)
        if t_pos:
            pos = np.vstack([pos, np.array(t_pos)])
            vel = np.vstack([vel, np.array(t_vel)])
            radii = np.concatenate([self.radii, np.array(t_rad)])
        else:
            radii = self.radii
        current = set(ids)
        deleted = tuple(sorted(self._previous_ids - current))
        self._previous_ids = current
        return Snapshot(t_ns, np.array(ids, dtype=np.int64), pos, vel, radii, deleted, warming)

    def snapshot_is_finite(self, snap: Snapshot) -> bool:
        """True when every broadcast number is finite (guards the publisher)."""
        return bool(np.isfinite(snap.positions).all() and np.isfinite(snap.velocities).all()
                    and all(math.isfinite(r) for r in snap.radii))
