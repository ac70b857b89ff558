"""What is left of a run, read from /proc: processes by environment marker, by parent, by name.

Every process a test's run starts (nodes, recorder, compilers) inherits the environment, so a
unique ``BALLBOT_TEST_RUN`` value finds all of them, however they were reparented.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
ORCH = [sys.executable, str(REPO / "orchestrate.py")]
MARKER_ENV = "BALLBOT_TEST_RUN"


def _alive(pid: str) -> bool:
    """True for a process that is not a zombie (a zombie has ended; only its entry is left)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def marked_processes(marker: str) -> dict[int, str]:
    """{pid: command line} of live processes whose environment holds ``BALLBOT_TEST_RUN=marker``."""
    needle = f"{MARKER_ENV}={marker}".encode()
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            environ = (entry / "environ").read_bytes().split(b"\0")
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if needle in environ and _alive(entry.name):
            found[int(entry.name)] = cmd.strip()
    return found


def children_of(pid: int) -> list[int]:
    """Pids whose parent is ``pid`` (live ones)."""
    from ballbot_msgs_py.orchestrator.startup import process_table

    return [child for child, (parent, _) in process_table().items() if parent == pid]


def pids_alive(pids) -> list[int]:
    return [p for p in pids if _alive(str(p))]


def wait_for(predicate, timeout: float, interval: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    return predicate()


def wait_sim_started(proc: subprocess.Popen, log: Path, timeout: float = 120.0) -> None:
    """Wait until the run's simulator logs t = 0; fail with the run's stderr if the run ends."""
    started = wait_for(lambda: proc.poll() is not None
                       or (log.exists() and "starting at t = 0" in log.read_text()), timeout)
    if proc.poll() is not None or not started:
        proc.kill()
        _, err = proc.communicate()
        raise AssertionError(f"the simulator never started (run exit {proc.returncode}):\n{err}")


def start_run(args: list[str], env: dict[str, str] | None = None) -> tuple[subprocess.Popen, str]:
    """``orchestrate.py run ARGS`` in its own session, marked; return (process, marker)."""
    marker = uuid.uuid4().hex
    full = dict(os.environ)
    full[MARKER_ENV] = marker
    full.update(env or {})
    proc = subprocess.Popen(ORCH + ["run", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, env=full, cwd=REPO)
    return proc, marker


def kill_marked(marker: str, proc: subprocess.Popen | None = None) -> None:
    """Clean-up after a failed test: SIGKILL whatever carries the marker, and reap ``proc``."""
    import signal

    for pid in marked_processes(marker):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait()
