"""``orchestrate.py demo`` (``make demo``): the paper's section 4, reproduced from a clean clone.

Runs, each as ``orchestrate.py run`` in its own process, in lockstep with a bag:

* ``paper_static``        -- sec. 4.1, two static obstacles
* ``paper_moving``        -- sec. 4.2, two moving obstacles
* ``paper_static_no_cbf`` -- the ablation: the same without the CBF (it should collide)

then ``report`` on every bag, and writes ``OUT/summary.md`` (a markdown table of the three
summaries) and ``OUT/summary.json``. Layout: ``OUT/<run>/{bag/, figures/, summary.json, logs/}``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

from ballbot_msgs_py.resources import scenarios_dir

SCENARIOS = scenarios_dir()
FRONT_DOOR = [sys.executable, "-m", "ballbot_msgs_py.orchestrator.main"]
RUNS = (("paper_static", "paper_static.yaml", []),
        ("paper_moving", "paper_moving.yaml", []),
        ("paper_static_no_cbf", "paper_static.yaml", ["--no-cbf"]))

COLUMNS = (("collision", "collision", None), ("min clearance [m]", "min_clearance_m", 3),
           ("final error [m]", "final_error_m", 3), ("tracking RMSE [m]", "tracking_rmse_m", 3),
           ("max tilt [deg]", "max_tilt_deg", 2), ("ESO RMSE angles [deg]", "eso_angles", 3),
           ("ESO RMSE rates [deg/s]", "eso_rates", 3), ("solve median [ms]", "solve_median", 2),
           ("solve p95 [ms]", "solve_p95", 2), ("solve max [ms]", "solve_max", 2),
           ("fallbacks", "solver_fallbacks", None), ("sim time [s]", "sim_time_s", 2),
           ("wall time [s]", "wall_time_s", 1), ("RTF", "real_time_factor", 2))


def _flat(summary: dict) -> dict:
    flat = dict(summary)
    eso = summary.get("eso_rmse") or {}
    solve = summary.get("nmpc_solve_ms") or {}
    flat.update(eso_angles=eso.get("angles_deg"), eso_rates=eso.get("rates_deg_s"),
                solve_median=solve.get("median"), solve_p95=solve.get("p95"),
                solve_max=solve.get("max"))
    return flat


def _cell(value, digits) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "**yes**" if value else "no"
    if digits is not None and isinstance(value, (int, float)):
        return f"{value:.{digits}f}"
    return str(value)


def markdown_table(summaries: dict[str, dict]) -> str:
    """One column per run, one row per metric."""
    names = list(summaries)
    lines = ["| metric | " + " | ".join(f"`{n}`" for n in names) + " |",
             "|---|" + "---|" * len(names)]
    flats = {n: _flat(s) for n, s in summaries.items()}
    for label, key, digits in COLUMNS:
        lines.append(f"| {label} | " + " | ".join(_cell(flats[n].get(key), digits)
                                                  for n in names) + " |")
    return "\n".join(lines) + "\n"


def main_demo(out: str = "out", domain_id: int | None = None) -> int:
    """Run the three runs and their reports; return 0 when all completed."""
    out_dir = Path(out).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    summaries: dict[str, dict] = {}
    failures = []
    for name, scenario, flags in RUNS:
        run_dir = out_dir / name
        for sub in ("bag", "figures", "logs"):
            shutil.rmtree(run_dir / sub, ignore_errors=True)
        (run_dir / "summary.json").unlink(missing_ok=True)
        cmd = [*FRONT_DOOR, "run", str(SCENARIOS / scenario),
               "--bag", str(run_dir / "bag"), "--out", str(run_dir), *flags]
        if domain_id is not None:
            cmd += ["--domain-id", str(domain_id)]
        print(f"demo: {name}: {' '.join(cmd[1:])}", flush=True)
        code = subprocess.call(cmd)
        if code != 0:
            failures.append(f"{name}: run exited with code {code}")
            continue
        code = subprocess.call([*FRONT_DOOR, "report",
                                str(run_dir / "bag"), "--out", str(run_dir / "figures")])
        if code != 0:
            failures.append(f"{name}: report exited with code {code}")
        summaries[name] = json.loads((run_dir / "summary.json").read_text())
    table = markdown_table(summaries) if summaries else "no run completed\n"
    (out_dir / "summary.md").write_text(
        "# Demo: the paper's section 4 (lockstep)\n\nCommand: `make demo` "
        "(`python orchestrate.py demo --out out`)\n\n" + table)
    (out_dir / "summary.json").write_text(json.dumps(summaries, indent=2) + "\n")
    print("\n" + table)
    for name in summaries:
        print(f"demo: {name}: bag {out_dir / name / 'bag'}, figures {out_dir / name / 'figures'}")
    print(f"demo: table {out_dir / 'summary.md'}")
    for failure in failures:
        print(f"demo: error: {failure}", file=sys.stderr)
    return 1 if failures else 0
