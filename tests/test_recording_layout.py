"""shared/recording's record layout against an independent reader: the offsets the fast chunk
reader and the replay slice bytes at are the fields the `mcap` package parses."""

from __future__ import annotations

import io
import struct
import zlib

import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from shared.recording import layout
from shared.recording.chunks import decode_chunk, index_offsets, read_chunk, walk_offsets
from shared.recording.writer import McapWriter

N_MESSAGES = 40


def _file(compression: str) -> bytes:
    """Two channels, messages of varying sizes, one chunk per 1 KiB: several chunks and indexes."""
    buf = io.BytesIO()
    w = McapWriter(buf, chunk_size_bytes=1024, compression=compression)
    w.start("ros2", "test")
    w.add_schema(1, "pkg/msg/A", "ros2msg", b"int32 a")
    w.add_channel(1, "/a", "cdr", 1)
    w.add_channel(2, "/b", "cdr", 1)
    for i in range(N_MESSAGES):
        w.add_message(1 + i % 2, i, 1_000 + 10 * i, 900 + 10 * i, bytes([i]) * (3 + 7 * i))
    w.finish()
    return buf.getvalue()


def test_the_named_offsets_are_the_specs_field_layout() -> None:
    # record prefix 1 + 8; message: channel 2, sequence 4, log and publish time 8 each
    assert layout.RECORD_PREFIX_SIZE == 9
    assert layout.MESSAGE_HEADER_SIZE == 9 + 2 + 4 + 8 + 8
    assert layout.MESSAGE_FIXED_SIZE == 22
    assert layout.MESSAGE_PUBLISH_TIME_AT == 9 + 2 + 4 + 8
    # chunk: three uint64 and a uint32 crc before the compression string
    assert layout.CHUNK_COMPRESSION_AT == 9 + 8 * 3 + 4
    assert layout.chunk_data_at(len("zstd")) == layout.CHUNK_COMPRESSION_AT + 4 + 4 + 8
    assert layout.MESSAGE_INDEX_PREFIX_SIZE == 9 + 2 + 4


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_fast_chunk_reader_agrees_with_the_mcap_package(compression: str) -> None:
    data = _file(compression)
    reader = make_reader(io.BytesIO(data))
    summary = reader.get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 3
    chunks = [r for r in StreamReader(io.BytesIO(data), emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) == len(summary.chunk_indexes)
    expected = [(m.channel_id, m.sequence, m.log_time, m.publish_time, m.data)
                for _, _, m in make_reader(io.BytesIO(data)).iter_messages(log_time_order=False)]
    got = []
    f = io.BytesIO(data)
    for ci, chunk in zip(summary.chunk_indexes, chunks, strict=True):
        records, indexes = read_chunk(f, ci, with_indexes=True)
        assert len(records) == chunk.uncompressed_size and zlib.crc32(records) == chunk.uncompressed_crc
        assert len(indexes) == ci.message_index_length
        by_index = index_offsets(indexes, {1, 2})
        by_walk = walk_offsets(records, {1, 2})
        assert by_index.keys() == by_walk.keys() == {1, 2}
        for cid in (1, 2):
            assert sorted(by_index[cid].tolist()) == by_walk[cid].tolist()
            for at in by_walk[cid].tolist():
                op, length, ch, seq, log_ns, pub_ns = layout.MESSAGE.unpack_from(records, at)
                assert op == layout.OP_MESSAGE and ch == cid
                (pub_at,) = struct.unpack_from("<Q", records, at + layout.MESSAGE_PUBLISH_TIME_AT)
                assert pub_at == pub_ns
                payload = records[at + layout.MESSAGE_HEADER_SIZE:at + layout.RECORD_PREFIX_SIZE + length]
                got.append((ch, seq, log_ns, pub_ns, payload))
    assert sorted(got) == sorted(expected) and len(got) == N_MESSAGES


def test_a_damaged_chunk_is_named_by_its_offset() -> None:
    data = bytearray(_file("none"))
    summary = make_reader(io.BytesIO(bytes(data))).get_summary()
    assert summary is not None
    ci = summary.chunk_indexes[1]
    raw = bytes(data[ci.chunk_start_offset:ci.chunk_start_offset + ci.chunk_length])
    flipped = bytearray(raw)
    flipped[-1] ^= 0xFF   # the last byte of the records: the CRC no longer matches
    with pytest.raises(McapError, match=f"chunk at offset {ci.chunk_start_offset}: CRC mismatch"):
        decode_chunk(bytes(flipped), ci)
    with pytest.raises(McapError, match=f"chunk at offset {ci.chunk_start_offset} is cut short"):
        decode_chunk(raw[:-1], ci)
