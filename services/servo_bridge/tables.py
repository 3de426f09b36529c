"""Control tables as data: every register of the AX-12A (protocol 1.0) and the MX-64 (protocol 2.0
firmware), with the address, size, access and initial value copied from the ROBOTIS e-Manual
(emanual.robotis.com/docs/en/dxl/ax/ax-12a/ and /docs/en/dxl/mx/mx-64-2/). Names are the
e-Manual's data names in upper snake case, so `GOAL_POSITION` here is "Goal Position" there.

The virtual servos build their memory from these tables and the bridge addresses registers by
name, so an address typed twice can never disagree.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from services.servo_bridge.packets import PacketError, from_le, le


@dataclass(frozen=True)
class Register:
    name: str
    address: int
    size: int               # bytes
    access: str             # "R" or "RW"
    initial: int | None     # the e-Manual's initial value; None where it depends on the unit
    eeprom: bool            # EEPROM area: survives power-off, written only with torque off
    minimum: int = 0        # range for use: a write outside it is a RANGE (1.0) / DATA_RANGE (2.0) error
    maximum: int | None = None   # None: the full unsigned range of `size` bytes
    signed: bool = False

    @property
    def end(self) -> int:
        return self.address + self.size

    @property
    def top(self) -> int:
        return self.maximum if self.maximum is not None else (1 << (8 * self.size)) - 1

    def encode(self, value: int) -> bytes:
        if not self.minimum <= value <= self.top:
            raise PacketError(f"{self.name} value {value} is outside {self.minimum}..{self.top}")
        return le(value, self.size)

    def decode(self, data: bytes) -> int:
        if len(data) != self.size:
            raise PacketError(f"{self.name} needs {self.size} byte(s), got {len(data)}")
        return from_le(data, self.signed)


@dataclass(frozen=True)
class ControlTable:
    model: str
    model_number: int
    protocol: int
    size: int                               # bytes of addressable memory the servo answers for
    registers: Mapping[str, Register]

    def __getitem__(self, name: str) -> Register:
        try:
            return self.registers[name]
        except KeyError:
            raise KeyError(f"{self.model} has no register {name!r}; it has {sorted(self.registers)}") from None

    def at(self, address: int) -> Register | None:
        """The register that starts at `address`, if any."""
        for r in self.registers.values():
            if r.address == address:
                return r
        return None

    def span(self, first: str, last: str) -> tuple[int, int]:
        """(address, length) of one READ covering registers `first` through `last`."""
        a, b = self[first], self[last]
        return a.address, b.end - a.address


def _table(model: str, number: int, protocol: int, size: int, regs: list[Register]) -> ControlTable:
    by_name = {r.name: r for r in regs}
    if len(by_name) != len(regs):
        raise ValueError(f"{model}: duplicate register names")
    ordered = sorted(regs, key=lambda r: r.address)
    for a, b in itertools.pairwise(ordered):
        if a.end > b.address:
            raise ValueError(f"{model}: {a.name} overlaps {b.name}")
    return ControlTable(model, number, protocol, size, MappingProxyType(by_name))


def _r(name: str, address: int, size: int, access: str, initial: int | None, eeprom: bool,
       minimum: int = 0, maximum: int | None = None, signed: bool = False) -> Register:
    return Register(name, address, size, access, initial, eeprom, minimum, maximum, signed)


AX12A = _table("AX-12A", 12, 1, 50, [
    # EEPROM area
    _r("MODEL_NUMBER", 0, 2, "R", 12, True),
    _r("FIRMWARE_VERSION", 2, 1, "R", None, True),
    _r("ID", 3, 1, "RW", 1, True, 0, 253),
    _r("BAUD_RATE", 4, 1, "RW", 1, True, 0, 254),             # 2 Mbps / (value + 1); 1 = 1 Mbps
    _r("RETURN_DELAY_TIME", 5, 1, "RW", 250, True, 0, 254),   # 2 us per unit
    _r("CW_ANGLE_LIMIT", 6, 2, "RW", 0, True, 0, 1023),
    _r("CCW_ANGLE_LIMIT", 8, 2, "RW", 1023, True, 0, 1023),
    _r("TEMPERATURE_LIMIT", 11, 1, "RW", 70, True, 0, 150),   # deg C
    _r("MIN_VOLTAGE_LIMIT", 12, 1, "RW", 60, True, 50, 250),  # 0.1 V per unit
    _r("MAX_VOLTAGE_LIMIT", 13, 1, "RW", 140, True, 50, 250),
    _r("MAX_TORQUE", 14, 2, "RW", 1023, True, 0, 1023),
    _r("STATUS_RETURN_LEVEL", 16, 1, "RW", 2, True, 0, 2),    # 0 PING only, 1 also READ, 2 all
    _r("ALARM_LED", 17, 1, "RW", 36, True, 0, 127),
    _r("SHUTDOWN", 18, 1, "RW", 36, True, 0, 127),            # error bits that switch the torque off
    # RAM area
    _r("TORQUE_ENABLE", 24, 1, "RW", 0, False, 0, 1),
    _r("LED", 25, 1, "RW", 0, False, 0, 1),
    _r("CW_COMPLIANCE_MARGIN", 26, 1, "RW", 1, False),
    _r("CCW_COMPLIANCE_MARGIN", 27, 1, "RW", 1, False),
    _r("CW_COMPLIANCE_SLOPE", 28, 1, "RW", 32, False, 1, 254),
    _r("CCW_COMPLIANCE_SLOPE", 29, 1, "RW", 32, False, 1, 254),
    _r("GOAL_POSITION", 30, 2, "RW", None, False, 0, 1023),
    _r("MOVING_SPEED", 32, 2, "RW", None, False, 0, 2047),    # joint mode uses 0..1023; 0 = no speed control
    _r("TORQUE_LIMIT", 34, 2, "RW", 1023, False, 0, 1023),    # initial value copied from MAX_TORQUE
    _r("PRESENT_POSITION", 36, 2, "R", None, False, 0, 1023),
    _r("PRESENT_SPEED", 38, 2, "R", None, False, 0, 2047),    # bit 10: direction
    _r("PRESENT_LOAD", 40, 2, "R", None, False, 0, 2047),     # bit 10: direction
    _r("PRESENT_VOLTAGE", 42, 1, "R", None, False),           # 0.1 V per unit
    _r("PRESENT_TEMPERATURE", 43, 1, "R", None, False),       # deg C
    _r("REGISTERED", 44, 1, "R", 0, False, 0, 1),
    _r("MOVING", 46, 1, "R", 0, False, 0, 1),
    _r("LOCK", 47, 1, "RW", 0, False, 0, 1),
    _r("PUNCH", 48, 2, "RW", 32, False, 32, 1023),
])

MX64_P2 = _table("MX-64(2.0)", 311, 2, 147, [
    # EEPROM area
    _r("MODEL_NUMBER", 0, 2, "R", 311, True),
    _r("MODEL_INFORMATION", 2, 4, "R", None, True),
    _r("FIRMWARE_VERSION", 6, 1, "R", None, True),
    _r("ID", 7, 1, "RW", 1, True, 0, 252),
    _r("BAUD_RATE", 8, 1, "RW", 1, True, 0, 7),               # 1 = 57600 bps, 3 = 1 Mbps
    _r("RETURN_DELAY_TIME", 9, 1, "RW", 250, True, 0, 254),   # 2 us per unit
    _r("DRIVE_MODE", 10, 1, "RW", 0, True),
    # 0 current, 1 velocity, 3 position, 4 extended position, 5 current-based position, 16 PWM
    _r("OPERATING_MODE", 11, 1, "RW", 3, True, 0, 16),
    _r("SECONDARY_ID", 12, 1, "RW", 255, True),
    _r("PROTOCOL_VERSION", 13, 1, "RW", 2, True, 1, 2),
    _r("HOMING_OFFSET", 20, 4, "RW", 0, True, -1044479, 1044479, True),
    _r("MOVING_THRESHOLD", 24, 4, "RW", 10, True, 0, 1023),
    _r("TEMPERATURE_LIMIT", 31, 1, "RW", 80, True, 0, 100),
    _r("MAX_VOLTAGE_LIMIT", 32, 2, "RW", 160, True, 95, 160),
    _r("MIN_VOLTAGE_LIMIT", 34, 2, "RW", 95, True, 95, 160),
    _r("PWM_LIMIT", 36, 2, "RW", 885, True, 0, 885),
    _r("CURRENT_LIMIT", 38, 2, "RW", 1941, True, 0, 1941),    # 3.36 mA per unit
    _r("ACCELERATION_LIMIT", 40, 4, "RW", 32767, True, 0, 32767),
    _r("VELOCITY_LIMIT", 44, 4, "RW", 435, True, 0, 1023),    # 0.229 rpm per unit
    _r("MAX_POSITION_LIMIT", 48, 4, "RW", 4095, True, 0, 4095),
    _r("MIN_POSITION_LIMIT", 52, 4, "RW", 0, True, 0, 4095),
    _r("SHUTDOWN", 63, 1, "RW", 52, True),
    # RAM area
    _r("TORQUE_ENABLE", 64, 1, "RW", 0, False, 0, 1),
    _r("LED", 65, 1, "RW", 0, False, 0, 1),
    _r("STATUS_RETURN_LEVEL", 68, 1, "RW", 2, False, 0, 2),
    _r("REGISTERED_INSTRUCTION", 69, 1, "R", 0, False),
    _r("HARDWARE_ERROR_STATUS", 70, 1, "R", 0, False),
    _r("VELOCITY_I_GAIN", 76, 2, "RW", 1920, False, 0, 16383),
    _r("VELOCITY_P_GAIN", 78, 2, "RW", 100, False, 0, 16383),
    _r("POSITION_D_GAIN", 80, 2, "RW", 0, False, 0, 16383),
    _r("POSITION_I_GAIN", 82, 2, "RW", 0, False, 0, 16383),
    _r("POSITION_P_GAIN", 84, 2, "RW", 850, False, 0, 16383),
    _r("FEEDFORWARD_2ND_GAIN", 88, 2, "RW", 0, False, 0, 16383),
    _r("FEEDFORWARD_1ST_GAIN", 90, 2, "RW", 0, False, 0, 16383),
    _r("BUS_WATCHDOG", 98, 1, "RW", 0, False, 0, 127),
    _r("GOAL_PWM", 100, 2, "RW", None, False, -885, 885, True),
    _r("GOAL_CURRENT", 102, 2, "RW", None, False, -1941, 1941, True),
    _r("GOAL_VELOCITY", 104, 4, "RW", None, False, -1023, 1023, True),
    _r("PROFILE_ACCELERATION", 108, 4, "RW", 0, False, 0, 32767),
    _r("PROFILE_VELOCITY", 112, 4, "RW", 0, False, 0, 32767),
    _r("GOAL_POSITION", 116, 4, "RW", None, False, 0, 4095),
    _r("REALTIME_TICK", 120, 2, "R", None, False),
    _r("MOVING", 122, 1, "R", 0, False),
    _r("MOVING_STATUS", 123, 1, "R", 0, False),
    _r("PRESENT_PWM", 124, 2, "R", None, False, -885, 885, True),
    _r("PRESENT_CURRENT", 126, 2, "R", None, False, -1941, 1941, True),
    _r("PRESENT_VELOCITY", 128, 4, "R", None, False, -(1 << 31), (1 << 31) - 1, True),
    _r("PRESENT_POSITION", 132, 4, "R", None, False, -(1 << 31), (1 << 31) - 1, True),
    _r("VELOCITY_TRAJECTORY", 136, 4, "R", None, False, -(1 << 31), (1 << 31) - 1, True),
    _r("POSITION_TRAJECTORY", 140, 4, "R", None, False, -(1 << 31), (1 << 31) - 1, True),
    _r("PRESENT_INPUT_VOLTAGE", 144, 2, "R", None, False),
    _r("PRESENT_TEMPERATURE", 146, 1, "R", None, False),
])

# MX-64 operating modes (register OPERATING_MODE)
MX_CURRENT_MODE, MX_VELOCITY_MODE, MX_POSITION_MODE = 0, 1, 3
MX_EXTENDED_POSITION_MODE, MX_CURRENT_BASED_POSITION_MODE, MX_PWM_MODE = 4, 5, 16

MODELS: Mapping[str, ControlTable] = MappingProxyType({t.model: t for t in (AX12A, MX64_P2)})
BY_MODEL_NUMBER: Mapping[int, ControlTable] = MappingProxyType({t.model_number: t for t in (AX12A, MX64_P2)})
