"""The recorder's file writer: bus messages into a ROS 2-profile MCAP file, with no bus and no threads.

Each topic of the table gets one channel whose schema is the type's ros2msg text, named as rosbag2
names it (`sensor_msgs/msg/JointState`, encoding `ros2msg`, messages `cdr`), with the channel
metadata `offered_qos_profiles` rosbag2 reads, so Foxglove, ROS 2 tools, rosbags and Rerun read the
file as they read a rosbag2 recording. Channel topics are ROS-style absolute names: `/joint_states`.
Keys the table does not know are kept anyway, raw, on a channel whose schema is the empty-encoding
`mason/raw` (rosbag2 wants a schema record for every channel). Those names, the stamps and the
recorder's own records are shared/recording/format.py's, the rosbag2 metadata
shared/recording/rosbag2.py's; docs/recording.md lists every field.

Times: one clock per file, rosbag2's: `log_time` is when the recorder received the message and
`publish_time` when its publisher sent it (the source timestamp of rmw_zenoh's attachment, which
every ROS 2 publisher and mason's fill from the system clock as they put), both ns since the epoch;
a sample without an attachment, and what the recorder writes itself, gets its receipt time for
both. Simulated time is in the messages: their header stamps (`message_stamp_ns`), which every tool
reads for "when in the run". The MCAP `sequence` is the publisher's own sequence number when the
sample carries one, else a per-topic count.

Gaps: `GapDetector` follows each publisher's sequence numbers per topic; a jump is written into the
file at once as a diagnostic_msgs/DiagnosticArray on `/recorder/gaps` (so it survives a crash, and
Foxglove and the replay show it), and `mason info` lists them.
"""

from __future__ import annotations

import functools
from collections import Counter
from dataclasses import dataclass
from pathlib import PurePath
from typing import IO, Any

from shared import messages, nodes, rosidl, topics
from shared.recording.format import (
    GAPS_KEY,
    PEERS_KEY,
    PROFILE,
    RAW_ENCODING,
    RAW_SCHEMA,
    SN_MOD,
    Gap,
    channel_topic,
    message_stamp_ns,
    ros_type_name,
    stamp_kind,
)
from shared.recording.rosbag2 import ROSBAG2_METADATA, BagFile, bag_metadata, offered_qos_profiles, to_yaml
from shared.recording.writer import COMPRESSIONS, McapWriter, channel_record, schema_record

LIBRARY = "mason-recorder"


# --- gaps ---------------------------------------------------------------------------------------

class GapDetector:
    """Per (publisher, topic): the next sequence number expected. A publisher first heard mid-stream
    (the recorder started late) sets the baseline; it is not a gap."""

    def __init__(self) -> None:
        self._next: dict[tuple[str, str], int] = {}
        self.gaps: list[Gap] = []

    def check(self, topic: str, publisher: str, sn: int, log_time_ns: int, stamp_ns: int) -> Gap | None:
        k = (publisher, topic)
        expected = self._next.get(k)
        gap = None
        if expected is not None and sn != expected:
            gap = Gap(topic, publisher, expected, sn, log_time_ns, stamp_ns)
            self.gaps.append(gap)
            if not gap.missed:
                return gap   # keep expecting the later number: an old message does not rewind the stream
        self._next[k] = (sn + 1) % SN_MOD
        return gap

    @property
    def missed(self) -> int:
        return sum(g.missed for g in self.gaps)


# --- the recorder --------------------------------------------------------------------------------

def key_msgtype(key: str) -> str | None:
    """The shared.messages type recorded on a relative key; None for keys recorded raw."""
    topic = topics.lookup(key)
    return topic.msgtype if topic else messages.DiagnosticArray.__msgtype__ if key in (GAPS_KEY, PEERS_KEY) else None


def goodbye_of(data: bytes) -> str | None:
    """The node a /diagnostics payload says goodbye for (shared/nodes.py), or None."""
    if nodes.GOODBYE_KEY.encode() not in data:   # the 1 Hz diagnostics of every service: no decode for most
        return None
    try:
        msg = messages.DiagnosticArray.decode(data)
    except messages.DecodeError:
        return None
    return next((n for st in msg.status if (n := nodes.goodbye_of(st))), None)


@functools.cache
def definition_sizes(key: str) -> tuple[str, int, int]:
    """(schema name, schema record bytes, channel record bytes) the recorder writes for a key."""
    msgtype = key_msgtype(key)
    qos = {"offered_qos_profiles": offered_qos_profiles()}
    if msgtype is None:
        return (RAW_SCHEMA, len(schema_record(1, RAW_SCHEMA, "", b"")),
                len(channel_record(1, 1, channel_topic(key), RAW_ENCODING, qos)))
    name = ros_type_name(msgtype)
    return (name, len(schema_record(1, name, "ros2msg", messages.schema_text(msgtype).encode())),
            len(channel_record(1, 1, channel_topic(key), "cdr", qos)))


@dataclass(frozen=True)
class ForeignType:
    """The type of a topic outside the topic table (another ROS 2 node's), as its data key names it
    and as the definitions the recorder was given describe it."""
    type_name: str    # "pkg/msg/T"
    schema: str       # its ros2msg text
    stamp: str        # where its stamp is (stamp_kind)


HIDDEN_REASON = ("a hidden topic (a name part starts with '_', as an action's feedback and status do), which "
                 "ros2 bag record -a leaves out too")


def is_hidden(name: str) -> bool:
    """ROS 2's hidden names: a part that starts with an underscore."""
    return any(part.startswith("_") for part in name.split("/"))


class TopicChooser:
    """Which topics of the ROS graph the recorder keeps, from the name, type and type hash their
    data keys carry: the topic table's, and any other ROS 2 node's whose type `library` defines with
    the same hash (so the file has its schema and readers decode it). Pure: no bus."""

    def __init__(self, library: rosidl.Library):
        self.library = library
        self.foreign: dict[str, ForeignType] = {}   # topic name -> its type, for McapRecorder
        self.skipped: dict[str, str] = {}           # topic name -> why it is not recorded

    def choose(self, name: str, type_name: str, type_hash: str) -> bool:
        """True to record samples of topic `name` (relative to the namespace) with this type."""
        if name in self.skipped:
            return False
        reason = self._reason(name, type_name, type_hash)
        if reason:
            self.skipped[name] = reason
        return not reason

    def _reason(self, name: str, type_name: str, type_hash: str) -> str:
        if is_hidden(name):
            return HIDDEN_REASON
        topic = topics.lookup(name)
        if topic is not None:
            if (topic.type_name, topic.type_hash) == (type_name, type_hash):
                return ""
            return f"published as {type_name} ({type_hash[:15]}...), not the topic table's {topic.type_name}"
        known = self.foreign.get(name)
        if known is not None:
            if known.type_name == type_name:
                return ""
            return f"a second type on it, {type_name} (recorded: {known.type_name})"
        try:
            ours = self.library.type_hash(type_name)
        except rosidl.InterfaceError as exc:
            return f"{exc} (recorder.msg_paths names more)"
        if ours != type_hash:
            return f"its type hash {type_hash[:15]}... is not that of the {type_name} defined here ({ours[:15]}...)"
        self.foreign[name] = ForeignType(type_name, self.library.schema_text(type_name),
                                         self.library.stamp_kind(type_name))
        return ""


@dataclass
class _Channel:
    id: int
    topic: str
    stamp: str            # stamp_kind of its type
    msgtype: str | None   # shared.messages name, None for raw channels


class McapRecorder:
    """Writes messages, attachments and metadata to an open binary file; `finish()` closes the MCAP.

    `flush()` ends the open chunk and flushes the stream: what was written before it survives a
    crash of the process (`kill -9`) and reads back with streaming readers and `shared.recording.recover`."""

    def __init__(self, stream: IO[bytes], *, chunk_size_bytes: int = 1 << 20, compression: str = "zstd",
                 file_name: str = "", custom_metadata: dict[str, str] | None = None,
                 gaps: GapDetector | None = None, totals: Counter[str] | None = None, last_stamp_ns: int = 0,
                 foreign: dict[str, ForeignType] | None = None):
        """`gaps` and `totals` carry over from the previous part of a split recording: each
        publisher's next sequence number, and the messages per key so far (the MCAP sequence of
        messages without a publisher's own number counts on from there). `foreign`: the types of
        keys outside the topic table, which the caller fills in before their first message."""
        if compression not in COMPRESSIONS:
            raise ValueError(f"recorder.compression must be one of {sorted(COMPRESSIONS)}, not {compression!r}")
        self._writer = McapWriter(stream, chunk_size_bytes=chunk_size_bytes, compression=compression)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._channels: dict[str, _Channel] = {}    # relative key -> channel
        self._schemas: dict[str, int] = {}          # schema name -> id
        self.counts: Counter[str] = Counter()       # relative key -> messages written to this file
        self.totals = self.counts if totals is None else totals   # ... to the whole recording
        self.unknown: Counter[str] = Counter()      # keys not in the topic table, written raw
        self.gaps = GapDetector() if gaps is None else gaps
        self.foreign = {} if foreign is None else foreign
        self.last_stamp_ns = last_stamp_ns          # header stamp of the latest stamped message: "now" in the run
        self.file_name = file_name or "recording.mcap"
        self.custom_metadata = dict(custom_metadata or {})
        self.finished = False

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    @property
    def buffered_messages(self) -> int:
        """Messages not yet in the file: what a crash now would lose."""
        return self._writer.buffered_messages

    @property
    def size_bytes(self) -> int:
        """An upper bound of the file's size so far, summary not counted (McapWriter.size_bytes)."""
        return self._writer.size_bytes

    @property
    def first_log_ns(self) -> int | None:
        """The earliest receipt time in the file; None before its first message."""
        st = self._writer.stats
        return st.start_ns if st.message_count else None

    def definition_bytes(self, key: str) -> int:
        """Bytes of the channel and schema records the first message on `key` adds to this file (0 after it)."""
        if key in self._channels:
            return 0
        ft = self.foreign.get(key) if key_msgtype(key) is None else None
        if ft is not None:
            qos = {"offered_qos_profiles": offered_qos_profiles()}
            schema, schema_len = ft.type_name, len(schema_record(1, ft.type_name, "ros2msg", ft.schema.encode()))
            channel_len = len(channel_record(1, 1, channel_topic(key), "cdr", qos))
        else:
            schema, schema_len, channel_len = definition_sizes(key)
        return channel_len + (0 if schema in self._schemas else schema_len)

    def bag_file(self) -> BagFile:
        st = self._writer.stats
        return BagFile(PurePath(self.file_name).name, st.start_ns, st.end_ns, st.message_count)

    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._schemas[name] = len(self._schemas) + 1
            self._writer.add_schema(sid, name, encoding, data)
        return sid

    def _channel(self, key: str) -> _Channel:
        found = self._channels.get(key)
        if found is not None:
            return found
        msgtype = key_msgtype(key)
        cid = len(self._channels) + 1
        ft = self.foreign.get(key) if msgtype is None else None
        if ft is not None:
            sid = self._schema(ft.type_name, "ros2msg", ft.schema.encode())
            self._writer.add_channel(cid, channel_topic(key), "cdr", sid,
                                     {"offered_qos_profiles": offered_qos_profiles()})
            found = _Channel(cid, channel_topic(key), ft.stamp, ft.type_name)
        elif msgtype is None:
            sid = self._schema(RAW_SCHEMA, "", b"")
            self._writer.add_channel(cid, channel_topic(key), RAW_ENCODING, sid,
                                     {"offered_qos_profiles": offered_qos_profiles()})
            found = _Channel(cid, channel_topic(key), "", None)
        else:
            sid = self._schema(ros_type_name(msgtype), "ros2msg", messages.schema_text(msgtype).encode())
            self._writer.add_channel(cid, channel_topic(key), "cdr", sid,
                                     {"offered_qos_profiles": offered_qos_profiles()})
            found = _Channel(cid, channel_topic(key), stamp_kind(msgtype), msgtype)
        self._channels[key] = found
        return found

    def write(self, topic_key: str, data: bytes, log_time_ns: int, publisher: str | None = None,
              sequence: int | None = None, publish_time_ns: int | None = None) -> Gap | None:
        """Write one message received at `log_time_ns` and sent at `publish_time_ns` (the
        attachment's source timestamp; None: the receipt time, as rosbag2 does without one); with
        the publisher's id and sequence number, returns the gap it revealed."""
        ch = self._channel(topic_key)
        if ch.stamp:
            stamp = message_stamp_ns(ch.stamp, data)
            if stamp is not None:
                self.last_stamp_ns = stamp
        if publish_time_ns is None or publish_time_ns < 0:   # MCAP times are unsigned
            publish_time_ns = log_time_ns
        gap = None
        if sequence is None:
            sequence = self.totals[topic_key]
        elif publisher is not None:
            # placed in the run by the header stamp of the message after it (this one, or the latest before it)
            gap = self.gaps.check(ch.topic, publisher, sequence, log_time_ns, self.last_stamp_ns)
        self._writer.add_message(ch.id, sequence, log_time_ns, publish_time_ns, data)
        self.counts[topic_key] += 1
        if self.totals is not self.counts:
            self.totals[topic_key] += 1
        if ch.msgtype is None:
            self.unknown[topic_key] += 1
        if gap is not None:
            self.write(GAPS_KEY, gap.to_message().encode(), log_time_ns)
        return gap

    def attach(self, name: str, media_type: str, data: bytes, log_time_ns: int) -> None:
        self._writer.add_attachment(name, media_type, data, log_time_ns, log_time_ns)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})

    def flush(self) -> None:
        """End the open chunk and flush the stream (the caller may fsync after it)."""
        self._writer.flush_chunk()

    def topics_info(self) -> list[dict[str, Any]]:
        out = []
        for key, ch in self._channels.items():
            out.append({"name": ch.topic, "type": ros_type_name(ch.msgtype) if ch.msgtype else RAW_SCHEMA,
                        "encoding": "cdr" if ch.msgtype else RAW_ENCODING, "count": self.counts[key]})
        return out

    @property
    def compression(self) -> str:
        return self._writer.compression

    def finish(self, serialized_metadata: str | None = None) -> None:
        """Write the rosbag2 metadata (`serialized_metadata`, or that of this file alone), the summary
        and the footer; the caller closes the stream. Calling it twice is harmless."""
        if self.finished:
            return
        if serialized_metadata is None:
            serialized_metadata = to_yaml(bag_metadata(self.topics_info(), [self.bag_file()], self._writer.compression,
                                                       self.custom_metadata)) + "\n"
        self.add_metadata(ROSBAG2_METADATA, {"serialized_metadata": serialized_metadata})
        self._writer.finish()
        self.finished = True
