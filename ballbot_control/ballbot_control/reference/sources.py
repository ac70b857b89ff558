"""Reference sources of the NMPC: planner paths, goal poses, velocity commands, hold.

Pure (numpy). :class:`ReferenceManager` receives already-converted inputs, validates each one
(a rejected input returns a reason string and leaves the active reference untouched), and at every
control instant returns the active reference: an object with ``sample(times) -> (K, 10)`` as the
NMPC consumes (:mod:`ballbot_control.reference.trajectory`), plus the switches that happened.

Inputs (positions [m], times as integer nanoseconds of sim time):

* **Path** (``submit_path``): frame ``odom`` or ``map`` (taken as identical: there is no
  localization here). Strictly increasing pose stamps are the times at which to be at each pose.
  If every stamp is equal (all zero, or all the path's time as Nav2's planners write them), or the
  path has one pose, it carries no timing: it is followed at ``nominal_speed`` from the current
  estimate, starting at the control instant that applies it. Pose orientations are ignored (the
  ballbot is holonomic; the yaw reference is held).
* **Goal** (``submit_goal``): a straight line from the current estimate to the goal at
  ``nominal_speed``, from the control instant that applies it.
* **Velocity** (``submit_velocity``): ``(vx, vy)`` [m/s] and a yaw rate [rad/s], in the body frame
  (``""`` or ``base_link``: rotated by the estimated yaw phi_z and integrated along the arc) or in
  ``odom``/``map``. Planar speed is clipped to ``max_cmd_speed``, yaw rate to
  ``max_cmd_yaw_rate``. It becomes a moving reference from the current estimate, extended over
  the whole horizon. It goes stale ``cmd_vel_timeout`` after its arrival: the reference then
  brakes at ``stop_deceleration`` from where it was at that moment (continuous, no jump) and
  holds the point where it comes to rest.
* Nothing yet (``reference: external``): hold (balance in place) at the first estimate.

The most recent valid input wins. It is applied at the next call of :meth:`ReferenceManager.current`
(a control instant), which anchors goal, untimed path and velocity references at the estimate of
that instant. Every switch (a new path or goal, a change of source kind, a stale command) is
returned as a :class:`ReferenceEvent`; a velocity command replacing a velocity command is not a
switch. An input identical to the active path or goal (a re-delivered latched plan) is ignored.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ballbot_control.reference.pacing import PacingConfig, ReferencePacer
from ballbot_control.reference.trajectory import (BrakingReference, HoldPosition, TimedPath,
                                                  delayed)
from ballbot_msgs_py.config import require
from ballbot_msgs_py.stamps import NS_PER_S
from ballbot_sim.dynamics import N_X

WORLD_FRAMES = ("odom", "map")
BODY_FRAMES = ("", "base_link")

HOLD, PATH, GOAL, VELOCITY, STOP = "hold", "path", "goal", "cmd_vel", "stop"


@dataclasses.dataclass(frozen=True)
class ReferenceSourcesConfig:
    """Parameters of the reference sources. Units: m/s, s, m/s^2, rad/s.

    Attributes
    ----------
    nominal_speed : float
        Speed along untimed paths and towards goals [m/s], > 0.
    cmd_vel_timeout : float
        A velocity command older than this is stale [s], > 0.
    stop_deceleration : float
        Braking of the reference when a command goes stale [m/s^2], > 0.
    max_cmd_speed : float
        Planar speed limit of velocity commands [m/s], > 0 (larger commands are scaled down).
    max_cmd_yaw_rate : float
        Yaw-rate limit of velocity commands [rad/s], >= 0.
    pacing : PacingConfig
        How a path or goal waits for a robot held back behind it
        (:mod:`~ballbot_control.reference.pacing`).
    """

    nominal_speed: float = 0.3
    cmd_vel_timeout: float = 0.5
    stop_deceleration: float = 0.5
    max_cmd_speed: float = 0.6
    max_cmd_yaw_rate: float = 1.0
    pacing: PacingConfig = PacingConfig()

    def __post_init__(self):
        require(self.nominal_speed > 0.0, "nominal_speed", f"must be > 0 m/s, got {self.nominal_speed}")
        require(self.cmd_vel_timeout > 0.0, "cmd_vel_timeout",
                f"must be > 0 s, got {self.cmd_vel_timeout}")
        require(self.stop_deceleration > 0.0, "stop_deceleration",
                f"must be > 0 m/s^2, got {self.stop_deceleration}")
        require(self.max_cmd_speed > 0.0, "max_cmd_speed", f"must be > 0 m/s, got {self.max_cmd_speed}")
        require(self.max_cmd_yaw_rate >= 0.0, "max_cmd_yaw_rate",
                f"must be >= 0 rad/s, got {self.max_cmd_yaw_rate}")


@dataclasses.dataclass(frozen=True)
class ReferenceEvent:
    """One switch of the active reference, for the node's log."""

    t_ns: int
    previous: str
    current: str
    detail: str

    def __str__(self) -> str:
        return (f"t={self.t_ns / NS_PER_S:.3f} s: reference {self.previous} -> {self.current}: "
                f"{self.detail}")


def _states(xy, vxy, yaw, yaw_rate) -> np.ndarray:
    out = np.zeros((xy.shape[0], N_X))
    out[:, 0:2] = xy
    out[:, 4] = yaw
    out[:, 5:7] = vxy
    out[:, 9] = yaw_rate
    return out


def _rot(theta) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


class VelocityReference:
    """Constant commanded velocity from ``anchor`` at ``t0`` [s]; see the module docstring.

    Parameters
    ----------
    anchor : (2,) position at ``t0`` [m]; yaw0 : yaw at ``t0`` [rad]
    velocity : (2,) [m/s]; in the body frame when ``body_frame`` (rotating with the yaw), else in odom
    yaw_rate : float [rad/s]
    """

    def __init__(self, anchor, t0: float, yaw0: float, velocity, yaw_rate: float,
                 body_frame: bool):
        self.anchor = np.asarray(anchor, dtype=float).reshape(2)
        self.t0, self.yaw0, self.yaw_rate = float(t0), float(yaw0), float(yaw_rate)
        self.velocity = np.asarray(velocity, dtype=float).reshape(2)
        self.body_frame = bool(body_frame)

    def _eval(self, times):
        tau = np.maximum(np.atleast_1d(np.asarray(times, dtype=float)) - self.t0, 0.0)
        yaw = self.yaw0 + self.yaw_rate * tau
        if not self.body_frame:
            return self.anchor + tau[:, None] * self.velocity, np.tile(self.velocity, (tau.size, 1)), yaw
        v_world = _rot(yaw) @ self.velocity
        w = self.yaw_rate
        if abs(w) < 1e-9:
            disp = tau[:, None] * (_rot(self.yaw0) @ self.velocity)
        else:                      # exact integral of R(yaw0 + w s) v over s in [0, tau]
            ds, dc = np.sin(yaw) - math.sin(self.yaw0), np.cos(yaw) - math.cos(self.yaw0)
            vx, vy = self.velocity
            disp = np.stack([ds * vx + dc * vy, -dc * vx + ds * vy], axis=1) / w
        return self.anchor + disp, v_world, yaw

    def positions(self, times) -> np.ndarray:
        """Reference positions (K, 2) [m] at ``times`` [s]."""
        return self._eval(times)[0]

    def sample(self, times) -> np.ndarray:
        """Reference states (K, 10) at ``times`` [s]."""
        xy, v, yaw = self._eval(times)
        return _states(xy, v, yaw, self.yaw_rate)


def _finite(*arrays) -> bool:
    return all(np.isfinite(np.asarray(a, dtype=float)).all() for a in arrays)


@dataclasses.dataclass(frozen=True)
class _Pending:
    kind: str
    arrival_ns: int
    data: tuple


class ReferenceManager:
    """Validate reference inputs and give the active reference at each control instant.

    Parameters
    ----------
    config : ReferenceSourcesConfig
    """

    def __init__(self, config: ReferenceSourcesConfig = ReferenceSourcesConfig()):
        self.config = config
        self.kind = "none"
        self.source = None
        self._pending: _Pending | None = None
        self._active_key: tuple | None = None       # identity of the active path/goal input
        self._cmd_stale_ns: int | None = None
        self.timed_end: tuple[int, np.ndarray] | None = None  # (last stamp [ns], last pose) of
        #                                                       the active timed path, if any
        self.pacer = ReferencePacer(config.pacing)

    # ---- inputs -----------------------------------------------------------------------------
    def submit_path(self, frame: str, stamps_ns, xy, arrival_ns: int,
                    pose_frames=()) -> str | None:
        """Offer a Path: pose stamps (K,) [ns], positions (K, 2) [m]. Return a reject reason or None."""
        if frame not in WORLD_FRAMES:
            return f"path frame {frame!r} is not one of {', '.join(WORLD_FRAMES)}"
        bad = [f for f in pose_frames if f not in WORLD_FRAMES and f != ""]
        if bad:
            return f"pose frame {bad[0]!r} is not one of {', '.join(WORLD_FRAMES)} (or empty)"
        stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        pts = np.asarray(xy, dtype=float)
        if stamps.size == 0 or pts.size == 0:
            return "empty path"
        if pts.shape != (stamps.size, 2):
            return f"path has {stamps.size} stamps but positions of shape {pts.shape}"
        if not _finite(pts):
            return "path has a non-finite position"
        if np.any(stamps < 0):
            return "path has a negative stamp"
        steps = np.diff(stamps)
        if np.any(steps < 0):
            i = int(np.argmax(steps < 0)) + 1
            return f"path stamps decrease at pose {i}"
        timed = stamps.size > 1 and np.any(steps != 0)
        if timed and np.any(steps == 0):
            i = int(np.argmax(steps == 0)) + 1
            return f"path stamps repeat at pose {i} (give increasing stamps, or all equal)"
        key = (PATH, bool(timed), stamps.tobytes() if timed else b"", pts.tobytes())
        self._offer(_Pending(PATH, int(arrival_ns), (key, bool(timed), stamps, pts.copy())))
        return None

    def submit_goal(self, frame: str, xy, arrival_ns: int) -> str | None:
        """Offer a goal position (2,) [m]. Return a reject reason or None."""
        if frame not in WORLD_FRAMES:
            return f"goal frame {frame!r} is not one of {', '.join(WORLD_FRAMES)}"
        goal = np.asarray(xy, dtype=float).reshape(-1)
        if goal.size != 2:
            return f"goal needs 2 coordinates, got {goal.size}"
        if not _finite(goal):
            return "goal has a non-finite coordinate"
        self._offer(_Pending(GOAL, int(arrival_ns), ((GOAL, goal.tobytes()), goal.copy())))
        return None

    def submit_velocity(self, velocity, yaw_rate: float, arrival_ns: int,
                        frame: str = "") -> str | None:
        """Offer a velocity command (2,) [m/s] and yaw rate [rad/s]. Return a reject reason or None."""
        if frame not in BODY_FRAMES and frame not in WORLD_FRAMES:
            return (f"cmd_vel frame {frame!r} is not one of "
                    f"{', '.join(repr(f) for f in BODY_FRAMES + WORLD_FRAMES)}")
        v = np.asarray(velocity, dtype=float).reshape(-1)
        if v.size != 2:
            return f"cmd_vel needs 2 planar components, got {v.size}"
        if not _finite(v, yaw_rate):
            return "cmd_vel has a non-finite component"
        speed = float(np.linalg.norm(v))
        if speed > self.config.max_cmd_speed:
            v = v * (self.config.max_cmd_speed / speed)
        w = float(np.clip(yaw_rate, -self.config.max_cmd_yaw_rate, self.config.max_cmd_yaw_rate))
        self._offer(_Pending(VELOCITY, int(arrival_ns), (v, w, frame in BODY_FRAMES)))
        return None

    def _offer(self, pending: _Pending) -> None:
        self._pending = pending                     # the most recent input wins

    def postpone(self, t_ns: int, delay_ns: int) -> ReferenceEvent | None:
        """Shift the timing of the active path or goal ``delay_ns`` later (after a safe stop
        that paused it), so it resumes from where it was when the stop began instead of
        rushing to where it would be by now. Returns the event, or None if nothing is timed."""
        if self.kind not in (PATH, GOAL) or delay_ns <= 0 or not isinstance(self.source,
                                                                           TimedPath):
            return None
        delay = delay_ns / NS_PER_S
        self._delay(delay)
        return ReferenceEvent(int(t_ns), self.kind, self.kind,
                              f"resumed {delay:.3f} s later than planned (paused by a safe stop)")

    def _delay(self, delay: float) -> None:
        """Shift the active timed path (and its expiry) ``delay`` [s] later."""
        self.source = delayed(self.source, delay)
        if self.timed_end is not None:
            self.timed_end = (self.timed_end[0] + int(round(delay * NS_PER_S)), self.timed_end[1])

    def pace(self, t_ns: int, q_hat, follow: bool = True):
        """The active reference after pacing it at ``t_ns`` for the estimate ``q_hat`` (>= 2,).

        A path or goal (a :class:`TimedPath`) that the robot lags along its direction waits
        (:mod:`~ballbot_control.reference.pacing`); its expiry moves with it. With ``follow``
        False (a safe stop holds the robot) the clock only re-anchors.
        """
        t_s = t_ns / NS_PER_S
        if not follow or self.kind not in (PATH, GOAL) or not isinstance(self.source, TimedPath):
            self.pacer.anchor(t_s)
            return self.source
        delay = self.pacer.advance(self.source, t_s, np.asarray(q_hat, dtype=float)[0:2])
        if delay > 0.0:
            self._delay(delay)
        return self.source

    # ---- the control instant ------------------------------------------------------------------
    def current(self, t_ns: int, q_hat) -> tuple[object, list[ReferenceEvent]]:
        """The active reference at control instant ``t_ns`` given the estimate ``q_hat`` (>= 5,).

        Returns
        -------
        source : object with ``sample(times) -> (K, 10)``, times in s of sim time
        events : list of ReferenceEvent, the switches made by this call
        """
        q = np.asarray(q_hat, dtype=float).reshape(-1)
        xy, yaw_est = q[0:2].copy(), float(q[4])
        t_s = t_ns / NS_PER_S
        events: list[ReferenceEvent] = []
        pending, self._pending = self._pending, None
        if pending is not None:
            # the active reference's yaw anchors the new one; sampled only then, since this
            # runs between every estimate and its command
            yaw = float(self.source.sample([t_s])[0, 4]) if self.source is not None else yaw_est
            self._apply(pending, t_ns, xy, yaw, yaw_est, events)
        if self.source is None:
            self._switch(HOLD, HoldPosition(xy, yaw_est), t_ns, events,
                         f"no reference yet: balance in place at ({xy[0]:.3f}, {xy[1]:.3f}) m")
        if self.kind == VELOCITY and t_ns > self._cmd_stale_ns:
            t_stale = self._cmd_stale_ns / NS_PER_S
            s = self.source.sample([t_stale])[0]
            stop = BrakingReference(s[0:2], s[5:7], t_stale, self.config.stop_deceleration, s[4])
            p = stop.rest_position
            self._switch(STOP, stop, t_ns, events,
                         f"cmd_vel older than {self.config.cmd_vel_timeout:g} s: stop and hold at "
                         f"({p[0]:.3f}, {p[1]:.3f}) m")
        return self.source, events

    def _apply(self, p: _Pending, t_ns, xy, yaw, yaw_est, events) -> None:
        t_s, speed = t_ns / NS_PER_S, self.config.nominal_speed
        if p.kind == VELOCITY:
            v, w, body = p.data
            self._cmd_stale_ns = p.arrival_ns + int(round(self.config.cmd_vel_timeout * NS_PER_S))
            anchor_yaw = yaw_est if body else yaw
            ref = VelocityReference(xy, t_s, anchor_yaw, v, w, body)
            frame = "body" if body else "odom"
            if self.kind != VELOCITY:
                self._switch(VELOCITY, ref, t_ns, events,
                             f"v = ({v[0]:.3f}, {v[1]:.3f}) m/s ({frame} frame), yaw rate {w:.3f} rad/s")
            else:
                self.source = ref
            self._active_key = None
            return
        key = p.data[0]
        if key == self._active_key and self.kind in (PATH, GOAL):
            return                                  # the same plan or goal again
        if p.kind == GOAL:
            goal = p.data[1]
            ref = _line([xy, goal], speed, t_s, yaw)
            detail = (f"goal ({goal[0]:.3f}, {goal[1]:.3f}) m, {np.linalg.norm(goal - xy):.3f} m "
                      f"at {speed:g} m/s")
        else:
            _, timed, stamps, pts = p.data
            if timed:
                ref = TimedPath(stamps / NS_PER_S, pts, yaw)
                detail = (f"{len(pts)} poses timed by their stamps, "
                          f"{stamps[0] / NS_PER_S:.3f} .. {stamps[-1] / NS_PER_S:.3f} s")
            else:
                ref = _line(np.vstack([xy, pts]), speed, t_s, yaw)
                detail = f"{len(pts)} poses without timing, at {speed:g} m/s from the estimate"
        self._switch(p.kind, ref, t_ns, events, detail)
        if p.kind == PATH and p.data[1]:
            self.timed_end = (int(p.data[2][-1]), p.data[3][-1].copy())
        self._active_key = key

    def _switch(self, kind, source, t_ns, events, detail) -> None:
        events.append(ReferenceEvent(int(t_ns), self.kind, kind, detail))
        self.timed_end = None
        self.pacer.reset()
        self.kind, self.source = kind, source


def _line(points, speed: float, start_time: float, yaw: float) -> TimedPath:
    """A TimedPath through ``points`` (K, 2) at ``speed`` from ``start_time`` (zero-length
    segments dropped; a single remaining point is held)."""
    w = np.asarray(points, dtype=float).reshape(-1, 2)
    seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
    w = w[np.concatenate(([True], seg > 1e-9))]
    arc = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(w, axis=0), axis=1))))
    return TimedPath(start_time + arc / speed, w, yaw)
