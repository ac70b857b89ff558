"""Real-time scheduling of the control chain in a ``--realtime`` run (Linux ``SCHED_FIFO``).

Pure standard library. On a small machine the control chain (sim, ESO, NMPC, obstacles) shares
its cores with the recorder, a viewer and whatever else the user runs. At the normal policy the
kernel lets any of them delay a command; under ``SCHED_FIFO`` a chain process runs as soon as
its message arrives and is preempted by nothing at the normal policy. This is what ros2_control
does for its control thread (``SCHED_FIFO`` 50 where permitted, a warning otherwise), and it is
why the default priority here is 50 (docs/PERFORMANCE.md, "Real-time scheduling").

:func:`raise_to_fifo` is applied once a run's simulation is under way (its first ground
truth), never at start-up: a node's start-up is seconds of CPU (imports, the controller's
warm-up), and three such processes under ``SCHED_FIFO`` on two cores starved everything at the
normal policy here, the orchestrator included, until nothing started (measured). It sets
every thread of the process (its DDS threads included); threads started later inherit the
policy from their creator. Without permission (not root, no ``CAP_SYS_NICE``, no ``rtprio``
limit) it returns False and the run says so. The kernel's real-time throttling
(``/proc/sys/kernel/sched_rt_runtime_us``) bounds what a runaway chain process can take.
"""

from __future__ import annotations

import os

__all__ = ["DEFAULT_REALTIME_PRIORITY", "MAX_PRIORITY", "check_priority", "policy_of",
           "raise_to_fifo"]

#: the highest SCHED_FIFO priority Linux accepts
MAX_PRIORITY = 99
#: the control chain's SCHED_FIFO priority in a real-time run (ros2_control's default)
DEFAULT_REALTIME_PRIORITY = 50

_POLICY_NAMES = {getattr(os, name): name for name in
                 ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE")
                 if hasattr(os, name)}


def check_priority(priority: int) -> int:
    """``priority`` as an int in 0..99 (0: leave the policy alone); ValueError otherwise."""
    if isinstance(priority, bool) or int(priority) != priority:
        raise ValueError(f"real-time priority must be an integer, got {priority!r}")
    priority = int(priority)
    if not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f"real-time priority must be in 0..{MAX_PRIORITY} (0: off), "
                         f"got {priority}")
    return priority


def raise_to_fifo(pid: int, priority: int) -> bool:
    """Put every thread of process ``pid`` under ``SCHED_FIFO`` at ``priority``; threads it
    starts later inherit the policy. False when the kernel refuses (no permission) or the
    process is gone; threads that end meanwhile are skipped."""
    priority = check_priority(priority)
    if priority == 0 or not hasattr(os, "sched_setscheduler"):
        return False
    param = os.sched_param(priority)
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{int(pid)}/task")]
    except OSError:
        return False
    raised = False
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
            raised = True
        except ProcessLookupError:
            continue
        except OSError:
            return False
    return raised


def policy_of(pid: int) -> tuple[str, int]:
    """(policy name, real-time priority) of process ``pid``, e.g. ("SCHED_FIFO", 50);
    ("unknown", 0) when it cannot be read (the process is gone, or not Linux)."""
    try:
        policy = os.sched_getscheduler(pid)
        priority = os.sched_getparam(pid).sched_priority
    except (OSError, AttributeError):
        return "unknown", 0
    return _POLICY_NAMES.get(policy, str(policy)), int(priority)
