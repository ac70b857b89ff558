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

__all__ = ["Preparation", "judge"]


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
    """

    t_ns: int
    x_ref_sampled: np.ndarray
    obstacle_ids: frozenset
    relevant: object
    blocked: int
    prepare_time: float


def judge(prepared: Preparation | None, t_ns: int, x_ref_sampled: np.ndarray,
          obstacle_ids: frozenset, time_tolerance_ns: int, reference_tolerance: float) -> str:
    """Why ``prepared`` may not answer the step at ``t_ns``; "" when it may.

    Parameters
    ----------
    prepared : Preparation or None
    t_ns : int
        The instant the step would be posed at [ns].
    x_ref_sampled : (N+1, 10) array
        The step's reference at its nodes (before the governor).
    obstacle_ids : frozenset of int
        Ids of the obstacles the step sees.
    time_tolerance_ns : int
        Largest ``|t_ns - prepared.t_ns|`` [ns] (real time: the latency compensation's delay
        varies from step to step; the step is then posed at the prepared instant).
    reference_tolerance : float
        Largest change of any reference entry [m, rad, m/s, rad/s]: a new path, a safe stop's
        braking reference or a governor's stop point exceed it, a paced path's small drift
        does not.

    Returns
    -------
    str
        "" (use it), "none", "time", "obstacles" or "reference".
    """
    if prepared is None:
        return "none"
    if abs(int(t_ns) - prepared.t_ns) > time_tolerance_ns:
        return "time"
    if obstacle_ids != prepared.obstacle_ids:
        return "obstacles"
    x_ref = np.asarray(x_ref_sampled, dtype=float)
    if x_ref.shape != prepared.x_ref_sampled.shape or not (
            np.max(np.abs(x_ref - prepared.x_ref_sampled)) <= reference_tolerance):
        return "reference"
    return ""
