"""What both Dynamixel protocol codecs share: the frame a parser finds, a decoded status packet,
the bytes it had to reject and why.

The two protocols frame packets differently (protocol1.py, protocol2.py) but hand their users the
same three types, so the bus client and the virtual servos work with either.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class Reason(StrEnum):
    """Why bytes on the bus were not a usable packet; counters and diagnostics are keyed by it."""

    GARBAGE = "garbage"              # bytes outside any packet header
    BAD_LENGTH = "bad_length"        # a length field no packet can have
    CHECKSUM = "checksum"            # protocol 1.0 checksum mismatch
    CRC = "crc"                      # protocol 2.0 CRC-16 mismatch
    TRUNCATED = "truncated"          # a packet that stopped before its length said it would
    MISADDRESSED = "misaddressed"    # a reply from another ID than the one asked
    NO_REPLY = "no_reply"            # nothing (complete) came back within the reply timeout
    MALFORMED = "malformed"          # framing fine, content not what the instruction implies
    LATE = "late"                    # bytes that arrived between transactions (a reply after its timeout)


class PacketError(ValueError):
    """A packet that cannot be encoded or decoded; the message names the field and the value."""


@dataclass(frozen=True, slots=True)
class Frame:
    """One well-framed packet with a valid checksum/CRC, as the parser found it.

    code: protocol 1.0, the instruction (instruction packet) or the error byte (status packet) --
    the framing is the same and only the direction tells them apart; protocol 2.0, the instruction
    byte (0x55 for a status packet, whose error byte is then params[0]). params are unstuffed.
    """

    id: int
    code: int
    params: bytes
    raw: bytes          # the bytes exactly as they were on the wire


@dataclass(frozen=True, slots=True)
class Status:
    """A decoded status packet: who answered, its error byte, the data."""

    id: int
    error: int
    params: bytes


@dataclass(frozen=True, slots=True)
class BadBytes:
    """Bytes a parser dropped, with the reason and a message a person can act on."""

    reason: Reason
    detail: str
    data: bytes


def le(value: int, size: int) -> bytes:
    """`value` as `size` little-endian bytes (Dynamixel registers are little-endian), two's complement
    for negative values."""
    if not -(1 << (8 * size - 1)) <= value < (1 << (8 * size)):
        raise PacketError(f"value {value} does not fit in {size} byte(s)")
    return (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")


def from_le(data: bytes | bytearray, signed: bool = False) -> int:
    return int.from_bytes(data, "little", signed=signed)


class StreamParser:
    """What both protocols' stream parsers share: the buffer, feeding, truncation on flush.

    A subclass gives `MIN_FRAME`, `_frame_header(data)` -> (id, whole packet length) once the
    header is readable (else None) and `_next()`, which takes one packet or one run of bad bytes
    off the buffer.
    """

    MIN_FRAME: int

    def __init__(self) -> None:
        self._buf = bytearray()

    @property
    def pending(self) -> int:
        """Bytes held for an unfinished packet."""
        return len(self._buf)

    def _frame_header(self, data: bytes | bytearray) -> tuple[int, int] | None:
        raise NotImplementedError

    def _next(self) -> Frame | BadBytes | None:
        raise NotImplementedError

    def needed(self) -> int:
        """At least how many more bytes the packet in progress needs (1 when nothing is known)."""
        head = self._frame_header(self._buf)
        if head is not None:
            return max(1, head[1] - len(self._buf))
        if self._buf and self._buf[0] == 0xFF:
            return max(1, self.MIN_FRAME - len(self._buf))
        return 1

    def feed(self, data: bytes | bytearray) -> list[Frame | BadBytes]:
        self._buf += data
        out: list[Frame | BadBytes] = []
        while (event := self._next()) is not None:
            out.append(event)
        return out

    def flush(self) -> list[BadBytes]:
        """Give up the unfinished packet, if any, as truncated."""
        if not self._buf:
            return []
        data = bytes(self._buf)
        self._buf.clear()
        head = self._frame_header(data)
        if head is not None:
            detail = f"packet for ID {head[0]} ended after {len(data)} of {head[1]} bytes"
        else:
            detail = f"{len(data)} byte(s) of an unfinished header"
        return [BadBytes(Reason.TRUNCATED, detail, data)]

    def _drop(self, n: int, reason: Reason, detail: str) -> BadBytes:
        data = bytes(self._buf[:n])
        del self._buf[:n]
        return BadBytes(reason, detail, data)
