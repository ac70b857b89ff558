"""ament_python package ballbot_control: the Extended State Observer and the CBF-NMPC."""

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "ballbot_control"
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
        (f"share/{PACKAGE}/config", [str(CONFIG / "model.yaml"), str(CONFIG / "eso_node.yaml"),
                                     str(CONFIG / "nmpc_node.yaml")]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="ballbot maintainers",
    maintainer_email="ballbot@example.com",
    description="Extended State Observer and CBF-NMPC controller with their nodes",
    license="Apache-2.0",
    entry_points={"console_scripts": ["eso_node = ballbot_control.eso_node:main",
                                      "nmpc_node = ballbot_control.nmpc_node:main"]},
)
