"""Campaigns of real runs: local pool and Dask cluster agree, a failed run is recorded, a killed
campaign leaves nothing running and resumes keeping its finished runs."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ballbot_msgs_py.campaign.results import TIMING_COLUMNS
from tests.ros_harness import REPO

pytestmark = pytest.mark.slow

SMOKE = REPO / "config" / "campaigns" / "smoke.yaml"
ORCH = [sys.executable, str(REPO / "orchestrate.py")]
#: every run leases a free domain of its own: of BALLBOT_CAMPAIGN_DOMAIN_BASE.. +7 when set (a
#: shared machine), else of `ballbot run`'s default range
DOMAINS = (["--domain-base", os.environ["BALLBOT_CAMPAIGN_DOMAIN_BASE"], "--domain-count", "8"]
           if os.environ.get("BALLBOT_CAMPAIGN_DOMAIN_BASE") else [])


def _campaign(out: Path, *extra: str, timeout: float = 600.0) -> subprocess.CompletedProcess:
    return subprocess.run([*ORCH, "campaign", str(SMOKE), "--out", str(out), *DOMAINS, *extra],
                          cwd=REPO, capture_output=True, text=True, timeout=timeout)


def _rows(out: Path) -> list[dict]:
    with open(out / "results.csv", newline="") as f:
        return list(csv.DictReader(f))


def _processes_mentioning(text: str) -> list[str]:
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (entry / "stat").read_text().split(")")[-1].split()[0]
        except OSError:
            continue
        if text in cmd and state != "Z":
            found.append(f"{entry.name}: {cmd.strip()}")
    return found


def _wait_gone(text: str, timeout: float = 40.0) -> list[str]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        left = _processes_mentioning(text)
        if not left:
            return []
        time.sleep(0.5)
    return _processes_mentioning(text)


def test_local_pool_and_dask_cluster_give_the_same_rows(tmp_path):
    distributed = pytest.importorskip("distributed")
    local = _campaign(tmp_path / "local", "--jobs", "2")
    assert local.returncode == 0, local.stderr
    rows = _rows(tmp_path / "local")
    assert [r["run_id"] for r in rows] == ["crossing_000_v0", "tilted_start_000_v0",
                                           "broken_000_v0", "crossing_001_v0"]
    by_id = {r["run_id"]: r for r in rows}
    # the injected failure is recorded, with the node and its exit, and the rest went on
    assert by_id["broken_000_v0"]["status"] == "failed"
    assert "nmpc_node" in by_id["broken_000_v0"]["reason"]
    for run_id in ("crossing_000_v0", "tilted_start_000_v0", "crossing_001_v0"):
        row = by_id[run_id]
        assert row["status"] == "completed", row
        assert float(row["sim_time_s"]) == pytest.approx(4.0, abs=0.02)
        assert row["min_clearance_m"] and row["max_speed_m_s"] and row["nmpc_solve_p95_ms"]
        summary = json.loads((tmp_path / "local" / "runs" / run_id / "summary.json").read_text())
        assert float(row["min_clearance_m"]) == summary["min_clearance_m"]
    summary_md = (tmp_path / "local" / "summary.md").read_text()
    assert "| crossing | default | 2 |" in summary_md and "broken_000_v0" in summary_md
    for png in ("success_rate.png", "clearance.png", "solve_time.png"):
        assert (tmp_path / "local" / png).read_bytes()[:4] == b"\x89PNG"

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        dask = _campaign(tmp_path / "dask", "--scheduler", cluster.scheduler_address)
    assert dask.returncode == 0, dask.stderr
    assert "2 workers" in dask.stderr

    def comparable(row):
        return {k: v for k, v in row.items() if k not in TIMING_COLUMNS}

    # lockstep is exact: the same seed gives the same rows, whatever executed them
    assert [comparable(r) for r in _rows(tmp_path / "dask")] == [comparable(r) for r in rows]
    assert _wait_gone(str(tmp_path)) == []


def _start(out: Path) -> subprocess.Popen:
    return subprocess.Popen([*ORCH, "campaign", str(SMOKE), "--out", str(out), "--runs", "1",
                             "--jobs", "1", *DOMAINS], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _stop_after(proc: subprocess.Popen, result: Path, sig: int) -> str:
    """Wait for ``result`` to appear, then 3 s more (the next run is starting), then ``sig``."""
    try:
        deadline = time.monotonic() + 300.0
        while not result.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        assert result.exists(), proc.stderr.read() if proc.poll() is not None else "no result"
        time.sleep(3.0)
        proc.send_signal(sig)
        proc.wait(timeout=60)
        return proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()


def test_interrupted_campaign_leaves_nothing_running_and_resumes(tmp_path):
    out = tmp_path / "campaign"
    runs = out / "runs"
    # Ctrl-C: the run in flight stops its nodes, the finished run is kept, exit 130
    first = _start(out)
    stderr = _stop_after(first, runs / "crossing_000_v0" / "result.json", signal.SIGINT)
    assert first.returncode == 130, stderr
    assert "interrupted" in stderr and "resume" in stderr
    assert stderr.count("crossing_000_v0:") == 1, stderr      # reported once, not again on stop
    assert _processes_mentioning(str(out)) == []
    kept = (runs / "crossing_000_v0" / "result.json").stat().st_mtime_ns
    assert [r["run_id"] for r in _rows(out)] == ["crossing_000_v0"]
    # SIGKILL: nothing can clean up in the campaign itself; the run in flight gets SIGTERM
    # from PR_SET_PDEATHSIG and stops its nodes
    second = _start(out)
    _stop_after(second, runs / "tilted_start_000_v0" / "result.json", signal.SIGKILL)
    assert _wait_gone(str(out)) == []
    finished = len(_rows(out))
    assert finished >= 2

    again = _campaign(out, "--runs", "1", "--jobs", "1")
    assert again.returncode == 0, again.stderr
    assert f"3 runs ({finished} already finished, {3 - finished} to run)" in again.stderr
    # the finished run was not redone
    assert (runs / "crossing_000_v0" / "result.json").stat().st_mtime_ns == kept
    rows = _rows(out)
    assert [r["run_id"] for r in rows] == ["crossing_000_v0", "tilted_start_000_v0",
                                           "broken_000_v0"]
    assert [r["status"] for r in rows] == ["completed", "completed", "failed"]


def test_a_run_over_its_wall_timeout_is_recorded_and_stopped(tmp_path):
    import dataclasses

    from ballbot_msgs_py.campaign.plan import plan_runs
    from ballbot_msgs_py.campaign.runner import execute
    from ballbot_msgs_py.campaign.spec import load_spec

    base = os.environ.get("BALLBOT_CAMPAIGN_DOMAIN_BASE")
    task = plan_runs(load_spec(SMOKE), tmp_path, REPO / "config" / "model.yaml", 1,
                     domain_base=int(base) if base else None, domain_count=8)[0]
    started = time.monotonic()
    result = execute(dataclasses.replace(task, timeout_s=4.0))   # start-up alone takes longer
    assert result["row"]["status"] == "timeout"
    assert "wall timeout of 4 s" in result["row"]["reason"]
    assert result["row"]["success"] is False
    assert time.monotonic() - started < 4.0 + 40.0      # SIGINT, then the run's own clean stop
    assert _wait_gone(str(tmp_path)) == []
