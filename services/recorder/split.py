"""A recording split into parts by size or duration, as rosbag2 splits a bag; no bus, no threads, no clocks.

With `recorder.split_size_bytes` or `recorder.split_duration_s` set (or `--split-size`,
`--split-duration`), a recording is a directory `<stem>/` holding `<stem>_000.mcap`,
`<stem>_001.mcap`, ... and `metadata.yaml`: rosbag2's layout (a bag directory of `<name>_<N>.mcap`
files and its BagMetadata), with the index zero-padded so the names sort in order; the names and the
parts' own records are shared/recording/split.py's, which the tools read them with.

Every part is a complete MCAP file on its own (summary, indexes, footer), with the schemas and
channels of the messages in it, the attachments and metadata records of the run, and two records
of its own: `mason.split` at the start (which recording, which part, the previous part's file)
and `mason.split.end` at the end (the next part's file, why the part ended, whether it is the
last, and how many parts there are up to it: the total, in the last one). Its rosbag2
`serialized_metadata` lists the parts so far, as rosbag2's writer does when it closes a file.

When: a part ends before the message that would take its data past `split_size_bytes` (the
summary and closing records, a few KB, come on top), or before the first message received
`split_duration_s` or more after the part's first message. The message that triggers the split
is the first of the next part, so nothing is lost or written twice; each publisher's sequence
numbers are followed across parts (a split is not a gap), and messages without a publisher's
number keep counting per topic across parts.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import IO, Any, Protocol

from services.recorder.core import ForeignType, GapDetector, McapRecorder
from shared.recording.format import GAPS_KEY, Gap
from shared.recording.layout import MESSAGE_HEADER_SIZE, MESSAGE_INDEX_ENTRY_SIZE, MESSAGE_INDEX_PREFIX_SIZE
from shared.recording.rosbag2 import BagFile, bag_metadata, to_yaml
from shared.recording.split import SPLIT_END_METADATA, SPLIT_METADATA, part_name

# room kept in a part for the gap diagnostic a numbered message may bring with it (one
# DiagnosticStatus naming the topic and publisher: about 500 bytes)
GAP_RESERVE_BYTES = 1024
# a message's record, its message index entry, and the prefix of a new message index record
_MESSAGE_BYTES = MESSAGE_HEADER_SIZE + MESSAGE_INDEX_ENTRY_SIZE + MESSAGE_INDEX_PREFIX_SIZE


@dataclass(frozen=True)
class SplitPolicy:
    """When a part ends; 0 turns a limit off."""

    size_bytes: int = 0
    duration_s: float = 0.0

    @property
    def enabled(self) -> bool:
        return bool(self.size_bytes or self.duration_s)

    @property
    def duration_ns(self) -> int:
        return round(self.duration_s * 1e9) if self.duration_s else 0

    def describe(self) -> str:
        parts = ([f"{self.size_bytes} bytes"] if self.size_bytes else []) + \
                ([f"{self.duration_s:g} s"] if self.duration_s else [])
        return " or ".join(parts) if parts else "never"


class PartSink(Protocol):
    """Where the parts go: the recorder's shell opens and fsyncs files, tests keep bytes."""

    def open(self, name: str) -> IO[bytes]: ...

    def close(self, stream: IO[bytes]) -> None: ...

    def write_index(self, text: str) -> None: ...


def write_bytes(part: McapRecorder, key: str, data_len: int, numbered: bool) -> int:
    """An upper bound of what `part.write(key, ...)` adds to the file: the message, its index
    entries, its channel and schema if they are new to the file, and with a publisher's sequence
    number room for the gap diagnostic it may reveal."""
    n = _MESSAGE_BYTES + data_len + part.definition_bytes(key)
    if numbered:
        n += _MESSAGE_BYTES + GAP_RESERVE_BYTES + part.definition_bytes(GAPS_KEY)
    return n


class SplitRecorder:
    """McapRecorder's interface over a series of parts; see the module docstring for when and what."""

    def __init__(self, sink: PartSink, *, stem: str, policy: SplitPolicy, recording_id: str,
                 chunk_size_bytes: int = 1 << 20, compression: str = "zstd",
                 custom_metadata: dict[str, str] | None = None, foreign: dict[str, ForeignType] | None = None):
        if not policy.enabled:
            raise ValueError("a SplitRecorder needs a split size or duration; write one file with McapRecorder")
        self.sink = sink
        self.foreign = {} if foreign is None else foreign   # shared by every part (McapRecorder)
        self.stem = stem
        self.policy = policy
        self.recording_id = recording_id
        self._chunk_size_bytes = chunk_size_bytes
        self._compression = compression
        self.custom_metadata = dict(custom_metadata or {})
        self.counts: Counter[str] = Counter()      # relative key -> messages written, over all parts
        self.gaps = GapDetector()                  # one for the recording: a split is not a gap
        self.parts: list[BagFile] = []             # the finished parts
        self._unknown: Counter[str] = Counter()    # raw keys of the finished parts
        self._topics: dict[str, dict[str, Any]] = {}   # channel topic -> type, encoding, count of finished parts
        self._head: list[tuple[str, tuple[Any, ...]]] = []   # attachments and metadata every part repeats
        self.finished = False
        self.index = 0
        self._stream = sink.open(part_name(stem, 0))
        self._part = self._new_part(0, previous="", last_stamp_ns=0)

    # --- what the shell reads --------------------------------------------------------------------

    @property
    def file_name(self) -> str:
        """The part being written."""
        return self._part.file_name

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    @property
    def buffered_messages(self) -> int:
        return self._part.buffered_messages

    @property
    def last_stamp_ns(self) -> int:
        return self._part.last_stamp_ns

    @property
    def unknown(self) -> Counter[str]:
        return self._unknown + self._part.unknown

    @property
    def head_bytes(self) -> int:
        """What every part holds before its first message: header, attachments, metadata."""
        return self._head_bytes

    # --- writing -------------------------------------------------------------------------------

    def _new_part(self, index: int, previous: str, last_stamp_ns: int) -> McapRecorder:
        name = part_name(self.stem, index)
        part = McapRecorder(self._stream, chunk_size_bytes=self._chunk_size_bytes, compression=self._compression,
                            file_name=name, custom_metadata=self.custom_metadata, gaps=self.gaps,
                            totals=self.counts, last_stamp_ns=last_stamp_ns, foreign=self.foreign)
        part.add_metadata(SPLIT_METADATA, {
            "recording_id": self.recording_id, "stem": self.stem, "part": str(index), "previous": previous,
            "split_size_bytes": str(self.policy.size_bytes), "split_duration_s": f"{self.policy.duration_s:g}"})
        for kind, args in self._head:
            getattr(part, kind)(*args)
        self._head_bytes = part.size_bytes
        self._deadline_ns: float | None = None   # receipt time from which a message opens the next part (inf: none)
        self._room = -1   # bytes known to fit before the size must be worked out again (< 0: now)
        return part

    def attach(self, name: str, media_type: str, data: bytes, log_time_ns: int) -> None:
        self._head.append(("attach", (name, media_type, data, log_time_ns)))
        self._part.attach(name, media_type, data, log_time_ns)
        if not self._part.counts:
            self._head_bytes = self._part.size_bytes

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._head.append(("add_metadata", (name, dict(data))))
        self._part.add_metadata(name, data)
        if not self._part.counts:
            self._head_bytes = self._part.size_bytes

    def due(self, key: str, data_len: int, log_time_ns: int, numbered: bool) -> str | None:
        """Why the message would open the next part ("size", "duration"), or None. A part takes at
        least one message, so a split always makes progress."""
        part = self._part
        if self._deadline_ns is None:
            return None   # no message in this part yet
        if self.policy.duration_s and log_time_ns >= self._deadline_ns:
            return "duration"
        if not self.policy.size_bytes:
            return None
        # the exact bound costs more than the writing: a message on a channel the part knows adds
        # at most _MESSAGE_BYTES + its data to the bound, so count that down from the room left
        # and work the bound out again only when the room runs out (or a channel is new)
        self._room -= _MESSAGE_BYTES + data_len
        if self._room >= 0 and part.definition_bytes(key) == 0:
            return None
        size = part.size_bytes
        if size + write_bytes(part, key, data_len, numbered) > self.policy.size_bytes:
            return "size"
        # room for one gap diagnostic stays reserved whatever comes next (a gap resets the count)
        gap_room = _MESSAGE_BYTES + GAP_RESERVE_BYTES + part.definition_bytes(GAPS_KEY)
        self._room = self.policy.size_bytes - size - gap_room - (_MESSAGE_BYTES + data_len) - part.definition_bytes(key)
        return None

    def write(self, topic_key: str, data: bytes, log_time_ns: int, publisher: str | None = None,
              sequence: int | None = None, publish_time_ns: int | None = None) -> Gap | None:
        reason = self.due(topic_key, len(data), log_time_ns, publisher is not None and sequence is not None)
        if reason is not None:
            self.split(reason)
        gap = self._part.write(topic_key, data, log_time_ns, publisher, sequence, publish_time_ns)
        if gap is not None:
            self._room = -1   # its diagnostic took some of the room
        if self._deadline_ns is None:
            self._deadline_ns = log_time_ns + self.policy.duration_ns if self.policy.duration_s else math.inf
        return gap

    def flush(self) -> None:
        self._part.flush()

    def _close_part(self, next_name: str, reason: str) -> None:
        part = self._part
        last = not next_name
        part.add_metadata(SPLIT_END_METADATA, {"next": next_name, "reason": reason, "last": str(last).lower(),
                                               "part_count": str(self.index + 1)})
        self.parts.append(part.bag_file())
        self._unknown += part.unknown
        for t in part.topics_info():
            known = self._topics.setdefault(t["name"], {**t, "count": 0})
            known["count"] += t["count"]
        part.finish(to_yaml(self.bag_metadata()) + "\n")

    def bag_metadata(self) -> dict[str, Any]:
        """rosbag2's BagMetadata of the finished parts."""
        return bag_metadata(list(self._topics.values()), self.parts, self._compression, self.custom_metadata)

    def split(self, reason: str) -> None:
        """Finish the current part and open the next one."""
        old_stream, old = self._stream, self._part
        next_name = part_name(self.stem, self.index + 1)
        self._close_part(next_name, reason)
        self.index += 1
        self._stream = self.sink.open(next_name)
        self._part = self._new_part(self.index, previous=old.file_name, last_stamp_ns=old.last_stamp_ns)
        self.sink.close(old_stream)
        self.sink.write_index(to_yaml({"rosbag2_bagfile_information": self.bag_metadata()}) + "\n")

    def finish(self) -> None:
        """Finish the last part and write metadata.yaml; harmless twice."""
        if self.finished:
            return
        self._close_part("", "end")
        self.sink.close(self._stream)
        self.sink.write_index(to_yaml({"rosbag2_bagfile_information": self.bag_metadata()}) + "\n")
        self.finished = True
