"""What the NMPC takes and gives each control step: :class:`StateEstimate`, :class:`NmpcResult`.

Pure (numpy). Re-exported by :mod:`ballbot_control.nmpc.controller`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ballbot_sim.dynamics import N_Q

__all__ = ["NmpcResult", "StateEstimate"]


@dataclass(frozen=True)
class StateEstimate:
    """Controller input: ``x = [q, q_dot]`` (10,) at ``stamp_ns`` and ``d_hat`` (5,), the
    unmodelled generalized acceleration (ESO ``q_hat_3 - f_known``) [m/s^2, rad/s^2]."""

    stamp_ns: int
    x: np.ndarray
    d_hat: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(N_Q))


@dataclass(frozen=True)
class NmpcResult:
    """One control step's outcome.

    Attributes
    ----------
    u : (3,) array
        Wheel torques to apply [N m] (finite, within bounds).
    states : (N+1, 10) array
        Predicted trajectory (of the solve, or of the stored plan on a fallback).
    inputs : (N, 3) array
        Predicted inputs.
    status : str
        Solver status text.
    success : bool
        The solve succeeded and was in time.
    iterations : int
        SQP / IPOPT iterations.
    solve_time : float
        Wall time of the solve [s].
    slack_max : float
        Largest CBF slack in the solution [m^2] (0 without CBF).
    min_h : float
        Smallest barrier value over the predicted trajectory and the real obstacles [m^2]
        (inf without obstacles).
    active_obstacles : int
        Real obstacles in the problem's slots.
    fallback : str
        "none", "shifted" or "lqr".
    fallback_count : int
        Fallbacks used so far (all kinds).
    obstacle_ids : tuple of int
        Ids in the slots.
    reference_blocked : int
        Reference samples the governor moved out of an obstacle on the goal (0: none).
    prepared : bool
        The QP was prepared one control period ahead (:meth:`Nmpc.prepare`); ``solve_time``
        is then the feedback phase alone.
    prepare_time : float
        Wall time of that preparation [s] (0 without one).
    """

    u: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    status: str
    success: bool
    iterations: int
    solve_time: float
    slack_max: float
    min_h: float
    active_obstacles: int
    fallback: str
    fallback_count: int
    obstacle_ids: tuple = ()
    reference_blocked: int = 0
    prepared: bool = False
    prepare_time: float = 0.0
