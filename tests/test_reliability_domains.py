"""Concurrent runs on one machine: each holds a private ROS domain, and their bags do not mix.

The allocator (ballbot_msgs_py.orchestrator.domains) is checked against real locks and a real
bound UDP socket; then two `orchestrate.py run` commands without --domain-id, started together,
must each record only their own scenario.
"""

from __future__ import annotations

import json
import os
import socket
from collections import defaultdict

import pytest

from ballbot_msgs_py.errors import ConfigError
from ballbot_msgs_py.orchestrator import domains
from tests.process_checks import REPO, kill_marked, marked_processes, start_run, wait_for


@pytest.fixture
def private_locks(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    monkeypatch.delenv(domains.RANGE_ENV, raising=False)


def _session_domain() -> int:
    return int(os.environ["ROS_DOMAIN_ID"])


def _free_range(width: int) -> tuple[int, int]:
    """``width`` ids right above the session's domain (inside the range a session owns)."""
    low = _session_domain() + 1
    low = low if low + width - 1 <= 101 else 1 + (low % 50)
    return low, low + width - 1


def test_two_leases_get_two_domains_and_a_released_one_is_reused(private_locks):
    low, high = _free_range(3)
    first = domains.acquire_domain(id_range=(low, high))
    second = domains.acquire_domain(id_range=(low, high))
    assert first.domain_id != second.domain_id
    assert low <= first.domain_id <= high and low <= second.domain_id <= high
    with pytest.raises(ConfigError, match=f"in use by another ballbot run \\(pid {os.getpid()}\\)"):
        domains.acquire_domain(explicit=first.domain_id)
    taken = first.domain_id
    first.release()
    again = domains.acquire_domain(explicit=taken)
    assert again.domain_id == taken
    again.release()
    second.release()


def test_a_domain_with_a_bound_rtps_port_is_skipped_and_a_full_range_says_what_to_do(
        private_locks):
    low, _ = _free_range(1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        # participant 3's user unicast port of domain `low` (7400 + 250 d + 11 + 2 p)
        sock.bind(("127.0.0.1", domains.PORT_BASE + domains.DOMAIN_GAIN * low + 11 + 2 * 3))
    except OSError:
        pytest.fail("the probe port is taken on this machine: pick another participant index")
    try:
        assert domains.dds_in_use(low)
        lease = domains.acquire_domain(id_range=(low, low + 1))
        assert lease.domain_id == low + 1
        with pytest.raises(ConfigError, match=r"no free ROS domain in .*pass --domain-id N"):
            domains.acquire_domain(id_range=(low, low + 1))
        lease.release()
    finally:
        sock.close()


def test_bad_range_is_one_line():
    for text in ("x", "5-3", "0-999", "1-2-3"):
        with pytest.raises(ConfigError, match="BALLBOT_DOMAIN_RANGE"):
            domains.domain_range(text)
    assert domains.domain_range("7") == (7, 7) and domains.domain_range("") == (1, 101)


def _bag_contents(bag_dir):
    """(scenario texts, {ground-truth stamp: set of states}) of a bag, via mcap + mcap_ros2."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    texts, stamps = [], defaultdict(set)
    with open(sorted(bag_dir.glob("*.mcap"))[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(
                topics=["/ballbot/scenario", "/ballbot/ground_truth/state"]):
            if channel.topic == "/ballbot/scenario":
                texts.append(msg.data)
            else:
                stamps[(msg.header.stamp.sec, msg.header.stamp.nanosec)].add(tuple(msg.position))
    return texts, stamps


@pytest.mark.ros
def test_two_runs_started_together_without_domain_id_never_mix(tmp_path):
    low, high = _free_range(9)
    env = {domains.RANGE_ENV: f"{low}-{high}", "BALLBOT_DOMAIN_ID": ""}
    scenarios = [REPO / "config" / "scenarios" / "paper_static.yaml",
                 REPO / "config" / "scenarios" / "paper_moving.yaml"]
    runs = []
    try:
        for i, scenario in enumerate(scenarios):
            runs.append((*start_run([str(scenario), "--bag", str(tmp_path / f"bag{i}"), "--out",
                                     str(tmp_path / f"out{i}"), "--duration", "3", "--quiet"],
                                    env=env), scenario))
        results = [proc.communicate(timeout=300) for proc, _, _ in runs]
    finally:
        for proc, marker, _ in runs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            kill_marked(marker)
    for (proc, marker, _), (_, err) in zip(runs, results):
        assert proc.returncode == 0, err
        assert wait_for(lambda: not marked_processes(marker), 5.0)
    summaries = [json.loads((tmp_path / f"out{i}" / "summary.json").read_text()) for i in (0, 1)]
    ids = [s["ros_domain_id"] for s in summaries]
    assert ids[0] != ids[1] and all(low <= d <= high for d in ids), ids
    for i, (_, _, scenario) in enumerate(runs):
        texts, stamps = _bag_contents(tmp_path / f"bag{i}")
        assert texts == [scenario.read_text()]              # its own scenario, once
        # a start-up resend repeats a state; a second plant would give another state
        assert stamps and max(map(len, stamps.values())) == 1, "ground truth from two plants"
        assert summaries[i]["scenario"] == scenario.stem
        # 3 s at 100 Hz from one plant: t = 0 .. 3 s (a few lost at the ends at most)
        assert 280 <= len(stamps) <= 301, len(stamps)
    print(f"\ntwo concurrent runs: domains {ids[0]} and {ids[1]}")
