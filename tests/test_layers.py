"""The layers on the real import graph: contract -> cores -> nodes -> tools, never upwards.

The graph comes from the packages' source (``tests/import_graph.py``, :mod:`ast`), the list of
ROS packages from the ament index the ROS wheels installed. The synthetic cases show that the
checker finds each kind of violation, so a clean result on the repository means something.
"""

from __future__ import annotations

import pytest

from tests import import_graph as ig


@pytest.fixture(scope="module")
def repo():
    return ig.repo_graph()


def test_graph_covers_every_package_and_sees_real_edges(repo):
    edges, external, files = repo
    assert {m.split(".")[0] for m in edges} == set(ig.PACKAGES)
    assert len(edges) >= 50
    # Edges we know are there (one per layer boundary), so an empty graph cannot pass.
    assert "ballbot_sim.dynamics" in edges["ballbot_sim.sim_core"]
    assert "ballbot_control.nmpc.controller" in edges["ballbot_control.nmpc_node"]
    assert "ballbot_control.nmpc" in edges["ballbot_control.nmpc_node"]  # the parent package runs too
    assert "rclpy" in external["ballbot_sim.sim_node"]
    assert "casadi" in external["ballbot_sim.dynamics"]


def test_the_ament_index_lists_the_message_packages():
    ros = ig.ros_packages()
    assert {"rclpy", "sensor_msgs", "nav_msgs", "visualization_msgs"} <= ros
    assert "numpy" not in ros


def test_every_layer_is_populated(repo):
    edges, _, _ = repo
    counts = {layer: sum(ig.layer_of(m) == layer for m in edges) for layer in ig.LAYER_NAMES}
    assert all(count >= 3 for count in counts.values()), counts
    assert ig.layer_of("ballbot_msgs_py.topics") == ig.CONTRACT
    assert ig.layer_of("ballbot_control.nmpc.rti") == ig.CORE
    assert ig.layer_of("ballbot_control.reference.inputs") == ig.NODE
    assert ig.layer_of("ballbot_msgs_py.bag.reader") == ig.TOOL


def test_every_subpackage_of_the_contract_package_is_a_tool(repo):
    # the contract is ballbot_msgs_py's top-level modules; a new subpackage must be placed
    _, _, files = repo
    subpackages = {m for m, path in files.items()
                   if path.name == "__init__.py" and m.count(".") == 1 and m.startswith("ballbot_msgs_py.")}
    assert subpackages >= {"ballbot_msgs_py.bag", "ballbot_msgs_py.orchestrator", "ballbot_msgs_py.analysis"}
    assert subpackages == set(ig.TOOL_PREFIXES), subpackages ^ set(ig.TOOL_PREFIXES)


def test_no_module_imports_a_higher_layer_and_cores_import_no_ros(repo):
    edges, external, _ = repo
    problems = ig.layer_violations(edges, external, ig.ros_packages())
    assert not problems, "\n".join(problems)


def test_packages_do_not_import_each_other_in_a_circle(repo):
    edges, _, _ = repo
    by_package = ig.package_edges(edges)
    assert not ig.cycles(by_package), ig.cycles(by_package)
    assert by_package["ballbot_msgs_py"] == set()  # the contract depends on no other package
    assert by_package["ballbot_control"] == {"ballbot_msgs_py", "ballbot_sim"}


# --- the checker itself must be able to fail --------------------------------------------------

def test_checker_flags_a_core_importing_a_node():
    edges, external = ig.build_graph({
        "ballbot_sim": "",
        "ballbot_sim.dynamics": "def f():\n    from ballbot_sim.sim_node import SimNode\n",
        "ballbot_sim.sim_node": "import rclpy\nfrom ballbot_sim import dynamics\n",
    })
    problems = ig.layer_violations(edges, external, {"rclpy"})
    assert problems == ["ballbot_sim.dynamics (core) imports ballbot_sim.sim_node (node)"]


def test_checker_flags_ros_in_a_core_and_the_contract_importing_a_tool():
    edges, external = ig.build_graph({
        "ballbot_msgs_py": "",
        "ballbot_msgs_py.topics": "from .bag import reader\n",
        "ballbot_msgs_py.bag": "",
        "ballbot_msgs_py.bag.reader": "",
        "ballbot_control": "",
        "ballbot_control.nmpc": "",
        "ballbot_control.nmpc.rti": "import numpy\nfrom sensor_msgs.msg import JointState\n",
    })
    problems = ig.layer_violations(edges, external, {"sensor_msgs"})
    assert "ballbot_msgs_py.topics (contract) imports ballbot_msgs_py.bag (tool)" in problems
    assert "ballbot_msgs_py.topics (contract) imports ballbot_msgs_py.bag.reader (tool)" in problems
    assert "ballbot_control.nmpc.rti (core) imports the ROS package sensor_msgs" in problems
    assert len(problems) == 3


def test_checker_flags_a_package_cycle():
    edges, _ = ig.build_graph({
        "ballbot_msgs_py": "", "ballbot_msgs_py.scenario": "from ballbot_obstacles.errors import E\n",
        "ballbot_obstacles": "", "ballbot_obstacles.errors": "from ballbot_msgs_py import scenario\n",
    })
    assert ig.cycles(ig.package_edges(edges)) == [
        ["ballbot_msgs_py", "ballbot_obstacles", "ballbot_msgs_py"]]


def test_relative_imports_resolve_against_the_module():
    names = ig.imported_names("ballbot_control.nmpc.rti", "from . import cbf\nfrom ..eso import sync\n")
    assert {"ballbot_control.nmpc.cbf", "ballbot_control.eso.sync"} <= names
    names = ig.imported_names("ballbot_control.nmpc", "from .rti import X\n", is_package=True)
    assert "ballbot_control.nmpc.rti" in names
