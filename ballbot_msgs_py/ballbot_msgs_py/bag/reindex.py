"""``ballbot bag reindex BAG``: make a bag whole again from what is on disk. Pure: no rclpy.

What ``ros2 bag reindex`` does for a bag whose recorder never finished (killed, power lost): it
rebuilds ``metadata.yaml`` from the files. An MCAP file without its summary (chunk indexes,
statistics) is rewritten too, so that every reader, including the ones that need the summary
(``mcap`` ``get_summary``, seeking readers), can use it:

* every complete chunk is kept (read and CRC-checked by :mod:`ballbot_msgs_py.bag.reader`); a
  record cut off by the kill, and any chunk whose data is corrupt, are dropped;
* schemas and channels are copied as they are (type text, QoS profiles, type hash), messages
  with their bytes, times and sequence numbers untouched, in log-time order;
* the file gets a new summary, footer and ``rosbag2`` metadata record, written to a temporary
  file that replaces the original by rename (atomic): an interrupted reindex changes nothing.

A file that already has a valid summary is left as it is. ``metadata.yaml`` is then written
(also atomically) from all the bag's files.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from ballbot_msgs_py.bag import offered_qos as bag_qos
from ballbot_msgs_py.bag.mcap_stream import McapStreamWriter
from ballbot_msgs_py.bag.reader import _McapFile, _distro_from_records, _split_files
from ballbot_msgs_py.bag.writer import (DEFAULT_CHUNK_SIZE, LIBRARY, bag_metadata, dump_yaml,
                                        write_metadata_yaml)
from ballbot_msgs_py.errors import BagError


@dataclasses.dataclass
class ReindexResult:
    """What :func:`reindex` did."""

    path: Path
    files: list[Path]
    rewritten: list[Path]
    messages: int
    dropped: list[str]          # the problems found (what was cut off or skipped)
    metadata_written: bool


def bag_files(path: Path) -> list[Path]:
    """The MCAP files of a bag directory (``<name>_<N>.mcap``, or its one .mcap), or the file."""
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagError(f"{path}: no such file or directory")
    found = sorted(p for p in path.glob("*.mcap") if p.is_file())
    own = _split_files(path, found)
    if own:
        return own
    if len(found) == 1:
        return found
    if found:
        raise BagError(f"{path}: {len(found)} unrelated .mcap files; reindex one of them")
    raise BagError(f"{path}: not a bag: no .mcap file")


def _rewrite(scan: _McapFile, distro: str) -> int:
    """Write ``scan``'s readable content to a finished MCAP next to it, then rename it over."""
    path = scan.path
    tmp = path.with_name(path.name + ".reindex.tmp")
    header = scan.header
    count = 0
    try:
        with open(tmp, "wb") as stream:
            out = McapStreamWriter(stream, profile=header.profile if header else "ros2",
                                   library=header.library if header else LIBRARY)
            schema_ids = {old: out.add_schema(s.name, s.encoding, s.data)
                          for old, s in sorted(scan.schemas.items())}
            channel_ids = {}
            for old, ch in sorted(scan.channels.items()):
                channel_ids[old] = out.add_channel(ch.topic, ch.message_encoding,
                                                   schema_ids.get(ch.schema_id, 0),
                                                   dict(ch.metadata))
            for channel, msg in scan.messages(None, None, None):
                out.add_message(channel_ids[channel.id], msg.log_time, msg.publish_time,
                                bytes(msg.data), msg.sequence)
                count += 1
                if out.chunk_bytes >= DEFAULT_CHUNK_SIZE:
                    out.flush_chunk()
            meta = _file_metadata(scan, path.name, distro)
            out.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(meta)})
            out.finish()
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise BagError(f"{path}: cannot rewrite: {exc.strerror or exc}") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return count


def _topics(scans: list[_McapFile]) -> list[tuple]:
    """(name, type, format, profiles, hash, count) per topic over all files, by name."""
    topics: dict[str, list] = {}
    for scan in scans:
        for cid, ch in sorted(scan.channels.items()):
            entry = topics.get(ch.topic)
            if entry is None:
                schema = scan.schemas.get(ch.schema_id)
                try:
                    profiles = bag_qos.parse_profiles(ch.metadata.get("offered_qos_profiles"))
                except BagError:
                    profiles = []
                entry = topics[ch.topic] = [ch.topic, schema.name if schema else "",
                                            ch.message_encoding, profiles,
                                            ch.metadata.get("topic_type_hash", ""), 0]
            entry[5] += scan.counts.get(cid, 0)
    return [tuple(v) for _, v in sorted(topics.items())]


def _file_metadata(scan: _McapFile, name: str, distro: str) -> dict:
    return bag_metadata(_topics([scan]), [(name, scan.start, scan.end, sum(scan.counts.values()))],
                        distro)


def reindex(path: str | os.PathLike) -> ReindexResult:
    """Rebuild the summary of every unfinished MCAP file of ``path`` and its ``metadata.yaml``.

    ``path`` is a bag directory or a lone ``.mcap`` file (then no metadata.yaml is written).
    Raises BagError (one line) when nothing in it is readable.
    """
    path = Path(path)
    files = bag_files(path)
    scans = [_McapFile(f, verify=False) for f in files]
    distro = next((d for d in (_distro_from_records(s.metadata) for s in scans) if d), "jazzy")
    rewritten, problems = [], []
    for i, scan in enumerate(scans):
        if scan.indexed and not scan.damaged:
            continue
        problems.extend(scan.problems)
        _rewrite(scan, distro)
        rewritten.append(scan.path)
        scans[i] = _McapFile(scan.path, verify=False)
    messages = sum(sum(s.counts.values()) for s in scans)
    if path.is_dir():
        meta = bag_metadata(_topics(scans), [(s.path.name, s.start, s.end, sum(s.counts.values()))
                                             for s in scans], distro)
        try:
            write_metadata_yaml(path, meta)
        except OSError as exc:
            raise BagError(f"{path}: cannot write metadata.yaml: {exc.strerror or exc}") from None
    return ReindexResult(path, files, rewritten, messages, problems, path.is_dir())
