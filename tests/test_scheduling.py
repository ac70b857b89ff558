"""SCHED_FIFO for the control chain: the kernel's own policy read back, never assumed.

``raise_to_fifo`` is checked on a real child process with a thread, and a thread that child
starts afterwards must inherit the policy (what keeps a node's later threads in the class).
Where this process may not grant SCHED_FIFO (no root, no CAP_SYS_NICE), the same test checks
the refusal instead: False, and the child left at the normal policy.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from ballbot_msgs_py.orchestrator import scheduling

#: the child: one extra thread at once, a second one when told, then each thread's policy
CHILD = textwrap.dedent("""
    import os, sys, threading
    stop = threading.Event()
    threads = [threading.Thread(target=stop.wait)]
    threads[0].start()
    print("ready", flush=True)
    sys.stdin.readline()
    late = {}
    def report():
        tid = threading.get_native_id()
        late["tid"] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
    t = threading.Thread(target=report); t.start(); t.join()
    print(*late["tid"], flush=True)
    stop.set()
""")


def _may_use_fifo() -> bool:
    """Whether this process may put a child under SCHED_FIFO (probed on a sleeping child)."""
    probe = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        os.sched_setscheduler(probe.pid, os.SCHED_FIFO, os.sched_param(1))
        return True
    except PermissionError:
        return False
    finally:
        probe.kill()
        probe.wait()


@pytest.mark.parametrize("value, ok", [(0, True), (1, True), (99, True), (-1, False),
                                       (100, False), (2.5, False), (True, False)])
def test_check_priority_takes_0_to_99(value, ok):
    if ok:
        assert scheduling.check_priority(value) == value
    else:
        with pytest.raises(ValueError, match="priority"):
            scheduling.check_priority(value)


def test_policy_of_reads_this_process_and_a_missing_one():
    policy, priority = scheduling.policy_of(os.getpid())
    assert (policy, priority) == ("SCHED_OTHER", 0)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    assert scheduling.policy_of(dead.pid) == ("unknown", 0)
    assert scheduling.raise_to_fifo(dead.pid, 10) is False


def test_raise_to_fifo_sets_every_thread_and_later_threads_inherit():
    child = subprocess.Popen([sys.executable, "-c", CHILD], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        permitted = _may_use_fifo()
        raised = scheduling.raise_to_fifo(child.pid, 7)
        tids = [int(t) for t in os.listdir(f"/proc/{child.pid}/task")]
        assert len(tids) >= 2
        policies = {scheduling.policy_of(tid) for tid in tids}
        child.stdin.write("go\n")
        child.stdin.flush()
        late_policy, late_priority = map(int, child.stdout.readline().split())
    finally:
        child.kill()
        child.wait()
    if permitted:
        assert raised is True
        assert policies == {("SCHED_FIFO", 7)}
        assert (late_policy, late_priority) == (os.SCHED_FIFO, 7)
    else:
        assert raised is False
        assert policies == {("SCHED_OTHER", 0)}
        assert late_policy == os.SCHED_OTHER


def test_priority_zero_changes_nothing():
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        assert scheduling.raise_to_fifo(child.pid, 0) is False
        assert scheduling.policy_of(child.pid) == ("SCHED_OTHER", 0)
    finally:
        child.kill()
        child.wait()
