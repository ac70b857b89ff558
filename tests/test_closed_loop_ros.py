"""The paper's scenarios through ``orchestrate.py run``, nodes as separate processes (slow)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from ballbot_msgs_py.analysis.run_data import read_run
from tests.ros_harness import REPO

pytestmark = [pytest.mark.ros, pytest.mark.slow]
SCENARIOS = REPO / "config" / "scenarios"


def _run(tmp_path, name, *flags, bag=False):
    out = tmp_path / (name + "".join(f.strip("-") for f in flags))
    cmd = [sys.executable, str(REPO / "orchestrate.py"), "run", str(SCENARIOS / f"{name}.yaml"),
           "--out", str(out), *flags]
    if bag:
        cmd += ["--bag", str(out / "bag")]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout + res.stderr
    return json.loads((out / "summary.json").read_text()), out


@pytest.mark.parametrize("name", ["paper_static", "paper_moving"])
def test_paper_scenario_is_safe_and_reaches_the_goal(tmp_path, name):
    summary, _ = _run(tmp_path, name)
    assert summary["status"] == "completed"
    assert summary["sim_time_s"] >= 14.9
    assert summary["collision"] is False and summary["min_clearance_m"] >= 0.0
    assert summary["final_error_m"] <= 0.1
    assert summary["max_tilt_deg"] < 20.0
    # every step of the 750 is in the statuses' step logs, but those after the last status
    # (the orchestrator's status period is 0.2 s: 10 steps)
    assert 740 <= summary["nmpc_solve_ms"]["count"] <= 751
    assert 0.0 < summary["nmpc_solve_ms"]["median"] <= summary["nmpc_solve_ms"]["max"]


def test_without_cbf_paper_static_collides(tmp_path):
    summary, _ = _run(tmp_path, "paper_static", "--no-cbf")
    assert summary["status"] == "completed" and summary["cbf"] is False
    assert summary["collision"] is True and summary["min_clearance_m"] < 0.0


def test_two_lockstep_runs_give_identical_ground_truth(tmp_path):
    runs = []
    for k in range(2):
        _, out = _run(tmp_path / f"run{k}", "paper_moving", bag=True)
        truth = read_run(out / "bag").truth[""]
        runs.append(truth)
    a, b = runs
    assert a.stamps.size > 1400                        # 15 s of ground truth at 100 Hz
    np.testing.assert_array_equal(a.stamps, b.stamps)
    np.testing.assert_array_equal(a.position, b.position)
    np.testing.assert_array_equal(a.velocity, b.velocity)
