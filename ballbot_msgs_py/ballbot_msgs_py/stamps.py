"""Stamps as integer nanoseconds: the one home of ``sec * 1e9 + nanosec`` and its inverse.

Every sim-time instant in the graph is an integer number of nanoseconds (so grid tests such as
``stamp_ns % period_ns == 0`` are exact); messages carry ``builtin_interfaces/Time`` (``sec``
int32, ``nanosec`` uint32). These functions take any object with ``sec`` and ``nanosec``
attributes (rclpy messages, ``mcap_ros2`` decoded messages), so this module imports no message
package. Pure.
"""

from __future__ import annotations

from ballbot_msgs_py.errors import MessageError

NS_PER_S = 1_000_000_000
#: The largest instant a builtin_interfaces/Time can carry (its ``sec`` is int32).
MAX_STAMP_NS = (2**31 - 1) * NS_PER_S


def to_ns(stamp) -> int:
    """``sec * 1e9 + nanosec`` of a stamp, unchecked (for stamps already known to be sane)."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def stamp_to_ns(stamp) -> int:
    """Integer nanoseconds of a stamp from outside; negative or malformed stamps are refused.

    Raises
    ------
    MessageError
        ``sec < 0`` or ``nanosec`` outside ``[0, 1e9)``.
    """
    if stamp.sec < 0:
        raise MessageError(f"negative stamp {stamp.sec} s")
    if not 0 <= stamp.nanosec < NS_PER_S:
        raise MessageError(f"stamp nanosec {stamp.nanosec} not in [0, 1e9)")
    return to_ns(stamp)


def split_ns(ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of integer nanoseconds in ``[0, MAX_STAMP_NS]``.

    Raises
    ------
    MessageError
        Outside the range a builtin_interfaces/Time can carry.
    """
    ns = int(ns)
    if not 0 <= ns <= MAX_STAMP_NS:
        raise MessageError(f"stamp {ns} ns out of range")
    return divmod(ns, NS_PER_S)


def set_stamp(stamp, ns: int) -> None:
    """Write integer nanoseconds into a message's stamp field in place (``msg.header.stamp``)."""
    stamp.sec, stamp.nanosec = split_ns(ns)


def seconds_to_ns(seconds: float) -> int:
    """Seconds (float) to the nearest integer nanosecond."""
    return int(round(float(seconds) * NS_PER_S))
