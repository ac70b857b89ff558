"""Constant-velocity obstacle prediction and a sliding-window least-squares velocity estimator.

Pure (numpy only). Times are in seconds of sim time, positions in metres, velocities in m/s.

Prediction
    ``c(t) = c + v (t - stamp)``: an obstacle seen at centre ``c`` with velocity ``v`` at
    ``stamp`` is expected at ``c(t)`` (eq. 25 of the paper uses this over the NMPC horizon).

Estimation
    Obstacles that are only observed, never told, get their velocity from a least-squares fit
    ``p(t) = a + v (t - t_bar)`` over a sliding window of stamped positions, independently per
    axis. With i.i.d. position noise of standard deviation ``sigma`` per axis the estimate is
    unbiased and ``Var(v) = sigma^2 / S_tt`` with ``S_tt = sum_i (t_i - t_bar)^2``; uneven and
    dropped samples only change ``S_tt``, which is why the standard error is reported.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ballbot_msgs_py.config import require


def predict_positions(centres: np.ndarray, velocities: np.ndarray, stamp: float,
                      times: np.ndarray | float) -> np.ndarray:
    """Constant-velocity prediction ``c + v (t - stamp)`` for every obstacle and time.

    Parameters
    ----------
    centres : array_like, shape (M, 2)
        Obstacle centres at ``stamp`` [m].
    velocities : array_like, shape (M, 2)
        Obstacle velocities [m/s].
    stamp : float
        Time at which ``centres`` hold [s].
    times : array_like, shape (K,) or scalar
        Times to predict at [s].

    Returns
    -------
    numpy.ndarray, shape (M, K, 2)
        Predicted centres; ``out[i, j]`` is obstacle ``i`` at ``times[j]``. A scalar ``times``
        gives shape (M, 1, 2).
    """
    c = np.asarray(centres, dtype=float).reshape(-1, 2)
    v = np.asarray(velocities, dtype=float).reshape(-1, 2)
    if c.shape != v.shape:
        raise ValueError(f"centres {c.shape} and velocities {v.shape} differ in shape")
    dt = np.atleast_1d(np.asarray(times, dtype=float)) - float(stamp)
    return c[:, None, :] + v[:, None, :] * dt[None, :, None]


@dataclasses.dataclass(frozen=True)
class VelocityFit:
    """Result of a constant-velocity least-squares fit for M obstacles.

    Attributes
    ----------
    t_ref : float
        Time at which ``position`` holds [s] (the time asked for, by default the latest sample).
    position : numpy.ndarray, shape (M, 2)
        Fitted centre at ``t_ref`` [m].
    velocity : numpy.ndarray, shape (M, 2)
        Fitted velocity [m/s].
    velocity_std_error : numpy.ndarray, shape (M,)
        Standard error of each velocity component [m/s] (same for x and y).
    position_std_error : numpy.ndarray, shape (M,)
        Standard error of each component of ``position`` [m].
    velocity_covariance : numpy.ndarray, shape (M, 2, 2)
        Covariance of ``velocity``: ``se^2 * I`` (axes independent, equal noise).
    sigma : numpy.ndarray, shape (M,)
        Noise standard deviation used [m]: the given one, or the residual estimate.
    n_samples : int
        Samples in the fit.
    s_tt : float
        ``sum (t_i - t_bar)^2`` [s^2], the design-matrix term behind the standard errors.
    """

    t_ref: float
    position: np.ndarray
    velocity: np.ndarray
    velocity_std_error: np.ndarray
    position_std_error: np.ndarray
    velocity_covariance: np.ndarray
    sigma: np.ndarray
    n_samples: int
    s_tt: float


def fit_constant_velocity(times: np.ndarray, positions: np.ndarray, sigma: float | None = None,
                          t_ref: float | None = None) -> VelocityFit:
    """Least-squares fit of ``p = a + v (t - t_bar)`` per obstacle and axis.

    Parameters
    ----------
    times : array_like, shape (N,)
        Sample times [s], N >= 2, not all equal (any order, any spacing).
    positions : array_like, shape (M, N, 2) or (N, 2)
        Observed centres [m]; (N, 2) is treated as M = 1.
    sigma : float, optional
        Known noise standard deviation per axis [m]. If omitted it is estimated from the
        residuals, pooled over both axes (needs N >= 3; with N = 2 it is 0).
    t_ref : float, optional
        Time at which to report the position [s]; defaults to the latest sample time.

    Returns
    -------
    VelocityFit
    """
    t = np.asarray(times, dtype=float).reshape(-1)
    p = np.asarray(positions, dtype=float)
    if p.ndim == 2:
        p = p[None]
    if p.ndim != 3 or p.shape[1:] != (t.size, 2):
        raise ValueError(f"positions must be (M, {t.size}, 2), got {np.shape(positions)}")
    n = t.size
    if n < 2:
        raise ValueError("a velocity fit needs at least two samples")
    t_bar = float(t.mean())
    dt = t - t_bar
    s_tt = float(dt @ dt)
    if not s_tt > 0.0:
        raise ValueError("a velocity fit needs samples at two different times")
    p_bar = p.mean(axis=1)                                   # (M, 2)
    velocity = np.einsum("n,mnk->mk", dt, p - p_bar[:, None, :]) / s_tt
    t_ref = float(t.max()) if t_ref is None else float(t_ref)
    position = p_bar + velocity * (t_ref - t_bar)
    if sigma is None:
        residual = p - p_bar[:, None, :] - velocity[:, None, :] * dt[None, :, None]
        dof = 2 * (n - 2)
        sig = np.sqrt(np.sum(residual ** 2, axis=(1, 2)) / dof) if dof > 0 else np.zeros(p.shape[0])
    else:
        sig = np.full(p.shape[0], float(sigma))
    v_se = sig / math.sqrt(s_tt)
    p_se = sig * math.sqrt(1.0 / n + (t_ref - t_bar) ** 2 / s_tt)
    cov = (v_se ** 2)[:, None, None] * np.eye(2)[None]
    return VelocityFit(t_ref, position, velocity, v_se, p_se, cov, sig, n, s_tt)


@dataclasses.dataclass(frozen=True)
class EstimatorConfig:
    """Sliding-window estimator settings.

    Attributes
    ----------
    window : float
        Keep samples no older than ``window`` seconds before the latest one [s], > 0.
    max_samples : int
        Keep at most this many samples (the newest), >= 2.
    sigma : float
        Known position noise per axis [m]; 0 means estimate it from the residuals.
    """

    window: float = 1.0
    max_samples: int = 50
    sigma: float = 0.0

    def __post_init__(self):
        require(self.window > 0.0, "window", f"must be > 0 s, got {self.window}")
        require(self.max_samples >= 2, "max_samples", f"must be >= 2, got {self.max_samples}")
        require(self.sigma >= 0.0, "sigma", f"must be >= 0 m, got {self.sigma}")


class SlidingWindowEstimator:
    """Velocity of M jointly observed obstacles from a window of stamped positions.

    Samples arrive as ``add(t, positions (M, 2))``; a dropped sample is simply never added, so
    uneven spacing needs no special case. Samples that are not newer than the latest one, or that
    are not finite, are refused (``add`` returns False).

    Parameters
    ----------
    n_obstacles : int
        M, the number of obstacles observed together.
    config : EstimatorConfig
    """

    def __init__(self, n_obstacles: int, config: EstimatorConfig = EstimatorConfig()):
        self.config = config
        self.n_obstacles = int(n_obstacles)
        cap = config.max_samples
        self._t = np.zeros(cap)
        self._p = np.zeros((self.n_obstacles, cap, 2))
        self._start = 0     # index of the oldest kept sample in the ring
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def clear(self) -> None:
        """Forget all samples (e.g. after sim time jumped back)."""
        self._start = 0
        self._count = 0

    @property
    def latest_time(self) -> float | None:
        """Time of the newest sample [s], or None when empty."""
        if self._count == 0:
            return None
        return float(self._t[(self._start + self._count - 1) % self.config.max_samples])

    def add(self, t: float, positions: np.ndarray) -> bool:
        """Add one sample at time ``t`` [s] of centres ``positions`` (M, 2) [m]."""
        p = np.asarray(positions, dtype=float).reshape(self.n_obstacles, 2)
        t = float(t)
        latest = self.latest_time
        if not math.isfinite(t) or not np.isfinite(p).all() or (latest is not None and t <= latest):
            return False
        cap = self.config.max_samples
        if self._count == cap:
            self._start = (self._start + 1) % cap
            self._count -= 1
        i = (self._start + self._count) % cap
        self._t[i] = t
        self._p[:, i, :] = p
        self._count += 1
        # drop samples older than the window
        while self._count > 1 and self._t[self._start] < t - self.config.window:
            self._start = (self._start + 1) % cap
            self._count -= 1
        return True

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """The kept samples, oldest first: times (N,) and positions (M, N, 2)."""
        idx = (self._start + np.arange(self._count)) % self.config.max_samples
        return self._t[idx], self._p[:, idx, :]

    def estimate(self, t_ref: float | None = None) -> VelocityFit | None:
        """Fit over the window; position reported at ``t_ref`` (default: newest sample).

        Returns None with fewer than two samples.
        """
        if self._count < 2:
            return None
        t, p = self.samples()
        sigma = self.config.sigma if self.config.sigma > 0.0 else None
        return fit_constant_velocity(t, p, sigma=sigma, t_ref=t_ref)
