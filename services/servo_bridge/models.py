"""The servo models the bridge drives, as data: per model its protocol, control table, position units,
the registers one bus cycle reads and writes, and what its status error byte means.

  AX-12A      Protocol 1.0; position control only (the servo's own compliance loop). One cycle READs
              Present Position .. Present Temperature (8 bytes) from each servo in turn (1.0 has no
              sync read) and SYNC_WRITEs Goal Position + Moving Speed.
  MX-64(2.0)  Protocol 2.0; driven in current (torque) mode, operating mode 0, so the controller's
              torques reach the motors (the thesis's future work 3). One cycle is one SYNC_READ of
              Present Current .. Present Temperature (21 bytes) from every servo and one SYNC_WRITE of
              Goal Current.

The servo map (servo_map.py), the core and the bus loop (core.py) ask the model instead of naming
AX or MX registers, so each is written once for both.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType, ModuleType

from services.servo_bridge import protocol1 as p1
from services.servo_bridge import protocol2 as p2
from services.servo_bridge import units
from services.servo_bridge.tables import AX12A, MX64_P2, ControlTable


@dataclass(frozen=True, slots=True)
class ServoReading:
    """Raw registers of one servo, as read in one transaction."""

    position: int      # Present Position, counts
    speed: int         # Present Speed (AX, bit 10 = CW) or Present Velocity (MX, signed), raw
    load: int          # Present Load (AX, bit 10 = CW) or Present Current (MX, signed), raw


@dataclass(frozen=True, slots=True)
class Decoded:
    reading: ServoReading
    voltage_v: float
    temperature_c: float


@dataclass(frozen=True)
class ServoModel:
    name: str                     # the control table's model name, as the servo map's `model` says it
    table: ControlTable
    protocol: ModuleType          # protocol1 or protocol2
    max_count: int                # highest position count a servo map may name
    rad_per_count: float
    mirror_sums: tuple[int, ...]  # counts a mirrored pair's two goals add up to (the first is the default)
    stall_torque_nm: float
    read_first: str               # one cycle reads registers read_first .. read_last of every servo
    read_last: str
    modes: tuple[str, ...]        # operating modes the bridge drives this model in

    @property
    def read_span(self) -> tuple[int, int]:
        """(address, length) of the cycle's read."""
        return self.table.span(self.read_first, self.read_last)

    def goal_span(self, mode: str) -> tuple[int, int]:
        """(address, length) of the cycle's SYNC_WRITE in `mode`."""
        raise NotImplementedError

    def decode(self, params: bytes) -> Decoded:
        """The cycle read's data bytes to raw readings, volts and degrees C."""
        raise NotImplementedError

    def speed_to_rad_s(self, raw: int) -> float:
        raise NotImplementedError

    def effort_to_nm(self, raw: int) -> float:
        """The reading's `load` field as a torque at the horn, N m (AX: an estimate from the drive)."""
        raise NotImplementedError

    def error_names(self, error: int) -> list[str]:
        names: list[str] = self.protocol.error_names(error)
        return names

    def hardware_faults(self, error: int, hardware_status: int) -> list[str]:
        """Fault kinds (overload, overheating, input_voltage, ...) a status error byte (and, for 2.0,
        the Hardware Error Status register) reports: the servo is protecting itself."""
        raise NotImplementedError

    def needs_hardware_status(self, error: int) -> bool:
        """True when the error byte says a hardware error is latched but not which one (2.0's ALERT)."""
        return False

    def refusal(self, error: int) -> int:
        """The part of an error byte that means an instruction was refused (not a hardware alarm)."""
        raise NotImplementedError


@dataclass(frozen=True)
class AxModel(ServoModel):
    def goal_span(self, mode: str) -> tuple[int, int]:
        return self.table.span("GOAL_POSITION", "MOVING_SPEED")        # 30, 4

    def decode(self, params: bytes) -> Decoded:
        d = params
        return Decoded(ServoReading(d[0] | d[1] << 8, d[2] | d[3] << 8, d[4] | d[5] << 8),
                       units.ax_voltage_to_v(d[6]), float(d[7]))

    def speed_to_rad_s(self, raw: int) -> float:
        return units.ax_speed_to_rad_s(raw)

    def effort_to_nm(self, raw: int) -> float:
        return units.ax_load_to_nm(raw)

    def hardware_faults(self, error: int, hardware_status: int) -> list[str]:
        return [kind for bit, kind in _AX_FAULTS if error & bit]

    def refusal(self, error: int) -> int:
        return error & ~p1.HARDWARE_ERRORS


@dataclass(frozen=True)
class MxModel(ServoModel):
    def goal_span(self, mode: str) -> tuple[int, int]:
        reg = self.table["GOAL_CURRENT"]
        return reg.address, reg.size                                      # 102, 2

    def decode(self, params: bytes) -> Decoded:
        # Present Current (126, 2), Present Velocity (128, 4), Present Position (132, 4), the two
        # trajectory registers (136..143), Present Input Voltage (144, 2), Present Temperature (146)
        d = params
        return Decoded(ServoReading(int.from_bytes(d[6:10], "little", signed=True),
                                    int.from_bytes(d[2:6], "little", signed=True),
                                    int.from_bytes(d[0:2], "little", signed=True)),
                       units.mx_voltage_to_v(d[18] | d[19] << 8), float(d[20]))

    def speed_to_rad_s(self, raw: int) -> float:
        return units.mx_velocity_to_rad_s(raw)

    def effort_to_nm(self, raw: int) -> float:
        return units.mx_current_to_nm(raw)

    def hardware_faults(self, error: int, hardware_status: int) -> list[str]:
        if not error & p2.ALERT:
            return []
        kinds = [kind for bit, kind in _MX_FAULTS if hardware_status & bit]
        return kinds or ["alert"]     # latched, but the register that says which could not be read

    def needs_hardware_status(self, error: int) -> bool:
        return bool(error & p2.ALERT)

    def refusal(self, error: int) -> int:
        return error & 0x7F

    def current_limit_units(self, torque_limit: float) -> int:
        """Current Limit for a servo allowed `torque_limit` of its maximum (the register's top)."""
        return max(1, round(torque_limit * self.table["CURRENT_LIMIT"].top))


_AX_FAULTS = ((int(p1.ErrorBit.OVERLOAD), "overload"), (int(p1.ErrorBit.OVERHEATING), "overheating"),
              (int(p1.ErrorBit.INPUT_VOLTAGE), "input_voltage"))
_MX_FAULTS = ((int(p2.HardwareError.OVERLOAD), "overload"), (int(p2.HardwareError.OVERHEATING), "overheating"),
              (int(p2.HardwareError.INPUT_VOLTAGE), "input_voltage"),
              (int(p2.HardwareError.MOTOR_ENCODER), "motor_encoder"),
              (int(p2.HardwareError.ELECTRICAL_SHOCK), "electrical_shock"))

AX12A_MODEL = AxModel(AX12A.model, AX12A, p1, units.AX_MAX_COUNT, units.AX_RAD_PER_COUNT, (1023, 1024),
                      units.AX_STALL_TORQUE_NM, "PRESENT_POSITION", "PRESENT_TEMPERATURE", ("position",))
MX64_MODEL = MxModel(MX64_P2.model, MX64_P2, p2, units.MX_COUNTS_PER_REV - 1, units.MX_RAD_PER_COUNT, (4095, 4096),
                     units.MX_STALL_TORQUE_NM, "PRESENT_CURRENT", "PRESENT_TEMPERATURE", ("current",))

MODELS: Mapping[str, ServoModel] = MappingProxyType({m.name: m for m in (AX12A_MODEL, MX64_MODEL)})
