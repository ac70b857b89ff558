"""Reference trajectories for the NMPC: sample ``x_r`` (positions and velocities) over the horizon.

Pure (numpy). A reference source is anything with ``sample(times) -> (K, 10)`` returning the
reference state ``[q_r, q_r_dot]`` at sim times ``times`` [s]; the NMPC only uses that method,
so other sources (goal poses, cmd_vel: :mod:`~ballbot_control.reference.sources`) plug in beside :class:`TimedPath` and
:class:`HoldPosition`.

Conventions: tilts are referenced to 0 (upright); the yaw reference is ``yaw`` (0 by default, or
a held value); planar velocities follow the path slope.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from ballbot_sim.dynamics import N_X


class ReferenceSource(Protocol):
    """What the controller needs from a reference."""

    def sample(self, times: np.ndarray) -> np.ndarray:
        """Reference states at ``times`` [s], shape (K, 10)."""


def _states(xy: np.ndarray, vxy: np.ndarray, yaw: float) -> np.ndarray:
    out = np.zeros((xy.shape[0], N_X))
    out[:, 0:2] = xy
    out[:, 4] = yaw
    out[:, 5:7] = vxy
    return out


class TimedPath:
    """A piecewise-linear path through ``points`` reached at ``times``; holds the last point.

    Parameters
    ----------
    times : array_like, shape (K,)
        Strictly increasing times [s] (sim time) at which to be at each point; K >= 1.
    points : array_like, shape (K, 2)
        Positions [m].
    yaw : float
        Yaw reference [rad].

    Before ``times[0]`` the first point is held; after ``times[-1]`` the last one. The velocity
    reference is the slope of the active segment (0 while holding).
    """

    def __init__(self, times, points, yaw: float = 0.0):
        t = np.asarray(times, dtype=float).reshape(-1)
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if t.size == 0 or t.size != p.shape[0]:
            raise ValueError(f"times ({t.size}) and points ({p.shape[0]}) must be equal and >= 1")
        if not (np.isfinite(t).all() and np.isfinite(p).all() and np.isfinite(yaw)):
            raise ValueError("times, points and yaw must be finite")
        if np.any(np.diff(t) <= 0.0):
            raise ValueError("times must be strictly increasing")
        self._set(t, p, float(yaw))

    def _set(self, t: np.ndarray, p: np.ndarray, yaw: float) -> None:
        self.times = t
        self.points = p
        self.yaw = yaw
        if t.size > 1:
            self._steps = np.diff(p, axis=0)
            self._durations = np.diff(t)
            self._slopes = self._steps / self._durations[:, None]
        else:
            self._slopes = np.zeros((0, 2))

    def shifted(self, delay: float) -> "TimedPath":
        """This path ``delay`` [s] later (finite), without validating the points again."""
        if not math.isfinite(delay):
            raise ValueError(f"delay must be finite, got {delay}")
        out = TimedPath.__new__(TimedPath)
        out._set(self.times + delay, self.points, self.yaw)
        return out

    def positions(self, times) -> np.ndarray:
        """Path positions at ``times`` [s], shape (K, 2) [m]."""
        s = np.atleast_1d(np.asarray(times, dtype=float))
        return np.stack([np.interp(s, self.times, self.points[:, 0]),
                         np.interp(s, self.times, self.points[:, 1])], axis=1)

    def velocities(self, times) -> np.ndarray:
        """Path slope at ``times`` [s], shape (K, 2) [m/s]; 0 outside [times[0], times[-1])."""
        s = np.atleast_1d(np.asarray(times, dtype=float))
        out = np.zeros((s.size, 2))
        if self.times.size < 2:
            return out
        inside = (s >= self.times[0]) & (s < self.times[-1])
        i = np.clip(np.searchsorted(self.times, s, side="right") - 1, 0, self._slopes.shape[0] - 1)
        out[inside] = self._slopes[i[inside]]
        return out

    def sample(self, times) -> np.ndarray:
        """Reference states ``[x, y, 0, 0, yaw, vx, vy, 0, 0, 0]`` at ``times``, (K, 10).

        :meth:`positions` and :meth:`velocities` in one search of the segments: the controller
        samples every step, between the estimate and the command (40 us the two-call way).
        """
        s = np.asarray(times, dtype=float).reshape(-1)
        out = np.zeros((s.size, N_X))
        out[:, 4] = self.yaw
        t = self.times
        if t.size < 2:
            out[:, 0:2] = self.points[0]
            return out
        i = np.searchsorted(t, s, side="right") - 1        # -1 before the start
        j = np.minimum(np.maximum(i, 0), t.size - 2)       # the segment, clipped
        frac = np.minimum(np.maximum((s - t[j]) / self._durations[j], 0.0), 1.0)
        out[:, 0:2] = self.points[j] + frac[:, None] * self._steps[j]
        inside = ((i >= 0) & (i < t.size - 1))[:, None]
        out[:, 5:7] = np.where(inside, self._slopes[j], 0.0)
        return out

    @property
    def end_time(self) -> float:
        """Time of the last point [s]."""
        return float(self.times[-1])


class HoldPosition:
    """Balance in place at ``position`` [m] with yaw ``yaw`` [rad] (used until a plan arrives)."""

    def __init__(self, position, yaw: float = 0.0):
        self.position = np.asarray(position, dtype=float).reshape(2)
        self.yaw = float(yaw)

    def sample(self, times) -> np.ndarray:
        """Constant reference state, (K, 10)."""
        k = np.atleast_1d(np.asarray(times, dtype=float)).size
        return _states(np.repeat(self.position[None, :], k, axis=0), np.zeros((k, 2)), self.yaw)


class BrakingReference:
    """Brake from ``position``/``velocity`` at ``t0`` to rest at ``deceleration``, then hold.

    The one braking profile of the controller: a stale velocity command, a lost obstacle picture
    and an expired path all stop along it. The reference decelerates uniformly along its
    velocity; its speed falls linearly to zero at ``t0 + stop_duration`` (no jump back to a
    point already passed), where it rests at :attr:`rest_position`.

    Parameters
    ----------
    position, velocity : array_like, shape (2,)
        Reference position [m] and velocity [m/s] at ``t0``.
    t0 : float
        Start of the braking [s] (sim time).
    deceleration : float
        Braking deceleration [m/s^2], > 0.
    yaw : float
        Yaw reference [rad], held.
    rest : array_like, shape (2,), optional
        Where to come to rest [m]; default the braking point ``position + velocity *
        stop_duration / 2``. Another point (a hold point moved clear of obstacles) is reached
        along the same time profile, scaled to the displacement; the stop then lasts at least
        the rest-to-rest time ``2 sqrt(|rest - position| / deceleration)``.
    """

    def __init__(self, position, velocity, t0: float, deceleration: float, yaw: float = 0.0,
                 rest=None):
        if not deceleration > 0.0:
            raise ValueError(f"deceleration must be > 0 m/s^2, got {deceleration}")
        self.position = np.asarray(position, dtype=float).reshape(2)
        self.velocity = np.asarray(velocity, dtype=float).reshape(2)
        self.t0, self.yaw = float(t0), float(yaw)
        braking = float(np.linalg.norm(self.velocity)) / float(deceleration)
        self.braking_point = self.position + 0.5 * braking * self.velocity
        target = self.braking_point if rest is None else np.asarray(rest, dtype=float).reshape(2)
        self._shift = target - self.position
        if rest is not None:
            braking = max(braking, 2.0 * math.sqrt(float(np.linalg.norm(self._shift))
                                                   / float(deceleration)))
        self.stop_duration = braking

    @staticmethod
    def stopping_distance(speed: float, deceleration: float) -> float:
        """Distance [m] to rest from ``speed`` [m/s] at ``deceleration`` [m/s^2]."""
        return 0.5 * speed * speed / deceleration

    @property
    def rest_position(self) -> np.ndarray:
        """Where the reference comes to rest [m], (2,)."""
        return self.position + self._shift

    def sample(self, times) -> np.ndarray:
        """Reference states (K, 10) at ``times`` [s]; velocities are the profile's slope."""
        t = np.atleast_1d(np.asarray(times, dtype=float))
        td = self.stop_duration
        if td > 0.0:
            tau = np.clip(t - self.t0, 0.0, td)
            frac = (2.0 * tau - tau ** 2 / td) / td          # 0 -> 1, slope 2/td -> 0
            rate = np.where(t - self.t0 < td, 2.0 * (1.0 - tau / td) / td, 0.0)
        else:
            frac, rate = np.ones_like(t), np.zeros_like(t)
        return _states(self.position + frac[:, None] * self._shift,
                       rate[:, None] * self._shift, self.yaw)


def delayed(path: TimedPath, delay: float) -> TimedPath:
    """``path`` with every time ``delay`` [s] later (the same object when ``delay`` is 0)."""
    if delay == 0.0:
        return path
    return path.shifted(delay)


def from_waypoints(waypoints, speed: float, start_time: float = 0.0,
                   yaw: float = 0.0) -> TimedPath:
    """A :class:`TimedPath` following ``waypoints`` (K, 2) at constant ``speed`` [m/s] from
    ``start_time`` [s] (the scenario-file reference)."""
    w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    if not speed > 0.0:
        raise ValueError(f"speed must be > 0, got {speed}")
    seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
    keep = np.concatenate(([True], seg > 0.0))
    w = w[keep]
    if w.shape[0] == 1:
        return TimedPath([start_time], w, yaw)
    arc = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(w, axis=0), axis=1))))
    return TimedPath(start_time + arc / speed, w, yaw)
