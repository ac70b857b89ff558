"""Reference pacing (ballbot_control.reference.pacing), without ROS.

The truths: the lead of a path over a robot at rest obeys ``dL/dt = v rate(L)``, whose solution is
closed-form on each piece of the rate law; a robot on the path or beside it is not behind it.
"""

import math

import numpy as np
import pytest

from ballbot_control.reference.pacing import (PacingConfig, ReferencePacer, along_path_lag,
                                              clock_rate)
from ballbot_control.reference.sources import ReferenceManager, ReferenceSourcesConfig
from ballbot_control.reference.trajectory import delayed, from_waypoints
from ballbot_msgs_py.errors import ConfigError

SPEED = 0.4
CONFIG = PacingConfig(free_lag=0.1, stop_lag=0.3, min_rate=0.25)


def path_along_x(length=20.0):
    return from_waypoints([(0.0, 0.0), (length, 0.0)], SPEED)


def test_the_clock_rate_falls_linearly_from_the_free_lag_to_the_stop_lag():
    assert clock_rate(-1.0, CONFIG) == 1.0
    assert clock_rate(0.1, CONFIG) == 1.0
    assert clock_rate(0.2, CONFIG) == pytest.approx(0.625)
    assert clock_rate(0.3, CONFIG) == pytest.approx(0.25)
    assert clock_rate(5.0, CONFIG) == pytest.approx(0.25)
    assert clock_rate(5.0, PacingConfig(stop_lag=0.0)) == 1.0


def lead_of_a_path_over_a_robot_at_rest(t):
    """Closed-form lead L(t) [m] for the robot at the path's start (CONFIG, SPEED)."""
    free, stop, m = CONFIG.free_lag, CONFIG.stop_lag, CONFIG.min_rate
    t1 = free / SPEED
    if t <= t1:
        return SPEED * t
    a = (1.0 - m) / (stop - free)            # dL/dt = v (1 - a (L - free)) between the lags
    t2 = t1 - math.log(m) / (a * SPEED)
    if t <= t2:
        return free + (1.0 - math.exp(-a * SPEED * (t - t1))) / a
    return stop + SPEED * m * (t - t2)


@pytest.mark.parametrize("t_end", [0.2, 0.6, 1.5, 4.0])
def test_a_path_ahead_of_a_robot_at_rest_slows_as_the_ode_says(t_end):
    path, pacer = path_along_x(), ReferencePacer(CONFIG)
    dt = 0.001
    for k in range(int(round(t_end / dt)) + 1):
        path = delayed(path, pacer.advance(path, k * dt, (0.0, 0.0)))
    lead = along_path_lag(path, t_end, (0.0, 0.0))
    assert lead == pytest.approx(lead_of_a_path_over_a_robot_at_rest(t_end), abs=2e-3)
    assert pacer.total_delay == pytest.approx(t_end - lead / SPEED, abs=1e-9)


def test_a_robot_on_the_path_or_beside_it_is_not_behind_it():
    path, pacer = path_along_x(), ReferencePacer(CONFIG)
    for k in range(200):
        t = 0.02 * k
        on_path = path.sample([t])[0, 0:2]
        beside = on_path + (0.0, 0.8)        # going around an obstacle the path runs through
        assert pacer.advance(path, t, on_path if k % 2 else beside) == 0.0
    assert pacer.total_delay == 0.0
    assert along_path_lag(path, 100.0, (0.0, 0.0)) == 0.0      # a held end runs nowhere


def test_the_manager_paces_a_path_moves_its_expiry_and_anchors_during_a_hold():
    manager = ReferenceManager(ReferenceSourcesConfig(pacing=CONFIG))
    ns = 1_000_000_000
    stamps = np.array([0, 25 * ns])
    assert manager.submit_path("odom", stamps, np.array([[0.0, 0.0], [10.0, 0.0]]), 0) is None
    manager.current(0, np.zeros(5))
    end0 = manager.timed_end[0]
    for k in range(101):                     # 2 s with the robot held at the start
        manager.pace(k * 20_000_000, np.zeros(5))
    delay = manager.pacer.total_delay
    assert delay > 1.0
    assert manager.timed_end[0] - end0 == pytest.approx(delay * ns, abs=1e3)   # ns rounding per step
    for k in range(101, 201):                # a safe stop holds the robot: the clock only anchors
        manager.pace(k * 20_000_000, np.zeros(5), follow=False)
    manager.pace(201 * 20_000_000, np.zeros(5))
    assert manager.pacer.total_delay - delay < 0.02 * (1.0 - CONFIG.min_rate) + 1e-12
    assert manager.submit_path("odom", stamps, np.array([[0.0, 0.0], [0.0, 10.0]]), 0) is None
    manager.current(202 * 20_000_000, np.zeros(5))
    assert manager.pacer.total_delay == 0.0  # a new path starts undelayed


@pytest.mark.parametrize("fields", [dict(free_lag=-0.1), dict(free_lag=0.3, stop_lag=0.2),
                                    dict(min_rate=0.0), dict(min_rate=1.5)])
def test_bad_pacing_parameters_are_refused(fields):
    with pytest.raises(ConfigError):
        PacingConfig(**fields)
