"""Campaign results (pure): max speed, stop-and-hold on analytic trajectories, rows, csv, md."""

from __future__ import annotations

import csv
import io
import math
from types import SimpleNamespace

import numpy as np
import pytest

from ballbot_msgs_py.analysis import motion_metrics as mm
from ballbot_msgs_py.analysis.run_metrics import build_summary
from ballbot_msgs_py.campaign.results import (COLUMNS, csv_text, row_from_summary, success_of,
                                              summary_markdown)
from ballbot_msgs_py.scenario import scenario_from_mapping

DT = 0.01


def _states(t, x, y):
    """q, q_dot (N, 5) of a planar motion with analytic derivatives by central differences."""
    q = np.zeros((t.size, 5))
    q[:, 0], q[:, 1] = x, y
    qd = np.zeros_like(q)
    qd[:, 0], qd[:, 1] = np.gradient(x, t), np.gradient(y, t)
    return q, qd


def test_max_speed_of_a_circle_is_omega_r():
    t = np.arange(0.0, 5.0, DT)
    r, w = 0.8, 1.5
    q, qd = _states(t, r * np.cos(w * t), r * np.sin(w * t))
    assert mm.max_speed(qd) == pytest.approx(r * w, rel=1e-3)


# A static obstacle of radius 0.3 at (3, 0); robot radius 0.15; boundary (radius-inclusive) at x = 2.55.
CENTRE, RADIUS, RR = np.array([3.0, 0.0]), 0.3, 0.15


def _approach(stop_x, t_stop, t_end=12.0):
    """x(t): constant deceleration from 0.5 m/s to rest at ``stop_x`` at ``t_stop``, then held."""
    t = np.arange(0.0, t_end, DT)
    a = 0.5 / t_stop
    x = np.where(t < t_stop, stop_x - 0.5 * a * (t_stop - t) ** 2, stop_x)
    return t, x


def test_stop_short_of_the_obstacle_and_hold():
    t, x = _approach(stop_x=2.40, t_stop=6.0)            # stops 0.15 m short of the boundary
    q, qd = _states(t, x, np.zeros_like(x))
    out = mm.stop_and_hold(t, q[:, :2], qd, CENTRE, np.zeros(2), RADIUS, RR)
    assert out["stopped_and_held"] is True
    # it enters the 0.3 m band at x = 2.25: 0.5 a (6 - t)^2 = 0.15 -> t = 6 - sqrt(0.3 / a)
    assert out["arrived_s"] == pytest.approx(6.0 - math.sqrt(0.3 * 6.0 / 0.5), abs=DT)
    assert out["orbit_deg"] < 1.0


@pytest.mark.parametrize("case", ["too_far", "touches", "settles_too_late", "orbits"])
def test_no_stop_and_hold(case):
    if case == "too_far":
        t, x = _approach(stop_x=2.0, t_stop=6.0)          # 0.55 m short of the boundary
        y = np.zeros_like(x)
    elif case == "touches":
        t, x = _approach(stop_x=2.6, t_stop=6.0)          # inside the grown disc
        y = np.zeros_like(x)
    elif case == "settles_too_late":                      # creeps at 0.06 m/s for 4 s in the band
        t = np.arange(0.0, 12.0, DT)
        x = np.minimum(0.5 * t, 2.3 + 0.06 * np.clip(t - 4.6, 0.0, 4.0))
        y = np.zeros_like(x)
    else:                                                 # circles at 0.2 m from the boundary
        t = np.arange(0.0, 12.0, DT)
        rho = RADIUS + RR + 0.2
        x, y = CENTRE[0] + rho * np.cos(0.3 * t + math.pi), rho * np.sin(0.3 * t + math.pi)
    q, qd = _states(t, x, y)
    out = mm.stop_and_hold(t, q[:, :2], qd, CENTRE, np.zeros(2), RADIUS, RR)
    assert out["stopped_and_held"] is False
    if case == "orbits":
        assert out["orbit_deg"] > 90.0


def _scenario(end):
    return scenario_from_mapping({
        "name": "blocked", "duration": 12.0, "robot_radius": RR,
        "initial_state": [0, 0, 0, 0, 0],
        "reference": {"waypoints": [[0, 0], end], "speed": 0.3},
        "obstacles": [{"position": CENTRE.tolist(), "velocity": [0, 0], "radius": RADIUS}]})


def test_summary_reports_stop_and_hold_only_for_a_blocked_goal():
    t, x = _approach(stop_x=2.40, t_stop=6.0)
    q, qd = _states(t, x, np.zeros_like(x))
    stamps = np.round(t * 1e9).astype(np.int64)
    truth = {"": (stamps, q, qd)}
    blocked = build_summary(_scenario([3.1, 0.0]), truth, {}, [], 6.0)
    assert blocked["stopped_and_held"] is True
    assert blocked["max_speed_m_s"] == pytest.approx(0.5, abs=0.01)
    free = build_summary(_scenario([2.4, -1.0]), truth, {}, [], 6.0)
    assert free["stopped_and_held"] is None and free["stop"] is None


def _task(blocked=False):
    return SimpleNamespace(run_id="crossing_000_v1", class_name="crossing",
                           variant="use_cbf=false", seed=7, blocked=blocked,
                           reach_tolerance_m=0.15, tilt_limit_deg=20.0)


SUMMARY = {"collision": False, "min_clearance_m": 0.12, "final_error_m": 0.05,
           "max_tilt_deg": 9.0, "max_speed_m_s": 0.7, "stopped_and_held": None,
           "nmpc_solve_ms": {"p95": 3.2}, "sim_time_s": 9.0, "failure": None}


@pytest.mark.parametrize("change, blocked, expected", [
    ({}, False, True), ({"collision": True, "min_clearance_m": -0.01}, False, False),
    ({"max_tilt_deg": 21.0}, False, False), ({"final_error_m": 0.4}, False, False),
    ({"final_error_m": 0.4, "stopped_and_held": True}, True, True),
    ({"stopped_and_held": False}, True, False)])
def test_success_rule(change, blocked, expected):
    row = row_from_summary(_task(blocked), "completed", "", dict(SUMMARY, **change), 12.0)
    assert row["success"] is expected
    assert success_of(row, blocked, 0.15, 20.0) is expected


def test_failed_run_row_has_no_figures_and_csv_round_trips():
    failed = row_from_summary(_task(), "failed", "node nmpc_node died (exit code 2)\nboom", None,
                              2.0)
    assert failed["collision"] is None and failed["success"] is False
    assert failed["reason"] == "node nmpc_node died (exit code 2) / boom"
    ok = row_from_summary(_task(), "completed", "", SUMMARY, 12.0)
    rows = list(csv.DictReader(io.StringIO(csv_text([ok, failed]))))
    assert list(rows[0]) == list(COLUMNS)
    assert float(rows[0]["min_clearance_m"]) == 0.12 and rows[0]["success"] == "true"
    assert rows[1]["status"] == "failed" and rows[1]["min_clearance_m"] == ""


def test_summary_markdown_tables():
    rows = [row_from_summary(_task(), "completed", "", dict(SUMMARY, min_clearance_m=c,
                                                                    collision=c < 0), 10.0)
            for c in (0.3, 0.2, -0.05)]
    text = summary_markdown(rows, "demo", ["note"], ["clearance.png"])
    table = [ln for ln in text.splitlines() if ln.startswith("| crossing | use_cbf=false")]
    assert table and "| 3 | 3 | 2/3 (67 %) | 1 |" in table[0]
    assert "runs/crossing_000_v1/scenario.yaml" in text and "![clearance.png]" in text


def test_progress_bar_on_a_tty_and_lines_otherwise():
    from ballbot_msgs_py.campaign.execution import Progress

    ok = row_from_summary(_task(), "completed", "", SUMMARY, 12.0)
    bad = row_from_summary(_task(), "failed", "node nmpc_node died", None, 2.0)
    tty = io.StringIO()
    bar = Progress(total=4, already=1, stream=tty, tty=True, passed=0)
    bar.update(ok)
    bar.update(bad)
    bar.close()
    text = tty.getvalue()
    assert text.startswith("\r[") and "3/4 pass 1 fail 2" in text and "ETA 0m" in text
    assert text.count("\n") == 1                       # one line, redrawn in place
    plain = io.StringIO()
    lines = Progress(total=2, already=0, stream=plain, tty=False)
    lines.update(ok)
    lines.update(bad)
    out = plain.getvalue().splitlines()
    assert out[0].startswith("[1/2] crossing_000_v1: completed, success, clearance 0.120 m")
    assert out[1].startswith("[2/2] crossing_000_v1: failed (node nmpc_node died), no success")
    assert "\r" not in plain.getvalue()


def test_summary_counts_the_runs_above_the_speed_limit():
    rows = [row_from_summary(_task(), "completed", "", dict(SUMMARY, max_speed_m_s=v), 10.0)
            for v in (0.7, 1.0, 1.04, 2.5)]
    text = summary_markdown(rows, "demo", speed_limit=1.0)
    assert "| > 1 m/s |" in text
    table = [ln for ln in text.splitlines() if ln.startswith("| crossing | use_cbf=false")]
    # 1.0 m/s is at the limit, not above it; 1.04 and 2.5 are above
    assert table and "| 2.50 | 2 | - |" in table[0], table
    loose = summary_markdown(rows, "demo", speed_limit=3.0)
    assert "| 2.50 | 0 | - |" in [ln for ln in loose.splitlines()
                                   if ln.startswith("| crossing | use_cbf=false")][0]


def test_a_hold_shaken_at_10_hz_is_a_hold_a_slow_drift_is_not():
    # the paper's D(t) shakes a ball at rest at 10 Hz: 0.09 m/s peaks, 1.4 mm of motion
    t, x = _approach(stop_x=2.40, t_stop=6.0)
    shake = 0.09 / (2 * math.pi * 10.0) * np.sin(2 * math.pi * 10.0 * t) * (t > 6.0)
    q, qd = _states(t, x + shake, np.zeros_like(x))
    assert np.abs(qd[t > 7.0, 0]).max() > 0.08                 # instantaneous: above 0.05 m/s
    assert mm.windowed_speed(t, qd)[t > 7.0].max() < 0.01       # whole periods cancel
    out = mm.stop_and_hold(t, q[:, :2], qd, CENTRE, np.zeros(2), RADIUS, RR)
    assert out["stopped_and_held"] is True
    # the same shaking on a drift of 0.06 m/s towards the obstacle is no hold
    drift = np.where(t > 6.0, 0.06 * (t - 6.0), 0.0)
    q, qd = _states(t, np.minimum(x + drift, 2.54) + shake, np.zeros_like(x))
    assert mm.stop_and_hold(t, q[:, :2], qd, CENTRE, np.zeros(2), RADIUS, RR)[
        "stopped_and_held"] is False
