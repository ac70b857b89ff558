"""Discrete-time control barrier functions for disc obstacles, and relevance filtering.

Pure (numpy + CasADi). Two halves:

CBF (symbolic, used inside the NMPC)
    For obstacle ``i`` with centre ``O_i(t)`` and radius ``r_i``, and a robot of radius ``r_r``,

    ``h_i(x, t) = ||p_b - O_i(t)||^2 - (r_i + r_r)^2``   (eq. 22/27 of the paper),

    with ``p_b = x[0:2]`` the ball centre. The discrete CBF condition at stage ``k`` is

    ``h_i(x_{k+1}, t_{k+1}) >= (1 - gamma) h_i(x_k, t_k)``,

    each side at its own stage time, the obstacle predicted at constant velocity
    ``O_i(t_k) = c_i + v_i (t_k - t_0)``. It is written stage-wise, as a function of
    ``(x_k, u_k)`` only, by substituting ``x_{k+1} = F(x_k, u_k)`` (the same discretization the
    shooting constraints use), so structure-exploiting solvers see a stage constraint.

Mapping lambda -> gamma
    Table 1 gives ``lambda = 10`` for the continuous condition ``h_dot >= -lambda h``. Its
    boundary solution is ``h(t + dt) = exp(-lambda dt) h(t)``, so the discrete condition with the
    same decay over one shooting interval ``dt`` is ``gamma = 1 - exp(-lambda dt)``
    (:func:`gamma_from_lambda`; 0.181 at dt = 20 ms, 0.393 at 50 ms). For small ``dt`` it tends to
    ``lambda dt``, the forward-Euler mapping, but stays in (0, 1) for every ``dt``.

Relevance (numpy, run every control step)
    :func:`select_relevant` keeps the obstacles whose gap to the robot, minus the distance both
    can close within the horizon, is below a margin; nearest gap first, up to ``max_obstacles``
    slots. Unused slots get a dummy disc far away from the robot so that its constraint is
    inactive. The parameter block therefore has a fixed size and a changing obstacle count never
    rebuilds the solver.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import casadi
import numpy as np

#: Values per obstacle slot in the parameter vector: centre x, y [m] at t_0, velocity x, y [m/s],
#: safety radius r_i + r_robot [m].
SLOT_SIZE = 5
#: Distance [m] from the robot at which dummy obstacles are placed (and their radius [m]).
DUMMY_OFFSET = 100.0
DUMMY_RADIUS = 0.1


def gamma_from_lambda(lam: float, dt: float) -> float:
    """Discrete CBF decay ``gamma = 1 - exp(-lambda dt)`` for continuous rate ``lam`` [1/s]."""
    if not (lam > 0.0 and dt > 0.0):
        raise ValueError(f"lambda and dt must be > 0, got {lam}, {dt}")
    return 1.0 - math.exp(-lam * dt)


def barrier(position, slot, tau):
    """``h = ||p - (c + v tau)||^2 - r^2`` for one slot (CasADi or numpy).

    Parameters
    ----------
    position : (2,) expression
        Ball centre [m].
    slot : (5,) expression
        ``[c_x, c_y, v_x, v_y, r_safe]`` with ``c`` the centre at ``t_0``.
    tau : float
        Time since ``t_0`` [s].
    """
    dx = position[0] - (slot[0] + slot[2] * tau)
    dy = position[1] - (slot[1] + slot[3] * tau)
    return dx * dx + dy * dy - slot[4] * slot[4]


def stage_constraints(x_k, x_next, slots, k: int, dt: float, gamma: float):
    """Discrete CBF residuals of stage ``k``, ``h(x_{k+1}) - (1 - gamma) h(x_k)``, (M, 1).

    ``x_next`` should be the expression ``F(x_k, u_k)`` so the constraint depends on
    ``(x_k, u_k)`` only. ``slots`` is the (SLOT_SIZE * M) parameter block. Feasible when >= 0.
    """
    m = slots.shape[0] // SLOT_SIZE
    out = []
    for i in range(m):
        slot = slots[SLOT_SIZE * i:SLOT_SIZE * (i + 1)]
        h_now = barrier(x_k[0:2], slot, k * dt)
        h_next = barrier(x_next[0:2], slot, (k + 1) * dt)
        out.append(h_next - (1.0 - gamma) * h_now)
    return casadi.vertcat(*out) if out else casadi.SX(0, 1)


class Relevant(NamedTuple):
    """Output of :func:`select_relevant`.

    Attributes
    ----------
    slots : numpy.ndarray, shape (SLOT_SIZE * max_obstacles,)
        The parameter block (dummy-filled).
    ids : list of int
        Ids of the obstacles placed in the slots, in slot order.
    count : int
        Number of real obstacles in the slots.
    considered : int
        Number of obstacles that passed the relevance test (may exceed ``count``).
    """

    slots: np.ndarray
    ids: list
    count: int
    considered: int


def obstacle_arrays(obstacles: Sequence, t0_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                               np.ndarray]:
    """Centres at ``t0_ns`` (M, 2) [m], velocities (M, 2), radii (M,) and ids (M,) of obstacles.

    ``obstacles`` are objects with ``position`` (at ``stamp_ns``), ``velocity``, ``radius``,
    ``stamp_ns`` and ``id`` (:class:`ballbot_msgs_py.obstacle_markers.ObstacleEstimate`); the
    centre is predicted at constant velocity from each obstacle's own stamp.
    """
    m = len(obstacles)
    pos = np.empty((m, 2))
    vel = np.empty((m, 2))
    rad = np.empty(m)
    ids = np.empty(m, dtype=np.int64)
    for j, ob in enumerate(obstacles):
        vel[j] = ob.velocity
        pos[j] = np.asarray(ob.position, dtype=float) + vel[j] * ((t0_ns - ob.stamp_ns) * 1e-9)
        rad[j] = ob.radius
        ids[j] = ob.id
    return pos, vel, rad, ids


def select_relevant(robot_position, robot_speed: float, centres, velocities, radii, ids,
                    max_obstacles: int, horizon: float, robot_radius: float = 0.0,
                    reach_speed: float = 1.0, margin: float = 0.5,
                    mover_margin: float = 0.0) -> Relevant:
    """Pick the obstacles that can matter within the horizon, nearest gap first.

    Obstacle ``i`` is relevant when
    ``||p - c_i|| - (r_i + r_r) - (|v_robot| + reach_speed + |v_i|) * horizon <= margin``:
    the surface gap minus the distance robot and obstacle can close in the horizon.

    Parameters
    ----------
    robot_position : (2,) array
        Ball centre at t_0 [m].
    robot_speed : float
        Current ball speed [m/s].
    centres, velocities : (M, 2) arrays
        Obstacle centres at t_0 [m] and velocities [m/s].
    radii : (M,) array
        Obstacle radii [m].
    ids : (M,) array of int
        Obstacle ids.
    max_obstacles : int
        Slots in the problem.
    horizon : float
        Prediction horizon [s].
    robot_radius : float
        Added to every radius [m].
    reach_speed : float
        Extra speed [m/s] the robot may reach within the horizon.
    margin : float
        Extra distance [m].
    mover_margin : float
        Time [s]: each obstacle's safety radius grows by this times its speed. Two movers
        closing on the robot from either side leave it no way out once it hugs their barriers at
        the static margin (docs/SAFETY.md "Mover margin"); the grown disc keeps it away sooner.
    """
    p = np.asarray(robot_position, dtype=float).reshape(2)
    c = np.asarray(centres, dtype=float).reshape(-1, 2)
    v = np.asarray(velocities, dtype=float).reshape(-1, 2)
    r = (np.asarray(radii, dtype=float).reshape(-1) + robot_radius
         + mover_margin * np.hypot(v[:, 0], v[:, 1]))
    slots = np.empty((max_obstacles, SLOT_SIZE))
    slots[:] = (p[0] + DUMMY_OFFSET, p[1] + DUMMY_OFFSET, 0.0, 0.0, DUMMY_RADIUS)
    if c.shape[0] == 0 or max_obstacles == 0:
        return Relevant(slots.ravel(), [], 0, 0)
    gap = np.hypot(c[:, 0] - p[0], c[:, 1] - p[1]) - r
    reach = (abs(robot_speed) + reach_speed + np.hypot(v[:, 0], v[:, 1])) * horizon
    score = gap - reach
    candidates = np.flatnonzero(score <= margin)
    order = candidates[np.argsort(gap[candidates], kind="stable")]
    chosen = order[:max_obstacles]
    n = chosen.size
    slots[:n, 0:2] = c[chosen]
    slots[:n, 2:4] = v[chosen]
    slots[:n, 4] = r[chosen]
    return Relevant(slots.ravel(), [int(i) for i in np.asarray(ids)[chosen]], int(n),
                    int(candidates.size))


def barrier_values(positions, times, centres, velocities, radii, robot_radius: float = 0.0):
    """Numeric ``h_i`` for positions (K, 2) at ``times`` (K,) [s since the centres' time].

    Returns (K, M); for checking closed loops against an independent evaluation.
    """
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    t = np.asarray(times, dtype=float).reshape(-1)
    c = np.asarray(centres, dtype=float).reshape(-1, 2)
    v = np.asarray(velocities, dtype=float).reshape(-1, 2)
    r = np.asarray(radii, dtype=float).reshape(-1) + robot_radius
    oc = c[None, :, :] + v[None, :, :] * t[:, None, None]
    d = pos[:, None, :] - oc
    return np.sum(d * d, axis=2) - r[None, :] ** 2
