"""Bags that rosbag2 itself wrote (shared/data/rosbag2_real, each with a SOURCE.txt): info gives
the right counts, play publishes the topics whose types we have, and skips the rest with one
warning each."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from ballbot_msgs_py.bag import offered_qos as bag_qos
from ballbot_msgs_py.bag.reader import BagReader
from tests.bag_checks import REAL_BAGS, mcap_summary_counts
from tests.ros_harness import NodeProcess, wait_until

REPO = Path(__file__).resolve().parent.parent
ORCH = [sys.executable, str(REPO / "orchestrate.py")]

if not REAL_BAGS.is_dir():
    pytest.skip(f"real rosbag2 bags not found at {REAL_BAGS}", allow_module_level=True)

WITH_SERVICES = REAL_BAGS / "rosbag2_bag_with_topics_and_service_events"
CDR_TEST = REAL_BAGS / "rosbag2_cdr_test_basic_types_arrays"
LONE = REAL_BAGS / "rosbag2_lone_mcap_parameter_events_service_events"
ONLY_TOPICS = LONE / "only_topics.mcap"
TOPICS_AND_SERVICES = LONE / "topics_and_services.mcap"
TALKER = REAL_BAGS / "rosbag2_talker_std_msgs_string_go_converted"

#: Counts as stated by each SOURCE.txt (and metadata.yaml where there is one).
EXPECTED = {
    WITH_SERVICES: {"/test_topic1": 1, "/test_topic2": 1, "/test_service1/_service_event": 4,
                    "/test_service2/_service_event": 4, "/events/write_split": 0},
    CDR_TEST: {"/test_topic": 3, "/array_topic": 4},
    ONLY_TOPICS: {"/parameter_events": 7, "/rosout": 0, "/events/write_split": 0},
    TOPICS_AND_SERVICES: {"/parameter_events": 7, "/rosout": 0, "/events/write_split": 0,
                          "/add_two_ints/_service_event": 6,
                          "/add_two_ints2/_service_event": 0},
    TALKER: {"/topic": 10, "/rosout": 10, "/parameter_events": 0},
}


def test_every_real_bag_has_a_source_note():
    for d in (WITH_SERVICES, CDR_TEST, LONE, TALKER):
        assert (d / "SOURCE.txt").is_file(), d


@pytest.mark.parametrize("path", list(EXPECTED), ids=lambda p: p.name)
def test_reader_counts_match_source_metadata_and_summary(path):
    info = BagReader(path).info
    assert {t.name: t.message_count for t in info.topics} == EXPECTED[path]
    assert not info.damaged
    mcap = path if path.suffix == ".mcap" else next(path.glob("*.mcap"))
    assert mcap_summary_counts(mcap) == EXPECTED[path]
    if path.is_dir():
        meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert {t["topic_metadata"]["name"]: t["message_count"]
                for t in meta["topics_with_message_count"]} == EXPECTED[path]
        assert info.metadata_version == meta["version"]
    assert sum(1 for _ in BagReader(path).messages()) == sum(EXPECTED[path].values())
    times = [m.log_time for m in BagReader(path).messages()]
    assert times == sorted(times)


@pytest.mark.parametrize("path", list(EXPECTED), ids=lambda p: p.name)
def test_info_cli_prints_the_counts(path):
    res = subprocess.run(ORCH + ["info", str(path)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert f"Messages:          {sum(EXPECTED[path].values())}" in res.stdout
    for topic, count in EXPECTED[path].items():
        line = next(l for l in res.stdout.splitlines() if f"Topic: {topic} " in l)
        assert f"Count: {count} " in line, line


def test_quirks_of_the_real_bags():
    # v8 integer-enum QoS (two publishers on /parameter_events) from the channel metadata
    pe = BagReader(ONLY_TOPICS).info.topic("/parameter_events")
    assert len(pe.offered_qos_profiles) == 2
    assert pe.offered_qos_profiles[0]["reliability"] == "reliable"
    assert pe.offered_qos_profiles[0]["durability"] == "volatile"
    assert BagReader(ONLY_TOPICS).info.ros_distro == "rolling"   # from the rosbag2 record
    # version 4, Foxy-era "infinite" durations in the channel metadata
    talker = BagReader(TALKER).info
    assert talker.metadata_version == 4
    assert talker.topic("/topic").offered_qos_profiles[0]["deadline"] == bag_qos.INFINITE
    assert talker.topic("/rosout").offered_qos_profiles[0]["lifespan"] == {"sec": 10, "nsec": 0}
    # version 7, no rosbag2 metadata record; raw .srv schema text is kept, never parsed
    assert BagReader(CDR_TEST).info.metadata_version == 7
    event = BagReader(WITH_SERVICES).info.topic("/test_service1/_service_event")
    assert event.type == "test_msgs/srv/BasicTypes_Event" and "---" in event.schema_text


def test_a_folder_of_two_unrelated_lone_mcaps_is_not_a_bag():
    res = subprocess.run(ORCH + ["info", str(LONE)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "not a bag" in res.stderr


# --- play (needs a graph) ---------------------------------------------------------------------

def _play_to_subscriber(tmp_path, node_processes, bag: Path, topic: str, type_name: str,
                        expect: int, *play_args: str) -> tuple[list[str], str]:
    sub = NodeProcess("tests.bag_graph", ["sub", "--out", str(tmp_path / "sub.json"), "--topic",
                                          f"{topic}:{type_name}", "--expect", str(expect),
                                          "--timeout", "60"],
                      tmp_path / "logs", name="sub")
    node_processes.append(sub)
    assert wait_until(lambda: "READY" in sub.stdout_path.read_text(), 60)
    res = subprocess.run(ORCH + ["play", str(bag), "--wait-for-subscribers", "30", *play_args],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    assert wait_until(lambda: (tmp_path / "sub.json").exists(), 60)
    time.sleep(0.1)
    return json.loads((tmp_path / "sub.json").read_text())[topic], res.stderr


@pytest.mark.ros
def test_play_parameter_events_and_skip_the_rest(tmp_path, node_processes):
    got, stderr = _play_to_subscriber(tmp_path, node_processes, ONLY_TOPICS, "/parameter_events",
                                      "rcl_interfaces/msg/ParameterEvent", 7)
    expected = [hashlib.sha1(m.data).hexdigest()
                for m in BagReader(ONLY_TOPICS).messages(topics=["/parameter_events"])]
    # other nodes of the graph (the subscriber itself) may publish parameter events too
    ours = [h for h in got if h in set(expected)]
    assert ours == expected
    warnings = [l for l in stderr.splitlines() if "warning: skipping" in l]
    assert warnings == ["play: warning: skipping /events/write_split: type "
                        "rosbag2_interfaces/msg/WriteSplitEvent is not installed"]


@pytest.mark.ros
def test_play_talker_strings(tmp_path, node_processes):
    got, _ = _play_to_subscriber(tmp_path, node_processes, TALKER, "/topic",
                                 "std_msgs/msg/String", 10, "--topics", "/topic")
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String
    expected = list(BagReader(TALKER).messages(topics=["/topic"]))
    assert got == [hashlib.sha1(m.data).hexdigest() for m in expected]
    assert deserialize_message(expected[0].data, String).data == "Hello, world! 0"


@pytest.mark.ros
def test_play_skips_every_test_msgs_topic_with_one_warning_each(tmp_path):
    res = subprocess.run(ORCH + ["play", str(WITH_SERVICES)], capture_output=True, text=True,
                         timeout=120, cwd=REPO)
    assert res.returncode == 0, res.stderr
    warnings = sorted(l for l in res.stderr.splitlines() if "warning: skipping" in l)
    assert warnings == sorted(
        f"play: warning: skipping {t}: type {ty} is not installed" for t, ty in [
            ("/events/write_split", "rosbag2_interfaces/msg/WriteSplitEvent"),
            ("/test_service1/_service_event", "test_msgs/srv/BasicTypes_Event"),
            ("/test_service2/_service_event", "test_msgs/srv/BasicTypes_Event"),
            ("/test_topic1", "test_msgs/msg/Strings"),
            ("/test_topic2", "test_msgs/msg/Strings")])
    assert "nothing to play" in res.stderr
