"""Processes that die with their parent: no node, recorder or compiler outlives its run.

Pure standard library (no rclpy), usable by every layer. Two mechanisms, both Linux:

* :func:`die_with_parent` (a ``preexec_fn`` factory) sets ``prctl(PR_SET_PDEATHSIG, sig)`` in the
  child between fork and exec, then checks that the parent is still the one that forked it (the
  parent may have died before the prctl: then the child exits at once). The death signal survives
  ``exec`` (of ``nice`` and then of ``python``), and it fires however the parent died: SIGKILL
  included. It fires on the death of the parent *thread* that forked: start children from a
  thread that lives as long as they should (the orchestrator starts them from its main thread).
* :func:`watch_parent`, called by the child itself at start (node_runtime, the recorder): it
  sets the death signal again (idempotent), closes the fork-to-prctl race with the pid recorded
  in ``BALLBOT_PARENT_PID`` by the supervisor, and starts a daemon thread that, once the parent is
  gone, gives the process ``grace`` seconds to stop cleanly on that signal (a recorder finalizes
  its bag) and then SIGKILLs the process's own process group: the process and anything it
  started, such as a C compiler still building a CasADi function.

A compiler started by :mod:`ballbot_msgs_py.codegen_cache` gets ``die_with_parent(SIGKILL)``: a
node killed mid-compile takes its ``cc`` with it.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Callable

#: Environment variable in which a supervisor passes its pid to its children.
PARENT_PID_ENV = "BALLBOT_PARENT_PID"
PR_SET_PDEATHSIG = 1
#: How often the watcher thread looks at the parent pid [s].
POLL_PERIOD_S = 0.05

_prctl = None
if sys.platform.startswith("linux"):
    try:
        # resolved here, in the parent: a preexec_fn should not load libraries after fork
        _prctl = ctypes.CDLL(None, use_errno=True).prctl
        _prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong,
                           ctypes.c_ulong]
        _prctl.restype = ctypes.c_int
    except (OSError, AttributeError):
        _prctl = None


def supported() -> bool:
    """True where the parent-death signal exists (Linux)."""
    return _prctl is not None


def set_parent_death_signal(sig: int) -> bool:
    """``prctl(PR_SET_PDEATHSIG, sig)`` for the calling process; False when not supported."""
    if _prctl is None:
        return False
    return _prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0


def die_with_parent(sig: int = signal.SIGTERM, parent_pid: int | None = None
                    ) -> Callable[[], None] | None:
    """A ``preexec_fn`` that makes the child receive ``sig`` when this process dies.

    Call it in the parent (it records the parent's pid); pass the result to
    ``subprocess.Popen(preexec_fn=...)``. None where the death signal is not supported.
    """
    if _prctl is None:
        return None
    parent = os.getpid() if parent_pid is None else int(parent_pid)
    prctl = _prctl

    def preexec() -> None:
        prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent:      # the parent died before the prctl: nobody will signal
            os._exit(128 + int(sig))

    return preexec


def _kill_own_group() -> None:
    """SIGKILL this process's group if it leads one (the supervisor's children do), else itself."""
    try:
        if os.getpgrp() == os.getpid():
            os.killpg(os.getpid(), signal.SIGKILL)
    finally:
        os.kill(os.getpid(), signal.SIGKILL)


def watch_parent(grace: float = 1.0, sig: int = signal.SIGTERM,
                 on_orphaned: Callable[[], None] | None = None) -> bool:
    """Stop this process when its supervisor dies; True when a watch was started.

    Only acts in a process started by a supervisor that set ``BALLBOT_PARENT_PID`` (a node run
    by hand is left alone). The death signal ``sig`` is set (it asks for a clean stop: rclpy's
    handler or the recorder's), then a daemon thread SIGKILLs the process group ``grace`` s after
    the parent is gone, in case the clean stop does not come (a node blocked in a compile).

    Parameters
    ----------
    grace : float
        Wall seconds between the parent's death and the SIGKILL of the process group.
    sig : int
        The parent-death signal.
    on_orphaned : callable, optional
        Called from the watcher thread once the parent is gone (e.g. to set a stop event), in
        addition to the signal.
    """
    text = os.environ.get(PARENT_PID_ENV, "")
    if not text.isdigit():
        return False
    parent = int(text)
    set_parent_death_signal(sig)
    # Children of this process (a compiler) must not see the variable: they are not supervised
    # by `parent` and must not kill their group when it dies.
    os.environ.pop(PARENT_PID_ENV, None)

    def orphaned() -> bool:
        return os.getppid() != parent

    def watch() -> None:
        while not orphaned():
            time.sleep(POLL_PERIOD_S)
        if on_orphaned is not None:
            try:
                on_orphaned()
            except Exception:  # noqa: BLE001 - the SIGKILL below must still come
                pass
        time.sleep(grace)
        _kill_own_group()

    if orphaned():                  # the parent died before the death signal was set
        os.kill(os.getpid(), sig)
    threading.Thread(target=watch, name="ballbot-lifeline", daemon=True).start()
    return True
