"""Pure summary metrics against hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ballbot_msgs_py.analysis import run_metrics as rm
from ballbot_msgs_py.scenario import scenario_from_mapping


def _scenario(obstacles, robot_radius=0.0, waypoints=((0.0, 0.0), (3.0, 0.0)), speed=1.0,
              **extra):
    data = {"name": "t", "duration": 5.0, "robot_radius": robot_radius,
            "initial_state": [0, 0, 0, 0, 0],
            "reference": {"waypoints": [list(w) for w in waypoints], "speed": speed},
            "obstacles": obstacles}
    data.update(extra)
    return scenario_from_mapping(data)


def _q(xy, phi_x=None, phi_y=None):
    xy = np.asarray(xy, dtype=float)
    q = np.zeros((len(xy), 5))
    q[:, :2] = xy
    if phi_x is not None:
        q[:, 2] = phi_x
    if phi_y is not None:
        q[:, 3] = phi_y
    return q


def test_clearance_static_obstacle_by_hand():
    # Robot at (0,0),(1,0),(2,0); obstacle at (1,1) radius 0.5, robot radius 0.1:
    # distances 1.4142, 1, 1.4142 -> clearance min = 1 - 0.5 - 0.1 = 0.4.
    c = rm.min_clearance([0, 1, 2], [[0, 0], [1, 0], [2, 0]], [[1, 1]], [[0, 0]], [0.5], 0.1)
    assert c == pytest.approx(0.4, abs=1e-12)


def test_clearance_moving_obstacle_uses_its_position_at_each_stamp():
    # Obstacle starts at (5,0) moving -1 m/s in x; robot still at origin.
    # At t = 4 the centre is at (1,0): distance 1, radius 0.25 -> 0.75. At t = 5: (0,0) -> -0.25.
    t = np.array([0.0, 4.0, 5.0])
    c = rm.clearances(t, np.zeros((3, 2)), [[5, 0]], [[-1, 0]], [0.25])
    np.testing.assert_allclose(c[:, 0], [4.75, 0.75, -0.25], atol=1e-12)


def test_summary_collision_final_error_rmse_and_tilt_by_hand():
    sc = _scenario([{"position": [2.0, 0.0], "velocity": [0.0, 0.0], "radius": 0.5}])
    t = np.array([0.0, 1.0, 2.0, 3.0])
    # Reference at 1 m/s along x: (0,0), (1,0), (2,0), (3,0). Robot offset by 0.1, 0.2, 0, 0.4 in y.
    xy = [[0, 0.1], [1, 0.2], [2, 0.0], [3, 0.4]]
    q = _q(xy, phi_x=[0, math.radians(3), 0, 0], phi_y=[0, math.radians(4), 0, 0])
    m = rm.summarize(scenario=sc, times=t, q=q)
    assert m["final_error_m"] == pytest.approx(0.4)
    assert m["tracking_rmse_m"] == pytest.approx(math.sqrt((0.01 + 0.04 + 0 + 0.16) / 4))
    # Robot passes through the obstacle centre at t = 2: clearance -0.5.
    assert m["min_clearance_m"] == pytest.approx(-0.5)
    assert m["collision"] is True
    # tilt = arccos(cos 3deg cos 4deg) ~ 4.9987 deg (not 4 nor 7).
    expected = math.degrees(math.acos(math.cos(math.radians(3)) * math.cos(math.radians(4))))
    assert m["max_tilt_deg"] == pytest.approx(expected, rel=1e-12)
    assert 4.99 < expected < 5.01


def test_summary_without_collision_and_reference_hold():
    sc = _scenario([{"position": [1.5, 1.0], "velocity": [0.0, 0.0], "radius": 0.3}])
    t = np.array([0.0, 10.0])           # reference ends at 3 s and holds (3, 0)
    m = rm.summarize(scenario=sc, times=t, q=_q([[0, 0], [3.0, 0.05]]))
    assert m["final_error_m"] == pytest.approx(0.05)
    assert m["collision"] is False
    assert m["min_clearance_m"] == pytest.approx(math.hypot(1.5, 0.95) - 0.3)   # at (3, 0.05)


def test_other_robot_counts_as_obstacle_at_shared_stamps():
    c = rm.min_robot_clearance([0, 1, 2], [[0, 0], [1, 0], [2, 0]], 0.25,
                               [1, 2, 3], [[1, 0.6], [5, 5], [0, 0]], 0.25)
    assert c == pytest.approx(0.1)     # only t = 1 and t = 2 are shared; t = 1: 0.6 - 0.5


def test_eso_rmse_pairs_exact_stamps_only():
    truth_stamps = [0, 2_000_000, 4_000_000]
    tq = np.zeros((3, 5))
    tqd = np.zeros((3, 5))
    est_stamps = [2_000_000, 4_000_000, 6_000_000]
    eq = np.zeros((3, 5))
    eqd = np.zeros((3, 5))
    eq[0, 2] = math.radians(1.0)       # pairs with truth index 1: errors (1, 0) deg
    eq[1, 3] = math.radians(3.0)       # pairs with truth index 2: errors (0, 3) deg
    eq[2, 2] = 100.0                   # no truth at 6 ms: ignored
    eqd[0, 3] = math.radians(2.0)
    r = rm.eso_rmse(truth_stamps, tq, tqd, est_stamps, eq, eqd)
    assert r["samples"] == 2
    assert r["angles_deg"] == pytest.approx(math.sqrt((1 + 9) / 4))
    assert r["rates_deg_s"] == pytest.approx(math.sqrt(4 / 4))


def test_solve_stats_and_diagnostics():
    s = rm.solve_stats([1.0, 2.0, 3.0, 4.0, 100.0])
    assert s["median"] == 3.0 and s["max"] == 100.0 and s["count"] == 5
    assert s["p95"] == pytest.approx(4.0 + 0.8 * 96.0)
    records = [(0, "nmpc_node: controller", {"solve_time": "0.002", "fallback_count": "0"}),   # s
               (0, "nmpc_node: controller", {"solve_time_ms": "2.0"}),           # duplicate
               (20, "nmpc_node: controller", {"solve_time_ms": "4.0", "fallback_count": "3"}),
               (40, "sim_node: plant", {"deadline_misses": "2"}),
               (60, "sim_node: plant", {"deadline_misses": "5"})]
    d = rm.diagnostic_figures(records)
    assert d["nmpc_solve_ms"]["count"] == 2 and d["nmpc_solve_ms"]["median"] == 3.0
    assert d["solver_fallbacks"] == 3
    assert d["deadline_misses"] == 5
    assert rm.solve_stats([])["median"] is None


def test_step_logs_give_every_step_once():
    from ballbot_msgs_py.step_log import format_step_log, parse_step_log

    steps = [(k * 20_000_000, 1.0 + k, 0.5 if k % 2 else 0.0) for k in range(25)]
    text = format_step_log(steps)
    assert parse_step_log(text) == steps
    assert parse_step_log("1:2.0:0.0 bad 2:x:1 3:4.0") == [(1, 2.0, 0.0)]
    # two statuses split the steps; each also names its own last step the old way
    first, second = steps[:10], steps[10:]
    records = [(first[-1][0], "/nmpc_node: cbf-nmpc",
                {"step_log": format_step_log(first), "solve_time": "0.010"}),
               (second[-1][0], "/nmpc_node: cbf-nmpc",
                {"step_log": format_step_log(second), "solve_time": "0.025",
                 "prepare_time": "0.0005"})]
    d = rm.diagnostic_figures(records)
    solve = [solve for _, solve, _ in steps]
    assert d["nmpc_solve_ms"]["count"] == 25
    assert d["nmpc_solve_ms"]["median"] == pytest.approx(np.median(solve))
    assert d["nmpc_solve_ms"]["max"] == pytest.approx(25.0)
    assert d["nmpc_prepare_ms"]["count"] == 12     # the steps that had a preparation


def test_build_summary_keys_and_rtf():
    sc = _scenario([])
    stamps = np.array([0, 1_000_000_000, 2_000_000_000])
    q = _q([[0, 0], [1, 0], [2, 0]])
    s = rm.build_summary(sc, {"": (stamps, q, np.zeros((3, 5)))},
                         {"": (stamps, q, np.zeros((3, 5)))}, [], wall_time_s=4.0)
    for key in ("scenario", "sim_time_s", "wall_time_s", "real_time_factor", "min_clearance_m",
                "collision", "final_error_m", "tracking_rmse_m", "max_tilt_deg", "eso_rmse",
                "nmpc_solve_ms", "solver_fallbacks", "deadline_misses"):
        assert key in s
    assert s["sim_time_s"] == 2.0 and s["real_time_factor"] == 0.5
    assert s["final_error_m"] == 0.0 and s["min_clearance_m"] is None and not s["collision"]
    assert s["eso_rmse"]["angles_deg"] == 0.0


def test_rtf_excludes_start_up_resends_and_shutdown_by_hand():
    # t = 0 sent at wall 1 s and re-sent at 3 s (the chain woke up then), then one stamp per
    # 10 ms of sim every 10 ms of wall: 2 s of sim in 2 s of wall. A late duplicate of the last
    # stamp at 9 s (shutdown tail) must not count either: RTF exactly 1.
    sec = 1_000_000_000
    stamps = [0, 0] + [k * sec // 100 for k in range(1, 201)] + [2 * sec]
    arrivals = [1 * sec, 3 * sec] + [3 * sec + k * sec // 100 for k in range(1, 201)] + [9 * sec]
    sim, wall, rtf = rm.real_time_factor(stamps, arrivals)
    assert sim == pytest.approx(2.0) and wall == pytest.approx(2.0) and rtf == pytest.approx(1.0)
    # lockstep twice as fast as real time, messages of two robots interleaved and out of order
    fast = np.arange(0, 101) * (sec // 100)
    both = np.concatenate([fast, fast])[::-1]
    sim, wall, rtf = rm.real_time_factor(both, both // 2)
    assert sim == pytest.approx(1.0) and wall == pytest.approx(0.5) and rtf == pytest.approx(2.0)


def test_rtf_undefined_without_two_stamps():
    assert rm.real_time_factor([], []) == (0.0, 0.0, None)
    assert rm.real_time_factor([5, 5], [1, 2])[2] is None
    with pytest.raises(ValueError):
        rm.real_time_factor([1, 2], [1])


def test_build_summary_rtf_uses_the_sim_span_when_given():
    sc = _scenario([])
    stamps = np.array([0, 1_000_000_000, 2_000_000_000])
    q = _q([[0, 0], [1, 0], [2, 0]])
    s = rm.build_summary(sc, {"": (stamps, q, np.zeros((3, 5)))}, {}, [], wall_time_s=1.0,
                         sim_span_s=1.5)
    assert s["real_time_factor"] == pytest.approx(1.5) and s["sim_time_s"] == 2.0
