"""The MCAP record layout (format version 0, https://mcap.dev/spec), named once for the writer and
the fast readers.

Every record is an opcode (uint8) and a content length (uint64), then its fields, little-endian;
a string is a uint32 length and UTF-8 bytes. The offsets below are computed from the spec's field
lists, counted from the start of the record (its opcode), so a reader that slices raw bytes says
which field it reads instead of a number.
"""

from __future__ import annotations

import struct

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
OPCODE_NAMES = {OP_HEADER: "header", OP_FOOTER: "footer", OP_SCHEMA: "schema", OP_CHANNEL: "channel",
                OP_MESSAGE: "message", OP_CHUNK: "chunk", OP_MESSAGE_INDEX: "message index",
                OP_CHUNK_INDEX: "chunk index", OP_ATTACHMENT: "attachment", OP_ATTACHMENT_INDEX: "attachment index",
                OP_STATISTICS: "statistics", OP_METADATA: "metadata", OP_METADATA_INDEX: "metadata index",
                OP_SUMMARY_OFFSET: "summary offset", OP_DATA_END: "data end"}

RECORD = struct.Struct("<BQ")   # opcode, content length: the prefix of every record
RECORD_PREFIX_SIZE = RECORD.size

# Message: channel_id uint16, sequence uint32, log_time uint64, publish_time uint64, then the data
MESSAGE = struct.Struct("<BQHIQQ")   # the record prefix and the fixed fields
MESSAGE_HEADER_SIZE = MESSAGE.size                      # where the data starts
MESSAGE_FIXED_SIZE = MESSAGE.size - RECORD.size         # content length of a message without data
MESSAGE_CHANNEL_AT = RECORD.size
MESSAGE_PUBLISH_TIME_AT = struct.calcsize("<BQHIQ")

# Chunk: message_start_time, message_end_time, uncompressed_size uint64, uncompressed_crc uint32,
# compression string, records (uint64 length and bytes)
CHUNK_FIXED = struct.Struct("<QQQI")
CHUNK_FIXED_AT = RECORD.size
CHUNK_COMPRESSION_AT = RECORD.size + CHUNK_FIXED.size   # the compression string's uint32 length
CHUNK_HEAD = struct.Struct("<QQQII")                     # the fixed fields and that length, read at once

# Message Index: channel_id uint16, then an array (uint32 byte length) of (log_time, offset) uint64 pairs
MESSAGE_INDEX_FIXED = struct.Struct("<HI")
MESSAGE_INDEX_PREFIX_SIZE = RECORD.size + MESSAGE_INDEX_FIXED.size   # where the pairs start
MESSAGE_INDEX_ENTRY_SIZE = 16

U16, U32, U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")


def chunk_records_at(compression_len: int) -> int:
    """Offset of a chunk's records' uint64 length, after a compression name of that many bytes."""
    return CHUNK_COMPRESSION_AT + U32.size + compression_len


def chunk_data_at(compression_len: int) -> int:
    """Offset of a chunk's (compressed) records."""
    return chunk_records_at(compression_len) + U64.size
