"""A chunked MCAP writer with a fast message path, for :mod:`~ballbot_msgs_py.bag.writer`. Pure: no rclpy.

The ``mcap`` package's ``Writer`` spends ~25 us of Python per message (a dataclass and a dozen
small writes); this writer appends one packed header and the data to the open chunk (~3 us) and
uses ``mcap.records`` for every other record, so the file layout is the one the library writes:

    magic, Header,
    (Chunk [Schema|Channel|Message...], MessageIndex per channel)*, Metadata*,
    DataEnd,
    summary: Schema*, Channel*, Statistics, ChunkIndex*, MetadataIndex*, SummaryOffset*,
    Footer, magic

A chunk is written (and the stream flushed) only by :meth:`McapStreamWriter.flush_chunk`; the
caller decides when. Schema and channel records go into the open chunk, so every finished chunk
holds the definitions its messages need, as seen from the start of the file.
"""

from __future__ import annotations

import struct
import zlib
from typing import BinaryIO

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Metadata,
                          MetadataIndex, MessageIndex, Schema, Statistics, SummaryOffset)

MAGIC = b"\x89MCAP0\r\n"
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish


def _encode(record) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def _compressor(name: str):
    if name == "":
        return lambda data: data
    if name == "zstd":
        import zstandard
        return zstandard.ZstdCompressor().compress
    if name == "lz4":
        import lz4.frame
        return lz4.frame.compress
    raise ValueError(f"unknown compression {name!r}")


class McapStreamWriter:
    """Write an MCAP file to a binary stream. ``compression`` is "", "zstd" or "lz4"."""

    def __init__(self, stream: BinaryIO, *, profile: str, library: str, compression: str = ""):
        self._stream = stream
        self._pos = 0
        self.compression = compression
        self._compress = _compressor(compression)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self._chunk = bytearray()
        self._chunk_messages = 0
        self._chunk_start = 0
        self._chunk_end = 0
        self._index: dict[int, list[tuple[int, int]]] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self.message_count = 0
        self.channel_counts: dict[int, int] = {}
        self.start_time: int | None = None
        self.end_time: int | None = None
        self.finished = False
        self._write(MAGIC)
        self._write(_encode(Header(profile=profile, library=library)))

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._pos += len(data)

    # -- definitions --------------------------------------------------------------------------
    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self.schemas) + 1, data=data, encoding=encoding, name=name)
        self.schemas[schema.id] = schema
        self._chunk += _encode(schema)
        return schema.id

    def add_channel(self, topic: str, message_encoding: str, schema_id: int,
                    metadata: dict[str, str]) -> int:
        channel = Channel(id=len(self.channels) + 1, topic=topic,
                          message_encoding=message_encoding, metadata=dict(metadata),
                          schema_id=schema_id)
        self.channels[channel.id] = channel
        self.channel_counts[channel.id] = 0
        self._chunk += _encode(channel)
        return channel.id

    # -- messages -----------------------------------------------------------------------------
    def add_message(self, channel_id: int, log_time: int, publish_time: int, data: bytes,
                    sequence: int = 0) -> None:
        chunk = self._chunk
        offset = len(chunk)
        chunk += _MESSAGE_HEAD.pack(0x05, 22 + len(data), channel_id, sequence, log_time,
                                    publish_time)
        chunk += data
        entries = self._index.get(channel_id)
        if entries is None:
            entries = self._index[channel_id] = []
        entries.append((log_time, offset))
        if self._chunk_messages == 0:
            self._chunk_start = self._chunk_end = log_time
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        elif log_time > self._chunk_end:
            self._chunk_end = log_time
        self._chunk_messages += 1
        self.channel_counts[channel_id] += 1

    @property
    def chunk_bytes(self) -> int:
        """Bytes in the open chunk."""
        return len(self._chunk)

    @property
    def chunk_messages(self) -> int:
        return self._chunk_messages

    def flush_chunk(self) -> bool:
        """Write the open chunk and its message indexes, flush the stream. False if empty."""
        if self._chunk_messages == 0:
            self._stream.flush()
            return False
        records = bytes(self._chunk)
        compressed = self._compress(records)
        chunk = _encode(Chunk(compression=self.compression, data=compressed,
                              message_end_time=self._chunk_end,
                              message_start_time=self._chunk_start,
                              uncompressed_crc=zlib.crc32(records),
                              uncompressed_size=len(records)))
        chunk_start = self._pos
        self._write(chunk)
        index_start = self._pos
        offsets: dict[int, int] = {}
        for channel_id, entries in self._index.items():
            offsets[channel_id] = self._pos
            self._write(_encode(MessageIndex(channel_id=channel_id, records=entries)))
        self._chunk_indexes.append(ChunkIndex(
            chunk_length=len(chunk), chunk_start_offset=chunk_start,
            compression=self.compression, compressed_size=len(compressed),
            message_end_time=self._chunk_end, message_index_length=self._pos - index_start,
            message_index_offsets=offsets, message_start_time=self._chunk_start,
            uncompressed_size=len(records)))
        self.message_count += self._chunk_messages
        if self.start_time is None or self._chunk_start < self.start_time:
            self.start_time = self._chunk_start
        if self.end_time is None or self._chunk_end > self.end_time:
            self.end_time = self._chunk_end
        self._chunk = bytearray()
        self._index = {}
        self._chunk_messages = 0
        self._stream.flush()
        return True

    # -- the end ------------------------------------------------------------------------------
    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self.flush_chunk()
        record = _encode(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(record),
                                                    name=name))
        self._write(record)

    def finish(self) -> None:
        """Write the last chunk, DataEnd, the summary and the footer; flush the stream."""
        self.flush_chunk()
        self._write(_encode(DataEnd(data_section_crc=0)))
        summary_start = self._pos
        summary = bytearray()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records) -> None:
            start = summary_start + len(summary)
            for r in records:
                summary.extend(_encode(r))
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=start,
                                         group_length=summary_start + len(summary) - start))

        group(Opcode.SCHEMA, self.schemas.values())
        group(Opcode.CHANNEL, self.channels.values())
        group(Opcode.STATISTICS, [Statistics(
            attachment_count=0, channel_count=len(self.channels),
            channel_message_counts={k: v for k, v in self.channel_counts.items() if v},
            chunk_count=len(self._chunk_indexes), message_count=self.message_count,
            message_end_time=self.end_time or 0, message_start_time=self.start_time or 0,
            metadata_count=len(self._metadata_indexes), schema_count=len(self.schemas))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + len(summary)
        for o in offsets:
            summary.extend(_encode(o))
        crc = zlib.crc32(bytes(summary))
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start,
                                     summary_offset_start), crc)
        self._write(bytes(summary))
        self._write(_encode(Footer(summary_start=summary_start,
                                   summary_offset_start=summary_offset_start, summary_crc=crc)))
        self._write(MAGIC)
        self._stream.flush()
        self.finished = True
