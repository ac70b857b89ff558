"""The safe-stop acceptance, measured on ground truth (shared by the fault and reference tests).

Speed is the norm of the *mean* ball velocity over the last ``window`` s: D(t) of eq. (26)
shakes the ball at 10 Hz (instantaneous speeds up to ~0.09 m/s even at rest), and a window of
whole disturbance periods cancels that shaking but not a drift.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ballbot_msgs_py.analysis.motion_metrics import windowed_speed
from ballbot_msgs_py.stamps import NS_PER_S as NS


@dataclass(frozen=True)
class StopFigures:
    """What a safe stop did, from ground truth. Times [s] of sim time, distances [m]."""

    t_cause: float            # the stop's cause (loss, stale command, expired path)
    t_stop: float             # first instant the windowed speed stays below the threshold
    stop_delay: float         # t_stop - t_cause
    stop_point: np.ndarray    # (2,) position at t_stop
    hold_drift: float         # largest distance from stop_point over [t_stop, t_end_hold]
    hold_speed_max: float     # largest windowed speed over the hold
    speed_before: float       # windowed speed at t_cause
    max_tilt_deg: float       # over [t_cause, t_end_hold]

    def line(self) -> str:
        return (f"speed {self.speed_before:.3f} m/s at the cause, < threshold after "
                f"{self.stop_delay:.2f} s, hold drift {self.hold_drift:.3f} m over "
                f"{self.t_stop:.2f}..end, max tilt {self.max_tilt_deg:.2f} deg")


def stop_figures(truth, t_cause_ns: int, t_end_hold_ns: int, threshold: float = 0.05,
                 window: float = 0.5, sustain: float = 0.5) -> StopFigures:
    """Figures of the stop caused at ``t_cause_ns`` and held until ``t_end_hold_ns``.

    The robot has stopped at the first instant from which the windowed speed stays below
    ``threshold`` for ``sustain`` s (a speed that only dips there while an overshoot turns
    round is not a stop).

    ``truth``: ground-truth samples ``(stamp_ns, q (5,), q_dot (5,), ...)``.
    Raises AssertionError if the speed never falls below ``threshold`` before the hold ends.
    """
    rows = sorted(truth, key=lambda r: r[0])
    t = np.array([r[0] for r in rows]) / NS
    q = np.array([r[1][:5] for r in rows])
    v = np.array([r[2][:2] for r in rows])
    speed = windowed_speed(t, v, window)
    tc, te = t_cause_ns / NS, t_end_hold_ns / NS
    i_cause = int(np.searchsorted(t, tc))
    slow = (t >= tc) & (t <= te) & (speed < threshold)
    # stopped: slow for ``sustain`` s on end (or to the end of the hold), not the turn-around
    # of an overshoot
    i_end = int(np.searchsorted(t, te, side="right")) - 1
    ends = np.minimum(np.searchsorted(t, t + sustain, side="right") - 1, i_end)
    below = np.nonzero([slow[i] and slow[i:j + 1].all() for i, j in enumerate(ends)])[0]
    assert below.size, (f"speed never below {threshold} m/s for {sustain:g} s between "
                        f"{tc:.2f} and {te:.2f} s: min "
                        f"{np.nanmin(speed[(t >= tc) & (t <= te)]):.3f} m/s")
    i_stop = int(below[0])
    hold = (t >= t[i_stop]) & (t <= te)
    drift = np.hypot(*(q[hold, 0:2] - q[i_stop, 0:2]).T)
    span = (t >= tc) & (t <= te)
    return StopFigures(tc, float(t[i_stop]), float(t[i_stop] - tc), q[i_stop, 0:2].copy(),
                       float(drift.max()), float(np.nanmax(speed[hold])),
                       float(speed[min(i_cause, t.size - 1)]),
                       float(np.degrees(np.abs(q[span, 2:4]).max())))


def clearance(truth, centres, radii) -> float:
    """Smallest ground-truth distance [m] from the ball centre to any obstacle disc."""
    xy = np.array([r[1][:2] for r in truth])
    centres = np.asarray(centres, dtype=float).reshape(-1, 2)
    return min(float((np.hypot(*(xy - c).T) - r).min()) for c, r in zip(centres, radii))
