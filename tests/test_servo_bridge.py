"""The servo bridge against virtual servos: the virtual servo itself (pure), the bus master on a
scripted port (every kind of bad reply), the bridge core (watchdog, refusals, safe stop), the
bridge over a real pseudo-terminal with every injected fault, and the service as a process on a
real bus with the cable pulled and put back.
"""

from __future__ import annotations

import math
import time
from collections import deque
from pathlib import Path

import numpy as np
import pytest

from services.servo_bridge import protocol1 as p1
from services.servo_bridge import servo_map as sm
from services.servo_bridge import units
from services.servo_bridge.core import BridgeCore, BridgeError, CommandError
from services.servo_bridge.dxl import DynamixelBus, NoReply
from services.servo_bridge.packets import Reason, Status
from shared import config as config_mod
from shared import topics
from shared.bus import Bus
from shared.config import ROOT
from shared.messages import Header, JointCommand
from tests import rigs
from tests.conftest import wait_until
from tests.rigs import AX_MAP, REPLY_TIMEOUT_S
from tools.virtual_servos import PtyServoChain, VirtualChain, VirtualServo, _command, chain_from_servo_map

SERVO_MAP = AX_MAP
SMAP = rigs.servo_map(SERVO_MAP)
NAMES = SMAP.joint_names
E = p1.ErrorBit


def position_cmd(q: list[float] | np.ndarray, v: list[float] | None = None, names: list[str] | None = None,
                 mode: int = JointCommand.MODE_POSITION) -> JointCommand:
    return JointCommand(Header(), mode, list(NAMES if names is None else names), np.asarray(q, float),
                        np.zeros(0) if v is None else np.asarray(v, float), np.zeros(0))


# --- the virtual servo (pure) ---------------------------------------------------------------------

def frame(pkt: bytes):  # type: ignore[no-untyped-def]
    return p1.decode(pkt)


def status_of(reply: bytes | None) -> Status:
    assert reply is not None
    return p1.status(p1.decode(reply))


def test_virtual_servo_answers_like_an_ax12a() -> None:
    s = VirtualServo(3, 600)
    st = status_of(s.handle(frame(p1.ping(3))))
    assert (st.id, st.error, st.params) == (3, 0, b"")
    st = status_of(s.handle(frame(p1.read(3, 0, 3))))
    assert st.params == b"\x0c\x00\x18"                               # model 12, firmware
    st = status_of(s.handle(frame(p1.read(3, 36, 2))))
    assert int.from_bytes(st.params, "little") == 600
    # angle limits: a goal outside them is clamped and flagged
    limits = (200).to_bytes(2, "little") + (800).to_bytes(2, "little")
    assert status_of(s.handle(frame(p1.write(3, 6, limits)))).error == 0
    st = status_of(s.handle(frame(p1.write(3, 30, (900).to_bytes(2, "little")))))
    assert st.error == E.ANGLE_LIMIT and s.get("GOAL_POSITION") == 800
    # out of range for use: refused, nothing changes
    st = status_of(s.handle(frame(p1.write(3, 32, (3000).to_bytes(2, "little")))))
    assert st.error == E.RANGE and s.get("MOVING_SPEED") == 0
    assert status_of(s.handle(frame(p1.write(3, 36, b"\x00\x00")))).error == E.RANGE      # read-only
    assert status_of(s.handle(frame(p1.read(3, 49, 4)))).error == E.RANGE                 # past the table
    # instruction errors: unknown instruction, ACTION with nothing registered
    assert status_of(s.handle(frame(p1.instruction_packet(3, 0x42)))).error == E.INSTRUCTION
    assert status_of(s.handle(frame(p1.action(3)))).error == E.INSTRUCTION
    assert status_of(s.handle(frame(p1.reg_write(3, 30, (400).to_bytes(2, "little"))))).error == 0
    assert s.get("REGISTERED") == 1 and s.get("GOAL_POSITION") == 800
    assert s.handle(frame(p1.action())) is None and s.get("GOAL_POSITION") == 400       # broadcast: silent
    # status return level 1: WRITEs are not answered, READs and PINGs are
    s.handle(frame(p1.write(3, 16, b"\x01")))
    assert s.handle(frame(p1.write(3, 25, b"\x01"))) is None and s.get("LED") == 1
    assert s.handle(frame(p1.read(3, 25, 1))) is not None and s.handle(frame(p1.ping(3))) is not None


def test_virtual_servo_moves_first_order_at_its_moving_speed() -> None:
    s = VirtualServo(1, 200)
    s.handle(frame(p1.write(1, 24, b"\x01")))
    speed_units = 300                                              # 33.3 rpm = 3.49 rad/s
    s.handle(frame(p1.write(1, 30, (900).to_bytes(2, "little") + speed_units.to_bytes(2, "little"))))
    dt = 0.001
    for _ in range(100):
        s.step(dt)
    v = units.ax_speed_to_rad_s(s.get("PRESENT_SPEED"))
    assert v == pytest.approx(speed_units * units.AX_SPEED_UNIT_RAD_S, rel=0.01)   # slew-limited
    assert s.get("MOVING") == 1 and units.ax_load_to_fraction(s.get("PRESENT_LOAD")) > 0
    for _ in range(3000):
        s.step(dt)
    assert s.get("PRESENT_POSITION") == 900 and s.get("MOVING") == 0
    # near the goal the approach is first order: the error shrinks by exp(-dt / tau) per step
    s.handle(frame(p1.write(1, 30, (910).to_bytes(2, "little"))))
    e0 = 910 - s.position
    s.step(0.01)
    assert 910 - s.position == pytest.approx(e0 * math.exp(-0.01 / s.physics.time_constant_s), rel=1e-6)
    # 300 degrees of travel: never past count 1023
    s.handle(frame(p1.write(1, 30, (1023).to_bytes(2, "little") + b"\x00\x00")))
    for _ in range(1000):
        s.step(0.005)
    assert s.position <= 1023 and s.get("PRESENT_POSITION") == 1023


def test_virtual_servo_overload_and_overheating_shut_it_down() -> None:
    s = VirtualServo(2, 500)
    s.handle(frame(p1.write(2, 24, b"\x01")))
    s.blocked = True
    s.handle(frame(p1.write(2, 30, (700).to_bytes(2, "little"))))
    for _ in range(40):
        s.step(0.01)
    assert units.ax_load_to_fraction(s.get("PRESENT_LOAD")) == pytest.approx(1.0, abs=1e-3)
    assert not s.errors() & E.OVERLOAD, "overload only after the load stays saturated"
    for _ in range(20):
        s.step(0.01)
    st = status_of(s.handle(frame(p1.ping(2))))
    assert st.error & E.OVERLOAD and s.get("TORQUE_ENABLE") == 0   # SHUTDOWN (36) includes overload
    # rewriting the torque limit clears it, as on the real servo
    s.blocked = False
    s.handle(frame(p1.write(2, 34, (1023).to_bytes(2, "little"))))
    assert not s.errors() & E.OVERLOAD
    s.temperature_c = 75.0
    s.step(0.001)
    assert s.errors() & E.OVERHEATING and s.get("TORQUE_ENABLE") == 0
    assert status_of(s.handle(frame(p1.write(2, 24, b"\x01")))).error & E.OVERHEATING
    assert s.get("TORQUE_ENABLE") == 0, "torque cannot come back while it is too hot"


def test_chain_answers_only_its_ids_with_wire_timing_and_records_packets() -> None:
    chain = VirtualChain([VirtualServo(1), VirtualServo(2)], baud=1_000_000)
    bt = 10e-6
    (r,) = chain.feed(p1.read(2, 36, 8), 1.0)
    assert r.servo_id == 2 and p1.status(p1.decode(r.data)).id == 2
    # request 8 bytes + default return delay 500 us + reply 14 bytes, 10 bits a byte
    assert r.due_s == pytest.approx(1.0 + 8 * bt + 500e-6 + 14 * bt)
    assert chain.feed(p1.ping(7), 2.0) == []                      # nobody has ID 7
    assert chain.feed(p1.sync_write(30, 2, {1: b"\x00\x01", 2: b"\x00\x02"}), 3.0) == []
    assert chain.servos[2].get("GOAL_POSITION") == 0x200
    # a request that arrives while the wire is still busy waits for it
    chain.feed(p1.write(1, 5, b"\x00") + p1.write(2, 5, b"\x00"), 4.0)
    a, b = chain.feed(p1.ping(1) + p1.ping(2), 5.0)
    assert b.due_s - a.due_s == pytest.approx(6 * bt + 6 * bt)     # ping 2 on the wire, then its reply
    # a corrupted request is answered with the CHECKSUM bit by the servo it names
    bad = p1.ping(1)[:-1] + b"\x00"
    (r,) = chain.feed(bad, 6.0)
    assert p1.status(p1.decode(r.data)).error == E.CHECKSUM
    assert [x.reason for x in chain.rejected] == [Reason.CHECKSUM]
    assert [p.instruction for p in chain.received][:3] == [p1.Instruction.READ, p1.Instruction.PING,
                                                           p1.Instruction.SYNC_WRITE]
    assert [(i, g) for _, i, g in chain.goals()] == [(1, 0x100), (2, 0x200)]


def test_chain_fault_injection_pure() -> None:
    chain = VirtualChain([VirtualServo(1)], wire_timing=False)
    chain.corrupt_replies(1)
    (r,) = chain.feed(p1.ping(1), 0.0)
    with pytest.raises(p1.PacketError, match="checksum"):
        p1.decode(r.data)
    chain.drop_replies(1, 2)
    assert chain.feed(p1.ping(1), 0.1) == [] and chain.feed(p1.ping(1), 0.2) == []
    assert len(chain.feed(p1.ping(1), 0.3)) == 1
    chain.set_silent(1)
    assert chain.feed(p1.write(1, 25, b"\x01"), 0.4) == [] and chain.servos[1].get("LED") == 0
    with pytest.raises(KeyError, match="no virtual servo with ID 9"):
        chain.overheat(9)
    # a packet cut off for more than 100 ms is discarded, as the e-Manual says
    chain.set_silent(1, False)
    chain.feed(p1.ping(1)[:3], 1.0)
    chain.tick(1.2)
    assert chain.rejected[-1].reason == Reason.TRUNCATED
    assert len(chain.feed(p1.ping(1), 1.3)) == 1


def test_chain_command_line_faults(tmp_path: Path) -> None:
    with PtyServoChain(chain_from_servo_map(SERVO_MAP), tmp_path / "servos") as pty:
        for line in ("drop 3 2", "corrupt 4", "silent 6 on", "overheat 5 85", "block 2", "voltage 1 9.5"):
            assert _command(pty, line) == "ok", line
        c = pty.chain
        assert (c.faults[3].drop_replies, c.faults[4].corrupt_replies, c.faults[6].silent) == (2, 1, True)
        assert c.servos[5].temperature_c == 85 and c.servos[2].blocked and c.servos[1].voltage_v == 9.5
        assert _command(pty, "silent 6 off") == "ok" and not c.faults[6].silent
        with pytest.raises(ValueError, match="unknown command 'bogus'"):
            _command(pty, "bogus 1")
        with pytest.raises(KeyError, match="no virtual servo with ID 99"):
            _command(pty, "drop 99")
        assert _command(pty, "unplug") == "ok" and not Path(pty.path).exists()
        assert _command(pty, "replug") == "ok" and Path(pty.path).exists()
        assert _command(pty, "goals") == "[]"


# --- the bus master on a scripted port -------------------------------------------------------------

class ScriptedPort:
    """A port that answers each write with the next scripted bytes (None: silence)."""

    def __init__(self, replies: list[bytes | None], before: bytes = b""):
        self.replies = deque(replies)
        self.buf = bytearray(before)
        self.written: list[bytes] = []
        self.timeout = 0.0

    def write(self, data: bytes) -> int:
        self.written.append(bytes(data))
        if self.replies:
            r = self.replies.popleft()
            if r is not None:
                self.buf += r
        return len(data)

    def read(self, size: int = 1) -> bytes:
        out = bytes(self.buf[:size])
        del self.buf[:size]
        return out

    @property
    def in_waiting(self) -> int:
        return len(self.buf)


GOOD = p1.status_packet(4, 0, b"\x00\x02\x00\x00\x00\x00\x78\x1e")


@pytest.mark.parametrize("reply,reason", [
    (GOOD[:-1] + b"\x00", Reason.CHECKSUM),
    (GOOD[:9], Reason.TRUNCATED),
    (p1.status_packet(5, 0, GOOD[5:-1]), Reason.MISADDRESSED),
    (None, Reason.NO_REPLY),
    (b"\x01\x02\x03", Reason.GARBAGE),
    (p1.status_packet(4, 0, b"\x00\x02"), Reason.MALFORMED),
])
def test_bus_bad_replies_are_counted_with_a_reason(reply: bytes | None, reason: Reason) -> None:
    dxl = DynamixelBus(ScriptedPort([reply]))  # type: ignore[arg-type]
    with pytest.raises(NoReply) as exc:
        dxl.read(4, 36, 8)
    assert exc.value.reason == reason and exc.value.id == 4, (reply, exc.value)
    assert dxl.errors[reason] == 1, dxl.errors
    assert dxl.events[-1].reason == reason


def test_bus_recovers_the_good_reply_behind_bad_bytes() -> None:
    port = ScriptedPort([b"\xfe\x00" + p1.status_packet(5, 0, GOOD[5:-1]) + GOOD], before=b"\x13\x37" + GOOD)
    dxl = DynamixelBus(port)  # type: ignore[arg-type]
    st = dxl.read(4, 36, 8)
    assert st.params == GOOD[5:-1]
    assert dxl.errors == {Reason.GARBAGE: 2, Reason.MISADDRESSED: 1, Reason.LATE: 1}, dxl.errors
    assert port.written == [p1.read(4, 36, 8)]
    assert dxl.ping(9) is None and not dxl.errors[Reason.NO_REPLY], "an unanswered PING is not a bus error"


# --- the bridge core (pure) ------------------------------------------------------------------------

def read_status(ident: int, counts: int, error: int = 0, volts: int = 120, temp: int = 35) -> Status:
    return Status(ident, error, counts.to_bytes(2, "little") + b"\x00\x00\x00\x00" + bytes((volts, temp)))


def all_at(q: list[float], **errors: int) -> dict[int, Status]:
    g = sm.safe_goals(SMAP, q)
    return {i: read_status(i, c, errors.get(f"id{i}", 0)) for i, c in g.position_counts.items()}


def test_core_hold_brakes_a_moving_joint_to_rest_instead_of_pulling_it_back() -> None:
    """Commands go stale while the yaw turns at 1.5 rad/s: the goals run on ahead of where the hold
    began, slower each cycle, to where 10 rad/s^2 stops it (v0^2 / 2a = 112 mrad on), and stay
    there; the old hold sent the arm straight back to where it was when the commands stopped."""
    core = BridgeCore(SMAP, command_timeout_s=0.1, hold_decel_rad_s2=10.0)
    start = [0.1, 0.0, 0.2, 0.0, 0.0, 0.01]
    statuses = all_at(start)
    moving = units.rad_s_to_ax_speed(1.5)
    c1 = statuses[1].params
    statuses[1] = Status(1, 0, c1[:2] + moving.to_bytes(2, "little") + c1[4:])
    core.update(statuses, {})
    v0 = core.joint_readings().velocity[0]
    assert abs(abs(v0) - 1.5) < 0.02, v0
    core.accept(position_cmd(start), 0.0)
    core.goals(0.05)
    sent = [core.goals(0.2 + 0.01 * k) for k in range(40)]   # stale from 0.1 s on: the hold
    assert core.holding and core.hold_events == 1
    q = np.array([g.q_sent[0] for g in sent])
    speed = np.array([units.ax_moving_speed_to_rad_s(g.speed_units[1]) for g in sent])
    stop = start[0] + np.sign(v0) * v0 ** 2 / (2 * 10.0)
    assert np.all(np.diff(q) * np.sign(v0) >= -1e-9), "the goals never go back"
    assert abs(q[-1] - stop) < units.AX_RAD_PER_COUNT, (q[-1], stop)
    assert speed[0] > speed[5] > speed[10] and speed[-1] < 0.1, speed   # slower each cycle, to a creep
    np.testing.assert_allclose(q[-5:], q[-1])


def test_core_refuses_bad_commands_with_reasons() -> None:
    core = BridgeCore(SMAP)
    bad = [
        (position_cmd(np.zeros(6), mode=JointCommand.MODE_EFFORT), "mode", "take positions only"),
        (position_cmd(np.zeros(6), names=NAMES[::-1]), "joints", "do not match"),
        (position_cmd(np.zeros(5)), "length", "position has 5 values for 6 joints"),
        (position_cmd([0, 0, math.nan, 0, 0, 0]), "not_finite", "['elbow_pitch']"),
        (position_cmd(np.zeros(6), v=[0, 0, 0, math.inf, 0, 0]), "not_finite",
         "velocity is not finite for ['wrist_pitch']"),
    ]
    for cmd, _, text in bad:
        with pytest.raises(CommandError, match=text.replace("[", r"\[").replace("]", r"\]")):
            core.accept(cmd, 0.0)
    assert dict(core.commands_rejected) == {"mode": 1, "joints": 1, "length": 1, "not_finite": 2}
    assert core.command is None and core.commands_accepted == 0


def test_core_watchdog_holds_on_stale_commands() -> None:
    core = BridgeCore(SMAP, command_timeout_s=0.1)
    start = [0.1, 0.0, 0.2, 0.0, 0.0, 0.01]
    core.update(all_at(start), {})
    g = core.goals(0.0)                                  # no command yet: hold where it is
    assert core.holding and g.position_counts == sm.safe_goals(SMAP, start).position_counts
    core.accept(position_cmd([0.5, 0.2, -0.2, 0.3, 0.1, 0.02]), 1.0)
    g = core.goals(1.05)
    assert not core.holding and g.position_counts[1] == sm.safe_goals(SMAP, [0.5, 0, 0, 0, 0, 0]).position_counts[1]
    core.update(all_at([0.4, 0.15, -0.1, 0.25, 0.1, 0.02]), {})
    g = core.goals(1.2)                                  # 200 ms old: stale
    assert core.holding and core.hold_events == 2
    assert g.position_counts == sm.safe_goals(SMAP, [0.4, 0.15, -0.1, 0.25, 0.1, 0.02]).position_counts
    core.accept(position_cmd([0.0] * 5 + [0.0]), 1.3)
    core.goals(1.31)
    assert not core.holding


def test_core_clamps_and_reports_what_was_sent() -> None:
    core = BridgeCore(SMAP)
    core.update(all_at([0] * 6), {})
    core.accept(position_cmd([0, 0, 0, 2.5, 0, 0.05]), 0.0)
    g = core.goals(0.0)
    assert g.q_sent[3] == pytest.approx(SMAP.joints[3].upper, abs=units.AX_RAD_PER_COUNT)
    assert g.q_sent[5] == pytest.approx(0.03) and g.position_counts[8] == 512
    assert dict(core.clamped) == {"wrist_pitch": 1, "gripper": 1}
    values = {kv.key: kv.value for kv in core.diagnostics({})[0].values}
    assert "goal for gripper 0.0500 m is outside [0.0000, 0.0300]" in values["last_clamp"]
    assert values["clamped_wrist_pitch"] == "1" and values["goal_sent"].startswith("shoulder_yaw=0.0000")


def test_core_safe_stop_latches_and_switches_the_faulty_servo_off() -> None:
    core = BridgeCore(SMAP, max_missed_replies=3)
    here = [0.2, 0.1, -0.1, 0.3, 0.0, 0.01]
    core.update(all_at(here), {})
    core.accept(position_cmd([1.0, 0.5, 0.5, 0.5, 0.5, 0.02]), 0.0)
    (f,) = core.update(all_at(here, id4=int(E.OVERHEATING)), {})
    assert f.kind == "overheating" and f.servo_id == 4 and "ID 4 (elbow_pitch) reports OVERHEATING" in f.message
    assert core.update(all_at(here, id4=int(E.OVERHEATING)), {}) == [], "a latched fault is reported once"
    g = core.goals(0.0)
    assert core.stopped and g.position_counts == sm.safe_goals(SMAP, here).position_counts, "holds, ignores the command"
    assert 4 not in core.goal_packet_data(g) and set(core.goal_packet_data(g)) == set(SMAP.servo_ids) - {4}
    # a servo that stops answering: a fault after max_missed_replies in a row, not before
    for _ in range(2):
        assert core.update({}, {6: "no_reply: no reply within 200 ms"}) == []
    (f,) = core.update({}, {6: "no_reply: no reply within 200 ms"})
    assert f.kind == "silent" and "ID 6 (wrist_pitch) stopped answering: 3 replies missing in a row" in f.message
    diag = core.diagnostics({})
    assert diag[0].level == diag[0].ERROR, diag[0]
    assert "OVERHEATING" in diag[0].message and "stopped answering" in diag[0].message


# --- the bridge over a real pty ---------------------------------------------------------------------

Rig = rigs.Rig[VirtualServo]   # the `rig` fixture (tests/conftest.py): the Reactor's AX-12A chain, rigs.AX_RIG


def test_bridge_start_pings_configures_and_holds(rig: Rig) -> None:
    rig.pty.call(lambda c: c.servos[2].__setattr__("position", 600.0))
    rig.bridge.start()
    got = rig.pty.call(lambda c: list(c.received))
    pinged = [p.id for p in got if p.instruction == p1.Instruction.PING]
    assert pinged == SMAP.servo_ids
    for i in SMAP.servo_ids:
        s = rig.servo(i)
        _, spec = SMAP.servo(i)
        assert s.get("RETURN_DELAY_TIME") == 0 and s.get("TORQUE_ENABLE") == 1
        assert (s.get("CW_ANGLE_LIMIT"), s.get("CCW_ANGLE_LIMIT")) == (spec.min_counts, spec.max_counts)
    assert rig.servo(2).get("GOAL_POSITION") == 600, "goal = present position before torque on: nothing jumps"
    # EEPROM is left alone when it already holds the value: a second start writes no limits
    n_writes = sum(p.instruction == p1.Instruction.WRITE for p in got)
    rig.bridge.start()
    again = rig.pty.call(lambda c: list(c.received))[len(got):]
    limit_writes = [p for p in again if p.instruction == p1.Instruction.WRITE and p.params[0] in (5, 6, 8, 16)]
    assert limit_writes == [] and n_writes > 0
    assert not rig.bridge.dxl.errors, rig.bridge.dxl.errors


def test_bridge_names_missing_servos(rig: Rig) -> None:
    rig.pty.call(lambda c: (c.set_silent(6), c.set_silent(8)))
    with pytest.raises(BridgeError, match=r"servo\(s\) ID 6 \(wrist_pitch\), ID 8 \(gripper\) "
                                          r"did not answer a PING \(6 of 8 did\)"):
        rig.bridge.start()


def test_bridge_follows_commands_and_publishes_radians(rig: Rig) -> None:
    rig.bridge.start()
    q = np.array([0.5, 0.3, -0.4, 0.6, -0.2, 0.02])
    rig.core.accept(position_cmd(q, v=[2.0] * 5 + [0.05]), 0.0)
    rig.run_until(lambda: np.allclose(rig.core.joint_state(0).position, q, atol=0.01), "the arm to reach the command")
    js = rig.core.joint_state(123)
    assert js.name == NAMES and js.header.stamp.ns == 123
    g = sm.safe_goals(SMAP, q, [2.0] * 5 + [0.05])
    for i, c in g.position_counts.items():
        assert rig.servo(i).get("GOAL_POSITION") == c and rig.servo(i).get("MOVING_SPEED") == g.speed_units[i]
    assert rig.servo(3).get("GOAL_POSITION") == 1023 - rig.servo(2).get("GOAL_POSITION")
    assert not rig.core.faults and not rig.bridge.dxl.errors, (rig.core.faults, rig.bridge.dxl.errors)


def test_out_of_range_commands_never_move_a_servo_outside_its_limits(rig: Rig) -> None:
    rig.bridge.start()
    rng = np.random.default_rng(7)
    for _ in range(60):
        q = rng.uniform(-4, 4, 6)
        q[5] = rng.uniform(-0.05, 0.08)
        rig.core.accept(position_cmd(q, v=rng.uniform(0, 8, 6).tolist()), 0.0)
        rig.cycle()
    goals = rig.pty.call(lambda c: c.goals())
    assert goals, "goals were written"
    for _, i, goal in goals:
        _, spec = SMAP.servo(i)
        assert spec.min_counts <= goal <= spec.max_counts, \
            f"ID {i} sent goal {goal} outside [{spec.min_counts}, {spec.max_counts}]"
    for i in SMAP.servo_ids:
        _, spec = SMAP.servo(i)
        s = rig.servo(i)
        assert spec.min_counts - 1 <= s.position <= spec.max_counts + 1, f"ID {i} at {s.position}"
        assert s.get("GOAL_POSITION") >= spec.min_counts
    assert sum(rig.core.clamped.values()) > 0
    assert not any("ANGLE_LIMIT" in s.error_bits_seen for s in rig.core.servos.values()), \
        "the servos never had to clamp"


def test_garbage_and_stray_packets_on_the_line_are_counted(rig: Rig) -> None:
    rig.bridge.start()
    rig.pty.inject(b"\x00\x13\x37\xfe")
    wait_until(lambda: rig.port.in_waiting >= 4, 5, "the garbage to arrive")
    rig.cycle()
    assert rig.bridge.dxl.errors[Reason.GARBAGE] == 1
    rig.pty.inject(p1.status_packet(5, 0, b"\x00\x02"))
    wait_until(lambda: rig.port.in_waiting >= 8, 5, "the stray packet to arrive")
    rig.cycle()
    assert rig.bridge.dxl.errors[Reason.LATE] == 1
    assert not rig.core.faults


def test_corrupt_and_dropped_replies_are_counted_not_fatal(rig: Rig) -> None:
    rig.bridge.start()
    rig.pty.call(lambda c: (c.corrupt_replies(3, 1), c.drop_replies(7, 2)))
    rig.cycle(3)
    errs = rig.bridge.dxl.errors
    assert errs[Reason.CHECKSUM] == 1 and errs[Reason.NO_REPLY] == 2, errs
    assert rig.core.servos[3].misses == 1 and rig.core.servos[7].misses == 2
    assert not rig.core.faults, "two misses in a row stay below max_missed_replies"
    details = [e.detail for e in rig.bridge.dxl.events]
    assert any("packet for ID 3: checksum" in d for d in details), details


def test_silent_servo_stops_the_arm(rig: Rig) -> None:
    rig.bridge.start()
    rig.core.accept(position_cmd([0.3, 0, 0, 0, 0, 0.01]), 0.0)
    rig.cycle()
    rig.pty.call(lambda c: c.set_silent(6))
    rig.run_until(lambda: rig.core.stopped, "the safe stop")
    (f,) = rig.core.faults
    assert f.kind == "silent" and "ID 6 (wrist_pitch) stopped answering" in f.message
    before = rig.servo(1).get("GOAL_POSITION")
    rig.core.accept(position_cmd([-1.0, 0, 0, 0, 0, 0.01]), 0.0)
    rig.cycle(2)
    assert rig.servo(1).get("GOAL_POSITION") == before, "a stopped arm does not follow commands"


@pytest.mark.parametrize("fault,kind,ident", [
    ("overheat", "overheating", 4),
    ("voltage", "input_voltage", 1),
    ("block", "overload", 6),
])
def test_hardware_errors_stop_the_arm_and_say_why(rig: Rig, fault: str, kind: str, ident: int) -> None:
    rig.bridge.start()
    if fault == "overheat":
        rig.pty.call(lambda c: c.overheat(ident, 80.0))
    elif fault == "voltage":
        rig.pty.call(lambda c: c.set_voltage(ident, 16.0))
    else:
        rig.pty.call(lambda c: c.block(ident))
        rig.core.accept(position_cmd([0, 0, 0, 1.2, 0, 0.01]), 0.0)   # push the blocked wrist
    rig.run_until(lambda: rig.core.stopped, f"a {kind} stop")
    f = rig.core.faults[0]
    assert (f.kind, f.servo_id) == (kind, ident), rig.core.faults
    assert SMAP.label(ident) in f.message
    wait_until(lambda: rig.servo(ident).get("TORQUE_ENABLE") == 0, 5, "the faulty servo's torque off")
    n_before = len(rig.pty.call(lambda c: c.goals()))
    rig.cycle(2)
    later = rig.pty.call(lambda c: c.goals())[n_before:]
    assert later and ident not in {i for _, i, _ in later}, "no goal may wake the servo that was switched off"
    assert all(rig.servo(i).get("TORQUE_ENABLE") == 1 for i in SMAP.servo_ids if i != ident)


def test_pair_disagreement_is_a_fault(rig: Rig) -> None:
    rig.bridge.start()
    rig.pty.call(lambda c: c.block(5))
    rig.core.accept(position_cmd([0, 0, 0.8, 0, 0, 0.01]), 0.0)
    rig.run_until(lambda: rig.core.stopped, "the pair fault")
    f = rig.core.faults[0]
    assert f.kind == "pair" and "elbow_pitch: servos 4 and 5 disagree by" in f.message


def test_torque_off_reaches_every_servo(rig: Rig) -> None:
    rig.bridge.start()
    rig.bridge.torque_off()
    assert all(rig.servo(i).get("TORQUE_ENABLE") == 0 for i in SMAP.servo_ids)
    got = rig.pty.call(lambda c: list(c.received))
    assert any(p.id == p1.BROADCAST_ID and p.params == b"\x18\x00" for p in got), "one broadcast first"


# --- the service as a process on a real bus -----------------------------------------------------------

@pytest.mark.processes
def test_service_end_to_end_with_unplug_and_replug(make_config, services, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    link = tmp_path / "usb-servos"
    chain = chain_from_servo_map(SERVO_MAP)
    with PtyServoChain(chain, link) as pty:
        cfg_path = make_config({"run": {"time_mode": "realtime"}, "bus": {"await_services": []},
                                "servo_bridge": {"port": str(link), "reply_timeout_s": REPLY_TIMEOUT_S,
                                                 "command_timeout_s": 0.5, "reconnect_period_s": 0.1}})
        cfg = config_mod.load(cfg_path)
        services("router", cfg_path).wait_output("router listening")
        with Bus(cfg.bus, "test") as bus:
            states: list = []
            diags: list = []
            bus.subscribe(topics.JOINT_STATES, states.append)
            bus.subscribe(topics.DIAGNOSTICS, lambda m: diags.append(m) if m.status[0].name == "servo_bridge" else None)
            bridge = services("servo_bridge", cfg_path)
            bridge.wait_output("ready:", 30)
            wait_until(lambda: len(states) > 5, 20, "joint states from the bridge")
            assert states[-1].name == NAMES and len(states[-1].position) == 6
            pub = bus.publisher(topics.COMMAND)
            q = [0.4, 0.2, -0.3, 0.5, 0.1, 0.02]
            goal_1 = sm.safe_goals(SMAP, q).position_counts[1]

            def command_and_check() -> bool:
                pub.put(position_cmd(q))
                return pty.call(lambda c: c.servos[1].get("GOAL_POSITION")) == goal_1

            wait_until(command_and_check, 20, "the command to reach servo 1")
            wait_until(lambda: abs(states[-1].position[0] - q[0]) < 0.02, 20, "the joint state to follow")
            # the cable is pulled mid-run, then put back: the bridge says so and carries on
            pty.unplug()
            bridge.wait_output("lost", 20)
            time.sleep(0.1)   # let states already on their way arrive
            n = len(states)
            time.sleep(0.3)   # the port stays away a while: nothing may be published meanwhile
            assert len(states) == n, "no joint states while the port is gone"
            pty.replug()
            wait_until(lambda: bridge.output.count("ready:") >= 2, 30, "the bridge to reconnect")
            wait_until(lambda: len(states) > n + 5, 20, "joint states after the reconnect")
            wait_until(lambda: diags and diags[-1].status[0].level != diags[-1].status[0].ERROR
                       and any(kv.key == "reconnects" and kv.value == "1" for kv in diags[-1].status[0].values),
                       20, "diagnostics to report the reconnect")
            # a refused command is counted, with its reason
            pub.put(position_cmd(np.zeros(6), mode=JointCommand.MODE_EFFORT))
            bridge.wait_output("command refused", 20)
            code, took = bridge.interrupt()
        assert code == 0 and took < 5.0, bridge.output
        assert "torque off on every servo" in bridge.output
        assert all(pty.call(lambda c, i=i: c.servos[i].get("TORQUE_ENABLE")) == 0 for i in SMAP.servo_ids)


@pytest.mark.processes
def test_service_names_missing_servos_and_exits(make_config, services, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    link = tmp_path / "usb-servos"
    chain = chain_from_servo_map(SERVO_MAP)
    chain.set_silent(8)
    with PtyServoChain(chain, link):
        cfg_path = make_config({"bus": {"await_services": [], "wait_timeout_s": 1.0},
                                "servo_bridge": {"port": str(link), "reply_timeout_s": 0.05,
                                                 "reconnect_period_s": 0.1}})
        services("router", cfg_path).wait_output("router listening")
        bridge = services("servo_bridge", cfg_path)
        code = bridge.proc.wait(30)
    assert code == 1, bridge.output
    assert "ID 8 (gripper) did not answer a PING (7 of 8 did)" in bridge.output
    assert "check the power supply, the daisy chain cable and the IDs" in bridge.output


@pytest.mark.processes
def test_service_help_lists_topics() -> None:
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-m", "services.servo_bridge", "--help"], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "reads:" in out.stdout and topics.COMMAND.key in out.stdout
    assert topics.JOINT_STATES.key in out.stdout and topics.DIAGNOSTICS.key in out.stdout
