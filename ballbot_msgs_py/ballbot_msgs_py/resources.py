"""Where the installed defaults live: ``share/<pkg>/config`` or the source tree's ``config/``.

A colcon install puts every package's ``config/`` files under ``share/<pkg>/config``, found
through the ament index. In a source checkout (the ``.venv`` route) the packages are imported
from the repository, and the repository's ``config/`` is used. Pure (no rclpy).
"""

from __future__ import annotations

from pathlib import Path

from ballbot_msgs_py.errors import ConfigError

#: The repository root when the packages are imported from a source checkout, else None.
_SOURCE_ROOT = Path(__file__).resolve().parents[2]


def source_root() -> Path | None:
    """The checkout holding the four packages and ``config/``, or None in an install space."""
    if (_SOURCE_ROOT / "config" / "model.yaml").is_file() and (_SOURCE_ROOT / "ballbot_sim").is_dir():
        return _SOURCE_ROOT
    return None


def config_dir(package: str = "ballbot_msgs_py") -> Path:
    """The folder holding ``package``'s installed ``*.yaml`` defaults.

    The ament index is asked first (``AMENT_PREFIX_PATH``, set by ``install/setup.bash``); a
    source checkout's ``config/`` serves when the package is not installed.

    Raises
    ------
    ConfigError
        When neither holds the package's configuration.
    """
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:
        share = None
    else:
        try:
            share = Path(get_package_share_directory(package)) / "config"
        except (PackageNotFoundError, ValueError, LookupError, OSError):  # OSError: no AMENT_PREFIX_PATH
            share = None
    if share is not None and share.is_dir():
        return share
    root = source_root()
    if root is not None:
        return root / "config"
    raise ConfigError(f"{package}: no installed config/ (source install/setup.bash, or run from "
                      "a source checkout)")


def config_file(name: str, package: str = "ballbot_msgs_py") -> Path:
    """One installed default file, e.g. ``config_file("model.yaml")``."""
    path = config_dir(package) / name
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    return path


def scenarios_dir() -> Path:
    """The shipped scenario files."""
    return config_dir("ballbot_msgs_py") / "scenarios"


def package_roots() -> list[Path]:
    """Folders to put on ``PYTHONPATH`` so child processes import these same packages."""
    import importlib

    roots = []
    for name in ("ballbot_msgs_py", "ballbot_sim", "ballbot_control", "ballbot_obstacles"):
        module = importlib.import_module(name)
        root = Path(module.__file__).resolve().parent.parent
        if root not in roots:
            roots.append(root)
    return roots
