"""ament_python package ballbot_obstacles: obstacle world, prediction and the obstacle node."""

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "ballbot_obstacles"
# The repository keeps one config/ for every package; paths are relative to this file's folder,
# which is where colcon and pip run setup.py.
CONFIG = Path("..", "config")

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", [str(CONFIG / "obstacles_node.yaml")]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="ballbot maintainers",
    maintainer_email="ballbot@example.com",
    description="Obstacle broadcaster with constant-velocity prediction",
    license="Apache-2.0",
    entry_points={"console_scripts": ["obstacles_node = ballbot_obstacles.obstacles_node:main"]},
)
