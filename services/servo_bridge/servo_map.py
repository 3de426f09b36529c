"""The arm's servo map: which servo drives which URDF joint, with what offset, direction and limits,
loaded from a TOML file (shared/config/reactor_servos.toml) into checked dataclasses.

Pure functions turn joint commands into servo goals and servo readings into joint values:
  safe_goals          joint positions (rad, m) -> goal counts per servo, or joint efforts (N m, N) ->
                      goal currents per servo (MX-64 in current mode), clamped to the limits; the one
                      place a goal is clamped, and it returns what is really sent
  joint_readings      raw Present Position/Speed/Load (AX) or Current (MX) per servo -> joint
                      position, velocity, effort
  pair_disagreements  the two servos of a mirrored pair must read the same joint angle
Holding position (watchdog, safe stop) also goes through safe_goals, with the measured positions.
The servo model (models.py) supplies the units: 1024 counts over 300 deg for the AX-12A, 4096 per
turn for the MX-64.

A mirrored pair (shoulder, elbow) is two servos on one joint facing each other: the partner is
commanded `mirror_sum - x` and read back through the same mirror, so both report one joint.
"""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.servo_bridge import units

# ServoReading is defined with the models (their decoders make it); servo-map users find it here too
from services.servo_bridge.models import MODELS, MxModel, ServoModel, ServoReading
from services.servo_bridge.tables import AX12A
from shared import toml_config

# per-joint values as the bridge gets them: a message's sequence or a numpy vector
Floats = Sequence[float] | np.ndarray


class ServoMapError(toml_config.ConfigError):
    """A servo map that cannot drive the arm; the message names the servo, the key and the limit."""


@dataclass(frozen=True)
class JointLimit:
    kind: str          # "revolute" or "prismatic"
    lower: float       # rad or m
    upper: float
    effort: float = math.inf   # N m or N, the URDF's <limit effort>: efforts sent are clamped to it


@dataclass(frozen=True)
class ServoSpec:
    id: int
    joint: str
    min_counts: int            # also the CW angle limit written to the servo
    max_counts: int            # also the CCW angle limit
    mirror_of: int | None      # the primary servo of the pair, for the mirrored partner
    torque_limit: float        # fraction of the maximum torque
    current_limit_units: int = 0   # MX-64: Current Limit written to the servo and goal currents clamp to


@dataclass(frozen=True)
class JointMap:
    """One URDF joint and the one or two servos that move it."""

    name: str
    kind: str                  # "revolute" (rad) or "prismatic" (m)
    primary: ServoSpec
    mirror: ServoSpec | None
    offset_counts: float       # primary's counts at joint value 0
    direction: int             # +1: joint value grows with the primary's counts
    units_per_count: float     # rad per count (revolute) or m per count (prismatic)
    lower: float               # joint limits the bridge enforces: the servo range cut by the URDF's
    upper: float
    servo_rad_per_count: float = units.AX_RAD_PER_COUNT   # the servo model's position unit
    # N m (N): largest effort the bridge sends in current mode, the URDF's effort limit cut by what
    # the joint's servos can give at their current limits
    effort_limit: float = math.inf

    @property
    def servos(self) -> tuple[ServoSpec, ...]:
        return (self.primary,) if self.mirror is None else (self.primary, self.mirror)

    @property
    def servo_rad_per_joint_unit(self) -> float:
        """How far the servo horn turns per joint unit: 1 for revolute, rad per m for the gripper."""
        return self.servo_rad_per_count / self.units_per_count

    def to_counts(self, value: float) -> float:
        return self.offset_counts + self.direction * value / self.units_per_count

    def to_value(self, counts: float) -> float:
        return self.direction * (counts - self.offset_counts) * self.units_per_count


@dataclass(frozen=True)
class ServoMap:
    model: str
    protocol: int
    mirror_sum: int
    pair_tolerance_rad: float
    return_delay_us: int
    joints: tuple[JointMap, ...]
    source: str = ""

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def servo_ids(self) -> list[int]:
        return [s.id for j in self.joints for s in j.servos]

    def servo(self, ident: int) -> tuple[JointMap, ServoSpec]:
        for j in self.joints:
            for s in j.servos:
                if s.id == ident:
                    return j, s
        raise KeyError(f"servo ID {ident} is not in the servo map (IDs {self.servo_ids})")

    @property
    def servo_model(self) -> ServoModel:
        return MODELS[self.model]

    def label(self, ident: int) -> str:
        """'ID 3 (shoulder_pitch, mirror)' for messages a person reads."""
        try:
            j, s = self.servo(ident)
        except KeyError:
            return f"ID {ident} (not in the servo map)"
        return f"ID {ident} ({j.name}{', mirror' if s.mirror_of is not None else ''})"


# --- loading ------------------------------------------------------------------------------------

@dataclass
class _ServoEntry:
    """One [[servo]] table as written; which keys a servo needs depends on its kind (checked in build)."""

    id: int
    joint: str
    offset: int | None = None          # counts at joint value 0 (revolute primaries)
    direction: int | None = None       # +1 or -1 (primaries)
    min: int | None = None             # counts (primaries); a mirror's range follows from its partner's
    max: int | None = None
    mirror_of: int | None = None       # the primary's ID, for the second servo of a pair
    stroke_m: float | None = None      # the gripper's travel over min..max (prismatic primaries)
    torque_limit: float | None = None  # fraction of the maximum; default the map's


@dataclass
class _MapFile:
    """A servo map file as written (see load)."""

    model: str = AX12A.model
    protocol: int | None = None        # default: the model's
    mirror_sum: int | None = None      # default: the model's first
    pair_tolerance_rad: float = 0.1
    return_delay_us: int = 0
    torque_limit: float = 1.0          # every servo's, unless it sets its own
    servo: list[_ServoEntry] = field(default_factory=list)


def urdf_limits(urdf_path: str | Path) -> dict[str, JointLimit]:
    """Limits of the actuated (non-mimic) revolute and prismatic joints of a URDF, in file order."""
    root = ET.parse(urdf_path).getroot()
    out: dict[str, JointLimit] = {}
    for j in root.findall("joint"):
        kind = j.get("type", "")
        if kind not in ("revolute", "prismatic") or j.find("mimic") is not None:
            continue
        lim = j.find("limit")
        lo = float(lim.get("lower", "-inf")) if lim is not None else -math.inf
        hi = float(lim.get("upper", "inf")) if lim is not None else math.inf
        effort = float(lim.get("effort", "inf")) if lim is not None else math.inf
        out[j.get("name", "")] = JointLimit(kind, lo, hi, effort)
    return out


def _given(value: int | None, key: str, where: str) -> int:
    if value is None:
        raise ServoMapError(f"{where}: {key} is missing")
    return value


def _finite(value: float, key: str, where: str) -> float:
    if not math.isfinite(value):
        raise ServoMapError(f"{where}: {key} must be a finite number, not {value!r}")
    return value


def load(path: str | Path, urdf: Mapping[str, JointLimit] | str | Path | None = None) -> ServoMap:
    """Read and check a servo map. With `urdf` (a path or `urdf_limits()`), the map must cover exactly
    the URDF's actuated joints, their kinds must agree, and the URDF limits narrow the servo ranges."""
    p = Path(path)
    text, data = toml_config.read(p, "servo map", ServoMapError)
    limits = urdf_limits(urdf) if isinstance(urdf, (str, Path)) else urdf
    try:
        smap = build(data, limits)
    except ServoMapError as exc:
        raise ServoMapError(f"{p}: {exc}") from None
    return dataclasses.replace(smap, source=text)


def build(data: Mapping[str, Any], urdf: Mapping[str, JointLimit] | None = None) -> ServoMap:
    """A ServoMap from parsed TOML (see load)."""
    f = toml_config.build(_MapFile, data, "", ServoMapError)
    model = f.model
    if model not in MODELS:
        raise ServoMapError(f"model {model!r} is not supported; the bridge drives {' and '.join(MODELS)} chains")
    smodel = MODELS[model]
    protocol = f.protocol if f.protocol is not None else smodel.table.protocol
    if protocol != smodel.table.protocol:
        raise ServoMapError(f"protocol {protocol} does not match the {model}'s protocol {smodel.table.protocol}")
    max_count = smodel.max_count
    mirror_sum = f.mirror_sum if f.mirror_sum is not None else smodel.mirror_sums[0]
    if mirror_sum not in smodel.mirror_sums:
        a, b = smodel.mirror_sums
        why = " (dynamixel_motor) or 1024 (Trossen firmware)" if model == AX12A.model else f" or {b} for the {model}"
        raise ServoMapError(f"mirror_sum {mirror_sum} must be {a}{why}")
    tol = _finite(f.pair_tolerance_rad, "pair_tolerance_rad", "top level")
    if not tol > 0:
        raise ServoMapError(f"pair_tolerance_rad {tol} must be > 0")
    delay_us = f.return_delay_us
    if not 0 <= delay_us <= 508 or delay_us % 2:
        raise ServoMapError(f"return_delay_us {delay_us} must be even and within 0..508 (2 us per register unit)")
    default_torque = _finite(f.torque_limit, "torque_limit", "top level")
    if not f.servo:
        raise ServoMapError("no [[servo]] entries")

    specs: dict[int, _ServoEntry] = {}
    for s in f.servo:
        ident = s.id
        where = f"servo ID {ident}"
        if not 0 <= ident <= 253:
            raise ServoMapError(f"{where}: id must be within 0..253")
        if ident in specs:
            raise ServoMapError(f"{where}: the ID is used twice")
        if not s.joint:
            raise ServoMapError(f"{where}: joint must be a joint name")
        torque = _finite(s.torque_limit if s.torque_limit is not None else default_torque, "torque_limit", where)
        if not 0 < torque <= 1:
            raise ServoMapError(f"{where}: torque_limit {torque} must be within (0, 1]")
        specs[ident] = dataclasses.replace(s, torque_limit=torque)

    joints: dict[str, JointMap] = {}
    mirrors = {i: s for i, s in specs.items() if s.mirror_of is not None}
    for ident, s in specs.items():
        if s.mirror_of is not None:
            continue
        where = f"servo ID {ident} ({s.joint})"
        torque = float(s.torque_limit or 0.0)
        if s.joint in joints:
            raise ServoMapError(f"{where}: joint already driven by servo ID {joints[s.joint].primary.id}; "
                                "a second servo on a joint must be its mirror (mirror_of)")
        lo, hi = _given(s.min, "min", where), _given(s.max, "max", where)
        if not 0 <= lo < hi <= max_count:
            raise ServoMapError(f"{where}: min {lo} and max {hi} must satisfy 0 <= min < max <= {max_count}")
        direction = _given(s.direction, "direction", where)
        if direction not in (1, -1):
            raise ServoMapError(f"{where}: direction must be 1 or -1, not {direction}")
        kind = urdf[s.joint].kind if urdf is not None and s.joint in urdf else (
            "prismatic" if s.stroke_m is not None else "revolute")
        if kind == "prismatic":
            if s.offset is not None:
                raise ServoMapError(f"{where}: a prismatic joint takes stroke_m, not offset "
                                    "(0 m sits at min or max by direction)")
            if s.stroke_m is None:
                raise ServoMapError(f"{where}: stroke_m is missing")
            stroke = _finite(s.stroke_m, "stroke_m", where)
            if not stroke > 0:
                raise ServoMapError(f"{where}: stroke_m {stroke} must be > 0")
            per_count = stroke / (hi - lo)
            offset = float(lo if direction > 0 else hi)
        else:
            if s.stroke_m is not None:
                raise ServoMapError(f"{where}: stroke_m is for prismatic joints; {s.joint} is revolute")
            offset = float(_given(s.offset, "offset", where))
            if not lo <= offset <= hi:
                raise ServoMapError(f"{where}: offset {offset:.0f} is outside min..max {lo}..{hi}")
            per_count = smodel.rad_per_count
        spec = ServoSpec(ident, s.joint, lo, hi, None, torque, _current_limit(smodel, torque))
        jm = JointMap(s.joint, kind, spec, None, offset, direction, per_count, 0.0, 0.0, smodel.rad_per_count)
        end_lo, end_hi = jm.to_value(lo), jm.to_value(hi)
        lower, upper = min(end_lo, end_hi), max(end_lo, end_hi)
        if urdf is not None and s.joint in urdf:
            lim = urdf[s.joint]
            servo_range = f"{lower:.3f}..{upper:.3f}"
            lower, upper = max(lower, lim.lower), min(upper, lim.upper)
            if not lower < upper:
                raise ServoMapError(f"{where}: servo range {servo_range} does not overlap "
                                    f"the URDF limits {lim.lower:.3f}..{lim.upper:.3f}")
        joints[s.joint] = dataclasses.replace(jm, lower=lower, upper=upper)

    for ident, s in mirrors.items():
        where = f"servo ID {ident} ({s.joint})"
        partner = _given(s.mirror_of, "mirror_of", where)
        torque = float(s.torque_limit or 0.0)
        for key in ("offset", "direction", "min", "max", "stroke_m"):
            if getattr(s, key) is not None:
                raise ServoMapError(f"{where}: a mirrored servo takes {key} from its partner; remove it")
        if partner not in specs or specs[partner].mirror_of is not None:
            raise ServoMapError(f"{where}: mirror_of {partner} must name a servo that is not itself a mirror")
        jm = joints[specs[partner].joint]
        if jm.name != s.joint:
            raise ServoMapError(f"{where}: its partner ID {partner} drives {jm.name}, not {s.joint}")
        if jm.mirror is not None:
            raise ServoMapError(f"{where}: {jm.name} already has mirror ID {jm.mirror.id}; a pair is two servos")
        lo, hi = mirror_sum - jm.primary.max_counts, mirror_sum - jm.primary.min_counts
        if lo < 0 or hi > max_count:
            raise ServoMapError(f"{where}: mirrored range {lo}..{hi} leaves 0..{max_count}; "
                                f"narrow ID {partner}'s min/max")
        spec = ServoSpec(ident, jm.name, lo, hi, partner, torque, _current_limit(smodel, torque))
        joints[jm.name] = dataclasses.replace(jm, mirror=spec)

    for name, jm in joints.items():
        # what the servos can give, as a joint effort: each servo's stall torque cut by its torque limit
        servo_nm = sum(smodel.stall_torque_nm * sv.torque_limit for sv in jm.servos)
        limit = servo_nm * jm.servo_rad_per_joint_unit
        if urdf is not None and name in urdf:
            limit = min(limit, urdf[name].effort)
        joints[name] = dataclasses.replace(jm, effort_limit=limit)

    ordered = list(joints.values())
    if urdf is not None:
        missing = [n for n in urdf if n not in joints]
        extra = [n for n in joints if n not in urdf]
        if missing or extra:
            raise ServoMapError(f"servo map joints must be the URDF's actuated joints {list(urdf)}: "
                                f"missing {missing}, not in the URDF {extra}")
        for n, lim in urdf.items():
            if joints[n].kind != lim.kind:
                raise ServoMapError(f"{n} is {lim.kind} in the URDF but {joints[n].kind} in the servo map")
        ordered = [joints[n] for n in urdf]
    return ServoMap(model, protocol, mirror_sum, tol, delay_us, tuple(ordered))


def _current_limit(smodel: ServoModel, torque_limit: float) -> int:
    return smodel.current_limit_units(torque_limit) if isinstance(smodel, MxModel) else 0


# --- joint <-> servo ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Goals:
    """What is really sent: goal counts and moving speeds per servo (position mode) or goal currents
    (current mode), and the joint values they mean."""

    position_counts: dict[int, int]    # servo ID -> Goal Position
    speed_units: dict[int, int]        # servo ID -> Moving Speed (0 = the servo's maximum)
    q_sent: np.ndarray                 # joint order, rad or m, after clamping and rounding; NaN in current mode
    clamped: tuple[str, ...]           # one message per joint that had to be clamped
    clamped_joints: tuple[str, ...]    # the names of those joints
    current_units: dict[int, int] = field(default_factory=dict)   # servo ID -> Goal Current (current mode)
    tau_sent: np.ndarray | None = None  # joint order, N m or N, after clamping and rounding (current mode)


def safe_goals(smap: ServoMap, q: Floats | None = None, v: Floats | None = None, *,
               tau: Floats | None = None, q_measured: Floats | None = None,
               v_measured: Floats | None = None, wall: tuple[Floats, Floats] | None = None
               ) -> Goals:
    """Servo goals inside every limit, from either joint goals `q` (joint order; rad, m) with optional
    speed limits `v` (rad/s, m/s; 0 = servo maximum), or joint efforts `tau` (N m, N) for servos in
    current mode. The only place goals are clamped: whatever comes in, every count that leaves lies
    within its servo's [min, max] (the mirror is derived from the clamped primary, so it cannot leave
    its range either), and every current within its servo's Current Limit.

    With efforts, `q_measured` (the joint positions now) lets the clamp refuse torque that would
    drive a joint further past its position limit: in current mode the servo itself enforces none.
    With `wall` = (stiffness, damping) per joint and `v_measured`, a joint past a limit is also
    braked and pushed back, as by a spring-damper at the limit: the effort is at most (past the
    upper limit; at least, past the lower) stiffness * (limit - q) - damping * v."""
    if (q is None) == (tau is None):
        raise ValueError("safe_goals takes joint positions or joint efforts, exactly one of them")
    if tau is not None:
        return _safe_efforts(smap, tau, q_measured, v_measured, wall)
    assert q is not None
    n = len(smap.joints)
    if len(q) != n or (v is not None and len(v) != n):
        raise ValueError(f"{len(q)} positions / {None if v is None else len(v)} speeds "
                         f"for {n} joints {smap.joint_names}")
    counts: dict[int, int] = {}
    speeds: dict[int, int] = {}
    sent = np.empty(n)
    clamped: list[str] = []
    clamped_joints: list[str] = []
    for i, jm in enumerate(smap.joints):
        value = float(q[i])
        if not math.isfinite(value):
            raise ValueError(f"goal for {jm.name} is {value}; only finite goals can be sent")
        if value < jm.lower or value > jm.upper:
            unit = "m" if jm.kind == "prismatic" else "rad"
            clamped.append(f"goal for {jm.name} {value:.4f} {unit} is outside [{jm.lower:.4f}, {jm.upper:.4f}]")
            clamped_joints.append(jm.name)
            value = min(max(value, jm.lower), jm.upper)
        c = round(jm.to_counts(value))
        # rounding at a limit may step one count past it: step back inside
        if jm.to_value(c) > jm.upper + 1e-12:
            c -= jm.direction
        elif jm.to_value(c) < jm.lower - 1e-12:
            c += jm.direction
        c = min(max(c, jm.primary.min_counts), jm.primary.max_counts)
        counts[jm.primary.id] = c
        sent[i] = jm.to_value(c)
        speed = 0.0 if v is None else float(v[i])
        if not math.isfinite(speed):
            raise ValueError(f"speed for {jm.name} is {speed}; only finite speeds can be sent")
        units_ = units.rad_s_to_ax_moving_speed(abs(speed) * jm.servo_rad_per_joint_unit)
        speeds[jm.primary.id] = units_
        if jm.mirror is not None:
            counts[jm.mirror.id] = smap.mirror_sum - c
            speeds[jm.mirror.id] = units_
    return Goals(counts, speeds, sent, tuple(clamped), tuple(clamped_joints))


def _safe_efforts(smap: ServoMap, tau: Floats, q_measured: Floats | None,
                  v_measured: Floats | None, wall: tuple[Floats, Floats] | None) -> Goals:
    n = len(smap.joints)
    if len(tau) != n or (q_measured is not None and len(q_measured) != n):
        raise ValueError(f"{len(tau)} efforts / {None if q_measured is None else len(q_measured)} positions "
                         f"for {n} joints {smap.joint_names}")
    currents: dict[int, int] = {}
    sent = np.empty(n)
    clamped: list[str] = []
    clamped_joints: list[str] = []
    for i, jm in enumerate(smap.joints):
        value = float(tau[i])
        if not math.isfinite(value):
            raise ValueError(f"effort for {jm.name} is {value}; only finite efforts can be sent")
        unit = "N" if jm.kind == "prismatic" else "N m"
        why = ""
        if abs(value) > jm.effort_limit:
            why = f"effort for {jm.name} {value:.3f} {unit} is outside [{-jm.effort_limit:.3f}, {jm.effort_limit:.3f}]"
            value = math.copysign(jm.effort_limit, value)
        q = float(q_measured[i]) if q_measured is not None else math.nan
        # past a limit, torque that pushes further out is cut; torque that brings the joint back is not
        if q > jm.upper or q < jm.lower:
            bound = jm.upper if q > jm.upper else jm.lower
            push = 0.0
            if wall is not None:
                w = float(v_measured[i]) if v_measured is not None and math.isfinite(v_measured[i]) else 0.0
                push = float(wall[0][i]) * (bound - q) - float(wall[1][i]) * w
                push = min(max(push, -jm.effort_limit), jm.effort_limit)
            if (q > jm.upper and value > push) or (q < jm.lower and value < push):
                why = (f"effort for {jm.name} {value:.3f} {unit} would drive it further past its limit "
                       f"[{jm.lower:.4f}, {jm.upper:.4f}] (at {q:.4f}): {push:.3f} {unit} sent")
                value = push
        if why:
            clamped.append(why)
            clamped_joints.append(jm.name)
        # the joint's servos share the effort equally; the horn torque of each, signed as it turns
        horn_nm = value / len(jm.servos) / jm.servo_rad_per_joint_unit
        total_nm = 0.0
        for spec in jm.servos:
            sign = -jm.direction if spec.mirror_of is not None else jm.direction
            lim = spec.current_limit_units
            c = min(max(units.nm_to_mx_current(sign * horn_nm), -lim), lim)
            currents[spec.id] = c
            total_nm += sign * units.mx_current_to_nm(c)
        sent[i] = total_nm * jm.servo_rad_per_joint_unit
    return Goals({}, {}, np.full(n, np.nan), tuple(clamped), tuple(clamped_joints), currents, sent)


@dataclass(frozen=True)
class JointReadings:
    position: np.ndarray     # rad or m, joint order
    velocity: np.ndarray     # rad/s or m/s
    effort: np.ndarray       # N m or N (AX: estimated from Present Load; MX: from Present Current)


def joint_readings(smap: ServoMap, readings: Mapping[int, ServoReading]) -> JointReadings:
    """Servo readings to joint values (joint order). A pair's position and velocity are the mean of
    its servos and its effort their sum; a joint missing a reading altogether is NaN. Runs every
    bus cycle, so it works on plain floats and builds each array once."""
    n = len(smap.joints)
    nan = math.nan
    q, v, tau = [nan] * n, [nan] * n, [nan] * n
    model = smap.servo_model
    speed_of, effort_of = model.speed_to_rad_s, model.effort_to_nm
    ms = smap.mirror_sum
    for i, jm in enumerate(smap.joints):
        k, s = jm.direction, jm.servo_rad_per_joint_unit
        r = readings.get(jm.primary.id)
        rm = readings.get(jm.mirror.id) if jm.mirror is not None else None
        if r is None and rm is None:
            continue
        qs, vs, ts = 0.0, 0.0, 0.0
        got = 0
        if r is not None:
            qs += jm.to_value(r.position)
            vs += k * speed_of(r.speed)
            ts += k * effort_of(r.load)
            got += 1
        if rm is not None:
            # a mirrored servo turns the other way for the same joint motion
            qs += jm.to_value(ms - rm.position)
            vs -= k * speed_of(rm.speed)
            ts -= k * effort_of(rm.load)
            got += 1
        q[i] = qs / got
        v[i] = vs / got / s
        # with one servo of a pair unread, assume its partner carries the same share
        tau[i] = ts * len(jm.servos) / got * s
    return JointReadings(np.array(q), np.array(v), np.array(tau))


@dataclass(frozen=True)
class PairDisagreement:
    joint: str
    primary_id: int
    mirror_id: int
    difference_rad: float
    tolerance_rad: float

    def __str__(self) -> str:
        return (f"{self.joint}: servos {self.primary_id} and {self.mirror_id} disagree by "
                f"{self.difference_rad:.3f} rad (> {self.tolerance_rad:.3f} rad); a horn may have slipped "
                "or one servo is not following")


def pair_disagreements(smap: ServoMap, readings: Mapping[int, ServoReading]) -> list[PairDisagreement]:
    """Mirrored pairs whose two servos read joint angles further apart than pair_tolerance_rad."""
    out = []
    for jm in smap.joints:
        if jm.mirror is None:
            continue
        r, rm = readings.get(jm.primary.id), readings.get(jm.mirror.id)
        if r is None or rm is None:
            continue
        # as a servo angle, rad: the pair's two horns should sit mirror_sum counts apart
        diff = abs(r.position + rm.position - smap.mirror_sum) * jm.servo_rad_per_count
        if diff > smap.pair_tolerance_rad:
            out.append(PairDisagreement(jm.name, jm.primary.id, jm.mirror.id, diff, smap.pair_tolerance_rad))
    return out
