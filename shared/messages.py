"""Message types on the bus: ROS 2 messages as Python dataclasses, serialised as CDR.

The wire format of every type is its `.msg` file under `shared/msgs/<package>/<Type>.msg`; the
dataclass below mirrors it field for field (checked when this module is imported), so a typo in a
field name fails at import, not on the robot. Recordings carry the same `.msg` text as their schema,
which is what makes them ROS 2-style MCAP files that Foxglove, ROS 2 tools and Rerun can read.

Encoding is plain little-endian CDR (XCDR1, encapsulation 0x0001) as rmw implementations write it.
Numeric arrays decode to numpy arrays; a malformed payload raises `DecodeError` and nothing else.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np

from shared import hot_codecs, rosidl

MSG_DIR = Path(__file__).parent / "msgs"
CDR_LE_HEADER = b"\x00\x01\x00\x00"
# Largest sequence a decoder accepts; a hostile length prefix must not allocate gigabytes.
MAX_SEQUENCE_LEN = 1 << 20

_PRIMITIVES: dict[str, str] = {
    "bool": "?", "byte": "B", "char": "B", "int8": "b", "uint8": "B", "int16": "h", "uint16": "H",
    "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q", "float32": "f", "float64": "d",
}
_NUMPY_ARRAYS = {"float64": "<f8", "float32": "<f4", "int32": "<i4", "uint32": "<u4", "int64": "<i8",
                 "uint64": "<u8", "int16": "<i2", "uint16": "<u2", "int8": "i1", "uint8": "u1", "byte": "u1",
                 "char": "u1"}


class DecodeError(ValueError):
    """A payload that is not a valid CDR encoding of the expected type."""


@dataclass(frozen=True)
class MsgField:
    name: str
    type: str          # primitive name, "string", or a message type ("pkg/Type"; "pkg/srv/S_Request" ...)
    is_sequence: bool
    array_size: int = 0   # a fixed-size array T[N]: N (no length on the wire)


def _msg_path(msgtype: str) -> Path:
    pkg, name = msgtype.split("/")
    return MSG_DIR / pkg / f"{name}.msg"


def msg_text(msgtype: str) -> str:
    return _msg_path(msgtype).read_text()


def short_name(full: str) -> str:
    """The name this module registers a type under: `pkg/T` for a message, the full name for the
    structs a service or action defines (`control_msgs/action/FollowJointTrajectory_Goal`)."""
    pkg, kind, base = full.split("/")
    return f"{pkg}/{base}" if kind == "msg" else full


def _from_struct(struct: rosidl.Struct) -> tuple[list[MsgField], dict[str, Any]]:
    fields = [MsgField(f.name, f.base if f.base in _PRIMITIVES or f.base == "string" else short_name(f.base),
                       f.is_sequence, f.capacity if f.array == "fixed" else 0) for f in struct.fields]
    constants = {c.name: float(c.value) if c.type.startswith("float") else int(c.value) for c in struct.constants}
    return fields, constants


def parse_msg(text: str, package: str) -> tuple[list[MsgField], dict[str, Any]]:
    """Fields and constants of a .msg text (shared/rosidl.py parses). Relative type names resolve in `package`."""
    return _from_struct(rosidl.parse_struct(text, f"{package}/msg/_"))


def fields_of(msgtype: str) -> tuple[list[MsgField], dict[str, Any]]:
    """Fields and constants of a registered type's definition (a .msg, or part of a .srv or .action)."""
    return _from_struct(rosidl.LIBRARY.struct(rosidl.full_name(msgtype)))


def schema_text(msgtype: str) -> str:
    """The ros2msg schema of a type: its definition followed by every type it uses, once each."""
    return rosidl.LIBRARY.schema_text(rosidl.full_name(msgtype))


# --- codec --------------------------------------------------------------------------------------
# A codec is a pair of closures built once per type: enc(buf, value) appends to a bytearray,
# dec(buf, offset) -> (value, offset). Alignment counts from the end of the 4-byte encapsulation.

Encoder = Callable[[bytearray, Any], None]
Decoder = Callable[[memoryview, int], tuple[Any, int]]
_REGISTRY: dict[str, type[Message]] = {}
M = TypeVar("M", bound="Message")
_ZEROS = tuple(b"\x00" * n for n in range(8))   # padding by length


def _pad(buf: bytearray, size: int) -> None:
    pad = -(len(buf) - 4) % size
    if pad:
        buf += b"\x00" * pad


def _aligned(off: int, size: int) -> int:
    return off + (-(off - 4) % size)


def _need(buf: memoryview, off: int, n: int) -> None:
    if off + n > len(buf):
        raise DecodeError(f"truncated: need {n} bytes at offset {off}, have {len(buf) - off}")


def _read_len(buf: memoryview, off: int, elem_size: int) -> tuple[int, int]:
    off = _aligned(off, 4)
    _need(buf, off, 4)
    (n,) = struct.unpack_from("<I", buf, off)
    off += 4
    if n > MAX_SEQUENCE_LEN or n * max(elem_size, 1) > len(buf) - off:
        raise DecodeError(f"sequence length {n} at offset {off - 4} exceeds the payload")
    return n, off


def _primitive(typ: str) -> tuple[Encoder, Decoder]:
    st = struct.Struct("<" + _PRIMITIVES[typ])
    size = st.size

    def enc(buf: bytearray, v: Any) -> None:
        _pad(buf, size)
        buf += st.pack(v)

    def dec(buf: memoryview, off: int) -> tuple[Any, int]:
        off = _aligned(off, size)
        _need(buf, off, size)
        return st.unpack_from(buf, off)[0], off + size

    return enc, dec


_U32 = struct.Struct("<I")


def _enc_string(buf: bytearray, v: str) -> None:
    data = v.encode()
    buf += _ZEROS[-(len(buf) - 4) % 4]
    buf += _U32.pack(len(data) + 1)
    buf += data
    buf += b"\x00"


def _dec_string(buf: memoryview, off: int) -> tuple[str, int]:
    off += -(off - 4) % 4
    (n,) = _U32.unpack_from(buf, off)   # struct.error when truncated: DecodeError in Message.decode
    off += 4
    if n == 0:
        return "", off
    end = off + n
    if n > MAX_SEQUENCE_LEN or end > len(buf):
        raise DecodeError(f"sequence length {n} at offset {off - 4} exceeds the payload")
    if buf[end - 1] != 0:
        raise DecodeError(f"string at offset {off} is not NUL-terminated")
    try:
        return str(buf[off:end - 1], "utf-8"), end
    except UnicodeDecodeError as exc:
        raise DecodeError(f"string at offset {off} is not UTF-8: {exc}") from None


def _numeric_sequence(typ: str) -> tuple[Encoder, Decoder]:
    dtype = np.dtype(_NUMPY_ARRAYS[typ])
    size = dtype.itemsize
    u32 = struct.Struct("<I")
    pack_len, unpack_len = u32.pack, u32.unpack_from
    empty = np.zeros(0, dtype)

    def enc(buf: bytearray, v: Any) -> None:
        arr = np.ascontiguousarray(v, dtype=dtype)
        buf += _ZEROS[-(len(buf) - 4) % 4]
        n = arr.size
        buf += pack_len(n)
        if n:
            if size > 4:
                buf += _ZEROS[-(len(buf) - 4) % size]
            buf += arr.tobytes()

    def dec(buf: memoryview, off: int) -> tuple[Any, int]:
        off += -(off - 4) % 4
        (n,) = unpack_len(buf, off)   # struct.error when truncated: DecodeError in Message.decode
        off += 4
        if not n:
            return empty.copy(), off
        off += -(off - 4) % size
        end = off + n * size
        if n > MAX_SEQUENCE_LEN or end > len(buf):
            raise DecodeError(f"sequence length {n} at offset {off - 4} exceeds the payload")
        return np.frombuffer(buf, dtype, n, off).copy(), end

    return enc, dec


def _string_sequence() -> tuple[Encoder, Decoder]:
    """string[]: joint names ride on every state and command, so the encoded block of the last few
    name lists is kept and reused; a block that matches byte for byte decodes to the same names."""
    enc_cache: dict[tuple[str, ...], bytes] = {}
    dec_cache: list[tuple[bytes, tuple[str, ...]]] = []

    def block(v: tuple[str, ...]) -> bytes:
        out = bytearray(CDR_LE_HEADER)     # alignment counts from here, as in the message
        out += struct.pack("<I", len(v))
        for item in v:
            _enc_string(out, item)
        return bytes(out[4:])

    def enc(buf: bytearray, v: Any) -> None:
        key = tuple(v)
        data = enc_cache.get(key)
        if data is None:
            if len(enc_cache) >= 16:
                enc_cache.clear()
            data = enc_cache[key] = block(key)
        buf += _ZEROS[-(len(buf) - 4) % 4]   # the block starts 4-aligned, so its padding is its own
        buf += data

    def dec(buf: memoryview, off: int) -> tuple[Any, int]:
        off += -(off - 4) % 4
        for data, names in dec_cache:
            end = off + len(data)
            if buf[off:end] == data:
                return list(names), end
        start = off
        n, off = _read_len(buf, off, 4)
        out = []
        for _ in range(n):
            item, off = _dec_string(buf, off)
            out.append(item)
        if len(dec_cache) >= 4:
            dec_cache.pop(0)
        dec_cache.append((bytes(buf[start:off]), tuple(out)))
        return out, off

    return enc, dec


def _sequence(item_enc: Encoder, item_dec: Decoder, min_size: int) -> tuple[Encoder, Decoder]:
    def enc(buf: bytearray, v: Any) -> None:
        _pad(buf, 4)
        buf += struct.pack("<I", len(v))
        for item in v:
            item_enc(buf, item)

    def dec(buf: memoryview, off: int) -> tuple[Any, int]:
        n, off = _read_len(buf, off, min_size)
        out = []
        for _ in range(n):
            item, off = item_dec(buf, off)
            out.append(item)
        return out, off

    return enc, dec


def _bool_sequence() -> tuple[Encoder, Decoder]:
    """bool[] as one struct call (the controller's saturation flags, every state it publishes)."""

    def enc(buf: bytearray, v: Any) -> None:
        buf += _ZEROS[-(len(buf) - 4) % 4]
        buf += struct.pack(f"<I{len(v)}?", len(v), *v)

    def dec(buf: memoryview, off: int) -> tuple[Any, int]:
        n, off = _read_len(buf, off, 1)
        return list(struct.unpack_from(f"<{n}?", buf, off)), off + n

    return enc, dec


def _fixed_numeric(typ: str, n: int) -> tuple[Encoder, Decoder]:
    """T[N] of a numeric type: N values, no length (a UUID's uint8[16]); bytes are taken as uint8[N]."""
    dtype = np.dtype(_NUMPY_ARRAYS[typ])
    size = dtype.itemsize

    def enc(buf: bytearray, v: Any) -> None:
        arr = np.frombuffer(v, dtype) if isinstance(v, (bytes, bytearray)) else np.ascontiguousarray(v, dtype=dtype)
        if arr.size != n:
            raise ValueError(f"{typ}[{n}] needs {n} values, not {arr.size}")
        _pad(buf, size)
        buf += arr.tobytes()

    def dec(buf: memoryview, off: int) -> tuple[Any, int]:
        off = _aligned(off, size)
        _need(buf, off, n * size)
        return np.frombuffer(buf, dtype, n, off).copy(), off + n * size

    return enc, dec


def _fixed(item_enc: Encoder, item_dec: Decoder, n: int) -> tuple[Encoder, Decoder]:
    def enc(buf: bytearray, v: Any) -> None:
        if len(v) != n:
            raise ValueError(f"a fixed array of {n} items, not {len(v)}")
        for item in v:
            item_enc(buf, item)

    def dec(buf: memoryview, off: int) -> tuple[Any, int]:
        out = []
        for _ in range(n):
            item, off = item_dec(buf, off)
            out.append(item)
        return out, off

    return enc, dec


def _field_codec(f: MsgField) -> tuple[Encoder, Decoder]:
    if f.array_size:
        if f.type in _NUMPY_ARRAYS:
            return _fixed_numeric(f.type, f.array_size)
        return _fixed(*_field_codec(MsgField(f.name, f.type, False)), f.array_size)
    if f.type == "string":
        if f.is_sequence:
            return _string_sequence()
        base: tuple[Encoder, Decoder] = (_enc_string, _dec_string)
        min_size = 4
    elif f.type in _PRIMITIVES:
        if f.is_sequence and f.type in _NUMPY_ARRAYS:
            return _numeric_sequence(f.type)
        if f.is_sequence and f.type == "bool":
            return _bool_sequence()
        base = _primitive(f.type)
        min_size = struct.calcsize(_PRIMITIVES[f.type])
    else:
        cls = _REGISTRY[f.type]
        base = (cls._enc_body, cls._dec_body)
        min_size = 1
    return _sequence(*base, min_size) if f.is_sequence else base




def _compile(cls: type[Message], fields: list[MsgField], nested: dict[str, type[Message]]) -> tuple[Encoder, Decoder]:
    """Generate straight-line encode/decode functions for one type.

    Nested messages are inlined and runs of same-sized primitives are packed with one struct
    call, so a JointState costs a handful of calls rather than one per field; strings and
    sequences use the helpers above. Truncated input surfaces as struct.error/ValueError, which
    `Message.decode` turns into DecodeError.
    """
    ns: dict[str, Any] = {"_Z": _ZEROS}
    enc: list[str] = []
    dec: list[str] = []
    counter = iter(range(1 << 30))

    def emit(kind: type[Message], flds: list[MsgField], path: str) -> str:
        values: list[str] = []
        i = 0
        while i < len(flds):
            f = flds[i]
            k = next(counter)
            if f.type in _PRIMITIVES and not f.is_sequence and not f.array_size:
                size = struct.calcsize(_PRIMITIVES[f.type])
                group = [f]
                while (i + len(group) < len(flds) and not flds[i + len(group)].is_sequence
                       and not flds[i + len(group)].array_size
                       and flds[i + len(group)].type in _PRIMITIVES
                       and struct.calcsize(_PRIMITIVES[flds[i + len(group)].type]) == size):
                    group.append(flds[i + len(group)])
                st = struct.Struct("<" + "".join(_PRIMITIVES[g.type] for g in group))
                ns[f"_S{k}"] = st
                if size > 1:
                    enc.append(f"buf += _Z[-(len(buf) - 4) % {size}]")
                    dec.append(f"o += -(o - 4) % {size}")
                enc.append(f"buf += _S{k}.pack({', '.join(f'{path}.{g.name}' for g in group)})")
                names = [f"v{k}_{j}" for j in range(len(group))]
                dec.append(f"{', '.join(names)}, = _S{k}.unpack_from(b, o)")
                dec.append(f"o += {st.size}")
                values += names
                i += len(group)
                continue
            if "/" in f.type and not f.is_sequence and not f.array_size:
                sub = nested.get(f.type) or _REGISTRY[f.type]
                values.append(emit(sub, sub._msg_fields, f"{path}.{f.name}"))
            else:
                ns[f"_e{k}"], ns[f"_d{k}"] = _field_codec(f)
                enc.append(f"_e{k}(buf, {path}.{f.name})")
                dec.append(f"v{k}, o = _d{k}(b, o)")
                values.append(f"v{k}")
            i += 1
        k = next(counter)
        ns[f"_C{k}"] = kind
        dec.append(f"v{k} = _C{k}({', '.join(values)})")
        return f"v{k}"

    result = emit(cls, fields, "m")
    src = ("def enc_body(buf, m):\n    " + "\n    ".join(enc or ["pass"]) + "\n"
           "def dec_body(b, o):\n    " + "\n    ".join(dec) + f"\n    return {result}, o\n")
    exec(compile(src, f"<cdr codec {cls.__name__}>", "exec"), ns)
    return ns["enc_body"], ns["dec_body"]


def message(msgtype: str, library: rosidl.Library | None = None,
            nested: dict[str, type[Message]] | None = None) -> Callable[[type[M]], type[M]]:
    """Bind a dataclass to its .msg definition and give it `encode()` and `decode()`. With `library`,
    the definition is another version's of a type this module knows (it is then not registered,
    and `nested` names the classes of that version's nested types)."""

    def bind(cls: type[M]) -> type[M]:
        fields, constants = _from_struct((library or rosidl.LIBRARY).struct(rosidl.full_name(msgtype)))
        if not dataclasses.is_dataclass(cls):
            raise TypeError(f"{cls.__name__} must be a dataclass to be bound to {msgtype}")
        names = [f.name for f in dataclasses.fields(cls)]
        if names != [f.name for f in fields]:
            raise TypeError(f"{cls.__name__} fields {names} do not match {msgtype}.msg {[f.name for f in fields]}")
        for k, v in constants.items():
            if getattr(cls, k, None) != v:
                raise TypeError(f"{cls.__name__}.{k} must equal the .msg constant {v}")
        cls._msg_fields = fields
        enc_body, dec_body = _compile(cls, fields, nested or {})
        cls._enc_body = staticmethod(enc_body)
        cls._dec_body = staticmethod(dec_body)
        cls.__msgtype__ = msgtype
        if library is None:
            _REGISTRY[msgtype] = cls
        return cls

    return bind


class Message:
    """Base of every bus message: `msg.encode()` gives CDR bytes, `Type.decode(data)` reads them."""

    __slots__ = ()
    __msgtype__: ClassVar[str]
    _msg_fields: ClassVar[list[MsgField]]
    _enc_body: ClassVar[staticmethod[[bytearray, Any], None]]
    _dec_body: ClassVar[staticmethod[[memoryview, int], tuple[Any, int]]]

    def encode(self) -> bytes:
        buf = bytearray(CDR_LE_HEADER)
        self._enc_body(buf, self)
        return bytes(buf)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview) -> Any:
        buf = memoryview(data).cast("B") if not isinstance(data, memoryview) else data
        if len(buf) < 4 or bytes(buf[:2]) not in (b"\x00\x01",):
            raise DecodeError(f"{cls.__msgtype__}: not little-endian CDR (header {bytes(buf[:4]).hex()})")
        try:
            msg, off = cls._dec_body(buf, 4)
        except DecodeError as exc:
            raise DecodeError(f"{cls.__msgtype__}: {exc}") from None
        except struct.error as exc:   # a fixed-size read past the end
            raise DecodeError(f"{cls.__msgtype__}: truncated ({exc})") from None
        except (ValueError, TypeError, IndexError) as exc:
            raise DecodeError(f"{cls.__msgtype__}: {exc}") from None
        if len(buf) - off > 3:  # CDR may pad the end to 4 bytes, never more
            raise DecodeError(f"{cls.__msgtype__}: {len(buf) - off} trailing bytes after the message")
        return msg

    @classmethod
    def schema(cls) -> str:
        return schema_text(cls.__msgtype__)


def message_type(msgtype: str) -> type[Message]:
    """The dataclass registered for a ROS type name such as 'sensor_msgs/JointState'."""
    return _REGISTRY[msgtype]


def _f64() -> np.ndarray:
    return np.zeros(0)


# --- types --------------------------------------------------------------------------------------

@message("builtin_interfaces/Time")
@dataclass(slots=True)
class Time(Message):
    sec: int = 0
    nanosec: int = 0

    @classmethod
    def from_ns(cls, stamp_ns: int) -> Time:
        return cls(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)

    @property
    def ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nanosec


@message("builtin_interfaces/Duration")
@dataclass(slots=True)
class Duration(Message):
    sec: int = 0
    nanosec: int = 0

    @classmethod
    def from_s(cls, t_s: float) -> Duration:
        ns = round(t_s * 1e9)
        return cls(ns // 1_000_000_000, ns % 1_000_000_000)

    @property
    def s(self) -> float:
        return self.sec + self.nanosec * 1e-9


@message("std_msgs/Header")
@dataclass(slots=True)
class Header(Message):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@message("std_msgs/String")
@dataclass(slots=True)
class String(Message):
    data: str = ""


@message("sensor_msgs/JointState")
@dataclass(slots=True)
class JointState(Message):
    header: Header = field(default_factory=Header)
    name: list[str] = field(default_factory=list)
    position: np.ndarray = field(default_factory=_f64)   # rad or m
    velocity: np.ndarray = field(default_factory=_f64)   # rad/s or m/s
    effort: np.ndarray = field(default_factory=_f64)     # N m or N


@message("trajectory_msgs/JointTrajectoryPoint")
@dataclass(slots=True)
class JointTrajectoryPoint(Message):
    positions: np.ndarray = field(default_factory=_f64)
    velocities: np.ndarray = field(default_factory=_f64)
    accelerations: np.ndarray = field(default_factory=_f64)
    effort: np.ndarray = field(default_factory=_f64)
    time_from_start: Duration = field(default_factory=Duration)


@message("trajectory_msgs/JointTrajectory")
@dataclass(slots=True)
class JointTrajectory(Message):
    header: Header = field(default_factory=Header)
    joint_names: list[str] = field(default_factory=list)
    points: list[JointTrajectoryPoint] = field(default_factory=list)


@message("rosgraph_msgs/Clock")
@dataclass(slots=True)
class Clock(Message):
    clock: Time = field(default_factory=Time)


@message("diagnostic_msgs/KeyValue")
@dataclass(slots=True)
class KeyValue(Message):
    key: str = ""
    value: str = ""


@message("diagnostic_msgs/DiagnosticStatus")
@dataclass(slots=True)
class DiagnosticStatus(Message):
    OK: ClassVar[int] = 0
    WARN: ClassVar[int] = 1
    ERROR: ClassVar[int] = 2
    STALE: ClassVar[int] = 3
    level: int = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: list[KeyValue] = field(default_factory=list)


@message("diagnostic_msgs/DiagnosticArray")
@dataclass(slots=True)
class DiagnosticArray(Message):
    header: Header = field(default_factory=Header)
    status: list[DiagnosticStatus] = field(default_factory=list)


@message("geometry_msgs/Vector3")
@dataclass(slots=True)
class Vector3(Message):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


@message("geometry_msgs/Quaternion")
@dataclass(slots=True)
class Quaternion(Message):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 1.0

    @classmethod
    def about_z(cls, yaw_rad: float) -> Quaternion:
        """A turn of `yaw_rad` about z: the heading of a ground robot."""
        return cls(0.0, 0.0, math.sin(yaw_rad / 2), math.cos(yaw_rad / 2))

    @property
    def yaw_rad(self) -> float:
        """The heading this rotation gives x (about z), the inverse of `about_z`."""
        x, y, z, w = self.x, self.y, self.z, self.w
        return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@message("geometry_msgs/Transform")
@dataclass(slots=True)
class Transform(Message):
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@message("geometry_msgs/TransformStamped")
@dataclass(slots=True)
class TransformStamped(Message):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


@message("tf2_msgs/TFMessage")
@dataclass(slots=True)
class TFMessage(Message):
    transforms: list[TransformStamped] = field(default_factory=list)


@message("geometry_msgs/Twist")
@dataclass(slots=True)
class Twist(Message):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


def _cov36() -> np.ndarray:
    return np.zeros(36)


@message("geometry_msgs/Point")
@dataclass(slots=True)
class Point(Message):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


@message("geometry_msgs/Pose")
@dataclass(slots=True)
class Pose(Message):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@message("geometry_msgs/PoseWithCovariance")
@dataclass(slots=True)
class PoseWithCovariance(Message):
    pose: Pose = field(default_factory=Pose)
    covariance: np.ndarray = field(default_factory=_cov36)   # 6 x 6 row-major: x, y, z, roll, pitch, yaw


@message("geometry_msgs/TwistWithCovariance")
@dataclass(slots=True)
class TwistWithCovariance(Message):
    twist: Twist = field(default_factory=Twist)
    covariance: np.ndarray = field(default_factory=_cov36)


@message("nav_msgs/Odometry")
@dataclass(slots=True)
class Odometry(Message):
    header: Header = field(default_factory=Header)      # frame_id: the pose's frame (odom)
    child_frame_id: str = ""                            # the twist's frame (base_footprint)
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@message("sensor_msgs/LaserScan")
@dataclass(slots=True)
class LaserScan(Message):
    header: Header = field(default_factory=Header)
    angle_min: float = 0.0          # rad
    angle_max: float = 0.0          # rad
    angle_increment: float = 0.0    # rad
    time_increment: float = 0.0     # s between rays
    scan_time: float = 0.0          # s between scans
    range_min: float = 0.0          # m
    range_max: float = 0.0          # m
    ranges: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.float32))        # m
    intensities: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.float32))


@message("trajectory_msgs/MultiDOFJointTrajectoryPoint")
@dataclass(slots=True)
class MultiDOFJointTrajectoryPoint(Message):
    transforms: list[Transform] = field(default_factory=list)
    velocities: list[Twist] = field(default_factory=list)
    accelerations: list[Twist] = field(default_factory=list)
    time_from_start: Duration = field(default_factory=Duration)


@message("trajectory_msgs/MultiDOFJointTrajectory")
@dataclass(slots=True)
class MultiDOFJointTrajectory(Message):
    header: Header = field(default_factory=Header)
    joint_names: list[str] = field(default_factory=list)
    points: list[MultiDOFJointTrajectoryPoint] = field(default_factory=list)


# --- actions (action_msgs: the protocol every ROS 2 action speaks) ----------------------------------

def _uuid() -> np.ndarray:
    return np.zeros(16, np.uint8)


@message("unique_identifier_msgs/UUID")
@dataclass(slots=True)
class UUID(Message):
    uuid: np.ndarray = field(default_factory=_uuid)   # uint8[16]; bytes are taken too

    @property
    def hex(self) -> str:
        return bytes(np.asarray(self.uuid, np.uint8)).hex()


@message("action_msgs/GoalInfo")
@dataclass(slots=True)
class GoalInfo(Message):
    goal_id: UUID = field(default_factory=UUID)
    stamp: Time = field(default_factory=Time)   # when the server accepted it


@message("action_msgs/GoalStatus")
@dataclass(slots=True)
class GoalStatus(Message):
    STATUS_UNKNOWN: ClassVar[int] = 0
    STATUS_ACCEPTED: ClassVar[int] = 1
    STATUS_EXECUTING: ClassVar[int] = 2
    STATUS_CANCELING: ClassVar[int] = 3
    STATUS_SUCCEEDED: ClassVar[int] = 4
    STATUS_CANCELED: ClassVar[int] = 5
    STATUS_ABORTED: ClassVar[int] = 6
    goal_info: GoalInfo = field(default_factory=GoalInfo)
    status: int = 0


@message("action_msgs/GoalStatusArray")
@dataclass(slots=True)
class GoalStatusArray(Message):
    status_list: list[GoalStatus] = field(default_factory=list)


@message("action_msgs/srv/CancelGoal_Request")
@dataclass(slots=True)
class CancelGoalRequest(Message):
    goal_info: GoalInfo = field(default_factory=GoalInfo)   # zero id: every goal; zero stamp: any time


@message("action_msgs/srv/CancelGoal_Response")
@dataclass(slots=True)
class CancelGoalResponse(Message):
    ERROR_NONE: ClassVar[int] = 0
    ERROR_REJECTED: ClassVar[int] = 1
    ERROR_UNKNOWN_GOAL_ID: ClassVar[int] = 2
    ERROR_GOAL_TERMINATED: ClassVar[int] = 3
    return_code: int = 0
    goals_canceling: list[GoalInfo] = field(default_factory=list)


@message("service_msgs/ServiceEventInfo")
@dataclass(slots=True)
class ServiceEventInfo(Message):
    """Part of every service's event message, so of its type hash (mason publishes no events)."""
    REQUEST_SENT: ClassVar[int] = 0
    REQUEST_RECEIVED: ClassVar[int] = 1
    RESPONSE_SENT: ClassVar[int] = 2
    RESPONSE_RECEIVED: ClassVar[int] = 3
    event_type: int = 0
    stamp: Time = field(default_factory=Time)
    client_gid: np.ndarray = field(default_factory=_uuid)   # char[16]
    sequence_number: int = 0


# --- control_msgs/action/FollowJointTrajectory (control_msgs 5.x, as in Jazzy) ---------------------

@message("control_msgs/JointTolerance")
@dataclass(slots=True)
class JointTolerance(Message):
    name: str = ""
    position: float = 0.0       # rad or m; 0: the controller's default, < 0: not checked
    velocity: float = 0.0       # rad/s or m/s
    acceleration: float = 0.0   # rad/s^2 or m/s^2


@message("control_msgs/JointComponentTolerance")
@dataclass(slots=True)
class JointComponentTolerance(Message):
    X_AXIS: ClassVar[int] = 1
    Y_AXIS: ClassVar[int] = 2
    Z_AXIS: ClassVar[int] = 3
    TRANSLATION: ClassVar[int] = 4
    ROTATION: ClassVar[int] = 5
    joint_name: str = ""
    component: int = 0
    position: float = 0.0
    velocity: float = 0.0
    acceleration: float = 0.0


@message("control_msgs/action/FollowJointTrajectory_Goal")
@dataclass(slots=True)
class FollowJointTrajectoryGoal(Message):
    trajectory: JointTrajectory = field(default_factory=JointTrajectory)
    multi_dof_trajectory: MultiDOFJointTrajectory = field(default_factory=MultiDOFJointTrajectory)
    path_tolerance: list[JointTolerance] = field(default_factory=list)
    component_path_tolerance: list[JointComponentTolerance] = field(default_factory=list)
    goal_tolerance: list[JointTolerance] = field(default_factory=list)
    component_goal_tolerance: list[JointComponentTolerance] = field(default_factory=list)
    goal_time_tolerance: Duration = field(default_factory=Duration)


@message("control_msgs/action/FollowJointTrajectory_Result")
@dataclass(slots=True)
class FollowJointTrajectoryResult(Message):
    SUCCESSFUL: ClassVar[int] = 0
    INVALID_GOAL: ClassVar[int] = -1
    INVALID_JOINTS: ClassVar[int] = -2
    OLD_HEADER_TIMESTAMP: ClassVar[int] = -3
    PATH_TOLERANCE_VIOLATED: ClassVar[int] = -4
    GOAL_TOLERANCE_VIOLATED: ClassVar[int] = -5
    error_code: int = 0
    error_string: str = ""


@message("control_msgs/action/FollowJointTrajectory_Feedback")
@dataclass(slots=True)
class FollowJointTrajectoryFeedback(Message):
    header: Header = field(default_factory=Header)
    joint_names: list[str] = field(default_factory=list)
    desired: JointTrajectoryPoint = field(default_factory=JointTrajectoryPoint)
    actual: JointTrajectoryPoint = field(default_factory=JointTrajectoryPoint)
    error: JointTrajectoryPoint = field(default_factory=JointTrajectoryPoint)
    multi_dof_joint_names: list[str] = field(default_factory=list)
    multi_dof_desired: MultiDOFJointTrajectoryPoint = field(default_factory=MultiDOFJointTrajectoryPoint)
    multi_dof_actual: MultiDOFJointTrajectoryPoint = field(default_factory=MultiDOFJointTrajectoryPoint)
    multi_dof_error: MultiDOFJointTrajectoryPoint = field(default_factory=MultiDOFJointTrajectoryPoint)


@dataclass(frozen=True)
class ActionMessages:
    """What an action's three services and feedback topic carry, as rosidl defines them for it."""
    name: str                     # "control_msgs/action/FollowJointTrajectory"
    goal: type
    result: type
    feedback: type
    send_goal_request: type       # goal_id, goal
    send_goal_response: type      # accepted, stamp
    get_result_request: type      # goal_id
    get_result_response: type     # status, result
    feedback_message: type        # goal_id, feedback


def action_messages(name: str, goal: type, result: type, feedback: type) -> ActionMessages:
    """The wrapper messages of an action whose goal, result and feedback classes are given:
    the same five for every action, so they are made here rather than written out."""
    def make(part: str, fields: list[tuple[str, type, Callable[[], Any]]]) -> type:
        cls = dataclasses.make_dataclass(name.rsplit("/", 1)[1] + part.replace("_", ""),
                                         [(n, t, field(default_factory=f)) for n, t, f in fields],
                                         bases=(Message,), slots=True)
        cls.__module__ = __name__
        return message(f"{name}_{part}")(cls)

    return ActionMessages(
        name, goal, result, feedback,
        make("SendGoal_Request", [("goal_id", UUID, UUID), ("goal", goal, goal)]),
        make("SendGoal_Response", [("accepted", bool, bool), ("stamp", Time, Time)]),
        make("GetResult_Request", [("goal_id", UUID, UUID)]),
        make("GetResult_Response", [("status", int, int), ("result", result, result)]),
        make("FeedbackMessage", [("goal_id", UUID, UUID), ("feedback", feedback, feedback)]))


FOLLOW_JOINT_TRAJECTORY = action_messages("control_msgs/action/FollowJointTrajectory", FollowJointTrajectoryGoal,
                                          FollowJointTrajectoryResult, FollowJointTrajectoryFeedback)

# control_msgs 6.3 and later (Kilted, Rolling): the feedback also says which point of the trajectory
# is in use, so its type hash differs and a Kilted client subscribes to another key; the controller
# publishes both (shared/actions.py). Goal, result and the services are the same in both versions.
CONTROL_MSGS_6 = rosidl.Library([rosidl.MSG_ROOT.with_name("msgs_control_msgs_6"), rosidl.MSG_ROOT])


@message("control_msgs/action/FollowJointTrajectory_Feedback", CONTROL_MSGS_6)
@dataclass(slots=True)
class FollowJointTrajectoryFeedback6(Message):
    header: Header = field(default_factory=Header)
    joint_names: list[str] = field(default_factory=list)
    desired: JointTrajectoryPoint = field(default_factory=JointTrajectoryPoint)
    actual: JointTrajectoryPoint = field(default_factory=JointTrajectoryPoint)
    error: JointTrajectoryPoint = field(default_factory=JointTrajectoryPoint)
    index: int = 0                      # the point of trajectory.points in use
    multi_dof_joint_names: list[str] = field(default_factory=list)
    multi_dof_desired: MultiDOFJointTrajectoryPoint = field(default_factory=MultiDOFJointTrajectoryPoint)
    multi_dof_actual: MultiDOFJointTrajectoryPoint = field(default_factory=MultiDOFJointTrajectoryPoint)
    multi_dof_error: MultiDOFJointTrajectoryPoint = field(default_factory=MultiDOFJointTrajectoryPoint)
    multi_dof_index: int = 0

    @classmethod
    def of(cls, fb: FollowJointTrajectoryFeedback, index: int) -> FollowJointTrajectoryFeedback6:
        return cls(fb.header, fb.joint_names, fb.desired, fb.actual, fb.error, index, fb.multi_dof_joint_names,
                   fb.multi_dof_desired, fb.multi_dof_actual, fb.multi_dof_error, 0)


@message("control_msgs/action/FollowJointTrajectory_FeedbackMessage", CONTROL_MSGS_6,
         {"control_msgs/action/FollowJointTrajectory_Feedback": FollowJointTrajectoryFeedback6})
@dataclass(slots=True)
class FollowJointTrajectoryFeedbackMessage6(Message):
    goal_id: UUID = field(default_factory=UUID)
    feedback: FollowJointTrajectoryFeedback6 = field(default_factory=FollowJointTrajectoryFeedback6)


@message("mason_msgs/JointCommand")
@dataclass(slots=True)
class JointCommand(Message):
    MODE_POSITION: ClassVar[int] = 0
    MODE_EFFORT: ClassVar[int] = 1
    header: Header = field(default_factory=Header)
    mode: int = 1
    name: list[str] = field(default_factory=list)
    position: np.ndarray = field(default_factory=_f64)   # rad or m
    velocity: np.ndarray = field(default_factory=_f64)   # rad/s or m/s
    effort: np.ndarray = field(default_factory=_f64)     # N m or N


@message("mason_msgs/ControllerState")
@dataclass(slots=True)
class ControllerState(Message):
    header: Header = field(default_factory=Header)
    controller: str = ""
    joint_names: list[str] = field(default_factory=list)
    desired: JointTrajectoryPoint = field(default_factory=JointTrajectoryPoint)
    actual: JointTrajectoryPoint = field(default_factory=JointTrajectoryPoint)
    error: JointTrajectoryPoint = field(default_factory=JointTrajectoryPoint)
    effort_command: np.ndarray = field(default_factory=_f64)
    saturated: list[bool] = field(default_factory=list)


@message("mason_msgs/TrajectoryStatus")
@dataclass(slots=True)
class TrajectoryStatus(Message):
    IDLE: ClassVar[int] = 0
    EXECUTING: ClassVar[int] = 1
    SUCCEEDED: ClassVar[int] = 2
    ABORTED: ClassVar[int] = 3
    REJECTED: ClassVar[int] = 4
    CANCELED: ClassVar[int] = 5
    header: Header = field(default_factory=Header)
    trajectory_stamp: Time = field(default_factory=Time)
    state: int = 0
    max_position_error: float = 0.0
    message: str = ""
    goal_id: str = ""
    error_code: int = 0


@message("mason_msgs/MotionGoal")
@dataclass(slots=True)
class MotionGoal(Message):
    header: Header = field(default_factory=Header)
    goal_id: str = ""
    profile: str = "time"
    joint_names: list[str] = field(default_factory=list)
    waypoints: list[JointTrajectoryPoint] = field(default_factory=list)
    named_sequence: str = ""


@message("mason_msgs/MotionStatus")
@dataclass(slots=True)
class MotionStatus(Message):
    ACCEPTED: ClassVar[int] = 0
    ACTIVE: ClassVar[int] = 1
    SUCCEEDED: ClassVar[int] = 2
    ABORTED: ClassVar[int] = 3
    REJECTED: ClassVar[int] = 4
    CANCELED: ClassVar[int] = 5
    header: Header = field(default_factory=Header)
    goal_id: str = ""
    state: int = 0
    segment: int = 0
    segment_count: int = 0
    message: str = ""


@message("mason_msgs/EStop")
@dataclass(slots=True)
class EStop(Message):
    header: Header = field(default_factory=Header)
    engaged: bool = True
    source: str = ""
    reason: str = ""


# --- bricklaying (shared/wall.py, services/planner/bricklaying.py) ---------------------------------

@message("mason_msgs/ArmContacts")
@dataclass(slots=True)
class ArmContacts(Message):
    header: Header = field(default_factory=Header)
    events: int = 0
    steps: int = 0
    pairs: list[str] = field(default_factory=list)


@message("mason_msgs/WallGoal")
@dataclass(slots=True)
class WallGoal(Message):
    header: Header = field(default_factory=Header)
    goal_id: str = ""
    profile: str = "time"
    spec_toml: str = ""


@message("mason_msgs/BrickOutcome")
@dataclass(slots=True)
class BrickOutcome(Message):
    PENDING: ClassVar[int] = 0
    PLACED: ClassVar[int] = 1
    FAILED: ClassVar[int] = 2
    index: int = 0
    course: int = 0
    position: int = 0
    kind: str = ""
    outcome: int = 0
    attempts: int = 0
    regrasped: bool = False
    start: Time = field(default_factory=Time)
    end: Time = field(default_factory=Time)
    target: Transform = field(default_factory=Transform)
    grip_opening: float = 0.0        # m per finger
    planning_s: float = 0.0          # wall-clock s
    message: str = ""


@message("mason_msgs/WallStatus")
@dataclass(slots=True)
class WallStatus(Message):
    ACCEPTED: ClassVar[int] = 0
    ACTIVE: ClassVar[int] = 1
    SUCCEEDED: ClassVar[int] = 2
    ABORTED: ClassVar[int] = 3
    REJECTED: ClassVar[int] = 4
    CANCELED: ClassVar[int] = 5
    header: Header = field(default_factory=Header)
    goal_id: str = ""
    state: int = 0
    brick: int = 0
    brick_count: int = 0
    phase: str = ""
    message: str = ""
    bricks: list[BrickOutcome] = field(default_factory=list)


# --- the planner's actions -----------------------------------------------------------------------

@message("mason_msgs/action/Move_Goal")
@dataclass(slots=True)
class MoveGoal(Message):
    profile: str = "time"
    joint_names: list[str] = field(default_factory=list)
    waypoints: list[JointTrajectoryPoint] = field(default_factory=list)
    named_sequence: str = ""


@message("mason_msgs/action/Move_Result")
@dataclass(slots=True)
class MoveResult(Message):
    status: MotionStatus = field(default_factory=MotionStatus)


@message("mason_msgs/action/Move_Feedback")
@dataclass(slots=True)
class MoveFeedback(Message):
    status: MotionStatus = field(default_factory=MotionStatus)


@message("mason_msgs/action/BuildWall_Goal")
@dataclass(slots=True)
class BuildWallGoal(Message):
    profile: str = "time"
    spec_toml: str = ""


@message("mason_msgs/action/BuildWall_Result")
@dataclass(slots=True)
class BuildWallResult(Message):
    status: WallStatus = field(default_factory=WallStatus)


@message("mason_msgs/action/BuildWall_Feedback")
@dataclass(slots=True)
class BuildWallFeedback(Message):
    status: WallStatus = field(default_factory=WallStatus)


MOVE = action_messages("mason_msgs/action/Move", MoveGoal, MoveResult, MoveFeedback)
BUILD_WALL = action_messages("mason_msgs/action/BuildWall", BuildWallGoal, BuildWallResult, BuildWallFeedback)


def stamp_ns_of(data: bytes | memoryview, first_item: bool = False) -> int | None:
    """The stamp of an encoded message whose first field is a Header or a Time, without decoding it;
    with `first_item`, of the first element of a leading sequence of such (a TFMessage's first
    transform). The recorder and the recording tools read a message's own time with it; None when
    the payload is too short or the sequence is empty."""
    offset = 4
    if first_item:
        if len(data) < 8 or struct.unpack_from("<I", data, 4)[0] == 0:
            return None
        offset = 8
    if len(data) < offset + 8:
        return None
    sec, nanosec = struct.unpack_from("<iI", data, offset)
    stamp_ns: int = sec * 1_000_000_000 + nanosec
    return stamp_ns


# the lockstep loop's hot messages take a fast path with the same bytes (shared/hot_codecs.py)
hot_codecs.install(hot_codecs.Types(Message, Header, Time, CDR_LE_HEADER), JointState, JointCommand, Clock)
