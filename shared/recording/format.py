"""What a recording holds, as every writer and reader of one names it: the ROS 2 profile's channels
and schemas, the message stamps that place a message in the run, and the recorder's own records.

Each topic of the table gets one channel whose schema is the type's ros2msg text, named as rosbag2
names it (`sensor_msgs/msg/JointState`, encoding `ros2msg`, messages `cdr`); channel topics are
ROS-style absolute names: `/joint_states`. Keys the table does not know are kept raw, on a channel
whose schema is the empty-encoding `mason/raw`. Simulated time is in the messages: their header
stamps (`message_stamp_ns`). The recorder writes two topics of its own, never on the bus:
`/recorder/gaps` (sequence gaps, `Gap`, and its own outages, `Outage`) and `/recorder/peers`
(services joining and leaving the bus). docs/recording.md lists every field.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

from shared import messages, rosidl

PROFILE = "ros2"
RAW_ENCODING = "application/octet-stream"
RAW_SCHEMA = "mason/raw"                 # schema name of channels the topic table does not know
GAPS_KEY = "recorder/gaps"               # written by the recorder itself, never on the bus
GAPS_TOPIC = "/" + GAPS_KEY
PEERS_KEY = "recorder/peers"             # the same: services joining and leaving the bus
PEERS_TOPIC = "/" + PEERS_KEY
RECORDER_TOPICS = (GAPS_TOPIC, PEERS_TOPIC)   # what a recording says about itself: never played or compared
SN_MOD = 1 << 32                         # rmw_zenoh's are int64, MCAP's sequence u32: compared modulo 2^32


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

    def struct(self, name: str) -> rosidl.Struct:   # the base's lookup is cached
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


# --- the recorder's own records -----------------------------------------------------------------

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
        d = (self.received_sn - self.expected_sn) % SN_MOD
        return d if d < SN_MOD // 2 else 0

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


def peer_event(service: str, alive: bool, stamp_ns: int, said_goodbye: bool = False) -> bytes:
    """A /recorder/peers message: `service`'s liveliness token appeared (OK), went after its goodbye
    (OK: it stopped on purpose, shared/nodes.py), or went without one (ERROR: it crashed, was killed,
    or its link was cut for longer than zenoh's lease), stamped on the run's clock."""
    level = messages.DiagnosticStatus.OK if alive or said_goodbye else messages.DiagnosticStatus.ERROR
    text = "joined the bus" if alive else "stopped and left the bus" if said_goodbye else \
        "left the bus without stopping (crash, kill or cut link)"
    return messages.DiagnosticArray(messages.Header(messages.Time.from_ns(stamp_ns)), [messages.DiagnosticStatus(
        level, service, text, "", [messages.KeyValue("alive", str(alive).lower())])]).encode()


def peer_events(data: bytes) -> list[tuple[str, bool]]:
    """(service, alive) of a /recorder/peers message."""
    msg = messages.DiagnosticArray.decode(data)
    return [(st.name, {kv.key: kv.value for kv in st.values}.get("alive") == "true") for st in msg.status]
