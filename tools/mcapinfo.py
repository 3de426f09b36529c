"""What is in a recording: per topic its type, message count, rate, first/last stamp and gaps;
attachments; metadata.

    python -m tools.mcapinfo recordings/demo-20250101-120000.mcap
    python -m tools.mcapinfo recordings/demo-20250101-120000/          # a split recording, as one
    python -m tools.mcapinfo recordings/demo-…/demo-…_001.mcap recordings/demo-…/demo-…_002.mcap

Two clocks, kept apart: the run's simulated time is the messages' header stamps (a TFMessage's first
transform's), read from the payloads; wall-clock time is the MCAP log time (receipt; publish time is
the send time, on the same clock). `sim_duration_s` is the span of header stamps and
`wall_duration_s` that of receipt times. A topic whose every message is stamped gets its rate per
second of sim time (`rate_clock` "sim"), any other per second of wall clock ("wall").
Gaps are the recorder's `/recorder/gaps` diagnostics: messages a publisher sent (its sequence
numbers say so) that never reached the recorder.
A split recording (services/recorder/split.py), given as its directory or as several of its parts,
is summarised as one run, with a table of its parts; one part alone is summarised like any file.
Also home of `check_mcap`, `open_mcap`, `read_errors` and `recording_files`, the input handling
every recording tool shares: a missing, foreign, truncated or corrupt file gives one line naming the
file and what is wrong, and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import struct
import sys
import zlib
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Iterator, Sequence

import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import SeekingReader, make_reader
from mcap.records import ChunkIndex

from services.recorder.core import (_SN_MOD, GAPS_TOPIC, PEERS_TOPIC, RECORDER_TOPICS, RECOVERED_SUFFIX,
                                    ROSBAG2_METADATA, Gap, Outage, message_stamp_ns, peer_events, schema_stamp_kind,
                                    segment_of, segment_path)
from services.recorder.split import SPLIT_END_METADATA, SPLIT_METADATA
from shared.messages import DecodeError, DiagnosticArray

MAGIC = b"\x89MCAP0\r\n"
EXIT_BAD_INPUT = 2
MAX_GAP_LINES = 20
ONE_STREAM_RATIO = 100   # a topic whose numbers go back at most once per this many messages has one publisher at a time
# What damaged bytes make the mcap readers raise: their own errors, short reads (struct), bad
# UTF-8 or CRC mismatches (ValueError), damaged zstd or lz4 frames (ZstdError, RuntimeError),
# absurd lengths (OverflowError, MemoryError) and dangling ids (KeyError).
READ_ERRORS = (McapError, struct.error, EOFError, ValueError, zstandard.ZstdError, RuntimeError, OverflowError,
               MemoryError, KeyError)


class BadInput(Exception):
    """A file that cannot be read as an MCAP recording; the message names the file."""


def check_mcap(path: str | Path) -> Path:
    """The path, if it looks like a complete MCAP file: magic at both ends. Raises BadInput otherwise."""
    p = Path(path)
    try:
        size = p.stat().st_size
        with p.open("rb") as f:
            head = f.read(len(MAGIC))
            f.seek(max(0, size - len(MAGIC)))
            tail = f.read(len(MAGIC))
    except FileNotFoundError:
        raise BadInput(f"{p}: no such file") from None
    except IsADirectoryError:
        raise BadInput(f"{p}: is a directory, not an MCAP file; pass one of the .mcap files in it") from None
    except OSError as exc:
        raise BadInput(f"{p}: cannot read: {exc.strerror or exc}") from None
    if head != MAGIC:
        raise BadInput(f"{p}: not an MCAP file (no MCAP magic at the start)")
    if size < 2 * len(MAGIC) or tail != MAGIC:
        raise BadInput(f"{p}: truncated MCAP file (no footer): the recorder did not finish writing it; "
                       f"`mason recover {p}` rewrites it complete")
    return p


@contextmanager
def read_errors(path: str | Path) -> Iterator[None]:
    """Turn the errors a corrupt file raises inside the mcap reader into one BadInput naming the file."""
    try:
        yield
    except READ_ERRORS as exc:
        raise BadInput(f"{path}: corrupt MCAP file: {describe_error(exc)}") from None


def describe_error(exc: BaseException) -> str:
    if isinstance(exc, (EndOfFile, EOFError)):
        return "a record or the summary reaches past the end of the file"
    return str(exc) or type(exc).__name__


@contextmanager
def open_mcap(path: str | Path) -> Iterator[SeekingReader]:
    """A seeking reader that checks chunk CRCs, for a file `check_mcap` accepts."""
    p = check_mcap(path)
    with p.open("rb") as f, read_errors(p):
        reader = make_reader(f, validate_crcs=True)
        assert isinstance(reader, SeekingReader)
        if reader.get_summary() is None:
            raise BadInput(f"{p}: MCAP file without a summary section")
        yield reader


def read_chunk(f: IO[bytes], ci: ChunkIndex, with_indexes: bool = False) -> tuple[bytes, bytes]:
    """The decompressed records of the chunk `ci` points at, its CRC checked, and (with_indexes)
    the raw message index records after it. McapError for a chunk that is cut short or damaged."""
    f.seek(ci.chunk_start_offset)
    return decode_chunk(f.read(chunk_read_length(ci, with_indexes)), ci, with_indexes)


def chunk_read_length(ci: ChunkIndex, with_indexes: bool = False) -> int:
    return ci.chunk_length + (ci.message_index_length if with_indexes else 0)


def decode_chunk(raw: bytes, ci: ChunkIndex, with_indexes: bool = False) -> tuple[bytes, bytes]:
    """`read_chunk` on bytes the caller read from the chunk's offset (`chunk_read_length` of them)."""
    want = chunk_read_length(ci, with_indexes)
    if len(raw) != want or raw[:1] != b"\x06":
        raise McapError(f"chunk at offset {ci.chunk_start_offset} is cut short or not a chunk")
    _start, _end, usize, crc, clen = struct.unpack_from("<QQQII", raw, 9)
    comp = bytes(raw[41:41 + clen]).decode()
    (dlen,) = struct.unpack_from("<Q", raw, 41 + clen)
    if 49 + clen + dlen > ci.chunk_length:
        raise McapError(f"chunk at offset {ci.chunk_start_offset}: its records run past the chunk")
    data = memoryview(raw)[49 + clen:49 + clen + dlen]   # no copy of the compressed bytes
    if comp == "zstd":
        data = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
    elif comp == "lz4":
        import lz4.frame
        data = lz4.frame.decompress(data)
    elif comp:
        raise McapError(f"chunk at offset {ci.chunk_start_offset}: unsupported compression {comp!r}")
    else:
        data = bytes(data)
    if len(data) != usize:
        raise McapError(f"chunk at offset {ci.chunk_start_offset}: {len(data)} bytes, the index says {usize}")
    if crc and zlib.crc32(data) != crc:
        raise McapError(f"chunk at offset {ci.chunk_start_offset}: CRC mismatch")
    return data, raw[ci.chunk_length:]


# --- one recording, in one file or in the parts of a split recording --------------------------------

@dataclass(frozen=True)
class Part:
    """What a part of a split recording says about itself (its `mason.split` record)."""

    path: Path
    recording_id: str
    index: int
    stem: str
    last: bool = False    # its mason.split.end says it is the last part
    closed: bool = True   # it has a mason.split.end (a part recovered after a crash has none)


@dataclass(frozen=True)
class RecordingFiles:
    """The files of one recording, in order: one file, or parts of one split recording."""

    paths: list[Path]
    name: str                        # stem for outputs: the file's, or the split recording's
    parts: list[Part] | None = None  # None: a file not read as a split recording
    directory: Path | None = None    # the directory given, if one was
    run_id: str | None = None        # the files of one run a restarted recorder went on writing

    @property
    def split(self) -> bool:
        return self.parts is not None

    @property
    def whole(self) -> bool:
        """A single file, or every part of a split recording from the first to the last (or to
        the one being written when the recorder stopped without closing it)."""
        return self.parts is None or (self.parts[0].index == 0 and (self.parts[-1].last or not self.parts[-1].closed))

    def completeness(self) -> str:
        """What of the split recording these parts are, in words."""
        if self.run_id is not None:
            return f"{len(self.paths)} files of run {self.run_id}: the recorder was restarted {len(self.paths) - 1} time(s)"
        if self.parts is None:
            return "one file"
        if self.parts[0].index != 0:
            return f"NOT all of it: it starts at part {self.parts[0].index}"
        if not self.parts[-1].closed:
            return (f"up to where the recorder stopped: part {self.parts[-1].index} was never closed "
                    f"(recovered after a crash?)")
        if not self.parts[-1].last:
            return f"NOT all of it: more parts follow part {self.parts[-1].index}"
        return "all of it"

    @property
    def label(self) -> str:
        """How tools name it: the file, the directory, or the first part's path and the count."""
        if self.directory is not None:
            return str(self.directory)
        if len(self.paths) == 1:
            return str(self.paths[0])
        more = "file(s) of its run" if self.run_id is not None else "part(s)"
        return f"{self.paths[0]} and {len(self.paths) - 1} more {more}"


def split_part(path: Path) -> Part | None:
    """The `mason.split` record of a complete MCAP file, None for a file that is not a part."""
    with open_mcap(path) as reader:
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    split = records.get(SPLIT_METADATA)
    if split is None:
        return None
    try:
        end = records.get(SPLIT_END_METADATA)
        return Part(path, split["recording_id"], int(split["part"]), split.get("stem", ""),
                    end is not None and end.get("last") == "true", end is not None)
    except (KeyError, ValueError):
        raise BadInput(f"{path}: its {SPLIT_METADATA} metadata record has no valid recording_id and part") from None


def _directory_files(d: Path) -> list[Path]:
    """The .mcap files of a directory; a `<name>.recovered.mcap` (`mason recover`) replaces `<name>.mcap`."""
    files = {f.name: f for f in sorted(d.glob("*.mcap")) if not f.name.endswith(".recovered.mcap")}
    for f in sorted(d.glob("*.recovered.mcap")):
        files[f.name.removesuffix(".recovered.mcap") + ".mcap"] = f
    return [files[k] for k in sorted(files)]


def recording_files(args: Sequence[str | Path]) -> RecordingFiles:
    """Resolve what a user named: one file (read as it is, whatever it holds), a directory (the
    parts of one split recording, or its only file), or several files (parts of one split
    recording, in any order, none missing between the first and the last). BadInput otherwise,
    saying what to pass instead."""
    paths = [Path(a) for a in args]
    if not paths:
        raise BadInput("no recording given")
    if len(paths) == 1 and not paths[0].is_dir():
        return run_files(paths[0]) or RecordingFiles(paths, paths[0].stem)
    if len(paths) == 1:
        d = paths[0]
        files = _directory_files(d)
        if not files:
            raise BadInput(f"{d}: no .mcap files in this directory; pass a recording file, or the directory "
                           f"of a split recording")
        found = [(f, split_part(f)) for f in files]
        if len(found) == 1 and found[0][1] is None:
            return RecordingFiles(files, files[0].stem, directory=d)
        for f, part in found:
            if part is None:
                raise BadInput(f"{d}: {f.name} is not a part of a split recording, and a directory must hold the "
                               f"parts of one split recording; pass {f} by itself")
        return _one_split([part for _, part in found if part is not None], d, whole=True)
    for p in paths:
        if p.is_dir():
            raise BadInput(f"{p}: is a directory; pass either one directory or several part files, not both")
    parts = []
    for p in paths:
        part = split_part(p)
        if part is None:
            raise BadInput(f"{p}: not a part of a split recording; several files must be parts of one split "
                           f"recording: pass one recording at a time")
        parts.append(part)
    return _one_split(parts, None, whole=False)


def mason_metadata(path: Path) -> dict[str, str]:
    with open_mcap(path) as reader:
        return next((dict(m.metadata) for m in reader.iter_metadata() if m.name == "mason"), {})


def run_files(path: Path) -> RecordingFiles | None:
    """The files of the run `path` belongs to, when a restarted recorder went on writing it
    (services/recorder/core.py segment_path: `demo-X.mcap`, `demo-X.1.mcap`, ...; a recovered copy
    in a killed one's place), in order and of one run id; None for a file that is the whole run."""
    seg = segment_of(path)
    if seg is None:
        return None
    root, _ = seg
    candidates: list[tuple[Path, Path]] = []   # (the file to read, the name the recorder wrote)
    for n in range(1 << 16):
        p = segment_path(path.with_name(f"{root}.mcap"), n)
        recovered = p.with_name(p.name.removesuffix(".mcap") + RECOVERED_SUFFIX)
        if recovered.is_file() or p.is_file():
            candidates.append((recovered if recovered.is_file() else p, p))
        else:
            break
    me = path.resolve()
    mine = [i for i, (f, p) in enumerate(candidates) if me in (f.resolve(), p.resolve())]
    if len(candidates) < 2 or not mine:
        return None
    try:
        ids = [mason_metadata(f).get("run_id") for f, _ in candidates]
    except BadInput as exc:
        raise BadInput(f"{path} is one of {len(candidates)} files of a run, and one cannot be read: {exc}") from None
    run_id = ids[mine[0]]
    files = [f for (f, _), i in zip(candidates, ids) if i == run_id and i is not None]
    return RecordingFiles(files, root, run_id=run_id) if len(files) > 1 else None


def _one_split(parts: list[Part], directory: Path | None, whole: bool) -> RecordingFiles:
    where = str(directory if directory is not None else parts[0].path.parent)
    ids = sorted({p.recording_id for p in parts})
    if len(ids) > 1:
        raise BadInput(f"{where}: parts of {len(ids)} different split recordings; pass the parts of one recording "
                       f"(each split recording is a directory of its own)")
    parts = sorted(parts, key=lambda p: p.index)
    for a, b in zip(parts, parts[1:]):
        if a.index == b.index:
            raise BadInput(f"{where}: part {a.index} twice: {a.path} and {b.path}")
    first = 0 if whole else parts[0].index
    missing = sorted(set(range(first, parts[-1].index + 1)) - {p.index for p in parts})
    if missing:
        raise BadInput(f"{where}: part(s) {missing} of split recording {ids[0]} are missing (have "
                       f"{[p.index for p in parts]})")
    name = parts[0].stem or parts[0].path.stem.rpartition("_")[0] or parts[0].path.stem
    return RecordingFiles([p.path for p in parts], name, parts, directory)


def verify(path: str | Path) -> None:
    """Check every chunk (length, compression, CRC) without decoding a message: a tool that is
    about to act on a file (play) learns it is damaged before it starts, not halfway."""
    with open_mcap(path) as reader, Path(path).open("rb") as f, read_errors(path):
        summary = reader.get_summary()
        assert summary is not None
        for ci in summary.chunk_indexes:
            read_chunk(f, ci)


def summarize(path: str | Path) -> dict[str, Any]:
    """Topics, counts, rates, stamps, duration, attachments and metadata of an MCAP file."""
    with open_mcap(path) as reader:
        header = reader.get_header()
        summary = reader.get_summary()
        assert summary is not None   # open_mcap refuses files without one
        # count, first and last header stamp, stamped messages, first and last receipt
        per: dict[int, list[int]] = {cid: [0, -1, -1, 0, -1, -1] for cid in summary.channels}
        kinds = {cid: schema_stamp_kind(s.name, s.encoding, s.data) if (s := summary.schemas.get(ch.schema_id)) else ""
                 for cid, ch in summary.channels.items()}
        # first and last MCAP sequence, and how often it went back: one publisher's numbers (went
        # back only when it restarted) let a restarted recorder's run count what it missed on them
        seq: dict[int, list[int]] = {}
        log_first, log_last = -1, -1
        gaps: list[Gap] = []
        outages: list[Outage] = []
        peers: list[dict[str, Any]] = []
        for _schema, channel, msg in reader.iter_messages(log_time_order=False):
            if channel.topic == GAPS_TOPIC:
                try:
                    array = DiagnosticArray.decode(msg.data)
                    gaps.extend(Gap.from_message(array, msg.log_time))
                    outages.extend(Outage.from_message(array, msg.log_time))
                except DecodeError:
                    pass   # counted below like any message; not a gap record we can read
            elif channel.topic == PEERS_TOPIC:
                try:
                    peers += [{"service": name, "alive": alive, "log_time_ns": msg.log_time,
                               "stamp_ns": message_stamp_ns("first", msg.data)} for name, alive in peer_events(msg.data)]
                except DecodeError:
                    pass
            sq = seq.get(channel.id)
            if sq is None:
                seq[channel.id] = [msg.sequence, msg.sequence, 0]
            else:
                sq[2] += msg.sequence <= sq[1]
                sq[1] = msg.sequence
            row = per.setdefault(channel.id, [0, -1, -1, 0, -1, -1])
            row[0] += 1
            t = message_stamp_ns(kinds.get(channel.id, ""), msg.data)
            if t is not None:
                row[1] = t if row[1] < 0 else min(row[1], t)
                row[2] = max(row[2], t)
                row[3] += 1
            row[4] = msg.log_time if row[4] < 0 else min(row[4], msg.log_time)
            row[5] = max(row[5], msg.log_time)
            log_first = msg.log_time if log_first < 0 else min(log_first, msg.log_time)
            log_last = max(log_last, msg.log_time)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = [{"name": a.name, "media_type": a.media_type, "size_bytes": a.data_size}
                       for a in summary.attachment_indexes]

    gaps_by_topic: dict[str, list[Gap]] = {}
    for g in gaps:
        gaps_by_topic.setdefault(g.topic, []).append(g)
    topics: dict[str, dict[str, Any]] = {}
    for cid, (count, first, last, stamped, log_a, log_b) in sorted(per.items(),
                                                                  key=lambda kv: summary.channels[kv[0]].topic):
        ch = summary.channels[cid]
        schema = summary.schemas.get(ch.schema_id)
        clock, span_s = ("sim", (last - first) * 1e-9) if count and stamped == count else ("wall", (log_b - log_a) * 1e-9)
        topics[ch.topic] = {
            "type": schema.name if schema else "",
            "encoding": ch.message_encoding,
            "count": count,
            "stamped": stamped,                 # messages with a header stamp
            "rate_hz": (count - 1) / span_s if count > 1 and span_s > 0 else None,
            "rate_clock": clock,                # what rate_hz counts per second of: "sim" or "wall"
            "first_stamp_ns": first if stamped else None,
            "last_stamp_ns": last if stamped else None,
            "first_log_ns": log_a if count else None,
            "last_log_ns": log_b if count else None,
            "gaps": len(gaps_by_topic.get(ch.topic, [])),
            "missed": sum(g.missed for g in gaps_by_topic.get(ch.topic, [])),
            "first_sequence": seq[cid][0] if cid in seq else None,
            "last_sequence": seq[cid][1] if cid in seq else None,
            # one publisher at a time (several interleaved go back about every other message)
            "one_stream": cid in seq and seq[cid][2] * ONE_STREAM_RATIO < count,
        }
    return {
        "path": str(path),
        "profile": header.profile,
        "library": header.library,
        "message_count": sum(t["count"] for t in topics.values()),
        **_sim_span(topics),
        "wall_duration_s": (log_last - log_first) * 1e-9 if log_first >= 0 else 0.0,
        "first_log_ns": log_first if log_first >= 0 else None,
        "last_log_ns": log_last if log_last >= 0 else None,
        "size_bytes": Path(path).stat().st_size,
        "topics": topics,
        "attachments": attachments,
        "metadata": metadata,
        "gaps": [{"topic": g.topic, "publisher": g.publisher, "expected_sn": g.expected_sn,
                  "received_sn": g.received_sn, "missed": g.missed, "log_time_ns": g.log_time_ns,
                  "stamp_ns": g.stamp_ns} for g in gaps],
        "peers": sorted(peers, key=lambda e: e["log_time_ns"]),
        "outages": [{"follows": o.follows, "reason": o.reason, "log_time_ns": o.log_time_ns} for o in outages],
    }


def _sim_span(topics: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The span of the topics' header stamps: the run's simulated time (None without any stamp)."""
    firsts = [t["first_stamp_ns"] for t in topics.values() if t["first_stamp_ns"] is not None]
    lasts = [t["last_stamp_ns"] for t in topics.values() if t["last_stamp_ns"] is not None]
    first, last = min(firsts, default=None), max(lasts, default=None)
    return {"sim_duration_s": (last - first) * 1e-9 if first is not None and last is not None else None,
            "first_stamp_ns": first, "last_stamp_ns": last}


_PER_PART = (SPLIT_METADATA, SPLIT_END_METADATA, ROSBAG2_METADATA)   # records that differ from part to part


def summarize_recording(files: RecordingFiles) -> dict[str, Any]:
    """`summarize` of one file, or of the parts of a split recording merged into one run (counts
    added, stamps and rates over the whole, gaps of every part), with a `parts` table."""
    if not files.split and files.run_id is None:
        return summarize(files.paths[0])
    infos = [summarize(p) for p in files.paths]
    topics: dict[str, dict[str, Any]] = {}
    for info in infos:
        for name, t in info["topics"].items():
            m = topics.setdefault(name, {**t, "count": 0, "stamped": 0, "first_stamp_ns": None, "last_stamp_ns": None,
                                         "first_log_ns": None, "last_log_ns": None, "gaps": 0, "missed": 0})
            for k in ("count", "stamped", "gaps", "missed"):
                m[k] += t[k]
            for k, pick in (("first_stamp_ns", min), ("last_stamp_ns", max), ("first_log_ns", min),
                            ("last_log_ns", max)):
                if t[k] is not None:
                    m[k] = t[k] if m[k] is None else pick(m[k], t[k])
    for name, m in topics.items():
        # over the time each file covers: the time between files (an outage) is no time of the topic's
        m["rate_clock"] = "sim" if m["count"] and m["stamped"] == m["count"] else "wall"
        first, last = ("first_stamp_ns", "last_stamp_ns") if m["rate_clock"] == "sim" else ("first_log_ns", "last_log_ns")
        spans = [((t["count"] - 1), (t[last] - t[first]) * 1e-9)
                 for t in (i["topics"].get(name) for i in infos) if t and t["count"] > 1 and t[first] is not None]
        span_s = sum(sp for _, sp in spans)
        m["rate_hz"] = sum(n for n, _ in spans) / span_s if span_s > 0 else None
    topics = dict(sorted(topics.items()))
    logs = [(i["first_log_ns"], i["last_log_ns"]) for i in infos if i["first_log_ns"] is not None]
    first = infos[0]
    outages = run_outages(files.paths, infos) if files.run_id is not None else []
    parts = []
    for i, (path, info) in enumerate(zip(files.paths, infos)):
        ended = info["metadata"].get(SPLIT_END_METADATA, {})
        if files.run_id is not None:   # what ended a file of a run: the recorder leaving, or the run's end
            ended = {"reason": outages[i]["reason"], "last": "false"} if i < len(outages) else \
                {"reason": "the end of the run", "last": "true"}
        parts.append({"file": str(path), "messages": info["message_count"], "size_bytes": info["size_bytes"],
                      "first_log_ns": info["first_log_ns"], "last_log_ns": info["last_log_ns"],
                      "ended_by": ended.get("reason", "-") if ended else "(no end record: recovered?)",
                      "last": ended.get("last") == "true"})
    whole = {"complete": files.whole, "completeness": files.completeness()}
    return {
        "path": files.label,
        "profile": first["profile"],
        "library": first["library"],
        "message_count": sum(t["count"] for t in topics.values()),
        **_sim_span(topics),
        "wall_duration_s": (max(b for _, b in logs) - min(a for a, _ in logs)) * 1e-9 if logs else 0.0,
        "first_log_ns": min((a for a, _ in logs), default=None),
        "last_log_ns": max((b for _, b in logs), default=None),
        "size_bytes": sum(i["size_bytes"] for i in infos),
        "topics": topics,
        "attachments": first["attachments"],   # every part carries the run's attachments
        "metadata": {k: v for k, v in first["metadata"].items() if k not in _PER_PART},
        "gaps": [g for i in infos for g in i["gaps"]],
        "peers": [e for i in infos for e in i["peers"]],
        **({"split": {"recording_id": files.parts[0].recording_id, "parts": len(parts), **whole}}
           if files.parts is not None else {"run": {"run_id": files.run_id, "files": len(parts), **whole}}),
        "parts": parts,
        "outages": outages,
    }


def run_outages(paths: list[Path], infos: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """What went unrecorded between each two files of a run: the receipt times from the last
    message of one to the first of the next, why (the later file's outage record), and, on each
    topic whose numbers are one publisher's in both files, how many messages (None where they went
    back: its publisher restarted too, and what it sent meanwhile cannot be counted)."""
    out = []
    for (pa, a), (pb, b) in zip(zip(paths, infos), zip(paths[1:], infos[1:])):
        reason = b["outages"][0]["reason"] if b["outages"] else \
            b["metadata"].get("mason", {}).get("follows_reason", "unknown")
        missed: dict[str, int | None] = {}
        for topic, tb in b["topics"].items():
            ta = a["topics"].get(topic)
            if ta is None or topic in RECORDER_TOPICS or not (ta["one_stream"] and tb["one_stream"]):
                continue
            d = (tb["first_sequence"] - ta["last_sequence"] - 1) % _SN_MOD
            missed[topic] = d if d < _SN_MOD // 2 else None
        t_a, t_b = a["last_log_ns"], b["first_log_ns"]
        out.append({"before": str(pa), "after": str(pb), "reason": reason, "from_log_ns": t_a, "to_log_ns": t_b,
                    "away_s": (t_b - t_a) * 1e-9 if t_a is not None and t_b is not None else None,
                    "missed": missed})
    return out


def _stamp(ns: int | None) -> str:
    return "-" if ns is None else f"{ns * 1e-9:.3f}"


def _span(s: float | None) -> str:
    return "- s (no stamped message)" if s is None else f"{s:.3f} s"


def format_summary(info: dict[str, Any]) -> str:
    lines = [f"file      {info['path']}",
             f"profile   {info['profile'] or '-'} (written by {info['library'] or '?'})",
             f"messages  {info['message_count']} over {_span(info['sim_duration_s'])} of sim time (header stamps "
             f"{_stamp(info['first_stamp_ns'])} to {_stamp(info['last_stamp_ns'])} s), "
             f"{info['wall_duration_s']:.3f} s of wall clock (receipt)", ""]
    if "parts" in info:
        lines[0] = f"recording {info['path']}"
        if "split" in info:
            split = info["split"]
            lines.insert(1, f"split     {split['parts']} part(s) of recording {split['recording_id']} "
                            f"({split['completeness']})")
        else:
            lines.insert(1, f"run       {info['run']['completeness']}")
        t0 = info["first_log_ns"] or 0
        prow = [("part" if "split" in info else "file", "messages", "bytes", "from s", "to s", "ended by")]
        for p in info["parts"]:
            prow.append((Path(p["file"]).name, str(p["messages"]), str(p["size_bytes"]),
                         "-" if p["first_log_ns"] is None else f"{(p['first_log_ns'] - t0) * 1e-9:.3f}",
                         "-" if p["last_log_ns"] is None else f"{(p['last_log_ns'] - t0) * 1e-9:.3f}", p["ended_by"]))
        pw = [max(len(r[i]) for r in prow) for i in range(len(prow[0]))]
        for r in prow:
            lines.insert(-1, "  ".join(c.ljust(w) if i in (0, 5) else c.rjust(w)
                                       for i, (c, w) in enumerate(zip(r, pw))).rstrip())
        lines.insert(-1, "(from/to: receipt times after the first message)")
    rows = [("topic", "type", "count", "rate Hz", "per", "first stamp s", "last stamp s", "missed")]
    for name, t in info["topics"].items():
        rate = "-" if t["rate_hz"] is None else f"{t['rate_hz']:.1f}"
        missed = f"{t['missed']} in {t['gaps']} gap(s)" if t["gaps"] else "-"
        rows.append((name, t["type"] or f"({t['encoding']})", str(t["count"]), rate, t["rate_clock"],
                     _stamp(t["first_stamp_ns"]), _stamp(t["last_stamp_ns"]), missed))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        lines.append("  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))
    lines.append("(rate per second of sim time (header stamps) for a topic whose every message is stamped, "
                 "else per second of wall clock (receipt); first/last: header stamps)")
    lines.append("")
    outages = info.get("outages", [])
    if outages:
        t0 = info["first_log_ns"] or 0
        lines.append(f"recorder away ({len(outages)} time(s): nothing was recorded between these receipt times)")
    for o in outages:
        span = "?" if o["away_s"] is None else \
            f"{(o['from_log_ns'] - t0) * 1e-9:.3f} s to {(o['to_log_ns'] - t0) * 1e-9:.3f} s ({o['away_s']:.3f} s)"
        counted = ", ".join(f"{t} {'?' if n is None else n}" for t, n in sorted(o["missed"].items()))
        lines.append(f"  {span}: {o['reason']}; messages missed: {counted or 'not countable'}")
    gaps = info["gaps"]
    lines.append(f"gaps ({sum(g['missed'] for g in gaps)} messages missed)" if gaps else "gaps (none)")
    for g in gaps[:MAX_GAP_LINES]:
        what = f"{g['missed']} missed" if g["missed"] else "out of order"
        lines.append(f"  {g['topic']:<24} {what:<14} sequence {g['expected_sn']} expected, {g['received_sn']} received, "
                     f"at {_stamp(g['stamp_ns'])} s, publisher {g['publisher']}")
    if len(gaps) > MAX_GAP_LINES:
        lines.append(f"  ... and {len(gaps) - MAX_GAP_LINES} more")
    peers = info.get("peers", [])
    t0 = info["first_log_ns"] or 0
    lines.append("peers (services joining and leaving the bus)" if peers else "peers (none recorded)")
    for e in peers[:MAX_GAP_LINES]:
        lines.append(f"  {(e['log_time_ns'] - t0) * 1e-9:9.3f} s  {e['service']:<14} {'joined' if e['alive'] else 'LEFT'}"
                     f"   (stamp {_stamp(e['stamp_ns'])} s)")
    if len(peers) > MAX_GAP_LINES:
        lines.append(f"  ... and {len(peers) - MAX_GAP_LINES} more")
    skipped = info["metadata"].get("mason.skipped", {})
    lines.append("not recorded" if skipped else "not recorded (nothing)")
    for topic, why in sorted(skipped.items()):
        lines.append(f"  {topic:<24} {why}")
    lines.append("attachments" if info["attachments"] else "attachments (none)")
    for a in info["attachments"]:
        lines.append(f"  {a['name']:<24} {a['media_type']:<24} {a['size_bytes']} bytes")
    lines.append("metadata" if info["metadata"] else "metadata (none)")
    for name, kv in info["metadata"].items():
        lines.append(f"  {name}")
        for k, v in kv.items():
            if "\n" in v:   # rosbag2's serialized_metadata: a YAML document, shown by size only
                v = f"({len(v.splitlines())} lines of YAML)"
            lines.append(f"    {k:<26} {v}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.mcapinfo", description=__doc__.splitlines()[0])
    p.add_argument("file", nargs="+", help="MCAP recording, the directory of a split recording, or several of its parts")
    p.add_argument("--no-png", action="store_true", help="do not write the one-page summary PNG next to the recording")
    args = p.parse_args(argv)
    try:
        files = recording_files(args.file)
        info = summarize_recording(files)
    except BadInput as exc:
        print(f"mcapinfo: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(format_summary(info))
    if not args.no_png:
        from tools.lib.summary import summary_path, wall_report_of, write_summary
        out = summary_path(files)
        try:
            write_summary(args.file, out, wall_report_of(out.with_suffix(".json")))
            print(f"\nsummary   {out}")
        except OSError as exc:
            print(f"mcapinfo: note: no summary PNG ({exc})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
