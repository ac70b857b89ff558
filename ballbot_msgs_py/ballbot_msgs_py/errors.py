"""Errors of the ballbot packages that a user can cause and fix (bad files, bad parameters)."""

from __future__ import annotations


class BallbotError(Exception):
    """Base class: a problem the user can fix. Commands print it as one line and exit non-zero."""


class ConfigError(BallbotError, ValueError):
    """A configuration value, key or file is invalid. The message names the offending field."""


class MessageError(ValueError):
    """A message is malformed: wrong names, wrong sizes, non-finite values or a bad stamp.

    Not a :class:`BallbotError`: nodes drop such a message (with a rate-limited warning) and
    keep running.
    """


class BagError(BallbotError):
    """A bag cannot be read or written."""


class ScenarioError(ConfigError):
    """A scenario file is missing, unreadable or does not follow the schema.

    The message starts with the file name and names the offending key, e.g.
    ``paper_static.yaml: obstacles[1].radius: must be > 0, got -0.3``.
    """
