"""Dynamixel Protocol 1.0 (AX-12A, and MX servos on their old firmware): pure packet codec.

Instruction packet `FF FF ID LEN INST P1..Pn CHK`, status packet `FF FF ID LEN ERR P1..Pn CHK`, with
LEN = n + 2 and CHK = ~(ID + LEN + INST/ERR + sum(P)) & 0xFF (ROBOTIS e-Manual, Protocol 1.0). The
manual's worked example, a WRITE of 0x64 to address 0x0C of ID 1, is `FF FF 01 05 03 0C 64 AA DC`.

Encoders return the bytes to put on the wire; `Parser` finds packets in a byte stream that may hold
garbage, and reports every rejected byte with a reason. No I/O, no clocks.
"""

from __future__ import annotations

from collections.abc import Mapping
from enum import IntEnum, IntFlag

from services.servo_bridge.packets import BadBytes, Frame, PacketError, Reason, Status, StreamParser

HEADER = b"\xff\xff"
BROADCAST_ID = 0xFE
MAX_ID = 0xFD                  # IDs 0..253; 254 is broadcast, 255 cannot follow a header
MIN_FRAME = 6                  # header, ID, LEN, INST/ERR, CHK
STATUS_FRAME = 6               # a status packet without its data: header, ID, LEN, ERR, CHK
PING_PARAMS = 0                # a PING's status carries no data


class Instruction(IntEnum):
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    RESET = 0x06
    SYNC_WRITE = 0x83
    BULK_READ = 0x92           # MX servos only; the AX-12A does not answer it (see the reference notes)


class ErrorBit(IntFlag):
    """The status packet's error byte, bit by bit, named as in the e-Manual."""

    INPUT_VOLTAGE = 1 << 0     # supply outside the Min/Max Voltage Limit
    ANGLE_LIMIT = 1 << 1       # Goal Position written outside the CW/CCW Angle Limits
    OVERHEATING = 1 << 2       # internal temperature above the Temperature Limit
    RANGE = 1 << 3             # a value out of the range for use
    CHECKSUM = 1 << 4          # the instruction packet's checksum was wrong
    OVERLOAD = 1 << 5          # the load cannot be controlled with the set torque
    INSTRUCTION = 1 << 6       # undefined instruction, or ACTION without a REG_WRITE


# Errors that mean the servo is protecting itself: the arm must stop, not carry on.
HARDWARE_ERRORS = int(ErrorBit.INPUT_VOLTAGE | ErrorBit.OVERHEATING | ErrorBit.OVERLOAD)

# every error byte's names, computed once: decoding runs for every reply of every cycle
_ERROR_NAMES: tuple[tuple[str, ...], ...] = tuple(
    tuple(str(bit.name) for bit in ErrorBit if e & bit) + (("BIT7",) if e & 0x80 else ())  # bit 7 is unused in 1.0,
    for e in range(256))                                                                   # named so it is never lost


def error_names(error: int) -> list[str]:
    """Names of the bits set in a status packet's error byte, lowest bit first."""
    return list(_ERROR_NAMES[error & 0xFF])


def checksum(body: bytes | bytearray) -> int:
    """The checksum over ID, LEN, INST/ERR and parameters (everything after the header)."""
    return ~sum(body) & 0xFF


def _packet(ident: int, code: int, params: bytes) -> bytes:
    if not 0 <= ident <= BROADCAST_ID:
        raise PacketError(f"ID {ident} is outside 0..{BROADCAST_ID}")
    if not 0 <= code <= 0xFF:
        raise PacketError(f"instruction/error byte {code} is outside 0..255")
    length = len(params) + 2
    if length > 0xFF:
        raise PacketError(f"{len(params)} parameter bytes do not fit a protocol 1.0 packet (at most 253)")
    body = bytes((ident, length, code)) + params
    return HEADER + body + bytes((checksum(body),))


def instruction_packet(ident: int, instruction: int, params: bytes = b"") -> bytes:
    return _packet(ident, instruction, bytes(params))


def status_packet(ident: int, error: int, params: bytes = b"") -> bytes:
    """What a servo sends back (the virtual servos use it; the bridge only decodes)."""
    if ident == BROADCAST_ID:
        raise PacketError("a status packet cannot come from the broadcast ID")
    return _packet(ident, error, bytes(params))


def _check_address(address: int, length: int) -> None:
    if not 0 <= address <= 0xFF:
        raise PacketError(f"address {address} is outside 0..255 (protocol 1.0 addresses are one byte)")
    if not 1 <= length <= 0xFF:
        raise PacketError(f"length {length} is outside 1..255")


def ping(ident: int) -> bytes:
    return instruction_packet(ident, Instruction.PING)


def read(ident: int, address: int, length: int) -> bytes:
    _check_address(address, length)
    return instruction_packet(ident, Instruction.READ, bytes((address, length)))


def write(ident: int, address: int, data: bytes) -> bytes:
    _check_address(address, max(1, len(data)))
    if not data:
        raise PacketError(f"WRITE to ID {ident} address {address} carries no data")
    return instruction_packet(ident, Instruction.WRITE, bytes((address,)) + bytes(data))


def reg_write(ident: int, address: int, data: bytes) -> bytes:
    """Like WRITE, but the servo holds the value until an ACTION (so several servos move together)."""
    _check_address(address, max(1, len(data)))
    if not data:
        raise PacketError(f"REG_WRITE to ID {ident} address {address} carries no data")
    return instruction_packet(ident, Instruction.REG_WRITE, bytes((address,)) + bytes(data))


def action(ident: int = BROADCAST_ID) -> bytes:
    return instruction_packet(ident, Instruction.ACTION)


def reset(ident: int) -> bytes:
    return instruction_packet(ident, Instruction.RESET)


def sync_write(address: int, length: int, data_by_id: Mapping[int, bytes]) -> bytes:
    """One broadcast packet writing `length` bytes at `address` of every servo in `data_by_id`.
    LEN = (length + 1) * N + 4 (e-Manual); no servo answers it."""
    _check_address(address, length)
    params = bytearray((address, length))
    for ident, data in data_by_id.items():
        if not 0 <= ident <= MAX_ID:
            raise PacketError(f"SYNC_WRITE target ID {ident} is outside 0..{MAX_ID}")
        if len(data) != length:
            raise PacketError(f"SYNC_WRITE data for ID {ident} has {len(data)} bytes, expected {length}")
        params.append(ident)
        params += data
    return instruction_packet(BROADCAST_ID, Instruction.SYNC_WRITE, bytes(params))


def parse_sync_write(params: bytes) -> tuple[int, int, dict[int, bytes]]:
    """(address, length, data by ID) from the parameters of a SYNC_WRITE."""
    if len(params) < 2:
        raise PacketError(f"SYNC_WRITE needs address and length, got {len(params)} parameter byte(s)")
    address, length = params[0], params[1]
    body = params[2:]
    if length == 0 or len(body) % (length + 1):
        raise PacketError(f"SYNC_WRITE body of {len(body)} bytes is not a whole number of (ID + {length}) blocks")
    out: dict[int, bytes] = {}
    for i in range(0, len(body), length + 1):
        out[body[i]] = bytes(body[i + 1:i + 1 + length])
    return address, length, out


def status(frame: Frame) -> Status:
    """Read a frame as a status packet (protocol 1.0 frames carry the error byte where an
    instruction packet has its instruction)."""
    return Status(frame.id, frame.code, frame.params)


def quick_status(data: bytes, ident: int, n_params: int) -> Status | None:
    """`data` as exactly one clean status packet from `ident` with `n_params` data bytes, else None
    (then the stream parser sorts out what it is). The bus master's fast path: most replies are this."""
    if (len(data) != STATUS_FRAME + n_params or data[0] != 0xFF or data[1] != 0xFF or data[2] != ident
            or data[3] != n_params + 2 or data[-1] != ~sum(data[2:-1]) & 0xFF):
        return None
    return Status(ident, data[4], data[5:-1])


def decode(data: bytes) -> Frame:
    """Exactly one packet from `data`; PacketError says what is wrong with it."""
    events = Parser().feed(data)
    frames = [e for e in events if isinstance(e, Frame)]
    bad = [e for e in events if isinstance(e, BadBytes)]
    if bad:
        raise PacketError(f"{bad[0].reason}: {bad[0].detail}")
    if len(frames) != 1:
        raise PacketError(f"expected one complete packet in {len(data)} bytes, found {len(frames)}")
    return frames[0]


def wire_bytes_read(length: int) -> tuple[int, int]:
    """(request, reply) sizes in bytes of a READ of `length` bytes: what the wire limit counts."""
    return MIN_FRAME + 2, MIN_FRAME + length


def wire_bytes_sync_write(length: int, count: int) -> int:
    return MIN_FRAME + 2 + (length + 1) * count


class Parser(StreamParser):
    """Finds protocol 1.0 packets in a byte stream.

    `feed(data)` returns, in stream order, every complete packet (`Frame`) and every run of bytes it
    had to drop (`BadBytes`, with a reason). An unfinished packet stays buffered until more bytes
    come; `flush()` gives it up as truncated (the caller's timeout, like the servo's 100 ms
    inter-byte limit, decides when).
    """

    MIN_FRAME = MIN_FRAME

    def _frame_header(self, data: bytes | bytearray) -> tuple[int, int] | None:
        return (data[2], data[3] + 4) if len(data) >= 4 and data[:2] == HEADER else None

    def _next(self) -> Frame | BadBytes | None:
        buf = self._buf
        start = buf.find(HEADER)
        if start < 0:
            # keep a trailing 0xFF: it may be the first byte of the next header
            n = len(buf) - (1 if buf.endswith(b"\xff") else 0)
            return self._drop(n, Reason.GARBAGE, f"{n} byte(s) with no packet header") if n else None
        if start > 0:
            return self._drop(start, Reason.GARBAGE, f"{start} byte(s) before a packet header")
        if len(buf) < 4:
            return None
        ident, length = buf[2], buf[3]
        if ident == 0xFF:
            # FF FF FF: the header starts one byte later
            return self._drop(1, Reason.GARBAGE, "an extra 0xFF before a packet header")
        if length < 2:
            return self._drop(4, Reason.BAD_LENGTH, f"packet for ID {ident} has LEN {length}; at least 2 is needed")
        total = length + 4
        if len(buf) < total:
            return None
        raw = bytes(buf[:total])
        expect = checksum(raw[2:-1])
        if raw[-1] != expect:
            return self._drop(total, Reason.CHECKSUM,
                              f"packet for ID {ident}: checksum 0x{raw[-1]:02X}, expected 0x{expect:02X}")
        del buf[:total]
        return Frame(ident, raw[4], raw[5:-1], raw)
