"""Complete message definitions (rosbag2's MCAP schema text) from the installed ``.msg`` files.

rosbag2 (Jazzy, ``rosbag2_cpp/message_definitions/local_message_definition_source.cpp``) stores
one schema per type with encoding ``ros2msg``: the type's ``.msg`` text, then for every
dependency, depth first and each only once, a line of 80 ``=``, a line ``MSG: pkg/Type`` and that
type's ``.msg`` text. Dependencies are the first token of each non-comment line that is not a
primitive type; a bare ``Type`` is resolved in the package of the file that names it. Like
rosbag2, the dependencies of one file are visited in sorted order and each delimiter names the
type as the ``.msg`` text spells it (``builtin_interfaces/Time``, without ``/msg/``)::

    <root .msg text>
    ================================================================================
    MSG: builtin_interfaces/Time
    <Time.msg text>

A type with no ``.msg`` file falls back to ``.idl`` (encoding ``ros2idl``, delimiter ``IDL:``,
dependencies from ``#include`` lines) and, failing that, to encoding ``unknown`` with no text.

The ``.msg`` files ship in ``<prefix>/share/<pkg>/msg/``; the prefixes searched are those of
``AMENT_PREFIX_PATH`` and then ``sys.prefix`` (the virtualenv), so nothing needs sourcing.
Pure: no rclpy.
"""

from __future__ import annotations

import json
import os
import re
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

DELIMITER = "=" * 80 + "\n"

#: Same pattern as rosbag2: first token of a line, optionally followed by an array suffix.
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_IDL_INCLUDE = re.compile(r"(?:^|\n)#include\s+(?:\"|<)([a-zA-Z0-9_/]+)\.idl(?:\"|>)")
_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_2 = re.compile(rf"^({_NAME})/({_NAME})$")
_TYPE_3 = re.compile(rf"^({_NAME})/({_NAME})/({_NAME})$")

#: rosbag2's primitive list, plus ``wstring`` (rosbag2 would look for a ``pkg/wstring`` file).
PRIMITIVE_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring"})


class DefinitionNotFound(LookupError):
    """No definition file for a type in any prefix."""


@dataclass(frozen=True)
class MessageDefinition:
    """A complete definition: ``encoding`` is ``ros2msg``, ``ros2idl`` or ``unknown``."""

    type_name: str
    encoding: str
    text: str

    @property
    def data(self) -> bytes:
        return self.text.encode()


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> ``(pkg, "msg", Type)``; ValueError if neither."""
    m = _TYPE_3.match(type_name)
    if m:
        return m.group(1), m.group(2), m.group(3)
    m = _TYPE_2.match(type_name)
    if m:
        return m.group(1), "msg", m.group(2)
    raise ValueError(f"not a ROS type name: {type_name!r}")


def normalize_type_name(type_name: str) -> str:
    """``pkg/Type`` -> ``pkg/msg/Type``; ``pkg/srv/Type`` stays as it is."""
    pkg, ns, name = split_type_name(type_name)
    return f"{pkg}/{ns}/{name}"


def prefixes() -> list[Path]:
    """Install prefixes searched for ``share/<pkg>``: AMENT_PREFIX_PATH, then sys.prefix."""
    out: list[Path] = []
    for entry in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if entry:
            out.append(Path(entry))
    out.append(Path(sys.prefix))
    seen: set[Path] = set()
    unique = []
    for p in out:
        if p not in seen:
            seen.add(p)
            unique.append(p)
    return unique


def find_definition_file(type_name: str, extension: str) -> Path:
    """The ``share/<pkg>/<ns>/<Type><extension>`` file of a type; DefinitionNotFound if absent."""
    pkg, ns, name = split_type_name(type_name)
    for prefix in prefixes():
        path = prefix / "share" / pkg / ns / f"{name}{extension}"
        if path.is_file():
            return path
    raise DefinitionNotFound(type_name)


def _msg_dependencies(text: str, package: str) -> list[str]:
    deps: set[str] = set()
    for m in _MSG_FIELD_TYPE.finditer(text):
        token = m.group(1)
        if token in PRIMITIVE_TYPES:
            continue
        deps.add(token if "/" in token else f"{package}/{token}")
    return sorted(deps)


def _idl_dependencies(text: str) -> list[str]:
    return sorted({m.group(1) for m in _IDL_INCLUDE.finditer(text)})


@lru_cache(maxsize=None)
def _load(type_name: str, extension: str) -> tuple[str, tuple[str, ...]]:
    path = find_definition_file(type_name, extension)
    text = path.read_text(encoding="utf-8")
    if extension == ".msg":
        deps = _msg_dependencies(text, split_type_name(type_name)[0])
    else:
        deps = _idl_dependencies(text)
    return text, tuple(deps)


def _full_text(root: str, extension: str, tag: str) -> str:
    seen: set[str] = set()

    def append(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"definition of {root} nests too deeply")
        text, deps = _load(type_name, extension)
        parts = [text]
        for dep in deps:
            if dep in seen:
                continue
            seen.add(dep)
            parts.append("\n" + DELIMITER + f"{tag}: {dep}\n" + append(dep, depth - 1))
        return "".join(parts)

    return append(root, 50)


@lru_cache(maxsize=None)
def message_definition(type_name: str) -> MessageDefinition:
    """The complete definition of ``type_name`` (``pkg/msg/Type`` or ``pkg/Type``), cached."""
    try:
        split_type_name(type_name)
    except ValueError:
        return MessageDefinition(type_name, "unknown", "")
    try:
        return MessageDefinition(type_name, "ros2msg", _full_text(type_name, ".msg", "MSG"))
    except DefinitionNotFound:
        pass
    try:
        text = DELIMITER + f"IDL: {type_name}\n" + _full_text(type_name, ".idl", "IDL")
        return MessageDefinition(type_name, "ros2idl", text)
    except DefinitionNotFound:
        return MessageDefinition(type_name, "unknown", "")


@lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """The ``RIHS01_...`` type hash from the installed ``<Type>.json``, or "" if unknown."""
    try:
        path = find_definition_file(type_name, ".json")
        data = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, OSError, DefinitionNotFound):
        return ""
    wanted = normalize_type_name(type_name)
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == wanted:
            return str(entry.get("hash_string", ""))
    return ""
