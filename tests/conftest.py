"""Test-session isolation: one private ROS domain, localhost discovery, no leftover processes."""

from __future__ import annotations

import pytest

from tests.ros_harness import NodeProcess, assert_no_leftovers, isolate_environment

DOMAIN_ID = isolate_environment()


@pytest.fixture
def node_processes():
    """Yield a list to append NodeProcess objects to; all are stopped after the test."""
    procs: list[NodeProcess] = []
    yield procs
    for proc in procs:
        proc.stop()


@pytest.fixture(scope="session", autouse=True)
def _no_leftover_processes():
    yield
    NodeProcess.stop_all()
    assert_no_leftovers()


@pytest.fixture(scope="session")
def colcon_workspace(tmp_path_factory):
    """The repository built by ``colcon build`` into a temporary workspace, once per session
    (tests/colcon_workspace.py); the build's wall time is printed with the test results."""
    from tests.colcon_workspace import build_workspace

    workspace = build_workspace(tmp_path_factory.mktemp("colcon_ws"))
    print(f"\ncolcon build of the 4 packages: {workspace.build_seconds:.1f} s wall")
    return workspace
