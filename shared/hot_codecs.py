"""Fast paths for the lockstep loop's hot messages: JointState, JointCommand and Clock.

Every step puts one joint state and one joint command through encode and decode on each side. For a
given frame id, joint names, mode and array lengths everything of such a message but its stamp and
its numbers is the same bytes every time, so a layout is made once per shape from the general codec's
own output (shared/messages.py) and a message is then the join of those constant pieces with the
stamp and the arrays' bytes. A payload decodes the fast way only when all its constant pieces match
a layout byte for byte, else the general decoder reads it: both give the same message, and a bad
payload the general decoder's error (tests/test_hot_codecs.py compares them on random messages).

shared/messages.py installs these paths (`install`) once its classes exist; this module imports
nothing of it, and is given the classes it builds instead.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

_F8 = np.dtype("<f8")
_STAMP = struct.Struct("<iI")
_HEAD_STAMP = struct.Struct("<4siI")
MAX_LAYOUTS = 16          # shapes kept per type (a process sees one or two)
MAX_DECODE_LAYOUTS = 4    # shapes tried per payload before the general decoder


@dataclass(frozen=True, slots=True)
class Layout:
    """The constant bytes of one message shape and where its three float64 arrays sit."""

    key: tuple[Any, ...]      # (frame_id, names, mode or None, len position, len velocity, len effort)
    size: int                 # bytes of the whole encoded message
    pieces: tuple[bytes, bytes, bytes, bytes]   # from the stamp's end to the first array, between the arrays, after
    offsets: tuple[int, int, int]               # where each array's data starts
    lengths: tuple[int, int, int]
    starts: tuple[int, int, int, int]           # where each of the pieces starts


@dataclass(frozen=True, slots=True)
class Types:
    """What the fast paths take from shared/messages.py: the base class, whose encode and decode are
    the general codec, the classes of a header and its stamp, and the 4-byte encapsulation."""

    message: Any
    header: Any
    time: Any
    encapsulation: bytes


_TYPES: list[Types] = []      # the one given to `install`
CODECS: dict[str, JointCodec] = {}   # by ROS type name, once installed


def general_encode(msg: Any) -> bytes:
    """The general codec's encoding, whatever fast path the type has."""
    data: bytes = _TYPES[0].message.encode(msg)
    return data


def general_decode(cls: Any, data: bytes | bytearray | memoryview) -> Any:
    """The general codec's decoding, whatever fast path the type has."""
    return _TYPES[0].message.decode.__func__(cls, data)


def _array_bytes(values: Any) -> tuple[bytes, int]:
    """(little-endian float64 bytes, count) as the general codec takes them: C order, any input."""
    if type(values) is not np.ndarray or values.dtype != _F8:
        values = np.ascontiguousarray(values, dtype=_F8)
    return values.tobytes(), values.size


class JointCodec:
    """encode/decode for a type shaped header, [uint8 mode], string[] name, float64[] x3."""

    def __init__(self, cls: Any, has_mode: bool, types: Types):
        self.cls, self.has_mode, self.types = cls, has_mode, types
        self.header, self.time, self.encapsulation = types.header, types.time, types.encapsulation
        self.layouts: dict[tuple[Any, ...], Layout | None] = {}   # None: a shape the fast path leaves alone
        self.decode_layouts: tuple[Layout, ...] = ()

    def _template(self, key: tuple[Any, ...]) -> Any:
        """A message of the shape `key` whose numbers are all 1/3 (no zero byte in them, so the
        layout check below cannot mistake padding for data)."""
        frame, names, mode, n_p, n_v, n_e = key
        arrays = (np.full(n_p, 1 / 3), np.full(n_v, 1 / 3), np.full(n_e, 1 / 3))
        head = self.header(self.time(0, 0), frame)
        return self.cls(head, mode, list(names), *arrays) if self.has_mode else self.cls(head, list(names), *arrays)

    def _offsets(self, key: tuple[Any, ...]) -> tuple[int, int, int]:
        """Where each array's data starts, by CDR's alignment rules (counted from the encapsulation's end)."""
        frame, names, _mode, *lengths = key
        off = 12 + 4 + len(frame.encode()) + 1 + (1 if self.has_mode else 0)
        off += -(off - 4) % 4 + 4          # the names' count
        for name in names:
            off += -(off - 4) % 4 + 4 + len(name.encode()) + 1
        offsets = []
        for count in lengths:
            off += -(off - 4) % 4 + 4
            if count:
                off += -(off - 4) % 8
            offsets.append(off)
            off += 8 * count
        return offsets[0], offsets[1], offsets[2]

    def layout(self, key: tuple[Any, ...]) -> Layout | None:
        """The layout of a shape, made from the general encoding of a message of that shape and
        checked against it; None (the general codec does all) if they ever disagreed."""
        if key in self.layouts:
            return self.layouts[key]
        tpl = general_encode(self._template(key))   # a bad frame id, name or mode raises here as it would
        d0, d1, d2 = self._offsets(key)
        n_p, n_v, n_e = key[3:]
        pieces = (tpl[12:d0], tpl[d0 + 8 * n_p:d1], tpl[d1 + 8 * n_v:d2], tpl[d2 + 8 * n_e:])
        lay: Layout | None = Layout(key, len(tpl), pieces, (d0, d1, d2), (n_p, n_v, n_e),
                                    (12, d0 + 8 * n_p, d1 + 8 * n_v, d2 + 8 * n_e))
        third = struct.pack("<d", 1 / 3)
        if lay is not None and self._join(lay, 0, 0, third * n_p, third * n_v, third * n_e) != tpl:
            lay = None
        if len(self.layouts) >= MAX_LAYOUTS:
            self.layouts.clear()
        self.layouts[key] = lay
        return lay

    def _join(self, lay: Layout, sec: int, nanosec: int, p: bytes, v: bytes, e: bytes) -> bytes:
        a, b, c, d = lay.pieces
        return b"".join((_HEAD_STAMP.pack(self.encapsulation, sec, nanosec), a, p, b, v, c, e, d))

    def encode(self, msg: Any) -> bytes:
        head = msg.header
        stamp = head.stamp
        p, n_p = _array_bytes(msg.position)
        v, n_v = _array_bytes(msg.velocity)
        e, n_e = _array_bytes(msg.effort)
        names = msg.name
        mode = msg.mode if self.has_mode else None
        try:
            key = (head.frame_id, names if type(names) is tuple else tuple(names), mode, n_p, n_v, n_e)
            lay = self.layouts.get(key) or self.layout(key)
        except TypeError:   # an unhashable field: the general codec says what is wrong with it
            lay = None
        if lay is None or type(stamp.sec) is not int or type(stamp.nanosec) is not int:
            return general_encode(msg)
        return self._join(lay, stamp.sec, stamp.nanosec, p, v, e)

    def decode(self, data: bytes | bytearray | memoryview) -> Any:
        if type(data) is bytes:
            size = len(data)
            for lay in self.decode_layouts:
                (a, b, c, d), (sa, sb, sc, sd) = lay.pieces, lay.starts
                # startswith at an offset compares in place, where a slice would copy first
                if (size == lay.size and data.startswith(self.encapsulation) and data.startswith(a, sa)
                        and data.startswith(b, sb) and data.startswith(c, sc) and data.startswith(d, sd)):
                    (d0, d1, d2), (n_p, n_v, n_e) = lay.offsets, lay.lengths
                    sec, nanosec = _STAMP.unpack_from(data, 4)
                    frame, names, mode = lay.key[:3]
                    head = self.header(self.time(sec, nanosec), frame)
                    p = np.frombuffer(data, _F8, n_p, d0).copy() if n_p else np.zeros(0)
                    v = np.frombuffer(data, _F8, n_v, d1).copy() if n_v else np.zeros(0)
                    e = np.frombuffer(data, _F8, n_e, d2).copy() if n_e else np.zeros(0)
                    if self.has_mode:
                        return self.cls(head, mode, list(names), p, v, e)
                    return self.cls(head, list(names), p, v, e)
        msg = general_decode(self.cls, data)
        self._learn(msg, data)
        return msg

    def _learn(self, msg: Any, data: bytes | bytearray | memoryview) -> None:
        """Take the shape of a payload the general decoder read, if it is the canonical encoding
        (zero padding, no trailing bytes): later payloads of that shape decode the fast way."""
        key = (msg.header.frame_id, tuple(msg.name), msg.mode if self.has_mode else None,
               msg.position.size, msg.velocity.size, msg.effort.size)
        lay = self.layout(key)
        if lay is None or lay in self.decode_layouts or type(data) is not bytes or len(data) != lay.size:
            return
        (d0, d1, d2), (n_p, n_v, n_e) = lay.offsets, lay.lengths
        canonical = self._join(lay, msg.header.stamp.sec, msg.header.stamp.nanosec, data[d0:d0 + 8 * n_p],
                               data[d1:d1 + 8 * n_v], data[d2:d2 + 8 * n_e])
        if canonical == data:
            self.decode_layouts = (lay, *self.decode_layouts)[:MAX_DECODE_LAYOUTS]


def install(types: Types, joint_state: Any, joint_command: Any, clock: Any) -> None:
    """Give JointState, JointCommand and Clock their fast encode and decode (shared/messages.py calls
    this once, with its classes)."""
    _TYPES[:] = [types]
    state = CODECS[joint_state.__msgtype__] = JointCodec(joint_state, False, types)
    command = CODECS[joint_command.__msgtype__] = JointCodec(joint_command, True, types)
    head_stamp = _HEAD_STAMP.pack

    def encode_state(msg: Any) -> bytes:
        return state.encode(msg)

    def encode_command(msg: Any) -> bytes:
        return command.encode(msg)

    def encode_clock(msg: Any) -> bytes:
        t = msg.clock
        if type(t.sec) is not int or type(t.nanosec) is not int:
            return general_encode(msg)
        return head_stamp(types.encapsulation, t.sec, t.nanosec)

    joint_state.encode, joint_state.decode = encode_state, staticmethod(state.decode)
    joint_command.encode, joint_command.decode = encode_command, staticmethod(command.decode)
    clock.encode = encode_clock
