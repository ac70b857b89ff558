"""Foxglove's npm libraries for the tests: Node and the packages of tests/js, and a small
evaluator of Foxglove message paths (the subset docs/foxglove_layout.json uses)."""

from __future__ import annotations

import math
import os
import re
import shutil
import socket
import subprocess
from pathlib import Path

import pytest

JS = Path(__file__).resolve().parent / "js"


def node_or_skip() -> str:
    """The ``node`` executable after ``npm ci`` of tests/js when needed; skip without Node."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("Node.js and npm are not installed: Foxglove's readers are npm packages")
    version = subprocess.run([node, "--version"], capture_output=True, text=True).stdout
    if int(version.strip().lstrip("v").split(".")[0]) < 18:
        pytest.skip(f"Node {version.strip()} is older than 18 (Foxglove's libraries need 18+)")
    installed = JS / "node_modules" / ".package-lock.json"
    lock = JS / "package-lock.json"
    if not installed.exists() or installed.stat().st_mtime < lock.stat().st_mtime:
        env = dict(os.environ, npm_config_cache=os.environ.get(
            "npm_config_cache", str(Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
                                    / "ballbot" / "npm")))
        res = subprocess.run([npm, "ci", "--no-audit", "--no-fund", "--prefix", str(JS)],
                             capture_output=True, text=True, timeout=600, env=env)
        assert res.returncode == 0, f"npm ci failed:\n{res.stderr[-2000:]}"
    return node


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


_TOKEN = re.compile(r'\.(?P<field>[A-Za-z_][A-Za-z0-9_]*)|\[(?P<index>\d+|:)\]'
                    r'|\{(?P<key>[A-Za-z_][A-Za-z0-9_]*)=="(?P<value>[^"]*)"\}')


def split_path(path: str, topics) -> tuple[str, str]:
    """(topic, rest) of a message path: the longest topic the path starts with."""
    for topic in sorted(topics, key=len, reverse=True):
        if path == topic or (path.startswith(topic) and path[len(topic)] in ".[{"):
            return topic, path[len(topic):]
    raise AssertionError(f"{path}: no such topic in the bag")


def evaluate(message, rest: str) -> list:
    """Values a message path (``.field``, ``[N]``, ``[:]``, ``{field=="text"}``) selects."""
    values = [message]
    pos = 0
    while pos < len(rest):
        m = _TOKEN.match(rest, pos)
        assert m, f"unsupported message path syntax at {rest[pos:]!r}"
        pos = m.end()
        if m["field"]:
            values = [getattr(v, m["field"]) for v in values]
        elif m["index"] == ":":
            values = [item for v in values for item in v]
        elif m["index"] is not None:
            k = int(m["index"])
            values = [v[k] for v in values if len(v) > k]
        else:
            values = [v for v in values if str(getattr(v, m["key"])) == m["value"]]
    return values


def plottable(value) -> bool:
    """As Foxglove's Plot panel converts a value: numbers, booleans and numeric strings."""
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False
