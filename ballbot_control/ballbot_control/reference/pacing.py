"""Reference pacing: a timed path waits for a robot held back behind an obstacle.

Pure (numpy). A timed path keeps its timing while the CBF detours or holds the robot, so the
reference point runs ahead. The tracking cost then pulls the robot after it at several times the
path speed: the robot lunges into gaps that the obstacles are closing (measured in the safety
campaign, docs/SAFETY.md "Pacing": 0.85 m/s along a mover's barrier into a closing gap behind a
reference 0.4 m ahead, on a 0.37 m/s path).

:class:`ReferencePacer` slows the path's clock instead. The lag is measured along the path: the
reference point's lead over the robot, projected on the path direction there. A robot beside
the path (going around an obstacle the path runs through) is not behind it. Up to ``free_lag``
the path runs at its own speed; from there to ``stop_lag`` its clock rate falls linearly to
``min_rate``. The clock never stops, so a reference through an obstacle still moves past it and
draws the robot around (a stopped one would park the target inside the obstacle). The shift
accumulates into a delay: the path resumes from where it waited, as after a safe stop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ballbot_msgs_py.config import require


@dataclass(frozen=True)
class PacingConfig:
    """Pacing parameters. Units: m, dimensionless.

    Attributes
    ----------
    free_lag : float
        Along-path lag [m] up to which the path keeps its timing, >= 0.
    stop_lag : float
        Lag [m] at and beyond which the path's clock runs at ``min_rate``; > ``free_lag``, or 0
        to switch pacing off.
    min_rate : float
        Slowest clock rate, in (0, 1].
    """

    free_lag: float = 0.15
    stop_lag: float = 0.4
    min_rate: float = 0.2

    def __post_init__(self):
        require(self.free_lag >= 0.0, "free_lag", f"must be >= 0 m, got {self.free_lag}")
        require(self.stop_lag == 0.0 or self.stop_lag > self.free_lag, "stop_lag",
                f"must be 0 (off) or > free_lag ({self.free_lag} m), got {self.stop_lag}")
        require(0.0 < self.min_rate <= 1.0, "min_rate",
                f"must be in (0, 1], got {self.min_rate}")

    @property
    def enabled(self) -> bool:
        """Whether pacing is on."""
        return self.stop_lag > 0.0


def along_path_lag(path, t: float, position) -> float:
    """Lead [m] of ``path``'s point at ``t`` over ``position`` along the path's direction there.

    ``path`` is a :class:`~ballbot_control.reference.trajectory.TimedPath`. 0 while the path holds
    a point (before its start, after its end): nothing runs ahead then.
    """
    s = path.sample(np.array([t]))[0]
    velocity = s[5:7]
    speed = float(np.hypot(velocity[0], velocity[1]))
    if speed <= 0.0:
        return 0.0
    lead = s[0:2] - np.asarray(position, dtype=float).reshape(-1)[0:2]
    return float(lead @ velocity) / speed


def clock_rate(lag: float, config: PacingConfig) -> float:
    """The path clock's rate (``min_rate`` .. 1) at an along-path ``lag`` [m]."""
    if not config.enabled or lag <= config.free_lag:
        return 1.0
    frac = min((lag - config.free_lag) / (config.stop_lag - config.free_lag), 1.0)
    return 1.0 - frac * (1.0 - config.min_rate)


class ReferencePacer:
    """The clock of one timed path (see the module docstring).

    Call :meth:`advance` once per control step with the path as it stands and shift the path by
    the returned delay (:func:`~ballbot_control.reference.trajectory.delayed`); call
    :meth:`anchor` instead on steps when the path is not followed (a safe stop holds the robot),
    and :meth:`reset` for a new path.
    """

    def __init__(self, config: PacingConfig = PacingConfig()):
        self.config = config
        self.total_delay = 0.0      # s the path's clock has fallen behind, since the last reset
        self._t: float | None = None

    def reset(self) -> None:
        """Forget the clock (a new path)."""
        self.total_delay, self._t = 0.0, None

    def anchor(self, t: float) -> None:
        """Note sim time ``t`` [s] without pacing (the next advance counts from here)."""
        self._t = float(t)

    def advance(self, path, t: float, position) -> float:
        """The delay [s] to add to ``path`` at sim time ``t`` [s], the robot at ``position`` [m].

        Over the time since the last call the path's clock ran at the rate of the lag measured
        now, against the path's point at ``t``. The first call, and a call back in time, only
        anchor.
        """
        if not self.config.enabled:
            return 0.0
        delay = 0.0
        if self._t is not None and t > self._t:
            lag = along_path_lag(path, t, position)
            delay = (t - self._t) * (1.0 - clock_rate(lag, self.config))
        self._t = float(t)
        self.total_delay += delay
        return delay
