"""A colcon workspace of this repository, built once per test session (tests/test_colcon.py).

``src/ballbot`` is a symlink to the repository, as a user drops a clone into ``src/``. colcon
(colcon-common-extensions from requirements.txt) builds the four ament_python packages into the
workspace's own ``build/`` and ``install/``; the environment of the installed executables is the
one ``install/setup.bash`` sets (sourced by bash, as a user does), so the test exercises exactly
what a user gets. The ROS 2 wheels themselves are in the virtualenv, not in a sourced underlay.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from tests.ros_harness import REPO

PACKAGES = ("ballbot_msgs_py", "ballbot_sim", "ballbot_control", "ballbot_obstacles")
EXECUTABLES = {"ballbot_sim": ("sim_node",), "ballbot_control": ("eso_node", "nmpc_node"),
               "ballbot_obstacles": ("obstacles_node",), "ballbot_msgs_py": ("ballbot",)}
BUILD_TIMEOUT_S = 900.0


@dataclasses.dataclass(frozen=True)
class Workspace:
    """A built workspace: its root, ``install/``, the build's wall time [s] and its log."""

    root: Path
    install: Path
    build_seconds: float
    log: str

    def executable(self, package: str, name: str) -> Path:
        return self.install / package / "lib" / package / name

    def env(self) -> dict[str, str]:
        """This process's environment plus what ``source install/setup.bash`` adds."""
        out = subprocess.run(
            ["bash", "-c", f"source {self.install / 'setup.bash'} && env -0"],
            capture_output=True, check=True, env=_clean_env())
        env = dict(item.split("=", 1) for item in out.stdout.decode().split("\0") if "=" in item)
        env["PYTHONUNBUFFERED"] = "1"
        return env


def _clean_env() -> dict[str, str]:
    """The session's environment without the source checkout on PYTHONPATH (the install space
    must serve the packages) and without an AMENT_PREFIX_PATH of some other workspace."""
    env = dict(os.environ)
    env.pop("AMENT_PREFIX_PATH", None)
    env.pop("COLCON_PREFIX_PATH", None)
    paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep)
             if p and Path(p).resolve() != REPO.resolve()]
    env["PYTHONPATH"] = os.pathsep.join(paths)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    return env


def colcon_command() -> str:
    """The colcon of this virtualenv (requirements.txt), else one on PATH."""
    here = Path(sys.executable).parent / "colcon"
    found = str(here) if here.exists() else shutil.which("colcon")
    if found is None:
        raise RuntimeError("colcon is not installed: `make venv` installs "
                           "colcon-common-extensions from requirements.txt")
    return found


def build_workspace(root: Path) -> Workspace:
    """``colcon build`` of the repository in ``root/src`` into ``root/build`` and ``root/install``.

    Raises
    ------
    RuntimeError
        With the end of colcon's output when the build fails.
    """
    src = root / "src"
    src.mkdir(parents=True, exist_ok=True)
    link = src / "ballbot"
    if not link.exists():
        link.symlink_to(REPO, target_is_directory=True)
    start = time.monotonic()
    result = subprocess.run(
        [colcon_command(), "build", "--base-paths", str(src), "--build-base", str(root / "build"),
         "--install-base", str(root / "install"), "--event-handlers", "console_cohesion+"],
        cwd=root, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S, env=_clean_env())
    seconds = time.monotonic() - start
    log = result.stdout + result.stderr
    if result.returncode != 0:
        raise RuntimeError(f"colcon build failed (exit {result.returncode}):\n{log[-4000:]}")
    return Workspace(root, root / "install", seconds, log)
