"""Pairing measurements with the wheel-torque command in force (lockstep items 2-3 of
docs/ARCHITECTURE.md). Pure: integer-nanosecond sim stamps in, ready-to-process samples out.

A measurement at ``t`` is paired with the command of the largest stamp strictly below ``t`` (the
command applied over the interval ending at ``t``). In lockstep mode a measurement is *held* until
a command with stamp >= the last control instant before ``t``, ``floor((t - 1) / T_c) * T_c``, has
arrived, so the result never depends on which topic's message happened to arrive first. In
real-time mode nothing waits: the latest command received is used (zero torque before the first).
The very first measurement initializes the observer and needs no command.

In real time a command's stamp is the control instant it answers, not the instant the plant
starts applying it. The real-time sim integrates each measurement step when the wall clock
reaches the step's end, with the newest torque received by then, so a command that reaches it
within (t, t + step] is in force over that whole step. With the measurement path delayed (a
20 ms relay), the command answering t_k arrives about 28 ms after t_k, and pairing by its stamp
attributed it to measurements taken before it acted; the observer's disturbance then chased the
error and the robot fell (docs/RELIABILITY.md). So a real-time command can carry
``in_force_ns``, the sim time it takes effect, estimated by :class:`SimClockFollower` from
``/clock``, and is paired by that.
"""

from __future__ import annotations

import bisect
import enum
from collections import deque
from dataclasses import dataclass

import numpy as np

from ballbot_msgs_py.config import require

MODES = ("lockstep", "realtime")


class Arrival(enum.Enum):
    """What :meth:`CommandPairing.add_measurement` did with a measurement."""

    QUEUED = "queued"              # new stamp, will be processed (maybe after a wait)
    RESEND = "resend"              # same stamp as the last processed one: re-publish its estimate
    DUPLICATE_PENDING = "pending"  # same stamp as a measurement still held: ignored
    OUT_OF_ORDER = "out_of_order"  # older than one already received: dropped
    OVERFLOW = "overflow"          # too many held measurements: dropped


@dataclass(frozen=True)
class PairingConfig:
    """``control_period_ns`` [ns] > 0; ``mode`` lockstep|realtime; ``torque_limit`` [N m] > 0
    (commands are clipped to it, as the plant does); ``max_pending`` held measurements."""

    control_period_ns: int = 20_000_000
    mode: str = "lockstep"
    torque_limit: float = 5.0
    max_pending: int = 2000

    def __post_init__(self) -> None:
        require(self.control_period_ns > 0, "control_rate", "gives a control period of 0 ns")
        require(self.mode in MODES, "mode", f"must be one of {', '.join(MODES)}, got {self.mode!r}")
        require(self.torque_limit > 0, "torque_limit", f"must be > 0 N m, got {self.torque_limit}")
        require(self.max_pending >= 1, "max_pending", f"must be >= 1, got {self.max_pending}")


@dataclass(frozen=True)
class Sample:
    """One measurement ready for the observer: ``dt_ns`` is 0 for the first (initialization)."""

    stamp_ns: int
    q: np.ndarray       # (5,)
    u: np.ndarray       # (3,) saturated command in force over (stamp - dt, stamp]
    dt_ns: int
    command_stamp_ns: int | None  # the paired command's stamp, or in real time the step it was in
                                  # force from; None if none (zero torque)


class CommandPairing:
    """Queue of measurements and history of commands, both on sim-time stamps [ns]."""

    def __init__(self, config: PairingConfig):
        self.config = config
        self._latest_stamp: int | None = None
        self._cmd_stamps: list[int] = []    # the instant each command is in force from
        self._cmd_values: list[np.ndarray] = []
        self._pending: deque[tuple[int, np.ndarray]] = deque()
        self.last_processed_ns: int | None = None

    @property
    def pending(self) -> int:
        """Number of measurements held."""
        return len(self._pending)

    @property
    def latest_command_ns(self) -> int | None:
        """Stamp of the newest command recorded (None before the first)."""
        return self._latest_stamp

    def add_command(self, stamp_ns: int, u, in_force_ns: int | None = None) -> bool:
        """Record a command; False (and ignored) if its stamp is not newer than the latest one
        (an exact repeat is a controller resend, older is out of order).

        ``in_force_ns``: the sim time [ns] the plant starts applying it (real time; None: its
        stamp). A command is never in force before its stamp, nor before the previous one; one
        in force from the same instant as the previous one replaces it, as the plant applies
        only the newest.
        """
        if self._latest_stamp is not None and stamp_ns <= self._latest_stamp:
            return False
        self._latest_stamp = int(stamp_ns)
        key = int(stamp_ns) if in_force_ns is None else max(int(stamp_ns), int(in_force_ns))
        limit = self.config.torque_limit
        value = np.clip(np.asarray(u, dtype=float), -limit, limit)
        if self._cmd_stamps and key <= self._cmd_stamps[-1]:
            self._cmd_values[-1] = value
            return True
        self._cmd_stamps.append(key)
        self._cmd_values.append(value)
        return True

    def add_measurement(self, stamp_ns: int, q) -> Arrival:
        """Queue a measurement, or classify it as a resend / duplicate / out of order / overflow."""
        newest = self._pending[-1][0] if self._pending else self.last_processed_ns
        if self._pending and stamp_ns == newest:
            return Arrival.DUPLICATE_PENDING
        if self.last_processed_ns is not None and stamp_ns == self.last_processed_ns:
            return Arrival.RESEND
        if newest is not None and stamp_ns < newest:
            return Arrival.OUT_OF_ORDER
        if len(self._pending) >= self.config.max_pending:
            return Arrival.OVERFLOW
        self._pending.append((int(stamp_ns), np.asarray(q, dtype=float)))
        return Arrival.QUEUED

    def required_command_ns(self, stamp_ns: int) -> int:
        """The last control instant strictly before ``stamp_ns`` (lockstep waits for it)."""
        period = self.config.control_period_ns
        return ((stamp_ns - 1) // period) * period

    def _ready(self, stamp_ns: int) -> bool:
        if self.last_processed_ns is None or self.config.mode == "realtime":
            return True
        latest = self.latest_command_ns
        return latest is not None and latest >= self.required_command_ns(stamp_ns)

    def _command_before(self, stamp_ns: int) -> tuple[int | None, np.ndarray]:
        i = bisect.bisect_left(self._cmd_stamps, stamp_ns) - 1
        if i < 0:
            return None, np.zeros(3)
        # forget commands older than the one in force now; they cannot be needed again
        if i > 0:
            del self._cmd_stamps[:i]
            del self._cmd_values[:i]
        return self._cmd_stamps[0], self._cmd_values[0]

    def pop_ready(self) -> list[Sample]:
        """All held measurements that can be processed now, oldest first."""
        out: list[Sample] = []
        while self._pending and self._ready(self._pending[0][0]):
            stamp, q = self._pending.popleft()
            cmd_stamp, u = self._command_before(stamp)
            dt = 0 if self.last_processed_ns is None else stamp - self.last_processed_ns
            out.append(Sample(stamp, q, u, dt, cmd_stamp))
            self.last_processed_ns = stamp
        return out


class SimClockFollower:
    """Sim time now [ns], in real time: the newest ``/clock`` stamp plus the wall time since it
    arrived, at most ``max_extrapolation_ns`` (so a sim that stalls is not run ahead of).

    Parameters
    ----------
    max_extrapolation_ns : int
        Longest wall time [ns] added to the newest ``/clock`` stamp; at least the ``/clock``
        period (``eso_node`` passes the control period, which that period divides).
    step_ns : int
        The plant's measurement step [ns]: :meth:`in_force` rounds down to it.
    """

    def __init__(self, max_extrapolation_ns: int, step_ns: int):
        require(max_extrapolation_ns > 0, "control_rate", "gives an extrapolation limit of 0 ns")
        require(step_ns > 0, "measurement_rate", "gives a measurement period of 0 ns")
        self.max_extrapolation_ns = int(max_extrapolation_ns)
        self.step_ns = int(step_ns)
        self._clock_ns: int | None = None
        self._wall_ns = 0

    def observe(self, clock_ns: int, wall_ns: int) -> None:
        """A ``/clock`` message stamped ``clock_ns`` arrived at monotonic wall ``wall_ns``."""
        if self._clock_ns is None or clock_ns > self._clock_ns:
            self._clock_ns, self._wall_ns = int(clock_ns), int(wall_ns)

    def now(self, wall_ns: int) -> int | None:
        """The sim time at monotonic wall ``wall_ns``; None before the first ``/clock``."""
        if self._clock_ns is None:
            return None
        return self._clock_ns + min(max(int(wall_ns) - self._wall_ns, 0),
                                    self.max_extrapolation_ns)

    def in_force(self, wall_ns: int) -> int | None:
        """The start of the plant step a command arriving at ``wall_ns`` is applied over:
        :meth:`now` rounded down to the step grid (None before the first ``/clock``). Paired by
        "the largest instant strictly below the measurement", it answers the measurement that
        ends that step and those after it."""
        t = self.now(wall_ns)
        return None if t is None else (t // self.step_ns) * self.step_ns
