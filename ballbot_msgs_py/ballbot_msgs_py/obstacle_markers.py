"""The obstacle picture on ``ballbot/obstacles`` (visualization_msgs/MarkerArray): encode, decode.

Convention
----------
One MarkerArray is the *complete* current set of obstacles at one instant. For every obstacle,
with a stable integer ``id`` (scenario obstacles: their index in the file; tracked robots: an
offset, 1000 by default, plus their index), it holds three markers, all with the same
``header.stamp`` (sim time, the instant the centre holds) and ``header.frame_id`` (``odom``):

``ns = "obstacles"``, ``type = CYLINDER``, ``action = ADD``
    ``pose.position.x, y`` = centre at ``header.stamp`` [m]; ``pose.position.z`` = half the
    height; identity orientation. ``scale.x = scale.y`` = diameter = 2 * radius [m];
    ``scale.z`` = a small display height (0.1 m by default).
``ns = "obstacle_velocities"``, ``type = ARROW``, ``action = ADD``, same ``id``
    ``points = [centre, centre + v * 1 s]``: the velocity [m/s] is ``points[1] - points[0]``.
``ns = "obstacle_predictions"``, ``type = LINE_STRIP``, ``action = ADD``, same ``id``
    ``points`` = predicted centres ``c + v * tau`` for ``tau`` evenly spaced over
    ``[0, horizon]``, for display only.

An obstacle that disappeared since the previous message gets one ``action = DELETE`` marker per
namespace with its id, so RViz and Foxglove remove it; decoders skip DELETE markers.

:func:`decode` validates each obstacle: non-finite numbers, a radius that is not > 0, unequal
``scale.x``/``scale.y``, a missing or malformed arrow, an arrow not starting at the centre, or
markers of one id with different stamps -> that obstacle is rejected (the reasons are returned
so nodes can warn); the others are kept. The constant-velocity prediction
``c(t) = c + v (t - stamp)`` follows from centre, velocity and stamp alone.

Imports message classes only (no rclpy node machinery).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from typing import NamedTuple

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from ballbot_msgs_py.stamps import split_ns, to_ns

NS_OBSTACLES = "obstacles"
NS_VELOCITIES = "obstacle_velocities"
NS_PREDICTIONS = "obstacle_predictions"
NAMESPACES = (NS_OBSTACLES, NS_VELOCITIES, NS_PREDICTIONS)

_STATIC_COLOR = (0.1, 0.7, 0.2, 0.8)
_MOVING_COLOR = (0.1, 0.3, 0.9, 0.8)
_ARROW_COLOR = (0.9, 0.5, 0.0, 1.0)
_PREDICTION_COLOR = (0.5, 0.5, 0.9, 0.6)


@dataclasses.dataclass(frozen=True, eq=False)
class ObstacleEstimate:
    """One obstacle as the controller sees it.

    Attributes
    ----------
    id : int
        Stable obstacle id.
    position : numpy.ndarray, shape (2,)
        Centre at ``stamp_ns`` [m], read-only.
    velocity : numpy.ndarray, shape (2,)
        Velocity [m/s], read-only.
    radius : float
        Disc radius [m], > 0.
    stamp_ns : int
        Sim time at which ``position`` holds [ns].
    """

    id: int
    position: np.ndarray
    velocity: np.ndarray
    radius: float
    stamp_ns: int

    def __post_init__(self):
        for name in ("position", "velocity"):
            arr = np.array(getattr(self, name), dtype=float).reshape(2)
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "id", int(self.id))
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "stamp_ns", int(self.stamp_ns))

    def position_at(self, t_ns: int | float) -> np.ndarray:
        """Constant-velocity centre at sim time ``t_ns`` [ns], shape (2,) [m]."""
        return self.position + self.velocity * ((t_ns - self.stamp_ns) * 1e-9)

    def __repr__(self) -> str:
        return (f"ObstacleEstimate(id={self.id}, position={self.position.tolist()}, "
                f"velocity={self.velocity.tolist()}, radius={self.radius}, "
                f"stamp_ns={self.stamp_ns})")


class Rejected(NamedTuple):
    """An obstacle refused by :func:`decode`: its id and why."""

    id: int
    reason: str


class Decoded(NamedTuple):
    """Result of :func:`decode`: the valid obstacles (sorted by id) and the rejected ones."""

    obstacles: list[ObstacleEstimate]
    rejected: list[Rejected]


def _color(rgba: tuple[float, float, float, float]) -> ColorRGBA:
    return ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _base(ns: str, oid: int, mtype: int, action: int, sec: int, nanosec: int,
          frame_id: str) -> Marker:
    m = Marker()
    m.header.stamp.sec = sec
    m.header.stamp.nanosec = nanosec
    m.header.frame_id = frame_id
    m.ns = ns
    m.id = oid
    m.type = mtype
    m.action = action
    m.pose.orientation.w = 1.0
    return m


def encode(obstacles: Sequence[ObstacleEstimate], stamp_ns: int, frame_id: str = "odom",
           horizon: float = 2.0, *, prediction_points: int = 11, height: float = 0.1,
           deleted_ids: Iterable[int] = ()) -> MarkerArray:
    """Build the MarkerArray of the convention above.

    Parameters
    ----------
    obstacles : sequence of ObstacleEstimate
        Their ``stamp_ns`` should equal ``stamp_ns`` (centres at the message instant).
    stamp_ns : int
        header.stamp of every marker [ns of sim time].
    frame_id : str
        header.frame_id of every marker.
    horizon : float
        Length of the predicted LINE_STRIP [s], >= 0.
    prediction_points : int
        Points in each LINE_STRIP, >= 2.
    height : float
        Display height of the cylinders (scale.z) [m].
    deleted_ids : iterable of int
        Ids of obstacles that disappeared: one DELETE marker per namespace each.
    """
    stamp_ns = int(stamp_ns)
    sec, nanosec = split_ns(stamp_ns)
    taus = np.linspace(0.0, float(horizon), max(int(prediction_points), 2))
    markers: list[Marker] = []
    append = markers.append
    z_arrow = float(height)
    for ob in obstacles:
        x, y = float(ob.position[0]), float(ob.position[1])
        vx, vy = float(ob.velocity[0]), float(ob.velocity[1])
        moving = vx != 0.0 or vy != 0.0
        cyl = _base(NS_OBSTACLES, ob.id, Marker.CYLINDER, Marker.ADD, sec, nanosec, frame_id)
        cyl.pose.position.x = x
        cyl.pose.position.y = y
        cyl.pose.position.z = 0.5 * height
        d = 2.0 * ob.radius
        cyl.scale.x = d
        cyl.scale.y = d
        cyl.scale.z = float(height)
        cyl.color = _color(_MOVING_COLOR if moving else _STATIC_COLOR)
        append(cyl)
        arrow = _base(NS_VELOCITIES, ob.id, Marker.ARROW, Marker.ADD, sec, nanosec, frame_id)
        arrow.points = [Point(x=x, y=y, z=z_arrow), Point(x=x + vx, y=y + vy, z=z_arrow)]
        arrow.scale.x = 0.02   # shaft diameter
        arrow.scale.y = 0.05   # head diameter
        arrow.scale.z = 0.05   # head length
        arrow.color = _color(_ARROW_COLOR)
        append(arrow)
        line = _base(NS_PREDICTIONS, ob.id, Marker.LINE_STRIP, Marker.ADD, sec, nanosec, frame_id)
        px = (x + vx * taus).tolist()
        py = (y + vy * taus).tolist()
        line.points = [Point(x=a, y=b, z=0.0) for a, b in zip(px, py)]
        line.scale.x = 0.01    # line width
        line.color = _color(_PREDICTION_COLOR)
        append(line)
    for oid in deleted_ids:
        for ns in NAMESPACES:
            append(_base(ns, int(oid), Marker.CYLINDER if ns == NS_OBSTACLES else Marker.ARROW
                         if ns == NS_VELOCITIES else Marker.LINE_STRIP, Marker.DELETE,
                         sec, nanosec, frame_id))
    msg = MarkerArray()
    msg.markers = markers
    return msg


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class MarkerFields(NamedTuple):
    """What :func:`decode_fields` reads of one marker, from a Marker or from its CDR bytes
    (:mod:`ballbot_msgs_py.obstacle_cdr`): one home for the checks of both."""

    ns: str
    id: int
    type: int
    action: int
    stamp_ns: int
    frame_id: str
    position: tuple[float, float, float]
    scale: tuple[float, float, float]
    points: tuple[tuple[float, float], ...]   # (x, y) of each point, read for the arrows only


def marker_fields(m: Marker) -> MarkerFields:
    """:class:`MarkerFields` of a visualization_msgs/Marker."""
    pos, scale = m.pose.position, m.scale
    points = tuple((p.x, p.y) for p in m.points) if m.ns == NS_VELOCITIES else ()
    return MarkerFields(m.ns, m.id, m.type, m.action, to_ns(m.header.stamp), m.header.frame_id,
                        (pos.x, pos.y, pos.z), (scale.x, scale.y, scale.z), points)


def decode(msg: MarkerArray, frame_id: str | None = None,
           tolerance: float = 1e-6) -> Decoded:
    """Recover the obstacles of a MarkerArray that follows the convention above.

    Parameters
    ----------
    msg : visualization_msgs.msg.MarkerArray
    frame_id : str, optional
        If given, obstacles in another frame are rejected.
    tolerance : float
        Allowed mismatch [m] between arrow start and centre, and between scale.x and scale.y.

    Returns
    -------
    Decoded
        ``(obstacles, rejected)``: valid obstacles sorted by id, and (id, reason) of the others.
    """
    return decode_fields([marker_fields(m) for m in msg.markers], frame_id, tolerance)


def decode_fields(markers: Iterable[MarkerFields], frame_id: str | None = None,
                  tolerance: float = 1e-6) -> Decoded:
    """:func:`decode` of markers already read into :class:`MarkerFields`."""
    cylinders: dict[int, MarkerFields] = {}
    arrows: dict[int, MarkerFields] = {}
    bad: dict[int, str] = {}
    for m in markers:
        if m.action != Marker.ADD:
            continue
        if m.ns == NS_OBSTACLES:
            table, kind = cylinders, Marker.CYLINDER
        elif m.ns == NS_VELOCITIES:
            table, kind = arrows, Marker.ARROW
        else:
            continue
        if m.type != kind:
            bad.setdefault(m.id, f"marker in ns {m.ns!r} has type {m.type}, expected {kind}")
        elif m.id in table:
            bad.setdefault(m.id, f"duplicate id in ns {m.ns!r}")
        else:
            table[m.id] = m
    obstacles: list[ObstacleEstimate] = []
    rejected: list[Rejected] = []
    for oid in sorted(set(cylinders) | set(arrows) | set(bad)):
        reason = bad.get(oid) or _check(cylinders.get(oid), arrows.get(oid), frame_id, tolerance)
        if reason:
            rejected.append(Rejected(oid, reason))
            continue
        cyl, arrow = cylinders[oid], arrows[oid]
        (x0, y0), (x1, y1) = arrow.points
        obstacles.append(ObstacleEstimate(oid, cyl.position[0:2], (x1 - x0, y1 - y0),
                                          0.5 * cyl.scale[0], cyl.stamp_ns))
    return Decoded(obstacles, rejected)


def _check(cyl: MarkerFields | None, arrow: MarkerFields | None, frame_id: str | None,
           tolerance: float) -> str:
    """Reason to reject one obstacle's markers, or '' when they are valid."""
    if cyl is None:
        return "velocity arrow without a cylinder"
    if arrow is None:
        return "missing velocity arrow"
    (px, py, pz), (sx, sy, sz) = cyl.position, cyl.scale
    if not _finite(px, py, pz, sx, sy, sz):
        return "non-finite cylinder pose or scale"
    if not sx > 0.0:
        return f"radius must be > 0, got {0.5 * sx}"
    if abs(sx - sy) > tolerance:
        return f"scale.x {sx} != scale.y {sy}"
    if len(arrow.points) != 2:
        return f"velocity arrow has {len(arrow.points)} points, expected 2"
    (x0, y0), (x1, y1) = arrow.points
    if not _finite(x0, y0, x1, y1):
        return "non-finite velocity arrow"
    if abs(x0 - px) > tolerance or abs(y0 - py) > tolerance:
        return "velocity arrow does not start at the centre"
    if cyl.stamp_ns != arrow.stamp_ns:
        return "cylinder and arrow stamps differ"
    if frame_id is not None and (cyl.frame_id != frame_id or arrow.frame_id != frame_id):
        return f"frame {cyl.frame_id!r} is not {frame_id!r}"
    return ""
