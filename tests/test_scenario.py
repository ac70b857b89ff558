"""Scenario files: the shipped ones load, bad ones get one line naming the problem, the reference."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ballbot_msgs_py.errors import ConfigError
from ballbot_msgs_py.scenario import load_scenario
from tests.ros_harness import CONFIG, REPO

SCENARIOS = sorted((CONFIG / "scenarios").glob("*.yaml"))
GOOD = """\
name: t
duration: 15.0
robot_radius: 0.0
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0]
reference:
  waypoints: [[0.0, 0.0], [3.0, 3.0]]
  speed: 0.3536
disturbance: paper
obstacles:
  - {position: [1.0, 1.2], velocity: [0.0, 0.0], radius: 0.3}
  - {position: [2.0, 1.8], velocity: [0.0, 0.0], radius: 0.3}
"""
BAD = {
    "unknown_key": (GOOD + "colour: red\n", "colour: unknown key"),
    "negative_radius": (GOOD.replace("1.8], velocity: [0.0, 0.0], radius: 0.3", "1.8], velocity: [0.0, 0.0], radius: -0.3"),
                        "obstacles[1].radius: must be > 0, got -0.3"),
    "non_numeric_speed": (GOOD.replace("0.3536", "fast"), "reference.speed: expected a number"),
    "one_waypoint": (GOOD.replace("[[0.0, 0.0], [3.0, 3.0]]", "[[0.0, 0.0]]"),
                     "reference.waypoints: needs at least two points, got 1"),
    "short_state": (GOOD.replace("[0.0, 0.0, 0.0, 0.0, 0.0]", "[0.0, 0.0]"),
                    "initial_state: expected 5 values, got 2"),
    "nan": (GOOD.replace("duration: 15.0", "duration: .nan"), "duration: must be finite"),
    "bad_reference": (GOOD.replace("reference:\n", "reference: planner\nx:\n"), "reference:"),
}


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_shipped_scenarios_load(path):
    scenario = load_scenario(path)
    assert scenario.name == path.stem


def test_paper_scenarios_match_the_paper():
    static = load_scenario(CONFIG / "scenarios" / "paper_static.yaml")
    moving = load_scenario(CONFIG / "scenarios" / "paper_moving.yaml")
    assert [(o.position, o.radius) for o in static.obstacles] == [((1.0, 1.2), 0.3), ((2.0, 1.8), 0.3)]
    assert [(o.position, o.velocity, o.radius) for o in moving.obstacles] == [
        ((0.0, 1.0), (0.23, -0.09), 0.3), ((2.0, 0.0), (-0.04, 0.25), 0.25)]  # eq. (28)
    for s in (static, moving):
        assert s.disturbance == "paper" and s.reference.end_time < s.duration - 2.0
    assert len(load_scenario(CONFIG / "scenarios" / "many_obstacles_40.yaml").obstacles) == 40


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenario_gives_one_line_naming_the_problem(case, tmp_path):
    text, expected = BAD[case]
    path = tmp_path / f"{case}.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(path)) and expected in message


def _run(*args):
    return subprocess.run([sys.executable, "-m", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=60)


@pytest.mark.parametrize("case", ["unknown_key", "negative_radius", "non_numeric_speed",
                                  "one_waypoint"])
def test_command_lines_refuse_bad_files_with_one_line(case, tmp_path):
    path = tmp_path / f"{case}.yaml"
    path.write_text(BAD[case][0])
    for args in (("ballbot_msgs_py.scenario", str(path)),
                 ("ballbot_obstacles.obstacles_node", "--ros-args", "-p",
                  f"scenario_file:={path}")):
        proc = _run(*args)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and BAD[case][1] in lines[0] and "Traceback" not in proc.stderr


def test_scenario_command_summarizes_a_good_file():
    proc = _run("ballbot_msgs_py.scenario", str(CONFIG / "scenarios" / "paper_moving.yaml"))
    assert proc.returncode == 0 and "2 obstacles (2 moving)" in proc.stdout


def test_reference_follows_waypoints_at_constant_speed():
    path = Path(CONFIG / "scenarios" / "paper_static.yaml")
    ref = load_scenario(path).reference
    assert math.isclose(ref.end_time, 3 * math.sqrt(2) / 0.3536)
    t = np.array([-1.0, 0.0, 6.0, ref.end_time, 20.0])
    s = 0.3536 * 6.0 / math.sqrt(2)
    np.testing.assert_allclose(ref.positions(t), [[0, 0], [0, 0], [s, s], [3, 3], [3, 3]],
                               atol=1e-12)
    # several waypoints, including a repeated one: arc length = speed * t exactly
    from ballbot_msgs_py.scenario import WaypointReference
    ref = WaypointReference(((0.0, 0.0), (1.0, 0.0), (1.0, 0.0), (1.0, 2.0)), 0.5)
    np.testing.assert_allclose(ref.positions([1.0, 2.0, 4.0, 6.0, 9.0]),
                               [[0.5, 0], [1, 0], [1, 1], [1, 2], [1, 2]], atol=1e-12)
    np.testing.assert_allclose(ref.velocities([1.0, 4.0, 9.0]), [[0.5, 0], [0, 0.5], [0, 0]])


def test_multi_robot_schema(tmp_path):
    path = tmp_path / "two.yaml"
    path.write_text("""\
name: two
duration: 20
disturbance: none
robots:
  - {namespace: robot1, radius: 0.25, initial_state: [0, 0, 0, 0, 0],
     reference: {waypoints: [[0, 0], [3, 3]], speed: 0.35}}
  - {namespace: robot2, radius: 0.25, initial_state: [3, 0, 0, 0, 0], reference: external}
""")
    s = load_scenario(path)
    assert [r.namespace for r in s.robot_specs] == ["robot1", "robot2"]
    assert s.robot_specs[1].reference is None and s.obstacles == ()
    path.write_text(path.read_text() + "reference: external\n")
    with pytest.raises(ConfigError, match="reference: not allowed together with robots"):
        load_scenario(path)
    single = load_scenario(CONFIG / "scenarios" / "paper_static.yaml").robot_specs
    assert len(single) == 1 and single[0].namespace == ""
