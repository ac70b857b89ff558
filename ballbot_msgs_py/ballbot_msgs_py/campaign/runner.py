"""Execute one campaign run: ``ballbot run SCENARIO --out RUN_DIR`` as a subprocess.

This is what a local pool thread or a Dask worker calls (:func:`execute`): it needs nothing but
the task (a picklable dataclass with the scenario's text) and this repository installed. It never
raises: a crash, a timeout or a node failure becomes the result's ``status`` and ``reason``.

ROS isolation: ``ballbot run`` leases a free ``ROS_DOMAIN_ID`` for its whole life
(:mod:`ballbot_msgs_py.orchestrator.domains`: a lock file per domain and host, and no DDS
participant already there), here from ``[domain_base, domain_base + count)`` through
``$BALLBOT_DOMAIN_RANGE`` (or ``ballbot run``'s default range), so concurrent runs on one host -
from one campaign or several, from a local pool or from Dask workers - never share a domain.
Discovery is localhost only.

Stopping: the run's process gets SIGTERM when the thread that started it dies
(``PR_SET_PDEATHSIG``), and ``ballbot run`` answers SIGINT and SIGTERM by stopping its nodes, so
a killed campaign leaves no process behind. A per-run wall timeout escalates SIGINT, SIGTERM,
SIGKILL.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import json
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from ballbot_msgs_py.campaign.results import row_from_summary
from ballbot_msgs_py.orchestrator.domains import RANGE_ENV
from ballbot_msgs_py.orchestrator.run_setup import DOMAIN_ENV

#: Campaign tokens whose runs must stop (set by :func:`request_stop`, e.g. on Ctrl-C).
_STOPPED: set[str] = set()
_STOPPED_LOCK = threading.Lock()
STOP_GRACE_S = 20.0          # after SIGINT, for the run to stop its nodes and write its summary
PR_SET_PDEATHSIG = 1
DOMAIN_RETRY_S = 1.0


@dataclasses.dataclass(frozen=True)
class RunTask:
    """Everything one run needs, for any worker.

    Attributes
    ----------
    run_id, class_name, variant : str
        Identity of the run (the run's directory is ``run_dir``).
    order : int
        Position of the run in the campaign.
    seed : int
        The scenario's seed (reported).
    run_dir : str
        Absolute directory of the run on the campaign's host. A worker that cannot write there
        (another machine without a shared file system) runs in a temporary directory instead.
    scenario_text, params_text : str
        The scenario file and the ``--params`` file ('' for none).
    timeout_s : float
        Wall time after which the run is stopped and recorded as ``timeout``.
    bags : str
        none | failed | all.
    domain_base, domain_count : int or None, int
        The ROS domain range of the campaign (None: ``ballbot run``'s default range).
    token : str
        The campaign's token for :func:`request_stop`.
    blocked : bool
        The reference ends inside an obstacle (success = stopped and held).
    reach_tolerance_m, tilt_limit_deg : float
        Success thresholds.
    """

    run_id: str
    class_name: str
    variant: str
    order: int
    seed: int
    run_dir: str
    scenario_text: str
    params_text: str
    timeout_s: float
    bags: str = "none"
    domain_base: int | None = None
    domain_count: int = 32
    token: str = ""
    blocked: bool = False
    reach_tolerance_m: float = 0.15
    tilt_limit_deg: float = 20.0


def request_stop(token: str) -> None:
    """Stop every run of campaign ``token`` in this process (running ones get SIGINT)."""
    with _STOPPED_LOCK:
        _STOPPED.add(token)


def _stopped(token: str) -> bool:
    with _STOPPED_LOCK:
        return token in _STOPPED


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the starting thread dies (Linux)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))
    except (OSError, AttributeError):
        pass


def run_command(task: RunTask, run_dir: Path) -> list[str]:
    """The ``ballbot run`` command line of a task (it picks a free domain itself)."""
    argv = [sys.executable, "-m", "ballbot_msgs_py.orchestrator.main", "run",
            str(run_dir / "scenario.yaml"), "--out", str(run_dir),
            "--discovery-range", "LOCALHOST", "--quiet"]
    if task.params_text:
        argv += ["--params", str(run_dir / "params.yaml")]
    if task.bags != "none":
        argv += ["--bag", str(run_dir / "bag")]
    return argv


def run_env(task: RunTask) -> dict[str, str]:
    """The run's environment: a free domain of the campaign's range, localhost discovery."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.pop(DOMAIN_ENV, None)            # a fixed domain would make concurrent runs collide
    if task.domain_base is not None:
        env[RANGE_ENV] = f"{task.domain_base}-{task.domain_base + task.domain_count - 1}"
    return env


def _no_free_domain(log: Path) -> bool:
    return "no free ROS domain" in _last_line(log)


def _writable_run_dir(task: RunTask) -> Path:
    run_dir = Path(task.run_dir)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / ".writable"
        probe.write_text("")
        probe.unlink()
        return run_dir
    except OSError:
        return Path(tempfile.mkdtemp(prefix=f"ballbot-{task.run_id}-"))


def _stop_process(proc: subprocess.Popen) -> None:
    """SIGINT (the run stops its nodes), then SIGTERM, then SIGKILL to its process group."""
    for sig, wait in ((signal.SIGINT, STOP_GRACE_S), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=wait)


def _last_line(path: Path) -> str:
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1].strip() if lines else ""


def _status(returncode: int | None, timed_out: bool, stopped: bool, summary: dict | None,
            log: Path, timeout_s: float) -> tuple[str, str]:
    """(status, reason) of a finished ``ballbot run``."""
    if timed_out:
        return "timeout", f"no result within the wall timeout of {timeout_s:g} s"
    if stopped:
        return "interrupted", "the campaign was stopped"
    if returncode == 0 and summary is not None and summary.get("status") == "completed":
        return "completed", ""
    if returncode == 1:
        failure = (summary or {}).get("failure") or _last_line(log)
        return "failed", failure or "a node failed"
    if returncode == 2:
        return "error", _last_line(log) or "bad input (exit code 2)"
    if returncode is not None and returncode < 0:
        return "crashed", f"ballbot run killed by signal {-returncode}"
    if returncode == 0:
        return "failed", "no summary.json written"
    return "crashed", f"ballbot run exited with code {returncode}: {_last_line(log)}"


def execute(task: RunTask) -> dict:
    """Run one task to its end and return its result (see :func:`.results.row_from_summary`).

    The result dict holds the ``row`` (the results.csv columns), the run's ``summary``, the
    ``command`` that redoes it, ``host`` and ``domain``.
    """
    wall0 = time.monotonic()
    run_dir = _writable_run_dir(task)
    (run_dir / "scenario.yaml").write_text(task.scenario_text)
    if task.params_text:
        (run_dir / "params.yaml").write_text(task.params_text)
    stale = run_dir / "summary.json"
    stale.unlink(missing_ok=True)
    log = run_dir / "run.log"
    returncode, timed_out, stopped = None, False, False
    argv = run_command(task, run_dir)
    deadline = wall0 + task.timeout_s
    while not (stopped or timed_out):
        if _stopped(task.token):
            stopped = True
            break
        # a bag of an interrupted attempt: `ballbot run` refuses a non-empty --bag directory
        shutil.rmtree(run_dir / "bag", ignore_errors=True)
        with open(log, "wb") as out:
            proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=run_env(task),
                                    stdin=subprocess.DEVNULL, start_new_session=True,
                                    preexec_fn=_die_with_parent)
            try:
                while proc.poll() is None:
                    if _stopped(task.token):
                        stopped = True
                        break
                    if time.monotonic() > deadline:
                        timed_out = True
                        break
                    time.sleep(0.1)
            finally:
                _stop_process(proc)
        returncode = proc.returncode
        # every domain of the range is taken (by runs outside this campaign): wait for one
        if not (returncode == 2 and _no_free_domain(log)):
            break
        time.sleep(DOMAIN_RETRY_S)
    summary = None
    if stale.exists():
        try:
            summary = json.loads(stale.read_text())
        except (OSError, ValueError):
            summary = None
    status, reason = _status(returncode, timed_out, stopped, summary, log, task.timeout_s)
    wall = time.monotonic() - wall0
    row = row_from_summary(task, status, reason, summary, wall)
    if task.bags == "failed" and row["success"] and (run_dir / "bag").exists():
        shutil.rmtree(run_dir / "bag", ignore_errors=True)
    return {"row": row, "summary": summary, "host": socket.gethostname(),
            "domain": (summary or {}).get("ros_domain_id"),
            "run_dir": str(run_dir),
            "command": "ballbot " + shlex.join(argv[3:]) if argv else ""}
