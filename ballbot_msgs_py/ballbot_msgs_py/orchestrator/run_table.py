"""The end-of-run table of ``orchestrate.py run``: one line per figure of ``summary.json``.

Pure (standard library).
"""

from __future__ import annotations

__all__ = ["format_table"]


def _fmt(value, unit="") -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.3f}{unit}"
    return f"{value}{unit}"


def format_table(summary: dict) -> str:
    """The compact end-of-run table."""
    solve = summary.get("nmpc_solve_ms") or {}
    prepare = summary.get("nmpc_prepare_ms") or {}
    eso = summary.get("eso_rmse") or {}
    rows = [
        ("scenario", summary["scenario"]), ("status", summary.get("status", "")),
        ("sim / wall time", f"{_fmt(summary['sim_time_s'], ' s')} / "
                            f"{_fmt(summary['wall_time_s'], ' s')} "
                            f"(RTF {_fmt(summary['real_time_factor'])})"),
        ("min clearance", _fmt(summary["min_clearance_m"], " m")),
        ("collision", _fmt(summary["collision"])),
        ("final error", _fmt(summary["final_error_m"], " m")),
        ("tracking RMSE", _fmt(summary["tracking_rmse_m"], " m")),
        ("max tilt", _fmt(summary["max_tilt_deg"], " deg")),
        ("ESO RMSE", f"{_fmt(eso.get('angles_deg'), ' deg')}, "
                     f"{_fmt(eso.get('rates_deg_s'), ' deg/s')}"),
        ("NMPC solve", f"median {_fmt(solve.get('median'))} / p95 {_fmt(solve.get('p95'))} / "
                       f"max {_fmt(solve.get('max'))} ms"
                       + (f" (hpipm {summary['nmpc_qp_binding']})"
                          if summary.get("nmpc_qp_binding") in ("direct", "casadi") else "")),
        ("NMPC prepared ahead", f"{_fmt(summary.get('nmpc_prepared_share'))} of the steps, "
                                f"preparation median {_fmt(prepare.get('median'))} ms"),
        ("fallbacks / deadline misses", f"{_fmt(summary['solver_fallbacks'])} / "
                                        f"{_fmt(summary['deadline_misses'])}"),
    ]
    policies = sorted(set((summary.get("scheduling") or {}).values()))
    if policies:
        rows.append(("control chain scheduling", ", ".join(policies)))
    extra = [(f"{name} clearance / final error", f"{_fmt(robot['min_clearance_m'], ' m')} / "
                                                   f"{_fmt(robot['final_error_m'], ' m')}")
             for name, robot in (summary.get("robots") or {}).items()]
    extra += [(f"{' / '.join(pair['robots'])} distance",
               f"min {_fmt(pair['min_distance_m'], ' m')} at {_fmt(pair['at_s'], ' s')}"
               f" (sum of radii {_fmt(pair['sum_of_radii_m'], ' m')})")
              for pair in summary.get("robot_pairs") or ()]
    rows[5:5] = extra
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)
