"""Serialized (CDR) forms of the messages a node builds every control period, without rclpy.

rclpy builds a message as Python objects, one per nested field, and converts them to C on
``publish``: for the controller's predicted path (11 poses) that took 0.19 ms per period with
the machine warm (0.13 ms building, 0.06 ms converting), several times more after an idle
wait, where hpipm's feedback solve takes about as long. ``Publisher.publish`` also takes the
serialized bytes, which it hands to the middleware as they are (2 us). The encoders here write
those bytes directly: the bytes of ``rclpy.serialization.serialize_message`` of the message that
:mod:`ballbot_msgs_py.conversions` builds, except the alignment padding, which rclpy leaves
uninitialized and these set to zero (tests/test_cdr.py).

The format is the one rmw_fastrtps uses: a 4-byte encapsulation header (CDR, little endian),
then each field aligned to its own size (8 for float64) counted from the end of that header;
strings are a uint32 length that counts the terminating NUL, the bytes, and the NUL.
"""

from __future__ import annotations

import struct
from typing import Any, Sequence

import numpy as np

from ballbot_msgs_py.errors import MessageError
from ballbot_msgs_py.stamps import split_ns
from ballbot_msgs_py.topics import ODOM_FRAME

#: CDR_LE encapsulation: representation id 0x0001, options 0.
ENCAPSULATION = b"\x00\x01\x00\x00"

#: builtin_interfaces/Time; a uint32 (lengths, counts); geometry_msgs/Pose (7 float64)
STAMP = struct.Struct("<iI")
UINT32 = struct.Struct("<I")
POSE = struct.Struct("<7d")


def encode_string(text: str) -> bytes:
    """A CDR string: its length with the NUL, the UTF-8 bytes, the NUL."""
    data = text.encode("utf-8")
    return UINT32.pack(len(data) + 1) + data + b"\x00"


def pad(buffer: bytearray, alignment: int) -> None:
    """Zero bytes up to the next multiple of ``alignment``, counted after the encapsulation."""
    buffer += b"\x00" * (-(len(buffer) - len(ENCAPSULATION)) % alignment)


def path_positions(times_ns: Sequence[int], positions: Any) -> np.ndarray:
    """A path's positions checked against its ``times_ns``, as (N, 3) [m] (z = 0 for (N, 2)).

    Raises
    ------
    MessageError
        On a shape that does not match ``times_ns``, or a non-finite position.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] not in (2, 3) or pos.shape[0] != len(times_ns):
        raise MessageError(f"path: positions of shape {pos.shape} for {len(times_ns)} times")
    if not np.isfinite(pos).all():
        raise MessageError("path: non-finite position")
    if pos.shape[1] == 2:
        pos = np.column_stack([pos, np.zeros(len(pos))])
    return pos


def path_cdr(times_ns: Sequence[int], positions: Any, frame_id: str = ODOM_FRAME,
             stamp_ns: int = 0) -> bytes:
    """nav_msgs/Path as CDR bytes: :func:`~ballbot_msgs_py.conversions.path_msg`, serialized.

    Parameters
    ----------
    times_ns : sequence of int, length N
        Each pose's stamp [ns of sim time].
    positions : array_like, shape (N, 2) or (N, 3)
        Each pose's position [m]; z is 0 for (N, 2). Orientations are the identity.
    frame_id : str
        The frame of the path and of every pose.
    stamp_ns : int
        The path's header stamp [ns].

    Raises
    ------
    MessageError
        On a shape that does not match ``times_ns``, or a non-finite position.
    """
    pos = path_positions(times_ns, positions)
    frame = encode_string(frame_id)
    out = bytearray(ENCAPSULATION)
    out += STAMP.pack(*split_ns(int(stamp_ns)))
    out += frame
    pad(out, 4)
    out += UINT32.pack(len(times_ns))
    for t, (x, y, z) in zip(times_ns, pos.tolist()):
        pad(out, 4)
        out += STAMP.pack(*split_ns(int(t)))
        out += frame
        pad(out, 8)
        out += POSE.pack(x, y, z, 0.0, 0.0, 0.0, 1.0)
    return bytes(out)
