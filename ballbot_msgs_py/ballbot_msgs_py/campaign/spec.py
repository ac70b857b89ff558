"""The campaign file (``config/campaigns/*.yaml``): frozen, validated dataclasses. Pure.

Format (every key but ``classes`` optional; defaults in brackets)::

    name: safety                     # [the file's stem]
    seed: 2026                       # [0] same spec + seed -> the same scenarios
    robot_radius: 0.15               # m [0.15], the robot body radius of every scenario
    spawn_clearance_m: 0.3           # m [0.3], no obstacle this close to the body at t = 0
    rest_margin_m: 0.05              # m [0.05], a moving obstacle never passes the robot's start or
                                     #   the reference's end closer than this (body included)
    max_obstacle_speed: 0.8          # m/s [0.8], and at most 0.8
    reach_tolerance_m: 0.15          # m [0.15], "reached": final error at most this
    tilt_limit_deg: 20.0             # deg [20], "upright": max tilt at most this
    speed_limit_m_s: 1.0             # m/s [1.0], summary.md counts the runs faster than this
    run_timeout_s: 900               # wall s per run [120 + 60 x sim duration]
    classes:                         # one entry per scenario class
      - name: crossing               # a name of your choice (a column of the results)
        type: crossing               # [name] the generator: see CLASS_TYPES
        runs: 20                     # [1] scenarios of this class
        disturbance: random          # [random] paper | none | random (each scenario draws one)
        plant_mismatch: 0.2          # [0] the plant's m_a, l, J_a each off the controller's
                                     #   model by a drawn factor in [1 - b, 1 + b]
        ranges: {speed: [0.3, 0.8]}  # overrides of the generator's parameter ranges
        params: {nmpc.horizon: 0.8}  # node parameter overrides for this class's runs
    variants:                        # cartesian product; every scenario runs in every variant
      nmpc.use_cbf: [true, false]
      scenario.disturbance: [paper, none]

Parameter keys (``params`` and ``variants``): ``NODE/param.path`` addresses one node
(``eso_node/alpha_1``); ``nmpc.*`` is short for ``nmpc_node/nmpc.*``. They are written to the
run's ``--params`` file. The keys ``scenario.disturbance`` and ``scenario.plant_mismatch``
override the class's setting instead.

Feasible by construction (asserted by the generator): no obstacle within ``spawn_clearance_m``
of the robot's body at t = 0; every obstacle speed <= ``max_obstacle_speed`` (<= 0.8 m/s); along
its analytic path over the run, no moving obstacle comes within ``rest_margin_m`` of a robot at
rest at its start position or at the reference's end; no static obstacle covers the reference's
end except in ``blocked_goal`` scenarios, where that is the point.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ballbot_msgs_py.errors import ConfigError
from ballbot_msgs_py.params import read_yaml_file

CLASS_TYPES = ("crossing", "head_on", "overtaking", "crowd", "narrow_gap", "blocked_goal",
               "tilted_start", "mix")
DISTURBANCE_CHOICES = ("paper", "none", "random")
NODE_NAMES = ("sim_node", "eso_node", "nmpc_node", "obstacles_node")
#: ``nmpc.x`` is the controller's own ``nmpc`` parameter group.
NODE_SHORTHANDS = {"nmpc": "nmpc_node"}
SCENARIO_KEYS = ("scenario.disturbance", "scenario.plant_mismatch")
MAX_MISMATCH = 0.5
MAX_OBSTACLE_SPEED = 0.8


def _check(condition: bool, where: str, message: str) -> None:
    if not condition:
        raise ConfigError(f"{where}: {message}")


def _number(value: Any, where: str) -> float:
    _check(not isinstance(value, bool) and isinstance(value, (int, float))
           and math.isfinite(float(value)), where, f"expected a number, got {value!r}")
    return float(value)


def node_of(key: str) -> tuple[str, str]:
    """``(node, param.path)`` of a parameter key; ConfigError naming the key when unknown."""
    if "/" in key:
        node, param = key.split("/", 1)
    else:
        node, param = NODE_SHORTHANDS.get(key.split(".", 1)[0], ""), key
    _check(node in NODE_NAMES and bool(param) and not param.startswith("."), key,
           f"unknown parameter key (use NODE/param with NODE one of {', '.join(NODE_NAMES)}, "
           f"'nmpc.*', or {' / '.join(SCENARIO_KEYS)})")
    return node, param


def _check_scenario_value(key: str, value: Any, where: str) -> Any:
    if key == "scenario.disturbance":
        _check(value in DISTURBANCE_CHOICES, where,
               f"must be one of {', '.join(DISTURBANCE_CHOICES)}, got {value!r}")
        return value
    bound = _number(value, where)
    _check(0.0 <= bound <= MAX_MISMATCH, where, f"must be in [0, {MAX_MISMATCH}], got {bound}")
    return bound


def _check_param(key: str, value: Any, where: str) -> tuple[str, Any]:
    if key in SCENARIO_KEYS:
        return key, _check_scenario_value(key, value, where)
    node_of(key)
    _check(isinstance(value, (bool, int, float, str, list)), where,
           f"expected a scalar or a list, got {value!r}")
    return key, value


@dataclasses.dataclass(frozen=True)
class ClassSpec:
    """One scenario class of a campaign (see the module docstring)."""

    name: str
    type: str
    runs: int = 1
    disturbance: str = "random"
    plant_mismatch: float = 0.0
    ranges: tuple[tuple[str, tuple[float, float]], ...] = ()
    params: tuple[tuple[str, Any], ...] = ()

    def range_of(self, key: str, default: tuple[float, float]) -> tuple[float, float]:
        """The (low, high) of generator parameter ``key``: the spec's override, else ``default``."""
        return dict(self.ranges).get(key, default)


@dataclasses.dataclass(frozen=True)
class Variant:
    """One point of the variants' cartesian product: ``name`` and its overrides."""

    index: int
    name: str
    overrides: tuple[tuple[str, Any], ...] = ()


@dataclasses.dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign file."""

    name: str
    classes: tuple[ClassSpec, ...]
    seed: int = 0
    variants: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    robot_radius: float = 0.15
    spawn_clearance_m: float = 0.3
    rest_margin_m: float = 0.05
    max_obstacle_speed: float = MAX_OBSTACLE_SPEED
    reach_tolerance_m: float = 0.15
    tilt_limit_deg: float = 20.0
    speed_limit_m_s: float = 1.0
    run_timeout_s: float | None = None

    def variant_list(self) -> list[Variant]:
        """The cartesian product of ``variants`` in file order (one empty variant without any)."""
        if not self.variants:
            return [Variant(0, "default")]
        keys = [k for k, _ in self.variants]
        out = []
        for i, values in enumerate(itertools.product(*(v for _, v in self.variants))):
            name = ",".join(f"{k.rsplit('.', 1)[-1].rsplit('/', 1)[-1]}={_text(v)}"
                            for k, v in zip(keys, values))
            out.append(Variant(i, name, tuple(zip(keys, values))))
        return out

    def class_named(self, name: str) -> ClassSpec:
        return next(c for c in self.classes if c.name == name)


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _class_from(data: Any, where: str) -> ClassSpec:
    _check(isinstance(data, Mapping), where, f"expected a mapping, got {data!r}")
    known = {f.name for f in dataclasses.fields(ClassSpec)}
    unknown = sorted(set(data) - known)
    _check(not unknown, f"{where}.{unknown[0] if unknown else ''}",
           f"unknown key (known: {', '.join(sorted(known))})")
    _check(isinstance(data.get("name"), str) and data["name"].replace("_", "").isalnum(),
           f"{where}.name", f"expected a simple name (letters, digits, _), got {data.get('name')!r}")
    name = data["name"]
    kind = data.get("type", name)
    _check(kind in CLASS_TYPES, f"{where}.type",
           f"unknown class type {kind!r} (one of {', '.join(CLASS_TYPES)})")
    runs = data.get("runs", 1)
    _check(isinstance(runs, int) and not isinstance(runs, bool) and runs >= 0, f"{where}.runs",
           f"expected an integer >= 0, got {runs!r}")
    disturbance = _check_scenario_value("scenario.disturbance", data.get("disturbance", "random"),
                                        f"{where}.disturbance")
    mismatch = _check_scenario_value("scenario.plant_mismatch", data.get("plant_mismatch", 0.0),
                                     f"{where}.plant_mismatch")
    ranges = []
    raw_ranges = data.get("ranges") or {}
    _check(isinstance(raw_ranges, Mapping), f"{where}.ranges", "expected a mapping")
    for key, value in raw_ranges.items():
        w = f"{where}.ranges.{key}"
        if not isinstance(value, (list, tuple)):
            value = [value, value]
        _check(len(value) == 2, w, f"expected [low, high], got {value!r}")
        low, high = _number(value[0], w), _number(value[1], w)
        _check(low <= high, w, f"low {low} > high {high}")
        ranges.append((str(key), (low, high)))
    raw_params = data.get("params") or {}
    _check(isinstance(raw_params, Mapping), f"{where}.params", "expected a mapping")
    params = tuple(_check_param(str(k), v, f"{where}.params.{k}") for k, v in raw_params.items())
    return ClassSpec(name, kind, runs, disturbance, mismatch, tuple(ranges), params)


def spec_from_mapping(data: Any, default_name: str = "campaign") -> CampaignSpec:
    """Validate plain YAML data into a :class:`CampaignSpec`; ConfigError names the key."""
    _check(isinstance(data, Mapping), "campaign", "expected a mapping of campaign keys")
    known = {f.name for f in dataclasses.fields(CampaignSpec)}
    unknown = sorted(set(data) - known)
    _check(not unknown, unknown[0] if unknown else "", f"unknown key (known: {', '.join(sorted(known))})")
    raw_classes = data.get("classes")
    _check(isinstance(raw_classes, list) and bool(raw_classes), "classes",
           "expected a non-empty list of classes")
    classes = tuple(_class_from(c, f"classes[{i}]") for i, c in enumerate(raw_classes))
    names = [c.name for c in classes]
    _check(len(set(names)) == len(names), "classes", f"class names repeat: {names}")
    seed = data.get("seed", 0)
    _check(isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0, "seed",
           f"expected an integer >= 0, got {seed!r}")
    variants = []
    raw_variants = data.get("variants") or {}
    _check(isinstance(raw_variants, Mapping), "variants", "expected a mapping KEY: [values]")
    for key, values in raw_variants.items():
        where = f"variants.{key}"
        _check(isinstance(values, list) and bool(values), where, "expected a non-empty list")
        variants.append((str(key), tuple(_check_param(str(key), v, f"{where}[{i}]")[1]
                                         for i, v in enumerate(values))))
    floats = {}
    for key, default, low, high in (("robot_radius", 0.15, 0.0, 1.0),
                                    ("spawn_clearance_m", 0.3, 0.3, 5.0),
                                    ("rest_margin_m", 0.05, 0.0, 5.0),
                                    ("max_obstacle_speed", MAX_OBSTACLE_SPEED, 0.0,
                                     MAX_OBSTACLE_SPEED),
                                    ("reach_tolerance_m", 0.15, 0.0, 10.0),
                                    ("tilt_limit_deg", 20.0, 0.0, 90.0),
                                    ("speed_limit_m_s", 1.0, 0.0, 100.0)):
        value = _number(data.get(key, default), key)
        _check(low <= value <= high, key, f"must be in [{low:g}, {high:g}], got {value:g}")
        floats[key] = value
    timeout = data.get("run_timeout_s")
    if timeout is not None:
        timeout = _number(timeout, "run_timeout_s")
        _check(timeout > 0, "run_timeout_s", f"must be > 0 s, got {timeout}")
    name = data.get("name", default_name)
    _check(isinstance(name, str) and bool(name), "name", f"expected a string, got {name!r}")
    return CampaignSpec(name=name, classes=classes, seed=seed, variants=tuple(variants),
                        run_timeout_s=timeout, **floats)


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate a campaign file; ConfigError starts with the file name."""
    data = read_yaml_file(path)
    try:
        return spec_from_mapping(data, Path(path).stem)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def params_document(overrides: Mapping[str, Any] | tuple) -> dict:
    """A ``--params`` file's content from parameter keys (scenario keys are skipped).

    ``{"nmpc.use_cbf": False}`` -> ``{"nmpc_node": {"ros__parameters": {"nmpc": {"use_cbf": False}}}}``.
    """
    doc: dict = {}
    items = overrides.items() if isinstance(overrides, Mapping) else overrides
    for key, value in items:
        if key in SCENARIO_KEYS:
            continue
        node, param = node_of(key)
        group = doc.setdefault(node, {"ros__parameters": {}})["ros__parameters"]
        *path, leaf = param.split(".")
        for part in path:
            group = group.setdefault(part, {})
        group[leaf] = value
    return doc
