"""Errors of the simulator that stop a run (besides bad configuration, a ConfigError)."""

from __future__ import annotations

from ballbot_msgs_py.errors import BallbotError

#: Process exit code of a run stopped by a :class:`SimError` (bad configuration exits 2).
EXIT_SIM_ERROR = 1


class SimError(BallbotError):
    """The simulation cannot go on: a non-finite plant state, or no peers within start_timeout."""
