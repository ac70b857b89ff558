"""Pairing measurements with the wheel-torque command in force (lockstep items 2-3 of
docs/ARCHITECTURE.md). Pure: integer-nanosecond sim stamps in, ready-to-process samples out.

A measurement at ``t`` is paired with the command of the largest stamp strictly below ``t`` (the
command applied over the interval ending at ``t``). In lockstep mode a measurement is *held* until
a command with stamp >= the last control instant before ``t``, ``floor((t - 1) / T_c) * T_c``, has
arrived, so the result never depends on which topic's message happened to arrive first. In
real-time mode nothing waits: the latest command received is used (zero torque before the first).
The very first measurement initializes the observer and needs no command.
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
    command_stamp_ns: int | None  # stamp of the paired command, None if none (zero torque)


class CommandPairing:
    """Queue of measurements and history of commands, both on sim-time stamps [ns]."""

    def __init__(self, config: PairingConfig):
        self.config = config
        self._cmd_stamps: list[int] = []
        self._cmd_values: list[np.ndarray] = []
        self._pending: deque[tuple[int, np.ndarray]] = deque()
        self.last_processed_ns: int | None = None

    @property
    def pending(self) -> int:
        """Number of measurements held."""
        return len(self._pending)

    @property
    def latest_command_ns(self) -> int | None:
        return self._cmd_stamps[-1] if self._cmd_stamps else None

    def add_command(self, stamp_ns: int, u) -> bool:
        """Record a command; False (and ignored) if its stamp is not newer than the latest one
        (an exact repeat is a controller resend, older is out of order)."""
        if self._cmd_stamps and stamp_ns <= self._cmd_stamps[-1]:
            return False
        limit = self.config.torque_limit
        self._cmd_stamps.append(int(stamp_ns))
        self._cmd_values.append(np.clip(np.asarray(u, dtype=float), -limit, limit))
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
