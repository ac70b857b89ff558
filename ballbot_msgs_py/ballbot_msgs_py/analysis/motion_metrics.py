"""Speed and stop-and-hold metrics of one run, from ground truth. Pure (numpy only).

``max_speed_m_s``
    max over ground-truth samples of the ball's planar speed ``||(x_dot, y_dot)||`` [m/s].
``stopped_and_held`` (only when the reference ends inside an obstacle: a blocked goal)
    The blocking obstacle is the one whose disc, grown by the robot radius, holds the reference's
    end at the end of the run. With ``d(t)`` the robot's clearance to it (radius included), the
    run stopped and held when all of these hold:

    - it arrives: ``d(t) <= STOP_BAND_M`` (0.3 m) at some first time ``t_a``;
    - it holds: from some ``t_s <= t_a + SETTLE_S`` (3 s) to the end, the speed stays below
      ``HOLD_SPEED_M_S`` (0.05 m/s) and ``0 <= d(t) <= STOP_BAND_M``, for at least
      ``MIN_HOLD_S`` (1 s). The speed of a hold is the norm of the *mean* ball velocity over
      the last ``HOLD_WINDOW_S`` (0.5 s, :func:`windowed_speed`): the paper's disturbance D(t)
      (eq. 26) shakes a ball at rest at 10 Hz (instantaneous speeds up to ~0.1 m/s, a
      millimetre of motion); a window of whole periods cancels that shaking but not a drift;
    - it does not orbit: after ``t_a`` its bearing seen from the obstacle's centre spans at most
      ``MAX_ORBIT_DEG`` (45 deg).
"""

from __future__ import annotations

import math

import numpy as np

STOP_BAND_M = 0.3
HOLD_SPEED_M_S = 0.05
SETTLE_S = 3.0
MIN_HOLD_S = 1.0
MAX_ORBIT_DEG = 45.0
HOLD_WINDOW_S = 0.5


def planar_speeds(q_dot: np.ndarray) -> np.ndarray:
    """``||(x_dot, y_dot)||`` per sample (N,) [m/s] from q_dot (N, 5)."""
    qd = np.asarray(q_dot, dtype=float).reshape(-1, 5)
    return np.linalg.norm(qd[:, :2], axis=1)


def windowed_speed(t: np.ndarray, v: np.ndarray, window: float = HOLD_WINDOW_S) -> np.ndarray:
    """``|mean planar velocity over (t - window, t]|`` per sample (N,) [m/s].

    ``t`` (N,) increasing sample times [s]; ``v`` (N, >= 2) velocities, the first two columns
    planar [m/s]. NaN for the samples of the first window.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    v = np.asarray(v, dtype=float).reshape(t.size, -1)[:, :2]
    c = np.concatenate([np.zeros((1, 2)), np.cumsum(v, axis=0)])
    out = np.full(t.size, np.nan)
    if t.size == 0:
        return out
    start = np.searchsorted(t, t - window, side="right")
    full = t - t[0] >= window - 1e-9
    n = np.arange(1, t.size + 1) - start
    mean = (c[1:] - c[start]) / np.maximum(n, 1)[:, None]
    out[full] = np.hypot(mean[full, 0], mean[full, 1])
    return out


def max_speed(q_dot: np.ndarray) -> float | None:
    """Largest planar speed [m/s]; None without samples or when it is not finite."""
    speeds = planar_speeds(q_dot)
    if speeds.size == 0 or not np.isfinite(speeds).all():
        return None
    return float(speeds.max())


def blocking_obstacle(scenario, robot_radius: float, t_end: float) -> int | None:
    """Index of the obstacle whose disc (grown by ``robot_radius``) holds the reference's end at
    ``t_end`` [s], or None (the goal is not blocked; the nearest such obstacle when several)."""
    reference = scenario.robot_specs[0].reference
    if reference is None or not scenario.obstacles:
        return None
    end = np.asarray(reference.waypoints[-1], dtype=float)
    pos, vel, rad = scenario.obstacle_arrays()
    gaps = np.linalg.norm(pos + vel * float(t_end) - end, axis=1) - rad - float(robot_radius)
    i = int(np.argmin(gaps))
    return i if gaps[i] < 0.0 else None


def stop_and_hold(times: np.ndarray, positions: np.ndarray, q_dot: np.ndarray,
                  centre: np.ndarray, velocity: np.ndarray, radius: float,
                  robot_radius: float) -> dict:
    """Whether the robot stopped near a blocking obstacle and held (see the module docstring).

    Parameters
    ----------
    times : (N,) sim times [s], increasing.
    positions : (N, 2) ball centres [m].
    q_dot : (N, 5) generalized velocities.
    centre, velocity : (2,) the obstacle's centre at t = 0 [m] and velocity [m/s].
    radius, robot_radius : [m].

    Returns
    -------
    ``{"stopped_and_held": bool, "arrived_s": float | None, "held_from_s": float | None,
    "orbit_deg": float | None}``.
    """
    t = np.asarray(times, dtype=float).reshape(-1)
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    out = {"stopped_and_held": False, "arrived_s": None, "held_from_s": None, "orbit_deg": None}
    if t.size == 0:
        return out
    centres = np.asarray(centre, float)[None, :] + np.asarray(velocity, float)[None, :] * t[:, None]
    rel = p - centres
    d = np.linalg.norm(rel, axis=1) - float(radius) - float(robot_radius)
    near = np.flatnonzero(d <= STOP_BAND_M)
    if near.size == 0:
        return out
    a = int(near[0])
    out["arrived_s"] = float(t[a])
    bearing = np.unwrap(np.arctan2(rel[a:, 1], rel[a:, 0]))
    out["orbit_deg"] = float(math.degrees(bearing.max() - bearing.min()))
    hold_speed = windowed_speed(t, np.asarray(q_dot, dtype=float).reshape(-1, 5))
    ok = (hold_speed < HOLD_SPEED_M_S) & (d >= 0.0) & (d <= STOP_BAND_M)
    # the first sample from which every later sample is ok
    bad = np.flatnonzero(~ok)
    s = 0 if bad.size == 0 else int(bad[-1]) + 1
    if s < t.size:
        out["held_from_s"] = float(t[s])
    out["stopped_and_held"] = bool(
        s < t.size and t[s] <= t[a] + SETTLE_S and t[-1] - t[s] >= MIN_HOLD_S
        and out["orbit_deg"] <= MAX_ORBIT_DEG)
    return out


def motion_metrics(scenario, times: np.ndarray, q: np.ndarray, q_dot: np.ndarray | None,
                   robot_radius: float) -> dict:
    """``{"max_speed_m_s", "stopped_and_held", "stop"}`` of one single-robot run.

    ``stopped_and_held`` and ``stop`` (the details of :func:`stop_and_hold`) are None unless the
    goal is blocked (``scenario`` None: not checked); everything is None without velocities.
    """
    out = {"max_speed_m_s": None, "stopped_and_held": None, "stop": None}
    t = np.asarray(times, dtype=float).reshape(-1)
    if q_dot is None or t.size == 0:
        return out
    out["max_speed_m_s"] = max_speed(q_dot)
    i = None if scenario is None else blocking_obstacle(scenario, robot_radius, float(t[-1]))
    if i is not None:
        pos, vel, rad = scenario.obstacle_arrays()
        stop = stop_and_hold(t, np.asarray(q, float)[:, :2], q_dot, pos[i], vel[i], rad[i],
                             robot_radius)
        out["stopped_and_held"] = stop["stopped_and_held"]
        out["stop"] = stop
    return out
