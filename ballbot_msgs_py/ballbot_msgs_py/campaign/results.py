"""Per-run rows, ``results.csv`` and ``summary.md``. Pure (numpy + standard library).

A run's row comes from its ``summary.json`` (see :mod:`ballbot_msgs_py.analysis.run_metrics`).
``success`` is: the run completed, no collision, upright (max tilt <= the tilt limit), and either
reached (final error <= the reach tolerance) or, when the goal is blocked, stopped and held.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

COLUMNS = ("run_id", "class", "variant", "seed", "status", "reason", "success", "collision",
           "min_clearance_m", "final_error_m", "max_tilt_deg", "max_speed_m_s",
           "stopped_and_held", "nmpc_solve_p95_ms", "sim_time_s", "wall_time_s", "scenario")
#: Columns that depend on the machine's load (not on the lockstep simulation).
TIMING_COLUMNS = ("nmpc_solve_p95_ms", "wall_time_s")
WORST_RUNS = 10


def _finite(value) -> float | None:
    if value is None or isinstance(value, bool):
        return None
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def success_of(row: Mapping, blocked: bool, reach_tolerance_m: float, tilt_limit_deg: float) -> bool:
    """The success rule of the module docstring for one row."""
    if row.get("status") != "completed" or row.get("collision") is not False:
        return False
    tilt = _finite(row.get("max_tilt_deg"))
    if tilt is None or tilt > tilt_limit_deg:
        return False
    if blocked:
        return row.get("stopped_and_held") is True
    error = _finite(row.get("final_error_m"))
    return error is not None and error <= reach_tolerance_m


def row_from_summary(task, status: str, reason: str, summary: Mapping | None,
                     wall_time_s: float) -> dict:
    """The results.csv row of one run (``task``: a :class:`.runner.RunTask`)."""
    s = summary or {}
    solve = s.get("nmpc_solve_ms") or {}
    reason = " / ".join(line.strip() for line in reason.splitlines() if line.strip())
    row = {"run_id": task.run_id, "class": task.class_name, "variant": task.variant,
           "seed": task.seed, "status": status, "reason": reason[:300],
           # a run that never simulated has no collision figure (not "no collision")
           "collision": s.get("collision") if _finite(s.get("sim_time_s")) else None,
           "min_clearance_m": _finite(s.get("min_clearance_m")),
           "final_error_m": _finite(s.get("final_error_m")),
           "max_tilt_deg": _finite(s.get("max_tilt_deg")),
           "max_speed_m_s": _finite(s.get("max_speed_m_s")),
           "stopped_and_held": s.get("stopped_and_held"),
           "nmpc_solve_p95_ms": _finite(solve.get("p95")),
           "sim_time_s": _finite(s.get("sim_time_s")) or None,
           "wall_time_s": round(float(wall_time_s), 3),
           "scenario": f"runs/{task.run_id}/scenario.yaml"}
    row["success"] = success_of(row, task.blocked, task.reach_tolerance_m, task.tilt_limit_deg)
    return row


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def csv_text(rows: Iterable[Mapping]) -> str:
    """results.csv content: :data:`COLUMNS`, one line per row, in the given order."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(COLUMNS)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in COLUMNS])
    return buffer.getvalue()


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file, so a reader never sees half of it."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def load_results(out_dir: Path, run_ids: Sequence[str]) -> dict[str, dict]:
    """The finished results (``runs/ID/result.json``) among ``run_ids``; unreadable ones skipped."""
    found = {}
    for run_id in run_ids:
        path = Path(out_dir) / "runs" / run_id / "result.json"
        try:
            result = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(result, dict) and isinstance(result.get("row"), dict):
            found[run_id] = result
    return found


def _pct(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}f}"


def group_stats(rows: Sequence[Mapping], speed_limit: float = math.inf) -> dict:
    """Counts and distributions of one group of rows (``speed_limit`` [m/s]: runs above it are
    counted as ``too_fast``)."""
    clear = [r["min_clearance_m"] for r in rows if _finite(r.get("min_clearance_m")) is not None]
    tilt = [r["max_tilt_deg"] for r in rows if _finite(r.get("max_tilt_deg")) is not None]
    speed = [r["max_speed_m_s"] for r in rows if _finite(r.get("max_speed_m_s")) is not None]
    blocked = [r for r in rows if r.get("stopped_and_held") is not None]
    return {"runs": len(rows), "completed": sum(r.get("status") == "completed" for r in rows),
            "success": sum(bool(r.get("success")) for r in rows),
            "collisions": sum(r.get("collision") is True for r in rows),
            "clearance_p5": _pct(clear, 5), "clearance_median": _pct(clear, 50),
            "max_tilt": max(tilt) if tilt else None, "max_speed": max(speed) if speed else None,
            "too_fast": sum(v > speed_limit for v in speed),
            "held": sum(r.get("stopped_and_held") is True for r in blocked),
            "blocked": len(blocked)}


def summary_markdown(rows: Sequence[Mapping], title: str, notes: Sequence[str] = (),
                     plots: Sequence[str] = (), speed_limit: float = 1.0) -> str:
    """summary.md: a table per class x variant, totals per variant, the worst runs.

    ``speed_limit`` [m/s]: the column "> speed limit" counts the runs whose ground-truth speed
    exceeded it at any time."""
    lines = [f"# Campaign {title}", ""]
    lines += [f"- {n}" for n in notes]
    lines += ["", "Success = completed, no collision, upright, and reached (or, for a blocked "
              "goal, stopped and held).", ""]
    header = ("| class | variant | runs | completed | success | collisions | clearance p5 [m] "
              f"| clearance median [m] | max tilt [deg] | max speed [m/s] "
              f"| > {speed_limit:g} m/s | stopped & held |")
    lines += [header, "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    classes = list(dict.fromkeys(r["class"] for r in rows))
    variants = list(dict.fromkeys(r["variant"] for r in rows))

    def line(label_a, label_b, group):
        st = group_stats(group, speed_limit)
        rate = f"{st['success']}/{st['runs']} ({100.0 * st['success'] / st['runs']:.0f} %)"
        held = f"{st['held']}/{st['blocked']}" if st["blocked"] else "-"
        return (f"| {label_a} | {label_b} | {st['runs']} | {st['completed']} | {rate} | "
                f"{st['collisions']} | {_fmt(st['clearance_p5'])} | "
                f"{_fmt(st['clearance_median'])} | {_fmt(st['max_tilt'], 1)} | "
                f"{_fmt(st['max_speed'], 2)} | {st['too_fast']} | {held} |")

    for cls in classes:
        for variant in variants:
            group = [r for r in rows if r["class"] == cls and r["variant"] == variant]
            if group:
                lines.append(line(cls, variant, group))
    for variant in variants:
        group = [r for r in rows if r["variant"] == variant]
        lines.append(line("**all**", variant, group))
    lines += ["", "## Worst runs", "",
              "Not completed first, then the smallest clearance. Redo one with "
              "`ballbot run RUN_DIR/scenario.yaml --params RUN_DIR/params.yaml` "
              "(the exact command is in RUN_DIR/result.json).", "",
              "| run | class | variant | status | success | min clearance [m] | max tilt [deg] "
              "| scenario | reason |", "|---|---|---|---|---|---:|---:|---|---|"]

    def badness(r):
        c = _finite(r.get("min_clearance_m"))
        return (r.get("status") == "completed", bool(r.get("success")),
                c if c is not None else math.inf)

    for r in sorted(rows, key=badness)[:WORST_RUNS]:
        lines.append(f"| {r['run_id']} | {r['class']} | {r['variant']} | {r['status']} | "
                     f"{'yes' if r.get('success') else 'no'} | "
                     f"{_fmt(_finite(r.get('min_clearance_m')))} | "
                     f"{_fmt(_finite(r.get('max_tilt_deg')), 1)} | [{r['scenario']}]"
                     f"({r['scenario']}) | {r.get('reason') or ''} |")
    if plots:
        lines += ["", "## Plots", ""] + [f"![{p}]({p})" for p in plots]
    return "\n".join(lines) + "\n"
