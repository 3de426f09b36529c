"""A recording as the replay reads it: the `Recording` that tools/lib/rerun_log.py fills from an MCAP
file and the live view (tools/view.py) fills from the bus, the `Payloads` of one channel, and the
columnar decoding of their messages that both rerun_log and tools/lib/replay_base.py use.
"""

from __future__ import annotations

import functools
from collections import Counter, defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shared.messages import DecodeError, message_type, msg_text, parse_msg

Block = tuple[np.ndarray, tuple[str, ...], np.ndarray]   # (stamps s (N,), joint names, values (N, joints))


@dataclass
class Recording:
    """What the replay needs from an MCAP file, decoded."""

    counts: Counter[str] = field(default_factory=Counter)        # channel topic -> messages
    undecodable: Counter[str] = field(default_factory=Counter)   # channel topic -> messages skipped
    rows: dict[str, list[Block]] = field(default_factory=lambda: defaultdict(list))  # path pattern -> blocks
    logs: dict[str, list[tuple[float, str, str]]] = field(default_factory=lambda: defaultdict(list))
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)   # of the first part of a split recording
    parts: list[str] = field(default_factory=list)   # file names of a split recording's parts, in order
    # bus key -> (message type, messages) of the RAW topics, not decoded here
    raw: dict[str, list[tuple[str, Payloads]]] = field(default_factory=lambda: defaultdict(list))
    first_ns: int | None = None
    last_ns: int | None = None

    def stamp(self, publish_ns: int) -> None:
        self.first_ns = publish_ns if self.first_ns is None else min(self.first_ns, publish_ns)
        self.last_ns = publish_ns if self.last_ns is None else max(self.last_ns, publish_ns)


# --- columnar decoding ---------------------------------------------------------------------------
# At 1 kHz a recording holds thousands of messages per second whose bytes differ only in their
# numbers: the same joint names, the same array lengths. Decoding them one by one in Python is what
# made the replay slow; instead one message per layout is decoded, the byte offset of every numeric
# field found by flipping its lowest bit and re-encoding, and then all messages of that layout are
# read at once as columns of one numpy array. Messages whose non-numeric bytes differ from the
# layout's are decoded one by one, so the result is always what the codec would give.

_LEAF_DTYPES = {"float64": "<f8", "float32": "<f4", "int8": "i1", "uint8": "u1", "byte": "u1", "char": "u1",
                "int16": "<i2", "uint16": "<u2", "int32": "<i4", "uint32": "<u4", "int64": "<i8", "uint64": "<u8",
                "bool": "u1"}


@functools.cache
def numeric_leaves(msgtype: str, prefix: str = "") -> tuple[tuple[str, str, bool], ...]:
    """(dotted path, primitive type, is an array) of every numeric field not inside a sequence of messages."""
    fields, _ = parse_msg(msg_text(msgtype), msgtype.split("/")[0])
    out: list[tuple[str, str, bool]] = []
    for f in fields:
        path = f"{prefix}{f.name}"
        if f.type in _LEAF_DTYPES:
            out.append((path, f.type, f.is_sequence))
        elif "/" in f.type and not f.is_sequence:
            out.extend(numeric_leaves(f.type, path + "."))
    return tuple(out)


def get_field(obj: Any, path: str) -> Any:
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _set(obj: Any, path: str, value: Any) -> None:
    *parents, last = path.split(".")
    for part in parents:
        obj = getattr(obj, part)
    setattr(obj, last, value)


def _flip_low_bit(value: Any, typ: str) -> Any:
    """The value with the lowest bit of its first byte flipped, so its encoding differs in byte 0 only."""
    dt = np.dtype(_LEAF_DTYPES[typ])
    arr = np.array(value, dtype=bool if typ == "bool" else dt, ndmin=1).copy()
    raw = arr.view(np.uint8)
    raw[0] ^= 1
    return arr if isinstance(value, np.ndarray) else (bool(arr[0]) if typ == "bool" else arr[0].item())


class Layout:
    """Where the numeric fields of messages shaped like `first` sit in the bytes."""

    def __init__(self, msgtype: str, first: bytes):
        cls: Any = message_type(msgtype)
        self.msgtype = msgtype
        self.first = cls.decode(first)
        self.size = len(first)
        base = np.frombuffer(first, np.uint8)
        self.base = base
        self.fields: dict[str, tuple[int, str, int]] = {}   # path -> (offset, numpy dtype, count)
        numeric = np.zeros(len(first), bool)
        for path, typ, is_array in numeric_leaves(msgtype):
            value = get_field(self.first, path)
            count = len(value) if is_array else 1
            dtype = _LEAF_DTYPES[typ]
            if count == 0:
                self.fields[path] = (0, dtype, 0)
                continue
            probe = cls.decode(first)   # a fresh copy to change: cheaper than deepcopy
            if is_array:
                arr = np.array(value, dtype=np.dtype(dtype) if typ != "bool" else bool).copy()
                arr[:1] = _flip_low_bit(arr[:1], typ)
                _set(probe, path, arr if isinstance(value, np.ndarray) else arr.tolist())
            else:
                _set(probe, path, _flip_low_bit(value, typ))
            changed = np.flatnonzero(np.frombuffer(probe.encode(), np.uint8) != base)
            if len(changed) != 1:
                raise ValueError(f"{msgtype}.{path}: no fixed byte offset")
            off = int(changed[0])
            width = np.dtype(dtype).itemsize * count
            self.fields[path] = (off, dtype, count)
            numeric[off:off + width] = True
        # the non-numeric bytes as [start, end) runs
        edges = np.flatnonzero(np.diff(np.r_[False, ~numeric, False].astype(np.int8)))
        self.constant_runs = list(zip(edges[0::2].tolist(), edges[1::2].tolist(), strict=False))

    def matches(self, block: np.ndarray) -> np.ndarray:
        """Rows of `block` (messages x bytes) whose non-numeric bytes are this layout's."""
        ok = np.ones(len(block), bool)
        for a, b in self.constant_runs:   # a few contiguous runs: no (messages x bytes) temporaries
            ok &= (block[:, a:b] == self.base[a:b]).all(axis=1)
        return ok

    def column(self, block: np.ndarray, path: str) -> np.ndarray:
        """(messages, count) values of one field, as the codec decodes them."""
        off, dtype, count = self.fields[path]
        width = np.dtype(dtype).itemsize * count
        cols = np.ascontiguousarray(block[:, off:off + width]).view(dtype).reshape(len(block), count)
        return cols.astype(bool) if path_is_bool(self.msgtype, path) else cols


def path_is_bool(msgtype: str, path: str) -> bool:
    return any(p == path and t == "bool" for p, t, _ in numeric_leaves(msgtype))


@dataclass
class Decoded:
    """Messages of one channel decoded: per layout, its first message and the columns of every field."""

    groups: list[tuple[Any, dict[str, np.ndarray]]] = field(default_factory=list)
    singles: list[Any] = field(default_factory=list)   # messages decoded one by one
    undecodable: int = 0


MAX_LAYOUTS = 16   # per payload size; past that, decode one by one


def decode_columns(msgtype: str, blocks: dict[int, np.ndarray], paths: list[str]) -> Decoded:
    """Decode messages given as (messages x bytes) blocks per payload size, layout by layout."""
    out = Decoded()
    cls: Any = message_type(msgtype)
    for _size, block in blocks.items():
        rest = np.arange(len(block))
        for _ in range(MAX_LAYOUTS):
            if not len(rest):
                break
            try:
                layout = Layout(msgtype, block[rest[0]].tobytes())
            except DecodeError:
                out.undecodable += 1
                rest = rest[1:]
                continue
            except ValueError:
                break   # no fixed layout: decode these one by one
            whole = len(rest) == len(block)   # rest is every row: no need to copy the block
            ok = layout.matches(block if whole else block[rest])
            sub = block if whole and ok.all() else block[rest[ok]]   # one copy per group, not one per field
            out.groups.append((layout.first, {p: layout.column(sub, p) for p in paths}))
            rest = rest[~ok]
        for i in rest:
            try:
                out.singles.append(cls.decode(block[i].tobytes()))
            except DecodeError:
                out.undecodable += 1
    return out


class Payloads:
    """The messages of one channel as (messages x bytes) arrays, one per payload size, and their
    publish times: the many messages of a stream gathered straight from the decompressed chunks
    with numpy, never one bytes object per message; the few of an event topic as bytes."""

    def __init__(self) -> None:
        self.parts: dict[int, list[np.ndarray]] = defaultdict(list)
        self.loose: list[bytes] = []   # messages taken one at a time
        self.count = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None

    def add_block(self, size: int, block: np.ndarray, publish_ns: np.ndarray) -> None:
        self.parts[size].append(block)
        self.count += len(block)
        if len(publish_ns):
            lo, hi = int(publish_ns.min()), int(publish_ns.max())
            self.first_ns = lo if self.first_ns is None else min(self.first_ns, lo)
            self.last_ns = hi if self.last_ns is None else max(self.last_ns, hi)

    def add_bytes(self, data: bytes, publish_ns: int) -> None:
        self.loose.append(data)
        self.count += 1
        self.first_ns = publish_ns if self.first_ns is None else min(self.first_ns, publish_ns)
        self.last_ns = publish_ns if self.last_ns is None else max(self.last_ns, publish_ns)

    def blocks(self) -> dict[int, np.ndarray]:
        parts = {size: list(blocks) for size, blocks in self.parts.items()}
        for data in self.loose:
            parts.setdefault(len(data), []).append(np.frombuffer(data, np.uint8).reshape(1, -1))
        return {size: blocks[0] if len(blocks) == 1 else np.concatenate(blocks) for size, blocks in parts.items()}

    def messages(self) -> Iterator[bytes]:
        yield from self.loose
        for blocks in self.parts.values():
            for block in blocks:
                for row in block:
                    yield row.tobytes()
