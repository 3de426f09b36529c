"""CDR codec of the bus messages, checked against mcap_ros2's general serializer and decoder.

Every registered message type gets seeded random instances (non-ASCII strings, sequences of
several lengths including empty, nested sequences of messages); our bytes must equal mcap_ros2's
byte for byte and both decoders must read them back to the same values. Malformed payloads
(truncated, hostile length prefixes, wrong encapsulation, trailing bytes, random corruption) must
raise DecodeError and nothing else.
"""

from __future__ import annotations

import dataclasses
import re
import struct
import time
from typing import Any

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from shared import messages
from shared.messages import MAX_SEQUENCE_LEN, DecodeError, Message, message

SEED = 20261213
SEQ_LENGTHS = (0, 1, 2, 3, 5, 8)
STRINGS = ("", "a", "joint_1", "épaule", "肘", "🤖 arm", "naïve café ü", "x" * 37, "Ωμέγα/δ", "tab\tand space")
# Integer ranges by type; `sec` stays non-negative because mcap_ros2 treats builtin time as uint32.
# `char` is uint8 to rosidl but int8 to mcap_ros2's writer: 0-127 is where both agree.
INT_RANGES = {"int8": (-128, 127), "uint8": (0, 255), "byte": (0, 255), "char": (0, 127),
              "int16": (-(1 << 15), (1 << 15) - 1), "uint16": (0, (1 << 16) - 1),
              "int32": (-(1 << 31), (1 << 31) - 1), "uint32": (0, (1 << 32) - 1),
              "int64": (-(1 << 63), (1 << 63) - 1), "uint64": (0, (1 << 64) - 1)}
NUMPY_DTYPES = {"float64": "<f8", "float32": "<f4", "int32": "<i4", "uint32": "<u4", "int64": "<i8",
                "uint64": "<u8", "int16": "<i2", "uint16": "<u2", "int8": "i1", "uint8": "u1", "byte": "u1",
                 "char": "u1"}

ALL_TYPES = sorted(messages._REGISTRY)


def fields_of(msgtype: str) -> list[messages.MsgField]:
    return messages.fields_of(msgtype)[0]


def random_float(rng: np.random.Generator, typ: str) -> float:
    kind = int(rng.integers(6))
    if kind == 0:
        v = 0.0
    elif kind == 1:
        v = float(rng.choice([-0.0, np.inf, -np.inf, 1e300, -1e-300, 5e-324]))
    else:
        v = float(rng.normal() * 10.0 ** int(rng.integers(-6, 7)))
    if typ == "float32":
        with np.errstate(over="ignore"):    # 1e300 is inf in float32: meant
            v = float(np.float32(v))
    return v


def random_value(rng: np.random.Generator, f: messages.MsgField) -> Any:
    def one() -> Any:
        if f.type == "string":
            return str(rng.choice(STRINGS)) + (str(int(rng.integers(100))) if rng.integers(2) else "")
        if f.type == "bool":
            return bool(rng.integers(2))
        if f.type.startswith("float"):
            return random_float(rng, f.type)
        if f.type in INT_RANGES:
            lo, hi = INT_RANGES[f.type]
            if f.name == "sec":
                lo = 0
            if f.name == "nanosec":
                hi = 999_999_999
            return int(rng.integers(lo, hi, endpoint=True, dtype=np.uint64 if lo >= 0 else np.int64))
        return random_message(rng, f.type)

    if f.array_size:   # T[N]: exactly N
        values = [one() for _ in range(f.array_size)]
        return np.array(values, dtype=NUMPY_DTYPES[f.type]) if f.type in NUMPY_DTYPES else values
    if not f.is_sequence:
        return one()
    n = int(rng.choice(SEQ_LENGTHS))
    if f.type in NUMPY_DTYPES:
        return np.array([one() for _ in range(n)], dtype=NUMPY_DTYPES[f.type])
    return [one() for _ in range(n)]


def random_message(rng: np.random.Generator, msgtype: str) -> Any:
    cls = messages.message_type(msgtype)
    return cls(*[random_value(rng, f) for f in fields_of(msgtype)])


def plain(x: Any) -> Any:
    """Ours, mcap_ros2's decoded objects, arrays and lists as nested plain Python values."""
    if dataclasses.is_dataclass(x):
        return {f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if hasattr(x, "__slots__") and hasattr(x, "_type"):          # an mcap_ros2 decoded message
        return {k: plain(getattr(x, k)) for k in x.__slots__}
    if isinstance(x, np.ndarray):
        return [plain(v) for v in x.tolist()]
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, (bytes, bytearray)):
        return list(x)
    if isinstance(x, np.generic):
        return x.item()
    if hasattr(x, "tolist"):                                      # array.array
        return x.tolist()
    return x


def same(a: Any, b: Any) -> bool:
    """Structural equality that tells -0.0 from 0.0 and compares numpy dtypes."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                and a.shape == b.shape and a.tobytes() == b.tobytes())
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float):
        return isinstance(b, float) and struct.pack("<d", a) == struct.pack("<d", b)
    return type(a) is type(b) and a == b


def instances(msgtype: str, count: int = 12) -> list[Any]:
    rng = np.random.default_rng([SEED, ALL_TYPES.index(msgtype)])
    return [random_message(rng, msgtype) for _ in range(count)]


@pytest.fixture(scope="module")
def mcap_codecs() -> dict[str, tuple[Any, Any]]:
    out = {}
    # mcap_ros2 takes no underscore in a type name, as a .srv's or .action's parts have: renamed for
    # it (names are not in the CDR bytes)
    parts = sorted(("{0}/{2}".format(*t.split("/")) for t in ALL_TYPES if t.count("/") == 2), key=len, reverse=True)

    def renamed(text: str) -> str:
        for n in parts:
            text = re.sub(rf"\b{re.escape(n)}\b", n.replace("_", ""), text)
        return text

    for t in ALL_TYPES:
        schema = renamed(messages.message_type(t).schema())
        name = t if t.count("/") == 1 else "{0}/{2}".format(*t.split("/")).replace("_", "")
        out[t] = (serialize_dynamic(name, schema)[name], generate_dynamic(name, schema)[name])
    return out


def test_registry_covers_every_msg_file() -> None:
    files = {f"{p.parent.name}/{p.stem}" for p in messages.MSG_DIR.glob("*/*.msg")}
    parts = set(messages._REGISTRY) - files   # what .srv and .action files define
    assert files <= set(messages._REGISTRY) and parts
    for t in parts:
        pkg, kind, name = t.split("/")
        assert kind in ("srv", "action") and any(messages.MSG_DIR.glob(f"{pkg}/{name.split('_')[0]}.{kind}")), t
    for t, cls in messages._REGISTRY.items():
        assert cls.__msgtype__ == t
        assert [f.name for f in dataclasses.fields(cls)] == [f.name for f in fields_of(t)]


@pytest.mark.parametrize("msgtype", ALL_TYPES)
def test_round_trip(msgtype: str) -> None:
    cls = messages.message_type(msgtype)
    for msg in instances(msgtype) + [cls()]:
        data = msg.encode()
        assert data[:4] == messages.CDR_LE_HEADER
        back = cls.decode(data)
        assert same(back, msg), f"round trip changed {msg!r} into {back!r}"
        assert same(cls.decode(memoryview(data)), msg)
        assert cls.decode(bytearray(data)).encode() == data


@pytest.mark.parametrize("msgtype", ALL_TYPES)
def test_bytes_match_mcap_ros2(msgtype: str, mcap_codecs: dict[str, tuple[Any, Any]]) -> None:
    encode_ref, decode_ref = mcap_codecs[msgtype]
    cls = messages.message_type(msgtype)
    for msg in instances(msgtype) + [cls()]:
        ours = msg.encode()
        theirs = encode_ref(plain(msg))
        assert ours == theirs, f"{msg!r}\nours   {ours.hex()}\ntheirs {theirs.hex()}"
        decoded = plain(decode_ref(ours))
        assert decoded == plain(msg), f"mcap_ros2 read {decoded!r} from our bytes of {msg!r}"
        # and we read what mcap_ros2 wrote
        assert same(cls.decode(theirs), msg), f"our decoder misread mcap_ros2's bytes of {msg!r}"


def test_numeric_sequences_decode_to_numpy_arrays() -> None:
    js = messages.JointState(messages.Header(messages.Time(1, 2), "base"), ["a", "b"],
                             np.array([0.5, -1.25]), np.zeros(0), np.array([3.0, 4.0]))
    back = messages.JointState.decode(js.encode())
    for name in ("position", "velocity", "effort"):
        arr = getattr(back, name)
        assert isinstance(arr, np.ndarray) and arr.dtype == np.float64, (name, arr)
        arr[...] = 7.0   # writable: decoded arrays do not alias the read-only payload
    np.testing.assert_array_equal(messages.JointState.decode(js.encode()).position, [0.5, -1.25])


def test_negative_time_round_trip() -> None:
    t = messages.Time(-5, 999_999_999)
    data = t.encode()
    assert data == messages.CDR_LE_HEADER + struct.pack("<iI", -5, 999_999_999)
    assert messages.Time.decode(data) == t
    assert messages.Time.from_ns(t.ns) == t


def test_time_and_duration_conversions() -> None:
    rng = np.random.default_rng(SEED)
    for ns in rng.integers(-(10 ** 12), 10 ** 12, size=100).tolist():
        t = messages.Time.from_ns(int(ns))
        assert t.ns == ns and 0 <= t.nanosec < 1_000_000_000, ns
    d = messages.Duration.from_s(1.25)
    assert (d.sec, d.nanosec) == (1, 250_000_000) and d.s == 1.25
    assert messages.stamp_ns_of(messages.JointState(messages.Header(messages.Time(7, 11))).encode()) == 7_000_000_011
    assert messages.stamp_ns_of(b"\x00\x01\x00\x00") is None


@pytest.mark.parametrize("msgtype", ALL_TYPES)
def test_truncated_payloads_raise_decode_error(msgtype: str) -> None:
    cls = messages.message_type(msgtype)
    for msg in instances(msgtype, 4):
        data = msg.encode()
        for n in range(len(data)):
            try:
                got = cls.decode(data[:n])
            except DecodeError:
                continue
            except Exception as exc:
                pytest.fail(f"{type(exc).__name__}: {exc} for {data[:n].hex()} (first {n} of {data.hex()})")
            pytest.fail(f"decoded {got!r} from the first {n} of {len(data)} bytes {data.hex()}")


@pytest.mark.parametrize("msgtype", ALL_TYPES)
def test_corrupted_payloads_raise_only_decode_error(msgtype: str) -> None:
    cls = messages.message_type(msgtype)
    rng = np.random.default_rng([SEED, 7, ALL_TYPES.index(msgtype)])
    for msg in instances(msgtype, 3):
        data = msg.encode()
        for _ in range(150):
            buf = bytearray(data)
            for pos in rng.integers(4, len(buf), size=int(rng.integers(1, 4))) if len(buf) > 4 else []:
                buf[pos] = int(rng.integers(256))
            try:
                cls.decode(bytes(buf))
            except DecodeError:
                pass
            except Exception as exc:
                pytest.fail(f"{type(exc).__name__}: {exc} for {bytes(buf).hex()}")


def test_random_bytes_raise_only_decode_error() -> None:
    rng = np.random.default_rng(SEED + 1)
    for _ in range(400):
        data = messages.CDR_LE_HEADER + rng.integers(0, 256, size=int(rng.integers(0, 64)), dtype=np.uint8).tobytes()
        for cls in messages._REGISTRY.values():
            try:
                cls.decode(data)
            except DecodeError:
                pass
            except Exception as exc:
                pytest.fail(f"{cls.__name__}: {type(exc).__name__}: {exc} for {data.hex()}")


@pytest.mark.parametrize("prefix", [MAX_SEQUENCE_LEN + 1, 1 << 28, 0x7FFFFFFF, 0xFFFFFFFF, MAX_SEQUENCE_LEN])
def test_huge_sequence_length_is_refused_quickly(prefix: int) -> None:
    # JointState: header (Time 8 bytes, frame_id "") then the `name` sequence length at offset 4+8+4+4 = 20
    data = bytearray(messages.JointState(name=["a"], position=np.array([1.0])).encode())
    name_len_at = 4 + 8 + 4 + 4
    assert struct.unpack_from("<I", data, name_len_at)[0] == 1
    struct.pack_into("<I", data, name_len_at, prefix)
    # JointTrajectory: the `points` sequence of messages, the last 4 bytes of an empty-points payload
    traj = bytearray(messages.JointTrajectory(joint_names=["a"]).encode())
    assert struct.unpack_from("<I", traj, len(traj) - 4)[0] == 0
    struct.pack_into("<I", traj, len(traj) - 4, prefix)
    # a float64[] length prefix
    point = bytearray(messages.JointTrajectoryPoint().encode())
    struct.pack_into("<I", point, 4, prefix)
    for cls, payload in ((messages.JointState, data), (messages.JointTrajectory, traj),
                         (messages.JointTrajectoryPoint, point)):
        start = time.perf_counter()
        with pytest.raises(DecodeError, match="sequence length"):
            cls.decode(bytes(payload))
        assert time.perf_counter() - start < 0.05, (cls.__name__, prefix)


@pytest.mark.parametrize("header", [b"\x00\x00\x00\x00", b"\x01\x00\x00\x00", b"\x00\x03\x00\x00",
                                    b"\x00\x07\x00\x00", b"\xff\xff\x00\x00", b"", b"\x00", b"\x00\x01\x00"])
def test_wrong_encapsulation_header(header: bytes) -> None:
    body = messages.JointState(name=["a"], position=np.array([1.0])).encode()[4:]
    payload = header + body if len(header) == 4 else header
    with pytest.raises(DecodeError, match="not little-endian CDR"):
        messages.JointState.decode(payload)


@pytest.mark.parametrize("msgtype", ALL_TYPES)
def test_trailing_garbage_is_refused(msgtype: str) -> None:
    cls = messages.message_type(msgtype)
    for msg in instances(msgtype, 2):
        data = msg.encode()
        # up to three zero bytes are the end padding rmw writes; the message still decodes
        for pad in (1, 2, 3):
            assert same(cls.decode(data + b"\x00" * pad), msg), (msg, pad)
        for extra in (b"\x00" * 4, b"\xde\xad\xbe\xef", b"garbage!", b"\x01" * 100):
            with pytest.raises(DecodeError, match="trailing bytes"):
                cls.decode(data + extra)


def test_invalid_string_contents() -> None:
    good = messages.KeyValue("ab", "").encode()
    not_terminated = bytearray(good)
    not_terminated[4 + 4 + 2] = ord("c")          # the NUL after "ab"
    with pytest.raises(DecodeError, match="NUL"):
        messages.KeyValue.decode(bytes(not_terminated))
    bad_utf8 = bytearray(good)
    bad_utf8[4 + 4] = 0xFF
    with pytest.raises(DecodeError, match="UTF-8"):
        messages.KeyValue.decode(bytes(bad_utf8))


@pytest.mark.parametrize("names", [("x", "y", "w"), ("x", "z", "y"), ("x", "y")],
                         ids=["wrong name", "wrong order", "missing field"])
def test_field_mismatch_raises_type_error_at_bind_time(names: tuple[str, ...]) -> None:
    wrong = dataclasses.make_dataclass("Wrong", [(n, float, 0.0) for n in names], bases=(Message,))
    with pytest.raises(TypeError, match=re.escape(f"Wrong fields {list(names)} do not match geometry_msgs/Vector3")):
        message("geometry_msgs/Vector3")(wrong)
    # a failed bind leaves the registry untouched
    assert messages.message_type("geometry_msgs/Vector3") is messages.Vector3


@pytest.mark.parametrize("constant, value", [("OK", 0), ("WARN", 1), ("ERROR", 2), ("STALE", 3)])
def test_constant_mismatch_raises_type_error_at_bind_time(constant: str, value: int) -> None:
    # the real declaration's fields, one of its constants off by one
    wrong = type("WrongConstant", (messages.DiagnosticStatus,), {constant: value + 1})
    with pytest.raises(TypeError, match=f"WrongConstant.{constant} must equal the .msg constant {value}"):
        message("diagnostic_msgs/DiagnosticStatus")(wrong)
    assert messages.message_type("diagnostic_msgs/DiagnosticStatus") is messages.DiagnosticStatus


def test_cached_name_blocks_follow_every_change_of_names(mcap_codecs: dict[str, tuple[Any, Any]]) -> None:
    """string[] encodes and decodes through a cache of recent name blocks: alternating, changing and
    mutated name lists must still round-trip exactly, and a decoded list is the caller's own."""
    encode_ref, decode_ref = mcap_codecs["sensor_msgs/JointState"]
    rng = np.random.default_rng(5)
    lists = [["yaw", "shoulder"], ["yaw", "shoulder", "elbow"], ["yaw", "shoulderX"], [], ["ü", ""]]
    lists += [[f"j{rng.integers(1000)}" for _ in range(rng.integers(1, 8))] for _ in range(40)]
    for k in range(300):
        names = lists[int(rng.integers(len(lists)))]
        js = messages.JointState(messages.Header(messages.Time(k, 0), "f" * (k % 5)), list(names),
                                 np.arange(len(names), dtype=float))
        data = js.encode()
        assert data == encode_ref(plain(js)), f"step {k}: {names}"
        assert messages.JointState.decode(data).name == names, f"step {k}: {names}"
        assert list(decode_ref(data).name) == names
    decoded = messages.JointState.decode(data)
    decoded.name.append("intruder")
    assert messages.JointState.decode(data).name == names


def test_odometry_and_laser_scan_golden_bytes() -> None:
    """nav_msgs/Odometry and sensor_msgs/LaserScan laid out by hand from the CDR rules (4-byte
    lengths, strings with their NUL, float64 aligned to 8 and float32 to 4 from the body's start)."""
    cov = np.arange(36, dtype=float)
    odom = messages.Odometry(messages.Header(messages.Time(7, 9), "odom"), "base_footprint",
                             messages.PoseWithCovariance(messages.Pose(messages.Point(0.4, -0.1, 0.0),
                                                                       messages.Quaternion(0.0, 0.0, 0.6, 0.8)), cov),
                             messages.TwistWithCovariance(messages.Twist(messages.Vector3(0.2, 0.0, 0.0),
                                                                         messages.Vector3(0.0, 0.0, -1.5)), -cov))
    body = (struct.pack("<iI", 7, 9) + struct.pack("<I", 5) + b"odom\x00" + b"\x00" * 3
            + struct.pack("<I", 15) + b"base_footprint\x00" + b"\x00"
            + struct.pack("<7d", 0.4, -0.1, 0.0, 0.0, 0.0, 0.6, 0.8) + cov.astype("<f8").tobytes()
            + struct.pack("<6d", 0.2, 0.0, 0.0, 0.0, 0.0, -1.5) + (-cov).astype("<f8").tobytes())
    assert len(body) == 720
    assert odom.encode() == messages.CDR_LE_HEADER + body
    ranges = np.array([1.0, np.inf, 0.5], dtype=np.float32)
    scan = messages.LaserScan(messages.Header(messages.Time(1, 2), "base_scan"), 0.0, 0.5, 0.25, 1e-3, 0.2,
                              0.12, 3.5, ranges, np.zeros(0, np.float32))
    body = (struct.pack("<iI", 1, 2) + struct.pack("<I", 10) + b"base_scan\x00" + b"\x00" * 2
            + struct.pack("<7f", 0.0, 0.5, 0.25, 1e-3, 0.2, 0.12, 3.5)
            + struct.pack("<I", 3) + ranges.tobytes() + struct.pack("<I", 0))
    assert scan.encode() == messages.CDR_LE_HEADER + body
    back = messages.LaserScan.decode(scan.encode())
    assert back.ranges.dtype == np.float32 and np.array_equal(back.ranges, ranges)
    assert messages.Odometry.decode(odom.encode()).pose.covariance.tolist() == cov.tolist()


def test_the_base_types_hashes_equal_the_published_ones() -> None:
    """tests/upstream_interfaces/KNOWN_HASHES.md names the sources: LaserScan from `ros2 topic info -v`,
    Odometry from two third-party tables that agree."""
    from shared import rosidl
    assert rosidl.LIBRARY.type_hash("sensor_msgs/msg/LaserScan") == (
        "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828")
    assert rosidl.LIBRARY.type_hash("nav_msgs/msg/Odometry") == (
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0")
