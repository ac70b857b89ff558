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
    kids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            kids.append(int(entry.name))
    return kids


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


def start_run(args: list[str], env: dict[str, str] | None = None) -> tuple[subprocess.Popen, str]:
    """``orchestrate.py run ARGS`` in its own session, marked; return (process, marker)."""
    marker = uuid.uuid4().hex
    full = dict(os.environ)
    full[MARKER_ENV] = marker
    full.update(env or {})
    proc = subprocess.Popen(ORCH + ["run", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, env=full, cwd=REPO)
    return proc, marker


def kill_marked(marker: str) -> None:
    """Clean-up after a failed test: SIGKILL whatever carries the marker."""
    import signal

    for pid in marked_processes(marker):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
