"""Register units to SI and back: each conversion is one function, tested, used everywhere.

Servo-side values are raw register integers; joint-side values are radians, rad/s, N m or a
fraction of stall torque. Offsets, directions and mirrored pairs are the servo map's business
(servo_map.py); these functions only change units. Numbers are from the ROBOTIS e-Manual
(AX-12A and MX-64(2.0) pages):

  AX-12A   position 0..1023 spans 0..300 deg (1023 is 300 deg in the e-Manual's figure);
           speed 0.111 rpm per unit, bit 10 = direction (CW); load 0..1023 of the maximum torque,
           bit 10 = direction (CW); stall torque 1.5 N m and no-load speed 59 rpm at 12 V;
           voltage 0.1 V per unit.
  MX-64    position 4096 counts per turn; velocity 0.229 rpm per unit (signed);
           current 3.36 mA per unit (signed); torque constant 1.463 N m/A at 12 V
           (stall 6.0 N m at 4.1 A).

Sign convention: increasing counts turn the horn counter-clockwise (CCW) seen from the front, so a
CCW speed or load is positive and bit 10 set (CW) is negative.
"""

from __future__ import annotations

import math

RPM = 2.0 * math.pi / 60.0                          # rad/s per rpm

AX_MAX_COUNT = 1023
AX_TRAVEL_RAD = math.radians(300.0)
AX_RAD_PER_COUNT = AX_TRAVEL_RAD / AX_MAX_COUNT     # 0.29 deg
AX_SPEED_UNIT_RAD_S = 0.111 * RPM                   # per unit of Moving/Present Speed
AX_NO_LOAD_SPEED_RAD_S = 59.0 * RPM                 # 6.18 rad/s at 12 V: the servo cannot go faster
AX_STALL_TORQUE_NM = 1.5
AX_DIRECTION_BIT = 1 << 10
AX_MAGNITUDE_MASK = AX_DIRECTION_BIT - 1

MX_COUNTS_PER_REV = 4096
MX_RAD_PER_COUNT = 2.0 * math.pi / MX_COUNTS_PER_REV
MX_VELOCITY_UNIT_RAD_S = 0.229 * RPM
MX_CURRENT_UNIT_A = 3.36e-3
MX_TORQUE_CONSTANT_NM_PER_A = 1.463                 # 6.0 N m / 4.1 A; the real curve bends near stall
MX_STALL_TORQUE_NM = 6.0


# --- AX-12A -------------------------------------------------------------------------------------

def ax_counts_to_rad(counts: float) -> float:
    """Servo angle from the CW end (count 0), rad."""
    return counts * AX_RAD_PER_COUNT


def rad_to_ax_counts(angle_rad: float) -> int:
    """Nearest count for a servo angle from the CW end; not clamped (the servo map clamps)."""
    return round(angle_rad / AX_RAD_PER_COUNT)


def _ax_signed(raw: int) -> int:
    mag = raw & AX_MAGNITUDE_MASK
    return -mag if raw & AX_DIRECTION_BIT else mag


def _ax_direction_encode(value: int) -> int:
    mag = min(abs(value), AX_MAGNITUDE_MASK)
    return mag | AX_DIRECTION_BIT if value < 0 else mag


def ax_speed_to_rad_s(raw: int) -> float:
    """Present Speed (bit 10 = CW) to signed rad/s, CCW positive."""
    return _ax_signed(raw) * AX_SPEED_UNIT_RAD_S


def rad_s_to_ax_speed(speed_rad_s: float) -> int:
    """Signed rad/s to the Present Speed encoding (what a servo reports; the virtual servos use it)."""
    return _ax_direction_encode(round(speed_rad_s / AX_SPEED_UNIT_RAD_S))


def rad_s_to_ax_moving_speed(speed_rad_s: float) -> int:
    """A speed limit to Moving Speed. 0 rad/s means "no speed control" (the servo's maximum) and is
    sent as 0, as JointCommand.velocity defines; any other speed becomes at least 1 unit, so a slow
    request never turns into the fastest one, and at most 1023."""
    if speed_rad_s == 0.0:
        return 0
    return max(1, min(AX_MAGNITUDE_MASK, round(abs(speed_rad_s) / AX_SPEED_UNIT_RAD_S)))


def ax_moving_speed_to_rad_s(raw: int) -> float:
    """Moving Speed to the speed the servo will actually move at: 0 and anything beyond the no-load
    speed give the no-load speed."""
    mag = raw & AX_MAGNITUDE_MASK
    if mag == 0:
        return AX_NO_LOAD_SPEED_RAD_S
    return min(mag * AX_SPEED_UNIT_RAD_S, AX_NO_LOAD_SPEED_RAD_S)


def ax_load_to_fraction(raw: int) -> float:
    """Present Load to a signed fraction of the maximum (stall) torque, CCW positive. The servo
    infers load from its drive output; it is an estimate, not a measurement."""
    return _ax_signed(raw) / AX_MAX_COUNT


def fraction_to_ax_load(fraction: float) -> int:
    """Signed fraction of stall torque to the Present Load encoding (for the virtual servos)."""
    return _ax_direction_encode(round(max(-1.0, min(1.0, fraction)) * AX_MAX_COUNT))


def ax_load_to_nm(raw: int) -> float:
    """Present Load to an estimated torque, N m (fraction times the 1.5 N m stall torque)."""
    return ax_load_to_fraction(raw) * AX_STALL_TORQUE_NM


def ax_voltage_to_v(raw: int) -> float:
    return raw * 0.1


# --- MX-64 (protocol 2.0) -------------------------------------------------------------------------

def mx_counts_to_rad(counts: float) -> float:
    """Servo angle from count 0, rad (4096 counts per turn)."""
    return counts * MX_RAD_PER_COUNT


def rad_to_mx_counts(angle_rad: float) -> int:
    return round(angle_rad / MX_RAD_PER_COUNT)


def mx_velocity_to_rad_s(raw: int) -> float:
    """Present/Goal Velocity (signed, 0.229 rpm per unit) to rad/s."""
    return raw * MX_VELOCITY_UNIT_RAD_S


def rad_s_to_mx_velocity(speed_rad_s: float) -> int:
    return round(speed_rad_s / MX_VELOCITY_UNIT_RAD_S)


def mx_current_to_nm(raw: int) -> float:
    """Present/Goal Current (signed, 3.36 mA per unit) to output torque, N m, through the torque
    constant at 12 V. Linear: good for control, a few per cent off near stall."""
    return raw * MX_CURRENT_UNIT_A * MX_TORQUE_CONSTANT_NM_PER_A


def nm_to_mx_current(torque_nm: float) -> int:
    """Torque, N m, to the nearest Goal Current unit; not clamped (Current Limit is the servo map's)."""
    return round(torque_nm / (MX_CURRENT_UNIT_A * MX_TORQUE_CONSTANT_NM_PER_A))


def mx_voltage_to_v(raw: int) -> float:
    return raw * 0.1
