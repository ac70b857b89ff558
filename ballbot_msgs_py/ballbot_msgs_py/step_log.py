"""The controller's step timings in ``/diagnostics``: every step since the last status.

A status once a ``diagnostics_period`` (1 s by default) carries, under :data:`STEP_LOG_KEY`,
one entry per control step since the previous status, so a reader gets every solve time without
a status per step: at 50 Hz those statuses (about 40 key/value pairs each) cost the controller,
the run monitor and a recorder more CPU per period than hpipm's solve.

Format: entries separated by one space, each ``stamp_ns:solve_ms:prepare_ms`` (the estimate's
stamp [ns], the step's solve time and the preparation it used [ms], 0 when it had none).
"""

from __future__ import annotations

from typing import Sequence

#: The diagnostic key of the step log.
STEP_LOG_KEY = "step_log"
#: Entries kept between two statuses at most (the oldest are dropped): 200 s at 50 Hz.
STEP_LOG_LIMIT = 10_000


def format_step_log(entries: Sequence[tuple[int, float, float]]) -> str:
    """``(stamp_ns, solve_ms, prepare_ms)`` entries as the status value."""
    return " ".join(f"{int(stamp)}:{solve:.4f}:{prepare:.4f}" for stamp, solve, prepare in entries)


def parse_step_log(text: str) -> list[tuple[int, float, float]]:
    """The entries of a step log; malformed entries are skipped (a reader of foreign bags)."""
    entries = []
    for item in str(text).split():
        parts = item.split(":")
        if len(parts) != 3:
            continue
        try:
            entries.append((int(parts[0]), float(parts[1]), float(parts[2])))
        except ValueError:
            continue
    return entries
