"""rmw_zenoh's wire format: the key expressions, graph tokens, QoS strings and sample attachments a
ROS 2 node on rmw_zenoh writes and expects, so mason's services are ROS 2 nodes on the wire.

Pure string and byte work, no sessions. Facts and their sources (ros2/rmw_zenoh, docs/design.md and
rmw_zenoh_cpp/src/detail/: liveliness_utils.cpp, attachment_helpers.cpp, qos.cpp) are collected in
docs/ros2.md; the tests check each against the examples published there.

- data key: `<domain>/<name without leading slash>/<pkg>::msg::dds_::<Type>_/<RIHS01 hash>`
- graph token: `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node>`
  and, for endpoints, `/<topic>/<dds type>/<hash>/<qos>`, with `/` in a name written `%`
- attachment: int64 sequence number, int64 source timestamp (ns), the 16-byte GID as a sequence
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import xxhash

LIVELINESS_ROOT = "@ros2_lv"
GID_BYTES = 16
NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT = "NN", "MP", "MS", "SS", "SC"
ENTITY_KINDS = (NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT)
# zenoh's serializer: two int64 little-endian, then a sequence as a LEB128 length (16 fits one byte)
_ATTACHMENT = struct.Struct(f"<qqB{GID_BYTES}s")
ATTACHMENT_BYTES = _ATTACHMENT.size   # 33


class WireError(ValueError):
    """A key, token or attachment that is not in rmw_zenoh's format."""


# --- names ----------------------------------------------------------------------------------------

def mangle(name: str) -> str:
    """A name as one key chunk: `/` becomes `%`, an empty name `%` (rmw_zenoh's mangle_name)."""
    return name.replace("/", "%") if name else "%"


def demangle(chunk: str) -> str:
    return "" if chunk == "%" else chunk.replace("%", "/")


def check_namespace(namespace: str) -> str:
    """A ROS namespace as rmw_zenoh writes it: "" for the root, else `/a/b` (no trailing slash)."""
    ns = namespace.rstrip("/")
    if ns and not ns.startswith("/"):
        raise WireError(f"namespace {namespace!r} must be absolute, e.g. '/mason'")
    for token in ns.split("/")[1:]:
        if not token or not (token[0].isalpha() or token[0] == "_") or not all(c.isalnum() or c == "_" for c in token):
            raise WireError(f"namespace {namespace!r}: each part must be letters, digits and '_', not starting with a "
                            f"digit (ROS 2 name rules)")
    return ns


def resolve(namespace: str, name: str) -> str:
    """The fully qualified name of a topic, service or action: relative names go under the namespace."""
    return name if name.startswith("/") else f"{namespace}/{name}"


def dds_type_name(type_name: str) -> str:
    """`sensor_msgs/msg/JointState` -> `sensor_msgs::msg::dds_::JointState_` (also srv and action types)."""
    pkg, kind, base = type_name.split("/")
    return f"{pkg}::{kind}::dds_::{base}_"


def ros_type_name(dds_name: str) -> str:
    """The inverse of dds_type_name."""
    parts = dds_name.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        raise WireError(f"{dds_name!r} is not a DDS type name such as 'sensor_msgs::msg::dds_::JointState_'")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def data_key(domain_id: int, fqn: str, type_name: str, type_hash: str) -> str:
    """The key expression of a topic's samples or of a service's queries."""
    return f"{domain_id}/{fqn.lstrip('/')}/{dds_type_name(type_name)}/{type_hash}"


@dataclass(frozen=True)
class DataKey:
    domain_id: int
    name: str          # fully qualified, with its leading slash
    type_name: str     # "pkg/msg/T"
    type_hash: str


def relative_name(namespace: str, key: str) -> str | None:
    """The topic name, relative to `namespace`, of a data key; None for a key of another namespace
    or one not in rmw_zenoh's format."""
    try:
        name = parse_data_key(key).name
    except WireError:
        return None
    head = namespace + "/"
    return name[len(head):] if name.startswith(head) else None


def parse_data_key(key: str) -> DataKey:
    parts = key.split("/")
    if len(parts) < 4 or not parts[0].isdigit() or not parts[-1].startswith("RIHS01_"):
        raise WireError(f"{key!r} is not a ROS 2 data key '<domain>/<name>/<dds type>/<RIHS01 hash>'")
    return DataKey(int(parts[0]), "/" + "/".join(parts[1:-2]), ros_type_name(parts[-2]), parts[-1])


# --- QoS --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Qos:
    """The QoS a publisher offers or a subscription asks for, as far as mason uses it (deadline,
    lifespan and liveliness stay at rmw's defaults: infinite, automatic)."""
    reliability: str = "reliable"      # reliable | best_effort
    durability: str = "volatile"       # volatile | transient_local
    history: str = "keep_last"         # keep_last | keep_all
    depth: int = 10

    def token(self) -> str:
        """The QoS chunk of a graph token, values equal to rmw_zenoh's defaults left empty."""
        rel = "" if self.reliability == "reliable" else str(_RELIABILITY[self.reliability])
        dur = "" if self.durability == "volatile" else str(_DURABILITY[self.durability])
        hist = "" if self.history == "keep_last" else str(_HISTORY[self.history])
        # keep-all has no depth (rmw's 0, adapted to the default and so left out)
        depth = "" if self.history == "keep_all" or self.depth == _DEFAULT_DEPTH else str(self.depth)
        return f"{rel}:{dur}:{hist},{depth}:,:,:,,"

    @staticmethod
    def parse(chunk: str) -> Qos:
        try:
            rel, dur, hist, _deadline, _lifespan, _liveliness = chunk.split(":")
            h, depth = hist.split(",")
            history = _name(_HISTORY, h, "keep_last")
            return Qos(_name(_RELIABILITY, rel, "reliable"), _name(_DURABILITY, dur, "volatile"), history,
                       int(depth) if depth else 0 if history == "keep_all" else _DEFAULT_DEPTH)
        except (ValueError, KeyError):
            raise WireError(f"{chunk!r} is not an rmw_zenoh QoS string such as '::,10:,:,:,,'") from None

    def describe(self) -> str:
        depth = f" (depth {self.depth})" if self.history == "keep_last" else ""
        return f"{self.reliability}, {self.durability}, {self.history}{depth}"


# rmw_qos_*_policy_e values (rmw/types.h); an empty field in a token is rmw_zenoh's default
# (reliable, volatile, keep last, depth 42: qos.cpp), the durability's since Jazzy 0.2.3 / Rolling 0.5.0
_DEFAULT_DEPTH = 42
_RELIABILITY = {"reliable": 1, "best_effort": 2}
_DURABILITY = {"transient_local": 1, "volatile": 2}
_HISTORY = {"keep_last": 1, "keep_all": 2}


def _name(table: dict[str, int], code: str, default: str) -> str:
    if not code:
        return default
    return {v: k for k, v in table.items()}[int(code)]


DEFAULT_QOS = Qos()
LATCHED_QOS = Qos(durability="transient_local", depth=1)   # /robot_description, /tf_static
STREAM_QOS = Qos(history="keep_all", depth=0)              # BLOCK congestion control: nothing dropped


# --- graph tokens -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Entity:
    """One graph token: a node, or one of its publishers, subscriptions, service servers or clients."""
    domain_id: int
    zid: str
    node_id: int
    entity_id: int
    kind: str              # NN | MP | MS | SS | SC
    namespace: str         # "" or "/a/b"
    node: str
    enclave: str = ""
    name: str = ""         # fully qualified topic or service name (endpoints only)
    type_name: str = ""    # "pkg/msg/T" (endpoints only)
    type_hash: str = ""
    qos: Qos | None = None

    def token(self) -> str:
        head = (f"{LIVELINESS_ROOT}/{self.domain_id}/{self.zid}/{self.node_id}/{self.entity_id}/{self.kind}/"
                f"{mangle(self.enclave)}/{mangle(self.namespace)}/{self.node}")
        if self.kind == NODE:
            return head
        qos = (self.qos or DEFAULT_QOS).token()
        return f"{head}/{mangle(self.name)}/{dds_type_name(self.type_name)}/{self.type_hash}/{qos}"

    @property
    def node_fqn(self) -> str:
        return f"{self.namespace}/{self.node}"

    @property
    def gid(self) -> bytes:
        """rmw_zenoh's GID of the entity: XXH3-128 of its token, little-endian (liveliness_utils.cpp),
        so a ROS 2 peer works out from the token the GID the attachments carry."""
        return gid_of(self.token())


def gid_of(token: str) -> bytes:
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(GID_BYTES, "little")


def parse_token(key: str) -> Entity:
    """The entity a graph token announces; WireError for anything else."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != LIVELINESS_ROOT or parts[5] not in ENTITY_KINDS:
        raise WireError(f"{key!r} is not an rmw_zenoh graph token")
    try:
        domain, nid, eid = int(parts[1]), int(parts[3]), int(parts[4])
    except ValueError:
        raise WireError(f"{key!r}: domain, node and entity ids must be integers") from None
    base: dict[str, Any] = dict(domain_id=domain, zid=parts[2], node_id=nid, entity_id=eid, kind=parts[5],
                enclave=demangle(parts[6]), namespace=demangle(parts[7]), node=parts[8])
    if parts[5] == NODE:
        if len(parts) != 9:
            raise WireError(f"{key!r}: a node token has 9 chunks, not {len(parts)}")
        return Entity(**base)
    if len(parts) != 13:
        raise WireError(f"{key!r}: an endpoint token has 13 chunks, not {len(parts)}")
    return Entity(**base, name=demangle(parts[9]), type_name=ros_type_name(parts[10]), type_hash=parts[11],
                  qos=Qos.parse(parts[12]))


def graph_key(domain_id: int, namespace: str | None = None, node: str = "*", kind: str = "*") -> str:
    """A key expression for the graph tokens of a domain, optionally of one namespace, node and kind."""
    ns = "*" if namespace is None else mangle(namespace)
    tail = "" if kind == NODE else "/**"
    return f"{LIVELINESS_ROOT}/{domain_id}/*/*/*/{kind}/*/{ns}/{node}{tail}"


# --- attachment ---------------------------------------------------------------------------------------

def attachment(sequence_number: int, timestamp_ns: int, gid: bytes) -> bytes:
    """The 33 bytes rmw_zenoh puts on every sample and query (and its replies)."""
    return _ATTACHMENT.pack(sequence_number, timestamp_ns, GID_BYTES, gid)


@dataclass(frozen=True)
class Attachment:
    sequence_number: int
    timestamp_ns: int
    gid: bytes


def attachment_source(data: bytes) -> tuple[int, int, bytes] | None:
    """(sequence number, source timestamp ns, GID) of an attachment, or None for one in another
    format: the recorder's per-message path, without building an Attachment."""
    if len(data) != ATTACHMENT_BYTES:
        return None
    sn, ts, n, gid = _ATTACHMENT.unpack(data)
    return (sn, ts, gid) if n == GID_BYTES else None


def parse_attachment(data: bytes) -> Attachment:
    if len(data) != ATTACHMENT_BYTES:
        raise WireError(f"an rmw_zenoh attachment has {ATTACHMENT_BYTES} bytes, not {len(data)}")
    sn, ts, n, gid = _ATTACHMENT.unpack(data)
    if n != GID_BYTES:
        raise WireError(f"attachment GID length {n}, expected {GID_BYTES}")
    return Attachment(sn, ts, gid)
