"""ROS parameters derived from the frozen config dataclasses: names, types, descriptions, ranges.

Pure (no rclpy). Every init field of a node's config dataclass is one ROS parameter; a nested
dataclass field becomes a dotted group (``model.m_a``, ``nmpc.horizon``). The text a user sees
(description, unit, range, read-only) lives in one table per dataclass, registered next to it
with :func:`describe`::

    describe(SimConfig, {
        "torque_limit": ParamDoc("saturation of each wheel torque", "N m", "(0, inf)"),
        ...
    })

A field added later is declared automatically; ``tests/test_param_specs.py`` requires that it
gets a description too. Ranges use interval notation: ``(0, inf)`` excludes 0, ``[0, 90)``
includes 0. ROS ranges are closed, so an open end is declared at its bound and refused here.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from collections.abc import Mapping
from typing import Any

from ballbot_msgs_py.config import from_mapping
from ballbot_msgs_py.errors import ConfigError
from ballbot_msgs_py.params import nest

_INTERVAL = re.compile(r"^\s*([\[(])\s*([^,\s]+)\s*,\s*([^\]\s)]+)\s*([\])])\s*$")


@dataclasses.dataclass(frozen=True)
class ParamDoc:
    """What a user reads about one parameter.

    Parameters
    ----------
    description : str
        One sentence, without the unit.
    unit : str
        SI unit (``"Hz"``, ``"N m"``, ``"wall s"``), ``""`` when dimensionless or text.
    interval : str
        ``""`` (no range) or interval notation, e.g. ``"(0, inf)"``, ``"[0, 1]"``.
    read_only : bool
        True when the node cannot take a new value while it runs (its core's config is frozen).
    derived : bool
        True for a field the node sets from other parameters (not a ROS parameter at all).
    """

    description: str
    unit: str = ""
    interval: str = ""
    read_only: bool = True
    derived: bool = False

    def bounds(self) -> tuple[float, float, bool, bool] | None:
        """(low, high, low_open, high_open), or None without a range."""
        if not self.interval:
            return None
        match = _INTERVAL.match(self.interval)
        if match is None:
            raise ValueError(f"bad interval {self.interval!r}")
        low, high = float(match.group(2)), float(match.group(3))
        return low, high, match.group(1) == "(", match.group(4) == ")"

    def text(self) -> str:
        """The description as ``ros2 param describe`` shows it: sentence, [unit], range."""
        out = self.description
        if self.unit:
            out += f" [{self.unit}]"
        if self.interval:
            out += f", range {self.interval}"
        return out


#: The table of each described dataclass (see :func:`describe`).
_DOCS: dict[type, dict[str, ParamDoc]] = {}


def describe(cls: type, table: Mapping[str, ParamDoc]) -> None:
    """Register the parameter table of dataclass ``cls``; every key must name an init field."""
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    stray = sorted(set(table) - names)
    if stray:
        raise ValueError(f"{cls.__name__}: table names no such field: {', '.join(stray)}")
    for name, doc in table.items():
        doc.bounds()  # a bad interval fails at import, not at a user's start-up
    _DOCS[cls] = dict(table)


def docs_of(cls: type) -> dict[str, ParamDoc]:
    """The registered table of ``cls`` (empty when none)."""
    return _DOCS.get(cls, {})


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """One declared parameter: dotted ``name``, ROS ``kind``, ``default`` value, its doc."""

    name: str
    kind: str            # double, integer, bool, string, double_array, integer_array, ...
    default: Any
    doc: ParamDoc | None

    @property
    def is_array(self) -> bool:
        return self.kind.endswith("_array")

    def description(self) -> str:
        return self.doc.text() if self.doc is not None else ""


_SCALARS = {float: "double", int: "integer", bool: "bool", str: "string"}


def ros_kind(annotation: Any) -> str | None:
    """ROS parameter type of a field annotation, or None when ROS cannot hold it."""
    if annotation in _SCALARS:
        return _SCALARS[annotation]
    if typing.get_origin(annotation) is tuple:
        args = [a for a in typing.get_args(annotation) if a is not Ellipsis]
        if args and all(a == args[0] for a in args) and args[0] in _SCALARS:
            return _SCALARS[args[0]] + "_array"
    return None


def _default(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return None


def parameter_specs(cls: type, prefix: str = "") -> list[ParamSpec]:
    """Every parameter of dataclass ``cls`` (nested dataclasses flattened), in field order.

    Raises
    ------
    TypeError
        For a field that is neither derived nor of a type a ROS parameter can hold.
    """
    hints = typing.get_type_hints(cls)
    table = docs_of(cls)
    out: list[ParamSpec] = []
    for field in dataclasses.fields(cls):
        if not field.init:
            continue
        doc = table.get(field.name)
        if doc is not None and doc.derived:
            continue
        annotation = hints[field.name]
        name = prefix + field.name
        if dataclasses.is_dataclass(annotation):
            out += parameter_specs(annotation, name + ".")
            continue
        kind = ros_kind(annotation)
        if kind is None:
            raise TypeError(f"{cls.__name__}.{field.name}: {annotation} cannot be a ROS "
                            "parameter (mark it derived in the table)")
        default = _default(field)
        out.append(ParamSpec(name, kind, list(default) if isinstance(default, tuple) else default,
                             doc))
    return out


def check_range(spec: ParamSpec, value: Any) -> None:
    """Refuse a number outside its table range, naming the parameter."""
    bounds = spec.doc.bounds() if spec.doc is not None else None
    if bounds is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    low, high, low_open, high_open = bounds
    below = value < low or (low_open and value == low)
    above = value > high or (high_open and value == high)
    if below or above or (isinstance(value, float) and math.isnan(value)):
        unit = f" {spec.doc.unit}" if spec.doc.unit else ""
        raise ConfigError(f"{spec.name}: must be in {spec.doc.interval}{unit}, got {value!r}")


def build_config(cls: type, values: Mapping[str, Any]) -> tuple[Any, dict[str, Any]]:
    """Validate flat ``values`` (dotted names) into dataclass ``cls``.

    Returns the frozen config and the value of every parameter as it will be declared (from the
    config, so ``5`` given for a double is declared ``5.0``). Raises ConfigError naming the key
    on an unknown name, a wrong type or a value out of range.
    """
    specs = {s.name: s for s in parameter_specs(cls)}
    unknown = sorted(set(values) - set(specs))
    if unknown:
        raise ConfigError(f"{unknown[0]}: unknown parameter")
    for name, value in values.items():
        check_range(specs[name], value)
    config = from_mapping(cls, nest(values))
    declared = {}
    for name, spec in specs.items():
        value: Any = config
        for part in name.split("."):
            value = getattr(value, part)
        declared[name] = list(value) if isinstance(value, tuple) else value
    return config, declared


def help_text(node_name: str, description: str, cls: type, defaults: Mapping[str, Any]) -> str:
    """``--help`` of a node: its command line and every parameter with default and meaning."""
    lines = [f"usage: {node_name} [--ros-args [--params-file FILE] [-p NAME:=VALUE] "
             "[-r __ns:=/NAMESPACE] [-r FROM:=TO] ...]", "", description, "",
             "Installed defaults are loaded first; --params-file and -p override them. An unknown",
             "parameter, a wrong type or a value out of range stops start-up (exit code 2).", "",
             "parameters (name, type, default: description [unit], range):"]
    for spec in parameter_specs(cls):
        value = defaults.get(spec.name, spec.default)
        ro = "" if spec.doc is None or spec.doc.read_only else " (changeable while running)"
        lines.append(f"  {spec.name} ({spec.kind}, {value!r}): {spec.description()}{ro}")
    return "\n".join(lines)

