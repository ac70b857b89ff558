"""Reference governor (pure): a goal inside an obstacle becomes a stop point in front of it."""

from __future__ import annotations

import numpy as np
import pytest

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


# a wall of two discs: bodies (radius 0.2 + robot 0.15) overlap, free gap 0.1 m < 0.3 m robot
WALL = np.array([[1.0, -0.25], [1.0, 0.25]])
WALL_BODIES = np.array([0.35, 0.35])
WALL_HOLDS = WALL_BODIES + 0.04


def test_a_path_through_a_gap_too_narrow_for_the_robot_stops_in_front_of_it():
    x_ref = _ref(1.5)                                   # 0.75 .. 1.25 m, through the gap at 1 m
    out = govern(x_ref, TIMES, (2.0, 0.0), (0.6, 0.0), WALL, np.zeros((2, 2)), WALL_HOLDS, 0.1,
                 bodies=WALL_BODIES)
    crossed = x_ref[:, 0] >= 1.0                        # the samples at and beyond the gap
    first = int(np.flatnonzero(crossed)[0])
    assert 0 < first and out.blocked == x_ref.shape[0] - first >= 5
    stop = out.x_ref[first:, 0:2]
    np.testing.assert_allclose(stop, np.tile(stop[0], (stop.shape[0], 1)))
    # on the robot's side, clear of both safety radii plus the stop distance, at rest
    assert stop[0, 0] < 1.0 and abs(stop[0, 1]) < 1e-12
    assert np.hypot(*(stop[0] - WALL).T).min() == pytest.approx(0.49)
    assert np.all(out.x_ref[first:, 5:] == 0.0)
    np.testing.assert_array_equal(out.x_ref[:first], x_ref[:first])


def test_a_gap_the_robot_fits_through_is_left_alone():
    wide = np.array([[1.0, -0.45], [1.0, 0.45]])        # bodies 0.7 apart < 0.9: a 0.2 m margin
    x_ref = _ref(1.0)
    out = govern(x_ref, TIMES, (2.0, 0.0), (0.4, 0.0), wide, np.zeros((2, 2)), WALL_HOLDS, 0.1,
                 bodies=WALL_BODIES)
    np.testing.assert_array_equal(out.x_ref, x_ref)
    # and a path past the end of a closed wall is not judged a crossing
    side = _ref(1.0, waypoints=((0.0, 0.8), (2.0, 0.8)))
    out = govern(side, TIMES, (2.0, 0.8), (0.4, 0.8), WALL, np.zeros((2, 2)), WALL_HOLDS, 0.1,
                 bodies=WALL_BODIES)
    np.testing.assert_array_equal(out.x_ref, side)


def test_a_closed_gap_that_opens_releases_the_path():
    # the upper disc moves away at 1 m/s: the gap is closed for the first samples only, and
    # by the time the path reaches x = 1 m (0.5 s) the pair is 1.0 m apart
    x_ref = _ref(1.5)
    velocities = np.array([[0.0, 0.0], [0.0, 1.0]])
    out = govern(x_ref, TIMES, (2.0, 0.0), (0.6, 0.0), WALL, velocities, WALL_HOLDS, 0.1,
                 bodies=WALL_BODIES)
    assert out.blocked == 0
    np.testing.assert_array_equal(out.x_ref, x_ref)
    held = govern(x_ref, TIMES, (2.0, 0.0), (0.6, 0.0), WALL, np.zeros((2, 2)), WALL_HOLDS, 0.1,
                  bodies=WALL_BODIES)
    assert held.blocked > 0


def test_a_sample_blocked_twice_counts_once():
    # a closed pair 0.6 m apart (bodies 0.35 + 0.35) and a goal at the lower disc's centre: the
    # path crosses the gap near the upper disc, outside the goal disc's hold radius, then turns
    # down into the goal disc, so the goal rule and the gap rule both move its last samples
    pair = np.array([[1.0, -0.3], [1.0, 0.3]])
    points = [(0.8, 0.28), (0.95, 0.28), (1.1, 0.28), (1.2, 0.1), (1.15, -0.1), (1.05, -0.25)]
    x_ref = np.zeros((11, 10))
    x_ref[:, 0:2] = points + [(1.0, -0.3)] * 5
    x_ref[:, 5] = 0.3
    out = govern(x_ref, TIMES, (1.0, -0.3), (0.6, 0.28), pair, np.zeros((2, 2)), WALL_HOLDS, 0.1,
                 bodies=WALL_BODIES)
    goal_only = govern(x_ref, TIMES, (1.0, -0.3), (0.6, 0.28), pair, np.zeros((2, 2)),
                       WALL_HOLDS, 0.1)
    assert 0 < goal_only.blocked < out.blocked        # both rules moved samples
    changed = np.any(out.x_ref != x_ref, axis=1)
    assert out.blocked == int(changed.sum()) == 9     # samples 2..10, each once


def test_the_pairwise_precheck_finds_the_same_stops_as_the_search_alone(monkeypatch):
    from ballbot_control.reference import governor
    rng = np.random.default_rng(3)
    found = 0
    for _ in range(300):
        m, k = int(rng.integers(2, 12)), 11
        points = np.cumsum(rng.uniform(-0.3, 0.6, (k, 2)), axis=0)
        centres = (rng.uniform(-1, 4, (1, m, 2))
                   + rng.uniform(-0.5, 0.5, (1, m, 2)) * np.linspace(0, 1, k)[:, None, None])
        bodies = rng.uniform(0.2, 0.8, m)
        holds = bodies + 0.1
        robot = rng.uniform(-0.5, 0.5, 2)
        fast = governor.closed_gap_stop(points, centres, bodies, holds, robot)
        monkeypatch.setattr(governor, "PAIRWISE_PRECHECK_MAX", 0)
        slow = governor.closed_gap_stop(points, centres, bodies, holds, robot)
        monkeypatch.setattr(governor, "PAIRWISE_PRECHECK_MAX", 40)
        assert (fast is None) == (slow is None)
        if fast is not None:
            found += 1
            assert fast[:3] == slow[:3]
            np.testing.assert_array_equal(fast[3], slow[3])
    assert 30 < found < 270     # both outcomes were exercised
