"""Reference governor: a goal inside an obstacle becomes a stop point in front of it.

Pure (numpy). A CBF keeps the robot out of an obstacle, but when the reference's end lies inside
one, the tracking cost keeps pulling the robot into the barrier; the NMPC then slides along the
barrier and circles the obstacle (measured, docs/SAFETY.md: 10 s of orbiting at up to 3.4 m/s).
:func:`govern` replaces every sample of the horizon's reference that lies inside an obstacle
which also holds the reference's end (the goal is unreachable) by the nearest safe point on the
robot's side of that obstacle, with zero velocity: the robot stops short and holds. When the
obstacle leaves the goal (a mover), the samples are no longer replaced and the robot resumes.

A stretch of the reference through an obstacle whose goal lies outside it is left alone: the
CBF goes around it (the paper's scenarios run their reference through both static discs).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ballbot_sim.dynamics import N_Q


class Governed(NamedTuple):
    """Output of :func:`govern`.

    Attributes
    ----------
    x_ref : (K, 10) array
        The reference samples, blocked ones replaced.
    blocked : int
        Number of replaced samples (0: the reference is untouched).
    obstacle : int
        Index of the blocking obstacle (of the last replaced sample), -1 when none.
    """

    x_ref: np.ndarray
    blocked: int
    obstacle: int


def govern(x_ref, times, goal, robot_position, centres, velocities, radii,
           stop_distance: float) -> Governed:
    """Move the reference samples that an obstacle on the goal makes unreachable.

    Sample ``k`` (position ``p_k`` at ``times[k]``) is blocked by obstacle ``i`` when both
    ``p_k`` and ``goal`` lie within ``radii[i] + stop_distance`` of the obstacle's centre at
    ``times[k]``. It is replaced by the point at that distance from the centre towards
    ``robot_position`` (the robot's side: the point it can reach without passing the
    obstacle), velocities zeroed, orientation kept.

    Parameters
    ----------
    x_ref : (K, 10) array
        Reference ``[q, q_dot]`` at ``times``.
    times : (K,) array
        Seconds since the obstacles' time.
    goal : (2,) array
        The reference's end position [m].
    robot_position : (2,) array
        Ball centre now [m].
    centres, velocities : (M, 2) arrays
        Obstacle centres at time 0 [m] and velocities [m/s] (constant-velocity prediction).
    radii : (M,) array
        Safety radii (obstacle + robot + margin) [m].
    stop_distance : float
        Extra distance [m] from the safety radius at which the robot is held.
    """
    out = np.array(x_ref, dtype=float, copy=True)
    c = np.asarray(centres, dtype=float).reshape(-1, 2)
    if c.shape[0] == 0:
        return Governed(out, 0, -1)
    v = np.asarray(velocities, dtype=float).reshape(-1, 2)
    hold = np.asarray(radii, dtype=float).reshape(-1) + stop_distance
    t = np.asarray(times, dtype=float).reshape(-1)
    g = np.asarray(goal, dtype=float).reshape(2)
    p = np.asarray(robot_position, dtype=float).reshape(2)
    oc = c[None, :, :] + v[None, :, :] * t[:, None, None]             # (K, M, 2)
    inside_sample = np.hypot(*(out[:, None, 0:2] - oc).transpose(2, 0, 1)) < hold[None, :]
    inside_goal = np.hypot(*(g[None, None, :] - oc).transpose(2, 0, 1)) < hold[None, :]
    blocked = inside_sample & inside_goal                              # (K, M)
    rows = np.flatnonzero(blocked.any(axis=1))
    last = -1
    for k in rows:
        i = int(np.flatnonzero(blocked[k])[0])
        away = p - oc[k, i]
        norm = float(np.hypot(*away))
        # the robot is never at the centre (the CBF keeps it out); guard the direction anyway
        direction = away / norm if norm > 1e-9 else np.array([1.0, 0.0])
        out[k, 0:2] = oc[k, i] + hold[i] * direction
        out[k, N_Q:] = 0.0
        last = i
    return Governed(out, int(rows.size), last)
