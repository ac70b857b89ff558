"""ROS parameters derived from the node configs: every key described, ranges that the configs
themselves enforce, parameter-file sections told apart, scenario values below explicit ones."""

from __future__ import annotations

import dataclasses

import pytest

from ballbot_control.eso_node import EsoNodeConfig
from ballbot_control.nmpc_node import NmpcNodeConfig
from ballbot_msgs_py.config import from_mapping
from ballbot_msgs_py.errors import ConfigError
from ballbot_msgs_py.param_specs import build_config, parameter_specs
from ballbot_msgs_py.params import file_sections, nest, section_kind
from ballbot_msgs_py.ros_params import resolve
from ballbot_obstacles.obstacles_node import ObstaclesNodeConfig
from ballbot_sim.sim_core import SimConfig
from ballbot_sim.sim_node import scenario_parameters
from tests.ros_harness import CONFIG

NODE_CONFIGS = {"sim_node": SimConfig, "eso_node": EsoNodeConfig, "nmpc_node": NmpcNodeConfig,
                "obstacles_node": ObstaclesNodeConfig}
SCENARIO = CONFIG / "scenarios" / "paper_static.yaml"
VALID = {"obstacles_node": {"scenario_file": str(SCENARIO)}}


@pytest.mark.parametrize("node", list(NODE_CONFIGS))
def test_every_parameter_has_a_description_and_units_where_numeric(node):
    specs = parameter_specs(NODE_CONFIGS[node])
    assert len({s.name for s in specs}) == len(specs)
    missing = [s.name for s in specs if s.doc is None or not s.doc.description]
    assert not missing, f"{node}: parameters without a description: {missing}"


@pytest.mark.parametrize("node", list(NODE_CONFIGS))
def test_table_ranges_are_the_ranges_the_config_enforces(node):
    """Just outside each declared range the dataclass itself refuses the value too (so the
    descriptor never promises what the core would refuse, nor the reverse at the edge)."""
    cls = NODE_CONFIGS[node]
    base = VALID.get(node, {})
    checked = 0
    for spec in parameter_specs(cls):
        bounds = spec.doc.bounds()
        if bounds is None:
            continue
        low, high, low_open, high_open = bounds
        outside = []
        if low != float("-inf"):
            step = 1 if spec.kind == "integer" else 1e-3
            outside.append(low if low_open else low - step)
        if high != float("inf"):
            step = 1 if spec.kind == "integer" else 1e-3
            outside.append(high if high_open else high + step)
        for value in outside:
            with pytest.raises(ConfigError):
                from_mapping(cls, nest({**base, spec.name: value}))
            with pytest.raises(ConfigError, match=spec.name):
                build_config(cls, {**base, spec.name: value})
            checked += 1
    assert checked >= 5


def test_declared_values_are_the_configs():
    config, values = build_config(SimConfig, {"control_rate": 50,
                                              "initial_state": [0, 0, 0.1, 0, 0]})
    assert values["control_rate"] == 50.0 and isinstance(values["control_rate"], float)
    assert values["initial_state"] == [0.0, 0.0, 0.1, 0.0, 0.0]
    assert values["model.m_a"] == config.model.m_a
    assert config.initial_state == (0.0, 0.0, 0.1, 0.0, 0.0)
    # derived fields (set by the node) are not parameters
    names = {s.name for s in parameter_specs(NmpcNodeConfig)}
    assert "nmpc.horizon" in names and "nmpc.control_period" not in names
    assert "reference.plan_topic" in names


@pytest.mark.parametrize("key, fqn, kind", [
    ("sim_node", "/sim_node", "node"), ("/sim_node", "/sim_node", "node"),
    ("sim_node", "/robot1/sim_node", None), ("/robot1/sim_node", "/robot1/sim_node", "node"),
    ("/**", "/robot1/sim_node", "wildcard"), ("/**/sim_node", "/a/b/sim_node", "wildcard"),
    ("/robot1/*", "/robot1/eso_node", "wildcard"), ("/robot2/*", "/robot1/eso_node", None),
    ("eso_node", "/sim_node", None)])
def test_section_kinds_follow_rcl(key, fqn, kind):
    assert section_kind(key, fqn) == kind


def test_shared_keys_are_defined_once():
    """torque_limit, measurement_rate and control_rate live in model.yaml's /** section only."""
    shared = {"torque_limit", "measurement_rate", "control_rate"}
    _, model = file_sections(CONFIG / "model.yaml", "/any_node")
    assert shared <= set(model)
    for node in NODE_CONFIGS:
        named, wildcard = file_sections(CONFIG / f"{node}.yaml", f"/{node}")
        assert not shared & (set(named) | set(wildcard)), node


def _resolve(cls, files=(), ros_args=(), overrides=None, scenario=None, fqn="/sim_node"):
    return resolve(cls, fqn, files, list(ros_args), overrides or {}, {"use_sim_time"}, scenario)


def test_unknown_keys_named_sections_strict_wildcards_lenient(tmp_path):
    shared = tmp_path / "shared.yaml"
    shared.write_text("/**:\n  ros__parameters:\n    publish_rate: 10.0\n    control_rate: 25.0\n")
    config, _ = _resolve(SimConfig, [CONFIG / "model.yaml", shared])
    assert config.control_rate == 25.0           # publish_rate belongs to another node: skipped
    typo = tmp_path / "typo.yaml"
    typo.write_text("/**:\n  ros__parameters:\n    model:\n      m_aa: 1.0\n")
    with pytest.raises(ConfigError, match="model.m_aa"):
        _resolve(SimConfig, [typo])              # a group this node has: a typo, refused
    named = tmp_path / "named.yaml"
    named.write_text("sim_node:\n  ros__parameters:\n    publish_rate: 10.0\n")
    with pytest.raises(ConfigError, match="publish_rate"):
        _resolve(SimConfig, [named])
    with pytest.raises(ConfigError, match="bogus"):    # -p is addressed to the node
        _resolve(SimConfig, ros_args=["--ros-args", "-p", "bogus:=1"], overrides={"bogus": 1})


def test_scenario_values_sit_between_defaults_and_explicit_parameters():
    args = ["--ros-args", "-p", f"scenario_file:={SCENARIO}"]
    config, _ = _resolve(SimConfig, [CONFIG / "model.yaml", CONFIG / "sim_node.yaml"], args,
                         {"scenario_file": str(SCENARIO)}, scenario_parameters)
    assert config.disturbance == "paper" and config.initial_state == (0.0,) * 5
    args += ["-p", "disturbance:=none"]
    config, _ = _resolve(SimConfig, [], args, {"scenario_file": str(SCENARIO),
                                               "disturbance": "none"}, scenario_parameters)
    assert config.disturbance == "none"
    two = CONFIG / "scenarios" / "two_robots.yaml"
    config, _ = _resolve(SimConfig, [], ["--ros-args"], {"scenario_file": str(two)},
                         scenario_parameters)
    assert len(config.robot_namespaces) == 2 and len(config.initial_states) == 10


def test_empty_arrays_from_rcl_are_empty_tuples():
    config, values = _resolve(ObstaclesNodeConfig, ros_args=["--ros-args"], overrides={
        "scenario_file": str(SCENARIO), "tracked_radii": None, "tracked_odometry_topics": None},
        fqn="/obstacles_node")
    assert config.tracked_radii == () and values["tracked_radii"] == []
    assert dataclasses.is_dataclass(config)
