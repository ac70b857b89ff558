"""Pure tests of ballbot_control.reference.sources against hand-computed references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from ballbot_control.reference.sources import (GOAL, HOLD, PATH, STOP, VELOCITY, ReferenceManager,
                                               ReferenceSourcesConfig)
from ballbot_msgs_py.config import from_mapping
from ballbot_msgs_py.errors import ConfigError

S = 1_000_000_000


def q_at(x, y, yaw=0.0):
    return np.array([x, y, 0.0, 0.0, yaw])


def manager(**kw):
    return ReferenceManager(ReferenceSourcesConfig(**kw))


def xy_v(source, times):
    s = source.sample(np.asarray(times, dtype=float))
    assert s.shape == (len(times), 10)
    return s[:, 0:2], s[:, 5:7]


def test_external_holds_first_estimate_until_a_reference_arrives():
    m = manager()
    src, events = m.current(0, q_at(0.4, -0.2, 0.1))
    assert [e.current for e in events] == [HOLD]
    xy, v = xy_v(src, [0.0, 0.3, 7.0])
    np.testing.assert_allclose(xy, [[0.4, -0.2]] * 3)
    np.testing.assert_allclose(v, 0.0)
    assert src.sample([0.0])[0, 4] == pytest.approx(0.1)
    # the estimate wanders: the hold point stays where the first estimate was
    src2, events = m.current(20_000_000, q_at(0.5, -0.1))
    assert events == [] and src2 is src


def test_timed_path_follows_its_stamps():
    m = manager()
    assert m.submit_path("odom", [1 * S, 2 * S, 4 * S], [[0, 0], [1, 0], [1, 2]], 0) is None
    src, events = m.current(0, q_at(0, 0))
    assert [e.current for e in events] == [PATH]
    xy, v = xy_v(src, [0.5, 1.5, 3.0, 5.0])
    np.testing.assert_allclose(xy, [[0, 0], [0.5, 0], [1, 1], [1, 2]])
    np.testing.assert_allclose(v, [[0, 0], [1, 0], [0, 1], [0, 0]])


def test_zero_stamped_path_at_nominal_speed_from_the_estimate():
    m = manager(nominal_speed=0.5)
    m.current(1 * S, q_at(0, 0))
    assert m.submit_path("map", [0, 0], [[1, 0], [1, 1]], 1_990_000_000) is None
    src, events = m.current(2 * S, q_at(0, 0))
    assert [e.current for e in events] == [PATH]
    xy, v = xy_v(src, [2.0, 3.0, 4.0, 5.0, 9.0])
    np.testing.assert_allclose(xy, [[0, 0], [0.5, 0], [1, 0], [1, 0.5], [1, 1]], atol=1e-12)
    np.testing.assert_allclose(v[[1, 3, 4]], [[0.5, 0], [0, 0.5], [0, 0]], atol=1e-12)


def test_equal_nonzero_stamps_carry_no_timing():
    # Nav2's planners stamp every pose with the plan's time: follow at the nominal speed
    m = manager(nominal_speed=1.0)
    m.submit_path("odom", [7 * S] * 3, [[0, 0], [2, 0], [2, 2]], 0)   # first pose = estimate
    src, _ = m.current(10 * S, q_at(0, 0))
    xy, _ = xy_v(src, [11.0, 13.0, 20.0])
    np.testing.assert_allclose(xy, [[1, 0], [2, 1], [2, 2]], atol=1e-12)


def test_goal_is_a_straight_line_at_nominal_speed():
    m = manager(nominal_speed=0.5)
    m.current(0, q_at(1, 1))
    assert m.submit_goal("odom", [4, 5], 3 * S) is None
    src, events = m.current(3 * S, q_at(1, 1))
    assert [e.current for e in events] == [GOAL]
    xy, v = xy_v(src, [3.0, 5.0, 13.0, 20.0])
    np.testing.assert_allclose(xy, [[1, 1], [1.6, 1.8], [4, 5], [4, 5]], atol=1e-12)
    np.testing.assert_allclose(v[1], [0.3, 0.4], atol=1e-12)
    np.testing.assert_allclose(v[3], [0, 0])


def test_world_frame_velocity_from_the_estimate():
    m = manager()
    m.current(0, q_at(0, 0))
    assert m.submit_velocity([0.2, 0.1], 0.0, 1 * S, frame="odom") is None
    src, events = m.current(1 * S, q_at(1, 2, 0.7))
    assert [e.current for e in events] == [VELOCITY]
    xy, v = xy_v(src, [1.0, 1.3, 1.5])
    np.testing.assert_allclose(xy, [[1, 2], [1.06, 2.03], [1.1, 2.05]], atol=1e-12)
    np.testing.assert_allclose(v, [[0.2, 0.1]] * 3)


def test_body_frame_velocity_is_rotated_by_the_yaw():
    m = manager()
    m.current(0, q_at(0, 0))
    m.submit_velocity([0.2, 0.0], 0.0, 0)          # Twist: base_link
    src, _ = m.current(0, q_at(0, 0, math.pi / 2))
    xy, v = xy_v(src, [0.5])
    np.testing.assert_allclose(xy, [[0, 0.1]], atol=1e-12)
    np.testing.assert_allclose(v, [[0, 0.2]], atol=1e-12)


def test_body_frame_velocity_with_yaw_rate_follows_the_arc():
    m = manager(max_cmd_yaw_rate=1.0)
    m.current(0, q_at(0, 0))
    m.submit_velocity([0.2, 0.05], 0.5, 0)
    src, _ = m.current(0, q_at(0, 0, 0.0))
    tau = math.pi                                   # yaw turns by pi/2
    s = src.sample([tau])[0]
    # quarter circle of the x component: (v/w)(sin, 1 - cos) = (0.4, 0.4); plus the y component
    expect = [quad(lambda t: 0.2 * math.cos(0.5 * t) - 0.05 * math.sin(0.5 * t), 0, tau)[0],
              quad(lambda t: 0.2 * math.sin(0.5 * t) + 0.05 * math.cos(0.5 * t), 0, tau)[0]]
    np.testing.assert_allclose(s[0:2], expect, atol=1e-9)
    np.testing.assert_allclose(s[0:2], [0.4 - 0.1, 0.4 + 0.1], atol=1e-12)
    assert s[4] == pytest.approx(math.pi / 2) and s[9] == pytest.approx(0.5)
    np.testing.assert_allclose(s[5:7], [-0.05, 0.2], atol=1e-12)


def test_stale_command_brakes_from_where_the_reference_is():
    m = manager(cmd_vel_timeout=0.5, stop_deceleration=0.5)
    m.current(0, q_at(0, 0))
    m.submit_velocity([0.2, 0.0], 0.0, 1 * S, frame="odom")
    src, events = m.current(1 * S, q_at(1, 0))
    fresh = src
    src, events = m.current(1_500_000_000, q_at(1.1, 0))   # exactly the timeout: still fresh
    assert events == [] and m.kind == VELOCITY
    src, events = m.current(1_520_000_000, q_at(1.1, 0))
    assert [(e.previous, e.current) for e in events] == [(VELOCITY, STOP)]
    # continuous at the staleness instant, then v tau - a tau^2 / 2, at rest after 0.4 s
    np.testing.assert_allclose(src.sample([1.5])[0, 0:2], fresh.sample([1.5])[0, 0:2])
    xy, v = xy_v(src, [1.5, 1.7, 1.9, 3.0])
    np.testing.assert_allclose(xy[:, 0], [1.1, 1.13, 1.14, 1.14], atol=1e-12)
    np.testing.assert_allclose(v[:, 0], [0.2, 0.1, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(xy[:, 1], 0.0)


def test_a_fresh_command_keeps_the_reference_moving_without_switch_events():
    m = manager(cmd_vel_timeout=0.5)
    m.current(0, q_at(0, 0))
    events = []
    for k in range(20):                           # 10 Hz commands, 50 Hz control
        t = k * 100_000_000
        m.submit_velocity([0.1, 0.0], 0.0, t)
        for j in range(5):
            events += m.current(t + j * 20_000_000, q_at(0, 0))[1]
    assert [e.current for e in events] == [VELOCITY]
    assert m.kind == VELOCITY


def test_speed_and_yaw_rate_are_clipped():
    m = manager(max_cmd_speed=0.5, max_cmd_yaw_rate=0.2)
    m.current(0, q_at(0, 0))
    m.submit_velocity([3.0, 4.0], -9.0, 0, frame="odom")
    src, _ = m.current(0, q_at(0, 0))
    s = src.sample([1.0])[0]
    np.testing.assert_allclose(s[5:7], [0.3, 0.4])
    assert s[9] == pytest.approx(-0.2)


@pytest.mark.parametrize("submit, reason", [
    (lambda m: m.submit_path("odom", [], np.zeros((0, 2)), 0), "empty"),
    (lambda m: m.submit_path("base_link", [0, 0], [[0, 0], [1, 1]], 0), "frame"),
    (lambda m: m.submit_path("", [0, 0], [[0, 0], [1, 1]], 0), "frame"),
    (lambda m: m.submit_path("odom", [0, 0], [[0, 0], [1, 1]], 0, ("odom", "world")), "world"),
    (lambda m: m.submit_path("odom", [2 * S, 1 * S], [[0, 0], [1, 1]], 0), "decrease"),
    (lambda m: m.submit_path("odom", [1 * S, 2 * S, 2 * S], [[0, 0], [1, 1], [2, 2]], 0), "repeat"),
    (lambda m: m.submit_path("odom", [0, S], [[0, np.nan], [1, 1]], 0), "non-finite"),
    (lambda m: m.submit_path("odom", [0, S], [[0, 0], [np.inf, 1]], 0), "non-finite"),
    (lambda m: m.submit_goal("odom", [np.nan, 1.0], 0), "non-finite"),
    (lambda m: m.submit_goal("base_link", [1.0, 1.0], 0), "frame"),
    (lambda m: m.submit_velocity([np.inf, 0.0], 0.0, 0), "non-finite"),
    (lambda m: m.submit_velocity([0.1, 0.0], np.nan, 0), "non-finite"),
    (lambda m: m.submit_velocity([0.1, 0.0], 0.0, 0, frame="world"), "frame"),
])
def test_malformed_inputs_are_refused_and_the_last_reference_kept(submit, reason):
    m = manager()
    m.submit_path("odom", [1 * S, 3 * S], [[0, 0], [2, 0]], 0)
    before, _ = m.current(0, q_at(0, 0))
    expected = before.sample(np.linspace(0, 4, 9))
    why = submit(m)
    assert isinstance(why, str) and reason in why
    after, events = m.current(20_000_000, q_at(0.3, 0.1))
    assert events == [] and after is before and m.kind == PATH
    np.testing.assert_array_equal(after.sample(np.linspace(0, 4, 9)), expected)


def test_switches_are_reported_and_the_most_recent_input_wins():
    m = manager(cmd_vel_timeout=0.2)
    log = []
    log += m.current(0, q_at(0, 0))[1]
    m.submit_path("odom", [S, 2 * S], [[0, 0], [1, 0]], 0)
    log += m.current(20_000_000, q_at(0, 0))[1]
    m.submit_path("odom", [S, 2 * S], [[0, 0], [1, 0]], 30_000_000)   # re-delivered latched plan
    log += m.current(40_000_000, q_at(0, 0))[1]
    m.submit_path("odom", [0, 0], [[5, 5]], 50_000_000)               # superseded before applied
    m.submit_goal("odom", [1, 1], 55_000_000)
    src, ev = m.current(60_000_000, q_at(0, 0))
    log += ev
    np.testing.assert_allclose(src.sample([1e3])[0, 0:2], [1, 1])
    m.submit_goal("odom", [1, 1], 70_000_000)                          # the same goal again
    log += m.current(80_000_000, q_at(0, 0))[1]
    m.submit_velocity([0.1, 0], 0.0, 100_000_000)
    log += m.current(100_000_000, q_at(0, 0))[1]
    log += m.current(400_000_000, q_at(0, 0))[1]                       # stale
    m.submit_velocity([0.1, 0], 0.0, 500_000_000)
    log += m.current(500_000_000, q_at(0, 0))[1]
    m.submit_goal("odom", [1, 1], 600_000_000)                         # same goal, after cmd_vel
    log += m.current(600_000_000, q_at(0, 0))[1]
    assert [(e.previous, e.current) for e in log] == [
        ("none", HOLD), (HOLD, PATH), (PATH, GOAL), (GOAL, VELOCITY), (VELOCITY, STOP),
        (STOP, VELOCITY), (VELOCITY, GOAL)]
    assert all(isinstance(str(e), str) and "reference" in str(e) for e in log)
    assert log[1].t_ns == 20_000_000 and "2 poses" in log[1].detail


@pytest.mark.parametrize("build", [
    lambda m: m.submit_path("odom", [S, 2 * S, 4 * S], [[0, 0], [1, 0], [1, 2]], 0),
    lambda m: m.submit_path("odom", [0, 0, 0], [[1, 0], [1, 1], [0, 2]], 0),
    lambda m: m.submit_goal("map", [-1, 2], 0),
    lambda m: m.submit_velocity([0.2, -0.1], 0.4, 0),
    lambda m: m.submit_velocity([0.2, -0.1], 0.4, 0, frame="odom"),
])
def test_reference_velocity_is_the_derivative_of_the_position(build):
    m = manager(cmd_vel_timeout=0.3)
    m.current(0, q_at(0.2, 0.1, 0.3))
    build(m)
    src, _ = m.current(0, q_at(0.2, 0.1, 0.3))
    for t0 in (0.0, 0.4):                          # 0.4 s: a command would be stale
        src, _ = m.current(int(t0 * S), q_at(0.2, 0.1, 0.3))
        t = np.linspace(t0 + 0.013, t0 + 3.0, 57)
        h = 1e-6
        s = src.sample(t)
        dpos = (src.sample(t + h)[:, 0:2] - src.sample(t - h)[:, 0:2]) / (2 * h)
        kinks = np.zeros(t.size, bool)
        if hasattr(src, "times"):                  # a path: skip samples next to its knots
            kinks = np.min(np.abs(t[:, None] - src.times[None, :]), axis=1) < 2 * h
        np.testing.assert_allclose(s[~kinks, 5:7], dpos[~kinks], atol=1e-5)
        assert np.all(np.isfinite(s))


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="nominal_speed"):
        from_mapping(ReferenceSourcesConfig, {"nominal_speed": 0.0})
    with pytest.raises(ConfigError, match="cmd_vel_timeout"):
        ReferenceSourcesConfig(cmd_vel_timeout=-1.0)
    with pytest.raises(ConfigError, match="stop_deceleration"):
        ReferenceSourcesConfig(stop_deceleration=0.0)


def test_postponed_timed_path_resumes_from_where_it_was():
    m = ReferenceManager(ReferenceSourcesConfig())
    m.submit_path("odom", [0, 10 * S], [[0.0, 0.0], [1.0, 0.0]], 0)
    m.current(0, np.zeros(5))
    assert m.timed_end[0] == 10 * S
    event = m.postpone(5 * S, 2 * S)
    assert "2.000 s later" in str(event)
    src, events = m.current(5 * S, np.zeros(5))
    assert not events and m.timed_end[0] == 12 * S
    assert np.allclose(src.sample([5.0])[0, 0:2], [0.3, 0.0])     # where it was at 3 s
    assert np.allclose(src.sample([12.0])[0, 0:2], [1.0, 0.0])
    m.submit_velocity([0.1, 0.0], 0.0, 6 * S, frame="odom")
    m.current(6 * S, np.zeros(5))
    assert m.postpone(6 * S, S) is None and m.timed_end is None
