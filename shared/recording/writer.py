"""A chunked MCAP writer that is fast enough for the recorder and can close a chunk on demand.

Why not `mcap.writer.Writer`: it spends about 25 µs of Python per message (a record object, a
record builder, statistics kept field by field), which caps the recorder near 40,000 messages/s
before the bus has done anything, and it has no public way to end the current chunk, so a crash
loses up to a whole chunk (1 MiB: seconds of data). This writer packs each message with one
`struct` call into the open chunk, and `flush_chunk()` compresses the chunk, writes it with its
message indexes in one `write`, and flushes the stream: after that call everything so far is in
the file in a form that streaming readers read (MCAP spec: records are self-delimiting, and a
chunk is complete or absent).

Layout written (MCAP format version 0, https://mcap.dev/spec): magic, Header, then in the data
section attachments and metadata as they come and chunks (schemas and channels go into the chunk
where they are first used, so every chunk can be read by itself in order), each chunk followed by
one Message Index per channel; on `finish()` Data End, the summary (schemas, channels, statistics,
chunk, attachment and metadata indexes), summary offsets, Footer and magic. The caller chooses
the ids of schemas and channels, so `shared.recording.recover` can copy a file record for record.
Pure: no clocks, no threads; the caller owns the stream.
"""

from __future__ import annotations

import struct
import sys
import zlib
from array import array
from dataclasses import dataclass, field, replace
from typing import IO

import zstandard

from shared.recording.layout import (
    CHUNK_FIXED,
    MAGIC,
    MESSAGE,
    MESSAGE_FIXED_SIZE,
    MESSAGE_INDEX_ENTRY_SIZE,
    MESSAGE_INDEX_FIXED,
    MESSAGE_INDEX_PREFIX_SIZE,
    OP_ATTACHMENT,
    OP_ATTACHMENT_INDEX,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
    OP_SUMMARY_OFFSET,
    RECORD,
    U16,
    U32,
    U64,
)

try:
    import lz4.frame as lz4_frame
except ImportError:  # lz4 is optional in mcap too; zstd is the default
    lz4_frame = None

COMPRESSIONS = ("zstd", "lz4", "none")

_LITTLE = sys.byteorder == "little"
# a chunk record's prefix and fields with the name "zstd", and the frame headers zstd or lz4 add
_CHUNK_OVERHEAD = RECORD.size + CHUNK_FIXED.size + U32.size + len("zstd") + U64.size + 32


def _str(s: str) -> bytes:
    b = s.encode()
    return U32.pack(len(b)) + b


def _bytes32(b: bytes) -> bytes:
    return U32.pack(len(b)) + b


def _map(d: dict[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in d.items())
    return U32.pack(len(body)) + body


def record(opcode: int, content: bytes) -> bytes:
    return RECORD.pack(opcode, len(content)) + content


def schema_record(schema_id: int, name: str, encoding: str, data: bytes) -> bytes:
    return record(OP_SCHEMA, U16.pack(schema_id) + _str(name) + _str(encoding) + _bytes32(data))


def channel_record(channel_id: int, schema_id: int, topic: str, message_encoding: str,
                   metadata: dict[str, str]) -> bytes:
    return record(OP_CHANNEL, struct.pack("<HH", channel_id, schema_id) + _str(topic) + _str(message_encoding)
                  + _map(metadata))


@dataclass
class _Stats:
    message_count: int = 0
    start_ns: int = 0
    end_ns: int = 0
    per_channel: dict[int, int] = field(default_factory=dict)


class McapWriter:
    """Write an MCAP file to `stream`: `start()`, schemas/channels/messages, `flush_chunk()` as often as
    wanted, `finish()`. Messages are buffered in the open chunk until it reaches `chunk_size_bytes`
    or `flush_chunk()` is called."""

    def __init__(self, stream: IO[bytes], *, chunk_size_bytes: int = 1 << 20, compression: str = "zstd",
                 zstd_level: int = 3):
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {list(COMPRESSIONS)}, not {compression!r}")
        if compression == "lz4" and lz4_frame is None:
            raise ValueError("compression 'lz4' needs the lz4 package, which is not installed")
        if chunk_size_bytes < 1:
            raise ValueError(f"chunk_size_bytes must be >= 1, not {chunk_size_bytes}")
        self._out = stream
        self._pos = 0                       # bytes written so far: the file offset of the next record
        self.chunk_size_bytes = chunk_size_bytes
        self.compression = compression
        self._zstd = zstandard.ZstdCompressor(level=zstd_level) if compression == "zstd" else None
        self._schemas: dict[int, bytes] = {}           # id -> schema record
        self._channels: dict[int, bytes] = {}          # id -> channel record
        self._pending_defs: list[bytes] = []           # schema/channel records not yet in a written chunk
        self._chunk = bytearray()
        self._chunk_index: dict[int, array[int]] = {}      # channel id -> flat (log time, offset) pairs
        self._chunk_start_ns = 0
        self._chunk_end_ns = 0
        self._chunk_messages = 0
        self._chunk_sorted = True
        self._chunk_last_ns = 0
        # the summary's chunk indexes, encoded as each chunk is written: a long run has thousands of
        # chunks, and as records they take 235 bytes each, a sixth of the same fields as Python objects
        self._chunk_indexes: list[bytes] = []
        self._attachment_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._attachment_count = 0
        self._metadata_count = 0
        self._stats = _Stats()   # the span of the chunks written; counts of every message added
        self.started = False
        self.finished = False

    # --- writing ------------------------------------------------------------------------------

    def _write(self, data: bytes | bytearray) -> None:
        self._out.write(data)
        self._pos += len(data)

    def start(self, profile: str, library: str) -> None:
        self._write(MAGIC + record(OP_HEADER, _str(profile) + _str(library)))
        self.started = True

    def add_schema(self, schema_id: int, name: str, encoding: str, data: bytes) -> None:
        """Register a schema (id >= 1); its record goes into the chunk of the first message that needs it."""
        if not 1 <= schema_id <= 0xFFFF or schema_id in self._schemas:
            raise ValueError(f"schema id {schema_id} is out of range or already used")
        rec = schema_record(schema_id, name, encoding, data)
        self._schemas[schema_id] = rec
        self._pending_defs.append(rec)

    def add_channel(self, channel_id: int, topic: str, message_encoding: str, schema_id: int,
                    metadata: dict[str, str] | None = None) -> None:
        if not 0 <= channel_id <= 0xFFFF or channel_id in self._channels:
            raise ValueError(f"channel id {channel_id} is out of range or already used")
        if schema_id and schema_id not in self._schemas:
            raise ValueError(f"channel {topic!r} names schema {schema_id}, which is not registered")
        rec = channel_record(channel_id, schema_id, topic, message_encoding, metadata or {})
        self._channels[channel_id] = rec
        self._pending_defs.append(rec)

    def add_message(self, channel_id: int, sequence: int, log_time_ns: int, publish_time_ns: int,
                    data: bytes) -> None:
        chunk = self._chunk
        if self._pending_defs:
            for rec in self._pending_defs:
                chunk += rec
            self._pending_defs.clear()
        idx = self._chunk_index.get(channel_id)
        if idx is None:
            if channel_id not in self._channels:
                raise ValueError(f"message on channel {channel_id}, which is not registered")
            idx = self._chunk_index[channel_id] = array("Q")
        idx.append(log_time_ns)
        idx.append(len(chunk))
        chunk += MESSAGE.pack(OP_MESSAGE, MESSAGE_FIXED_SIZE + len(data), channel_id, sequence & 0xFFFFFFFF,
                               log_time_ns, publish_time_ns)
        chunk += data
        if self._chunk_messages == 0:
            self._chunk_start_ns = self._chunk_end_ns = log_time_ns
        elif log_time_ns < self._chunk_start_ns:
            self._chunk_start_ns = log_time_ns
        elif log_time_ns > self._chunk_end_ns:
            self._chunk_end_ns = log_time_ns
        if log_time_ns < self._chunk_last_ns:
            self._chunk_sorted = False
        self._chunk_last_ns = log_time_ns
        self._chunk_messages += 1
        st = self._stats
        st.message_count += 1
        st.per_channel[channel_id] = st.per_channel.get(channel_id, 0) + 1
        if len(chunk) >= self.chunk_size_bytes:
            self.flush_chunk()

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int, create_time_ns: int) -> None:
        """Written at once, outside any chunk (attachments are never chunked)."""
        self._end_chunk()
        body = struct.pack("<QQ", log_time_ns, create_time_ns) + _str(name) + _str(media_type) \
            + U64.pack(len(data)) + data
        rec = record(OP_ATTACHMENT, body + U32.pack(zlib.crc32(body)))
        offset = self._pos
        self._write(rec)
        self._attachment_count += 1
        self._attachment_indexes.append(record(OP_ATTACHMENT_INDEX, struct.pack(
            "<QQQQQ", offset, len(rec), log_time_ns, create_time_ns, len(data)) + _str(name) + _str(media_type)))
        self._out.flush()

    def add_metadata(self, name: str, metadata: dict[str, str]) -> None:
        """Written at once, outside any chunk."""
        self._end_chunk()
        rec = record(OP_METADATA, _str(name) + _map({str(k): str(v) for k, v in metadata.items()}))
        offset = self._pos
        self._write(rec)
        self._metadata_count += 1
        self._metadata_indexes.append(record(OP_METADATA_INDEX, struct.pack("<QQ", offset, len(rec)) + _str(name)))
        self._out.flush()

    @property
    def buffered_messages(self) -> int:
        """Messages in the open chunk: what a crash now would lose."""
        return self._chunk_messages

    @property
    def size_bytes(self) -> int:
        """An upper bound of the file's size if the open chunk were written now (summary and footer
        not counted): the chunk counted uncompressed, plus its record header, its message indexes
        (16 bytes a message, 15 a channel) and the framing zstd or lz4 add to data they cannot
        shrink (under 0.1 %), so a part kept below a limit by this stays below it once written."""
        size = self._pos + sum(len(r) for r in self._pending_defs)
        if self._chunk_messages:
            n = len(self._chunk)
            size += n + _CHUNK_OVERHEAD + n // 1000 + MESSAGE_INDEX_ENTRY_SIZE * self._chunk_messages \
                + MESSAGE_INDEX_PREFIX_SIZE * len(self._chunk_index)
        return size

    @property
    def stats(self) -> _Stats:
        """Message counts and the log-time span of every message added so far: the span of the written
        chunks joined with the open one's (kept per chunk, so that a message updates one span, not two)."""
        st = self._stats
        if self._chunk_messages == 0:
            return st
        if st.message_count == self._chunk_messages:   # every message is in the open chunk
            return replace(st, start_ns=self._chunk_start_ns, end_ns=self._chunk_end_ns)
        return replace(st, start_ns=min(st.start_ns, self._chunk_start_ns), end_ns=max(st.end_ns, self._chunk_end_ns))

    def flush_chunk(self) -> None:
        """End the open chunk (if it holds messages), write it and its indexes, and flush the stream."""
        self._end_chunk()
        self._out.flush()

    def _end_chunk(self) -> None:
        if self._chunk_messages == 0:
            return
        raw = bytes(self._chunk)
        if self.compression == "zstd":
            assert self._zstd is not None
            compressed, name = self._zstd.compress(raw), "zstd"
        elif self.compression == "lz4":
            compressed, name = lz4_frame.compress(raw), "lz4"
        else:
            compressed, name = raw, ""
        body = CHUNK_FIXED.pack(self._chunk_start_ns, self._chunk_end_ns, len(raw), zlib.crc32(raw)) \
            + _str(name) + U64.pack(len(compressed))
        chunk_offset = self._pos
        chunk_len = RECORD.size + len(body) + len(compressed)
        parts = [RECORD.pack(OP_CHUNK, len(body) + len(compressed)), body, compressed]
        index_offsets: dict[int, int] = {}
        at = chunk_offset + chunk_len
        for cid, pairs in self._chunk_index.items():
            if not self._chunk_sorted:
                items = sorted(zip(pairs[0::2], pairs[1::2], strict=True))
                pairs = array("Q", [v for pair in items for v in pair])
            if not _LITTLE:
                pairs.byteswap()
            payload = pairs.tobytes()
            rec = RECORD.pack(OP_MESSAGE_INDEX, MESSAGE_INDEX_FIXED.size + len(payload)) \
                + MESSAGE_INDEX_FIXED.pack(cid, len(payload)) + payload
            index_offsets[cid] = at
            at += len(rec)
            parts.append(rec)
        # one write: a chunk and its indexes reach the file together or (killed mid-call) not at all
        self._write(b"".join(parts))
        offsets = b"".join(struct.pack("<HQ", cid, off) for cid, off in sorted(index_offsets.items()))
        self._chunk_indexes.append(record(OP_CHUNK_INDEX, struct.pack(
            "<QQQQ", self._chunk_start_ns, self._chunk_end_ns, chunk_offset, chunk_len) + U32.pack(len(offsets))
            + offsets + U64.pack(at - chunk_offset - chunk_len) + _str(name)
            + struct.pack("<QQ", len(compressed), len(raw))))
        self._stats = self.stats
        self._chunk = bytearray()
        self._chunk_index = {}
        self._chunk_messages = 0
        self._chunk_sorted = True
        self._chunk_last_ns = 0

    def finish(self) -> None:
        """Write the last chunk, the summary and the footer; the caller closes the stream. Idempotent."""
        if self.finished:
            return
        self._end_chunk()
        if self._pending_defs:   # schemas/channels that never carried a message still belong in the file
            self._write(b"".join(self._pending_defs))
            self._pending_defs.clear()
        self._write(record(OP_DATA_END, U32.pack(0)))   # 0: data section CRC not computed
        summary_start = self._pos
        groups: list[tuple[int, bytes]] = [
            (OP_SCHEMA, b"".join(self._schemas[k] for k in sorted(self._schemas))),
            (OP_CHANNEL, b"".join(self._channels[k] for k in sorted(self._channels))),
            (OP_STATISTICS, self._statistics()),
            (OP_CHUNK_INDEX, b"".join(self._chunk_indexes)),
            (OP_ATTACHMENT_INDEX, b"".join(self._attachment_indexes)),
            (OP_METADATA_INDEX, b"".join(self._metadata_indexes)),
        ]
        summary = bytearray()
        offsets = bytearray()
        for opcode, data in groups:
            if data:
                at = summary_start + len(summary)
                offsets += record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", opcode, at, len(data)))
                summary += data
        summary_offset_start = summary_start + len(summary) if offsets else 0
        footer_head = RECORD.pack(OP_FOOTER, 8 + 8 + 4) + struct.pack("<QQ", summary_start, summary_offset_start)
        crc = zlib.crc32(bytes(summary) + bytes(offsets) + footer_head)
        self._write(bytes(summary) + bytes(offsets) + footer_head + U32.pack(crc) + MAGIC)
        self._out.flush()
        self.finished = True

    def _statistics(self) -> bytes:
        st = self.stats
        counts = b"".join(struct.pack("<HQ", cid, n) for cid, n in sorted(st.per_channel.items()))
        return record(OP_STATISTICS, struct.pack("<QHIIIIQQ", st.message_count, len(self._schemas), len(self._channels),
                                                 self._attachment_count, self._metadata_count,
                                                 len(self._chunk_indexes), st.start_ns, st.end_ns)
                      + U32.pack(len(counts)) + counts)
