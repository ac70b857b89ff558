"""``orchestrate.py report``: the paper's figures (Figs. 4-13 and more) and metrics from a bag.

Figures (PNG, matplotlib Agg), per robot (file names get ``<namespace>_`` with several robots):

``trajectory.png``   x-y path, reference, obstacles (moving ones at a few instants)
``xy_time.png``      x(t) and y(t) against the reference
``cbf.png``          h_i(t) = ||p(t) - O_i(t)||^2 - (r_i + robot_radius)^2 per obstacle
``euler.png``        phi_x, phi_y, phi_z: ground truth against the ESO estimate
``torques.png``      wheel torques: applied (ground truth) and commanded
``solve_time.png``   NMPC solve time per control step
``animation.gif``    with ``--animate``: the run as an animation (see ``analysis.animation``)

Scenario obstacles are drawn at their analytic positions; other obstacles the obstacle node
published (tracked robots) come from the recorded ``ballbot/obstacles`` messages. ``summary.json`` has the keys of ``orchestrate.py run``'s.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ballbot_msgs_py.errors import BallbotError

#: Moving obstacles drawn as snapshots in trajectory.png: the ones that came closest.
LABELLED_APPROACHES = 4
#: Obstacles named in cbf.png's legend: the lowest minimum h.
CBF_LEGEND_ENTRIES = 6


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def obstacle_tracks(data, scenario, ns: str, t_truth: np.ndarray):
    """{id: (stamps_s (K,), centres (K, 2), radius)} of every obstacle.

    Scenario obstacles (ids 0..M-1) at their analytic position on the ground-truth stamps (a
    bag may lack the first obstacle messages, and they carry noise when it is on); anything else
    the obstacle node published (tracked robots) from the recorded markers.
    """
    t = t_truth if t_truth.size else np.array([0.0, scenario.duration])
    out = {i: (t, np.asarray(o.position) + np.outer(t, o.velocity), o.radius)
           for i, o in enumerate(scenario.obstacles)}
    tracks: dict[int, list] = {}
    for stamp, obs in data.obstacles.get(ns, []):
        for ob in obs:
            if ob.id not in out:
                tracks.setdefault(ob.id, []).append((stamp * 1e-9, ob.position[0],
                                                     ob.position[1], ob.radius))
    for oid, rows in tracks.items():
        a = np.asarray(sorted(rows))
        out[oid] = (a[:, 0], a[:, 1:3], float(a[-1, 3]))
    return out


def _at(times: np.ndarray, values: np.ndarray, t: float) -> np.ndarray:
    i = int(np.clip(np.searchsorted(times, t), 0, len(times) - 1))
    return values[i]


def _moving(centres: np.ndarray) -> bool:
    return len(centres) > 1 and float(np.ptp(centres, axis=0).max()) > 1e-6


def closest_approaches(truth, tracks, robot_radius: float = 0.0) -> list[tuple[float, float, int]]:
    """Each moving obstacle's closest approach to the robot, closest first.

    Returns
    -------
    list of ``(clearance [m], instant [s], obstacle id)``: clearance = centre distance minus
    both radii, at the obstacle stamp where it is smallest (robot position interpolated).
    """
    out = []
    t = truth.t
    if t.size < 2:
        return out
    for oid, (ts, centres, radius) in tracks.items():
        if not _moving(centres):
            continue
        px = np.interp(ts, t, truth.position[:, 0])
        py = np.interp(ts, t, truth.position[:, 1])
        gap = np.hypot(px - centres[:, 0], py - centres[:, 1]) - radius - robot_radius
        k = int(np.argmin(gap))
        out.append((float(gap[k]), float(ts[k]), oid))
    return sorted(out)


def _label_offset(ax, robot_xy, obstacle_xy, placed: list) -> tuple[float, float]:
    """Label offset [points]: from the robot away through the obstacle (labels sit outside
    the path), turned or pushed further until it is clear of the labels already ``placed``
    (their positions in points, appended to)."""
    d = np.asarray(obstacle_xy, float) - np.asarray(robot_xy, float)
    n = float(np.hypot(*d))
    base = np.arctan2(d[1], d[0]) if n > 1e-9 else 0.0
    to_points = 72.0 / ax.figure.dpi
    anchor = ax.transData.transform(np.asarray(obstacle_xy, float)) * to_points
    candidates = [(length, base + turn) for length in (30.0, 50.0, 70.0)
                  for turn in np.radians((0, 35, -35, 70, -70, 180))]
    for length, angle in candidates:
        offset = np.array([np.cos(angle), np.sin(angle)]) * length
        spot = anchor + offset
        if all(abs(spot[0] - q[0]) > 45.0 or abs(spot[1] - q[1]) > 22.0 for q in placed):
            break
    placed.append(spot)
    return float(offset[0]), float(offset[1])


def fig_trajectory(plt, path, scenario, truth, ref, tracks, robot_radius, title):
    fig, ax = plt.subplots(figsize=(6.5, 6.0))
    draw_trajectory(plt, ax, scenario, truth, ref, tracks, robot_radius, title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def draw_trajectory(plt, ax, scenario, truth, ref, tracks, robot_radius, title) -> None:
    """x-y picture; only the ``LABELLED_APPROACHES`` closest approaches of moving obstacles are
    drawn as snapshots (robot and obstacle at that instant, same colour, labelled), the other
    movers only as thin tracks, so the picture stays legible with tens of movers."""
    t = truth.t
    t_end = float(t[-1]) if t.size else scenario.duration
    approaches = closest_approaches(truth, tracks, robot_radius)
    shown = sorted(approaches[:LABELLED_APPROACHES], key=lambda a: a[1])   # in time order
    cmap = plt.get_cmap("viridis")
    colour = {oid: cmap(k / max(len(shown) - 1, 1)) for k, (_, _, oid) in enumerate(shown)}
    crowd = len(tracks) > 12
    for oid, (ts, centres, radius) in tracks.items():
        if not _moving(centres):
            ax.add_patch(plt.Circle(centres[0], radius, color="tab:red", alpha=0.35))
            ax.add_patch(plt.Circle(centres[0], radius + robot_radius, fill=False,
                                    color="tab:red", ls=":"))
            if not crowd:
                ax.annotate(f"O{oid}", centres[0], ha="center", va="center", fontsize=8)
            continue
        ax.plot(centres[:, 0], centres[:, 1], color="tab:red", lw=0.6, ls="--",
                alpha=0.6 if oid in colour else 0.25)
        ax.plot(*centres[-1], ">", color="tab:red", ms=3, alpha=0.4)    # where it went
    if ref is not None:
        rt = np.linspace(0.0, t_end, 400)
        rp = ref.positions(rt)
        ax.plot(rp[:, 0], rp[:, 1], "k--", lw=1.2, label="reference", zorder=5)
    if t.size:
        p = truth.position
        ax.plot(p[:, 0], p[:, 1], color="tab:blue", lw=1.8, label="ballbot (ground truth)")
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.apply_aspect()          # so transData (label placement) is the final one
        placed: list = []
        for clearance, ti, oid in shown:
            ts, centres, radius = tracks[oid]
            c, r_xy = _at(ts, centres, ti), _at(t, p[:, :2], ti)
            ax.add_patch(plt.Circle(c, radius, color=colour[oid], alpha=0.55, zorder=6))
            ax.plot(*r_xy, "o", color=colour[oid], ms=6, mec="k", zorder=7)
            ax.annotate(f"O{oid} {ti:.1f}s\n{clearance:+.2f} m", c,
                        xytext=_label_offset(ax, r_xy, c, placed), textcoords="offset points",
                        ha="center", va="center", fontsize=7, zorder=8,
                        arrowprops=dict(arrowstyle="-", lw=0.5, color="0.3"))
        ax.plot(*p[0, :2], "ks", ms=6, label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    movers = len(approaches)
    note = ""
    if movers:
        ax.plot([], [], color="tab:red", lw=0.6, ls="--", marker=">", ms=3,
                label="moving obstacles (track, end)")
        note = (f"  ({len(shown)} closest of {movers} movers at their closest approach; "
                "label: id, instant, clearance)")
    ax.set_title(title + note, fontsize=8)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)


def fig_xy_time(plt, path, truth, ref, title):
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    t = truth.t
    for k, (ax, name) in enumerate(zip(axes, ("x", "y"))):
        if ref is not None and t.size:
            ax.plot(t, ref.positions(t)[:, k], "k--", label=f"{name} reference")
        if t.size:
            ax.plot(t, truth.position[:, k], color="tab:blue", label=f"{name} ground truth")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def cbf_values(truth, tracks, robot_radius):
    """{id: (t (K,), h (K,))}: h = ||p - O||^2 - (r + robot_radius)^2 at the obstacle stamps."""
    out = {}
    t = truth.t
    if not t.size:
        return out
    for oid, (ts, centres, radius) in tracks.items():
        px = np.interp(ts, t, truth.position[:, 0])
        py = np.interp(ts, t, truth.position[:, 1])
        inside = (ts >= t[0]) & (ts <= t[-1])
        h = (px - centres[:, 0]) ** 2 + (py - centres[:, 1]) ** 2 - (radius + robot_radius) ** 2
        out[oid] = (ts[inside], h[inside])
    return out


def fig_cbf(plt, path, values, title):
    fig, ax = plt.subplots(figsize=(7, 3.8))
    lowest = sorted((float(h.min()), oid) for oid, (_, h) in values.items() if h.size)
    named = {oid for _, oid in lowest[:CBF_LEGEND_ENTRIES]}
    for oid, (ts, h) in sorted(values.items()):
        if oid in named:
            ax.plot(ts, h, label=f"h_{oid} (min {h.min():.3f})", zorder=3)
        else:        # the others in grey: a crowd of 40 colours is no legend
            ax.plot(ts, h, color="0.6", lw=0.6, alpha=0.6)
    ax.axhline(0.0, color="k", lw=1.0)
    ax.set_yscale("symlog", linthresh=0.05)     # resolves the approach to h = 0
    ax.set_xlabel("t [s]")
    ax.set_ylabel("h [m^2] (symlog)")
    ax.set_title(title + ": CBF per obstacle (safe when h >= 0)", fontsize=9)
    ax.grid(alpha=0.3)
    if named:
        ax.legend(fontsize=8, ncol=2, title=(f"lowest {len(named)} of {len(values)}"
                                             if len(values) > len(named) else None),
                  title_fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_euler(plt, path, truth, est, title):
    fig, axes = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
    for k, (ax, name) in enumerate(zip(axes, ("phi_x", "phi_y", "phi_z"))):
        if truth.t.size:
            ax.plot(truth.t, np.degrees(truth.position[:, 2 + k]), color="tab:blue",
                    label=f"{name} true")
        if est is not None and est.t.size:
            ax.plot(est.t, np.degrees(est.position[:, 2 + k]), color="tab:orange", ls="--",
                    lw=1.0, label=f"{name} ESO")
        ax.set_ylabel(f"{name} [deg]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title + ": Euler angles, ground truth vs ESO", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_torques(plt, path, wheels, cmd, title):
    """Applied wheel torques (``joint_states`` effort) and the commanded ones."""
    fig, ax = plt.subplots(figsize=(7, 3.8))
    colors = ("tab:blue", "tab:orange", "tab:green")
    if wheels.t.size and wheels.effort.shape[1] == 3:
        for k in range(3):
            ax.plot(wheels.t, wheels.effort[:, k], color=colors[k], lw=1.2,
                    label=f"tau_{k + 1} applied")
    if cmd is not None and cmd.t.size and cmd.effort.shape[1] == 3:
        for k in range(3):
            ax.step(cmd.t, cmd.effort[:, k], where="post", color=colors[k], lw=0.6, ls=":",
                    label=f"tau_{k + 1} commanded")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("torque [N m]")
    ax.set_title(title + ": wheel torques", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def solve_series(diagnostics, namespace: str = ""):
    """(t (K,), solve_ms (K,)) of the controller statuses (of ``namespace`` when it has one)."""
    from ballbot_msgs_py.analysis.run_metrics import step_samples
    rows = {}
    for stamp, name, values in diagnostics:
        low = name.lower()
        if "nmpc" not in low or (namespace and namespace.strip("/") not in name):
            continue
        for step, solve_ms, _ in step_samples(stamp, values):
            rows.setdefault(step, solve_ms)
    if not rows:
        return np.zeros(0), np.zeros(0)
    s = np.array(sorted(rows))
    return s * 1e-9, np.array([rows[k] for k in sorted(rows)])


def fig_solve(plt, path, t, ms, title):
    fig, ax = plt.subplots(figsize=(7, 3.5))
    if ms.size:
        ax.plot(t, ms, ".", ms=2.5, color="tab:purple", label="solve time")
        for q, ls in ((50, "-"), (95, "--")):
            ax.axhline(np.percentile(ms, q), color="k", ls=ls, lw=0.8,
                       label=f"p{q} {np.percentile(ms, q):.2f} ms")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no solve times in /diagnostics", ha="center", transform=ax.transAxes)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("solve time [ms]")
    ax.set_title(title + ": NMPC solve time", fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def make_report(bag: str, scenario_path: str | None, out: str, animate: bool = False,
                max_frames: int = 150) -> dict:
    """Write the figures and ``summary.json`` of one bag into ``out``; return the summary.

    With ``animate``, also ``animation.gif`` (and ``.mp4`` with ffmpeg) per robot, of at most
    ``max_frames`` frames (:mod:`ballbot_msgs_py.analysis.animation`).
    """
    from ballbot_msgs_py.analysis.run_data import Series, load_run_scenario, read_run
    from ballbot_msgs_py.analysis.run_metrics import build_summary

    data = read_run(bag)
    scenario = load_run_scenario(data, scenario_path)
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    plt = _plt()
    empty = Series(np.zeros(0, np.int64), np.zeros((0, 5)), np.zeros((0, 5)), np.zeros((0, 3)))
    files = []
    for spec in scenario.robot_specs:
        ns = spec.namespace
        prefix = f"{ns.strip('/')}_" if len(scenario.robot_specs) > 1 else ""
        title = f"{scenario.name}" + (f" / {ns}" if ns else "")
        truth = data.truth.get(ns, empty)
        ref = data.plans.get(ns) or spec.reference
        tracks = obstacle_tracks(data, scenario, ns, truth.t)
        figs = {
            "trajectory": lambda p: fig_trajectory(plt, p, scenario, truth, ref, tracks,
                                                   spec.radius, title),
            "xy_time": lambda p: fig_xy_time(plt, p, truth, ref, title),
            "cbf": lambda p: fig_cbf(plt, p, cbf_values(truth, tracks, spec.radius), title),
            "euler": lambda p: fig_euler(plt, p, truth, data.estimate.get(ns), title),
            "torques": lambda p: fig_torques(plt, p, data.wheels.get(ns, empty),
                                             data.commands.get(ns), title),
            "solve_time": lambda p: fig_solve(plt, p, *solve_series(data.diagnostics, ns),
                                              title),
        }
        for name, draw in figs.items():
            path = out_dir / f"{prefix}{name}.png"
            draw(path)
            files.append(str(path))
        if animate:
            from ballbot_msgs_py.analysis.animation import render_animation
            files += render_animation(data, scenario, spec, out_dir, prefix,
                                      max_frames=max_frames)
    summary = build_summary(
        scenario, {ns: s.as_tuple() for ns, s in data.truth.items()},
        {ns: s.as_tuple() for ns, s in data.estimate.items()}, data.diagnostics,
        data.wall_time_s, references=data.plans, sim_span_s=data.sim_span_s)
    summary["figures"] = files
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main_report(bag: str, scenario_path: str | None, out: str, animate: bool = False,
                max_frames: int = 150) -> int:
    """CLI entry: one line and exit 2 on an unreadable bag or scenario."""
    if max_frames < 1:
        print(f"orchestrate.py report: error: --frames: must be >= 1, got {max_frames}",
              file=sys.stderr)
        return 2
    try:
        summary = make_report(bag, scenario_path, out, animate=animate, max_frames=max_frames)
    except BallbotError as exc:
        print(f"orchestrate.py report: error: {exc}", file=sys.stderr)
        return 2
    files = summary["figures"]
    pictures = sum(f.endswith(".png") for f in files)
    movies = len(files) - pictures
    print(f"report: {pictures} figures, {f'{movies} animations, ' if movies else ''}"
          f"summary.json in {out}")
    return 0
