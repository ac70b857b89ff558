"""The import graph of the four ballbot packages, read from their source with :mod:`ast`.

Nothing is imported: every module file is parsed, and each ``import`` / ``from ... import``
statement anywhere in it (also inside functions) becomes an edge. Importing ``a.b.c`` runs
``a/__init__.py`` and ``a/b/__init__.py`` first, so an edge to ``a.b.c`` is also an edge to ``a``
and ``a.b``. Used by ``tests/test_layers.py`` and ``tests/test_package_xml.py``.

Layers, bottom up (a module may import its own layer and those below, never above):

0. contract -- the top-level modules of ``ballbot_msgs_py`` (topics, QoS, conversions, config, ...)
1. cores -- ``ballbot_sim.dynamics`` / ``sim_core``, ``ballbot_control.eso`` / ``nmpc`` /
   ``reference.trajectory`` / ``reference.sources``, ``ballbot_obstacles.prediction`` /
   ``world``, each package's ``errors`` and package ``__init__``: numpy, scipy, CasADi, never
   rclpy or a ROS message package
2. nodes -- everything else in ``ballbot_sim``, ``ballbot_control``, ``ballbot_obstacles``
   (``*_node``, ``reference.inputs``, ``fast_markers``: the rclpy-facing code)
3. tools -- ``ballbot_msgs_py.bag``, ``.orchestrator``, ``.analysis``, ``.campaign`` (every
   subpackage of ``ballbot_msgs_py``: the contract is its top-level modules only)
"""

from __future__ import annotations

import ast
import os
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("ballbot_msgs_py", "ballbot_sim", "ballbot_control", "ballbot_obstacles")

CONTRACT, CORE, NODE, TOOL = 0, 1, 2, 3
LAYER_NAMES = {CONTRACT: "contract", CORE: "core", NODE: "node", TOOL: "tool"}

#: Modules (and every module below them) that are pure cores.
CORE_PREFIXES = (
    "ballbot_sim.dynamics", "ballbot_sim.sim_core",
    "ballbot_control.eso", "ballbot_control.nmpc",
    "ballbot_control.reference.trajectory", "ballbot_control.reference.sources",
    "ballbot_control.reference.governor", "ballbot_control.reference.pacing",
    "ballbot_sim.lockstep",
    "ballbot_obstacles.prediction", "ballbot_obstacles.world",
    "ballbot_sim.errors", "ballbot_control.errors",
)
#: Package ``__init__`` modules run before any core below them is imported, so they are cores.
CORE_PACKAGES = ("ballbot_sim", "ballbot_control", "ballbot_obstacles", "ballbot_control.reference")
TOOL_PREFIXES = ("ballbot_msgs_py.bag", "ballbot_msgs_py.orchestrator", "ballbot_msgs_py.analysis",
                 "ballbot_msgs_py.campaign", "ballbot_msgs_py.bridge")


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def layer_of(module: str) -> int:
    """The layer (0 contract, 1 core, 2 node, 3 tool) of a dotted module name."""
    if any(_under(module, p) for p in TOOL_PREFIXES):
        return TOOL
    if _under(module, "ballbot_msgs_py"):
        return CONTRACT
    if module in CORE_PACKAGES or any(_under(module, p) for p in CORE_PREFIXES):
        return CORE
    return NODE


def source_modules(root: Path = REPO) -> dict[str, tuple[Path, str]]:
    """``{dotted name: (path, source)}`` of every module of the four packages under ``root``.

    A package's ``__init__.py`` is named after the package (``ballbot_control.nmpc``).
    """
    modules = {}
    for package in PACKAGES:
        base = root / package
        for path in sorted((base / package).rglob("*.py")):
            parts = list(path.relative_to(base).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = (path, path.read_text(encoding="utf-8"))
    return modules


def imported_names(module: str, source: str, is_package: bool = False) -> set[str]:
    """Absolute dotted names a module's source imports (``from a import b`` gives ``a`` and ``a.b``).

    Relative imports are resolved against ``module`` (``is_package`` when it is an ``__init__``).
    """
    names: set[str] = set()
    package = module.split(".") if is_package else module.split(".")[:-1]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package[: len(package) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names if alias.name != "*")
    return names


def build_graph(sources: Mapping[str, str], packages: Iterable[str] = ()) -> tuple[
        dict[str, set[str]], dict[str, set[str]]]:
    """Internal edges and external top-level imports of a set of modules.

    Parameters
    ----------
    sources : mapping of str to str
        ``{dotted module name: source text}``. A name that is a prefix of another is a package.
    packages : iterable of str
        Module names that are packages (``__init__``) even without a module below them.

    Returns
    -------
    edges : dict of str to set of str
        ``{module: modules of ``sources`` it imports}``, parent packages included.
    external : dict of str to set of str
        ``{module: top-level names it imports from outside ``sources``}`` (``numpy``, ``rclpy``).
    """
    known = set(sources)
    package_names = set(packages) | {m.rsplit(".", 1)[0] for m in known if "." in m}
    roots = {m.split(".")[0] for m in known}
    edges: dict[str, set[str]] = {}
    external: dict[str, set[str]] = {}
    for module, source in sources.items():
        targets, outside = set(), set()
        for name in imported_names(module, source, module in package_names):
            if name.split(".")[0] not in roots:
                outside.add(name.split(".")[0])
                continue
            parts = name.split(".")
            for i in range(1, len(parts) + 1):  # a.b.c runs a, a.b, then a.b.c
                prefix = ".".join(parts[:i])
                if prefix in known:
                    targets.add(prefix)
        targets.discard(module)
        edges[module] = targets
        external[module] = outside
    return edges, external


def ros_packages() -> set[str]:
    """Names in the ament index (``share/ament_index/resource_index/packages``) of this Python.

    The ROS wheels install their index under ``sys.prefix``; ``AMENT_PREFIX_PATH`` adds others
    (a sourced workspace). This is ROS's own list of packages, not ours.
    """
    prefixes = [sys.prefix] + [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    names = set()
    for prefix in prefixes:
        index = Path(prefix, "share", "ament_index", "resource_index", "packages")
        if index.is_dir():
            names.update(entry.name for entry in index.iterdir())
    return names


def layer_violations(edges: Mapping[str, set[str]], external: Mapping[str, set[str]],
                     ros: set[str]) -> list[str]:
    """Every import of a higher layer, and every ROS import of a core, as one line each."""
    problems = []
    for module in sorted(edges):
        layer = layer_of(module)
        for target in sorted(edges[module]):
            if layer_of(target) > layer:
                problems.append(f"{module} ({LAYER_NAMES[layer]}) imports {target} "
                                f"({LAYER_NAMES[layer_of(target)]})")
        if layer == CORE:
            for name in sorted(external[module] & (ros | {"rclpy"})):
                problems.append(f"{module} (core) imports the ROS package {name}")
    return problems


def package_edges(edges: Mapping[str, set[str]]) -> dict[str, set[str]]:
    """``{package: other packages it imports}``."""
    result: dict[str, set[str]] = {}
    for module, targets in edges.items():
        own = module.split(".")[0]
        result.setdefault(own, set()).update(t.split(".")[0] for t in targets if t.split(".")[0] != own)
    return result


def cycles(graph: Mapping[str, set[str]]) -> list[list[str]]:
    """Every elementary cycle found by depth-first search (each reported once per entry node)."""
    found = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                found.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)
    return found


def repo_graph(root: Path = REPO) -> tuple[dict[str, set[str]], dict[str, set[str]], dict[str, Path]]:
    """:func:`build_graph` of the repository, and each module's file."""
    modules = source_modules(root)
    packages = {name for name, (path, _) in modules.items() if path.name == "__init__.py"}
    edges, external = build_graph({name: src for name, (_, src) in modules.items()}, packages)
    return edges, external, {name: path for name, (path, _) in modules.items()}
