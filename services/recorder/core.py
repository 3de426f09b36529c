"""The recorder's file writer: bus messages into a ROS 2-profile MCAP file, with no bus and no threads.

Each topic of the table gets one channel whose schema is the type's ros2msg text, named as rosbag2
names it (`sensor_msgs/msg/JointState`, encoding `ros2msg`, messages `cdr`), with the channel
metadata `offered_qos_profiles` rosbag2 reads, so Foxglove, ROS 2 tools, rosbags and Rerun read the
file as they read a rosbag2 recording. Channel topics are ROS-style absolute names: `/joint_states`.
Keys the table does not know are kept anyway, raw, on a channel whose schema is the empty-encoding
`mason/raw` (rosbag2 wants a schema record for every channel). docs/recording.md lists every field.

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
import json
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import IO, Any

from shared import messages, nodes, rosidl, topics
from shared.recording.writer import COMPRESSIONS, McapWriter, channel_record, schema_record

PROFILE = "ros2"
LIBRARY = "mason-recorder"
RAW_ENCODING = "application/octet-stream"
RAW_SCHEMA = "mason/raw"                 # schema name of channels the topic table does not know
GAPS_KEY = "recorder/gaps"               # written by the recorder itself, never on the bus
GAPS_TOPIC = "/" + GAPS_KEY
PEERS_KEY = "recorder/peers"             # the same: services joining and leaving the bus
PEERS_TOPIC = "/" + PEERS_KEY
RECORDER_TOPICS = (GAPS_TOPIC, PEERS_TOPIC)   # what a recording says about itself: never played or compared
ROSBAG2_METADATA = "rosbag2"             # metadata record rosbag2's MCAP plugin reads (serialized_metadata)
ROSBAG2_VERSION = 9                      # bag metadata version whose QoS policies are strings (Jazzy on)
_SN_MOD = 1 << 32                        # rmw_zenoh's are int64, MCAP's sequence u32: compared modulo 2^32
_INFINITE = {"sec": 9223372036, "nsec": 854775807}   # rmw's RMW_DURATION_INFINITE, as rosbag2 writes it


def channel_topic(key: str) -> str:
    """The MCAP channel topic of a relative bus key: `joint_states` -> `/joint_states`."""
    return "/" + key.lstrip("/")


def bus_key(channel: str) -> str:
    """The relative bus key of an MCAP channel topic (inverse of `channel_topic`)."""
    return channel.lstrip("/")


def ros_type_name(msgtype: str) -> str:
    """`sensor_msgs/JointState` -> `sensor_msgs/msg/JointState`, the name rosbag2 and rclpy use
    (a full name passes unchanged)."""
    parts = msgtype.split("/")
    return msgtype if len(parts) == 3 else f"{parts[0]}/msg/{parts[1]}"


def msgtype_of_schema(schema_name: str) -> str:
    """The shared.messages type name of a schema name, either spelling (`pkg/msg/T` or `pkg/T`)."""
    parts = schema_name.split("/")
    return f"{parts[0]}/{parts[2]}" if len(parts) == 3 and parts[1] == "msg" else schema_name


def stamp_kind(msgtype: str) -> str:
    """Where `stamp_ns_of` finds a type's stamp: "first" (a Header or Time first), "first item"
    (a TFMessage's first transform), or "" (none)."""
    return rosidl.LIBRARY.stamp_kind(rosidl.full_name(msgtype))


class _SchemaLibrary(rosidl.Library):
    """The types of one ros2msg schema as rosbag2 lays it out (the type's text, then each type it
    uses after a line of `=` and `MSG: pkg/Type`): a file's own definitions, whatever wrote them."""

    def __init__(self, name: str, text: str):
        super().__init__(())
        self.texts = {name: ""}
        current = name
        for line in text.splitlines():
            if re.fullmatch(r"=+\s*", line) and len(line.strip()) >= 3:
                current = ""
            elif not current and line.startswith("MSG:"):
                current = rosidl.full_name(line[4:].strip())
                self.texts[current] = ""
            elif current:
                self.texts[current] += line + "\n"

    def struct(self, name: str) -> rosidl.Struct:
        if name not in self.texts:
            raise rosidl.InterfaceError(f"the schema does not define {name}")
        return rosidl.parse_struct(self.texts[name], name)


@functools.lru_cache(maxsize=256)
def schema_stamp_kind(schema_name: str, encoding: str, data: bytes) -> str:
    """`stamp_kind` of a channel's type from the file's own schema record (types from another
    node's definitions too); "" for a raw channel or a schema that does not parse."""
    if encoding != "ros2msg":
        return ""
    try:
        name = rosidl.full_name(msgtype_of_schema(schema_name))
        return _SchemaLibrary(name, data.decode()).stamp_kind(name)
    except (rosidl.InterfaceError, UnicodeDecodeError, ValueError):
        return ""


def message_stamp_ns(kind: str, data: bytes | memoryview) -> int | None:
    """A message's own time, its header stamp (simulated time in lockstep): None for a type without
    one (`kind` ""), an empty TFMessage, a payload too short, or a stamp before the epoch."""
    if not kind:
        return None
    stamp = messages.stamp_ns_of(data, kind == "first item")
    return stamp if stamp is not None and stamp >= 0 else None


# --- YAML for rosbag2 (no YAML package needed: the shapes are fixed) ----------------------------

def _yaml_scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return json.dumps(str(v))   # a JSON string is a YAML double-quoted scalar


def to_yaml(obj: Any, indent: int = 0) -> str:
    """Block-style YAML of nested dicts, lists and scalars, as yaml-cpp's Dump writes it."""
    pad = " " * indent
    lines: list[str] = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            if isinstance(v, (dict, list)) and v:
                lines.append(f"{pad}{k}:")
                lines.append(to_yaml(v, indent + 2))
            else:
                lines.append(f"{pad}{k}: {'{}' if v == {} else '[]' if v == [] else _yaml_scalar(v)}")
    elif isinstance(obj, list):
        for v in obj:
            if isinstance(v, dict) and v:
                inner = to_yaml(v, indent + 2).splitlines()
                lines.append(f"{pad}- {inner[0].lstrip()}")
                lines.extend(inner[1:])
            else:
                lines.append(f"{pad}- {_yaml_scalar(v)}")
    else:
        lines.append(pad + _yaml_scalar(obj))
    return "\n".join(lines)


def qos_profile() -> dict[str, Any]:
    """The ROS 2 QoS that matches how shared.bus publishes every topic: reliable, BLOCK congestion
    control (rmw_zenoh's mapping of KEEP_ALL), volatile, no deadline or lifespan."""
    return {"history": "keep_all", "depth": 0, "reliability": "reliable", "durability": "volatile",
            "deadline": dict(_INFINITE), "lifespan": dict(_INFINITE), "liveliness": "automatic",
            "liveliness_lease_duration": dict(_INFINITE), "avoid_ros_namespace_conventions": False}


def offered_qos_profiles() -> str:
    """The `offered_qos_profiles` channel metadata: a YAML list of the profiles offered on the topic."""
    return to_yaml([qos_profile()]) + "\n"


# --- the files of one run ----------------------------------------------------------------------

RECOVERED_SUFFIX = ".recovered.mcap"     # mason recover's copy of an unfinished file, read in its place
_SEGMENT = re.compile(r"(?P<root>.+?)(?:\.(?P<n>[1-9]\d*))?(?:\.recovered)?\.mcap")


def segment_path(first: Path, n: int) -> Path:
    """Where the recorder restarted for the `n`-th time in a run writes: beside the run's first
    file (or split directory) `demo-X.mcap`, `demo-X.1.mcap`, `demo-X.2.mcap`, ..."""
    root = first.name.removesuffix(".mcap")
    return first.with_name(f"{root}.mcap" if n == 0 else f"{root}.{n}.mcap")


def segment_of(path: Path) -> tuple[str, int] | None:
    """(root name, n) of a file named as `segment_path` names them, a recovered copy's too."""
    m = _SEGMENT.fullmatch(path.name)
    return (m["root"], int(m["n"] or 0)) if m else None


# --- gaps ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Gap:
    """A jump in one publisher's sequence numbers on one topic."""

    topic: str             # channel topic, e.g. /clock
    publisher: str         # zenoh entity of the publisher: "<session zid>/<entity id>"
    expected_sn: int
    received_sn: int
    log_time_ns: int       # receipt time of the message after the gap
    stamp_ns: int          # its header stamp (or, without one, the run's latest): where in the run

    @property
    def missed(self) -> int:
        """Messages lost; 0 for a sequence number that went backwards (reordered or repeated)."""
        d = (self.received_sn - self.expected_sn) % _SN_MOD
        return d if d < _SN_MOD // 2 else 0

    @property
    def kind(self) -> str:
        return "gap" if self.missed else "out of order"

    def describe(self) -> str:
        if self.missed:
            return (f"{self.missed} message(s) missed on {self.topic} from publisher {self.publisher}: "
                    f"sequence {self.expected_sn} expected, {self.received_sn} received")
        return (f"out-of-order message on {self.topic} from publisher {self.publisher}: "
                f"sequence {self.received_sn} after {self.expected_sn - 1}")

    def to_message(self) -> messages.DiagnosticArray:
        values = [messages.KeyValue(k, str(v)) for k, v in (
            ("topic", self.topic), ("publisher", self.publisher), ("expected_sequence", self.expected_sn),
            ("received_sequence", self.received_sn), ("missed", self.missed), ("kind", self.kind))]
        status = messages.DiagnosticStatus(messages.DiagnosticStatus.WARN, "recorder/gaps", self.describe(),
                                           self.publisher, values)
        return messages.DiagnosticArray(messages.Header(messages.Time.from_ns(self.stamp_ns)), [status])

    @classmethod
    def from_message(cls, msg: messages.DiagnosticArray, log_time_ns: int) -> list[Gap]:
        out = []
        for st in msg.status:
            kv = {v.key: v.value for v in st.values}
            try:
                out.append(cls(kv["topic"], kv["publisher"], int(kv["expected_sequence"]),
                               int(kv["received_sequence"]), log_time_ns, msg.header.stamp.ns))
            except (KeyError, ValueError):
                continue   # a status that is not one of ours
        return out


@dataclass(frozen=True)
class Outage:
    """The recorder was away from the run: the first record of a restarted recorder's file, on
    `/recorder/gaps` beside the sequence gaps, naming the file it follows and why the recorder left.
    What went unrecorded is what lies between that file's last message and this one's first
    (`mason info` counts it from the two files)."""

    follows: str           # the file (or split directory) of the run written before this one
    reason: str            # e.g. "killed by SIGKILL"
    log_time_ns: int = 0   # receipt time of the record (read back from a file)

    def describe(self) -> str:
        return f"the recorder was away ({self.reason}): this file goes on from {self.follows}"

    def to_message(self, stamp_ns: int) -> messages.DiagnosticArray:
        """Stamped as the first message the restarted recorder heard: where the run's time resumes."""
        values = [messages.KeyValue(k, v) for k, v in (("kind", "outage"), ("follows", self.follows),
                                                       ("reason", self.reason))]
        status = messages.DiagnosticStatus(messages.DiagnosticStatus.WARN, "recorder/outage", self.describe(),
                                           "recorder", values)
        return messages.DiagnosticArray(messages.Header(messages.Time.from_ns(stamp_ns)), [status])

    @classmethod
    def from_message(cls, msg: messages.DiagnosticArray, log_time_ns: int) -> list[Outage]:
        out = []
        for st in msg.status:
            kv = {v.key: v.value for v in st.values}
            if kv.get("kind") == "outage" and "follows" in kv:
                out.append(cls(kv["follows"], kv.get("reason", "unknown"), log_time_ns))
        return out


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
        self._next[k] = (sn + 1) % _SN_MOD
        return gap

    @property
    def missed(self) -> int:
        return sum(g.missed for g in self.gaps)


# --- rosbag2 metadata ----------------------------------------------------------------------------

@dataclass(frozen=True)
class BagFile:
    """One file of a bag, as rosbag2's BagMetadata `files` lists it."""

    path: str              # file name, relative to the bag directory
    start_ns: int          # earliest receipt time in the file
    end_ns: int            # latest receipt time in the file
    message_count: int

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "starting_time": {"nanoseconds_since_epoch": self.start_ns},
                "duration": {"nanoseconds": max(0, self.end_ns - self.start_ns)}, "message_count": self.message_count}


def rosbag2_metadata(topics_info: list[dict[str, Any]], start_ns: int, end_ns: int, message_count: int,
                     file_name: str, compression: str, custom: dict[str, str]) -> str:
    """`serialized_metadata` as rosbag2's MCAP plugin writes it (BagMetadata, version 9), for one file."""
    bag = bag_metadata(topics_info, [BagFile(file_name, start_ns, end_ns, message_count)], compression, custom)
    return to_yaml(bag) + "\n"


def bag_metadata(topics_info: list[dict[str, Any]], files: list[BagFile], compression: str,
                 custom: dict[str, str]) -> dict[str, Any]:
    """rosbag2's BagMetadata (version 9) of a bag made of `files`, with per-topic totals over them:
    what rosbag2's writer puts in each file it closes (then the files so far) and in metadata.yaml."""
    counted = [f for f in files if f.message_count]
    start_ns = min((f.start_ns for f in counted), default=0)
    end_ns = max((f.end_ns for f in counted), default=0)
    message_count = sum(f.message_count for f in files)
    duration = {"nanoseconds": max(0, end_ns - start_ns)}
    starting = {"nanoseconds_since_epoch": start_ns}
    return {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "duration": duration,
        "starting_time": starting,
        "message_count": message_count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t["name"], "type": t["type"], "serialization_format": t["encoding"],
                                "offered_qos_profiles": [qos_profile()],
                                "type_description_hash": ""},
             "message_count": t["count"]} for t in topics_info],
        # chunk compression is inside the MCAP file; rosbag2's own compression modes are file/message
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [f.to_dict() for f in files],
        "custom_data": custom,
        "ros_distro": "",
    }


# --- the recorder --------------------------------------------------------------------------------

def key_msgtype(key: str) -> str | None:
    """The shared.messages type recorded on a relative key; None for keys recorded raw."""
    topic = topics.lookup(key)
    return topic.msgtype if topic else messages.DiagnosticArray.__msgtype__ if key in (GAPS_KEY, PEERS_KEY) else None


def peer_event(service: str, alive: bool, stamp_ns: int, said_goodbye: bool = False) -> bytes:
    """A /recorder/peers message: `service`'s liveliness token appeared (OK), went after its goodbye
    (OK: it stopped on purpose, shared/nodes.py), or went without one (ERROR: it crashed, was killed,
    or its link was cut for longer than zenoh's lease), stamped on the run's clock."""
    level = messages.DiagnosticStatus.OK if alive or said_goodbye else messages.DiagnosticStatus.ERROR
    text = "joined the bus" if alive else "stopped and left the bus" if said_goodbye else \
        "left the bus without stopping (crash, kill or cut link)"
    return messages.DiagnosticArray(messages.Header(messages.Time.from_ns(stamp_ns)), [messages.DiagnosticStatus(
        level, service, text, "", [messages.KeyValue("alive", str(alive).lower())])]).encode()


def goodbye_of(data: bytes) -> str | None:
    """The node a /diagnostics payload says goodbye for (shared/nodes.py), or None."""
    if nodes.GOODBYE_KEY.encode() not in data:   # the 1 Hz diagnostics of every service: no decode for most
        return None
    try:
        msg = messages.DiagnosticArray.decode(data)
    except messages.DecodeError:
        return None
    return next((n for st in msg.status if (n := nodes.goodbye_of(st))), None)


def peer_events(data: bytes) -> list[tuple[str, bool]]:
    """(service, alive) of a /recorder/peers message."""
    msg = messages.DiagnosticArray.decode(data)
    return [(st.name, {kv.key: kv.value for kv in st.values}.get("alive") == "true") for st in msg.status]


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
            found = _Channel(cid, channel_topic(key), False, None)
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
