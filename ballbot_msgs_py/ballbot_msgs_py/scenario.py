"""Scenario files (``config/scenarios/*.yaml``): load, validate, and follow the reference.

Pure (numpy + yaml). Shared by the obstacle node, the orchestrator and the controller. The core
schema is fixed; every further key is optional::

    name: paper_static
    duration: 15.0                 # s of sim time, > 0
    robot_radius: 0.0              # m, >= 0, added to every obstacle radius in the safety distance
    initial_state: [0.0, 0.0, 0.0, 0.0, 0.0]   # x, y, phi_x, phi_y, phi_z [m, m, rad, rad, rad]
    reference:                     # or the word: external (wait for a planner)
      waypoints: [[0.0, 0.0], [3.0, 3.0]]      # >= 2 points [m], followed at constant speed from t = 0
      speed: 0.3536                # m/s along the path, > 0; the last waypoint is then held
    disturbance: paper             # paper (eq. 26) | none
    obstacles:                     # position at t: position + velocity * t
      - {position: [1.0, 1.2], velocity: [0.0, 0.0], radius: 0.3}

Optional keys (defaults in brackets): ``robot_radius`` [0.0], ``disturbance`` [none],
``obstacles`` [none], ``obstacle_noise_std`` [0.0, m, Gaussian position noise the obstacle node
adds unless its own ``position_noise_std`` is set], and ``robots`` for several robots::

    robots:
      - {namespace: robot1, radius: 0.25, initial_state: [0, 0, 0, 0, 0],
         reference: {waypoints: [[0, 0], [3, 3]], speed: 0.35}}
      - {namespace: robot2, radius: 0.25, initial_state: [3, 0, 0, 0, 0], reference: external}

With ``robots`` the top-level ``initial_state`` and ``reference`` must be absent (each robot has
its own); without it they are required. :attr:`Scenario.robot_specs` gives one uniform list
either way (a single robot has namespace ``""``). Errors are :class:`ScenarioError` with one line
naming the file and key, e.g. ``paper_static.yaml: obstacles[1].radius: must be > 0, got -0.3``.

``python -m ballbot_msgs_py.scenario FILE...`` validates files and prints one-line summaries;
exit code 2 on the first invalid file.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ballbot_msgs_py.config import from_mapping, require
from ballbot_msgs_py.errors import ConfigError, ScenarioError
from ballbot_msgs_py.params import read_yaml_file

EXTERNAL = "external"
DISTURBANCES = ("paper", "none")


@dataclasses.dataclass(frozen=True)
class WaypointReference:
    """Straight segments through ``waypoints`` followed at ``speed`` from t = 0.

    Attributes
    ----------
    waypoints : tuple of (x, y)
        At least two points [m].
    speed : float
        Path speed [m/s], > 0.
    """

    waypoints: tuple[tuple[float, float], ...]
    speed: float

    def __post_init__(self):
        require(len(self.waypoints) >= 2, "waypoints",
                f"needs at least two points, got {len(self.waypoints)}")
        require(self.speed > 0.0, "speed", f"must be > 0 m/s, got {self.speed}")

    @property
    def length(self) -> float:
        """Total path length [m]."""
        w = np.asarray(self.waypoints, dtype=float)
        return float(np.sum(np.linalg.norm(np.diff(w, axis=0), axis=1)))

    @property
    def end_time(self) -> float:
        """Time at which the reference reaches the last waypoint [s]."""
        return self.length / self.speed

    def positions(self, times: np.ndarray | float) -> np.ndarray:
        """Reference positions at ``times`` [s], shape (N, 2) [m].

        The point moves along the segments at ``speed`` from the first waypoint at t = 0; it holds
        the first waypoint for t < 0 and the last one after :attr:`end_time`.
        """
        t = np.atleast_1d(np.asarray(times, dtype=float))
        w = np.asarray(self.waypoints, dtype=float)
        seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
        keep = np.concatenate(([True], seg > 0.0))           # drop zero-length segments
        w = w[keep]
        if len(w) == 1:
            return np.repeat(w, t.size, axis=0)
        s_knots = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(w, axis=0), axis=1))))
        s = np.clip(self.speed * t, 0.0, s_knots[-1])
        return np.stack([np.interp(s, s_knots, w[:, 0]), np.interp(s, s_knots, w[:, 1])], axis=1)

    def velocities(self, times: np.ndarray | float) -> np.ndarray:
        """Reference velocity at ``times`` [s], shape (N, 2) [m/s] (0 before 0 and after the end)."""
        t = np.atleast_1d(np.asarray(times, dtype=float))
        w = np.asarray(self.waypoints, dtype=float)
        d = np.diff(w, axis=0)
        seg = np.linalg.norm(d, axis=1)
        d, seg = d[seg > 0.0], seg[seg > 0.0]
        out = np.zeros((t.size, 2))
        if seg.size == 0:
            return out
        s_knots = np.concatenate(([0.0], np.cumsum(seg)))
        s = self.speed * t
        moving = (t >= 0.0) & (s < s_knots[-1])
        i = np.clip(np.searchsorted(s_knots, s, side="right") - 1, 0, seg.size - 1)
        out[moving] = (d[i] / seg[i, None] * self.speed)[moving]
        return out


def reference_positions(reference: WaypointReference, times: np.ndarray | float) -> np.ndarray:
    """Positions (N, 2) [m] of ``reference`` at ``times`` [s]; see :meth:`WaypointReference.positions`."""
    return reference.positions(times)


@dataclasses.dataclass(frozen=True)
class ObstacleSpec:
    """One scripted obstacle: centre ``position + velocity * t`` [m], disc of ``radius`` [m]."""

    position: tuple[float, float]
    velocity: tuple[float, float]
    radius: float

    def __post_init__(self):
        require(self.radius > 0.0, "radius", f"must be > 0, got {self.radius}")

    def position_at(self, t: float) -> np.ndarray:
        """Centre at sim time ``t`` [s], shape (2,) [m]."""
        return np.asarray(self.position) + np.asarray(self.velocity) * float(t)


@dataclasses.dataclass(frozen=True)
class RobotSpec:
    """One robot of a (multi-robot) scenario.

    Attributes
    ----------
    namespace : str
        ROS namespace of the robot's nodes ("" for a single-robot scenario).
    initial_state : (5,) floats
        q at t = 0 [m, m, rad, rad, rad].
    reference : WaypointReference or None
        None means ``external``: wait for a planner.
    radius : float
        Robot radius [m], >= 0; other robots' obstacle nodes track it with this radius.
    """

    namespace: str
    initial_state: tuple[float, float, float, float, float]
    reference: WaypointReference | None
    radius: float = 0.0

    def __post_init__(self):
        require(self.radius >= 0.0, "radius", f"must be >= 0, got {self.radius}")
        require(self.namespace == "" or self.namespace.strip("/").replace("_", "").isalnum(),
                "namespace", f"must be a simple ROS name, got {self.namespace!r}")


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A validated scenario; see the module docstring for the file format."""

    name: str
    duration: float
    initial_state: tuple[float, float, float, float, float] | None = None
    reference: WaypointReference | None = None
    robot_radius: float = 0.0
    disturbance: str = "none"
    obstacles: tuple[ObstacleSpec, ...] = ()
    obstacle_noise_std: float = 0.0
    robots: tuple[RobotSpec, ...] = ()

    def __post_init__(self):
        require(bool(self.name), "name", "must not be empty")
        require(self.duration > 0.0, "duration", f"must be > 0 s, got {self.duration}")
        require(self.robot_radius >= 0.0, "robot_radius", f"must be >= 0, got {self.robot_radius}")
        require(self.disturbance in DISTURBANCES, "disturbance",
                f"must be one of {', '.join(DISTURBANCES)}, got {self.disturbance!r}")
        require(self.obstacle_noise_std >= 0.0, "obstacle_noise_std",
                f"must be >= 0, got {self.obstacle_noise_std}")
        if self.robots:
            names = [r.namespace.strip("/") for r in self.robots]
            require(all(names), "robots", "every robot needs a non-empty namespace")
            require(len(set(names)) == len(names), "robots", f"namespaces repeat: {names}")
        else:
            require(self.initial_state is not None, "initial_state", "missing required key")

    @property
    def external_reference(self) -> bool:
        """True when the (single) robot waits for an external planner."""
        return self.reference is None

    @property
    def robot_specs(self) -> tuple[RobotSpec, ...]:
        """Every robot, uniformly; a single-robot scenario gives one robot with namespace ''."""
        if self.robots:
            return self.robots
        return (RobotSpec("", self.initial_state, self.reference, self.robot_radius),)

    def obstacle_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Initial positions (M, 2) [m], velocities (M, 2) [m/s] and radii (M,) [m]."""
        m = len(self.obstacles)
        pos = np.array([o.position for o in self.obstacles], dtype=float).reshape(m, 2)
        vel = np.array([o.velocity for o in self.obstacles], dtype=float).reshape(m, 2)
        rad = np.array([o.radius for o in self.obstacles], dtype=float).reshape(m)
        return pos, vel, rad

    def obstacle_positions(self, t: float) -> np.ndarray:
        """All obstacle centres at sim time ``t`` [s], shape (M, 2) [m]."""
        pos, vel, _ = self.obstacle_arrays()
        return pos + vel * float(t)

    def summary(self) -> str:
        """One line describing the scenario."""
        moving = sum(1 for o in self.obstacles if any(v != 0.0 for v in o.velocity))
        parts = [f"{self.name}: {self.duration:g} s"]
        for robot in self.robot_specs:
            who = f"robot {robot.namespace}" if robot.namespace else "robot"
            ref = robot.reference
            if ref is None:
                parts.append(f"{who} reference external")
            else:
                parts.append(f"{who} reference {len(ref.waypoints)} waypoints, {ref.length:.3f} m "
                             f"at {ref.speed:g} m/s (end at {ref.end_time:.2f} s)")
        parts.append(f"{len(self.obstacles)} obstacles ({moving} moving)")
        parts.append(f"disturbance {self.disturbance}")
        return ", ".join(parts)


def _convert_reference(value: Any, where: str) -> Any:
    """``external`` -> None; a mapping is left for from_mapping; anything else is an error."""
    if isinstance(value, str):
        if value == EXTERNAL:
            return None
        raise ConfigError(f"{where}: expected {{waypoints, speed}} or '{EXTERNAL}', got {value!r}")
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: expected {{waypoints, speed}} or '{EXTERNAL}', got {value!r}")
    return value


def scenario_from_mapping(data: Any) -> Scenario:
    """Build a :class:`Scenario` from plain YAML data; raise ConfigError naming the key."""
    if not isinstance(data, Mapping):
        raise ConfigError("expected a mapping of scenario keys")
    data = dict(data)
    if "robots" in data:
        for key in ("initial_state", "reference"):
            if key in data:
                raise ConfigError(f"{key}: not allowed together with robots (give it per robot)")
        robots = data["robots"]
        if not isinstance(robots, list) or not robots:
            raise ConfigError(f"robots: expected a non-empty list, got {robots!r}")
        converted = []
        for i, robot in enumerate(robots):
            if isinstance(robot, Mapping) and "reference" in robot:
                robot = dict(robot)
                robot["reference"] = _convert_reference(robot["reference"], f"robots[{i}].reference")
            converted.append(robot)
        data["robots"] = converted
    elif "reference" in data:
        data["reference"] = _convert_reference(data["reference"], "reference")
    else:
        raise ConfigError("reference: missing required key")
    if data.get("obstacles", ()) is None:
        data["obstacles"] = []
    return from_mapping(Scenario, data)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate one scenario file.

    Raises
    ------
    ScenarioError
        One line starting with the file name, e.g.
        ``paper_static.yaml: obstacles[1].radius: must be > 0, got -0.3``.
    """
    try:
        data = read_yaml_file(path)
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None
    try:
        return scenario_from_mapping(data)
    except ConfigError as exc:
        raise ScenarioError(f"{path}: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    """``python -m ballbot_msgs_py.scenario FILE...``: validate and summarize; exit 2 on error."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m ballbot_msgs_py.scenario",
        description="Validate scenario files and print a one-line summary of each.")
    parser.add_argument("files", nargs="+", metavar="FILE", help="config/scenarios/*.yaml")
    args = parser.parse_args(argv)
    for path in args.files:
        try:
            scenario = load_scenario(path)
        except ConfigError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"{path}: ok: {scenario.summary()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
