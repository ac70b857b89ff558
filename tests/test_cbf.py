"""CBF algebra, lambda -> gamma mapping, relevance filter and reference sampling (pure)."""

from __future__ import annotations

import math

import casadi
import numpy as np
import pytest

from ballbot_control.nmpc import cbf
from ballbot_control.reference.trajectory import HoldPosition, TimedPath, from_waypoints


def test_gamma_matches_exponential_decay():
    # h_dot = -lambda h solved exactly over dt equals (1 - gamma) h.
    for lam, dt in ((10.0, 0.05), (10.0, 0.02), (3.0, 0.1)):
        g = cbf.gamma_from_lambda(lam, dt)
        assert 1.0 - g == pytest.approx(math.exp(-lam * dt), rel=1e-12)
        assert 0.0 < g < 1.0
    assert cbf.gamma_from_lambda(10.0, 1e-6) == pytest.approx(1e-5, rel=1e-4)  # -> lambda dt


def test_barrier_and_stage_constraint_by_hand():
    slot = np.array([1.0, 2.0, 0.5, -0.5, 0.3])
    # at tau = 2 s the centre is at (2, 1); a point at (2, 2) is 1 m away
    assert float(cbf.barrier(np.array([2.0, 2.0]), slot, 2.0)) == pytest.approx(1.0 - 0.09)
    x = casadi.SX.sym("x", 10)
    xn = casadi.SX.sym("xn", 10)
    res = cbf.stage_constraints(x, xn, casadi.DM(slot), 1, 0.1, 0.5)
    f = casadi.Function("c", [x, xn], [res])
    x0 = np.zeros(10)
    x1 = np.zeros(10)
    x1[0] = 3.0
    h0 = (0.0 - 1.05) ** 2 + (0.0 - 1.95) ** 2 - 0.09
    h1 = (3.0 - 1.1) ** 2 + (0.0 - 1.9) ** 2 - 0.09
    assert float(f(x0, x1)) == pytest.approx(h1 - 0.5 * h0, rel=1e-12)


def test_relevance_keeps_nearest_and_fills_dummies():
    rng = np.random.default_rng(3)
    centres = rng.uniform(-20, 20, size=(200, 2))
    centres[:3] = [[0.5, 0.0], [0.0, 1.0], [-0.8, 0.0]]
    vel = np.zeros((200, 2))
    rad = np.full(200, 0.2)
    ids = np.arange(200) + 7
    rel = cbf.select_relevant([0.0, 0.0], 0.0, centres, vel, rad, ids, 4, horizon=0.5)
    gaps = np.hypot(centres[:, 0], centres[:, 1]) - 0.2
    relevant = np.flatnonzero(gaps - 0.5 <= 0.5)
    expected = ids[relevant[np.argsort(gaps[relevant])]][:4]
    assert rel.ids == expected.tolist()
    assert rel.count == min(4, relevant.size) and rel.considered == relevant.size
    slots = rel.slots.reshape(4, cbf.SLOT_SIZE)
    for j in range(rel.count, 4):       # dummies are far away: h ~ 2e4 m^2
        assert np.hypot(*slots[j, :2]) > 50.0


def test_relevance_counts_moving_obstacles_by_their_speed():
    # 3 m away, closing at 5 m/s: reachable within 0.5 s -> relevant; at rest it is not.
    c = np.array([[3.0, 0.0]])
    r = np.array([0.2])
    fast = cbf.select_relevant([0, 0], 0.0, c, [[-5.0, 0.0]], r, [1], 2, horizon=0.5)
    slow = cbf.select_relevant([0, 0], 0.0, c, [[0.0, 0.0]], r, [1], 2, horizon=0.5)
    assert fast.count == 1 and slow.count == 0


def test_a_movers_safety_radius_grows_with_its_speed_and_a_statics_does_not():
    c = np.array([[1.0, 0.0], [0.0, 1.0]])
    v = np.array([[0.0, 0.0], [0.3, -0.4]])             # a static and a 0.5 m/s mover
    r = np.array([0.2, 0.25])
    rel = cbf.select_relevant([0, 0], 0.0, c, v, r, [4, 9], 2, horizon=1.0, robot_radius=0.19,
                              mover_margin=0.1)
    slots = rel.slots.reshape(2, cbf.SLOT_SIZE)
    by_id = dict(zip(rel.ids, slots[:, 4]))
    assert by_id[4] == pytest.approx(0.2 + 0.19)
    assert by_id[9] == pytest.approx(0.25 + 0.19 + 0.1 * 0.5)


def test_timed_path_interpolates_and_holds():
    path = TimedPath([1.0, 3.0, 4.0], [[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]], yaw=0.3)
    s = path.sample([0.0, 2.0, 3.5, 9.0])
    np.testing.assert_allclose(s[:, 0:2], [[0, 0], [1, 0], [2, 0.5], [2, 1]])
    np.testing.assert_allclose(s[:, 5:7], [[0, 0], [1, 0], [0, 1], [0, 0]])
    np.testing.assert_allclose(s[:, 2:4], 0.0)
    np.testing.assert_allclose(s[:, 4], 0.3)
    with pytest.raises(ValueError):
        TimedPath([0.0, 0.0], [[0, 0], [1, 1]])


def test_waypoint_path_matches_scenario_reference():
    from ballbot_msgs_py.scenario import WaypointReference
    ref = WaypointReference(((0.0, 0.0), (3.0, 3.0), (3.0, 4.0)), 0.3536)
    path = from_waypoints(ref.waypoints, ref.speed)
    t = np.linspace(-1.0, 20.0, 101)
    np.testing.assert_allclose(path.positions(t), ref.positions(t), atol=1e-12)
    hold = HoldPosition([1.0, 2.0]).sample([0.0, 5.0])
    np.testing.assert_allclose(hold[:, :2], [[1, 2], [1, 2]])
    assert not np.any(hold[:, 2:])
