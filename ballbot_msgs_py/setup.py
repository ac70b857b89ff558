"""ament_python package ballbot_msgs_py: the interface contract, bags, orchestrator and analysis."""

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "ballbot_msgs_py"
# The repository keeps one config/ for every package; paths are relative to this file's folder,
# which is where colcon and pip run setup.py.
CONFIG = Path("..", "config")


def files(folder: Path, pattern: str = "*.yaml") -> list[str]:
    return sorted(str(p) for p in folder.glob(pattern) if p.is_file())


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", files(CONFIG)),
        (f"share/{PACKAGE}/config/scenarios", files(CONFIG / "scenarios")),
        (f"share/{PACKAGE}/config/campaigns", files(CONFIG / "campaigns")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="ballbot maintainers",
    maintainer_email="ballbot@example.com",
    description="Topic names, QoS, conversions, config, scenario schema; MCAP bags, orchestrator",
    license="Apache-2.0",
    entry_points={"console_scripts": [
        "ballbot = ballbot_msgs_py.orchestrator.main:main",
        "foxglove_bridge = ballbot_msgs_py.bridge.foxglove_bridge:main",
    ]},
)
