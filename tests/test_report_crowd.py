"""Figures that stay readable in a crowd: the trajectory figure labels only the closest
approaches (checked on 40 synthetic movers), and a real 15-mover run's bag renders the report
and the ``--animate`` animation."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from ballbot_msgs_py.analysis import animation, report
from ballbot_msgs_py.analysis.run_data import Series
from ballbot_msgs_py.scenario import load_scenario
from tests.ros_harness import REPO

SCENARIO = REPO / "config" / "scenarios" / "movers_15.yaml"


def _straight_run(duration: float = 10.0, rate: float = 100.0) -> Series:
    """The robot along x at 1 m/s, upright."""
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    q = np.zeros((t.size, 5))
    q[:, 0] = t
    return Series((t * 1e9).astype(np.int64), q, np.zeros_like(q), np.zeros((t.size, 3)))


def test_forty_movers_only_the_closest_approaches_are_labelled():
    # Mover i crosses x_i at t = x_i, offset d_i sideways and moving +0.2 m/s in y: its closest
    # approach is 0.98 d_i - 0.1 (radius 0.1), so the order of d_i is the order of approaches.
    plt = report._plt()
    truth = _straight_run()
    rng = np.random.default_rng(3)
    ids = rng.permutation(40) + 100
    offsets = 0.3 + 0.05 * np.arange(40)
    ts = truth.t
    tracks = {}
    for oid, d, x in zip(ids, offsets, rng.uniform(1.0, 9.0, 40)):
        tracks[int(oid)] = (ts, np.stack([np.full_like(ts, x), d + 0.2 * (ts - x)], axis=1), 0.1)
    approaches = report.closest_approaches(truth, tracks)
    assert [a[2] for a in approaches[:4]] == [int(i) for i in ids[:4]]
    assert approaches[0][0] == pytest.approx(0.3 / np.sqrt(1.04) - 0.1, abs=2e-3)
    fig, ax = plt.subplots()
    scenario = load_scenario(SCENARIO)
    report.draw_trajectory(plt, ax, scenario, truth, None, tracks, 0.0, "crowd")
    labels = [t.get_text() for t in ax.texts]
    assert len(labels) == report.LABELLED_APPROACHES
    named = {int(re.match(r"O(\d+) ", text).group(1)) for text in labels}
    assert named == {int(i) for i in ids[:report.LABELLED_APPROACHES]}
    # one filled snapshot circle per labelled approach; the 36 others are tracks only
    filled = [p for p in ax.patches if getattr(p, "get_fill", lambda: False)()]
    assert len(filled) == report.LABELLED_APPROACHES
    plt.close(fig)


def test_frame_times_are_capped_and_cover_the_run():
    t = np.linspace(0.0, 15.0, 1501)
    f = animation.frame_times(t, fps=10.0, max_frames=150)
    assert f.size == 150 and f[0] == 0.0 and f[-1] == 15.0
    assert animation.frame_times(t[:101], fps=10.0, max_frames=150).size == 11
    assert animation.latest_index(np.array([0.0, 0.5, 1.0]), 0.7) == 1
    assert animation.latest_index(np.array([0.5]), 0.1) is None
    # leaning forward in +x (phi_y > 0) points the arrow to +x; phi_x > 0 leans towards -y
    np.testing.assert_allclose(animation.tilt_arrow(0.0, 0.1),
                               [animation.TILT_ARROW_GAIN * np.sin(0.1), 0.0])
    assert animation.tilt_arrow(0.1, 0.0)[1] < 0


@pytest.mark.ros
@pytest.mark.slow
def test_fifteen_movers_run_renders_the_report_and_the_animation(tmp_path):
    from PIL import Image

    bag, out = tmp_path / "bag", tmp_path / "report"
    run = subprocess.run([sys.executable, str(REPO / "orchestrate.py"), "run", str(SCENARIO),
                          "--bag", str(bag), "--out", str(tmp_path / "run"), "--quiet"],
                         cwd=REPO, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    res = subprocess.run([sys.executable, str(REPO / "orchestrate.py"), "report", str(bag),
                          "--out", str(out), "--animate", "--frames", "60"],
                         cwd=REPO, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "movers_15"
    for name in ("trajectory", "cbf", "euler", "torques", "solve_time", "xy_time"):
        assert (out / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    gif = Image.open(out / "animation.gif")
    assert gif.n_frames == 60
    # the robot moves: the first and last frames differ; the obstacles are drawn (red pixels)
    frames = []
    for k in (0, gif.n_frames - 1):
        gif.seek(k)
        frames.append(np.asarray(gif.convert("RGB"), dtype=int))
    assert np.abs(frames[0] - frames[1]).sum() > 0
    red = (frames[0][..., 0] > 200) & (frames[0][..., 1] < 170) & (frames[0][..., 2] < 170)
    assert red.sum() > 200
