"""Reference governor (pure): a goal inside an obstacle becomes a stop point in front of it."""

from __future__ import annotations

import numpy as np

from ballbot_control.reference.governor import govern
from ballbot_control.reference.trajectory import from_waypoints

TIMES = 0.1 * np.arange(11)


def _ref(t0: float, waypoints=((0.0, 0.0), (2.0, 0.0)), speed: float = 0.5):
    return from_waypoints(waypoints, speed).sample(t0 + TIMES)


def test_samples_inside_an_obstacle_on_the_goal_become_the_stop_point():
    x_ref = _ref(3.0)                                   # 1.5 .. 2.0 m, the last ones held at 2.0
    out = govern(x_ref, TIMES, (2.0, 0.0), (1.2, 0.0), [[2.0, 0.0]], [[0.0, 0.0]], [0.4], 0.1)
    inside = np.hypot(x_ref[:, 0] - 2.0, x_ref[:, 1]) < 0.5
    assert out.blocked == int(inside.sum()) > 0 and out.obstacle == 0
    # each moved sample: 0.5 m from the centre, on the robot's side, at rest
    np.testing.assert_allclose(out.x_ref[inside, 0:2], np.tile([1.5, 0.0], (inside.sum(), 1)))
    assert np.all(out.x_ref[inside, 5:] == 0.0)
    # the others are untouched, and the input was not modified
    np.testing.assert_array_equal(out.x_ref[~inside], x_ref[~inside])
    assert np.hypot(x_ref[-1, 0] - 2.0, x_ref[-1, 1]) < 0.5


def test_stop_point_is_on_the_side_the_robot_comes_from():
    x_ref = _ref(10.0)                                  # all samples at the goal
    out = govern(x_ref, TIMES, (2.0, 0.0), (2.0, -1.0), [[2.0, 0.0]], [[0.0, 0.0]], [0.3], 0.2)
    np.testing.assert_allclose(out.x_ref[:, 0:2], np.tile([2.0, -0.5], (11, 1)), atol=1e-12)


def test_a_stretch_through_an_obstacle_off_the_goal_is_left_alone():
    # the paper's situation: the path crosses a disc, the goal lies beyond it
    x_ref = _ref(1.0)
    out = govern(x_ref, TIMES, (2.0, 0.0), (0.4, 0.0), [[0.9, 0.05]], [[0.0, 0.0]], [0.3], 0.1)
    assert out.blocked == 0 and out.obstacle == -1
    np.testing.assert_array_equal(out.x_ref, x_ref)


def test_a_mover_leaving_the_goal_releases_the_reference():
    x_ref = _ref(10.0)
    # at 0.6 m/s upwards the disc (hold radius 0.5) leaves the goal after 0.83 s
    out = govern(x_ref, TIMES, (2.0, 0.0), (1.0, 0.0), [[2.0, 0.0]], [[0.0, 0.6]], [0.4], 0.1)
    leaves = 0.6 * TIMES >= 0.5
    assert out.blocked == int((~leaves).sum())
    np.testing.assert_array_equal(out.x_ref[leaves], x_ref[leaves])
    # while blocked, each stop point follows the disc's predicted centre at its sample time
    moved = out.x_ref[~leaves, 0:2]
    centres = np.stack([np.full((~leaves).sum(), 2.0), 0.6 * TIMES[~leaves]], axis=1)
    np.testing.assert_allclose(np.hypot(*(moved - centres).T), 0.5)


def test_no_obstacles_no_change():
    x_ref = _ref(0.0)
    out = govern(x_ref, TIMES, (2.0, 0.0), (0.0, 0.0), np.zeros((0, 2)), np.zeros((0, 2)),
                 np.zeros(0), 0.1)
    assert out.blocked == 0
    np.testing.assert_array_equal(out.x_ref, x_ref)
