"""The fast chunk reader: a chunk's records straight from its bytes, and where each message sits.

Why not the `mcap` package's reader: it builds a Python object per record, which for a 1 kHz run
is most of the time a tool spends. Here a chunk is read in one call from the offset its chunk index
gives, checked (length, compression, CRC) and decompressed, and the message index records after it
give each message's offset without walking the records; the field offsets are `layout`'s.
Damaged bytes raise McapError naming the chunk's offset.
"""

from __future__ import annotations

import zlib
from collections import defaultdict
from collections.abc import Set as AbstractSet
from typing import IO

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.records import ChunkIndex

from shared.recording.layout import (
    CHUNK_COMPRESSION_AT,
    CHUNK_FIXED_AT,
    CHUNK_HEAD,
    MESSAGE_CHANNEL_AT,
    MESSAGE_INDEX_FIXED,
    MESSAGE_INDEX_PREFIX_SIZE,
    OP_CHUNK,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    RECORD,
    U16,
    U32,
    U64,
    chunk_data_at,
    chunk_records_at,
)


def read_chunk(f: IO[bytes], ci: ChunkIndex, with_indexes: bool = False) -> tuple[bytes, bytes]:
    """The decompressed records of the chunk `ci` points at, its CRC checked, and (with_indexes)
    the raw message index records after it. McapError for a chunk that is cut short or damaged."""
    f.seek(ci.chunk_start_offset)
    return decode_chunk(f.read(chunk_read_length(ci, with_indexes)), ci, with_indexes)


def chunk_read_length(ci: ChunkIndex, with_indexes: bool = False) -> int:
    """Bytes to read from the chunk's offset: the chunk record, and its message indexes if wanted."""
    return int(ci.chunk_length + (ci.message_index_length if with_indexes else 0))


def decode_chunk(raw: bytes, ci: ChunkIndex, with_indexes: bool = False) -> tuple[bytes, bytes]:
    """`read_chunk` on bytes the caller read from the chunk's offset (`chunk_read_length` of them)."""
    want = chunk_read_length(ci, with_indexes)
    if len(raw) != want or raw[:1] != bytes([OP_CHUNK]):
        raise McapError(f"chunk at offset {ci.chunk_start_offset} is cut short or not a chunk")
    _start, _end, usize, crc, clen = CHUNK_HEAD.unpack_from(raw, CHUNK_FIXED_AT)
    name_at = CHUNK_COMPRESSION_AT + U32.size
    comp = bytes(raw[name_at:name_at + clen]).decode()
    (dlen,) = U64.unpack_from(raw, chunk_records_at(clen))
    data_at = chunk_data_at(clen)
    if data_at + dlen > ci.chunk_length:
        raise McapError(f"chunk at offset {ci.chunk_start_offset}: its records run past the chunk")
    view = memoryview(raw)[data_at:data_at + dlen]   # no copy of the compressed bytes
    if comp == "zstd":
        data = zstandard.ZstdDecompressor().decompress(view, max_output_size=usize)
    elif comp == "lz4":
        import lz4.frame
        data = lz4.frame.decompress(view)
    elif comp:
        raise McapError(f"chunk at offset {ci.chunk_start_offset}: unsupported compression {comp!r}")
    else:
        data = bytes(view)
    if len(data) != usize:
        raise McapError(f"chunk at offset {ci.chunk_start_offset}: {len(data)} bytes, the index says {usize}")
    if crc and zlib.crc32(data) != crc:
        raise McapError(f"chunk at offset {ci.chunk_start_offset}: CRC mismatch")
    return data, raw[ci.chunk_length:]


def index_offsets(index: bytes, wanted: AbstractSet[int]) -> dict[int, np.ndarray]:
    """Per wanted channel, the offsets in the decompressed chunk of its messages, from the message
    index records that follow the chunk."""
    out: dict[int, np.ndarray] = {}
    off = 0
    while off + RECORD.size <= len(index):
        op, length = RECORD.unpack_from(index, off)
        if op == OP_MESSAGE_INDEX:
            cid, nbytes = MESSAGE_INDEX_FIXED.unpack_from(index, off + RECORD.size)
            if cid in wanted:
                pairs = np.frombuffer(index, "<u8", nbytes // 8, off + MESSAGE_INDEX_PREFIX_SIZE).reshape(-1, 2)
                out[cid] = pairs[:, 1].astype(np.int64)   # (log time, offset) pairs
        off += RECORD.size + length
    return out


def walk_offsets(data: bytes, wanted: AbstractSet[int]) -> dict[int, np.ndarray]:
    """`index_offsets` for a chunk without message indexes: its records walked one by one."""
    found: dict[int, list[int]] = defaultdict(list)
    off, end = 0, len(data)
    while off < end:
        op, length = RECORD.unpack_from(data, off)
        if op == OP_MESSAGE:
            (cid,) = U16.unpack_from(data, off + MESSAGE_CHANNEL_AT)
            if cid in wanted:
                found[cid].append(off)
        off += RECORD.size + length
    return {cid: np.array(v, np.int64) for cid, v in found.items()}
