"""Bounded start-up: a run that cannot start says which node and which subscription is missing;
compiling extends the deadline and is shown; a node killed mid-compile leaves nothing behind.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from ballbot_msgs_py.orchestrator.startup import StartupDeadline, compiling
from tests.process_checks import (REPO, kill_marked, marked_processes, start_run, wait_for)

PAPER_STATIC = str(REPO / "config" / "scenarios" / "paper_static.yaml")


def _fake_compiler(tmp_path: Path, seconds: float) -> subprocess.Popen:
    """A 'node' (sh) whose child is a process named cc (a copy of sleep) for ``seconds``."""
    cc = tmp_path / "cc"
    shutil.copy(shutil.which("sleep"), cc)
    return subprocess.Popen(["sh", "-c", f"{cc} {seconds}; sleep 30"])


def test_a_node_is_compiling_while_a_compiler_runs_below_it(tmp_path):
    node = _fake_compiler(tmp_path, 2.0)
    other = subprocess.Popen(["sleep", "30"])
    try:
        assert wait_for(lambda: compiling({"node": node.pid, "other": other.pid}) == ["node"], 5)
        assert wait_for(lambda: compiling({"node": node.pid}) == [], 10)   # cc done
    finally:
        for p in (node, other):
            p.kill()
            p.wait()


@dataclasses.dataclass
class _Child:
    name: str
    pid: int
    log_path: Path


class _Supervisor:
    def __init__(self, children):
        self.children = children

    def running(self):
        return self.children


def test_compile_time_extends_the_deadline_and_its_notices_are_relayed(tmp_path):
    log = tmp_path / "nmpc_node.log"
    log.write_text("nmpc_node: compiling nmpc_rti (1/3) ... (first use; cached in /c)\n"
                   "an unrelated line\n")
    node = _fake_compiler(tmp_path, 2.0)
    said = []
    try:
        deadline = StartupDeadline(0.5, _Supervisor([_Child("nmpc_node", node.pid, log)]),
                                   said.append)
        time.sleep(0.3)
        assert wait_for(lambda: compiling({"n": node.pid}), 5)
        t0 = time.monotonic()
        while not deadline.expired():
            time.sleep(0.05)
        waited = time.monotonic() - t0
    finally:
        node.kill()
        node.wait()
    assert said == ["  nmpc_node: compiling nmpc_rti (1/3) ... (first use; cached in /c)"]
    assert deadline.compile_s > 1.0 and waited > 1.0, (deadline.compile_s, waited)
    assert "start-up timed out after 0.5 s (+ " in deadline.describe()


def _error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if "error:" in line]


@pytest.mark.ros
def test_a_controller_that_never_subscribes_to_its_plan_is_named(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text("nmpc_node:\n  ros__parameters:\n    reference:\n"
                      "      plan_topic: elsewhere/plan\n")
    proc, marker = start_run([PAPER_STATIC, "--params", str(params), "--out", str(tmp_path / "o"),
                              "--duration", "2", "--start-timeout", "10", "--quiet"])
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        kill_marked(marker, proc)
    assert proc.returncode == 1, err
    errors = _error_lines(err)
    assert len(errors) == 1 and "Traceback" not in err, err
    assert errors[0].startswith("orchestrate.py run: error: start-up timed out after 10 s"), err
    assert "nmpc_node has not subscribed to /ballbot/plan" in errors[0], err
    assert wait_for(lambda: not marked_processes(marker), 5.0), marked_processes(marker)


@pytest.mark.ros
def test_a_tiny_start_timeout_names_what_the_recorder_misses(tmp_path):
    proc, marker = start_run([PAPER_STATIC, "--bag", str(tmp_path / "bag"), "--duration", "2",
                              "--start-timeout", "0.2", "--quiet"])
    try:
        _, err = proc.communicate(timeout=60)
    finally:
        kill_marked(marker, proc)
    assert proc.returncode == 1, err
    errors = _error_lines(err)
    assert len(errors) == 1 and "Traceback" not in err, err
    assert "start-up timed out after 0.2 s: the recorder has not subscribed to /" in errors[0]
    assert wait_for(lambda: not marked_processes(marker), 5.0), marked_processes(marker)


def _compilers(marker: str) -> dict[int, str]:
    """Marked processes that are compilers (their environment is the node's)."""
    out = {}
    for pid, cmd in marked_processes(marker).items():
        try:
            name = Path(f"/proc/{pid}/comm").read_text().strip()
        except OSError:
            continue
        if name in ("cc", "gcc", "cc1") or "gcc" in name:
            out[pid] = name
    return out


def _parent(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


@pytest.mark.ros
def test_cold_cache_node_killed_mid_compile_leaves_nothing_and_the_next_run_works(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    env = {"XDG_CACHE_HOME": str(cache), "BALLBOT_CACHE_DIR": ""}
    proc, marker = start_run([PAPER_STATIC, "--out", str(tmp_path / "o1"), "--duration", "1"],
                             env=env)
    try:
        compilers = wait_for(lambda: _compilers(marker), 120, interval=0.02)
        assert compilers, "no compiler ever ran with an empty cache"
        cc = min(compilers)
        victim = _parent(cc)
        while victim in marked_processes(marker) and " -m ballbot_" not in \
                marked_processes(marker)[victim]:
            victim = _parent(victim)
        node = marked_processes(marker)[victim]
        os.kill(victim, signal.SIGKILL)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=60)
        gone = wait_for(lambda: not marked_processes(marker), 10.0, interval=0.02)
        latency = time.monotonic() - t0
    finally:
        kill_marked(marker, proc)
    assert gone, f"left behind: {marked_processes(marker)}"
    assert proc.returncode == 1 and "died (killed by SIGKILL" in err, err
    # the next run, on the same cache, compiles what is missing and completes
    proc, marker = start_run([PAPER_STATIC, "--out", str(tmp_path / "o2"), "--duration", "1",
                              "--quiet"], env=env)
    try:
        _, err = proc.communicate(timeout=600)
    finally:
        kill_marked(marker, proc)
    assert proc.returncode == 0, err
    print(f"\n{node.split(' -m ')[-1].split()[0]} SIGKILLed while cc ran: every process gone "
          f"{latency:.2f} s later; the next run on that cache completed")
