"""``ballbot report BAG --animate``: an animation of one run from its bag.

Each frame, at sim time ``t``, shows in the x-y plane:

* the robot (its ball as a circle, its track so far) and a *tilt arrow*: the body axis
  ``R e_z = (sin phi_y, -sin phi_x cos phi_y, cos phi_x cos phi_y)`` projected on the floor,
  scaled by :data:`TILT_ARROW_GAIN`, so it points where the body leans;
* the obstacles as the obstacle node published them (latest ``ballbot/obstacles`` message at or
  before ``t``; the scenario's analytic motion when the bag holds none) with their predicted
  centres (the ``obstacle_predictions`` strips);
* the controller's predicted path (latest ``ballbot/nmpc/predicted_path``) and the reference.

Frames are subsampled to at most ``max_frames`` over the run (``fps`` frames per second of
sim time when that is fewer), so a 15 s run renders in seconds. A GIF is always written
(matplotlib's PillowWriter); an MP4 too when ffmpeg is on the PATH.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Length of the tilt arrow per unit of the floor projection of the body axis [m]
#: (10 deg of tilt: 0.17 * 4 = 0.7 m).
TILT_ARROW_GAIN = 4.0
#: Radius of the drawn robot when the scenario's robot_radius is 0 (a point robot) [m].
MIN_DRAWN_RADIUS = 0.08


def frame_times(t: np.ndarray, fps: float, max_frames: int) -> np.ndarray:
    """Sim times [s] of the frames: ``fps`` per second of sim time, at most ``max_frames``.

    Parameters
    ----------
    t : (N,) ground-truth times [s], increasing.
    """
    if t.size == 0:
        return np.zeros(0)
    span = float(t[-1] - t[0])
    count = int(np.clip(round(span * fps) + 1, 1, max_frames))
    return np.linspace(float(t[0]), float(t[-1]), count)


def latest_index(stamps_s: np.ndarray, t: float) -> int | None:
    """Index of the last stamp <= ``t`` (None when all are later)."""
    i = int(np.searchsorted(stamps_s, t, side="right")) - 1
    return i if i >= 0 else None


def tilt_arrow(phi_x: float, phi_y: float) -> np.ndarray:
    """(2,) floor projection of the body axis times TILT_ARROW_GAIN [m]."""
    return TILT_ARROW_GAIN * np.array([np.sin(phi_y), -np.sin(phi_x) * np.cos(phi_y)])


def _obstacles_at(published, stamps_s, tracks, t):
    """[(id, centre (2,), radius)] at frame time ``t``."""
    i = latest_index(stamps_s, t) if len(stamps_s) else None
    if i is not None:
        return [(o.id, o.position_at(t * 1e9), o.radius) for o in published[i][1]]
    out = []
    for oid, (ts, centres, radius) in tracks.items():
        k = int(np.clip(np.searchsorted(ts, t), 0, len(ts) - 1))
        out.append((oid, centres[k], radius))
    return out


def render_animation(data, scenario, spec, out_dir: Path, prefix: str = "", fps: float = 10.0,
                     max_frames: int = 150, dpi: int = 72) -> list[str]:
    """Write ``<prefix>animation.gif`` (and ``.mp4`` with ffmpeg) for one robot.

    Parameters
    ----------
    data : ballbot_msgs_py.analysis.run_data.RunData
    scenario : Scenario
    spec : the robot's RobotSpec (namespace, radius, reference)
    out_dir : folder to write into.
    fps, max_frames : frame rate [1/s of sim time and of playback] and frame cap.
    dpi : resolution (the figure is 5.5 in wide, its height follows the scene).

    Returns
    -------
    The paths written.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    from ballbot_msgs_py.analysis.report import obstacle_tracks

    ns = spec.namespace
    truth = data.truth.get(ns)
    if truth is None or truth.t.size < 2:
        return []
    t, p = truth.t, truth.position
    times = frame_times(t, fps, max_frames)
    published = data.obstacles.get(ns, [])
    published_s = np.array([s * 1e-9 for s, _ in published])
    strips = data.obstacle_predictions.get(ns, [])
    strips_s = np.array([s * 1e-9 for s, _ in strips])
    paths = data.predicted_paths.get(ns, [])
    paths_s = np.array([s * 1e-9 for s, _ in paths])
    tracks = obstacle_tracks(data, scenario, ns, t)
    ref = data.plans.get(ns) or spec.reference

    everything = [p[:, :2]] + [c for _, c, _ in tracks.values()]
    lo = np.min([a.min(axis=0) for a in everything], axis=0) - 0.4
    hi = np.max([a.max(axis=0) for a in everything], axis=0) + 0.4
    aspect = float(np.clip((hi[1] - lo[1]) / (hi[0] - lo[0]), 0.4, 2.5))
    fig, ax = plt.subplots(figsize=(5.5, 5.5 * aspect * 0.92 + 0.6))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if ref is not None:
        rp = ref.positions(np.linspace(0.0, float(t[-1]), 300))
        ax.plot(rp[:, 0], rp[:, 1], "k--", lw=0.8, alpha=0.6, label="reference")
    trail, = ax.plot([], [], color="tab:blue", lw=1.5, label="ballbot")
    predicted, = ax.plot([], [], color="tab:green", lw=2.5, marker=".", ms=3, zorder=8,
                         label="predicted path")
    robot = plt.Circle((0, 0), max(spec.radius, MIN_DRAWN_RADIUS), color="tab:blue",
                       alpha=0.5, zorder=6)
    ax.add_patch(robot)
    arrow = ax.annotate("", xy=(0, 0), xytext=(0, 0), zorder=9,
                        arrowprops=dict(arrowstyle="-|>", color="tab:orange", lw=2))
    ax.plot([], [], color="tab:orange", lw=2, label=f"tilt (x{TILT_ARROW_GAIN:g} m/unit)")
    ax.plot([], [], color="tab:red", lw=0.8, ls=":", label="obstacle predictions")
    clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=8)
    ax.legend(loc="lower right", fontsize=6, framealpha=0.6)
    ax.set_title(f"{scenario.name}" + (f" / {ns}" if ns else ""), fontsize=9)
    pool: dict[int, tuple] = {}          # obstacle id -> (circle, prediction line)

    def obstacle_artists(oid):
        if oid not in pool:
            circle = plt.Circle((0, 0), 0.1, color="tab:red", alpha=0.45, zorder=4)
            ax.add_patch(circle)
            line, = ax.plot([], [], color="tab:red", lw=0.8, ls=":", zorder=3)
            pool[oid] = (circle, line)
        return pool[oid]

    def draw(k):
        ti = times[k]
        j = int(np.clip(np.searchsorted(t, ti), 0, len(t) - 1))
        trail.set_data(p[:j + 1, 0], p[:j + 1, 1])
        robot.set_center(p[j, :2])
        arrow.xy = tuple(p[j, :2] + tilt_arrow(p[j, 2], p[j, 3]))
        arrow.set_position(tuple(p[j, :2]))
        tilt = np.degrees(np.arccos(np.clip(np.cos(p[j, 2]) * np.cos(p[j, 3]), -1.0, 1.0)))
        clock.set_text(f"t = {ti:5.2f} s   tilt {tilt:4.1f} deg")
        i = latest_index(paths_s, ti) if paths else None
        xy = paths[i][1] if i is not None else np.zeros((0, 2))
        predicted.set_data(xy[:, 0], xy[:, 1])
        i = latest_index(strips_s, ti) if strips else None
        strip = strips[i][1] if i is not None else {}
        seen = set()
        for oid, centre, radius in _obstacles_at(published, published_s, tracks, ti):
            circle, line = obstacle_artists(oid)
            circle.set_center(centre)
            circle.set_radius(radius)
            circle.set_visible(True)
            pts = strip.get(oid, np.zeros((0, 2)))
            line.set_data(pts[:, 0], pts[:, 1])
            line.set_visible(True)
            seen.add(oid)
        for oid, (circle, line) in pool.items():
            if oid not in seen:
                circle.set_visible(False)
                line.set_visible(False)
        return []

    fig.tight_layout()
    anim = animation.FuncAnimation(fig, draw, frames=len(times), blit=False)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    gif = out_dir / f"{prefix}animation.gif"
    anim.save(gif, writer=animation.PillowWriter(fps=fps), dpi=dpi)
    written.append(str(gif))
    if animation.writers.is_available("ffmpeg"):
        mp4 = out_dir / f"{prefix}animation.mp4"
        anim.save(mp4, writer=animation.FFMpegWriter(fps=fps), dpi=max(dpi, 100))
        written.append(str(mp4))
    plt.close(fig)
    return written
