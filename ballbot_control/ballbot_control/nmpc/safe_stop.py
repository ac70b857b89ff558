"""The safe stop of the NMPC node: brake to rest, then hold a frozen point clear of obstacles.

Pure (numpy). A safe stop starts when the obstacle picture is lost, a velocity command goes
stale, or a timed path's timing runs out with the robot still away from its end. On entry,
:class:`SafeStop` freezes one reference: a :class:`~ballbot_control.reference.trajectory.
BrakingReference` from the estimate's position and velocity at ``deceleration`` to its rest
point, that point moved clear of the known obstacles by ``hold_clearance`` beyond their safety
radius. The NMPC then tracks (hold point, zero velocity) with the obstacles still in its CBF.
The hold point is never re-anchored to the (drifting, disturbance-shaken) estimate; it is
released only when every cause has cleared, and the active reference then resumes.

Why the clearance (docs/RELIABILITY.md): a rest point on the CBF's boundary makes the NMPC
hold the robot against the barrier while D(t) shakes it. The disturbance estimate is held over
the horizon, the barrier forbids the ball the small motions that balance needs, and the robot
was measured leaving its hold at up to 0.8 m/s with 15 deg of tilt. ``hold_clearance`` keeps
the barrier inactive while holding.

Obstacles while lost (:func:`held_obstacles`): each last known obstacle moves on at its last
velocity for at most ``extrapolation_ns`` past its stamp (the controller's horizon by default:
what it had already committed to predicting), then stands still there. Static obstacles are
unchanged; a moving one neither vanishes nor is swept across the map by an unbounded
constant-velocity prediction.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from ballbot_control.reference.trajectory import BrakingReference
from ballbot_msgs_py.config import require
from ballbot_msgs_py.obstacle_markers import ObstacleEstimate
from ballbot_msgs_py.stamps import NS_PER_S as NS


class StopCause(enum.Enum):
    """Why the robot stops; the value is the text reported in ``/diagnostics``."""

    OBSTACLES_LOST = "obstacle messages lost"
    CMD_VEL_STALE = "cmd_vel stale"
    PATH_EXPIRED = "timed path expired away from its end"


FAULTS = (StopCause.OBSTACLES_LOST, StopCause.PATH_EXPIRED)   # reported as brake_and_hold


@dataclass(frozen=True)
class SafeStopConfig:
    """Safe-stop parameters. Units: m/s^2, m, ns.

    ``deceleration``: braking of the stop reference (0.5 m/s^2 is a lean of about 3 deg);
    ``hold_clearance``: distance kept between the hold point and each obstacle's safety radius
    (radius + ``obstacle_margin``, the NMPC's robot radius plus safety margin);
    ``extrapolation_ns``: how long lost obstacles keep moving; ``arrival_tolerance``: a timed
    path that ends with the robot closer than this (plus its stopping distance) to its last pose
    is simply held there (:class:`PathExpiry`).
    """

    deceleration: float = 0.5
    hold_clearance: float = 0.05
    obstacle_margin: float = 0.02
    extrapolation_ns: int = 500_000_000
    arrival_tolerance: float = 0.3

    def __post_init__(self):
        require(self.deceleration > 0.0, "stop_deceleration",
                f"must be > 0 m/s^2, got {self.deceleration}")
        require(self.hold_clearance >= 0.0, "hold_clearance",
                f"must be >= 0 m, got {self.hold_clearance}")
        require(self.obstacle_margin >= 0.0, "obstacle_margin",
                f"must be >= 0 m, got {self.obstacle_margin}")
        require(self.extrapolation_ns >= 0, "extrapolation", "must be >= 0 s")
        require(self.arrival_tolerance >= 0.0, "arrival_tolerance",
                f"must be >= 0 m, got {self.arrival_tolerance}")


def held_obstacles(obstacles, t_ns: int, extrapolation_ns: int) -> list[ObstacleEstimate]:
    """The last known ``obstacles`` as seen at ``t_ns``: moved on at their velocity for at most
    ``extrapolation_ns`` past their stamps, then standing still (velocity 0), stamped ``t_ns``."""
    out = []
    for ob in obstacles:
        since = max(int(t_ns) - int(ob.stamp_ns), 0)
        moving = since < extrapolation_ns
        shift = min(since, int(extrapolation_ns)) / NS
        velocity = np.array(ob.velocity, dtype=float) if moving else np.zeros(2)
        out.append(ObstacleEstimate(ob.id, np.asarray(ob.position, dtype=float)
                                    + shift * np.asarray(ob.velocity, dtype=float),
                                    velocity, float(ob.radius), int(t_ns)))
    return out


def final_positions(obstacles, extrapolation_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Where ``obstacles`` come to stand under :func:`held_obstacles`: centres (M, 2) [m] and
    radii (M,) [m]."""
    if not obstacles:
        return np.zeros((0, 2)), np.zeros(0)
    t = extrapolation_ns / NS
    centres = np.array([np.asarray(ob.position, float) + t * np.asarray(ob.velocity, float)
                        for ob in obstacles])
    return centres, np.array([float(ob.radius) for ob in obstacles])


def clear_point(point, centres, radii, distance: float, away_from=None,
                passes: int = 50) -> np.ndarray:
    """``point`` (2,) moved radially out of every disc ``radii + distance`` around ``centres``
    (M, 2). A point at a centre moves towards ``away_from`` (2,) (else +x). A few passes settle
    overlapping discs; a point boxed in by several discs may stay inside one (the CBF still
    guards it)."""
    p = np.asarray(point, dtype=float).reshape(2).copy()
    centres = np.asarray(centres, dtype=float).reshape(-1, 2)
    radii = np.asarray(radii, dtype=float).reshape(-1) + distance
    for _ in range(passes):
        moved = False
        for c, r in zip(centres, radii):
            d = p - c
            n = float(np.hypot(*d))
            if n >= r:
                continue
            if n < 1e-9:
                d = (np.asarray(away_from, dtype=float) - c) if away_from is not None else None
                if d is None or float(np.hypot(*d)) < 1e-9:
                    d = np.array([1.0, 0.0])
                n = float(np.hypot(*d))
            p = c + d / n * r
            moved = True
        if not moved:
            break
    return p


class PathExpiry:
    """Whether the active timed path has expired away from its end.

    Each timed path is judged once, at the first control instant past its last stamp: if the
    robot is then farther from the last pose than ``tolerance`` [m] plus its stopping distance
    at ``deceleration`` [m/s^2], the path has expired: a safe stop, rather than a dash to a far
    end point. Otherwise the robot reaches the end while braking anyway, and the path's end is
    simply held (a robot on time, or nearly). The verdict stands until another path (another
    end) is active.
    """

    def __init__(self, tolerance: float, deceleration: float):
        self.tolerance = float(tolerance)
        self.deceleration = float(deceleration)
        self._judged: tuple | None = None
        self.expired = False

    def check(self, end, t_ns: int, x) -> bool:
        """``end``: (last stamp [ns], last pose (2,) [m]) of the active timed path, or None;
        ``x`` (>= 7,) the estimate ``[x, y, ., ., ., vx, vy, ...]`` at control instant ``t_ns``."""
        if end is None:
            self._judged, self.expired = None, False
            return False
        key = (int(end[0]), tuple(np.asarray(end[1], dtype=float).reshape(2)))
        if key != self._judged:
            self.expired = False
            if t_ns <= key[0]:
                return False
            x = np.asarray(x, dtype=float).reshape(-1)
            gap = float(np.hypot(key[1][0] - x[0], key[1][1] - x[1]))
            reach = BrakingReference.stopping_distance(float(np.hypot(x[5], x[6])),
                                                       self.deceleration)
            self._judged, self.expired = key, gap > self.tolerance + reach
        return self.expired


class SafeStop:
    """The frozen brake-and-hold reference (see the module docstring).

    :meth:`update` at every control instant with the causes in force; it returns the reference
    to track (None: no stop, use the active reference). When a stop caused only by the loss of
    the obstacle picture ends, :attr:`pause_ns` is how long it lasted (else 0): the active path
    resumes that much later than planned, from where it was when the stop began.
    """

    def __init__(self, config: SafeStopConfig = SafeStopConfig()):
        self.config = config
        self.reference: BrakingReference | None = None
        self.causes: tuple[StopCause, ...] = ()
        self.since_ns: int | None = None
        self.pause_ns = 0

    @property
    def active(self) -> bool:
        return self.reference is not None

    def reason(self) -> str:
        """What ``/diagnostics`` says, e.g. "obstacle messages lost at 3000000000 ns"."""
        if not self.causes:
            return ""
        return ", ".join(c.value for c in self.causes) + f" at {self.since_ns} ns"

    def paused_end(self, end, t_ns: int):
        """The end (last stamp [ns], last pose) a timed path is to be judged by at ``t_ns``.

        While a stop caused only by the loss of the obstacle picture lasts, the path is paused
        and resumes that much later (:attr:`pause_ns`): on the instant the obstacles return,
        before the path is postponed, its end is already moved by the pause so far. A loss
        longer than the path's remaining timing must not turn into an expired path.
        """
        if end is None or self.causes != (StopCause.OBSTACLES_LOST,):
            return end
        return (int(end[0]) + int(t_ns) - self.since_ns, end[1])

    @property
    def fault(self) -> bool:
        """A cause that is a fault (reported as the brake_and_hold fallback), not a command."""
        return any(c in FAULTS for c in self.causes)

    def update(self, causes, t_ns: int, x, obstacles=()) -> BrakingReference | None:
        """The stop reference at control instant ``t_ns`` for the causes in force.

        Parameters
        ----------
        causes : iterable of StopCause
            Empty: no stop (a held point is released).
        t_ns : int
            Control instant [ns].
        x : (>= 7,) array
            The estimate ``[x, y, phi_x, phi_y, phi_z, vx, vy, ...]``; used only on entry.
        obstacles : sequence of ObstacleEstimate
            The obstacles known now (on entry, the hold point is cleared of where they come to
            stand, :func:`final_positions`).
        """
        causes = tuple(dict.fromkeys(causes))
        self.pause_ns = 0
        if not causes:
            if self.causes == (StopCause.OBSTACLES_LOST,):
                self.pause_ns = int(t_ns) - self.since_ns
            self.reference, self.causes, self.since_ns = None, (), None
            return None
        if self.reference is None:
            self.since_ns = int(t_ns)
            self.reference = self.plan(np.asarray(x, dtype=float), t_ns, obstacles)
        self.causes = causes
        return self.reference

    def plan(self, x: np.ndarray, t_ns: int, obstacles) -> BrakingReference:
        """Brake from the estimate ``x`` at ``t_ns``; rest clear of ``obstacles``."""
        cfg = self.config
        position, velocity, yaw = x[0:2], x[5:7], float(x[4])
        brake = BrakingReference(position, velocity, t_ns / NS, cfg.deceleration, yaw)
        centres, radii = final_positions(list(obstacles), cfg.extrapolation_ns)
        rest = clear_point(brake.rest_position, centres, radii,
                           cfg.obstacle_margin + cfg.hold_clearance, away_from=position)
        if np.allclose(rest, brake.rest_position):
            return brake
        return BrakingReference(position, velocity, t_ns / NS, cfg.deceleration, yaw, rest=rest)
