"""Each package.xml is a format-3 manifest that declares what its package's code imports.

The imports come from the code itself (``tests/import_graph.py``, :mod:`ast`), and whether a name
is a ROS package from the ament index the ROS wheels installed. Python libraries map to their
rosdep keys; the four without one (casadi, mcap, mcap-ros2-support, rosbags) must be documented
as pip dependencies in a comment of the manifest, pinned in requirements.txt, and named in the
README, instead of being declared under a key rosdep does not know.
"""

from __future__ import annotations

import importlib.metadata
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from tests import import_graph as ig

#: Python import name -> rosdep key.
ROSDEP_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
}
#: Python import name -> pip distribution (no rosdep key exists). lz4 and zstandard are mcap's.
#: dask/distributed serve ``ballbot campaign --scheduler`` only.
PIP_ONLY = {
    "dask": "dask",
    "distributed": "distributed",
    "foxglove": "foxglove-sdk",
    "casadi": "casadi",
    "mcap": "mcap",
    "mcap_ros2": "mcap-ros2-support",
    "rosbags": "rosbags",
    "lz4": "mcap",
    "zstandard": "mcap",
}
DEPEND_TAGS = ("depend", "build_depend", "build_export_depend", "buildtool_depend",
               "buildtool_export_depend", "exec_depend", "test_depend", "doc_depend")
RUN_TAGS = ("depend", "exec_depend")
FORMAT3_CHILDREN = {"name", "version", "description", "maintainer", "license", "url", "author",
                    "export", "member_of_group", "group_depend", "conflict", "replace",
                    *DEPEND_TAGS}


def parse_manifest(path: Path) -> ET.Element:
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    return ET.parse(path, parser=parser).getroot()


def run_depends(root: ET.Element) -> set[str]:
    return {e.text.strip() for tag in RUN_TAGS for e in root.findall(tag)}


def comments(root: ET.Element) -> str:
    return " ".join(e.text or "" for e in root.iter() if e.tag is ET.Comment)


def package_imports(package: str) -> set[str]:
    """Top-level names imported anywhere in ``package`` (stdlib and the package itself excluded)."""
    edges, external, _ = ig.repo_graph()
    names = set()
    for module in edges:
        if module.split(".")[0] == package:
            names |= external[module]
            names |= {t.split(".")[0] for t in edges[module]}
    return names - set(sys.stdlib_module_names) - {package}


def missing_declarations(package: str, imports: set[str], root: ET.Element, ros: set[str]) -> list[str]:
    """One line per import that the manifest ``root`` does not declare the right way."""
    declared, notes = run_depends(root), comments(root)
    problems = []
    for name in sorted(imports):
        if name in ig.PACKAGES or name in ros:
            if name not in declared:
                problems.append(f"{package}: imports {name} but does not <exec_depend> on it")
        elif name in ROSDEP_KEYS:
            if ROSDEP_KEYS[name] not in declared:
                problems.append(f"{package}: imports {name} but does not <exec_depend> on {ROSDEP_KEYS[name]}")
        elif name in PIP_ONLY:
            if PIP_ONLY[name] not in notes:
                problems.append(f"{package}: imports {name} but no comment names the pip package {PIP_ONLY[name]}")
        else:
            problems.append(f"{package}: imports {name}, which is neither a ROS package, a known "
                            "rosdep key nor a documented pip dependency")
    for key in sorted(declared & set(PIP_ONLY.values())):
        problems.append(f"{package}: declares {key}, which is no rosdep key (document it as pip)")
    return problems


@pytest.mark.parametrize("package", ig.PACKAGES)
def test_manifest_is_format_3_and_names_its_folder(package):
    path = ig.REPO / package / "package.xml"
    root = parse_manifest(path)
    assert root.tag == "package" and root.get("format") == "3"
    children = [e.tag for e in root if e.tag is not ET.Comment]
    assert set(children) <= FORMAT3_CHILDREN, set(children) - FORMAT3_CHILDREN
    for required in ("name", "version", "description", "maintainer", "license"):
        assert root.find(required) is not None and root.find(required).text.strip(), required
    assert root.findtext("name") == package == path.parent.name
    assert root.find("maintainer").get("email")
    assert root.findtext("export/build_type") == "ament_python"
    assert (ig.REPO / package / "resource" / package).is_file()
    # setup.py (installed by make venv) names the same distribution, at the same version.
    assert importlib.metadata.version(package) == root.findtext("version")
    depends = [e.text.strip() for tag in DEPEND_TAGS for e in root.findall(tag)]
    assert len(depends) == len(set(depends)), "a dependency is declared twice"


@pytest.mark.parametrize("package", ig.PACKAGES)
def test_manifest_declares_every_import(package):
    imports = package_imports(package)
    assert "numpy" in imports  # every package uses numpy: the scan sees real code
    root = parse_manifest(ig.REPO / package / "package.xml")
    problems = missing_declarations(package, imports, root, ig.ros_packages())
    assert not problems, "\n".join(problems)


def test_pip_dependencies_are_pinned_and_documented():
    requirements = (ig.REPO / "requirements.txt").read_text()
    readme = (ig.REPO / "README.md").read_text()
    for dist in set(PIP_ONLY.values()):
        assert f"\n{dist}==" in "\n" + requirements, dist
        assert f"`{dist}`" in readme, dist


def test_checker_flags_undeclared_and_invented_dependencies():
    root = ET.fromstring(
        "<package format='3'><name>p</name><exec_depend>rclpy</exec_depend>"
        "<exec_depend>casadi</exec_depend></package>")
    problems = missing_declarations("p", {"rclpy", "sensor_msgs", "scipy", "casadi", "mystery"},
                                    root, {"rclpy", "sensor_msgs"})
    assert problems == [
        "p: imports casadi but no comment names the pip package casadi",
        "p: imports mystery, which is neither a ROS package, a known rosdep key nor a documented pip dependency",
        "p: imports scipy but does not <exec_depend> on python3-scipy",
        "p: imports sensor_msgs but does not <exec_depend> on it",
        "p: declares casadi, which is no rosdep key (document it as pip)",
    ]
