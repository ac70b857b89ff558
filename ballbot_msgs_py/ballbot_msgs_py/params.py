"""Parameter files in the ``node_name: ros__parameters:`` form, read strictly. Pure (no rclpy).

rclpy silently ignores a parameter a node never declares, and it does not say which file section
a value came from. This module reads the files itself, to tell the two kinds of section apart:

* a section that names the node (``sim_node``, ``/robot1/sim_node``): every key must be one of
  the node's parameters, else start-up stops with one line naming the key;
* a wildcard section (``/**``, ``/robot1/*``): shared by every node, so a key that this node does
  not have belongs to another node and is skipped (``config/model.yaml`` holds the model and the
  rates that several nodes share in ``/**``).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from ballbot_msgs_py.errors import ConfigError


def read_yaml_file(path: str | Path) -> Any:
    """Read one YAML file; raise :class:`ConfigError` with the file name on any problem."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ConfigError(f"{path}: not valid YAML{where}") from None


def flatten(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"model": {"m_a": 1}}`` -> ``{"model.m_a": 1}``."""
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        if isinstance(value, Mapping):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _pattern(key: str) -> re.Pattern:
    """rcl's node-name matching: ``**`` any number of segments, ``*`` one segment."""
    key = "/" + key.lstrip("/")
    parts = [".*" if p == "**" else re.escape(p).replace(r"\*", "[^/]*") for p in key.split("/")]
    regex = "/".join(parts).replace("/.*", "(/.*)?") if "**" in key else "/".join(parts)
    return re.compile(f"^{regex}$")


def section_kind(key: str, fqn: str) -> str | None:
    """``"node"`` when section ``key`` names the node ``fqn`` exactly, ``"wildcard"`` when it
    matches it by a pattern, None when it addresses another node."""
    key = str(key)
    if "*" not in key:
        return "node" if "/" + key.lstrip("/") == fqn else None
    return "wildcard" if _pattern(key).match(fqn) else None


def file_sections(path: str | Path, fqn: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """The flat values of ``path`` addressed to node ``fqn``: (named sections, wildcards).

    Every section must be ``{ros__parameters: mapping}`` (as rcl requires), whichever node it
    addresses. Later sections override earlier ones, as in rcl.

    Raises
    ------
    ConfigError
        On a missing or unreadable file, invalid YAML or a malformed section.
    """
    data = read_yaml_file(path)
    named: dict[str, Any] = {}
    wildcard: dict[str, Any] = {}
    if data is None:
        return named, wildcard
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: expected 'node_name: ros__parameters:' mappings")
    for key, section in data.items():
        if not isinstance(section, Mapping) or set(section) != {"ros__parameters"}:
            raise ConfigError(f"{path}: {key}: expected exactly one key 'ros__parameters'")
        params = section["ros__parameters"]
        if params is None:
            continue
        if not isinstance(params, Mapping):
            raise ConfigError(f"{path}: {key}.ros__parameters: expected a mapping")
        kind = section_kind(key, fqn)
        if kind == "node":
            named.update(flatten(params))
        elif kind == "wildcard":
            wildcard.update(flatten(params))
    return named, wildcard


def ros_args_files_and_overrides(ros_args: list[str]) -> tuple[list[str], list[str]]:
    """The ``--params-file`` paths and the ``-p`` names in rclpy arguments, in order."""
    files: list[str] = []
    names: list[str] = []
    inside = False
    i = 0
    while i < len(ros_args):
        arg = ros_args[i]
        if arg == "--ros-args":
            inside = True
        elif arg == "--":
            inside = False
        elif inside and arg == "--params-file" and i + 1 < len(ros_args):
            files.append(ros_args[i + 1])
            i += 1
        elif inside and arg in ("-p", "--param") and i + 1 < len(ros_args):
            names.append(ros_args[i + 1].split(":=", 1)[0])
            i += 1
        i += 1
    return files, names


def load_parameter_files(files, node_name: str, namespace: str = "/") -> dict[str, Any]:
    """Every value of ``files`` addressed to ``node_name``, nested (``{"model": {"m_a": ..}}``).

    Wildcard sections first, then the node's own, file after file. The values are not checked
    against any config (tools that read one group, e.g. ``model``, use this).
    """
    fqn = "/" + "/".join(p for p in (namespace.strip("/"), node_name) if p)
    flat: dict[str, Any] = {}
    for path in files:
        named, wildcard = file_sections(path, fqn)
        flat.update(wildcard)
        flat.update(named)
    return nest(flat)


def nest(values: Mapping[str, Any]) -> dict[str, Any]:
    """``{"model.m_a": 1}`` -> ``{"model": {"m_a": 1}}`` (the inverse of :func:`flatten`)."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out
