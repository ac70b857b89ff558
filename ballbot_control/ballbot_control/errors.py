"""Errors of the control package. All are user-fixable or input problems and print as one line."""

from __future__ import annotations

from ballbot_msgs_py.errors import BallbotError, ConfigError

__all__ = ["BallbotError", "ConfigError", "InputError"]


class InputError(BallbotError, ValueError):
    """A measurement, command or sample period handed to an estimator or controller is unusable
    (non-finite, wrong shape, non-positive period). The estimator's state is left unchanged."""
