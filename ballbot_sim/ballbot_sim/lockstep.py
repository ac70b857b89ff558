"""The sim's lockstep command gate, without ROS: which command may advance the plants, and when
to re-send the awaited measurement. Pure; times are integer nanoseconds (sim stamps; wall time
from a monotonic clock).

At control instant t_k the sim has published the measurement of t_k. Every plant must answer
with a command stamped exactly t_k. :meth:`LockstepGate.offer` classifies each command:

* stamped after t_k (nobody can answer a measurement not yet sent) or more than ``stale_ns``
  before it: dropped (:attr:`Verdict.FUTURE`, :attr:`Verdict.STALE`);
* an older stamp within that window, a second answer for t_k, or anything before the run
  started: ignored (:attr:`Verdict.IGNORED`; duplicate answers to a re-sent measurement);
* otherwise held (:attr:`Verdict.HELD`), and when every plant holds one,
  :attr:`Verdict.COMPLETE`: the caller :meth:`take` s the commands and advances.

Nothing answered within ``resend_timeout_ns`` of wall time since the last publication:
:meth:`resend_due` names the plants still waiting, whose measurement is sent again.
"""

from __future__ import annotations

import enum

import numpy as np

STALE_NS = 1_000_000_000


class Verdict(enum.Enum):
    """What :meth:`LockstepGate.offer` did with a command."""

    HELD = "held"
    COMPLETE = "complete"
    IGNORED = "ignored"
    FUTURE = "future"
    STALE = "stale"


class LockstepGate:
    """Commands of ``n_robots`` plants for the awaited control instant.

    Parameters
    ----------
    n_robots : int
    resend_timeout_ns : int
        Wall time without an answer before the measurement is re-sent [ns].
    stale_ns : int
        A command further than this behind the awaited instant is dropped [ns].
    """

    def __init__(self, n_robots: int, resend_timeout_ns: int, stale_ns: int = STALE_NS):
        self.n_robots = int(n_robots)
        self.resend_timeout_ns = int(resend_timeout_ns)
        self.stale_ns = int(stale_ns)
        self._held: list[np.ndarray | None] = [None] * self.n_robots
        self._last_send_ns = 0

    def waiting(self) -> list[int]:
        """Plants without a command for the awaited instant."""
        return [i for i, u in enumerate(self._held) if u is None]

    def offer(self, robot: int, stamp_ns: int, u, awaited_ns: int, running: bool) -> Verdict:
        """Classify plant ``robot``'s command stamped ``stamp_ns`` while the sim awaits
        ``awaited_ns`` (``running``: the run has started)."""
        if running and stamp_ns > awaited_ns:
            return Verdict.FUTURE
        if running and stamp_ns < awaited_ns - self.stale_ns:
            return Verdict.STALE
        if not running or stamp_ns != awaited_ns or self._held[robot] is not None:
            return Verdict.IGNORED
        self._held[robot] = np.asarray(u, dtype=float)
        return Verdict.COMPLETE if not self.waiting() else Verdict.HELD

    def take(self) -> list[np.ndarray]:
        """The commands of every plant (after COMPLETE); the gate then awaits the next instant."""
        if self.waiting():
            raise RuntimeError("LockstepGate.take before every plant answered")
        held, self._held = self._held, [None] * self.n_robots
        return held

    def sent(self, wall_ns: int) -> None:
        """Measurements were published at wall time ``wall_ns``."""
        self._last_send_ns = int(wall_ns)

    def resend_due(self, wall_ns: int) -> list[int] | None:
        """Plants whose measurement is to be re-sent now, None if not yet due. Re-sending
        counts as a publication for the next timeout."""
        if wall_ns - self._last_send_ns < self.resend_timeout_ns:
            return None
        self._last_send_ns = int(wall_ns)
        return self.waiting()
