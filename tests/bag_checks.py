"""Independent checks of bag files, shared by the bag tests: mcap + mcap_ros2, and rosbags."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent
#: The real rosbag2 bags (in CI, shared/ is a sibling of the fresh clone).
REAL_BAGS = REPO.parent / "shared" / "data" / "rosbag2_real"


def mcap_file_of(bag_dir: Path) -> Path:
    files = sorted(Path(bag_dir).glob("*.mcap"))
    assert len(files) == 1, files
    return files[0]


def decode_with_mcap_ros2(mcap_path: Path) -> Counter:
    """Decode every message with mcap + mcap_ros2 (CRCs validated); per-topic counts."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    counts: Counter = Counter()
    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            assert decoded is not None
            counts[channel.topic] += 1
    return counts


def stamped_payloads(mcap_path: Path, topic: str) -> list[tuple[int, bytes]]:
    """``(stamp [ns], raw CDR payload)`` of every message on ``topic``, in log order, decoded with
    mcap + mcap_ros2: the header's stamp, or a Clock's ``clock``."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out = []
    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, _channel, message, decoded in reader.iter_decoded_messages(topics=[topic]):
            stamp = decoded.header.stamp if hasattr(decoded, "header") else decoded.clock
            out.append((stamp.sec * 1_000_000_000 + stamp.nanosec, bytes(message.data)))
    return out


def mcap_summary_counts(mcap_path: Path) -> dict[str, int]:
    from mcap.reader import make_reader

    with open(mcap_path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    by_id = summary.statistics.channel_message_counts
    return {ch.topic: by_id.get(cid, 0) for cid, ch in summary.channels.items()}


#: Most bytes rclpy.serialization.serialize_message leaves after the CDR payload.
SERIALIZE_MESSAGE_SLACK = 8


def rosbags_deserialize(typestore, raw: bytes, msgtype: str, strict: bool = True):
    """rosbags' CDR deserializer; strict (its own size check) unless told otherwise.

    Messages that travelled through the middleware (every live bag) are byte-exact and are
    read strictly. ``strict=False`` is only for bytes made in-process by
    ``rclpy.serialization.serialize_message``: it sizes its result with rmw's size estimate,
    which counts 8 bytes more than the payload after an empty ``float64[]`` (a JointState with empty velocity and effort is 8 bytes longer than its CDR), and
    rosbags' check allows 3 bytes of slack. Then at most 8 unread bytes are accepted.
    """
    from rosbags.serde import SerdeError

    try:
        return typestore.deserialize_cdr(raw, msgtype)
    except SerdeError as exc:
        if strict or "size mismatch" not in str(exc):
            raise
        msgdef = typestore.get_msgdef(msgtype)
        func = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
        message, pos = func(raw[4:], 0, msgdef.cls, typestore)
        unread = len(raw) - 4 - pos
        assert unread <= SERIALIZE_MESSAGE_SLACK, f"{unread} unexplained trailing bytes"
        return message


def read_with_rosbags(path: Path, strict: bool = True) -> Counter:
    """Read and deserialize every message with rosbags' AnyReader; per-topic counts."""
    from rosbags.highlevel import AnyReader

    counts: Counter = Counter()
    with AnyReader([Path(path)]) as reader:
        for connection, _t, raw in reader.messages():
            rosbags_deserialize(reader.typestore, raw, connection.msgtype, strict=strict)
            counts[connection.topic] += 1
        for connection in reader.connections:
            counts.setdefault(connection.topic, 0)
    return counts


def metadata_counts(bag_dir: Path) -> dict[str, int]:
    meta = yaml.safe_load((Path(bag_dir) / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    return {t["topic_metadata"]["name"]: t["message_count"]
            for t in info["topics_with_message_count"]}


def check_bag_independently(bag_dir: Path, strict: bool = True) -> dict[str, int]:
    """All the cross-checks of the issue; returns the per-topic counts they agree on.

    ``strict=False`` only for bags whose payloads come from ``serialize_message`` (see
    :func:`rosbags_deserialize`); recorded bags must pass strictly.
    """
    mcap_path = mcap_file_of(bag_dir)
    meta = metadata_counts(bag_dir)
    summary = mcap_summary_counts(mcap_path)
    assert summary == meta
    decoded = decode_with_mcap_ros2(mcap_path)
    assert {k: v for k, v in meta.items() if v} == dict(decoded)
    assert read_with_rosbags(bag_dir, strict) == Counter(meta)
    assert read_with_rosbags(mcap_path, strict) == Counter(meta)
    return meta
