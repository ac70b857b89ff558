"""Errors of the obstacle package. All are user-fixable and print as one line."""

from __future__ import annotations

from ballbot_msgs_py.errors import ConfigError


class ScenarioError(ConfigError):
    """A scenario file is missing, unreadable or does not follow the schema.

    The message starts with the file name and names the offending key, e.g.
    ``paper_static.yaml: obstacles[1].radius: must be > 0, got -0.3``.
    """
