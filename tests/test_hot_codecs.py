"""The fast paths of JointState, JointCommand and Clock (shared/hot_codecs.py) against the general
codec: the same bytes for every message, the same message for every payload, the same errors."""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
import pytest

from shared import hot_codecs
from shared.hot_codecs import general_decode, general_encode
from shared.messages import CDR_LE_HEADER, Clock, DecodeError, Header, JointCommand, JointState, Message, Time

SEED = 20261221
NAMES = ("", "j", "joint_1", "shoulder_pitch", "épaule", "肘", "🤖", "x" * 301, "a/b c", "gripper_finger_left")
FRAMES = ("", "base_link", "w" * 257, "Ωμέγα")
# the message classes untyped, for messages built with lists, wrong types and other inputs on purpose
JS: Any = JointState
JC: Any = JointCommand
SPECIAL = (0.0, -0.0, 1.0, -1.5, np.nan, np.inf, -np.inf, 5e-324, 1.7976931348623157e308, 1 / 3)


def _array(rng: np.random.Generator, n: int) -> np.ndarray:
    values = rng.normal(0, 10, n)
    mask = rng.random(n) < 0.3
    values[mask] = rng.choice(SPECIAL, int(mask.sum()))
    return values


def _random(rng: np.random.Generator, cls: type[Any]) -> Any:
    """A message of random shape: names 0-12 long, arrays of lengths 0-9 independent of each other
    and of the names, stamps over the whole range of their fields."""
    n = int(rng.integers(0, 13))
    names = [str(rng.choice(NAMES)) + str(k) * int(rng.integers(0, 2)) for k in range(n)]
    lengths = [n if rng.random() < 0.6 else int(rng.integers(0, 10)) for _ in range(3)]
    head = Header(Time(int(rng.integers(-(1 << 31), 1 << 31)), int(rng.integers(0, 1 << 32))), str(rng.choice(FRAMES)))
    arrays = [_array(rng, k) for k in lengths]
    if cls is JointCommand:
        return JointCommand(head, int(rng.integers(0, 256)), names, *arrays)
    return JointState(head, names, *arrays)


def _same(a: Any, b: Any) -> None:
    assert type(a) is type(b)
    assert a.header == b.header and a.name == b.name
    assert getattr(a, "mode", None) == getattr(b, "mode", None)
    for field in ("position", "velocity", "effort"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.dtype == y.dtype == np.float64 and x.tobytes() == y.tobytes()   # NaN and -0.0 bit for bit


@pytest.mark.parametrize("cls", [JointState, JointCommand])
def test_fast_path_gives_the_general_codecs_bytes_and_messages(cls: type[Any]) -> None:
    rng = np.random.default_rng(SEED)
    for _ in range(600):
        msg = _random(rng, cls)
        data = msg.encode()
        assert data == general_encode(msg)
        first = cls.decode(data)           # the general decoder, which learns the shape
        _same(first, general_decode(cls, data))
        _same(cls.decode(data), first)     # the fast path, once the shape is known
        _same(first, msg)


def test_a_known_shape_is_decoded_the_fast_way() -> None:
    names = ["a", "b", "c"]
    msg = JointState(Header(Time(3, 4), "f"), names, np.arange(3.0), np.ones(3), np.zeros(3))
    data = msg.encode()
    JointState.decode(data)
    codec = hot_codecs.CODECS["sensor_msgs/JointState"]
    assert any(lay.key == ("f", tuple(names), None, 3, 3, 3) for lay in codec.decode_layouts)
    other = JointState(Header(Time(9, 8), "f"), names, np.array([7.0, 8.0, 9.0]), np.ones(3), -np.ones(3))
    got = JointState.decode(other.encode())
    _same(got, other)
    got.position[0] = 42.0                 # each array its own: changing one leaves the others
    assert got.velocity.tolist() == [1.0, 1.0, 1.0] and got.effort.tolist() == [-1.0, -1.0, -1.0]


@pytest.mark.parametrize("cls", [JointState, JointCommand])
def test_any_array_input_encodes_as_the_general_codec_does(cls: type[Any]) -> None:
    head = Header(Time(1, 2), "")
    inputs = ([0.5, 1, -2], np.array([1, 2, 3], np.int32), np.array([1.5, 2.5], np.float32),
              np.arange(6.0).reshape(2, 3), np.arange(10.0)[::3], np.array(2.5), (), np.array([1.0, 2.0], ">f8"))
    for values in inputs:
        arrays = (values, values, values)
        msg = JC(head, 1, ["a"], *arrays) if cls is JointCommand else JS(head, ["a"], *arrays)
        assert msg.encode() == general_encode(msg)


@pytest.mark.parametrize("cls", [JointState, JointCommand])
def test_payloads_not_in_canonical_form_decode_as_the_general_codec_reads_them(cls: type[Any]) -> None:
    msg = _random(np.random.default_rng(SEED + 1), cls)
    msg.position, msg.velocity, msg.effort = np.arange(2.0), np.arange(3.0), np.arange(1.0)
    msg.name = ["ab", "c"]
    data = msg.encode()
    cls.decode(data)
    padded = bytearray(data)
    frame_end = 12 + 4 + len(msg.header.frame_id.encode()) + 1 + (1 if cls is JointCommand else 0)
    pad = -(frame_end - 4) % 4
    assert pad, "the test needs a message with padding after the frame id"
    padded[frame_end] = 0xAB               # a writer that leaves garbage in the padding
    for payload in (bytes(padded), data + b"\x00\x00\x00"):
        _same(cls.decode(payload), general_decode(cls, payload))
        _same(cls.decode(payload), msg)


@pytest.mark.parametrize("cls", [JointState, JointCommand])
def test_bad_payloads_raise_the_general_decoders_errors(cls: type[Any]) -> None:
    msg = _random(np.random.default_rng(SEED + 2), cls)
    data = msg.encode()
    cls.decode(data)
    bad = [data[:k] for k in range(0, len(data), 7)] + [data + b"\x00" * 4, b"\x01\x00" + data[2:]]
    corrupt = bytearray(data)
    struct.pack_into("<I", corrupt, 12, 1 << 30)   # a hostile length of the frame id
    bad.append(bytes(corrupt))
    for payload in bad:
        with pytest.raises(DecodeError) as fast:
            cls.decode(payload)
        with pytest.raises(DecodeError) as general:
            general_decode(cls, payload)
        assert str(fast.value) == str(general.value)


def test_bad_fields_raise_as_the_general_encoder_does() -> None:
    head = Header(Time(0, 0), "")
    cases = [JC(head, 256, ["a"], [1.0], [], []), JC(head, 1, ["a", 3], [], [], []),
             JS(Header(Time(1 << 31, 0), ""), ["a"], [1.0], [], []), JS(Header(Time(0, 1.5), ""), ["a"], [], [], []),  # type: ignore[arg-type]
             JS(head, [["a"]], [], [], [])]
    for msg in cases:
        with pytest.raises(Exception) as general:
            general_encode(msg)
        with pytest.raises(Exception) as fast:
            msg.encode()
        assert type(fast.value) is type(general.value)


def test_clock_fast_encode() -> None:
    for stamp in (Time(0, 0), Time(-5, 7), Time((1 << 31) - 1, (1 << 32) - 1), Time.from_ns(1_234_567_891)):
        assert Clock(stamp).encode() == general_encode(Clock(stamp))
        assert Clock.decode(Clock(stamp).encode()) == Clock(stamp)
    with pytest.raises(struct.error):
        Clock(Time(1 << 31, 0)).encode()


def test_layouts_are_bounded() -> None:
    codec = hot_codecs.JointCodec(JointState, False, hot_codecs.Types(Message, Header, Time, CDR_LE_HEADER))
    for k in range(3 * hot_codecs.MAX_LAYOUTS):
        codec.decode(JS(Header(), [f"j{k}"], [1.0], [], []).encode())
    assert len(codec.layouts) <= hot_codecs.MAX_LAYOUTS
    assert len(codec.decode_layouts) <= hot_codecs.MAX_DECODE_LAYOUTS
    assert hot_codecs.CODECS["mason_msgs/JointCommand"].cls is JointCommand
