"""The obstacle MarkerArray read straight from its CDR bytes (a ``raw=True`` subscription).

rclpy turns a received MarkerArray into Python objects, one per nested field, before the
callback sees it: each Marker is some twenty objects, and each of the display-only prediction
strips carries eleven ``Point`` objects more. For the two obstacles of ``paper_moving`` (six
markers) that took 0.76 ms per message here; for 40 obstacles, 15 ms (measured with
``rclpy.serialization.deserialize_message``, which uses the same conversion). The controller
needs five numbers per obstacle. :func:`decode_cdr` walks the bytes and reads only those, with
the checks of :func:`ballbot_msgs_py.obstacle_markers.decode` (the same
:func:`~ballbot_msgs_py.obstacle_markers.decode_fields`), so both give the same obstacles and
the same rejections (tests/test_obstacle_cdr.py, against rclpy's own deserializer).

The layout is the one rmw_fastrtps writes (see :mod:`ballbot_msgs_py.cdr`): a 4-byte
encapsulation header, then each field aligned to its size counted from the header's end.
Big-endian CDR is refused with a clear error. Bytes that end early or hold an impossible length
raise :class:`~ballbot_msgs_py.errors.MessageError`, never an index or struct error.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from ballbot_msgs_py.errors import MessageError
from ballbot_msgs_py.obstacle_markers import (NS_VELOCITIES, Decoded, MarkerFields,
                                              decode_fields)

_HEADER = 4
#: plain CDR, little endian: what rmw_fastrtps writes on every platform ROS 2 ships for
_CDR_LE = b"\x00\x01"
_VELOCITIES = NS_VELOCITIES.encode()


class CdrDecoded(NamedTuple):
    """:func:`decode_cdr`'s result: the obstacles, the rejected ones, and the header stamp of
    the first marker (None for an empty array), which stamps a set that holds no obstacle."""

    obstacles: list
    rejected: list
    stamp_ns: int | None


def _text(raw: bytes, cache: dict) -> str:
    text = cache.get(raw)
    if text is None:
        try:
            text = cache[raw] = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise MessageError("obstacle message: a string is not UTF-8") from None
    return text


# the struct readers the walk needs
_U32 = struct.Struct("<I").unpack_from
_HEAD = struct.Struct("<iII").unpack_from       # stamp, then frame_id's length
_IDS = struct.Struct("<3i").unpack_from         # id, type, action
_POSE = struct.Struct("<3d32x3d").unpack_from   # position, (orientation), scale
_XY = struct.Struct("<2d8x").unpack_from        # a Point's x and y


def _pad(pos: int, size: int) -> int:
    """``pos`` aligned to ``size``, counted from the end of the encapsulation header."""
    return pos + (-(pos - _HEADER) % size)


def _string_end(data: bytes, pos: int) -> tuple[int, int]:
    """(start, end) of the string at ``pos`` (aligned here), the NUL excluded."""
    pos = _pad(pos, 4)
    (n,) = _U32(data, pos)
    return pos + 4, pos + 4 + n


def _blob_end(data: bytes, pos: int, item: int, alignment: int) -> int:
    """End of the sequence of ``item``-byte elements at ``pos`` (a length, then the items)."""
    pos = _pad(pos, 4)
    (n,) = _U32(data, pos)
    pos += 4
    if n:
        pos = _pad(pos, alignment) + n * item
    if pos > len(data):
        raise MessageError(f"obstacle message: a sequence of {n} does not fit in the bytes")
    return pos


def _marker(data: bytes, pos: int, texts: dict) -> tuple[MarkerFields, int]:
    """The marker at ``pos`` and where the next one starts. Every field is walked (strings and
    sequences have variable lengths); only the ones the decoder checks are read."""
    pos = _pad(pos, 4)
    sec, nanosec, n = _HEAD(data, pos)
    start, pos = pos + 12, pos + 12 + n
    frame_id = _text(data[start:pos - 1], texts)
    start, pos = _string_end(data, pos)
    ns_raw = data[start:pos - 1]
    pos = _pad(pos, 4)
    oid, mtype, action = _IDS(data, pos)
    pos = _pad(pos + 12, 8)
    values = _POSE(data, pos)
    pos += 80 + 16 + 8 + 1                          # pose, scale; color, lifetime, frame_locked
    pos = _pad(pos, 4)
    (n,) = _U32(data, pos)
    pos += 4
    points = ()
    if n:
        pos = _pad(pos, 8)
        if pos + 24 * n > len(data):
            raise MessageError(f"obstacle message: {n} points do not fit in the bytes")
        if ns_raw == _VELOCITIES:
            points = tuple(_XY(data, pos + 24 * k) for k in range(n))
        pos += 24 * n
    pos = _blob_end(data, pos, 16, 4)            # colors
    pos = _string_end(data, pos)[1]              # texture_resource
    pos = _pad(pos, 4) + 8                          # texture: stamp, frame_id, format, data
    pos = _string_end(data, pos)[1]
    pos = _string_end(data, pos)[1]
    pos = _blob_end(data, pos, 1, 1)
    pos = _blob_end(data, pos, 8, 4)             # uv_coordinates
    pos = _string_end(data, pos)[1]              # text
    pos = _string_end(data, pos)[1]              # mesh_resource
    pos = _string_end(data, pos)[1]              # mesh_file: filename, data
    pos = _blob_end(data, pos, 1, 1) + 1         # mesh_use_embedded_materials
    if pos > len(data):
        raise MessageError(f"obstacle message: the bytes end at {len(data)}, a marker at {pos}")
    return MarkerFields(_text(ns_raw, texts), oid, mtype, action,
                        sec * 1_000_000_000 + nanosec, frame_id, values[0:3], values[3:6],
                        points), pos


def read_markers(data: bytes) -> list[MarkerFields]:
    """Every marker of a serialized visualization_msgs/MarkerArray, as :class:`MarkerFields`.

    Raises
    ------
    MessageError
        Not plain CDR, or bytes that end early or hold an impossible length.
    """
    data = bytes(data)
    if data[0:2] != _CDR_LE:
        raise MessageError(f"obstacle message: encapsulation {data[0:4].hex() or 'missing'} "
                           "is not little-endian CDR")
    texts: dict[bytes, str] = {}
    markers = []
    try:
        (count,) = _U32(data, _HEADER)
        pos = _HEADER + 4
        for _ in range(count):
            marker, pos = _marker(data, pos, texts)
            markers.append(marker)
    except struct.error:
        raise MessageError(f"obstacle message: the bytes end early ({len(data)} bytes, "
                           f"{len(markers)} markers read)") from None
    return markers


def decode_cdr(data: bytes, frame_id: str | None = None, tolerance: float = 1e-6) -> CdrDecoded:
    """:func:`~ballbot_msgs_py.obstacle_markers.decode` of a MarkerArray's CDR bytes.

    Parameters
    ----------
    data : bytes
        The serialized MarkerArray (what a ``raw=True`` subscription hands its callback).
    frame_id, tolerance
        As for :func:`~ballbot_msgs_py.obstacle_markers.decode`.

    Returns
    -------
    CdrDecoded
        ``(obstacles, rejected, stamp_ns)``.

    Raises
    ------
    MessageError
        Bytes that are not a MarkerArray (see :func:`read_markers`).
    """
    markers = read_markers(data)
    decoded: Decoded = decode_fields(markers, frame_id, tolerance)
    return CdrDecoded(decoded.obstacles, decoded.rejected,
                      markers[0].stamp_ns if markers else None)
