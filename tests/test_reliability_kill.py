"""The orchestrator killed mid-run, by every signal a user or a machine sends: nothing outlives it.

SIGKILL (OOM killer, CI time-out, ``kill -9``) leaves the orchestrator no chance: the children
stop on their parent-death signal. SIGTERM, SIGINT and SIGHUP (a closed terminal) are a clean
stop. In every case: no process of the run is left (by pid and by the environment marker every
descendant inherits), and the bag is finalized: metadata.yaml, the MCAP summary, readable by the
mcap and rosbags readers with the same counts.
"""

from __future__ import annotations

import os
import signal
import time

import pytest

from tests.bag_checks import check_bag_independently
from tests.process_checks import (REPO, children_of, kill_marked, marked_processes, pids_alive,
                                  start_run, wait_for,
                                  wait_sim_started)

pytestmark = pytest.mark.ros

PAPER_STATIC = REPO / "config" / "scenarios" / "paper_static.yaml"


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT, signal.SIGHUP],
                         ids=lambda s: signal.Signals(s).name)
def test_orchestrator_death_leaves_no_process_and_a_finalized_bag(tmp_path, sig):
    bag = tmp_path / "bag"
    proc, marker = start_run([str(PAPER_STATIC), "--bag", str(bag), "--out", str(tmp_path / "out"),
                              "--duration", "20", "--quiet"])
    try:
        log = tmp_path / "out" / "logs" / "sim_node.log"
        wait_sim_started(proc, log)
        time.sleep(1.0)                                      # mid-run
        assert proc.poll() is None, proc.communicate()
        children = children_of(proc.pid)
        everyone = marked_processes(marker)
        assert len(children) == 5 and set(children) <= set(everyone), (children, everyone)
        os.kill(proc.pid, sig)
        t0 = time.monotonic()
        wait_for(lambda: not set(marked_processes(marker)) - {proc.pid}, 15.0, interval=0.01)
        children_gone = time.monotonic() - t0
        # by pid as well: a process still tearing down its threads may no longer show its
        # environment (so no marker) while /proc says it is not yet a zombie (seen in CI)
        gone = wait_for(lambda: not marked_processes(marker) and not pids_alive(children), 15.0,
                        interval=0.01)
        latency = time.monotonic() - t0
        _, err = proc.communicate(timeout=30)
    finally:
        kill_marked(marker, proc)
    assert gone, f"left behind: {marked_processes(marker)}"
    assert not pids_alive(children)
    name = signal.Signals(sig).name
    if sig == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL
    else:
        assert proc.returncode == 130, err
        assert f"interrupted ({name})" in err and "Traceback" not in err, err
    assert (bag / "metadata.yaml").is_file(), sorted(p.name for p in bag.iterdir())
    counts = check_bag_independently(bag)
    assert counts["/ballbot/ground_truth/state"] > 0, counts    # (a loaded machine: few)
    print(f"\n{name} of the orchestrator: its last child gone after {children_gone:.2f} s, the "
          f"orchestrator after {latency:.2f} s; bag of {sum(counts.values())} messages finalized")
