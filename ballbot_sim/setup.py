"""ament_python package ballbot_sim: the Euler-Lagrange plant and the simulation node."""

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "ballbot_sim"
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
        (f"share/{PACKAGE}/config", [str(CONFIG / "model.yaml"), str(CONFIG / "sim_node.yaml")]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="ballbot maintainers",
    maintainer_email="ballbot@example.com",
    description="Euler-Lagrange 3D ballbot plant model and the simulation node",
    license="Apache-2.0",
    entry_points={"console_scripts": ["sim_node = ballbot_sim.sim_node:main"]},
)
