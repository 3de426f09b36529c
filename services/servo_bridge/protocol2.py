"""Dynamixel Protocol 2.0 (MX-64 on 2.0 firmware, X series): pure packet codec.

Packet `FF FF FD 00 ID LEN_L LEN_H INST P1..Pn CRC_L CRC_H` (ROBOTIS e-Manual, Protocol 2.0):
LEN counts the bytes after itself (instruction, stuffed parameters, CRC); the CRC is CRC-16 with
polynomial 0x8005, initial value 0, not reflected, over every byte from the header to the last
parameter as sent; byte stuffing puts an extra 0xFD after any `FF FF FD` from the instruction on,
so the header pattern never appears inside a packet. A status packet is instruction 0x55 followed by
the error byte. Worked example: PING to ID 1 is `FF FF FD 00 01 03 00 01 19 4E`.

Addresses and lengths are two bytes, little-endian. No I/O, no clocks.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from enum import IntEnum, IntFlag

from services.servo_bridge.packets import BadBytes, Frame, PacketError, Reason, Status, StreamParser, from_le, le

HEADER = b"\xff\xff\xfd\x00"
STUFF_PATTERN = b"\xff\xff\xfd"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC                  # IDs 0..252
MAX_LENGTH = 1024              # a length field beyond this is corruption (the SDK's buffers are 1 KiB)
MIN_FRAME = 10                 # header, ID, LEN(2), INST, CRC(2)
STATUS_FRAME = 11              # a status packet without its data: header, ID, LEN(2), 0x55, ERR, CRC(2)
PING_PARAMS = 3                # a PING's status carries the model number (2 bytes) and firmware version


class Instruction(IntEnum):
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    BULK_READ = 0x92
    BULK_WRITE = 0x93


class ErrorNumber(IntEnum):
    """Bits 0..6 of the status packet's error byte: one error number, not a bit set."""

    RESULT_FAIL = 0x01         # the instruction could not be processed
    INSTRUCTION = 0x02         # undefined instruction, or ACTION without REG_WRITE
    CRC = 0x03                 # the instruction packet's CRC was wrong
    DATA_RANGE = 0x04          # data out of the range of the register
    DATA_LENGTH = 0x05         # data shorter than the register
    DATA_LIMIT = 0x06          # data beyond a limit register (e.g. Goal Position past Max Position Limit)
    ACCESS = 0x07              # write to a read-only or EEPROM-with-torque-on register, or read of write-only


ALERT = 0x80                   # bit 7: a hardware error is latched; read Hardware Error Status (70)


class HardwareError(IntFlag):
    """Hardware Error Status (address 70) and Shutdown (63) bits of the MX-64(2.0)."""

    INPUT_VOLTAGE = 1 << 0
    OVERHEATING = 1 << 2
    MOTOR_ENCODER = 1 << 3
    ELECTRICAL_SHOCK = 1 << 4
    OVERLOAD = 1 << 5


def error_names(error: int) -> list[str]:
    """Names in a status packet's error byte: the error number, then ALERT if bit 7 is set."""
    names = []
    number = error & 0x7F
    if number:
        try:
            names.append(ErrorNumber(number).name)
        except ValueError:
            names.append(f"ERROR_{number}")
    if error & ALERT:
        names.append("ALERT")
    return names


def hardware_error_names(value: int) -> list[str]:
    return [bit.name or "" for bit in HardwareError if value & bit]


def _make_crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_crc_table()


def crc16(data: bytes | bytearray) -> int:
    """CRC-16, polynomial 0x8005, initial 0, MSB first, no final XOR (CRC-16/BUYPASS)."""
    crc = 0
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc


def stuff(body: bytes) -> bytes:
    """Insert 0xFD after every `FF FF FD` so the header never appears inside a packet."""
    out = bytearray()
    i = 0
    while True:
        j = body.find(STUFF_PATTERN, i)
        if j < 0:
            out += body[i:]
            return bytes(out)
        out += body[i:j + 3] + b"\xfd"
        i = j + 3


def unstuff(body: bytes) -> bytes:
    """Undo `stuff`: `FF FF FD FD` becomes `FF FF FD`."""
    return body.replace(b"\xff\xff\xfd\xfd", STUFF_PATTERN)


def _packet(ident: int, instruction: int, params: bytes) -> bytes:
    if not 0 <= ident <= BROADCAST_ID:
        raise PacketError(f"ID {ident} is outside 0..{BROADCAST_ID}")
    body = stuff(bytes((instruction,)) + bytes(params))
    length = len(body) + 2
    if length > MAX_LENGTH:
        raise PacketError(f"packet of {length} bytes exceeds the {MAX_LENGTH}-byte limit")
    head = HEADER + bytes((ident,)) + le(length, 2) + body
    return head + le(crc16(head), 2)


def instruction_packet(ident: int, instruction: int, params: bytes = b"") -> bytes:
    return _packet(ident, instruction, params)


def status_packet(ident: int, error: int, params: bytes = b"") -> bytes:
    if ident == BROADCAST_ID:
        raise PacketError("a status packet cannot come from the broadcast ID")
    return _packet(ident, Instruction.STATUS, bytes((error,)) + bytes(params))


def _addr(address: int, length: int) -> bytes:
    if not 0 <= address <= 0xFFFF:
        raise PacketError(f"address {address} is outside 0..65535")
    if not 1 <= length <= 0xFFFF:
        raise PacketError(f"length {length} is outside 1..65535")
    return le(address, 2) + le(length, 2)


def ping(ident: int) -> bytes:
    return instruction_packet(ident, Instruction.PING)


def read(ident: int, address: int, length: int) -> bytes:
    return instruction_packet(ident, Instruction.READ, _addr(address, length))


def write(ident: int, address: int, data: bytes) -> bytes:
    if not data:
        raise PacketError(f"WRITE to ID {ident} address {address} carries no data")
    return instruction_packet(ident, Instruction.WRITE, _addr(address, len(data))[:2] + bytes(data))


def reg_write(ident: int, address: int, data: bytes) -> bytes:
    if not data:
        raise PacketError(f"REG_WRITE to ID {ident} address {address} carries no data")
    return instruction_packet(ident, Instruction.REG_WRITE, _addr(address, len(data))[:2] + bytes(data))


def action(ident: int = BROADCAST_ID) -> bytes:
    return instruction_packet(ident, Instruction.ACTION)


def reboot(ident: int) -> bytes:
    return instruction_packet(ident, Instruction.REBOOT)


def _check_target(ident: int, what: str) -> None:
    if not 0 <= ident <= MAX_ID:
        raise PacketError(f"{what} target ID {ident} is outside 0..{MAX_ID}")


def sync_read(address: int, length: int, ids: Sequence[int]) -> bytes:
    """Every listed servo answers, in list order, with `length` bytes from `address`."""
    for i in ids:
        _check_target(i, "SYNC_READ")
    return instruction_packet(BROADCAST_ID, Instruction.SYNC_READ, _addr(address, length) + bytes(ids))


def sync_write(address: int, length: int, data_by_id: Mapping[int, bytes]) -> bytes:
    params = bytearray(_addr(address, length))
    for ident, data in data_by_id.items():
        _check_target(ident, "SYNC_WRITE")
        if len(data) != length:
            raise PacketError(f"SYNC_WRITE data for ID {ident} has {len(data)} bytes, expected {length}")
        params.append(ident)
        params += data
    return instruction_packet(BROADCAST_ID, Instruction.SYNC_WRITE, bytes(params))


def bulk_read(requests: Sequence[tuple[int, int, int]]) -> bytes:
    """(ID, address, length) per servo; each may read a different register."""
    params = bytearray()
    for ident, address, length in requests:
        _check_target(ident, "BULK_READ")
        params.append(ident)
        params += _addr(address, length)
    return instruction_packet(BROADCAST_ID, Instruction.BULK_READ, bytes(params))


def bulk_write(writes: Sequence[tuple[int, int, bytes]]) -> bytes:
    params = bytearray()
    for ident, address, data in writes:
        _check_target(ident, "BULK_WRITE")
        params.append(ident)
        params += _addr(address, len(data)) + bytes(data)
    return instruction_packet(BROADCAST_ID, Instruction.BULK_WRITE, bytes(params))


def parse_read(params: bytes) -> tuple[int, int]:
    if len(params) != 4:
        raise PacketError(f"READ needs 4 parameter bytes (address, length), got {len(params)}")
    return from_le(params[:2]), from_le(params[2:])


def parse_sync_read(params: bytes) -> tuple[int, int, list[int]]:
    if len(params) < 5:
        raise PacketError(f"SYNC_READ needs address, length and at least one ID, got {len(params)} byte(s)")
    return from_le(params[:2]), from_le(params[2:4]), list(params[4:])


def parse_sync_write(params: bytes) -> tuple[int, int, dict[int, bytes]]:
    if len(params) < 4:
        raise PacketError(f"SYNC_WRITE needs address and length, got {len(params)} parameter byte(s)")
    address, length = from_le(params[:2]), from_le(params[2:4])
    body = params[4:]
    if length == 0 or len(body) % (length + 1):
        raise PacketError(f"SYNC_WRITE body of {len(body)} bytes is not a whole number of (ID + {length}) blocks")
    return address, length, {body[i]: bytes(body[i + 1:i + 1 + length]) for i in range(0, len(body), length + 1)}


def parse_bulk_read(params: bytes) -> list[tuple[int, int, int]]:
    if not params or len(params) % 5:
        raise PacketError(f"BULK_READ body of {len(params)} bytes is not a whole number of 5-byte blocks")
    return [(params[i], from_le(params[i + 1:i + 3]), from_le(params[i + 3:i + 5])) for i in range(0, len(params), 5)]


def parse_bulk_write(params: bytes) -> list[tuple[int, int, bytes]]:
    out = []
    i = 0
    while i < len(params):
        if len(params) - i < 5:
            raise PacketError(f"BULK_WRITE block at byte {i} is cut short")
        ident, address, length = params[i], from_le(params[i + 1:i + 3]), from_le(params[i + 3:i + 5])
        data = params[i + 5:i + 5 + length]
        if len(data) != length:
            raise PacketError(f"BULK_WRITE block for ID {ident} promises {length} bytes, has {len(data)}")
        out.append((ident, address, bytes(data)))
        i += 5 + length
    return out


def status(frame: Frame) -> Status:
    """A frame read as a status packet; PacketError if it is an instruction packet."""
    if frame.code != Instruction.STATUS or not frame.params:
        raise PacketError(f"packet from ID {frame.id} is instruction 0x{frame.code:02X}, not a status packet")
    return Status(frame.id, frame.params[0], frame.params[1:])


def quick_status(data: bytes, ident: int, n_params: int) -> Status | None:
    """`data` as exactly one clean, unstuffed status packet from `ident` with `n_params` data bytes,
    else None (then the stream parser sorts out what it is). The bus master's fast path."""
    if (len(data) != STATUS_FRAME + n_params or data[:4] != HEADER or data[4] != ident
            or (data[5] | data[6] << 8) != n_params + 4 or data[7] != Instruction.STATUS
            or (data[-2] | data[-1] << 8) != crc16(data[:-2])):
        return None
    return Status(ident, data[8], data[9:-2])


def decode(data: bytes) -> Frame:
    """Exactly one packet from `data`; PacketError says what is wrong with it."""
    events = Parser().feed(data)
    bad = [e for e in events if isinstance(e, BadBytes)]
    if bad:
        raise PacketError(f"{bad[0].reason}: {bad[0].detail}")
    frames = [e for e in events if isinstance(e, Frame)]
    if len(frames) != 1:
        raise PacketError(f"expected one complete packet in {len(data)} bytes, found {len(frames)}")
    return frames[0]


class Parser(StreamParser):
    """Finds protocol 2.0 packets in a byte stream; same contract as protocol1.Parser."""

    MIN_FRAME = MIN_FRAME

    def _frame_header(self, data: bytes | bytearray) -> tuple[int, int] | None:
        return (data[4], 7 + from_le(data[5:7])) if len(data) >= 7 and data[:4] == HEADER else None

    def _next(self) -> Frame | BadBytes | None:
        buf = self._buf
        start = buf.find(HEADER)
        if start < 0:
            # keep a tail that may be the start of a header split across reads
            keep = 0
            for k in (3, 2, 1):
                if len(buf) >= k and buf[-k:] == HEADER[:k]:
                    keep = k
                    break
            n = len(buf) - keep
            return self._drop(n, Reason.GARBAGE, f"{n} byte(s) with no packet header") if n else None
        if start > 0:
            return self._drop(start, Reason.GARBAGE, f"{start} byte(s) before a packet header")
        if len(buf) < 7:
            return None
        ident, length = buf[4], from_le(buf[5:7])
        if length < 3 or length > MAX_LENGTH:
            return self._drop(7, Reason.BAD_LENGTH,
                              f"packet for ID {ident} has LEN {length}; it must be within 3..{MAX_LENGTH}")
        total = 7 + length
        if len(buf) < total:
            return None
        raw = bytes(buf[:total])
        got, expect = from_le(raw[-2:]), crc16(raw[:-2])
        if got != expect:
            return self._drop(total, Reason.CRC, f"packet for ID {ident}: CRC 0x{got:04X}, expected 0x{expect:04X}")
        del buf[:total]
        body = unstuff(raw[7:-2])
        return Frame(ident, body[0], body[1:], raw)
