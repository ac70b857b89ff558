"""Safety regressions: one hand-written scenario per failure class, through ``orchestrate.py run``.

Each run is lockstep (bit-for-bit reproducible) and recorded; every check is computed here from the
bag's ground truth against the scenario file's analytic obstacles (``position + velocity t``),
not from the controller's own figures:

* clearance ``|p - O_i(t)| - r_i - robot_radius >= 0`` at every ground-truth sample (100 Hz);
* tilt ``sqrt(phi_x^2 + phi_y^2) <= 20 deg``;
* ground-truth ball speed ``<= speed_limit`` (1.0 m/s): the plan keeps ``speed_margin`` (0.1 m/s)
  inside it for the closed loop's ripple through the ESO (docs/SAFETY.md);
* plant mismatch: paper_moving with the plant's mass, COM height and body inertia all +20 % (the
  worst corner of the +-20 % box measured, ``config/params/plant_mismatch_box_corner.yaml``);
* a squeeze from the standard campaign (``safety_squeeze.yaml``, its plant off the model);
* blocked goal: the robot stops within 0.3 m of the blocking disc's boundary, its speed is below
  0.05 m/s from 3 s after it got there to the end, and it does not orbit the disc;
* a wedge from the standard campaign (``safety_wedge.yaml``, its plant off the model): the path
  runs through gaps too narrow for the robot's body, and the robot stops in front of them.

The causes each scenario reproduces are in docs/SAFETY.md.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from ballbot_msgs_py.analysis.run_data import read_run
from ballbot_msgs_py.scenario import load_scenario
from tests.ros_harness import REPO

pytestmark = [pytest.mark.ros, pytest.mark.slow]
SCENARIOS = REPO / "config" / "scenarios"
MISMATCH = REPO / "config" / "params" / "plant_mismatch_10.yaml"
MISMATCH_BOX_CORNER = REPO / "config" / "params" / "plant_mismatch_box_corner.yaml"
SQUEEZE_PLANT = REPO / "config" / "params" / "plant_squeeze.yaml"
WEDGE_PLANT = REPO / "config" / "params" / "plant_wedge.yaml"
SPEED_LIMIT = 1.0          # m/s, NmpcConfig.speed_limit's default (no tolerance: docs/SAFETY.md)
TILT_LIMIT_DEG = 20.0


def _run(tmp_path, name: str, *flags: str):
    out = tmp_path / name
    cmd = [sys.executable, str(REPO / "orchestrate.py"), "run", str(SCENARIOS / f"{name}.yaml"),
           "--out", str(out), "--bag", str(out / "bag"), "--quiet", *flags]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["mode"] == "lockstep"
    # a recorder that had to be killed leaves its last chunk out: the truth would end early
    assert "bag_reindexed" not in summary, res.stderr
    truth = read_run(out / "bag").truth[""]
    scenario = load_scenario(SCENARIOS / f"{name}.yaml")
    t = truth.stamps * 1e-9
    return scenario, t, truth.position, truth.velocity


def _clearances(scenario, t, q) -> np.ndarray:
    """(K, M) surface gaps [m] to the analytic obstacles, robot radius included."""
    c, v, r = scenario.obstacle_arrays()
    centres = c[None, :, :] + v[None, :, :] * t[:, None, None]
    gap = np.hypot(q[:, None, 0] - centres[..., 0], q[:, None, 1] - centres[..., 1])
    return gap - r[None, :] - scenario.robot_radius


def _assert_safe(scenario, t, q, qd, duration: float) -> None:
    assert t[-1] >= duration - 0.05, f"the run ended at {t[-1]:.2f} s"
    clearance = _clearances(scenario, t, q)
    worst = np.unravel_index(np.argmin(clearance), clearance.shape)
    assert clearance.min() >= 0.0, (
        f"collision: clearance {clearance.min():.4f} m with obstacle {worst[1]} at "
        f"t = {t[worst[0]]:.2f} s")
    tilt = np.degrees(np.hypot(q[:, 2], q[:, 3]))
    assert tilt.max() <= TILT_LIMIT_DEG, f"tilt {tilt.max():.2f} deg at t = {t[tilt.argmax()]:.2f} s"
    speed = np.hypot(qd[:, 0], qd[:, 1])
    assert speed.max() <= SPEED_LIMIT, (
        f"speed {speed.max():.3f} m/s at t = {t[speed.argmax()]:.2f} s")


def test_overtaken_from_behind_stays_clear(tmp_path):
    scenario, t, q, qd = _run(tmp_path, "safety_overtake")
    _assert_safe(scenario, t, q, qd, scenario.duration)
    # the mover really passes the robot: it starts behind it and ends ahead of it
    c, v, _ = scenario.obstacle_arrays()
    mover_x = c[0, 0] + v[0, 0] * t
    assert mover_x[0] < q[0, 0] and mover_x[-1] > q[-1, 0]


def test_tilted_start_recovers_without_lunging(tmp_path):
    scenario, t, q, qd = _run(tmp_path, "safety_tilted_start")
    assert np.degrees(np.hypot(q[0, 2], q[0, 3])) > 7.9      # starts 8 deg off upright
    _assert_safe(scenario, t, q, qd, scenario.duration)


def test_squeeze_between_two_movers_and_a_static_stays_clear(tmp_path):
    # a campaign run (mix 6) that collides while the constraints hold 0.1 s ahead only (ten
    # equal intervals: -0.099 m): the executed 20 ms go unconstrained. The default short first
    # interval holds them there (docs/SAFETY.md, "The first interval")
    scenario, t, q, qd = _run(tmp_path, "safety_squeeze", "--params", str(SQUEEZE_PLANT))
    _assert_safe(scenario, t, q, qd, scenario.duration)
    goal = np.asarray(scenario.reference.waypoints[-1])
    assert np.hypot(*(q[-1, 0:2] - goal)) <= 0.15        # and it gets through


def test_wedge_into_a_gap_too_narrow_for_the_body_stops_in_front(tmp_path):
    # a campaign run (mix 13): the path crosses a cluster of three static discs whose gaps
    # (0.10-0.20 m) are narrower than the 0.30 m body. Without the governor's closed-gap rule the
    # robot pressed into the 0.10 m gap for 5 s and a whip hit a disc (-0.048 m, docs/SAFETY.md)
    scenario, t, q, qd = _run(tmp_path, "safety_wedge", "--params", str(WEDGE_PLANT))
    _assert_safe(scenario, t, q, qd, scenario.duration)
    cluster = _clearances(scenario, t, q)[:, 0:3]
    # it stays in front of the cluster: within 0.3 m of a disc at the end, never through it
    assert cluster[-1].min() <= 0.3, f"{cluster[-1].min():.3f} m from the cluster at the end"
    goal = np.asarray(scenario.reference.waypoints[-1])
    assert np.hypot(*(q[:, 0:2] - goal).T).min() > 1.0


def test_paper_moving_under_10_percent_plant_mismatch_stays_clear(tmp_path):
    # the whole 15 s: the reference's nominal end is 12 s, but a paced reference ends later
    # when the robot detours (0.17 m short at 12 s with pacing and the mover margin, measured)
    scenario, t, q, qd = _run(tmp_path, "paper_moving", "--params", str(MISMATCH))
    _assert_safe(scenario, t, q, qd, scenario.duration)
    goal = np.asarray(scenario.reference.waypoints[-1])
    assert np.hypot(*(q[-1, 0:2] - goal)) <= 0.1         # it still gets there


def test_paper_moving_under_20_percent_box_corner_mismatch_stays_safe(tmp_path):
    # mass, COM height and inertia +20 %: with d_hat raw, held 0.25 s and no tilt-rate damping the
    # same run fell over at 7.5 s (tests/eso_closed_loop.py, docs/SAFETY.md)
    scenario, t, q, qd = _run(tmp_path, "paper_moving", "--params", str(MISMATCH_BOX_CORNER))
    _assert_safe(scenario, t, q, qd, scenario.duration)
    goal = np.asarray(scenario.reference.waypoints[-1])
    assert np.hypot(*(q[-1, 0:2] - goal)) <= 0.1


@pytest.mark.parametrize("params", [(), ("--params", str(MISMATCH_BOX_CORNER))],
                         ids=["nominal_plant", "plant_20_percent_box_corner"])
def test_blocked_goal_stops_short_and_holds(tmp_path, params):
    # under mismatch too: the hold at rest is the 0.05 m/s criterion of a safe stop
    scenario, t, q, qd = _run(tmp_path, "safety_blocked_goal", *params)
    _assert_safe(scenario, t, q, qd, scenario.duration)
    gap = _clearances(scenario, t, q)[:, 0]             # the disc on the goal
    speed = np.hypot(qd[:, 0], qd[:, 1])
    near = np.flatnonzero(gap <= 0.3)
    assert near.size, f"never came within 0.3 m of the blocking disc (closest {gap.min():.3f} m)"
    t_near = t[near[0]]
    stopped = np.flatnonzero((speed < 0.05) & (t >= t_near))
    assert stopped.size, "never stopped"
    t_stop = t[stopped[0]]
    hold = t >= t_stop + 3.0
    assert t[-1] >= t_stop + 3.5, f"stopped only at {t_stop:.2f} s"
    assert speed[hold].max() < 0.05, f"moving at {speed[hold].max():.3f} m/s while holding"
    assert gap[t >= t_stop].max() <= 0.3
    # no orbiting: the bearing from the disc to the robot does not sweep after arriving
    c, _, _ = scenario.obstacle_arrays()
    bearing = np.degrees(np.arctan2(q[near[0]:, 1] - c[0, 1], q[near[0]:, 0] - c[0, 0]))
    assert np.ptp(np.unwrap(bearing, period=360.0)) < 10.0
