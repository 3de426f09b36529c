"""Recovering an unfinished recording: the records of an MCAP file without a footer, read in
order, rewritten into a complete file.

A recorder killed with -9 (or a power cut) leaves a file that ends after its last flushed chunk,
or inside a chunk it was writing, with no summary and no footer. `scan_records` reads it as a
streaming reader does, keeps every chunk that is whole (length, CRC, compression intact), skips a
corrupt one (as `mcap recover` does) and stops at the first record that is truncated or cannot be
framed; `recover` writes what it kept with `McapWriter`, a fresh summary, `rosbag2` metadata and a
`mason.recovery` record saying what was kept and lost. `mason recover` (tools/recover.py) and the
launcher, after a recorder it restarts was killed, call it.
"""

from __future__ import annotations

import io
import os
import shutil
import tempfile
import zlib
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.data_stream import ReadDataStream
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    Schema,
)
from mcap.stream_reader import breakup_chunk

from shared.recording.format import RAW_ENCODING
from shared.recording.layout import (
    MAGIC,
    OP_ATTACHMENT,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_SCHEMA,
    OPCODE_NAMES,
    RECORD,
    U32,
)
from shared.recording.reader import READ_ERRORS, BadInput, describe_error, os_errors
from shared.recording.rosbag2 import ROSBAG2_METADATA, rosbag2_metadata
from shared.recording.writer import McapWriter

_READERS: dict[int, Any] = {OP_HEADER: Header.read, OP_FOOTER: Footer.read, OP_SCHEMA: Schema.read,
                            OP_CHANNEL: Channel.read, OP_CHUNK: Chunk.read, OP_ATTACHMENT: Attachment.read,
                            OP_METADATA: Metadata.read, OP_DATA_END: DataEnd.read}


@dataclass
class LostChunk:
    """A chunk skipped for being corrupt, with what its header and message index say it held."""

    offset: int
    reason: str
    start_ns: int | None = None                                    # its messages' log times, if readable
    end_ns: int | None = None
    per_channel: Counter[int] = field(default_factory=Counter)    # channel id -> messages (its message index)

    @property
    def messages(self) -> int:
        return sum(self.per_channel.values())


@dataclass
class Scan:
    """What a sequential read of the file found; filled while `records()` runs."""

    path: Path
    size: int = 0
    good_end: int = 0              # offset just after the last record kept
    problem: str | None = None     # why reading stopped before a footer; None for a complete file
    complete: bool = False         # reached the footer
    header: Header | None = None
    lost: list[LostChunk] = field(default_factory=list)   # corrupt chunks skipped on the way


def _name(opcode: int) -> str:
    return OPCODE_NAMES.get(opcode, f"unknown (opcode 0x{opcode:02x})")


def scan_records(f: IO[bytes], scan: Scan) -> Iterator[McapRecord]:
    """Top-level records in file order, chunks opened into their schemas, channels and messages.

    A chunk that is whole but corrupt is skipped and noted in `scan.lost` (with what its message
    index says it held); reading stops at the first record that is not whole or cannot be parsed
    otherwise, and says why in `scan.problem`.
    Records after the data section (summary) are skipped: they repeat what was already read.
    """
    head = f.read(len(MAGIC))
    if head != MAGIC:
        raise BadInput(f"{scan.path}: not an MCAP file (no MCAP magic at the start)")
    offset = scan.good_end = len(MAGIC)
    in_summary = False
    last_chunk = -1   # offset of the last chunk record: its message index records follow it
    while True:
        prefix = f.read(RECORD.size)
        if not prefix:
            scan.problem = f"the file ends after the record at offset {scan.good_end}, without a footer"
            return
        if len(prefix) < RECORD.size:
            scan.problem = f"truncated record header at offset {offset} ({len(prefix)} of {RECORD.size} bytes)"
            return
        opcode, length = RECORD.unpack(prefix)
        if length > scan.size - offset - RECORD.size:
            scan.problem = (f"truncated {_name(opcode)} record at offset {offset}: it needs {length} bytes, "
                            f"{max(0, scan.size - offset - RECORD.size)} are left")
            return
        content = f.read(length)
        where = f"{_name(opcode)} record at offset {offset}"
        records: list[McapRecord] = []
        if opcode == OP_CHUNK:   # a chunk is kept whole or skipped whole: the records after it are framed still
            lost = _read_chunk(content, offset, records)
            if lost is not None:
                scan.lost.append(lost)
        elif opcode == OP_MESSAGE_INDEX and scan.lost and scan.lost[-1].offset == last_chunk:
            try:   # the index of a skipped chunk: what it held
                index = MessageIndex.read(ReadDataStream(io.BytesIO(content)))
                scan.lost[-1].per_channel[index.channel_id] += len(index.records)
            except READ_ERRORS:
                pass
        else:
            try:
                if opcode in _READERS:
                    rec = _READERS[opcode](ReadDataStream(io.BytesIO(content)))
                    if opcode == OP_ATTACHMENT and zlib.crc32(content[:-4]) != U32.unpack(content[-4:])[0]:
                        raise ValueError("attachment CRC mismatch")
                    records = [rec]
                elif opcode == OP_MESSAGE:
                    records = [Message.read(ReadDataStream(io.BytesIO(content)), length)]
            except READ_ERRORS as exc:
                scan.problem = f"corrupt {where}: {describe_error(exc)}"
                return
        if opcode == OP_CHUNK:
            last_chunk = offset
        if opcode == OP_HEADER:
            scan.header = records[0]   # type: ignore[assignment]  # _READERS[OP_HEADER] reads a Header
        elif scan.header is None:
            scan.problem = f"the first record (at offset {offset}) is a {_name(opcode)}, not a header"
            return
        if opcode == OP_DATA_END:
            in_summary = True
        offset += RECORD.size + length
        scan.good_end = offset
        if opcode == OP_FOOTER:
            scan.complete, scan.problem = True, None
            return
        if not in_summary:
            yield from records


def _read_chunk(content: bytes, offset: int, records: list[McapRecord]) -> LostChunk | None:
    """Append a chunk's records to `records`, or say why it is lost."""
    try:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(content)))
    except READ_ERRORS as exc:
        return LostChunk(offset, f"corrupt chunk record at offset {offset}: {describe_error(exc)}")
    try:
        records.extend(breakup_chunk(chunk, validate_crc=True))
    except READ_ERRORS as exc:
        return LostChunk(offset, f"corrupt chunk record at offset {offset}: {describe_error(exc)}",
                         chunk.message_start_time, chunk.message_end_time)
    return None


@dataclass
class Recovered:
    """What `recover` kept."""

    source: Path
    output: Path | None
    messages: Counter[str] = field(default_factory=Counter)   # channel topic -> messages kept
    attachments: list[str] = field(default_factory=list)
    metadata: list[str] = field(default_factory=list)
    dropped_bytes: int = 0
    problem: str | None = None
    complete: bool = False
    lost: list[LostChunk] = field(default_factory=list)
    channel_topics: dict[int, str] = field(default_factory=dict)   # to name what the lost chunks held

    @property
    def message_count(self) -> int:
        return sum(self.messages.values())

    @property
    def lost_anything(self) -> bool:
        return bool(self.lost or self.dropped_bytes)


def recover(path: str | Path, out: str | Path | None = None, *, force: bool = False,
            keep_empty: bool = False) -> Recovered:
    """Rewrite `path` complete into `out`; a complete input is only rewritten with `force`. A file
    with no complete message is refused unless `keep_empty` (the launcher's, for a recorder killed
    before its first flush: its metadata still ties the run's files together)."""
    src = Path(path)
    dst = Path(out) if out else src.with_name(src.stem + ".recovered.mcap")
    with os_errors(src):
        size = src.stat().st_size
        f = src.open("rb")
    if dst.resolve() == src.resolve():
        raise BadInput(f"{src}: the output must be another file (-o OUT)")
    scan = Scan(src, size)
    result = Recovered(src, dst)
    with f:
        # a first pass without writing: is there anything to keep, and is the file complete?
        kept = sum(1 for r in scan_records(f, scan) if isinstance(r, Message))
        if scan.header is None:
            raise BadInput(f"{src}: not a readable MCAP file: {scan.problem}")
        if scan.complete and not scan.lost and not force:
            result.output, result.complete = None, True
            result.messages[""] = kept
            return result
        if kept == 0 and not keep_empty:
            why = scan.problem or "; ".join(lost.reason for lost in scan.lost)
            raise BadInput(f"{src}: no complete message to recover ({why})")
        f.seek(0)
        scan = Scan(src, size)
        tmp = dst.with_name(dst.name + ".part")
        try:
            with tmp.open("wb") as out_f:
                _rewrite(scan_records(f, scan), scan, out_f, result)
                out_f.flush()
                os.fsync(out_f.fileno())
            tmp.replace(dst)   # never leave a half-written OUT under the final name
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise BadInput(f"cannot write {dst}: {exc.strerror or exc}{_room_elsewhere(dst, size)}") from None
    result.problem, result.complete, result.lost = scan.problem, scan.complete, scan.lost
    result.dropped_bytes = 0 if scan.complete else size - scan.good_end   # (after a footer: the closing magic)
    return result


def _room_elsewhere(dst: Path, needed: int) -> str:
    """Where a recovered copy of `needed` bytes would fit, for the error message."""
    here = dst.parent
    try:
        free = shutil.disk_usage(here).free
    except OSError:
        return ""
    text = f" ({free / 1e6:.1f} MB free in {here}, about {needed / 1e6:.1f} MB needed)"
    for d in (Path(tempfile.gettempdir()), Path.home(), Path.cwd()):
        try:
            if d.resolve() != here.resolve() and os.stat(d).st_dev != os.stat(here).st_dev \
                    and shutil.disk_usage(d).free > 2 * needed:
                return text + f"; {d} has room: -o {d / dst.name}"
        except OSError:
            continue
    return text


def _rewrite(records: Iterator[McapRecord], scan: Scan, out: IO[bytes], result: Recovered) -> None:
    writer: McapWriter | None = None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: list[Metadata] = []
    for rec in records:
        if writer is None:
            assert scan.header is not None
            writer = McapWriter(out)
            writer.start(scan.header.profile, scan.header.library)
        if isinstance(rec, Schema):
            if rec.id not in schemas:
                schemas[rec.id] = rec
                writer.add_schema(rec.id, rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            if rec.id not in channels:
                result.channel_topics[rec.id] = rec.topic
                if rec.schema_id and rec.schema_id not in schemas:
                    continue   # its schema was lost: its messages cannot be decoded either
                channels[rec.id] = rec
                writer.add_channel(rec.id, rec.topic, rec.message_encoding, rec.schema_id, dict(rec.metadata))
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                continue
            writer.add_message(rec.channel_id, rec.sequence, rec.log_time, rec.publish_time, rec.data)
            result.messages[ch.topic] += 1
        elif isinstance(rec, Attachment):
            writer.add_attachment(rec.name, rec.media_type, rec.data, rec.log_time, rec.create_time)
            result.attachments.append(rec.name)
        # rosbag2's metadata is left out here: it is rewritten below with the counts of what was kept
        elif isinstance(rec, Metadata) and rec.name != ROSBAG2_METADATA:
            writer.add_metadata(rec.name, dict(rec.metadata))
            metadata.append(rec)
            result.metadata.append(rec.name)
    assert writer is not None
    counts = writer.stats.per_channel
    topics_info = [{"name": ch.topic, "type": schemas[ch.schema_id].name if ch.schema_id else "",
                    "encoding": ch.message_encoding or RAW_ENCODING, "count": counts.get(cid, 0)}
                   for cid, ch in sorted(channels.items())]
    st = writer.stats
    writer.add_metadata(ROSBAG2_METADATA, {"serialized_metadata": rosbag2_metadata(
        topics_info, st.start_ns, st.end_ns, st.message_count, Path(out.name).name.removesuffix(".part"),
        writer.compression, {})})
    writer.add_metadata("mason.recovery", {
        "source": str(scan.path), "kept_messages": str(st.message_count),
        "kept_bytes": str(scan.good_end), "dropped_bytes": str(scan.size - scan.good_end),
        "lost_chunks": str(len(scan.lost)), "lost_messages": str(sum(lost.messages for lost in scan.lost)),
        "lost_ranges_ns": " ".join(f"{lost.start_ns}-{lost.end_ns}" for lost in scan.lost),
        "reason": "; ".join([lost.reason for lost in scan.lost] + [scan.problem or ""]).strip("; ")
                  or "complete file rewritten"})
    result.metadata.append("mason.recovery")
    writer.finish()


def recover_directory(directory: str | Path, *, force: bool = False) -> list[Recovered]:
    """`recover` for each part of a split recording's directory that lacks a footer (with `force`,
    every part); a part that already has a `.recovered.mcap` beside it is left alone unless `force`."""
    d = Path(directory)
    parts = sorted(f for f in d.glob("*.mcap") if not f.name.endswith(".recovered.mcap"))
    if not parts:
        raise BadInput(f"{d}: no .mcap files in this directory")
    results = []
    for part in parts:
        if part.with_name(part.stem + ".recovered.mcap").exists() and not force:
            continue
        results.append(recover(part, force=force))
    return results
