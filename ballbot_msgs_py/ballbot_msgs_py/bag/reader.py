"""Read rosbag2 MCAP bags: a bag directory or a lone ``.mcap`` file. Pure: no rclpy.

Handles what real rosbag2 bags contain: ``metadata.yaml`` versions 4 to 9 (QoS as an integer-enum
YAML string up to version 8, a string-enum sequence in 9), files without the ``rosbag2`` metadata
record, channels with no messages (whose schema and channel records exist only in the summary),
service-event schemas holding raw ``.srv`` text (never parsed here: the type name is all a
player needs), zstd/lz4 chunks.

Damaged input never raises anything but :class:`~ballbot_msgs_py.errors.BagError`, with one line
that names the file and the problem. A file whose summary is missing (truncated, or a recording
that was killed) is scanned record by record: every complete chunk is read, the rest is reported
in :attr:`BagInfo.problems` and :attr:`BagInfo.damaged` is set. Nothing readable at all (empty
file, random bytes, a directory without a bag) raises BagError.
"""

from __future__ import annotations

import heapq
import io
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

import yaml
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from ballbot_msgs_py.bag import offered_qos as bag_qos
from ballbot_msgs_py.errors import BagError
from ballbot_msgs_py.stamps import NS_PER_S

MAGIC = b"\x89MCAP0\r\n"
SUPPORTED_METADATA_VERSIONS = range(1, 10)


@dataclass
class TopicInfo:
    """One topic of a bag. ``offered_qos_profiles`` are version-9 dicts (see bag_qos)."""

    name: str
    type: str
    serialization_format: str = "cdr"
    message_count: int = 0
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_hash: str = ""
    schema_encoding: str = ""
    schema_text: str = ""


@dataclass
class BagMessage:
    topic: str
    type: str
    log_time: int
    publish_time: int
    data: bytes
    sequence: int = 0


@dataclass
class BagInfo:
    """What a bag holds (the readable part of it, when damaged)."""

    path: Path
    files: list[Path]
    storage_identifier: str = "mcap"
    metadata_version: int | None = None
    ros_distro: str = ""
    topics: list[TopicInfo] = field(default_factory=list)
    message_count: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    size_bytes: int = 0
    damaged: bool = False
    problems: list[str] = field(default_factory=list)
    chunks_read: int = 0
    profile: str = ""
    library: str = ""
    #: metadata.yaml missing or a file without its summary: ``ballbot bag reindex`` repairs it
    needs_reindex: bool = False

    @property
    def duration_ns(self) -> int:
        if self.start_ns is None or self.end_ns is None:
            return 0
        return self.end_ns - self.start_ns

    def topic(self, name: str) -> TopicInfo | None:
        for t in self.topics:
            if t.name == name:
                return t
        return None


def _err(path: Path, what: str) -> BagError:
    return BagError(f"{path}: {what}")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


# ---------------------------------------------------------------------------------------------
# one MCAP file
# ---------------------------------------------------------------------------------------------
@dataclass
class _ChunkRef:
    offset: int          # offset of the chunk record (opcode byte)
    start: int
    end: int


class _McapFile:
    """The scan of one MCAP file: schemas, channels, counts, chunk offsets, damage."""

    def __init__(self, path: Path, verify: bool = False):
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.counts: dict[int, int] = {}
        self.start: int | None = None
        self.end: int | None = None
        self.metadata: list[Metadata] = []
        self.header: Header | None = None
        self.chunks: list[_ChunkRef] = []
        self.loose: list[Message] = []      # messages outside chunks (unchunked files)
        self.indexed = False                # True: read through the summary (SeekingReader)
        self.problems: list[str] = []
        self.damaged = False
        try:
            self.size = path.stat().st_size
        except OSError as exc:
            raise _err(path, f"cannot read: {exc.strerror or exc}") from None
        if self.size == 0:
            raise _err(path, "empty file, not an MCAP bag")
        try:
            with open(path, "rb") as f:
                head = f.read(len(MAGIC))
                if head != MAGIC:
                    if len(head) < len(MAGIC) and MAGIC.startswith(head):
                        raise _err(path, f"truncated MCAP file ({self.size} bytes): nothing readable")
                    raise _err(path, "not an MCAP file (bad magic bytes)")
                f.seek(max(0, self.size - len(MAGIC)))
                tail_ok = f.read(len(MAGIC)) == MAGIC and self.size > 2 * len(MAGIC)
                if tail_ok and not verify and self._read_summary(f):
                    self.indexed = True
                    return
                self._scan(f, tail_ok)
        except OSError as exc:
            raise _err(path, f"cannot read: {exc.strerror or exc}") from None

    # -- fast path: the summary --------------------------------------------------------------
    def _read_summary(self, f) -> bool:
        try:
            f.seek(0)
            reader = SeekingReader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return False
            self.header = reader.get_header()
            self.schemas = dict(summary.schemas)
            self.channels = dict(summary.channels)
            stats = summary.statistics
            self.counts = {cid: int(n) for cid, n in stats.channel_message_counts.items()}
            if stats.message_count:
                self.start, self.end = stats.message_start_time, stats.message_end_time
            self.metadata = list(reader.iter_metadata())
            self.chunks = [_ChunkRef(ci.chunk_start_offset, ci.message_start_time,
                                     ci.message_end_time) for ci in summary.chunk_indexes]
            if stats.message_count and not summary.chunk_indexes:
                return False  # unchunked file: read it linearly
            return True
        except Exception:  # noqa: BLE001 - any parse failure of untrusted bytes: scan instead
            self.schemas, self.channels, self.counts, self.metadata = {}, {}, {}, []
            self.chunks, self.start, self.end = [], None, None
            return False

    # -- slow path: record by record ---------------------------------------------------------
    def _scan(self, f, tail_ok: bool) -> None:
        pos = len(MAGIC)
        f.seek(pos)
        finished = False
        failure = ""
        while True:
            head = f.read(9)
            if not head:
                break
            if len(head) < 9:
                failure = "file ends inside a record header"
                break
            opcode, length = struct.unpack("<BQ", head)
            if pos + 9 + length > self.size:
                failure = f"file ends inside a {_opcode_name(opcode)} record"
                break
            body = f.read(length)
            try:
                record = _parse_record(opcode, body)
                if isinstance(record, Chunk):
                    try:
                        self._take_chunk(record, pos)
                    except Exception as exc:  # noqa: BLE001 - bad chunk content, framing intact
                        self.damaged = True
                        self.problems.append(f"{self.path.name}: corrupt chunk at byte {pos} "
                                             f"skipped ({_first_line(exc)})")
                elif isinstance(record, Header):
                    self.header = record
                elif isinstance(record, Schema):
                    self.schemas[record.id] = record
                elif isinstance(record, Channel):
                    self.channels[record.id] = record
                elif isinstance(record, Message):
                    self.loose.append(record)
                    self._count(record)
                elif isinstance(record, Metadata):
                    self.metadata.append(record)
            except Exception as exc:  # noqa: BLE001 - the first bad record ends the readable part
                failure = f"bad {_opcode_name(opcode)} record ({_first_line(exc)})"
                break
            pos += 9 + length
            if opcode == Opcode.FOOTER:
                finished = f.read(len(MAGIC)) == MAGIC
                if not finished:
                    failure = "missing closing magic bytes"
                break
            if opcode == Opcode.DATA_END:
                finished = True  # the summary after it is not needed for the data
        n_msgs = sum(self.counts.values())
        summary = f"read {len(self.chunks)} complete chunk(s) with {n_msgs} message(s)"
        if failure and not finished:
            self.damaged = True
            self.problems.append(f"{self.path.name}: truncated or corrupt at byte {pos} of "
                                 f"{self.size}: {failure}; {summary}")
        elif not finished:
            self.damaged = True
            self.problems.append(f"{self.path.name}: ends at byte {pos} without a summary "
                                 f"(recording not finalized); {summary}")
        elif failure or not tail_ok:
            self.damaged = True
            what = failure or "missing closing magic bytes"
            self.problems.append(f"{self.path.name}: damaged summary section ({what}); {summary}")

    def _take_chunk(self, chunk: Chunk, offset: int) -> None:
        records = breakup_chunk(chunk, validate_crc=True)
        n = 0
        for r in records:
            if isinstance(r, Schema):
                self.schemas[r.id] = r
            elif isinstance(r, Channel):
                self.channels[r.id] = r
            elif isinstance(r, Message):
                self._count(r)
                n += 1
        if n:
            self.chunks.append(_ChunkRef(offset, chunk.message_start_time, chunk.message_end_time))

    def _count(self, m: Message) -> None:
        self.counts[m.channel_id] = self.counts.get(m.channel_id, 0) + 1
        if self.start is None or m.log_time < self.start:
            self.start = m.log_time
        if self.end is None or m.log_time > self.end:
            self.end = m.log_time

    # -- messages ----------------------------------------------------------------------------
    def messages(self, channel_ids: set[int] | None, start_ns: int | None,
                 end_ns: int | None) -> Iterator[tuple[Channel, Message]]:
        """Messages in log-time order (stable by file position for equal times)."""
        try:
            with open(self.path, "rb") as f:
                yield from self._ordered(f, channel_ids, start_ns, end_ns)
        except BagError:
            raise
        except OSError as exc:
            raise _err(self.path, f"cannot read: {exc.strerror or exc}") from None

    def _load_chunk(self, f, ref: _ChunkRef) -> list[Message]:
        try:
            f.seek(ref.offset)
            opcode, length = struct.unpack("<BQ", f.read(9))
            if opcode != 0x06:
                raise ValueError(f"expected a chunk record at byte {ref.offset}")
            chunk = Chunk.read(ReadDataStream(io.BytesIO(f.read(length))))
            return [r for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message)]
        except Exception as exc:  # noqa: BLE001 - corrupt chunk data
            raise _err(self.path, f"corrupt chunk at byte {ref.offset}: {_first_line(exc)}") \
                from None

    def _ordered(self, f, channel_ids, start_ns, end_ns) -> Iterator[tuple[Channel, Message]]:
        def keep(m: Message) -> bool:
            if channel_ids is not None and m.channel_id not in channel_ids:
                return False
            if start_ns is not None and m.log_time < start_ns:
                return False
            if end_ns is not None and m.log_time > end_ns:
                return False
            return True

        chunks = sorted((c for c in self.chunks
                         if not (start_ns is not None and c.end < start_ns)
                         and not (end_ns is not None and c.start > end_ns)),
                        key=lambda c: (c.start, c.offset))
        # Heap of pending messages: (log_time, chunk order, index, message). A chunk is opened
        # only when the earliest pending message is later than the chunk's first log time.
        heap: list[tuple[int, int, int, Message]] = []
        loose = [m for m in self.loose if keep(m)]
        for i, m in enumerate(loose):
            heap.append((m.log_time, -1, i, m))
        heapq.heapify(heap)
        next_chunk = 0
        while heap or next_chunk < len(chunks):
            if next_chunk < len(chunks) and (not heap or chunks[next_chunk].start <= heap[0][0]):
                ref = chunks[next_chunk]
                for i, m in enumerate(self._load_chunk(f, ref)):
                    if keep(m):
                        heapq.heappush(heap, (m.log_time, next_chunk, i, m))
                next_chunk += 1
                continue
            _, _, _, m = heapq.heappop(heap)
            channel = self.channels.get(m.channel_id)
            if channel is not None:
                yield channel, m


_PARSERS = {
    Opcode.HEADER: Header.read, Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read, Opcode.METADATA: Metadata.read, Opcode.DATA_END: DataEnd.read,
    Opcode.FOOTER: Footer.read,
}


def _parse_record(opcode: int, body: bytes):
    """Parse one data-section record; None for the ones a scan does not need."""
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.MESSAGE:
        return Message.read(stream, len(body))
    parser = _PARSERS.get(opcode)
    return parser(stream) if parser else None


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"unknown (0x{opcode:02x})"


# ---------------------------------------------------------------------------------------------
# metadata.yaml
# ---------------------------------------------------------------------------------------------
def _load_metadata_yaml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise _err(path, f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise _err(path, "not a text file") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise _err(path, f"invalid YAML: {_first_line(exc)}") from None
    if not isinstance(data, dict) or not isinstance(data.get("rosbag2_bagfile_information"), dict):
        raise _err(path, "not a rosbag2 metadata file (no 'rosbag2_bagfile_information')")
    info = data["rosbag2_bagfile_information"]
    version = info.get("version")
    if not isinstance(version, int) or version not in SUPPORTED_METADATA_VERSIONS:
        raise _err(path, f"unsupported metadata version {version!r} (supported: 1 to 9)")
    return info


# ---------------------------------------------------------------------------------------------
# the bag
# ---------------------------------------------------------------------------------------------
class BagReader:
    """A bag directory (``metadata.yaml`` + ``*.mcap``) or a lone ``.mcap`` file."""

    def __init__(self, path: str | os.PathLike, *, verify: bool = False):
        """Open and index the bag. ``verify`` reads every chunk (CRCs) instead of the summary."""
        self.path = Path(path)
        if not self.path.exists():
            raise _err(self.path, "no such file or directory")
        meta: dict[str, Any] | None = None
        problems: list[str] = []
        if self.path.is_dir():
            meta_path = self.path / "metadata.yaml"
            if meta_path.is_file():
                meta = _load_metadata_yaml(meta_path)
                storage = str(meta.get("storage_identifier", ""))
                if storage and storage != "mcap":
                    raise _err(self.path, f"storage '{storage}' is not supported (only mcap)")
                if meta.get("compression_mode") == "file":
                    raise _err(self.path, "file-compressed bags are not supported")
                rel = meta.get("relative_file_paths") or [
                    f.get("path") for f in meta.get("files") or [] if isinstance(f, dict)]
                files = [self._resolve(str(r)) for r in rel if r]
                if not files:
                    raise _err(meta_path, "lists no bag files")
            else:
                found = sorted(p for p in self.path.glob("*.mcap") if p.is_file())
                own = _split_files(self.path, found)
                if own:
                    files = own
                elif len(found) == 1:
                    files = found
                elif found:
                    raise _err(self.path, f"not a bag: no metadata.yaml and {len(found)} unrelated "
                                          f".mcap files; open one of them instead")
                else:
                    raise _err(self.path, "not a bag: no metadata.yaml and no .mcap file")
                problems.append("metadata.yaml missing (recording not finalized?); "
                                "reading the .mcap file(s) alone")
        elif self.path.is_file():
            files = [self.path]
        else:
            raise _err(self.path, "not a regular file or directory")
        self._files = [_McapFile(p, verify) for p in files]
        self.info = self._build_info(files, meta, problems)
        self.info.needs_reindex = self.info.damaged or (self.path.is_dir() and meta is None)

    def _resolve(self, rel: str) -> Path:
        p = self.path / rel
        if p.is_file():
            return p
        # bags copied around sometimes keep paths relative to the old parent directory
        alt = self.path / Path(rel).name
        if alt.is_file():
            return alt
        raise _err(self.path, f"bag file '{rel}' listed in metadata.yaml is missing")

    def _build_info(self, files: list[Path], meta: dict[str, Any] | None,
                    problems: list[str]) -> BagInfo:
        info = BagInfo(path=self.path, files=files)
        info.size_bytes = sum(mf.size for mf in self._files)
        meta_topics: dict[str, dict[str, Any]] = {}
        meta_counts: dict[str, int] = {}
        if meta is not None:
            info.metadata_version = int(meta["version"])
            info.storage_identifier = str(meta.get("storage_identifier") or "mcap")
            info.ros_distro = str(meta.get("ros_distro") or "")
            for entry in meta.get("topics_with_message_count") or []:
                tm = entry.get("topic_metadata") if isinstance(entry, dict) else None
                if isinstance(tm, dict) and tm.get("name"):
                    meta_topics[str(tm["name"])] = tm
                    meta_counts[str(tm["name"])] = int(entry.get("message_count") or 0)
        topics: dict[str, TopicInfo] = {}
        for mf in self._files:
            info.damaged |= mf.damaged
            problems.extend(mf.problems)
            info.chunks_read += len(mf.chunks)
            if mf.header is not None and not info.profile:
                info.profile, info.library = mf.header.profile, mf.header.library
            if not info.ros_distro:
                info.ros_distro = _distro_from_records(mf.metadata)
            for cid, ch in sorted(mf.channels.items()):
                t = topics.get(ch.topic)
                schema = mf.schemas.get(ch.schema_id)
                if t is None:
                    t = TopicInfo(name=ch.topic, type=schema.name if schema else "",
                                  serialization_format=ch.message_encoding)
                    if schema is not None:
                        t.schema_encoding = schema.encoding
                        t.schema_text = schema.data.decode("utf-8", errors="replace")
                    t.type_hash = ch.metadata.get("topic_type_hash", "")
                    qos_text = ch.metadata.get("offered_qos_profiles")
                    if qos_text:
                        try:
                            t.offered_qos_profiles = bag_qos.parse_profiles(qos_text)
                        except BagError as exc:
                            problems.append(f"{ch.topic}: channel QoS ignored: {exc}")
                    topics[ch.topic] = t
                t.message_count += mf.counts.get(cid, 0)
            if mf.start is not None:
                info.start_ns = mf.start if info.start_ns is None else min(info.start_ns, mf.start)
            if mf.end is not None:
                info.end_ns = mf.end if info.end_ns is None else max(info.end_ns, mf.end)
        for name, tm in meta_topics.items():
            t = topics.get(name)
            if t is None:
                t = TopicInfo(name=name, type=str(tm.get("type") or ""),
                              serialization_format=str(tm.get("serialization_format") or "cdr"))
                topics[name] = t
            if not t.type:
                t.type = str(tm.get("type") or "")
            if not t.type_hash:
                t.type_hash = str(tm.get("type_description_hash") or "")
            if not t.offered_qos_profiles:
                try:
                    t.offered_qos_profiles = bag_qos.parse_profiles(tm.get("offered_qos_profiles"))
                except BagError as exc:
                    problems.append(f"{name}: metadata.yaml QoS ignored: {exc}")
            if not info.damaged and meta_counts.get(name, 0) != t.message_count:
                problems.append(f"{name}: metadata.yaml says {meta_counts.get(name, 0)} "
                                f"message(s), the file holds {t.message_count}")
        info.topics = sorted(topics.values(), key=lambda t: t.name)
        info.message_count = sum(t.message_count for t in info.topics)
        info.problems = problems
        return info

    @property
    def topics(self) -> list[TopicInfo]:
        return self.info.topics

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[BagMessage]:
        """All (readable) messages in log-time order, optionally filtered."""
        wanted = None if topics is None else set(topics)
        types = {t.name: t.type for t in self.info.topics}
        streams = []
        for order, mf in enumerate(self._files):
            ids = None if wanted is None else {
                cid for cid, ch in mf.channels.items() if ch.topic in wanted}
            streams.append(((m.log_time, order, ch.topic, m)
                            for ch, m in mf.messages(ids, start_ns, end_ns)))
        merged = streams[0] if len(streams) == 1 else heapq.merge(
            *streams, key=lambda x: (x[0], x[1]))
        for _, _, topic, m in merged:
            yield BagMessage(topic, types.get(topic, ""), m.log_time, m.publish_time,
                             bytes(m.data), m.sequence)


def _split_files(bag_dir: Path, found: list[Path]) -> list[Path]:
    """The ``<dir name>_<N>.mcap`` files rosbag2 (and BagWriter) name after the bag, in order."""
    prefix = bag_dir.resolve().name + "_"
    own = []
    for p in found:
        index = p.stem[len(prefix):] if p.stem.startswith(prefix) else ""
        if index.isdigit():
            own.append((int(index), p))
    return [p for _, p in sorted(own)]


def _distro_from_records(records: list[Metadata]) -> str:
    for rec in reversed(records):
        if rec.name == "rosbag2":
            text = rec.metadata.get("serialized_metadata", "")
            try:
                data = yaml.safe_load(text) if text else None
            except yaml.YAMLError:
                data = None
            if isinstance(data, dict) and data.get("ros_distro"):
                return str(data["ros_distro"])
            if rec.metadata.get("ROS_DISTRO"):
                return str(rec.metadata["ROS_DISTRO"])
    return ""


def reindex_hint(info: BagInfo) -> str:
    """One clause saying what is wrong with a bag and how to repair it (info and play)."""
    command = f"run 'ballbot bag reindex {info.path}'"
    if info.damaged:
        problem = next((p for p in info.problems if "truncated" in p or "without a summary" in p
                        or "corrupt" in p or "damaged" in p), info.problems[-1])
        return f"damaged bag: {problem}; {command} to rebuild its index"
    problem = next((p for p in info.problems if "metadata.yaml missing" in p), "not finalized")
    return f"bag needs reindexing ({problem}): {command}"


def read_info(path: str | os.PathLike) -> BagInfo:
    """Shorthand for ``BagReader(path).info``."""
    return BagReader(path).info


# ---------------------------------------------------------------------------------------------
# `ros2 bag info`-style text
# ---------------------------------------------------------------------------------------------
def _human_size(n: int) -> str:
    size = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{n} B"


def _stamp(ns: int | None) -> str:
    if ns is None:
        return "-"
    import datetime
    sec, rem = divmod(ns, NS_PER_S)
    try:
        dt = datetime.datetime.fromtimestamp(sec, tz=datetime.timezone.utc)
        text = dt.strftime("%b %d %Y %H:%M:%S") + f".{rem:09d} UTC"
    except (OverflowError, OSError, ValueError):
        text = "?"
    return f"{text} ({sec}.{rem:09d})"


def format_info(info: BagInfo) -> str:
    """The bag summary as ``ros2 bag info`` prints it (plus the damage, if any)."""
    dur = info.duration_ns
    lines = [
        f"Files:             {', '.join(p.name for p in info.files)}",
        f"Bag size:          {_human_size(info.size_bytes)}",
        f"Storage id:        {info.storage_identifier}",
        f"ROS Distro:        {info.ros_distro or '(unknown)'}",
        f"Duration:          {dur // NS_PER_S}.{dur % NS_PER_S:09d}s",
        f"Start:             {_stamp(info.start_ns)}",
        f"End:               {_stamp(info.end_ns)}",
        f"Messages:          {info.message_count}",
    ]
    width = max((len(t.name) for t in info.topics), default=0)
    twidth = max((len(t.type) for t in info.topics), default=0)
    for i, t in enumerate(info.topics):
        head = "Topic information: " if i == 0 else " " * 19
        lines.append(f"{head}Topic: {t.name:<{width}} | Type: {t.type or '?':<{twidth}} | "
                     f"Count: {t.message_count} | Serialization Format: {t.serialization_format}")
    if not info.topics:
        lines.append("Topic information: (none)")
    if info.damaged:
        lines.append(f"Readable part:     {info.message_count} message(s) in "
                     f"{info.chunks_read} complete chunk(s)")
    for p in info.problems:
        lines.append(f"Note:              {p}")
    return "\n".join(lines)
