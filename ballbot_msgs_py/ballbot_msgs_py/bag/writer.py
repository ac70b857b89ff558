"""Write rosbag2 (Jazzy) MCAP bags from serialized CDR messages. Pure: no rclpy.

A bag is a directory ``DIR`` holding ``DIR_0.mcap`` (named after the directory, as rosbag2 does)
and, once the writer is closed, ``metadata.yaml``. The MCAP file is what rosbag2's MCAP storage
plugin writes:

- header profile ``ros2``; one schema per type, encoding ``ros2msg`` (:mod:`msg_definitions`);
- one channel per topic, message encoding ``cdr``, metadata ``offered_qos_profiles`` (the
  version-9 YAML string of the publishers' offered profiles) and ``topic_type_hash``;
- messages with ``log_time`` = receive time and ``publish_time`` = send time, data untouched;
- chunked, with message indexes, chunk indexes, statistics and summary offsets;
- at close, a metadata record ``rosbag2`` with key ``serialized_metadata`` (the bag metadata as
  YAML) and ``metadata.yaml`` (version 9, ``storage_identifier: mcap``).

Crash safety: a chunk is finished and handed to the OS when it holds ``chunk_size`` bytes
(default 256 KiB) or its first message is ``flush_interval`` seconds old (default 0.5 s; the
recorder also calls :meth:`BagWriter.poll` from a timer, so an idle chunk is flushed too). After a
SIGKILL everything up to the last flushed chunk is on disk and :mod:`~ballbot_msgs_py.bag.reader` reads it; only
the summary, metadata record and metadata.yaml are missing.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import yaml

from ballbot_msgs_py.bag import offered_qos as bag_qos
from ballbot_msgs_py.errors import BagError
from ballbot_msgs_py.bag.mcap_stream import McapStreamWriter
from ballbot_msgs_py.bag.msg_definitions import message_definition, normalize_type_name
from ballbot_msgs_py.bag.msg_definitions import type_hash as type_hash_of

METADATA_VERSION = 9
DEFAULT_CHUNK_SIZE = 256 * 1024
DEFAULT_FLUSH_INTERVAL = 0.5
LIBRARY = "ballbot bag_writer"


@dataclass
class TopicRecord:
    """One topic of the bag being written."""

    name: str
    type: str
    channel_id: int
    offered_qos_profiles: list[dict[str, Any]]
    type_hash: str = ""
    serialization_format: str = "cdr"
    message_count: int = 0


@dataclass
class WriterStats:
    messages: int = 0
    bytes: int = 0
    chunks_flushed: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    per_topic: dict[str, int] = field(default_factory=dict)


class _IndentedDumper(yaml.SafeDumper):
    """Indent sequences under their key, as yaml-cpp (rosbag2) does."""

    def increase_indent(self, flow=False, indentless=False):  # noqa: D401 - PyYAML hook
        return super().increase_indent(flow, False)


def dump_yaml(data: Any) -> str:
    return yaml.dump(data, Dumper=_IndentedDumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=1 << 30)


def bag_metadata(topics, files, ros_distro: str = "jazzy",
                 custom_data: dict[str, str] | None = None) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping (version 9) of a bag.

    Parameters
    ----------
    topics : iterable of (name, type, serialization_format, offered_qos_profiles, type_hash,
        message_count)
    files : iterable of (relative path, start ns or None, end ns or None, message count)
        The bag's files in order; the bag's times and count are their union.
    """
    files = list(files)
    starts = [f[1] for f in files if f[1] is not None]
    ends = [f[2] for f in files if f[2] is not None]
    start = min(starts) if starts else 0
    duration = (max(ends) - start) if starts and ends else 0
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(int(f[3]) for f in files),
        "topics_with_message_count": [{
            "topic_metadata": {
                "name": name,
                "type": type_name,
                "serialization_format": fmt,
                "offered_qos_profiles": [dict(p) for p in profiles],
                "type_description_hash": type_hash,
            },
            "message_count": int(count),
        } for name, type_name, fmt, profiles, type_hash, count in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f[0] for f in files],
        "files": [{
            "path": path,
            "starting_time": {"nanoseconds_since_epoch": f_start if f_start is not None else 0},
            "duration": {"nanoseconds": (f_end - f_start) if f_start is not None else 0},
            "message_count": int(count),
        } for path, f_start, f_end, count in files],
        "custom_data": dict(custom_data or {}) or None,
        "ros_distro": ros_distro,
    }


def write_metadata_yaml(bag_dir: Path, meta: dict[str, Any]) -> None:
    """Write ``bag_dir/metadata.yaml`` atomically (temporary file, then rename)."""
    tmp = Path(bag_dir) / "metadata.yaml.tmp"
    tmp.write_text(dump_yaml({"rosbag2_bagfile_information": meta}), encoding="utf-8")
    os.replace(tmp, Path(bag_dir) / "metadata.yaml")


class BagWriter:
    """Write one rosbag2 MCAP bag. Use as a context manager or call :meth:`close`.

    ``bag_dir`` must not exist or be an empty directory. ``compression`` is ``None`` (rosbag2's
    default) or ``"zstd"``/``"lz4"``. ``ros_distro`` goes into the metadata.
    """

    def __init__(self, bag_dir: str | os.PathLike, *, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 flush_interval: float = DEFAULT_FLUSH_INTERVAL, compression: str | None = None,
                 ros_distro: str = "jazzy", custom_data: dict[str, str] | None = None):
        if chunk_size < 1024:
            raise BagError(f"chunk size {chunk_size} is too small (minimum 1024 bytes)")
        if flush_interval <= 0:
            raise BagError(f"flush interval must be positive, got {flush_interval}")
        self.path = Path(bag_dir)
        if self.path.exists():
            if not self.path.is_dir():
                raise BagError(f"{self.path}: exists and is not a directory")
            if any(self.path.iterdir()):
                raise BagError(f"{self.path}: output directory exists and is not empty")
        name = self.path.resolve().name or "bag"
        self.mcap_name = f"{name}_0.mcap"
        self.mcap_path = self.path / self.mcap_name
        self.chunk_size = int(chunk_size)
        self.flush_interval = float(flush_interval)
        self.ros_distro = ros_distro
        self.custom_data = dict(custom_data or {})
        if compression not in (None, "", "none", "zstd", "lz4"):
            raise BagError(f"unknown compression {compression!r} (use none, zstd or lz4)")
        self.compression = "" if compression in (None, "", "none") else compression
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            self._stream: BinaryIO = open(self.mcap_path, "wb")
        except OSError as exc:
            raise BagError(f"{self.path}: cannot create bag: {exc.strerror or exc}") from None
        self._mcap = McapStreamWriter(self._stream, profile="ros2", library=LIBRARY,
                                      compression=self.compression)
        self._stream.flush()  # the header is on disk at once: a killed recording is an MCAP file
        self._schemas: dict[str, int] = {}
        self.topics: dict[str, TopicRecord] = {}
        self._by_channel: dict[int, TopicRecord] = {}
        self.stats = WriterStats()
        self._chunk_opened: float | None = None
        self._closed = False

    # -- topics -------------------------------------------------------------------------------
    def add_topic(self, name: str, type_name: str, *,
                  offered_qos_profiles: list[dict[str, Any]] | None = None,
                  type_hash: str = "", serialization_format: str = "cdr") -> TopicRecord:
        """Register a topic (schema once per type, one channel per topic); return its record."""
        self._check_open()
        if name in self.topics:
            return self.topics[name]
        type_name = normalize_type_name(type_name)
        type_hash = type_hash or type_hash_of(type_name)
        profiles = [bag_qos.normalize_profile(p) for p in (offered_qos_profiles or [])]
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            definition = message_definition(type_name)
            schema_id = self._mcap.add_schema(type_name, definition.encoding, definition.data)
            self._schemas[type_name] = schema_id
        channel_id = self._mcap.add_channel(
            topic=name, message_encoding=serialization_format, schema_id=schema_id,
            metadata={"offered_qos_profiles": bag_qos.dump_profiles(profiles),
                      "topic_type_hash": type_hash or ""})
        record = TopicRecord(name, type_name, channel_id, profiles, type_hash or "",
                             serialization_format)
        self.topics[name] = record
        self._by_channel[channel_id] = record
        self.stats.per_topic.setdefault(name, 0)
        return record

    # -- messages -----------------------------------------------------------------------------
    def write(self, topic: str | TopicRecord, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None, sequence: int = 0) -> None:
        """Append one serialized message (bytes untouched) to the current chunk."""
        record = topic if isinstance(topic, TopicRecord) else self.topics.get(topic)
        if record is None:
            raise BagError(f"topic {topic!r} was not added to the bag")
        if self._closed:
            raise BagError(f"{self.path}: bag is closed")
        log_time_ns = int(log_time_ns)
        self._mcap.add_message(record.channel_id, log_time_ns,
                               log_time_ns if publish_time_ns is None else int(publish_time_ns),
                               data, sequence & 0xFFFFFFFF)
        record.message_count += 1
        st = self.stats
        st.messages += 1
        st.bytes += len(data)
        st.per_topic[record.name] += 1
        if st.start_ns is None or log_time_ns < st.start_ns:
            st.start_ns = log_time_ns
        if st.end_ns is None or log_time_ns > st.end_ns:
            st.end_ns = log_time_ns
        now = time.monotonic()
        if self._chunk_opened is None:
            self._chunk_opened = now
        if (self._mcap.chunk_bytes >= self.chunk_size
                or now - self._chunk_opened >= self.flush_interval):
            self.flush()

    def poll(self) -> None:
        """Flush the current chunk if it is older than ``flush_interval`` (call from a timer)."""
        if (not self._closed and self._chunk_opened is not None
                and time.monotonic() - self._chunk_opened >= self.flush_interval):
            self.flush()

    def flush(self) -> None:
        """Finish the current chunk (if it holds messages) and hand it to the OS."""
        self._check_open()
        if self._mcap.flush_chunk():
            self.stats.chunks_flushed += 1
        self._chunk_opened = None

    # -- metadata -----------------------------------------------------------------------------
    def metadata(self) -> dict[str, Any]:
        """The ``rosbag2_bagfile_information`` mapping (version 9) for the current state."""
        st = self.stats
        return bag_metadata(
            [(t.name, t.type, t.serialization_format, t.offered_qos_profiles, t.type_hash,
              t.message_count) for t in self.topics.values()],
            [(self.mcap_name, st.start_ns, st.end_ns, st.messages)],
            self.ros_distro, self.custom_data)

    def close(self) -> dict[str, Any]:
        """Finish the file (summary, ``rosbag2`` metadata record) and write metadata.yaml."""
        if self._closed:
            return self.metadata()
        try:
            self.flush()
            meta = self.metadata()
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(meta)})
            self._mcap.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
            self._stream.close()
            self._closed = True
            write_metadata_yaml(self.path, meta)
        except OSError as exc:
            self._closed = True
            raise BagError(f"{self.path}: cannot finish bag: {exc.strerror or exc}") from None
        return meta

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"{self.path}: bag is closed")

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
