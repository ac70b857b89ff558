"""Soak benchmark: a long ``--realtime`` run with the recorder on.

``run(quick=False)`` runs ``orchestrate.py run`` on paper_moving for 600 s of sim time in real
time (``quick``: 30 s) with ``--bag``, samples the resident set size (VmRSS, /proc) of every node
process and of the recorder shortly after the start and just before the end, and reads the
deadline misses and fallbacks from ``summary.json``. Figures: RSS growth per process [%],
deadline misses, solver fallbacks, bag message count. Not part of ``make test`` (``make soak``).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SCENARIO = REPO / "config" / "scenarios" / "paper_moving.yaml"
WATCH = {"sim_node": "ballbot_sim.sim_node", "eso_node": "ballbot_control.eso_node",
         "nmpc_node": "ballbot_control.nmpc_node",
         "obstacles_node": "ballbot_obstacles.obstacles_node", "recorder": "record"}


def _rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _children(root: int) -> dict[str, int]:
    """{name: pid} of the run's node processes (descendants of the orchestrator)."""
    out: dict[str, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
            env = (entry / "environ").read_bytes()
        except OSError:
            continue
        if f"BALLBOT_SOAK={root}".encode() not in env:
            continue
        for name, marker in WATCH.items():
            if marker.encode() in cmd:
                out[name] = int(entry.name)
    return out


def run(quick: bool = False) -> dict:
    duration = 30.0 if quick else 600.0
    work = Path(tempfile.mkdtemp(prefix="ballbot_soak_"))
    env = dict(os.environ, BALLBOT_SOAK=str(os.getpid()))
    cmd = [sys.executable, str(REPO / "orchestrate.py"), "run", str(SCENARIO), "--realtime",
           "--duration", str(duration), "--bag", str(work / "bag"), "--out", str(work / "out"),
           "--quiet"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    start_rss: dict[str, int] = {}
    end_rss: dict[str, int] = {}
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 180 and proc.poll() is None:
            kids = _children(os.getpid())
            if "sim_node" in kids and "eso_node" in kids:
                break
            time.sleep(0.5)
        time.sleep(min(10.0, duration * 0.1))            # past start-up and compilation
        start_rss = {n: r for n, p in _children(os.getpid()).items() if (r := _rss_kb(p))}
        t_start = time.monotonic()
        while proc.poll() is None and time.monotonic() - t_start < duration * 0.95 - 10.0:
            time.sleep(1.0)
            sample = {n: r for n, p in _children(os.getpid()).items() if (r := _rss_kb(p))}
            if sample:
                end_rss = sample
        _, err = proc.communicate(timeout=duration + 300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    summary_path = work / "out" / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    growth = {n: 100.0 * (end_rss[n] - start_rss[n]) / start_rss[n]
              for n in start_rss if n in end_rss}
    from ballbot_msgs_py.bag.reader import BagReader
    try:
        messages = BagReader(work / "bag").info.message_count
    except Exception:  # noqa: BLE001 - a figure, not a test
        messages = None
    result = {"duration_s": duration, "exit_code": proc.returncode,
              "rss_start_kb": start_rss, "rss_end_kb": end_rss, "rss_growth_pct": growth,
              "max_rss_growth_pct": max(growth.values()) if growth else None,
              "deadline_misses": summary.get("deadline_misses"),
              "solver_fallbacks": summary.get("solver_fallbacks"),
              "real_time_factor": summary.get("real_time_factor"),
              "bag_messages": messages, "work_dir": str(work)}
    print(f"| process | RSS start [MB] | RSS end [MB] | growth [%] |\n|---|---|---|---|")
    for n in sorted(growth):
        print(f"| {n} | {start_rss[n] / 1024:.1f} | {end_rss[n] / 1024:.1f} | {growth[n]:+.2f} |")
    print(f"\n{duration:g} s real time: exit {proc.returncode}, deadline misses "
          f"{result['deadline_misses']}, fallbacks {result['solver_fallbacks']}, bag "
          f"{messages} messages")
    return result


if __name__ == "__main__":
    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
