"""The NMPC node's input policy, without ROS: which estimate to solve when, and on what.

Pure (numpy). ``nmpc_node`` converts messages, asks these objects what to do, runs the core
(:class:`~ballbot_control.nmpc.controller.Nmpc`) and publishes. All times are integer
nanoseconds: a *stamp* is the sim time a message carries, *clock* the node's /clock (sim time),
*wall* a monotonic wall clock.

* :class:`ObstacleGate` (lockstep): an estimate stamped t_k is solved with the obstacle message
  stamped exactly t_k. It waits for it (never blocking: :meth:`ObstacleGate.expire` is polled),
  bounded by ``timeout_ns`` of wall time, so a lockstep run never depends on which message
  arrived first.
* :class:`ObstacleWatch`: the obstacle picture is *lost* when, after one was seen, none newer
  than ``loss_timeout_ns`` before the estimate being planned arrives (sim time), or the
  lockstep wait for one times out. The next obstacle message recovers it.
* :class:`EstimateAge` (real time): an estimate lagging /clock by more than the estimate timeout,
  or whose wall age jumps above its running floor by more than ``stale_after``, is stale: it is
  answered by the LQR on the estimate (``Nmpc.fallback_step``), never planned on. A fresh one
  gets the latency compensation delay.
* :class:`FallbackReport`: what ``/diagnostics`` says about fallbacks: kind, reason, since when.
* :class:`PublisherPresence` (lockstep): whether an obstacle publisher is there to wait for, from
  a graph query that is repeated on every estimate while none is seen and at most every
  ``refresh_ns`` of wall time once one is.

The safe stop (what the robot does while the obstacle picture is lost, a velocity command is
stale or a timed path has expired) is :mod:`ballbot_control.nmpc.safe_stop`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from ballbot_msgs_py.stamps import NS_PER_S as NS


class GateAction(enum.Enum):
    """What to do with an estimate offered to the :class:`ObstacleGate`."""

    SOLVE = "solve"     # solve now with GateDecision.obstacles
    WAIT = "wait"       # held until its obstacle message arrives or the wait times out


@dataclass(frozen=True)
class GateDecision:
    action: GateAction
    obstacles: list     # the obstacles to plan with (SOLVE), else []


class ObstacleGate:
    """Pairs estimates with obstacle messages on their stamps (lockstep; see the module doc).

    Parameters
    ----------
    timeout_ns : int
        Longest wall wait for the obstacle message of an estimate's stamp [ns], >= 0.
    keep : int
        Obstacle messages remembered by stamp (the most recent ones).
    """

    def __init__(self, timeout_ns: int, keep: int = 8):
        self.timeout_ns = int(timeout_ns)
        self.keep = int(keep)
        self._by_stamp: dict[int, list] = {}
        self.latest_stamp_ns = -1
        self.latest: list = []
        self._pending = None            # (estimate, wall deadline [ns])

    @property
    def pending(self):
        """The estimate held for its obstacles, or None."""
        return None if self._pending is None else self._pending[0]

    def add(self, stamp_ns: int, obstacles: list):
        """Record the obstacle message of ``stamp_ns``; return the held estimate it completes
        (the caller solves it now with :meth:`obstacles_for`), else None."""
        if stamp_ns >= self.latest_stamp_ns:
            self.latest_stamp_ns, self.latest = int(stamp_ns), obstacles
        self._by_stamp[int(stamp_ns)] = obstacles
        while len(self._by_stamp) > self.keep:
            del self._by_stamp[min(self._by_stamp)]
        if self._pending is not None and self._pending[0].stamp_ns in self._by_stamp:
            estimate, self._pending = self._pending[0], None
            return estimate
        return None

    def has(self, stamp_ns: int) -> bool:
        """Whether the obstacle message of exactly ``stamp_ns`` is known."""
        return stamp_ns in self._by_stamp

    def obstacles_for(self, stamp_ns: int) -> list:
        """The obstacles of ``stamp_ns`` if known, else the latest ones."""
        return self._by_stamp.get(stamp_ns, self.latest)

    def offer(self, estimate, wall_ns: int, wait: bool) -> GateDecision:
        """An estimate to solve. ``wait``: lockstep with an obstacle publisher and the picture
        not lost; then an estimate whose obstacle message is not here yet is held."""
        if wait and estimate.stamp_ns not in self._by_stamp:
            self._pending = (estimate, int(wall_ns) + self.timeout_ns)
            return GateDecision(GateAction.WAIT, [])
        self._pending = None
        return GateDecision(GateAction.SOLVE, self.obstacles_for(estimate.stamp_ns))

    def expire(self, wall_ns: int):
        """The held estimate whose wait has run out by ``wall_ns`` (released: the caller solves
        it with :attr:`latest`), else None."""
        if self._pending is not None and wall_ns >= self._pending[1]:
            estimate, self._pending = self._pending[0], None
            return estimate
        return None


class ObstacleWatch:
    """Loss and recovery of the obstacle picture (see the module docstring).

    Parameters
    ----------
    loss_timeout_ns : int
        Sim time without a newer obstacle message after which the picture is lost [ns], > 0.
    """

    def __init__(self, loss_timeout_ns: int):
        self.loss_timeout_ns = int(loss_timeout_ns)
        self.seen = False
        self.latest_stamp_ns = -1
        self.lost_since_ns: int | None = None

    @property
    def lost(self) -> bool:
        return self.lost_since_ns is not None

    def message(self, stamp_ns: int) -> bool:
        """An obstacle message stamped ``stamp_ns`` arrived; True if it ends a loss."""
        self.seen = True
        self.latest_stamp_ns = max(self.latest_stamp_ns, int(stamp_ns))
        recovered = self.lost
        self.lost_since_ns = None
        return recovered

    def check(self, now_ns: int, stamp_ns: int) -> bool:
        """At sim time ``now_ns`` (an estimate stamped ``stamp_ns``): True if the picture is
        lost from now on (none newer than the loss timeout, after one was seen)."""
        if self.seen and not self.lost and now_ns - self.latest_stamp_ns > self.loss_timeout_ns:
            self.lost_since_ns = int(stamp_ns)
            return True
        return False

    def wait_timed_out(self, stamp_ns: int) -> bool:
        """The lockstep wait for the obstacles of ``stamp_ns`` ran out; True if that starts a
        loss (only once obstacles were seen: a graph without an obstacle node never loses)."""
        if self.seen and not self.lost:
            self.lost_since_ns = int(stamp_ns)
            return True
        return False


@dataclass(frozen=True)
class Freshness:
    """:meth:`EstimateAge.judge`'s verdict: ``stale`` with a ``reason``, else the expected
    delay [s] from the estimate's stamp until its torque acts (latency compensation)."""

    stale: bool
    reason: str = ""
    delay: float = 0.0


class EstimateAge:
    """Stale estimates in real time (see the module docstring).

    Parameters
    ----------
    estimate_timeout_ns : int
        Largest lag of an estimate behind /clock [ns].
    stale_after_ns : int
        Largest extra wall lag above the running floor [ns].
    command_delay : float
        Best-case estimate-to-plant transport [s].
    period : float
        Control period [s], the largest delay compensated.
    latency_compensation : bool
        False: every fresh estimate gets delay 0.

    ``age = wall - stamp`` holds a clock offset plus the transport latency; its running floor is
    the best-case latency, ``age - floor`` the extra lag of this estimate. The floor creeps up by
    2 ms per estimate, so a sim persistently behind the wall clock (a loaded machine) is absorbed
    within a few steps; only a sudden backlog is stale.
    """

    FLOOR_CREEP_NS = 2_000_000

    def __init__(self, estimate_timeout_ns: int, stale_after_ns: int, command_delay: float,
                 period: float, latency_compensation: bool = True):
        self.estimate_timeout_ns = int(estimate_timeout_ns)
        self.stale_after_ns = int(stale_after_ns)
        self.command_delay = float(command_delay)
        self.period = float(period)
        self.latency_compensation = bool(latency_compensation)
        self.age_floor_ns: float = math.inf
        self.solve_time = 0.004         # running mean of the solve time [s]

    def judge(self, stamp_ns: int, clock_ns: int, wall_ns: int) -> Freshness:
        """Judge the estimate stamped ``stamp_ns`` at /clock ``clock_ns`` and wall ``wall_ns``."""
        behind = clock_ns - stamp_ns
        if behind > self.estimate_timeout_ns:
            return Freshness(True, f"stale estimate: {behind / 1e6:.0f} ms behind /clock")
        age = wall_ns - stamp_ns
        self.age_floor_ns = min(self.age_floor_ns + self.FLOOR_CREEP_NS, age)
        lag = age - self.age_floor_ns
        if lag > self.stale_after_ns:
            return Freshness(True, "stale estimate: behind its latency floor (real time)")
        if not self.latency_compensation:
            return Freshness(False)
        return Freshness(False, delay=min(self.command_delay + lag / NS + self.solve_time,
                                          self.period))

    def record_solve(self, solve_time: float) -> None:
        """A solve took ``solve_time`` wall s (a running mean feeds the delay)."""
        self.solve_time += 0.1 * (solve_time - self.solve_time)


class FallbackReport:
    """The fallback state ``/diagnostics`` reports: ``kind`` (none, shifted, lqr or
    brake_and_hold), ``reason`` and ``since_ns`` (sim time it started, None when none)."""

    BRAKE_AND_HOLD = "brake_and_hold"

    def __init__(self):
        self.kind = "none"
        self.reason = ""
        self.since_ns: int | None = None

    def update(self, stamp_ns: int, solver_fallback: str, status: str,
               stop_reason: str = "", stop_since_ns: int | None = None) -> str:
        """After the step at ``stamp_ns``: the core's ``solver_fallback`` (none/shifted/lqr) and
        ``status``, and the safe stop in force (``stop_reason``, empty if none, reported as
        brake_and_hold). A fallback of the solver names itself first. Returns the kind."""
        kind = solver_fallback
        if kind == "none" and stop_reason:
            kind = self.BRAKE_AND_HOLD
        if kind == "none":
            self.since_ns = None
        else:
            if self.since_ns is None or kind != self.kind:
                self.since_ns = (stop_since_ns if kind == self.BRAKE_AND_HOLD
                                 and stop_since_ns is not None else int(stamp_ns))
            self.reason = stop_reason if kind == self.BRAKE_AND_HOLD else status
        self.kind = kind
        return kind


class PublisherPresence:
    """Whether a topic has a publisher, without a graph query on every control step.

    A query (``Node.count_publishers``) took 36-47 us in the lockstep chain, between the
    estimate and its solve. A seen publisher is believed for ``refresh_ns`` of wall time: if it
    left meanwhile, the :class:`ObstacleGate`'s wait times out as for a lost message. No
    publisher is never believed: the graph is asked again on every call, so obstacles are
    waited for from the first estimate after their publisher appears.

    Parameters
    ----------
    refresh_ns : int
        Wall time for which a positive answer stands [ns], >= 0.
    """

    def __init__(self, refresh_ns: int):
        self.refresh_ns = int(refresh_ns)
        self._seen_until_ns: int | None = None
        self.queries = 0

    def present(self, wall_ns: int, count_publishers) -> bool:
        """Whether a publisher is there at ``wall_ns``; ``count_publishers()`` asks the graph."""
        if self._seen_until_ns is not None and wall_ns < self._seen_until_ns:
            return True
        self.queries += 1
        if count_publishers() > 0:
            self._seen_until_ns = int(wall_ns) + self.refresh_ns
            return True
        self._seen_until_ns = None
        return False
