"""mason virtual-servos: a virtual chain of Dynamixel servos on a pseudo-terminal, speaking Protocol 1.0
(AX-12A) or 2.0 (MX-64) byte for byte, so the servo bridge opens it as it opens a USB2Dynamixel.

VirtualServo and VirtualMX64 (one servo each), VirtualChain (the bus, its wire timing and its
faults) are pure, time passed in; PtyServoChain puts the chain on a pty. The layers, the faults
typed on stdin and how replies are paced: docs/hardware.md (The virtual chain).
"""

from __future__ import annotations

import argparse
import ctypes
import heapq
import json
import math
import os
import select
import struct
import sys
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import NamedTuple

from services.servo_bridge import protocol1 as p1
from services.servo_bridge import protocol2 as p2
from services.servo_bridge import units
from services.servo_bridge.packets import BadBytes, Frame, PacketError, Reason, from_le
from services.servo_bridge.tables import AX12A, MX64_P2, MX_CURRENT_MODE, MX_POSITION_MODE, ControlTable, Register
from shared import service
from shared.config import ROOT

E = p1.ErrorBit
N2 = p2.ErrorNumber
HW = p2.HardwareError
BITS_PER_BYTE = 10          # start bit, 8 data bits, stop bit
BYTE_GAP_TIMEOUT_S = 0.1    # the e-Manual: a gap of more than 100 ms between bytes discards a packet


class _Memory:
    """A control table's bytes, addressed by register name."""

    table: ControlTable

    def _init_memory(self, table: ControlTable) -> None:
        self.table = table
        self.mem = bytearray(table.size)
        self._span = {n: (r.address, r.end) for n, r in table.registers.items()}   # name -> bytes, looked up often
        self._touched: dict[tuple[int, int], list[Register]] = {}

    def _factory_reset_memory(self) -> None:
        self.mem[:] = bytes(self.table.size)
        for r in self.table.registers.values():
            if r.initial is not None:
                self.mem[r.address:r.end] = (r.initial & ((1 << (8 * r.size)) - 1)).to_bytes(r.size, "little")

    def get(self, name: str) -> int:
        a, b = self._span[name]
        return int.from_bytes(self.mem[a:b], "little")

    def get_signed(self, name: str) -> int:
        a, b = self._span[name]
        return int.from_bytes(self.mem[a:b], "little", signed=True)

    def _set(self, name: str, value: int) -> None:
        a, b = self._span[name]
        self.mem[a:b] = (int(value) & ((1 << (8 * (b - a))) - 1)).to_bytes(b - a, "little")

    def _registers_in(self, address: int, end: int) -> list[Register]:
        """The registers a write of bytes address..end touches (cached: the same spans come every cycle)."""
        key = (address, end)
        regs = self._touched.get(key)
        if regs is None:
            regs = self._touched[key] = [r for r in self.table.registers.values()
                                         if r.address < end and address < r.end]
        return regs

    @property
    def id(self) -> int:
        return self.mem[self._span["ID"][0]]

    @property
    def return_delay_s(self) -> float:
        return self.mem[self._span["RETURN_DELAY_TIME"][0]] * 2e-6


@dataclass
class ServoPhysics:
    """How a virtual AX-12A moves and heats. Estimates, not a model of a particular unit."""

    time_constant_s: float = 0.03        # first-order approach to the goal below the speed limit
    overload_after_s: float = 0.5        # load saturated at the torque limit this long -> OVERLOAD
    free_load_per_speed: float = 0.15    # load fraction needed to move at the no-load speed, unloaded
    ambient_c: float = 30.0
    thermal_time_constant_s: float = 300.0
    heating_c_per_s_at_stall: float = 0.2


_AX = {n: r.address for n, r in AX12A.registers.items()}
_AX_PRESENT = struct.Struct("<HHHBB")     # Present Position, Speed, Load, Voltage, Temperature (36..43)


def _u16(mem: bytearray, a: int) -> int:
    return mem[a] | mem[a + 1] << 8


class VirtualServo(_Memory):
    """One AX-12A: control table, instruction handling and motion. No I/O; time is passed in."""

    protocol: ModuleType = p1
    max_step_s = 0.005                   # motion is integrated in steps no longer than this

    def __init__(self, ident: int, position: int = 512, *, table: ControlTable = AX12A,
                 physics: ServoPhysics | None = None, voltage_v: float = 12.0):
        self._init_memory(table)
        self.physics = physics or ServoPhysics()
        self._factory_reset()
        self._set("ID", ident)
        self.position = float(position)          # counts, continuous; the register holds it rounded
        self.velocity = 0.0                      # counts/s
        self.load = 0.0                          # signed fraction of the maximum torque
        self.temperature_c = self.physics.ambient_c
        self.voltage_v = voltage_v
        self.blocked = False                     # fault: the horn cannot move
        self.overload_latched = False
        self._saturated_s = 0.0
        self._registered: tuple[int, bytes] | None = None
        self._set("GOAL_POSITION", position)
        self._publish()

    # --- registers -------------------------------------------------------------------------------
    def _factory_reset(self) -> None:
        self._factory_reset_memory()
        self._set("FIRMWARE_VERSION", 24)
        self._set("MOVING_SPEED", 0)

    def errors(self) -> int:
        """The error conditions that persist between packets (the per-packet ones are added by handle)."""
        err = 0
        mem = self.mem
        if not mem[_AX["MIN_VOLTAGE_LIMIT"]] <= mem[_AX["PRESENT_VOLTAGE"]] <= mem[_AX["MAX_VOLTAGE_LIMIT"]]:
            err |= E.INPUT_VOLTAGE
        if self.temperature_c > mem[_AX["TEMPERATURE_LIMIT"]]:
            err |= E.OVERHEATING
        if self.overload_latched:
            err |= E.OVERLOAD
        return int(err)

    def _write(self, address: int, data: bytes) -> int:
        """Apply a WRITE; returns the error bits it raises. A write with any bad value changes nothing."""
        end = address + len(data)
        if not data or end > self.table.size:
            return int(E.RANGE)
        new = bytearray(self.mem)
        new[address:end] = data
        touched = self._registers_in(address, end)
        err = 0
        locked = self.mem[_AX["LOCK"]] == 1
        for r in touched:
            if r.access != "RW" or (locked and r.eeprom):
                return int(E.RANGE)
            value = int.from_bytes(new[r.address:r.end], "little")
            if not r.minimum <= value <= r.top:
                return int(E.RANGE)
        goal = self.table["GOAL_POSITION"]
        if any(r is goal for r in touched):
            value = int.from_bytes(new[goal.address:goal.end], "little")
            lo, hi = _u16(self.mem, _AX["CW_ANGLE_LIMIT"]), _u16(self.mem, _AX["CCW_ANGLE_LIMIT"])
            if (lo or hi) and not lo <= value <= hi:
                err |= E.ANGLE_LIMIT       # the servo keeps inside its limits: clamp, and say so
                new[goal.address:goal.end] = min(max(value, lo), hi).to_bytes(2, "little")
        self.mem[:] = new
        if any(r.name == "TORQUE_LIMIT" for r in touched):
            self.overload_latched = False  # rewriting Torque Limit is how an AX recovers from overload
        if (any(r.name == "TORQUE_ENABLE" for r in touched) and self.get("TORQUE_ENABLE")
                and self.errors() & self.get("SHUTDOWN")):
            self._set("TORQUE_ENABLE", 0)  # still in an alarm that shuts the torque down
        return int(err)

    # --- instructions ----------------------------------------------------------------------------
    def handle(self, frame: Frame) -> bytes | None:
        """Process an instruction frame addressed to this servo (or broadcast); the status packet to
        send back, or None when the servo stays quiet (broadcast, status return level)."""
        inst, params = frame.code, frame.params
        broadcast = frame.id == p1.BROADCAST_ID
        err = 0
        data = b""
        if inst == p1.Instruction.PING:
            pass
        elif inst == p1.Instruction.READ:
            if len(params) != 2:
                err = int(E.INSTRUCTION)
            else:
                addr, n = params
                if n == 0 or addr + n > self.table.size:
                    err = int(E.RANGE)
                else:
                    data = bytes(self.mem[addr:addr + n])
        elif inst == p1.Instruction.WRITE:
            err = self._write(params[0], params[1:]) if len(params) >= 2 else int(E.INSTRUCTION)
        elif inst == p1.Instruction.REG_WRITE:
            if len(params) < 2:
                err = int(E.INSTRUCTION)
            else:
                self._registered = (params[0], bytes(params[1:]))
                self._set("REGISTERED", 1)
        elif inst == p1.Instruction.ACTION:
            if self._registered is None:
                err = int(E.INSTRUCTION)
            else:
                err = self._write(*self._registered)
                self._registered = None
                self._set("REGISTERED", 0)
        elif inst == p1.Instruction.RESET:
            self._factory_reset()
        elif inst == p1.Instruction.SYNC_WRITE and broadcast:
            try:
                address, _, by_id = p1.parse_sync_write(params)
            except ValueError:
                return None
            if self.id in by_id:
                self._write(address, by_id[self.id])
            return None
        else:
            err = int(E.INSTRUCTION)
        if broadcast:
            return None
        level = self.mem[_AX["STATUS_RETURN_LEVEL"]]
        if inst != p1.Instruction.PING and (level == 0 or (level == 1 and inst != p1.Instruction.READ)):
            return None
        return p1.status_packet(self.id, err | self.errors(), data)

    def checksum_error_reply(self) -> bytes | None:
        """Answer to a packet addressed to this servo whose checksum was wrong."""
        if self.mem[_AX["STATUS_RETURN_LEVEL"]] == 0:
            return None
        return p1.status_packet(self.id, int(E.CHECKSUM) | self.errors())

    # --- motion ----------------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance motion, load and temperature by dt_s."""
        ph = self.physics
        mem = self.mem
        if self.errors() & mem[_AX["SHUTDOWN"]]:
            mem[_AX["TORQUE_ENABLE"]] = 0       # alarm shutdown: the servo lets go by itself
        torque_frac = min(_u16(mem, _AX["TORQUE_LIMIT"]), _u16(mem, _AX["MAX_TORQUE"])) / units.AX_MAX_COUNT
        wheel_mode = not (_u16(mem, _AX["CW_ANGLE_LIMIT"]) or _u16(mem, _AX["CCW_ANGLE_LIMIT"]))
        if mem[_AX["TORQUE_ENABLE"]] and not wheel_mode and torque_frac > 0:
            goal = float(_u16(mem, _AX["GOAL_POSITION"]))
            vmax = units.ax_moving_speed_to_rad_s(_u16(mem, _AX["MOVING_SPEED"])) / units.AX_RAD_PER_COUNT
            error = goal - self.position
            if self.blocked:
                self.velocity = 0.0
                slope = max(1, mem[_AX["CCW_COMPLIANCE_SLOPE" if error > 0 else "CW_COMPLIANCE_SLOPE"]])
                self.load = max(-1.0, min(1.0, error / slope)) * torque_frac
            else:
                # first order toward the goal, slew-limited by the moving speed
                target = goal + (self.position - goal) * math.exp(-dt_s / ph.time_constant_s)
                step = max(-vmax * dt_s, min(vmax * dt_s, target - self.position))
                new = min(max(self.position + step, 0.0), float(units.AX_MAX_COUNT))
                self.velocity = (new - self.position) / dt_s if dt_s > 0 else 0.0
                self.position = new
                vfree = units.AX_NO_LOAD_SPEED_RAD_S / units.AX_RAD_PER_COUNT
                self.load = max(-torque_frac, min(torque_frac, ph.free_load_per_speed * self.velocity / vfree))
            if abs(self.load) >= 0.98 * torque_frac:
                self._saturated_s += dt_s
                if self._saturated_s >= ph.overload_after_s:
                    self.overload_latched = True
            else:
                self._saturated_s = 0.0
        else:
            self.velocity, self.load, self._saturated_s = 0.0, 0.0, 0.0
        self.temperature_c += dt_s * ((ph.ambient_c - self.temperature_c) / ph.thermal_time_constant_s
                                      + ph.heating_c_per_s_at_stall * self.load ** 2)
        self._publish()

    def _publish(self) -> None:
        mem = self.mem
        _AX_PRESENT.pack_into(mem, _AX["PRESENT_POSITION"], round(self.position),
                              units.rad_s_to_ax_speed(self.velocity * units.AX_RAD_PER_COUNT),
                              units.fraction_to_ax_load(self.load),
                              max(0, min(255, round(self.voltage_v * 10))),
                              max(0, min(255, round(self.temperature_c))))
        mem[_AX["MOVING"]] = int(abs(_u16(mem, _AX["GOAL_POSITION"]) - self.position) > 1.0
                                 and mem[_AX["TORQUE_ENABLE"]] != 0)


# --- MX-64 (Protocol 2.0) ---------------------------------------------------------------------------

@dataclass
class MxPhysics:
    """How a virtual MX-64 turns under its motor current. The motor figures are the MX-64's e-Manual
    ratings at 12 V (stall torque 6.0 N m at 4.1 A, no-load speed 63 rpm); inertia, friction and
    heating are estimates, not a model of a particular unit."""

    inertia_kg_m2: float = 0.005          # at the horn: the rotor through the 200:1 gearbox and what it carries
    viscous_nm_s_per_rad: float = 0.02    # gearbox and bearing drag
    rated_voltage_v: float = 12.0
    stall_current_a: float = 4.1          # at the rated voltage: sets the winding resistance V / I
    no_load_speed_rad_s: float = 63.0 * units.RPM   # at the rated voltage: sets the back-EMF constant V / w
    position_kp_a_per_rad: float = 5.0    # operating mode 3: a PD in current (not ROBOTIS's PID, a stand-in)
    position_kd_a_s_per_rad: float = 0.15
    overload_after_s: float = 1.0         # current at its limit with the horn stalled this long -> OVERLOAD
    ambient_c: float = 30.0
    thermal_time_constant_s: float = 300.0
    heating_c_per_s_at_stall: float = 0.5

    @property
    def resistance_ohm(self) -> float:
        return self.rated_voltage_v / self.stall_current_a

    @property
    def back_emf_v_s_per_rad(self) -> float:
        return self.rated_voltage_v / self.no_load_speed_rad_s


_MX = {n: r.address for n, r in MX64_P2.registers.items()}
_MX_PRESENT = struct.Struct("<hhiiiiHB")   # PWM, Current, Velocity, Position, two trajectories, Voltage, Temperature
_MX_MODES = (MX_CURRENT_MODE, MX_POSITION_MODE)


def _s16(mem: bytearray, a: int) -> int:
    v = mem[a] | mem[a + 1] << 8
    return v - 0x10000 if v & 0x8000 else v


def _s32(mem: bytearray, a: int) -> int:
    return int.from_bytes(mem[a:a + 4], "little", signed=True)


class VirtualMX64(_Memory):
    """One MX-64 on Protocol 2.0: control table, instructions, and a motor model in operating modes
    0 (current: Goal Current drives the motor) and 3 (position). No I/O; time is passed in.

    Like the real servo, a hardware error (overheating, overload, input voltage) is latched in
    Hardware Error Status, raises the ALERT bit of every status packet, switches the torque off when
    Shutdown says so, and is cleared only by a REBOOT."""

    protocol: ModuleType = p2
    max_step_s = 0.001

    def __init__(self, ident: int, position: int = 2048, *, physics: MxPhysics | None = None,
                 voltage_v: float = 12.0):
        self._init_memory(MX64_P2)
        self.physics = physics or MxPhysics()
        self._factory_reset()
        self._set("ID", ident)
        self.position = float(position)          # counts, continuous (multi-turn)
        self.velocity_rad_s = 0.0
        self.current_a = 0.0
        self.temperature_c = self.physics.ambient_c
        self.voltage_v = voltage_v
        self.blocked = False                     # fault: the horn cannot move
        self.external_torque_nm = 0.0            # a push on the horn (gravity, a hand): for tests
        self._stalled_s = 0.0
        self._tick_s = 0.0
        self._registered: tuple[int, bytes] | None = None
        self._set("GOAL_POSITION", position % units.MX_COUNTS_PER_REV)
        self._publish()

    def _factory_reset(self) -> None:
        self._factory_reset_memory()
        self._set("FIRMWARE_VERSION", 45)

    def errors(self) -> int:
        """The ALERT bit while a hardware error is latched (the error number is per packet)."""
        return p2.ALERT if self.mem[_MX["HARDWARE_ERROR_STATUS"]] else 0

    def _latch(self, bit: int) -> None:
        self.mem[_MX["HARDWARE_ERROR_STATUS"]] |= int(bit)

    def _write(self, address: int, data: bytes) -> int:
        """Apply a WRITE; returns the error number (0: done). A write with any bad value changes nothing."""
        end = address + len(data)
        if not data or end > self.table.size:
            return int(N2.ACCESS)
        touched = self._registers_in(address, end)
        if not touched:
            return int(N2.ACCESS)
        new = bytearray(self.mem)
        new[address:end] = data
        torque_on = self.mem[_MX["TORQUE_ENABLE"]] != 0
        for r in touched:
            if r.address < address or r.end > end:
                return int(N2.DATA_LENGTH)       # part of a register: the e-Manual's data length error
            if r.access != "RW" or (r.eeprom and torque_on):
                return int(N2.ACCESS)            # read-only, or EEPROM while the torque is on
            value = int.from_bytes(new[r.address:r.end], "little", signed=r.signed)
            if not r.minimum <= value <= r.top:
                return int(N2.DATA_RANGE)
            if r.name == "OPERATING_MODE" and value not in _MX_MODES:
                return int(N2.RESULT_FAIL)       # this virtual servo models modes 0 and 3 only
            if r.name == "GOAL_CURRENT" and abs(value) > _u16(new, _MX["CURRENT_LIMIT"]):
                return int(N2.DATA_LIMIT)
            if r.name == "GOAL_POSITION" and not (int.from_bytes(new[52:56], "little") <= value
                                                  <= int.from_bytes(new[48:52], "little")):
                return int(N2.DATA_LIMIT)
        self.mem[:] = new
        if self.mem[_MX["TORQUE_ENABLE"]] and self.mem[_MX["HARDWARE_ERROR_STATUS"]] & self.mem[_MX["SHUTDOWN"]]:
            self.mem[_MX["TORQUE_ENABLE"]] = 0   # still in an alarm that shuts the torque down
        return 0

    def _read(self, address: int, n: int) -> tuple[int, bytes]:
        if n == 0 or address + n > self.table.size:
            return int(N2.ACCESS), b""
        return 0, bytes(self.mem[address:address + n])

    def handle(self, frame: Frame) -> bytes | None:
        """Process an instruction frame addressed to this servo (or broadcast); the status packet to
        send back, or None when the servo stays quiet (broadcast, status return level)."""
        inst, params = frame.code, frame.params
        broadcast = frame.id == p2.BROADCAST_ID
        err, data = 0, b""
        reads = (p2.Instruction.READ, p2.Instruction.SYNC_READ, p2.Instruction.BULK_READ)
        try:
            if inst == p2.Instruction.STATUS:
                return None                      # another servo's reply on the shared bus
            elif inst == p2.Instruction.PING:
                data = bytes(self.mem[0:2]) + bytes((self.mem[_MX["FIRMWARE_VERSION"]],))
            elif inst == p2.Instruction.READ:
                err, data = self._read(*p2.parse_read(params))
            elif inst == p2.Instruction.WRITE:
                err = self._write(from_le(params[:2]), params[2:]) if len(params) >= 3 else int(N2.DATA_LENGTH)
            elif inst == p2.Instruction.REG_WRITE:
                if len(params) < 3:
                    err = int(N2.DATA_LENGTH)
                else:
                    self._registered = (from_le(params[:2]), bytes(params[2:]))
                    self._set("REGISTERED_INSTRUCTION", 1)
            elif inst == p2.Instruction.ACTION:
                if self._registered is None:
                    err = int(N2.INSTRUCTION)
                else:
                    err = self._write(*self._registered)
                    self._registered = None
                    self._set("REGISTERED_INSTRUCTION", 0)
            elif inst == p2.Instruction.REBOOT:
                # clears the latched hardware errors; the torque is off after a reboot
                self.mem[_MX["HARDWARE_ERROR_STATUS"]] = 0
                self.mem[_MX["TORQUE_ENABLE"]] = 0
                self._stalled_s = 0.0
            elif inst == p2.Instruction.FACTORY_RESET:
                ident = self.id
                self._factory_reset()
                self._set("ID", ident)           # option 0x02 keeps the ID; this stand-in always does
            elif inst == p2.Instruction.SYNC_READ and broadcast:
                address, n, ids = p2.parse_sync_read(params)
                if self.id not in ids:
                    return None
                err, data = self._read(address, n)
            elif inst == p2.Instruction.BULK_READ and broadcast:
                mine = [(a, n) for i, a, n in p2.parse_bulk_read(params) if i == self.id]
                if not mine:
                    return None
                err, data = self._read(*mine[0])
            elif inst == p2.Instruction.SYNC_WRITE and broadcast:
                address, _, by_id = p2.parse_sync_write(params)
                if self.id in by_id:
                    self._write(address, by_id[self.id])
                return None
            elif inst == p2.Instruction.BULK_WRITE and broadcast:
                for i, address, block in p2.parse_bulk_write(params):
                    if i == self.id:
                        self._write(address, block)
                return None
            else:
                err = int(N2.INSTRUCTION)
        except PacketError:
            if broadcast and inst not in reads:
                return None
            err = int(N2.DATA_LENGTH)
        if broadcast and inst not in (p2.Instruction.SYNC_READ, p2.Instruction.BULK_READ, p2.Instruction.PING):
            return None
        level = self.mem[_MX["STATUS_RETURN_LEVEL"]]
        if inst != p2.Instruction.PING and (level == 0 or (level == 1 and inst not in reads)):
            return None
        return p2.status_packet(self.id, err | self.errors(), bytes(data))

    def checksum_error_reply(self) -> bytes | None:
        """Answer to a packet addressed to this servo whose CRC was wrong."""
        if self.mem[_MX["STATUS_RETURN_LEVEL"]] == 0:
            return None
        return p2.status_packet(self.id, int(N2.CRC) | self.errors())

    # --- motion ----------------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance the motor, the horn and the temperature by dt_s."""
        ph = self.physics
        mem = self.mem
        if not _u16(mem, _MX["MIN_VOLTAGE_LIMIT"]) <= self.voltage_v * 10 <= _u16(mem, _MX["MAX_VOLTAGE_LIMIT"]):
            self._latch(HW.INPUT_VOLTAGE)
        if self.temperature_c > mem[_MX["TEMPERATURE_LIMIT"]]:
            self._latch(HW.OVERHEATING)
        if mem[_MX["HARDWARE_ERROR_STATUS"]] & mem[_MX["SHUTDOWN"]]:
            mem[_MX["TORQUE_ENABLE"]] = 0       # alarm shutdown: the servo lets go by itself
        w = self.velocity_rad_s
        i = 0.0
        if mem[_MX["TORQUE_ENABLE"]]:
            if mem[_MX["OPERATING_MODE"]] == MX_CURRENT_MODE:
                i_goal = _s16(mem, _MX["GOAL_CURRENT"]) * units.MX_CURRENT_UNIT_A
            else:
                e_rad = (_s32(mem, _MX["GOAL_POSITION"]) - self.position) * units.MX_RAD_PER_COUNT
                i_goal = ph.position_kp_a_per_rad * e_rad - ph.position_kd_a_s_per_rad * w
            lim = _u16(mem, _MX["CURRENT_LIMIT"]) * units.MX_CURRENT_UNIT_A
            # the drive cannot push more current through the winding than the supply can against
            # the back-EMF: at speed the available torque falls, to 0 at the no-load speed
            r, ke = ph.resistance_ohm, ph.back_emf_v_s_per_rad
            hi = min(lim, (self.voltage_v - ke * w) / r)
            lo = max(-lim, -(self.voltage_v + ke * w) / r)
            i = min(max(i_goal, lo), hi)
            limit_now = hi if i_goal > 0 else -lo
            if abs(i) >= 0.95 * max(limit_now, 1e-9) and abs(w) < 0.1:
                self._stalled_s += dt_s
                if self._stalled_s >= ph.overload_after_s:
                    self._latch(HW.OVERLOAD)
            else:
                self._stalled_s = 0.0
        else:
            self._stalled_s = 0.0
        tau = units.MX_TORQUE_CONSTANT_NM_PER_A * i + self.external_torque_nm - ph.viscous_nm_s_per_rad * w
        if self.blocked:
            w = 0.0
        else:
            w += tau / ph.inertia_kg_m2 * dt_s        # semi-implicit Euler: speed first, then position
            self.position += w * dt_s / units.MX_RAD_PER_COUNT
        self.velocity_rad_s, self.current_a = w, i
        self.temperature_c += dt_s * ((ph.ambient_c - self.temperature_c) / ph.thermal_time_constant_s
                                      + ph.heating_c_per_s_at_stall * (i / ph.stall_current_a) ** 2)
        self._tick_s += dt_s
        self._publish()

    def _publish(self) -> None:
        mem = self.mem
        ph = self.physics
        pwm = ((self.current_a * ph.resistance_ohm + ph.back_emf_v_s_per_rad * self.velocity_rad_s)
               / max(self.voltage_v, 1e-3))
        _MX_PRESENT.pack_into(mem, _MX["PRESENT_PWM"], max(-885, min(885, round(pwm * 885))),
                              round(self.current_a / units.MX_CURRENT_UNIT_A),
                              round(self.velocity_rad_s / units.MX_VELOCITY_UNIT_RAD_S),
                              round(self.position), 0, 0,
                              max(0, min(0xFFFF, round(self.voltage_v * 10))),
                              max(0, min(255, round(self.temperature_c))))
        moving_units = abs(self.velocity_rad_s) / units.MX_VELOCITY_UNIT_RAD_S
        mem[_MX["MOVING"]] = int(moving_units > int.from_bytes(mem[24:28], "little"))
        struct.pack_into("<H", mem, _MX["REALTIME_TICK"], int(self._tick_s * 1e3) % 32768)


AnyServo = VirtualServo | VirtualMX64


# --- the chain --------------------------------------------------------------------------------------

class Received(NamedTuple):
    """A packet the chain received, with the time its last byte arrived."""

    t_s: float
    id: int
    instruction: int
    params: bytes
    raw: bytes


@dataclass(frozen=True)
class Rejected:
    t_s: float
    reason: Reason
    detail: str
    data: bytes


@dataclass
class ServoFaults:
    corrupt_replies: int = 0     # the next N replies go out with a wrong checksum
    drop_replies: int = 0        # the next N replies are not sent
    silent: bool = False         # the servo neither answers nor acts (power or cable lost to it)


@dataclass(order=True)
class Reply:
    due_s: float                 # when its last byte has crossed the wire
    data: bytes = field(compare=False)
    servo_id: int = field(compare=False)


class VirtualChain:
    """A bus of virtual servos, all of one protocol. `feed(bytes, t)` returns the replies with the
    time they are due. A SYNC_READ or BULK_READ is answered servo after servo in the order the packet
    lists them; a silent servo's turn is skipped (a simplification: a real chain waits out its slot)."""

    def __init__(self, servos: Iterable[AnyServo], *, baud: int = 1_000_000, wire_timing: bool = True,
                 max_records: int = 200_000):
        self.servos: dict[int, AnyServo] = {}
        for s in servos:
            if s.id in self.servos:
                raise ValueError(f"two virtual servos with ID {s.id}")
            self.servos[s.id] = s
        protocols = {s.protocol for s in self.servos.values()}
        if len(protocols) > 1:
            raise ValueError("a chain speaks one protocol: AX-12A (1.0) and MX-64 (2.0) servos cannot share it here")
        self.proto: ModuleType = protocols.pop() if protocols else p1
        self.faults: dict[int, ServoFaults] = {i: ServoFaults() for i in self.servos}
        self.baud = baud
        self.wire_timing = wire_timing
        self.byte_time_s = BITS_PER_BYTE / baud
        self.parser = self.proto.Parser()
        self._id_at = 2 if self.proto is p1 else 4          # where a packet's ID byte sits
        self.received: deque[Received] = deque(maxlen=max_records)
        self.rejected: deque[Rejected] = deque(maxlen=max_records)
        self._wire_s = -math.inf         # when the wire is next free
        self._last_rx_s = -math.inf
        self._servo_t: dict[int, float] = {}   # how far each servo's motion has been computed
        self._full_advance_s = -math.inf

    # --- time ------------------------------------------------------------------------------------
    def _advance_servo(self, s: AnyServo, t_s: float) -> None:
        # Motion is computed lazily, when a packet reaches the servo: its replies and its registers
        # are then exactly what continuous motion would give, at a fraction of the cost.
        ident = s.id
        last = self._servo_t.get(ident)
        if last is not None and t_s <= last:
            return
        self._servo_t[ident] = t_s
        if last is None or self.faults[ident].silent:
            return
        dt = t_s - last
        n = max(1, math.ceil(dt / s.max_step_s))
        h = dt / n
        for _ in range(n):
            s.step(h)

    def advance(self, t_s: float) -> None:
        """Move every servo forward to time t_s (in steps of at most its max_step_s)."""
        for s in self.servos.values():
            self._advance_servo(s, t_s)

    def tick(self, t_s: float) -> None:
        """Let time pass with no bytes: an unfinished packet older than 100 ms is discarded, and
        servos nobody talks to still move and cool (every 50 ms is plenty for that)."""
        if t_s - self._full_advance_s > 0.05:
            self.advance(t_s)
            self._full_advance_s = t_s
        if self.parser.pending and t_s - self._last_rx_s > BYTE_GAP_TIMEOUT_S:
            for bad in self.parser.flush():
                self.rejected.append(Rejected(t_s, bad.reason, bad.detail, bad.data))

    # --- bytes -----------------------------------------------------------------------------------
    def _targets(self, ev: Frame) -> list[AnyServo]:
        if ev.id != self.proto.BROADCAST_ID:
            s = self.servos.get(ev.id)
            return [s] if s is not None else []
        if self.proto is p2 and ev.code in (p2.Instruction.SYNC_READ, p2.Instruction.BULK_READ):
            try:   # the servos answer in the order the packet lists them
                ids = (p2.parse_sync_read(ev.params)[2] if ev.code == p2.Instruction.SYNC_READ
                       else [i for i, _, _ in p2.parse_bulk_read(ev.params)])
            except PacketError as exc:
                self.rejected.append(Rejected(self._wire_s, Reason.MALFORMED, str(exc), ev.raw))
                return []
            return [self.servos[i] for i in ids if i in self.servos]
        if self.proto is p2 and ev.code == p2.Instruction.PING:
            return [self.servos[i] for i in sorted(self.servos)]     # every servo answers, lowest ID first
        return list(self.servos.values())

    def feed(self, data: bytes, t_s: float) -> list[Reply]:
        self.tick(t_s)
        self._last_rx_s = t_s
        # the bytes cannot have arrived faster than the wire carries them
        cursor = max(self._wire_s, t_s) if self.wire_timing else t_s
        replies: list[Reply] = []
        for ev in self.parser.feed(data):
            raw = ev.raw if isinstance(ev, Frame) else ev.data
            if self.wire_timing:
                cursor += len(raw) * self.byte_time_s
            if isinstance(ev, BadBytes):
                self.rejected.append(Rejected(cursor, ev.reason, ev.detail, ev.data))
                at = self._id_at
                target = (self.servos.get(ev.data[at]) if ev.reason in (Reason.CHECKSUM, Reason.CRC)
                          and len(ev.data) > at else None)
                if target is not None:
                    self._advance_servo(target, cursor)
                reply = target.checksum_error_reply() if target and not self.faults[target.id].silent else None
                if target and reply:
                    cursor = self._schedule(target, reply, cursor, replies)
                continue
            self.received.append(Received(cursor, ev.id, ev.code, ev.params, ev.raw))
            for s in self._targets(ev):
                if self.faults[s.id].silent:
                    continue
                self._advance_servo(s, cursor)
                old_id = s.id
                reply = s.handle(ev)
                if s.id != old_id and s.id in self.servos:
                    # two servos with one ID would answer together and garble the bus; this chain
                    # keeps them apart and says so instead
                    self.rejected.append(Rejected(cursor, Reason.MALFORMED,
                                                  f"ID {old_id} was told to become ID {s.id}, which another servo "
                                                  "has; it keeps its old ID", ev.raw))
                    s._set("ID", old_id)
                elif s.id != old_id:     # a WRITE to the ID register (or a RESET) moves the servo
                    self.servos[s.id] = self.servos.pop(old_id)
                    self.faults[s.id] = self.faults.pop(old_id)
                    self._servo_t[s.id] = self._servo_t.pop(old_id)
                if reply is not None:
                    cursor = self._schedule(s, reply, cursor, replies)
        self._wire_s = cursor
        return replies

    def _schedule(self, servo: AnyServo, reply: bytes, cursor: float, out: list[Reply]) -> float:
        f = self.faults[servo.id]
        if f.drop_replies > 0:
            f.drop_replies -= 1
            return cursor
        if f.corrupt_replies > 0:
            f.corrupt_replies -= 1
            reply = reply[:-1] + bytes(((reply[-1] ^ 0x5A),))
        due = cursor
        if self.wire_timing:
            due += servo.return_delay_s + len(reply) * self.byte_time_s
        out.append(Reply(due, reply, servo.id))
        return due

    # --- fault injection -------------------------------------------------------------------------
    def _servo(self, ident: int) -> AnyServo:
        if ident not in self.servos:
            raise KeyError(f"no virtual servo with ID {ident}; the chain has {sorted(self.servos)}")
        return self.servos[ident]

    def corrupt_replies(self, ident: int, count: int = 1) -> None:
        self._servo(ident)
        self.faults[ident].corrupt_replies += count

    def drop_replies(self, ident: int, count: int = 1) -> None:
        self._servo(ident)
        self.faults[ident].drop_replies += count

    def set_silent(self, ident: int, silent: bool = True) -> None:
        self._servo(ident)
        self.faults[ident].silent = silent

    def overheat(self, ident: int, temperature_c: float = 85.0) -> None:
        self._servo(ident).temperature_c = temperature_c

    def cool(self, ident: int) -> None:
        s = self._servo(ident)
        s.temperature_c = s.physics.ambient_c

    def block(self, ident: int, blocked: bool = True) -> None:
        self._servo(ident).blocked = blocked

    def set_voltage(self, ident: int, voltage_v: float) -> None:
        self._servo(ident).voltage_v = voltage_v

    def push(self, ident: int, torque_nm: float) -> None:
        """An external torque on the horn, N m, until pushed again (MX-64 only: the AX-12A model has
        no torque balance to put it in)."""
        s = self._servo(ident)
        if not isinstance(s, VirtualMX64):
            raise ValueError(f"servo ID {ident} is a virtual AX-12A, whose model has no external torque")
        s.external_torque_nm = torque_nm

    # --- records ---------------------------------------------------------------------------------
    def written(self, name: str) -> list[tuple[float, int, int]]:
        """(time, servo ID, value) for every write of register `name` (WRITE or SYNC_WRITE), in order."""
        table = next(iter(self.servos.values())).table if self.servos else AX12A
        reg = table[name]
        addr, size = reg.address, reg.size
        proto = self.proto
        addr_bytes = 1 if proto is p1 else 2
        out: list[tuple[float, int, int]] = []
        for r in list(self.received):
            if r.instruction == proto.Instruction.SYNC_WRITE:
                try:
                    a, n, by_id = proto.parse_sync_write(r.params)
                except ValueError:
                    continue
                if a <= addr and addr + size <= a + n:
                    out.extend((r.t_s, i, reg.decode(d[addr - a:addr - a + size])) for i, d in by_id.items())
            elif r.instruction == proto.Instruction.WRITE and len(r.params) > addr_bytes:
                a, d = int.from_bytes(r.params[:addr_bytes], "little"), r.params[addr_bytes:]
                if a <= addr and addr + size <= a + len(d):
                    out.append((r.t_s, r.id, reg.decode(d[addr - a:addr - a + size])))
        return out

    def goals(self) -> list[tuple[float, int, int]]:
        """(time, servo ID, Goal Position) for every goal written (WRITE or SYNC_WRITE), in order."""
        return self.written("GOAL_POSITION")

    def currents(self) -> list[tuple[float, int, int]]:
        """(time, servo ID, Goal Current) for every goal current written (MX-64 chains)."""
        return self.written("GOAL_CURRENT")


def chain_from_servo_map(path: str | Path, **kw: object) -> VirtualChain:
    """Virtual servos of the servo map's model with its IDs, each at its joint's zero (pairs mirrored)."""
    from services.servo_bridge import servo_map

    smap = servo_map.load(path)
    make: Callable[[int, int], AnyServo] = VirtualMX64 if smap.protocol == 2 else VirtualServo
    servos = []
    for jm in smap.joints:
        c = round(jm.offset_counts)
        servos.append(make(jm.primary.id, c))
        if jm.mirror is not None:
            servos.append(make(jm.mirror.id, smap.mirror_sum - c))
    return VirtualChain(servos, **kw)  # type: ignore[arg-type]


# --- on a pty ---------------------------------------------------------------------------------------

PR_SET_TIMERSLACK = 29
# How long before a reply is due the chain stops sleeping and busy-waits: a core gone idle is slow to
# wake, but at real-time priority a busy-wait keeps a bridge sharing the core off it (docs/hardware.md,
# The virtual chain, has the figures).
SPIN_US = 300.0
REALTIME_SPIN_US = 20.0


def _tight_timer_slack(slack_ns: int = 1000) -> bool:
    """Ask Linux to wake this thread within `slack_ns` of its sleep deadlines (the default slack is
    50 us, a quarter of a 1 Mbps reply); True if it agreed. Other systems keep their default."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_TIMERSLACK, slack_ns, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


class PtyServoChain:
    """A VirtualChain served on a pseudo-terminal by a background thread.

    `path` is a symlink to the pty's slave device, stable across unplug()/replug() the way a udev
    by-id link is; the bridge opens it with pyserial. Touch the chain only inside `with self.lock`.
    A reply is written when it is due: the thread sleeps in select() to `spin_s` before that (with
    its timer slack cut to 1 us) and busy-waits the rest, so a reply leaves within microseconds of
    its wire time; `late_s` keeps how late each one really left, `turnaround_s` how long the line
    was idle from a reply leaving to the master's next bytes being read (the software round trip:
    the pty both ways, the master's own work and the wake-ups).
    """

    def __init__(self, chain: VirtualChain, link: str | Path, *, spin_s: float = SPIN_US * 1e-6):
        self.chain = chain
        self.link = Path(link)
        self.lock = threading.Lock()
        self.spin_s = spin_s
        self._master = -1
        self._slave = -1
        self._generation = 0              # bumped at every (re)plug
        self._wake_r, self._wake_w = os.pipe()
        self._pending: list[Reply] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.device = ""
        self.late_s: deque[float] = deque(maxlen=10_000)   # how long after its due time each reply left
        self._replied_s = -math.inf        # when the last reply left
        # the line idle from a reply leaving to the next bytes arriving: the master's turnaround
        self.turnaround_s: deque[float] = deque(maxlen=10_000)

    @property
    def path(self) -> str:
        return str(self.link)

    @property
    def plugged(self) -> bool:
        return self._master >= 0

    def _open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)                 # no echo, no line editing, before anyone opens it
        # never block on the master: after an unplug/replug the same fd number may be a new pty
        # that select() did not look at
        os.set_blocking(master, False)
        self._generation += 1
        self.device = os.ttyname(slave)
        self._master, self._slave = master, slave
        tmp = self.link.with_name(self.link.name + ".tmp")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(self.device)
        tmp.replace(self.link)

    def _close(self) -> None:
        self.link.unlink(missing_ok=True)
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1
        self._pending.clear()

    def start(self) -> PtyServoChain:
        self._open()
        self._thread = threading.Thread(target=self._run, name="virtual-servos", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(5.0)
        with self.lock:
            self._close()
        for fd in (self._wake_r, self._wake_w):
            os.close(fd)

    def __enter__(self) -> PtyServoChain:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def unplug(self) -> None:
        """The cable is pulled: the device vanishes and the bridge's reads and writes fail."""
        with self.lock:
            self._close()
        os.write(self._wake_w, b"x")

    def replug(self) -> None:
        """The cable is back: a new device appears behind the same path."""
        with self.lock:
            if not self.plugged:
                self._open()
        os.write(self._wake_w, b"x")

    def inject(self, data: bytes) -> None:
        """Put bytes on the line towards the bridge (noise, a stray packet)."""
        with self.lock:
            if self.plugged:
                os.write(self._master, data)

    def call(self, fn: Callable[[VirtualChain], object]) -> object:
        with self.lock:
            return fn(self.chain)

    def _run(self) -> None:
        _tight_timer_slack()
        wake_r = self._wake_r
        while not self._stop.is_set():
            with self.lock:
                master, generation = self._master, self._generation
                due = self._pending[0].due_s if self._pending else None
            # nothing due: wake now and then to let the servos move and cool (chain.tick)
            timeout = 0.02 if due is None else max(0.0, due - time.monotonic() - self.spin_s)
            fds = [wake_r, master] if master >= 0 else [wake_r]
            try:
                ready, _, _ = select.select(fds, [], [], timeout)
            except (OSError, ValueError):
                continue                   # the fd closed under us (unplug): go round again
            t_rx = time.monotonic()        # when the bytes were there, before taking the lock
            if wake_r in ready:
                os.read(wake_r, 64)
            with self.lock:
                if master >= 0 and generation == self._generation and master in ready:
                    try:
                        data = os.read(master, 4096)
                    except OSError:         # BlockingIOError included: nothing there after all
                        data = b""
                    if data:
                        self.turnaround_s.append(t_rx - self._replied_s)
                        for r in self.chain.feed(data, t_rx):
                            heapq.heappush(self._pending, r)
                self.chain.tick(time.monotonic())
                self._send_due()

    def _send_due(self) -> None:
        pending = self._pending
        while pending and self._master >= 0:
            due = pending[0].due_s
            now = time.monotonic()
            if due - now > self.spin_s:
                return                     # select() sleeps until shortly before it
            while now < due:               # busy-wait only the last few tens of microseconds
                now = time.monotonic()
            r = heapq.heappop(pending)
            try:
                os.write(self._master, r.data)
            except OSError:
                return
            self.late_s.append(now - due)
            self._replied_s = time.monotonic()


# --- command line -----------------------------------------------------------------------------------

def _command(pty: PtyServoChain, line: str) -> str:
    words = line.split()
    if not words:
        return ""
    cmd, args = words[0], words[1:]
    c = pty.chain

    def ident() -> int:
        return int(args[0])

    with pty.lock:
        if cmd == "drop":
            c.drop_replies(ident(), int(args[1]) if len(args) > 1 else 1)
        elif cmd == "corrupt":
            c.corrupt_replies(ident(), int(args[1]) if len(args) > 1 else 1)
        elif cmd == "silent":
            c.set_silent(ident(), args[1] != "off" if len(args) > 1 else True)
        elif cmd == "overheat":
            c.overheat(ident(), float(args[1]) if len(args) > 1 else 85.0)
        elif cmd == "cool":
            c.cool(ident())
        elif cmd == "block":
            c.block(ident(), args[1] != "off" if len(args) > 1 else True)
        elif cmd == "voltage":
            c.set_voltage(ident(), float(args[1]))
        elif cmd == "push":
            c.push(ident(), float(args[1]))
        elif cmd == "goals":
            return json.dumps(c.goals())
        elif cmd == "currents":
            return json.dumps(c.currents())
        elif cmd == "timing":
            late = sorted(pty.late_s)
            turn = sorted(pty.turnaround_s)
            return json.dumps({"replies": len(late), "late_p50_us": late[len(late) // 2] * 1e6 if late else 0.0,
                               "late_p99_us": late[int(len(late) * 0.99)] * 1e6 if late else 0.0,
                               "turnaround_p50_us": turn[len(turn) // 2] * 1e6 if turn else 0.0})
        elif cmd not in ("garbage", "unplug", "replug"):
            raise ValueError(f"unknown command {cmd!r}")
    if cmd == "garbage":
        pty.inject(bytes.fromhex("".join(args)))
    elif cmd == "unplug":
        pty.unplug()
    elif cmd == "replug":
        pty.replug()
    return "ok"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mason virtual-servos", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--servo-map", default=str(ROOT / "shared" / "config" / "reactor_servos.toml"))
    ap.add_argument("--link", default="/tmp/mason-servos", help="stable path to the pty (default: %(default)s)")
    ap.add_argument("--baud", type=int, default=1_000_000)
    ap.add_argument("--no-wire-timing", action="store_true", help="answer at once instead of at wire speed")
    ap.add_argument("--spin-us", type=float, default=None,
                    help="busy-wait this long before a reply is due instead of sleeping (default: 300, or 20 "
                         "with --realtime-priority)")
    ap.add_argument("--realtime-priority", type=int, default=0,
                    help="SCHED_FIFO priority for the chain (1-99; 0: normal scheduling): the emulated wire "
                         "then keeps its timing on a busy machine, as a real one does (default: %(default)s)")
    ap.add_argument("--no-stdin", action="store_true",
                    help="read no commands; serve until SIGINT or SIGTERM (for launchers)")
    args = ap.parse_args(argv)
    chain = chain_from_servo_map(args.servo_map, baud=args.baud, wire_timing=not args.no_wire_timing)
    if args.realtime_priority:
        # before the chain's thread starts, so it inherits the policy
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.realtime_priority))
        except (PermissionError, AttributeError, OSError) as exc:
            print(f"virtual servo chain: SCHED_FIFO {args.realtime_priority} refused ({exc}); normal scheduling",
                  flush=True)
    stop = threading.Event()
    service.stop_on_signals(stop)
    spin_us = args.spin_us if args.spin_us is not None else (REALTIME_SPIN_US if args.realtime_priority else SPIN_US)
    pty = PtyServoChain(chain, args.link, spin_s=spin_us * 1e-6).start()
    model = next(iter(chain.servos.values())).table.model
    print(f"virtual servo chain: {len(chain.servos)} {model} IDs {sorted(chain.servos)} at {args.baud} baud on "
          f"{pty.device} (link {pty.path})", flush=True)
    print("ready", flush=True)

    def commands() -> None:
        for line in sys.stdin:
            if line.strip() == "quit":
                break
            try:
                print(_command(pty, line), flush=True)
            except (ValueError, KeyError, IndexError) as exc:
                print(f"error: {exc}", flush=True)
        stop.set()      # "quit" or the end of stdin: whoever drove the chain is done with it

    if not args.no_stdin:
        threading.Thread(target=commands, name="commands", daemon=True).start()
    try:
        while not stop.wait(0.2):
            pass
    finally:
        pty.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
