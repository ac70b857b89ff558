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

A stretch through a *closed gap* is not: two obstacles whose bodies, each grown by the robot's
radius, overlap leave no passage between them, and a path between their centres wedges the
robot there (measured, docs/SAFETY.md: mix_013, a 0.10 m gap for a 0.30 m robot, pressed
into for 5 s until a whip hit a disc). From the first sample whose path crosses the segment
joining such a pair's centres, every sample becomes a stop point in front of that gap, clear
of both safety radii by ``stop_distance``, at rest. When the pair opens (movers), the
reference resumes.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ballbot_sim.dynamics import N_Q


#: up to this many obstacles :func:`closed_gap_stop` first finds the samples with a closed pair
#: in one (K, M, M) evaluation; above it the per-sample search alone (its memory grows as M^2)
PAIRWISE_PRECHECK_MAX = 40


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


def _crossing(a, b, c, d) -> float | None:
    """Where segment ``a -> b`` crosses segment ``c -> d``: the fraction along ``c -> d``, or
    None (parallel or apart)."""
    r, s = b - a, d - c
    den = r[0] * s[1] - r[1] * s[0]
    if abs(den) < 1e-12:
        return None
    q = c - a
    t = (q[0] * s[1] - q[1] * s[0]) / den          # along a -> b
    u = (q[0] * r[1] - q[1] * r[0]) / den          # along c -> d
    if 0.0 <= t <= 1.0 and 0.0 <= u <= 1.0:
        return float(u)
    return None


def closed_gap_stop(points, centres, bodies, holds, robot_position):
    """The first crossing of the path ``robot_position -> points[0] -> ...`` (each point (K, 2)
    with its own obstacle positions ``centres`` (K, M, 2)) with a closed gap.

    A gap between obstacles ``i`` and ``j`` is closed when ``|c_i - c_j| < bodies_i +
    bodies_j`` (``bodies``: obstacle radius + robot radius). Returns ``(k, i, j, stop)``: the
    first sample whose segment crosses, the pair, and the stop point on the robot's side of the
    gap at distance ``holds`` or more from both centres; None when the path crosses none.
    """
    if centres.shape[1] < 2:
        return None
    samples = range(points.shape[0])
    if centres.shape[1] <= PAIRWISE_PRECHECK_MAX:
        # the samples at which any pair is closed, all at once: usually none, and the loop
        # below (a search per sample) then need not run
        gaps = np.hypot(*(centres[:, :, None, :] - centres[:, None, :, :]).transpose(3, 0, 1, 2))
        pairs = np.triu(gaps < bodies[:, None] + bodies[None, :], 1)
        samples = np.flatnonzero(pairs.any(axis=(1, 2))).tolist()
        if not samples:
            return None
    path = np.vstack([np.asarray(robot_position, dtype=float).reshape(1, 2), points])
    reach = float(np.max(np.hypot(*np.diff(path, axis=0).T), initial=0.0)) + 2 * bodies.max()
    for k in samples:
        prev = path[k]      # the segment into sample k starts at the one before (the robot)
        c = centres[k]
        # only obstacles near this segment can close a gap it crosses
        near = np.flatnonzero(np.hypot(*(c - points[k]).T) < reach)
        if near.size >= 2:
            d = np.hypot(*(c[near, None, :] - c[None, near, :]).transpose(2, 0, 1))
            closed = np.argwhere(np.triu(d < bodies[near, None] + bodies[None, near], 1))
            for a, b in closed:
                i, j = int(near[a]), int(near[b])
                axis = c[j] - c[i]
                u = _crossing(prev, points[k], c[i], c[j])
                if u is None:
                    continue
                cross = c[i] + u * axis
                normal = np.array([-axis[1], axis[0]]) / np.hypot(*axis)
                if normal @ (path[0] - cross) < 0.0:
                    normal = -normal
                # out along the normal until clear of both safety radii
                clear = max(np.sqrt(max(h * h - float(np.sum((cross - cc) ** 2)), 0.0))
                            for h, cc in ((holds[i], c[i]), (holds[j], c[j])))
                return k, i, j, cross + clear * normal
    return None


def govern(x_ref, times, goal, robot_position, centres, velocities, radii,
           stop_distance: float, bodies=None) -> Governed:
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
    bodies : (M,) array, optional
        Obstacle radius plus robot radius [m]: two obstacles closer than the sum of theirs close
        the gap between them (see the module docstring). None: gaps are not judged.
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
    if bodies is not None:
        closed = closed_gap_stop(out[:, 0:2], oc, np.asarray(bodies, dtype=float).reshape(-1),
                                 hold, p)
        if closed is not None:
            k, i, _, stop = closed
            out[k:, 0:2] = stop
            out[k:, N_Q:] = 0.0
            moved = np.union1d(rows, np.arange(k, out.shape[0]))    # a sample counts once
            return Governed(out, int(moved.size), i)
    return Governed(out, int(rows.size), last)
