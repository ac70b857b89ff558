"""Parameter files in the ``node_name: ros__parameters:`` form, read strictly.

rclpy silently ignores parameters a node never declares, so our nodes read their parameter files
themselves: every key must belong to the node's config dataclass, or start-up fails with one line
naming the key. Pure (no rclpy).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from ballbot_msgs_py.errors import ConfigError


def _merge(into: dict[str, Any], update: Mapping[str, Any]) -> None:
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        elif isinstance(value, Mapping):
            into[key] = {}
            _merge(into[key], value)
        else:
            into[key] = value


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


def node_keys(node_name: str, namespace: str = "/") -> set[str]:
    """The top-level keys of a parameter file that address this node."""
    ns = namespace.strip("/")
    keys = {"/**", node_name, "/" + node_name}
    if ns:
        keys |= {f"/{ns}/{node_name}", f"{ns}/{node_name}", f"/{ns}/**"}
    return keys


def load_parameter_files(files: Iterable[str | Path], node_name: str,
                         namespace: str = "/") -> dict[str, Any]:
    """Merge the ``ros__parameters`` sections addressed to ``node_name`` from ``files``.

    Later files override earlier ones. Sections addressed to other nodes are ignored, as rclpy
    does. Returns the nested mapping (``{"model": {"m_a": 4.65}}``).
    """
    merged: dict[str, Any] = {}
    wanted = node_keys(node_name, namespace)
    for path in files:
        data = read_yaml_file(path)
        if data is None:
            continue
        if not isinstance(data, Mapping):
            raise ConfigError(f"{path}: expected 'node_name: ros__parameters:' mappings")
        for key, section in data.items():
            if str(key) not in wanted:
                continue
            if not isinstance(section, Mapping) or set(section) != {"ros__parameters"}:
                raise ConfigError(f"{path}: {key}: expected exactly one key 'ros__parameters'")
            params = section["ros__parameters"]
            if params is None:
                continue
            if not isinstance(params, Mapping):
                raise ConfigError(f"{path}: {key}.ros__parameters: expected a mapping")
            _merge(merged, params)
    return merged


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse one ``a.b:=value`` override (value in YAML syntax) into (["a", "b"], value)."""
    if ":=" not in text:
        raise ConfigError(f"{text!r}: expected NAME:=VALUE")
    name, raw = text.split(":=", 1)
    if not name:
        raise ConfigError(f"{text!r}: empty parameter name")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        raise ConfigError(f"{name}: cannot parse value {raw!r}") from None
    return name.split("."), value


def apply_overrides(params: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Apply ``-p name:=value`` style overrides to a nested parameter mapping, in place."""
    for text in overrides:
        path, value = parse_override(text)
        node = params
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{'.'.join(path)}: {part} is not a group")
        node[path[-1]] = value
    return params
