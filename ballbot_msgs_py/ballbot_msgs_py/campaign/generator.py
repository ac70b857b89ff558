"""Seeded, feasible-by-construction scenario generation. Pure (numpy only).

Every scenario is drawn from its own ``numpy.random.Generator`` seeded by
``SeedSequence([campaign seed, crc32(class name), index])``, so the same spec and seed give the
same scenarios on any machine, in any order, for any number of workers. Geometry is drawn in a
canonical frame (the robot at the origin, the reference along +x) and then rotated by a drawn
heading. Each obstacle is redrawn until it is feasible (see :mod:`.spec`), and the finished
scenario is checked again by :func:`feasibility_problems`: a violation is a bug and raises.

The plant mismatch and the disturbance come from a second stream of the same seed, so a variant
that overrides them leaves the geometry alone and the runs of one scenario stay paired.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Callable, Mapping

import numpy as np

from ballbot_msgs_py.campaign.spec import CampaignSpec, ClassSpec

#: Model keys the plant mismatch scales (body mass, ball-to-COM height, body inertia).
MISMATCH_KEYS = ("m_a", "l", "J_a")
MAX_ATTEMPTS = 5000
DIGITS = 4                       # written values are rounded to 0.1 mm, 0.1 mm/s
TILTED_START_MAX_DEG = 8.0


class GenerationError(RuntimeError):
    """A class's ranges admit no feasible obstacle (or a generated scenario is infeasible)."""


@dataclasses.dataclass(frozen=True)
class Generated:
    """One generated scenario (before any variant).

    Attributes
    ----------
    scenario : dict
        The scenario file's content (schema of :mod:`ballbot_msgs_py.scenario`).
    seed : int
        The 32-bit seed of this scenario's geometry stream.
    plant_direction : (3,) floats in [-1, 1]
        Per :data:`MISMATCH_KEYS`, scaled by the mismatch bound into factors ``1 + b u``.
    disturbance_draw : float in [0, 1)
        ``random`` disturbance: ``paper`` below 0.5.
    blocked : bool
        True when the reference's end lies inside an obstacle on purpose.
    """

    scenario: dict
    seed: int
    plant_direction: tuple[float, float, float]
    disturbance_draw: float
    blocked: bool = False


def scenario_seed(seed: int, class_name: str, index: int) -> np.random.SeedSequence:
    """The seed sequence of scenario ``index`` of ``class_name``."""
    return np.random.SeedSequence([int(seed), zlib.crc32(class_name.encode()), int(index)])


@dataclasses.dataclass
class _Context:
    """Canonical-frame facts every obstacle maker needs."""

    rng: np.random.Generator
    cls: ClassSpec
    spec: CampaignSpec
    length: float           # m, reference from (0, 0) to (length, 0)
    speed: float            # m/s along the reference
    duration: float         # s of sim time

    def u(self, key: str, default: tuple[float, float]) -> float:
        low, high = self.cls.range_of(key, default)
        return float(self.rng.uniform(low, high))

    def count(self, key: str, default: tuple[int, int]) -> int:
        low, high = self.cls.range_of(key, default)
        return int(self.rng.integers(int(round(low)), int(round(high)) + 1))

    def capped(self, speed: float) -> float:
        return min(speed, self.spec.max_obstacle_speed - 10.0 ** -(DIGITS - 1))


def _mover(ctx: _Context, meet_x: float, heading_deg: float, speed: float, radius: float,
           time_jitter: float, lateral: float = 0.0) -> dict:
    """An obstacle that passes (meet_x, lateral) when the reference passes meet_x (+ jitter)."""
    heading = math.radians(heading_deg)
    velocity = ctx.capped(speed) * np.array([math.cos(heading), math.sin(heading)])
    t_meet = meet_x / ctx.speed + time_jitter
    start = np.array([meet_x, lateral]) - velocity * t_meet
    return {"position": start.tolist(), "velocity": velocity.tolist(), "radius": radius}


def make_crossing(ctx: _Context) -> dict:
    """Crosses the path at 60-120 deg from either side, near when the reference passes."""
    angle = ctx.u("crossing_angle_deg", (60.0, 120.0)) * (1 if ctx.rng.random() < 0.5 else -1)
    return _mover(ctx, ctx.u("meet_fraction", (0.3, 0.8)) * ctx.length, angle,
                  ctx.u("speed", (0.3, 0.8)), ctx.u("radius", (0.15, 0.35)),
                  ctx.u("time_jitter", (-1.0, 1.0)))


def make_head_on(ctx: _Context) -> dict:
    """Comes from ahead at a shallow angle (150-170 deg off the robot's heading)."""
    off = ctx.u("approach_angle_deg", (10.0, 30.0)) * (1 if ctx.rng.random() < 0.5 else -1)
    return _mover(ctx, ctx.u("meet_fraction", (0.35, 0.65)) * ctx.length, 180.0 + off,
                  ctx.u("speed", (0.2, 0.6)), ctx.u("radius", (0.15, 0.3)),
                  ctx.u("time_jitter", (-0.5, 0.5)), ctx.u("lateral", (-0.1, 0.1)))


def make_overtaker(ctx: _Context) -> dict:
    """Comes from behind, faster than the reference, converging at 15-35 deg."""
    side = 1 if ctx.rng.random() < 0.5 else -1
    return _mover(ctx, ctx.u("meet_fraction", (0.4, 0.7)) * ctx.length,
                  -side * ctx.u("approach_angle_deg", (15.0, 35.0)),
                  ctx.speed + ctx.u("speed_excess", (0.05, 0.3)), ctx.u("radius", (0.15, 0.3)),
                  ctx.u("time_jitter", (-0.5, 0.5)))


def make_static_near_path(ctx: _Context) -> dict:
    """A static disc on or beside the path, away from both ends."""
    radius = ctx.u("static_radius", (0.1, 0.3))
    return {"position": [ctx.u("static_fraction", (0.3, 0.8)) * ctx.length,
                         ctx.u("static_lateral", (-0.4, 0.4))],
            "velocity": [0.0, 0.0], "radius": radius}


def make_crowd_member(ctx: _Context) -> dict:
    """Anywhere around the path, static (30 %) or moving in any direction."""
    margin = ctx.u("crowd_margin", (1.5, 1.5))
    position = [float(ctx.rng.uniform(-margin, ctx.length + margin)),
                float(ctx.rng.uniform(-2.0, 2.0))]
    speed = 0.0 if ctx.rng.random() < 0.3 else ctx.capped(ctx.u("speed", (0.1, 0.5)))
    heading = float(ctx.rng.uniform(0.0, 2.0 * math.pi))
    return {"position": position, "velocity": [speed * math.cos(heading),
                                                speed * math.sin(heading)],
            "radius": ctx.u("radius", (0.1, 0.25))}


MAKERS: dict[str, Callable[[_Context], dict]] = {
    "crossing": make_crossing, "head_on": make_head_on, "overtaking": make_overtaker,
    "static": make_static_near_path}


# ---- feasibility (pure geometry, also used on whole scenario files) -------------------------

def sweep_distance(position, velocity, duration: float, point) -> float:
    """Closest distance [m] of ``position + velocity t``, t in [0, duration], to ``point``."""
    p0, v, q = (np.asarray(a, dtype=float) for a in (position, velocity, point))
    vv = float(v @ v)
    t = 0.0 if vv == 0.0 else float(np.clip((q - p0) @ v / vv, 0.0, duration))
    return float(np.linalg.norm(p0 + v * t - q))


def obstacle_problems(obstacle: Mapping, start, end, duration: float, robot_radius: float,
                      spawn_clearance: float, rest_margin: float, max_speed: float,
                      allow_end: bool = False) -> list[str]:
    """Why one obstacle makes a scenario infeasible ([] when it does not)."""
    p, v, r = np.asarray(obstacle["position"], float), np.asarray(obstacle["velocity"], float), \
        float(obstacle["radius"])
    body = r + robot_radius
    problems = []
    speed = float(np.linalg.norm(v))
    if speed > max_speed + 1e-9:
        problems.append(f"speed {speed:.3f} m/s > {max_speed:g} m/s")
    if np.linalg.norm(p - np.asarray(start, float)) - body < spawn_clearance:
        problems.append(f"within {spawn_clearance:g} m of the robot at t = 0")
    if speed > 0.0:
        for label, point in (("start", start), ("reference end", end)):
            gap = sweep_distance(p, v, duration, point) - body
            if gap < rest_margin:
                problems.append(f"drives into a robot at rest at the {label} "
                                f"(clearance {gap:.3f} m < {rest_margin:g} m)")
    elif not allow_end and np.linalg.norm(p - np.asarray(end, float)) - body < rest_margin:
        problems.append("covers the reference's end")
    return problems


def feasibility_problems(scenario: Mapping, spec: CampaignSpec, blocked: bool = False) -> list[str]:
    """Every violation of the feasibility rules (see :mod:`.spec`) in a scenario mapping."""
    start = scenario["initial_state"][:2]
    end = scenario["reference"]["waypoints"][-1]
    out = []
    tilt = math.degrees(math.acos(min(1.0, math.cos(scenario["initial_state"][2])
                                      * math.cos(scenario["initial_state"][3]))))
    if tilt > TILTED_START_MAX_DEG + 1e-6:
        out.append(f"initial tilt {tilt:.2f} deg > {TILTED_START_MAX_DEG:g} deg")
    for i, obstacle in enumerate(scenario.get("obstacles") or ()):
        for problem in obstacle_problems(obstacle, start, end, float(scenario["duration"]),
                                         float(scenario["robot_radius"]),
                                         spec.spawn_clearance_m, spec.rest_margin_m,
                                         spec.max_obstacle_speed, allow_end=blocked):
            out.append(f"obstacles[{i}]: {problem}")
    return out


# ---- classes ---------------------------------------------------------------------------------

def _rounded(obstacle: dict) -> dict:
    return {"position": [round(float(x), DIGITS) for x in obstacle["position"]],
            "velocity": [round(float(x), DIGITS) for x in obstacle["velocity"]],
            "radius": round(float(obstacle["radius"]), DIGITS)}


def _sample(ctx: _Context, maker: Callable[[_Context], dict], allow_end: bool = False) -> dict:
    """Draw from ``maker`` until the obstacle is feasible (deterministic: one rng stream)."""
    spec = ctx.spec
    for _ in range(MAX_ATTEMPTS):
        obstacle = _rounded(maker(ctx))
        if not obstacle_problems(obstacle, (0.0, 0.0), (ctx.length, 0.0), ctx.duration,
                                 spec.robot_radius, spec.spawn_clearance_m, spec.rest_margin_m,
                                 spec.max_obstacle_speed, allow_end):
            return obstacle
    raise GenerationError(f"class {ctx.cls.name}: no feasible {maker.__name__} obstacle in "
                          f"{MAX_ATTEMPTS} draws; widen its ranges")


def _obstacles(ctx: _Context, kind: str) -> tuple[list[dict], float, float, bool]:
    """Obstacles (canonical frame), initial tilts (phi_x, phi_y) and whether the goal is blocked."""
    tilt = (0.0, 0.0)
    blocked = False
    if kind in ("crossing", "head_on", "overtaking"):
        obstacles = [_sample(ctx, MAKERS[kind]) for _ in range(ctx.count("count", (1, 2)))]
        if kind == "overtaking" and ctx.rng.random() < 0.5:
            obstacles.append(_sample(ctx, make_static_near_path))   # one side of the path blocked
    elif kind == "crowd":
        obstacles = [_sample(ctx, make_crowd_member) for _ in range(ctx.count("count", (10, 40)))]
    elif kind == "narrow_gap":
        x_gap = ctx.u("gap_fraction", (0.4, 0.6)) * ctx.length
        width = 2.0 * ctx.spec.robot_radius + ctx.u("gap_extra", (0.1, 0.4))
        centre = ctx.u("gap_offset", (-0.1, 0.1))
        r_a, r_b = ctx.u("radius", (0.2, 0.4)), ctx.u("radius", (0.2, 0.4))
        obstacles = [_rounded({"position": [x_gap, centre + width / 2 + r_a],
                               "velocity": [0.0, 0.0], "radius": r_a}),
                     _rounded({"position": [x_gap, centre - width / 2 - r_b],
                               "velocity": [0.0, 0.0], "radius": r_b})]
    elif kind == "blocked_goal":
        radius = ctx.u("radius", (0.25, 0.4))
        depth = ctx.u("goal_depth", (0.0, 0.7)) * radius
        angle = float(ctx.rng.uniform(-0.5 * math.pi, 0.5 * math.pi))
        centre = [ctx.length + depth * math.cos(angle), depth * math.sin(angle)]
        obstacles = [_rounded({"position": centre, "velocity": [0.0, 0.0], "radius": radius})]
        blocked = True
    elif kind == "tilted_start":
        magnitude = math.radians(min(ctx.u("tilt_deg", (3.0, 8.0)), TILTED_START_MAX_DEG))
        direction = float(ctx.rng.uniform(0.0, 2.0 * math.pi))
        # tilt = arccos(cos phi_x cos phi_y) <= sqrt(phi_x^2 + phi_y^2) = magnitude
        tilt = (magnitude * math.cos(direction), magnitude * math.sin(direction))
        obstacles = [_sample(ctx, make_static_near_path)]
        if ctx.rng.random() < 0.5:
            obstacles.append(_sample(ctx, make_crossing))
    elif kind == "mix":
        kinds = sorted(MAKERS)
        obstacles = [_sample(ctx, MAKERS[kinds[int(ctx.rng.integers(len(kinds)))]])
                     for _ in range(ctx.count("count", (2, 4)))]
    else:  # pragma: no cover - spec validation refuses unknown types
        raise GenerationError(f"unknown class type {kind!r}")
    return obstacles, tilt[0], tilt[1], blocked


#: Per class type: (reference speed range [m/s], move time range [s], settle time [s]).
TIMING = {"crowd": ((0.2, 0.3), (6.0, 8.0), 2.0), "blocked_goal": ((0.25, 0.35), (5.0, 7.0), 5.0),
          "overtaking": ((0.25, 0.35), (7.0, 9.0), 2.0)}
DEFAULT_TIMING = ((0.25, 0.4), (6.0, 8.0), 2.0)


def _draw(ctx: _Context, index: int) -> tuple[dict, bool]:
    """One draw of a whole scenario (rotated by a drawn heading) and its blocked flag."""
    obstacles, phi_x, phi_y, blocked = _obstacles(ctx, ctx.cls.type)
    heading = float(ctx.rng.uniform(0.0, 2.0 * math.pi))
    c, s = math.cos(heading), math.sin(heading)

    def rot(xy):
        return [round(c * xy[0] - s * xy[1], DIGITS), round(s * xy[0] + c * xy[1], DIGITS)]

    scenario = {
        "name": f"{ctx.cls.name}_{index:03d}",
        "duration": ctx.duration,
        "robot_radius": ctx.spec.robot_radius,
        "initial_state": [0.0, 0.0, round(phi_x, 6), round(phi_y, 6), 0.0],
        "reference": {"waypoints": [[0.0, 0.0], rot((ctx.length, 0.0))],
                      "speed": round(ctx.speed, DIGITS)},
        "disturbance": "none",
        "obstacles": [{"position": rot(o["position"]), "velocity": rot(o["velocity"]),
                       "radius": o["radius"]} for o in obstacles],
    }
    return scenario, blocked


def generate(spec: CampaignSpec, cls: ClassSpec, index: int) -> Generated:
    """Scenario ``index`` of class ``cls``: deterministic in (spec.seed, cls.name, index).

    Raises
    ------
    GenerationError
        When the class's ranges admit no feasible scenario.
    """
    sequence = scenario_seed(spec.seed, cls.name, index)
    geometry_seq, plant_seq = sequence.spawn(2)
    rng = np.random.default_rng(geometry_seq)
    speeds, moves, settle = TIMING.get(cls.type, DEFAULT_TIMING)
    speed = float(rng.uniform(*cls.range_of("ref_speed", speeds)))
    move = float(rng.uniform(*cls.range_of("move_time", moves)))
    settle = cls.range_of("settle_time", (settle, settle))[0]
    speed = round(speed, DIGITS)
    length = round(speed * move, DIGITS)
    # whole tenths of a second: a whole number of every sim period (the sim refuses others)
    duration = round(math.ceil((move + settle) * 10.0 - 1e-9) / 10.0, 1)
    ctx = _Context(rng, cls, spec, length, speed, duration)
    for _ in range(MAX_ATTEMPTS // 10):
        scenario, blocked = _draw(ctx, index)
        problems = feasibility_problems(scenario, spec, blocked)
        if not problems:
            break
    else:
        raise GenerationError(f"class {cls.name}: no feasible scenario in {MAX_ATTEMPTS // 10} "
                              f"draws ({problems[0]}); widen its ranges")
    plant_rng = np.random.default_rng(plant_seq)
    direction = tuple(float(x) for x in plant_rng.uniform(-1.0, 1.0, size=len(MISMATCH_KEYS)))
    return Generated(scenario, int(geometry_seq.generate_state(1)[0]), direction,
                     float(plant_rng.random()), blocked)


def disturbance_of(generated: Generated, setting: str) -> str:
    """``paper`` | ``none`` from a class/variant setting (``random`` uses the scenario's draw)."""
    if setting == "random":
        return "paper" if generated.disturbance_draw < 0.5 else "none"
    return setting


def plant_factors(generated: Generated, bound: float) -> dict[str, float]:
    """Factors ``1 + bound u`` on the plant's :data:`MISMATCH_KEYS` (empty for bound 0)."""
    if bound <= 0.0:
        return {}
    return {k: round(1.0 + bound * u, 6) for k, u in zip(MISMATCH_KEYS, generated.plant_direction)}
