"""The servo bridge's core: commands to goals, readings to joint states, the watchdog and the safe
stop (BridgeCore, pure: time is passed in), and one bus cycle over a DynamixelBus (ServoBridge:
bus I/O, but no threads, no clocks of its own, no Zenoh).

One cycle reads every servo (models.py says how per model), turns the readings into joint states
and writes every goal in one SYNC_WRITE. Stale commands hold the arm where it was (in current mode
with a PD toward that pose, as a goal current of 0 would drop it); a servo fault, a pair that
disagrees or a servo that stops answering stops the arm until a restart (docs/hardware.md, Faults
the bridge acts on).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from services.servo_bridge import protocol2 as p2
from services.servo_bridge import units
from services.servo_bridge.dxl import DynamixelBus, NoReply
from services.servo_bridge.models import AX12A_MODEL, MxModel
from services.servo_bridge.packets import Status
from services.servo_bridge.servo_map import (
    Goals,
    JointReadings,
    ServoMap,
    ServoReading,
    joint_readings,
    pair_disagreements,
    safe_goals,
)
from services.servo_bridge.tables import MX_CURRENT_MODE
from shared.brake import Brake
from shared.messages import DiagnosticStatus, Header, JointCommand, JointState, KeyValue, Time

# the AX-12A's cycle registers, kept for the tools that name them
READ_ADDRESS, READ_LENGTH = AX12A_MODEL.read_span                       # 36, 8
GOAL_ADDRESS, GOAL_LENGTH = AX12A_MODEL.goal_span("position")           # 30, 4
PAIR_DEBOUNCE_CYCLES = 3     # one glitched reading must not stop the arm; three in a row do
# The current-mode hold is a PD closed through the bus, one cycle late: its gains are meant for
# cycles up to this long, and are scaled down for slower ones (stiffness by (this / period)^2,
# damping by this / period), which keeps kp dt^2 / J and kd dt / J -- what decides a sampled PD's
# stability on an inertia J -- where they were, however slow a busy machine makes the loop.
HOLD_DESIGN_PERIOD_S = 0.005
HOLD_CREEP_RAD_S = 0.05   # the speed a held servo goes to its goal at once the brake is done
TEMPERATURE_WARN_MARGIN_C = 5.0
MODES = ("position", "current")

_FAULT_TEXT = {
    "overload": "reports OVERLOAD: the load cannot be held with the set torque (blocked or too heavy)",
    "overheating": "reports OVERHEATING at {temperature:.0f} C",
    "input_voltage": "reports INPUT_VOLTAGE error at {voltage:.1f} V (outside its voltage limits)",
    "motor_encoder": "reports MOTOR_ENCODER error: the motor's encoder does not read",
    "electrical_shock": "reports ELECTRICAL_SHOCK: an electrical fault in its circuit (a shorted motor?)",
    "alert": "reports ALERT (a latched hardware error; Hardware Error Status could not be read)",
}


class CommandError(ValueError):
    """A command the bridge refuses; the previous command (or the hold) stays in force."""


class BridgeError(ValueError):
    """The chain on the bus is not the one the servo map describes (missing servos, wrong model,
    a register a servo refuses), or the bridge is configured for a mode its servos lack; the message
    names the servos."""


class MissingServos(BridgeError):
    """Servos of the servo map that do not answer; they may be powered later, so callers retry."""


@dataclass(frozen=True)
class Fault:
    # overload | overheating | input_voltage | motor_encoder | electrical_shock | alert | pair | silent
    kind: str
    servo_id: int
    message: str


@dataclass
class ServoStatus:
    """The newest of everything one servo told us."""

    reading: ServoReading | None = None
    voltage_v: float = math.nan
    temperature_c: float = math.nan
    error: int = 0
    hardware_error: int = 0      # MX-64: Hardware Error Status, read once an ALERT shows
    missed_in_a_row: int = 0
    replies: int = 0
    misses: int = 0
    error_bits_seen: Counter[str] = field(default_factory=Counter)


class BridgeCore:
    """Pure: what to send and what to publish, from commands, readings and the time.

    mode: "position" (MODE_POSITION commands, goal positions; AX-12A) or "current" (MODE_EFFORT
    commands, goal currents; MX-64(2.0)). hold_stiffness_nm_per_rad and hold_damping_nm_s_per_rad
    are the current-mode hold's PD per joint (for a prismatic joint, the same at its servo's horn)."""

    def __init__(self, smap: ServoMap, *, command_timeout_s: float = 0.1, max_missed_replies: int = 3,
                 temperature_limit_c: float | None = None, mode: str | None = None,
                 hold_stiffness_nm_per_rad: float = 8.0, hold_damping_nm_s_per_rad: float = 0.25,
                 hold_decel_rad_s2: float = 10.0):
        self.smap = smap
        self.model = smap.servo_model
        self.mode = mode if mode is not None else self.model.modes[0]
        if self.mode not in MODES:
            raise BridgeError(f"operating mode {self.mode!r} is not one of {MODES}")
        if self.mode not in self.model.modes:
            raise BridgeError(f"servo_bridge.operating_mode {self.mode!r} is not available for "
                              f"{self.model.name} servos (the bridge drives them in "
                              f"{' or '.join(self.model.modes)} mode); "
                              + ("current mode needs MX-64(2.0) servos, which measure and command motor current"
                                 if self.mode == "current" else "the MX-64 is driven by torque, in current mode"))
        self.command_timeout_s = command_timeout_s
        self.max_missed_replies = max_missed_replies
        top = self.model.table["TEMPERATURE_LIMIT"].initial
        self.temperature_limit_c = temperature_limit_c if temperature_limit_c is not None else float(top or 70)
        # the hold PD per joint; a prismatic joint's gain in N/m is the same stiffness at its servo's
        # horn, times (rad of horn per m)^2
        s2 = np.array([jm.servo_rad_per_joint_unit ** 2 for jm in smap.joints])
        self.hold_kp = hold_stiffness_nm_per_rad * s2
        self.hold_kd = hold_damping_nm_s_per_rad * s2
        self.hold_decel = hold_decel_rad_s2 / np.sqrt(s2)   # per joint, in its own units
        self._lower = np.array([jm.lower for jm in smap.joints])
        self._upper = np.array([jm.upper for jm in smap.joints])
        self.servos: dict[int, ServoStatus] = {i: ServoStatus() for i in smap.servo_ids}
        self._readings: dict[int, ServoReading] = {}    # the newest reading per servo
        self.command: JointCommand | None = None
        self.command_t_s = -math.inf
        self.commands_accepted = 0
        self.commands_rejected: Counter[str] = Counter()
        self.last_rejection = ""
        self.clamped: Counter[str] = Counter()      # joint -> goals clamped
        self.last_clamp = ""
        self.faults: list[Fault] = []
        self.torque_off_ids: set[int] = set()       # servos the safe stop switched off
        self.holding = True
        self.hold_events = 0
        self._brake: Brake | None = None           # the hold under way: to rest, then held there
        self._pair_bad: Counter[str] = Counter()
        self.last_goals: Goals | None = None
        self._live_ids = list(smap.servo_ids)       # the goal packet's servos: all but those switched off
        self._pairs = [jm for jm in smap.joints if jm.mirror is not None]
        self._mirror_ids = {jm.name: jm.mirror.id for jm in smap.joints if jm.mirror is not None}
        self._last_goals_s: float | None = None
        self.period_s = 0.0                          # the goals' period, smoothed (current-mode hold)

    # --- commands --------------------------------------------------------------------------------
    def accept(self, cmd: JointCommand, now_s: float) -> None:
        """Take a command as the newest setpoint, or raise CommandError saying why not."""
        try:
            self._check(cmd)
        except CommandError as exc:
            key = str(exc).split(":", 1)[0]
            self.commands_rejected[key] += 1
            self.last_rejection = str(exc)
            raise
        self.command, self.command_t_s = cmd, now_s
        self.commands_accepted += 1

    def _check(self, cmd: JointCommand) -> None:
        names = self.smap.joint_names
        if self.mode == "position" and cmd.mode != JointCommand.MODE_POSITION:
            raise CommandError(f"mode: command mode {cmd.mode} refused; {self.smap.model} servos take positions "
                               f"only (MODE_POSITION = {JointCommand.MODE_POSITION}); effort needs MX-64s in "
                               "current mode")
        if self.mode == "current" and cmd.mode != JointCommand.MODE_EFFORT:
            raise CommandError(f"mode: command mode {cmd.mode} refused; the {self.smap.model} servos run in current "
                               f"mode and take efforts only (MODE_EFFORT = {JointCommand.MODE_EFFORT}); set "
                               f"controller.output = \"effort\"")
        if list(cmd.name) != names:
            raise CommandError(f"joints: command joints {list(cmd.name)} do not match the servo map's {names}")
        n = len(names)
        if self.mode == "current":
            arrays = {"effort": np.asarray(cmd.effort, float)}
        else:
            arrays = {"position": np.asarray(cmd.position, float)}
            if len(cmd.velocity):
                arrays["velocity"] = np.asarray(cmd.velocity, float)
        for fld, arr in arrays.items():
            if len(arr) != n:
                raise CommandError(f"length: command {fld} has {len(arr)} values for {n} joints")
            bad = [names[i] for i in np.flatnonzero(~np.isfinite(arr))]
            if bad:
                raise CommandError(f"not_finite: command {fld} is not finite for {bad}")

    # --- readings --------------------------------------------------------------------------------
    def update(self, replies: dict[int, Status], missing: dict[int, str],
               hardware: dict[int, int] | None = None) -> list[Fault]:
        """Take one cycle's replies (ID -> read status), misses (ID -> why) and, for Protocol 2.0,
        the Hardware Error Status of servos that raised ALERT; returns new faults."""
        new: list[Fault] = []
        model = self.model
        read_length = model.read_span[1]
        for ident, st in replies.items():
            s = self.servos[ident]
            s.replies += 1
            s.missed_in_a_row = 0
            s.error = st.error
            if len(st.params) == read_length:
                d = model.decode(st.params)
                s.reading = self._readings[ident] = d.reading
                s.voltage_v, s.temperature_c = d.voltage_v, d.temperature_c
            if st.error:
                for name in model.error_names(st.error):
                    s.error_bits_seen[name] += 1
                if hardware and ident in hardware:
                    s.hardware_error = hardware[ident]
                for kind in model.hardware_faults(st.error, s.hardware_error):
                    what = _FAULT_TEXT[kind].format(temperature=s.temperature_c, voltage=s.voltage_v)
                    new += self._fault(kind, ident, f"{self.smap.label(ident)} {what}")
        for ident, why in missing.items():
            s = self.servos[ident]
            s.misses += 1
            s.missed_in_a_row += 1
            if s.missed_in_a_row == self.max_missed_replies:
                new += self._fault("silent", ident, f"{self.smap.label(ident)} stopped answering: "
                                                    f"{s.missed_in_a_row} replies missing in a row (last: {why})")
        if self._pairs:
            bad_now = {d.joint: d for d in pair_disagreements(self.smap, self._readings)}
            for jm in self._pairs:
                if jm.name in bad_now:
                    self._pair_bad[jm.name] += 1
                    if self._pair_bad[jm.name] == PAIR_DEBOUNCE_CYCLES:
                        new += self._fault("pair", self._mirror_ids[jm.name], str(bad_now[jm.name]))
                elif self._pair_bad[jm.name]:
                    self._pair_bad[jm.name] = 0
        return new

    def _fault(self, kind: str, ident: int, message: str) -> list[Fault]:
        if any(f.kind == kind and f.servo_id == ident for f in self.faults):
            return []       # already latched; servos repeat their error byte in every reply
        f = Fault(kind, ident, message)
        if not self.faults:
            self._brake = self._brake_from(None, self._last_goals_s or 0.0)
        self.faults.append(f)
        if kind != "silent":
            # the faulty servo lets go (its alarm shutdown has usually done so already) and gets no
            # more goals; a silent one cannot be told anything, so it is not on the list
            self.torque_off_ids.add(ident)
            self._live_ids = [i for i in self.smap.servo_ids if i not in self.torque_off_ids]
        return [f]

    def readings(self) -> dict[int, ServoReading]:
        """The newest reading per servo (the core's own dict: read it, do not change it)."""
        return self._readings

    def joint_readings(self) -> JointReadings:
        return joint_readings(self.smap, self._readings)

    def _measured_q(self, r: JointReadings | None = None) -> np.ndarray:
        q = (r or self.joint_readings()).position
        if self.last_goals is not None and self.mode == "position":
            q = np.where(np.isfinite(q), q, self.last_goals.q_sent)
        if not np.all(np.isfinite(q)):
            # ServoBridge.start reads every servo before the first goal, so this is a bug, not a state
            missing = [n for n, v in zip(self.smap.joint_names, q, strict=True) if not np.isfinite(v)]
            raise BridgeError(f"no position known for {missing}: cannot hold them")
        return q

    def _brake_from(self, r: JointReadings | None, now_s: float) -> Brake:
        r = r or self.joint_readings()
        v = np.where(np.isfinite(r.velocity), r.velocity, 0.0)
        return Brake(self._measured_q(r), v, self.hold_decel, now_s, self._lower, self._upper)

    @property
    def stopped(self) -> bool:
        return bool(self.faults)

    # --- goals -----------------------------------------------------------------------------------
    def goals(self, now_s: float) -> Goals:
        """What to send this cycle: follow the fresh command, else hold; a stop holds for good."""
        cmd = self.command
        fresh = cmd is not None and now_s - self.command_t_s <= self.command_timeout_s
        if self._last_goals_s is not None and now_s >= self._last_goals_s:
            self.period_s += 0.1 * (now_s - self._last_goals_s - self.period_s)
        self._last_goals_s = now_s
        r = self.joint_readings() if self.mode == "current" else None
        if r is not None:
            k = min(1.0, HOLD_DESIGN_PERIOD_S / self.period_s) if self.period_s > 0 else 1.0
            kp, kd = self.hold_kp * (k * k), self.hold_kd * k
        if self.stopped or not fresh:
            if not self.holding or self._brake is None:
                self.holding = True
                self.hold_events += 1
                if self._brake is None or not self.stopped:
                    self._brake = self._brake_from(r, now_s)
            q_ref, v_ref = self._brake.at(now_s)
            if r is None:
                # the servo's own loop follows the braking goal at its speed (0 would be its maximum)
                g = safe_goals(self.smap, q_ref, np.maximum(np.abs(v_ref), HOLD_CREEP_RAD_S))
            else:
                q = np.where(np.isfinite(r.position), r.position, q_ref)
                v = np.where(np.isfinite(r.velocity), r.velocity, 0.0)
                tau = kp * (q_ref - q) + kd * (v_ref - v)
                g = safe_goals(self.smap, tau=tau, q_measured=q, v_measured=v, wall=(kp, kd))
        else:
            assert cmd is not None
            self.holding = False
            if r is None:
                g = safe_goals(self.smap, cmd.position, cmd.velocity if len(cmd.velocity) else None)
            else:
                g = safe_goals(self.smap, tau=cmd.effort, q_measured=r.position, v_measured=r.velocity,
                               wall=(kp, kd))
            for joint, msg in zip(g.clamped_joints, g.clamped, strict=True):
                self.clamped[joint] += 1
                self.last_clamp = msg
        self.last_goals = g
        return g

    def goal_packet_data(self, g: Goals) -> dict[int, bytes]:
        """The SYNC_WRITE's data per servo: Goal Position + Moving Speed (position mode) or Goal
        Current (current mode). Switched-off servos are left out, so a goal can never wake a servo
        the safe stop let go."""
        if self.mode == "current":
            cur = g.current_units
            return {i: (cur[i] & 0xFFFF).to_bytes(2, "little") for i in self._live_ids}
        pos, spd = g.position_counts, g.speed_units
        return {i: (pos[i] | spd[i] << 16).to_bytes(4, "little") for i in self._live_ids}

    # --- what is published -----------------------------------------------------------------------
    def joint_state(self, stamp_ns: int) -> JointState:
        r = self.joint_readings()
        return JointState(Header(Time.from_ns(stamp_ns)), self.smap.joint_names, r.position, r.velocity, r.effort)

    def diagnostics(self, extra: dict[str, str]) -> list[DiagnosticStatus]:
        """One status for the bridge and one per servo: voltage, temperature, load or current, error bits."""
        if self.faults:
            level, message = DiagnosticStatus.ERROR, "stopped: " + "; ".join(f.message for f in self.faults)
        elif self.holding:
            level, message = DiagnosticStatus.OK, "holding (no fresh command)"
        else:
            level, message = DiagnosticStatus.OK, "following commands"
        if level == DiagnosticStatus.OK and (self.commands_rejected or self.clamped):
            level = DiagnosticStatus.WARN
        values = dict(extra)
        values.update({
            "operating_mode": self.mode,
            "commands_accepted": str(self.commands_accepted),
            "commands_rejected": str(sum(self.commands_rejected.values())),
            **{f"rejected_{k}": str(v) for k, v in sorted(self.commands_rejected.items())},
            "last_rejection": self.last_rejection,
            **{f"clamped_{k}": str(v) for k, v in sorted(self.clamped.items())},
            "last_clamp": self.last_clamp,
            "hold_events": str(self.hold_events),
            "faults": "; ".join(f.message for f in self.faults),
        })
        g = self.last_goals
        if g is not None and self.mode == "position":
            # diagnostics never raise: a short list is reported as it is
            values["goal_sent"] = " ".join(f"{n}={v:.4f}"
                                           for n, v in zip(self.smap.joint_names, g.q_sent, strict=False))
        elif g is not None and g.tau_sent is not None:
            values["effort_sent"] = " ".join(f"{n}={v:.4f}"
                                             for n, v in zip(self.smap.joint_names, g.tau_sent, strict=False))
        out = [DiagnosticStatus(level, "servo_bridge", message, self.smap.model,
                                [KeyValue(k, v) for k, v in values.items()])]
        model = self.model
        for ident, s in self.servos.items():
            r = s.reading
            slevel = DiagnosticStatus.OK
            if model.hardware_faults(s.error, s.hardware_error) or any(f.servo_id == ident for f in self.faults):
                slevel = DiagnosticStatus.ERROR
            elif s.missed_in_a_row or s.temperature_c > self.temperature_limit_c - TEMPERATURE_WARN_MARGIN_C:
                slevel = DiagnosticStatus.WARN
            sv = {"voltage_v": f"{s.voltage_v:.1f}", "temperature_c": f"{s.temperature_c:.0f}"}
            if isinstance(model, MxModel):
                sv["current_a"] = f"{r.load * units.MX_CURRENT_UNIT_A:+.3f}" if r else "nan"
                sv["effort_nm"] = f"{model.effort_to_nm(r.load):+.3f}" if r else "nan"
                sv["hardware_error"] = ",".join(p2.hardware_error_names(s.hardware_error))
            else:
                sv["load_fraction"] = f"{model.effort_to_nm(r.load) / model.stall_torque_nm:+.3f}" if r else "nan"
            sv.update({"position_counts": str(r.position) if r else "",
                       "error_bits": ",".join(model.error_names(s.error)),
                       "error_bits_seen": ",".join(f"{k}:{v}" for k, v in sorted(s.error_bits_seen.items())),
                       "replies": str(s.replies), "missed": str(s.misses),
                       "torque": "off (safe stop)" if ident in self.torque_off_ids else "on"})
            if g is not None and ident in g.position_counts:
                sv["goal_counts"] = str(g.position_counts[ident])
            if g is not None and ident in g.current_units:
                sv["goal_current_units"] = str(g.current_units[ident])
            # the name is a path for tools (the replay's entity path): no spaces; the label rides along
            out.append(DiagnosticStatus(slevel, f"servo_bridge/servo_{ident}",
                                        ",".join(model.error_names(s.error)) or "ok", f"dynamixel:{ident}",
                                        [KeyValue("servo", self.smap.label(ident))] +
                                        [KeyValue(k, v) for k, v in sv.items()]))
        return out


@dataclass
class CycleResult:
    goals: Goals
    new_faults: list[Fault]
    missing: dict[int, str]


class ServoBridge:
    """The chain on one DynamixelBus: start (ping, check, configure), cycle, torque off."""

    def __init__(self, dxl: DynamixelBus, core: BridgeCore):
        self.dxl = dxl
        self.core = core
        self.smap = core.smap
        self.model = core.model
        self.table = self.model.table
        if dxl.proto is not self.model.protocol:
            raise BridgeError(f"the bus speaks {dxl.proto.__name__.rsplit('.', 1)[-1]}, but {self.model.name} servos "
                              f"speak Protocol {self.table.protocol}.0")
        self.cycles = 0
        ids = self.smap.servo_ids
        self.read_address, self.read_length = self.model.read_span
        self.goal_address, self.goal_length = self.model.goal_span(core.mode)
        # the cycle's request packets never change: built once, not every cycle
        proto = self.model.protocol
        self._sync_read = self.model.table.protocol == 2
        self._read_packets = {i: proto.read(i, self.read_address, self.read_length) for i in ids}
        self._sync_read_packet = proto.sync_read(self.read_address, self.read_length, ids) if self._sync_read else b""

    def ping_all(self) -> list[int]:
        """IDs of the servo map that do not answer a PING."""
        return [i for i in self.smap.servo_ids if self.dxl.ping(i) is None]

    def start(self) -> None:
        """Find every servo, check its model, configure it and hold it where it is, torque on.
        BridgeError names the missing or wrong servos; MissingServos (a BridgeError, worth retrying)
        also names a servo that stopped answering halfway through."""
        try:
            self._start()
        except NoReply as exc:
            raise MissingServos(f"{self.smap.label(exc.id)} stopped answering while the bridge configured the chain "
                                f"({exc.reason}: {exc.detail})") from None

    def _start(self) -> None:
        missing = self.ping_all()
        if missing:
            raise MissingServos(f"servo(s) {', '.join(self.smap.label(i) for i in missing)} did not answer a PING "
                              f"({len(self.smap.servo_ids) - len(missing)} of {len(self.smap.servo_ids)} did); "
                              "check the power supply, the daisy chain cable and the IDs")
        t = self.table
        wrong = []
        for i in self.smap.servo_ids:
            model, _ = self.dxl.read_register(i, t["MODEL_NUMBER"])
            if model != t.model_number:
                wrong.append(f"{self.smap.label(i)} is model {model}")
        if wrong:
            raise BridgeError(f"{'; '.join(wrong)}, but the servo map expects {t.model} (model {t.model_number})")
        if self.core.mode == "current":
            self._configure_current_mode()
        else:
            self._configure_position_mode()
        for _ in range(3):       # every servo must have been read before the first goal goes out
            _, unread, _ = self.cycle_read()
            if not unread:
                break
        else:
            raise MissingServos(f"no reading from {', '.join(self.smap.label(i) for i in unread)} at start: "
                              f"{'; '.join(unread.values())}")
        for i in self.smap.servo_ids:
            if i not in self.core.torque_off_ids:
                self._configure(i, "TORQUE_ENABLE", 1)

    def _write_if_different(self, ident: int, name: str, value: int) -> None:
        # EEPROM registers are written only when they differ: EEPROM wears out
        current, _ = self.dxl.read_register(ident, self.table[name])
        if current != value:
            self._configure(ident, name, value)

    def _configure_position_mode(self) -> None:
        t = self.table
        delay = self.smap.return_delay_us // 2
        for i in self.smap.servo_ids:
            _, spec = self.smap.servo(i)
            for name, value in (("STATUS_RETURN_LEVEL", 2), ("RETURN_DELAY_TIME", delay),
                                ("CW_ANGLE_LIMIT", spec.min_counts), ("CCW_ANGLE_LIMIT", spec.max_counts)):
                self._write_if_different(i, name, value)
            self._configure(i, "TORQUE_LIMIT", round(spec.torque_limit * t["TORQUE_LIMIT"].top))
            # hold where it is before the torque comes on, so nothing jumps
            pos, _ = self.dxl.read_register(i, t["PRESENT_POSITION"])
            self._configure(i, "GOAL_POSITION", min(max(pos, spec.min_counts), spec.max_counts))

    def _configure_current_mode(self) -> None:
        delay = self.smap.return_delay_us // 2
        for i in self.smap.servo_ids:
            _, spec = self.smap.servo(i)
            # Protocol 2.0 servos refuse EEPROM writes while the torque is on
            self._configure(i, "TORQUE_ENABLE", 0)
            for name, value in (("STATUS_RETURN_LEVEL", 2), ("RETURN_DELAY_TIME", delay),
                                ("OPERATING_MODE", MX_CURRENT_MODE), ("CURRENT_LIMIT", spec.current_limit_units)):
                self._write_if_different(i, name, value)
            # no torque until the first cycle's hold says how much
            self._configure(i, "GOAL_CURRENT", 0)

    def _configure(self, ident: int, name: str, value: int) -> None:
        err = self.dxl.write_register(ident, self.table[name], value)
        bad = self.model.refusal(err)     # hardware errors are the core's to act on, via the readings
        if bad:
            raise BridgeError(f"{self.smap.label(ident)} refused {name} = {value}: "
                              f"{', '.join(self.model.error_names(bad))}")

    def cycle_read(self) -> tuple[dict[int, Status], dict[int, str], list[Fault]]:
        replies: dict[int, Status] = {}
        missing: dict[int, str] = {}
        hardware: dict[int, int] = {}
        if self._sync_read:
            replies, missing = self.dxl.sync_read_packet(self._sync_read_packet, self.smap.servo_ids, self.read_length)
            for i, st in replies.items():
                # which hardware error an ALERT means: asked once, it stays latched until a reboot
                if self.model.needs_hardware_status(st.error) and not self.core.servos[i].hardware_error:
                    try:
                        hardware[i], _ = self.dxl.read_register(i, self.table["HARDWARE_ERROR_STATUS"])
                    except NoReply:
                        pass
        else:
            length = self.read_length
            for i, pkt in self._read_packets.items():
                try:
                    replies[i] = self.dxl.request(i, pkt, length)
                except NoReply as exc:
                    missing[i] = f"{exc.reason}: {exc.detail}"
        faults = self.core.update(replies, missing, hardware)
        for f in faults:
            if f.servo_id in self.core.torque_off_ids:
                try:
                    self.dxl.write_register(f.servo_id, self.table["TORQUE_ENABLE"], 0)
                except NoReply:
                    pass     # it stays in torque_off_ids and out of every goal packet
        return replies, missing, faults

    def cycle_write(self, now_s: float) -> Goals:
        """Decide the goals and sync-write them. The shell takes the newest command just before
        this, after the reads, so a command waits for at most the reads of one cycle."""
        g = self.core.goals(now_s)
        data = self.core.goal_packet_data(g)
        if data:
            self.dxl.sync_write(self.goal_address, self.goal_length, data)
        self.cycles += 1
        return g

    def cycle(self, now_s: float) -> CycleResult:
        """One bus cycle: read every servo, decide, sync-write the goals."""
        _, missing, faults = self.cycle_read()
        return CycleResult(self.cycle_write(now_s), faults, missing)

    def torque_off(self) -> None:
        """Every servo limp: one broadcast (no reply to wait for), then each servo asked and checked,
        so a servo that missed the broadcast is caught."""
        self.dxl.broadcast_register(self.table, "TORQUE_ENABLE", 0)
        for i in self.smap.servo_ids:
            try:
                self.dxl.write_register(i, self.table["TORQUE_ENABLE"], 0)
            except NoReply:
                pass

    def wire_bytes_per_cycle(self) -> int:
        """Bytes one cycle puts on the wire (requests and replies), for the wire-time limit."""
        proto = self.model.protocol
        n = len(self.smap.servo_ids)
        reply: int = proto.STATUS_FRAME + self.read_length
        if self._sync_read:
            reads = len(self._sync_read_packet) + n * reply
        else:
            reads = sum(len(p) for p in self._read_packets.values()) + n * reply
        write = len(proto.sync_write(self.goal_address, self.goal_length,
                                     {i: bytes(self.goal_length) for i in self.smap.servo_ids}))
        return reads + write
