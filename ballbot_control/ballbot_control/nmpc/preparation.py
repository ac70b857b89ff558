"""When a QP prepared one control period ahead may answer the estimate that arrives.

Pure (numpy). The real-time iteration splits into a *preparation* phase, run after a command is
sent (linearize at the shifted plan, pose the reference and the obstacle slots for the next
control instant, emit the QP's data), and a *feedback* phase, run when the estimate arrives
(fix the initial-state step, solve the QP). Only the feedback phase lies between the estimate
and the command. The prepared QP holds the reference, the obstacles and the disturbance
estimate as they were known one period earlier, so :func:`judge` accepts it only when the
inputs at the feedback instant are still those it was prepared for; otherwise the controller
runs the whole step.

Each reason for refusing is counted by the controller (:attr:`Nmpc.preparation_counts`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["REFUSALS", "Preparation", "Tolerances", "judge", "posed_delay"]

#: every reason :func:`judge` gives for refusing a prepared QP
REFUSALS = ("none", "time", "obstacles", "reference", "state", "disturbance")


@dataclass(frozen=True)
class Preparation:
    """A QP prepared for the control instant ``t_ns``.

    Attributes
    ----------
    t_ns : int
        The instant the problem is posed at [ns, sim time].
    x_ref_sampled : (N+1, 10) array
        The reference as sampled for it, before the governor.
    obstacle_ids : frozenset of int
        Ids of the obstacles it was posed with.
    relevant
        The relevance filter's choice (:class:`~ballbot_control.nmpc.cbf.Relevant`).
    blocked : int
        Reference samples the governor moved.
    prepare_time : float
        Wall time of the preparation [s].
    x_predicted : (10,) array
        The state the QP was linearized at (the shifted plan's at ``t_ns``).
    d_hat : (5,) array
        The disturbance estimate it was posed with.
    reference : object or None
        The reference object it was sampled from (see :func:`reusable_reference`).
    """

    t_ns: int
    x_ref_sampled: np.ndarray
    obstacle_ids: frozenset
    relevant: object
    blocked: int
    prepare_time: float
    x_predicted: np.ndarray
    d_hat: np.ndarray
    reference: object = None


@dataclass(frozen=True)
class Tolerances:
    """How far the feedback instant's inputs may be from the prepared ones (see :func:`judge`).

    Attributes
    ----------
    time_ns : int
        Largest gap [ns] between the instant a real-time step would be posed at and the
        prepared one, for :func:`posed_delay` to pose it at the prepared one (the latency
        compensation's delay varies from step to step).
    reference : float
        Largest change of any reference entry [m, rad, m/s, rad/s]: a new path, a safe stop's
        braking reference or a governor's stop point exceed it, a paced path's drift does not.
    state : float
        Largest ``|x0 - x_predicted|`` entry [m, rad, m/s, rad/s]: the linearization of the
        first stage is only as good as the prediction (a tilted start's first second is not).
    disturbance : float
        Largest change of a ``d_hat`` entry [m/s^2, rad/s^2].
    """

    time_ns: int
    reference: float
    state: float
    disturbance: float


def judge(prepared: Preparation | None, t_ns: int, x_ref_sampled: np.ndarray,
          obstacle_ids: frozenset, x0: np.ndarray, d_hat: np.ndarray,
          tolerances: Tolerances) -> str:
    """Why ``prepared`` may not answer the step at ``t_ns``; "" when it may.

    Parameters
    ----------
    prepared : Preparation or None
    t_ns : int
        The instant the step is posed at [ns] (after :func:`posed_delay`).
    x_ref_sampled : (N+1, 10) array
        The step's reference at its nodes (before the governor).
    obstacle_ids : frozenset of int
        Ids of the obstacles the step sees.
    x0 : (10,) array
        The step's initial state.
    d_hat : (5,) array
        The step's disturbance estimate.
    tolerances : Tolerances

    Returns
    -------
    str
        "" (use it), "none", "time", "obstacles", "reference", "state" or "disturbance".
    """
    if prepared is None:
        return "none"
    if int(t_ns) != prepared.t_ns:
        return "time"
    if obstacle_ids != prepared.obstacle_ids:
        return "obstacles"
    for reason, now, then, tol in (
            ("reference", x_ref_sampled, prepared.x_ref_sampled, tolerances.reference),
            ("state", x0, prepared.x_predicted, tolerances.state),
            ("disturbance", d_hat, prepared.d_hat, tolerances.disturbance)):
        now = np.asarray(now, dtype=float)
        # a NaN never counts as unchanged
        if now.shape != then.shape or not np.abs(now - then).max() <= tol:
            return reason
    return ""


def reusable_reference(prepared: Preparation | None, t_ns: int, reference):
    """The prepared reference samples, for a step posed at the prepared instant ``t_ns`` on the
    very ``reference`` object the preparation sampled; else None (sample it again).

    Why this holds: reference objects are values. A new path, a goal, a safe stop's braking
    reference and a paced path's delay each make a new object (``ReferenceManager``), and none
    is changed in place, so the same object samples the same at the same instant. A step posed
    elsewhere, or on another object, samples and goes through :func:`judge`'s reference test.
    """
    if prepared is None or prepared.reference is None or reference is not prepared.reference:
        return None
    if int(t_ns) != prepared.t_ns:
        return None
    return prepared.x_ref_sampled


def posed_delay(prepared: Preparation | None, stamp_ns: int, delay: float,
                tolerances: Tolerances) -> float:
    """The latency-compensation delay [s] for an estimate stamped ``stamp_ns``: the one that
    poses the step at the prepared instant when that lies ahead of the stamp and within
    ``tolerances.time_ns`` of ``stamp + delay``, else ``delay`` itself. Only a real-time step
    (``delay > 0``) is moved; a lockstep step is posed at its stamp."""
    if delay <= 0.0 or prepared is None or prepared.t_ns <= stamp_ns:
        return delay
    if abs(stamp_ns + delay * 1e9 - prepared.t_ns) > tolerances.time_ns:
        return delay
    return (prepared.t_ns - stamp_ns) * 1e-9
