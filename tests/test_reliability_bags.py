"""Bags survive any kill: a recorder SIGKILLed mid-run, or frozen past its grace, leaves every
complete chunk, which the run (or ``bag reindex``) makes whole for every reader; ``info`` and
``play`` say when a reindex is needed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

from ballbot_msgs_py.bag.reader import BagReader
from ballbot_msgs_py.bag.reindex import reindex
from tests.bag_checks import check_bag_independently, mcap_file_of
from tests.process_checks import (ORCH, REPO, kill_marked, marked_processes, start_run,
                                  wait_for, wait_sim_started)
from tests.test_bag_format import write_bag


def _cli(*args):
    return subprocess.run(ORCH + list(args), capture_output=True, text=True, timeout=120,
                          cwd=REPO)


def test_reindex_of_a_cut_recording_keeps_every_complete_chunk(tmp_path):
    bag = tmp_path / "bag"
    written = write_bag(bag, n=2000, chunk_size=4096)
    mcap = mcap_file_of(bag)
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * 0.6)])          # the kill: mid-chunk, no summary
    (bag / "metadata.yaml").unlink()
    before = BagReader(bag).info
    assert before.needs_reindex and before.damaged and 0 < before.message_count < len(written)

    result = reindex(bag)
    assert result.rewritten == [mcap] and result.messages == before.message_count
    assert not list(bag.glob("*.tmp"))
    # write_bag payloads come from serialize_message: rosbags with its 8-byte slack
    counts = check_bag_independently(bag, strict=False)    # metadata == summary == both readers
    assert sum(counts.values()) == before.message_count and counts["/empty"] == 0
    after = BagReader(bag)
    assert not after.info.needs_reindex and not after.info.problems
    got = [(m.topic, m.log_time, m.publish_time, m.data) for m in after.messages()]
    assert got == sorted(written, key=lambda w: w[1])[: len(got)]   # untouched, in order
    assert reindex(bag).rewritten == []                             # nothing left to do


def test_info_and_play_say_when_a_bag_needs_reindexing(tmp_path):
    bag = tmp_path / "bag"
    write_bag(bag, n=200)
    (bag / "metadata.yaml").unlink()
    for command in ("info", "play"):
        res = _cli(command, str(bag))
        assert res.returncode == 1, res.stderr
        errors = [line for line in res.stderr.splitlines() if "error:" in line]
        assert len(errors) == 1 and "needs reindexing" in errors[0], res.stderr
        assert f"bag reindex {bag}" in errors[0] and "Traceback" not in res.stderr
    res = _cli("bag", "reindex", str(bag))
    assert res.returncode == 0, res.stderr
    assert "wrote metadata.yaml" in res.stderr
    assert _cli("info", str(bag)).returncode == 0
    res = _cli("bag", "reindex", str(tmp_path / "nothing"))
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1


@pytest.mark.ros
def test_sigkilled_recorder_leaves_a_bag_the_run_reindexes_for_every_reader(tmp_path):
    """The run names the dead recorder and rebuilds its bag from the disk itself (what
    ``bag reindex`` does), so every reader opens it without a manual step."""
    import re
    bag = tmp_path / "bag"
    proc, marker = start_run(["config/scenarios/paper_static.yaml", "--bag", str(bag), "--out",
                              str(tmp_path / "out"), "--duration", "20", "--quiet"])
    try:
        log = tmp_path / "out" / "logs" / "sim_node.log"
        wait_sim_started(proc, log)
        time.sleep(2.0)
        recorder = [pid for pid, cmd in marked_processes(marker).items()
                    if " record -o " in cmd]
        assert len(recorder) == 1, marked_processes(marker)
        os.kill(recorder[0], signal.SIGKILL)
        killed_at = time.time_ns()
        _, err = proc.communicate(timeout=60)
    finally:
        kill_marked(marker, proc)
    assert proc.returncode == 1 and "node recorder died (killed by SIGKILL" in err, err
    kept = re.search(r"the recorder did not finish the bag \(killed by SIGKILL \(exit code -9\)\); "
                     r"reindexed from disk: (\d+) message\(s\) kept", err)
    assert kept, err
    assert (bag / "metadata.yaml").is_file()
    info = BagReader(bag).info
    assert not info.needs_reindex and not info.problems
    counts = check_bag_independently(bag)
    assert sum(counts.values()) == info.message_count == int(kept.group(1))
    assert counts["/ballbot/ground_truth/state"] > 50, counts
    last = max(m.log_time for m in BagReader(bag).messages(["/clock"]))
    lost = (killed_at - last) / 1e9
    # the recorder's clock is the wall clock; only the last unflushed chunk (<= 0.5 s) is lost
    assert lost < 3.0, lost
    print(f"\nrecorder SIGKILLed: {sum(counts.values())} messages kept by the run's reindex, the "
          f"last {lost:.2f} s before the kill lost")


@pytest.mark.ros
def test_a_recorder_that_never_answers_leaves_a_bag_that_opens(tmp_path):
    """A recorder frozen mid-run (SIGSTOP: no signal handler runs, as in a recorder blocked
    inside a DDS call) is SIGKILLed at the end of its grace, and the run rebuilds the bag from
    what it had flushed: the file gets its summary back, metadata.yaml counts what the mcap
    reader reads, and nothing in it was logged after the freeze."""
    import yaml
    from mcap.reader import make_reader

    from tests.ros_harness import assert_no_leftovers

    bag = tmp_path / "bag"
    proc, marker = start_run(["config/scenarios/paper_static.yaml", "--bag", str(bag), "--out",
                              str(tmp_path / "out"), "--quiet"])
    try:
        wait_sim_started(proc, tmp_path / "out" / "logs" / "sim_node.log")
        time.sleep(2.0)                # several flushed chunks (flush interval 0.5 s)
        recorder = [pid for pid, cmd in marked_processes(marker).items()
                    if " record -o " in cmd]
        assert len(recorder) == 1, marked_processes(marker)
        os.kill(recorder[0], signal.SIGSTOP)
        frozen_ns = time.time_ns()
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        kill_marked(marker, proc)
    assert proc.returncode == 130, err
    assert "the recorder did not finish the bag (killed by SIGKILL" in err, err
    assert "reindexed from disk" in err and "bag reindexed" in err, err
    time.sleep(0.3)
    assert_no_leftovers()
    files = sorted(bag.glob("*.mcap"))
    assert len(files) == 1
    with open(files[0], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        log_times = [m.log_time for _, _, m in reader.iter_messages()]
    assert len(log_times) > 100
    assert max(log_times) <= frozen_ns
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == len(log_times) == summary.statistics.message_count
