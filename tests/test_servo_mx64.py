"""MX-64 (Protocol 2.0) in current mode: the virtual MX-64 itself (pure: instructions, error numbers,
the motor model), the servo map's effort clamp, and the bridge in current mode over a real
pseudo-terminal -- effort commands become goal-current bytes on the wire, present current becomes
effort in the JointState, efforts are clamped, stale commands hold the arm with a PD in current,
hardware alarms stop it -- and the service as a process on a real bus.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from services.servo_bridge import protocol2 as p2
from services.servo_bridge import servo_map as sm
from services.servo_bridge import units
from services.servo_bridge.core import HOLD_DESIGN_PERIOD_S, BridgeCore, BridgeError, CommandError
from services.servo_bridge.packets import Reason
from shared import config as config_mod
from shared import topics
from shared.bus import Bus
from shared.messages import Header, JointCommand
from tests import rigs
from tests.conftest import wait_until
from tests.rigs import AX_MAP, MX_MAP, REPLY_TIMEOUT_S, URDF
from tools.virtual_servos import MxPhysics, PtyServoChain, VirtualChain, VirtualMX64, chain_from_servo_map

SMAP = rigs.servo_map(MX_MAP)
NAMES = SMAP.joint_names
N2 = p2.ErrorNumber
NM_PER_UNIT = units.MX_CURRENT_UNIT_A * units.MX_TORQUE_CONSTANT_NM_PER_A   # 4.92 mN m per Goal Current unit


def effort_cmd(tau: list[float] | np.ndarray, mode: int = JointCommand.MODE_EFFORT) -> JointCommand:
    return JointCommand(Header(), mode, list(NAMES), np.zeros(0), np.zeros(0), np.asarray(tau, float))


def st(reply: bytes | None) -> p2.Status:
    assert reply is not None
    return p2.status(p2.decode(reply))


def le(value: int, size: int) -> bytes:
    return (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")


# --- the virtual MX-64 (pure) -----------------------------------------------------------------------

def test_virtual_mx64_speaks_protocol_2_with_its_error_numbers() -> None:
    s = VirtualMX64(3, 2100)
    f = p2.decode
    ping = st(s.handle(f(p2.ping(3))))
    assert (ping.id, ping.error, ping.params[:2]) == (3, 0, le(311, 2))      # model number 311
    assert int.from_bytes(st(s.handle(f(p2.read(3, 132, 4)))).params, "little", signed=True) == 2100
    assert st(s.handle(f(p2.write(3, 11, b"\x00")))).error == 0               # current mode, torque off
    assert s.get("OPERATING_MODE") == 0
    assert st(s.handle(f(p2.write(3, 11, b"\x01")))).error == N2.RESULT_FAIL  # velocity mode: not modelled
    assert st(s.handle(f(p2.write(3, 132, le(5, 4))))).error == N2.ACCESS    # read-only
    assert st(s.handle(f(p2.write(3, 102, b"\x10")))).error == N2.DATA_LENGTH  # half a register
    assert st(s.handle(f(p2.write(3, 102, le(2000, 2))))).error == N2.DATA_RANGE  # beyond -1941..1941
    assert st(s.handle(f(p2.write(3, 38, le(500, 2))))).error == 0            # Current Limit 500
    assert st(s.handle(f(p2.write(3, 102, le(-600, 2))))).error == N2.DATA_LIMIT  # beyond the current limit
    assert s.get_signed("GOAL_CURRENT") == 0, "a refused write changes nothing"
    assert st(s.handle(f(p2.write(3, 102, le(-400, 2))))).error == 0 and s.get_signed("GOAL_CURRENT") == -400
    assert st(s.handle(f(p2.write(3, 64, b"\x01")))).error == 0
    assert st(s.handle(f(p2.write(3, 11, b"\x03")))).error == N2.ACCESS       # EEPROM with the torque on
    assert st(s.handle(f(p2.instruction_packet(3, 0x42)))).error == N2.INSTRUCTION
    # SYNC_READ / BULK_READ: answered only by the servos listed; SYNC_WRITE never answered
    assert s.handle(f(p2.sync_read(126, 4, [1, 2]))) is None
    assert len(st(s.handle(f(p2.sync_read(126, 21, [1, 3])))).params) == 21
    assert st(s.handle(f(p2.bulk_read([(1, 126, 2), (3, 146, 1)])))).params == bytes((30,))   # 30 C
    assert s.handle(f(p2.sync_write(102, 2, {3: le(-100, 2)}))) is None and s.get_signed("GOAL_CURRENT") == -100
    # status return level 1: WRITEs not answered, reads are
    s.handle(f(p2.write(3, 68, b"\x01")))
    assert s.handle(f(p2.write(3, 65, b"\x01"))) is None and s.get("LED") == 1
    assert s.handle(f(p2.read(3, 65, 1))) is not None


def test_virtual_mx64_motor_follows_its_current() -> None:
    ph = MxPhysics()
    s = VirtualMX64(1, 2048, physics=ph)
    for pkt in (p2.write(1, 11, b"\x00"), p2.write(1, 64, b"\x01"), p2.write(1, 102, le(200, 2))):
        assert st(s.handle(p2.decode(pkt))).error == 0
    s.step(0.001)
    i_a = 200 * units.MX_CURRENT_UNIT_A
    assert s.get_signed("PRESENT_CURRENT") == 200, "at rest the drive delivers the goal current"
    # the torque constant turns it into torque, the inertia into acceleration
    accel = (units.MX_TORQUE_CONSTANT_NM_PER_A * i_a) / ph.inertia_kg_m2
    assert s.velocity_rad_s == pytest.approx(accel * 0.001, rel=0.01)
    for _ in range(3000):
        s.step(0.001)
    # at speed the back-EMF leaves less voltage to drive current, so speed settles where the torque
    # balances the drag: below the 63 rpm no-load speed
    w = s.velocity_rad_s
    assert 0 < w < ph.no_load_speed_rad_s
    w_reported = units.mx_velocity_to_rad_s(s.get_signed("PRESENT_VELOCITY"))
    assert w_reported == pytest.approx(w, abs=units.MX_VELOCITY_UNIT_RAD_S)
    assert s.get_signed("PRESENT_POSITION") > 2048 + 1000
    # torque off: no current, the horn coasts
    s.handle(p2.decode(p2.write(1, 64, b"\x00")))
    s.step(0.001)
    assert s.get_signed("PRESENT_CURRENT") == 0
    # a push turns an unpowered horn; a blocked horn does not turn
    s2 = VirtualMX64(2, 2048)
    s2.external_torque_nm = 0.1
    for _ in range(100):
        s2.step(0.001)
    assert s2.get_signed("PRESENT_POSITION") > 2048
    s2.blocked = True
    before = s2.get_signed("PRESENT_POSITION")
    s2.step(0.01)
    assert s2.get_signed("PRESENT_POSITION") == before


def test_virtual_mx64_alarms_latch_until_reboot() -> None:
    s = VirtualMX64(4, 2048)
    for pkt in (p2.write(4, 11, b"\x00"), p2.write(4, 64, b"\x01")):
        s.handle(p2.decode(pkt))
    s.temperature_c = 85.0
    s.step(0.001)
    ping = st(s.handle(p2.decode(p2.ping(4))))
    assert ping.error & p2.ALERT and s.get("TORQUE_ENABLE") == 0         # Shutdown 52 includes overheating
    hw = st(s.handle(p2.decode(p2.read(4, 70, 1)))).params[0]
    assert p2.hardware_error_names(hw) == ["OVERHEATING"]
    s.temperature_c = 30.0
    s.step(0.001)
    assert s.errors() & p2.ALERT, "cooling does not clear a latched alarm"
    s.handle(p2.decode(p2.write(4, 64, b"\x01")))
    assert s.get("TORQUE_ENABLE") == 0, "no torque while the alarm is latched"
    s.handle(p2.decode(p2.reboot(4)))
    assert not s.errors() and s.get("HARDWARE_ERROR_STATUS") == 0
    # blocked at the current limit long enough: overload
    s.handle(p2.decode(p2.write(4, 64, b"\x01")))
    s.handle(p2.decode(p2.write(4, 102, le(1900, 2))))
    s.blocked = True
    for _ in range(1100):
        s.step(0.001)
    assert p2.hardware_error_names(s.get("HARDWARE_ERROR_STATUS")) == ["OVERLOAD"]


def test_chain_answers_a_sync_read_in_list_order_at_wire_speed() -> None:
    chain = VirtualChain([VirtualMX64(i) for i in (1, 2, 3)], baud=1_000_000)
    bt = 10e-6
    pkt = p2.sync_read(126, 21, [3, 1, 2])
    replies = chain.feed(pkt, 1.0)
    assert [r.servo_id for r in replies] == [3, 1, 2]
    reply_len = p2.STATUS_FRAME + 21
    # the request on the wire, then each servo's reply after its return delay (500 us by default)
    for k, r in enumerate(replies):
        assert r.due_s == pytest.approx(1.0 + len(pkt) * bt + (k + 1) * (500e-6 + reply_len * bt)), k
        assert len(p2.status(p2.decode(r.data)).params) == 21
    chain.set_silent(1)
    assert [r.servo_id for r in chain.feed(pkt, 2.0)] == [3, 2]
    # a CRC error is answered by the servo it names, with the CRC error number
    bad = bytearray(p2.ping(2))
    bad[-1] ^= 0xFF
    (r,) = chain.feed(bytes(bad), 3.0)
    assert p2.status(p2.decode(r.data)).error == N2.CRC and chain.rejected[-1].reason == Reason.CRC
    # a broadcast PING: everyone answers, lowest ID first
    assert [r.servo_id for r in chain.feed(p2.ping(p2.BROADCAST_ID), 4.0)] == [2, 3]


# --- the servo map's effort clamp (pure) -----------------------------------------------------------

def test_mx_servo_map_and_effort_goals() -> None:
    assert SMAP.model == "MX-64(2.0)" and SMAP.protocol == 2 and SMAP.mirror_sum == 4095
    sh = SMAP.joints[1]
    assert (sh.primary.id, sh.mirror.id) == (2, 3) and sh.effort_limit == 3.0     # the URDF's effort
    assert sh.primary.current_limit_units == round(0.5 * 1941)
    g = sm.safe_goals(SMAP, tau=[0.5, 1.0, -0.6, 0.2, 0.0, 0.5])
    c = g.current_units
    assert c[1] == round(0.5 / NM_PER_UNIT) == 102
    assert c[2] == round(0.5 / NM_PER_UNIT) and c[3] == -c[2], \
        "a pair shares the effort, the mirror turns the other way"
    assert c[4] == -c[5] == round(-0.3 / NM_PER_UNIT)
    # the gripper: 0.5 N at the fingers is a small torque at the horn (87 rad of horn per m)
    assert c[8] == round(0.5 / SMAP.joints[5].servo_rad_per_joint_unit / NM_PER_UNIT)
    np.testing.assert_allclose(g.tau_sent[:5], [0.5, 1.0, -0.6, 0.2, 0.0], atol=NM_PER_UNIT)
    assert g.clamped == () and np.all(np.isnan(g.q_sent))
    with pytest.raises(ValueError, match="effort for wrist_pitch is nan"):
        sm.safe_goals(SMAP, tau=[0, 0, 0, math.nan, 0, 0])
    with pytest.raises(ValueError, match="exactly one of them"):
        sm.safe_goals(SMAP, [0] * 6, tau=[0] * 6)


def test_effort_clamp_never_leaves_the_limits_seeded() -> None:
    rng = np.random.default_rng(11)
    lim = np.array([j.effort_limit for j in SMAP.joints])
    kp, kd = np.full(6, 8.0), np.full(6, 0.25)
    for trial in range(2000):
        tau = rng.uniform(-10, 10, 6) * rng.choice([0.01, 0.3, 1], 6)
        q = rng.uniform(-3.5, 3.5, 6)
        q[5] = rng.uniform(-0.01, 0.04)
        v = rng.uniform(-3, 3, 6)
        g = sm.safe_goals(SMAP, tau=tau, q_measured=q, v_measured=v, wall=(kp, kd))
        ctx = f"trial {trial}: tau = {tau.tolist()}, q = {q.tolist()}, v = {v.tolist()}"
        assert np.all(np.abs(g.tau_sent) <= lim + 1e-9 + NM_PER_UNIT * 90), ctx
        for jm in SMAP.joints:
            for s in jm.servos:
                assert abs(g.current_units[s.id]) <= s.current_limit_units, ctx
        slack = 1e-3 + NM_PER_UNIT * 90   # as in the bound on every |tau| above
        for i, jm in enumerate(SMAP.joints):
            # past a limit, nothing more outward than the wall allows
            if q[i] > jm.upper:
                assert g.tau_sent[i] <= max(0.0, kp[i] * (jm.upper - q[i]) - kd[i] * v[i]) + slack, ctx
            if q[i] < jm.lower:
                assert g.tau_sent[i] >= min(0.0, kp[i] * (jm.lower - q[i]) - kd[i] * v[i]) - slack, ctx
        outside = np.abs(tau) > lim
        assert set(np.array(NAMES)[outside]) <= set(g.clamped_joints), ctx


# --- the bridge in current mode over a real pty ---------------------------------------------------

Rig = rigs.Rig[VirtualMX64]


@pytest.fixture
def rig_spec() -> rigs.RigSpec[VirtualMX64]:
    """The `rig` fixture (tests/conftest.py) on the MX-64 chain, the bridge in current mode."""
    return rigs.MX_RIG


def test_start_puts_every_servo_in_current_mode(rig: Rig) -> None:
    rig.bridge.start()
    got = rig.pty.call(lambda c: list(c.received))
    for i in SMAP.servo_ids:
        s = rig.servo(i)
        assert (s.get("OPERATING_MODE"), s.get("CURRENT_LIMIT"), s.get("TORQUE_ENABLE")) == (0, 970, 1), i
        assert s.get("RETURN_DELAY_TIME") == 0
        writes = [p2.from_le(r.params[:2]) for r in got if r.id == i and r.instruction == p2.Instruction.WRITE]
        # torque off before the EEPROM writes, Goal Current 0 before the torque comes back on
        assert writes[0] == 64 and writes.index(102) < len(writes) - 1 and writes[-1] == 64, (i, writes)
    assert not rig.bridge.dxl.errors, rig.bridge.dxl.errors
    assert rig.bridge.wire_bytes_per_cycle() == len(p2.sync_read(126, 21, SMAP.servo_ids)) + 8 * (11 + 21) + \
        len(p2.sync_write(102, 2, {i: b"\x00\x00" for i in SMAP.servo_ids}))


def test_effort_command_becomes_goal_current_bytes_on_the_wire(rig: Rig) -> None:
    rig.bridge.start()
    rig.pty.call(lambda c: [c.block(i) for i in SMAP.servo_ids])     # keep every joint where it is
    tau = [0.5, 1.0, -0.6, 0.2, -0.1, 0.5]
    rig.core.accept(effort_cmd(tau), 0.0)
    address, data = rig.cycle_and_catch_write()
    assert address == 102                                    # Goal Current
    expect = {1: 102, 2: 102, 3: -102, 4: -61, 5: 61, 6: 41, 7: -20,
              8: round(0.5 / SMAP.joints[5].servo_rad_per_joint_unit / NM_PER_UNIT)}
    assert data == {i: le(u, 2) for i, u in expect.items()}, data
    assert {i: rig.servo(i).get_signed("GOAL_CURRENT") for i in expect} == expect
    # what the servos draw comes back as effort: present current -> N m through the torque constant
    rig.cycle(2)
    js = rig.core.joint_state(0)
    np.testing.assert_allclose(js.effort[:5], tau[:5], atol=2 * NM_PER_UNIT)
    assert js.effort[5] == pytest.approx(0.5, abs=2 * NM_PER_UNIT * SMAP.joints[5].servo_rad_per_joint_unit)
    assert not rig.core.faults and not rig.bridge.dxl.errors, (rig.core.faults, rig.bridge.dxl.errors)


def test_present_current_is_the_published_effort(rig: Rig) -> None:
    rig.bridge.start()
    # nobody commands anything: the bridge holds; a push on the elbow is resisted with current,
    # and the effort the bridge publishes is what the servos draw (both servos of the pair)
    rig.pty.call(lambda c: (c.push(4, 0.3), c.push(5, -0.3)))
    deadline = time.monotonic() + 20
    while True:
        rig.cycle(now_s=time.monotonic())
        js = rig.core.joint_state(0)
        # the hold's spring balances the push: 0.6 N m at the joint against 8 N m/rad (75 mrad of sag)
        if abs(js.effort[2] + 0.6) < 0.05 and abs(js.velocity[2]) < 0.05:
            break
        assert time.monotonic() < deadline, f"the hold never balanced the push: effort {js.effort}, v {js.velocity}"
    currents = {i: rig.servo(i).get_signed("PRESENT_CURRENT") for i in (4, 5)}
    assert js.effort[2] == pytest.approx((currents[4] - currents[5]) * NM_PER_UNIT, abs=3 * NM_PER_UNIT), currents
    assert rig.core.holding and rig.core.hold_events == 1


def test_effort_commands_are_clamped_and_reported(rig: Rig) -> None:
    rig.bridge.start()
    rig.pty.call(lambda c: [c.block(i) for i in SMAP.servo_ids])
    rig.core.accept(effort_cmd([9.0, -7.0, 0.0, 0.0, 0.0, 4.0]), 0.0)
    _, data = rig.cycle_and_catch_write()
    got = {i: int.from_bytes(d, "little", signed=True) for i, d in data.items()}
    assert got[1] == round(1.5 / NM_PER_UNIT), "yaw is cut to the URDF's 1.5 N m"
    assert got[2] == round(-1.5 / NM_PER_UNIT) == -got[3], "the shoulder pair shares the cut 3.0 N m"
    assert all(abs(u) <= 970 for u in got.values())
    assert dict(rig.core.clamped) == {"shoulder_yaw": 1, "shoulder_pitch": 1, "gripper": 1}
    values = {kv.key: kv.value for kv in rig.core.diagnostics({})[0].values}
    assert "effort for gripper 4.000 N is outside [-1.500, 1.500]" in values["last_clamp"]
    assert values["operating_mode"] == "current" and values["effort_sent"].startswith("shoulder_yaw=1.4")
    # refused outright: position commands, wrong lengths, NaN
    for cmd, text in ((effort_cmd(np.zeros(6), mode=JointCommand.MODE_POSITION), "take efforts only"),
                      (effort_cmd(np.zeros(5)), "effort has 5 values for 6 joints"),
                      (effort_cmd([0, 0, math.nan, 0, 0, 0]), r"not finite for \['elbow_pitch'\]")):
        with pytest.raises(CommandError, match=text):
            rig.core.accept(cmd, 0.0)
    assert dict(rig.core.commands_rejected) == {"mode": 1, "length": 1, "not_finite": 1}


def test_stale_commands_hold_the_arm_with_current(rig: Rig) -> None:
    """The watchdog in current mode holds position (a PD in current toward where the arm was), rather
    than sending Goal Current 0, which would let gravity take the arm and its brick down."""
    rig.bridge.start()
    rig.core.accept(effort_cmd([0.05, 0, 0, 0, 0, 0]), time.monotonic())
    deadline = time.monotonic() + 10
    while rig.servo(1).get_signed("PRESENT_POSITION") < 2048 + 30:   # the yaw turns under its effort
        assert time.monotonic() < deadline, "the yaw never moved under an effort command"
        rig.cycle(now_s=rig.core.command_t_s)
    # the commands stop; a steady push (gravity, a hand) acts on the yaw
    rig.pty.call(lambda c: c.push(1, -0.2))
    stale_s = rig.core.command_t_s + 0.2 - time.monotonic()    # the clock the bridge sees: commands 0.2 s old
    rig.cycle(now_s=time.monotonic() + stale_s)
    assert rig.core.holding and rig.core.hold_events == 1     # the command was fresh until now
    q_hold = rig.core._brake.end.copy()   # where the hold brakes it to
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:           # a second of the real clock: the servos move by it
        rig.cycle(now_s=time.monotonic() + stale_s)
    q = rig.core.joint_state(0).position
    # the push is taken by the hold's spring: 0.2 N m / 8 N m/rad = 25 mrad of sag, not a fall (the
    # hold softens when a busy machine slows the loop below 200 Hz: HOLD_DESIGN_PERIOD_S)
    k = min(1.0, HOLD_DESIGN_PERIOD_S / rig.core.period_s)
    sag = 0.2 / (8.0 * k * k)
    assert abs(q[0] - q_hold[0]) < 1.5 * sag + 0.01, (q, q_hold, rig.core.period_s)
    assert rig.servo(1).get_signed("GOAL_CURRENT") > 0, "the hold pushes back"
    # a limp servo under the same push would have run away
    limp = VirtualMX64(9, 2048)
    limp.external_torque_nm = -0.2
    for _ in range(500):
        limp.step(0.001)
    assert abs(limp.position - 2048) * units.MX_RAD_PER_COUNT > 0.5


def test_overheating_servo_stops_the_arm_in_current_mode(rig: Rig) -> None:
    rig.bridge.start()
    rig.core.accept(effort_cmd([0, 0.3, 0, 0, 0, 0]), 0.0)
    rig.cycle()
    rig.pty.call(lambda c: c.overheat(4, 85.0))
    deadline = time.monotonic() + 10
    while not rig.core.stopped:
        assert time.monotonic() < deadline, f"no safe stop; bus errors {dict(rig.bridge.dxl.errors)}"
        rig.cycle()
    f = rig.core.faults[0]
    assert (f.kind, f.servo_id) == ("overheating", 4) and "ID 4 (elbow_pitch) reports OVERHEATING at 85 C" in f.message
    assert rig.core.servos[4].hardware_error == p2.HardwareError.OVERHEATING
    wait_until(lambda: rig.servo(4).get("TORQUE_ENABLE") == 0, 5, "servo 4's torque off")
    n = len(rig.sync_writes())
    rig.cycle()
    rig.cycle_and_catch_write()
    later = rig.sync_writes()[n:]
    assert later and all(4 not in data for _, data in later), "no goal current for the servo switched off"
    assert all(rig.servo(i).get("TORQUE_ENABLE") == 1 for i in SMAP.servo_ids if i != 4)


def test_sync_read_names_the_silent_servo(rig: Rig) -> None:
    rig.bridge.start()
    rig.pty.call(lambda c: c.set_silent(6))
    replies, missing = rig.bridge.dxl.sync_read(126, 21, SMAP.servo_ids)
    assert sorted(replies) == [1, 2, 3, 4, 5, 7, 8] and list(missing) == [6]
    assert missing[6].startswith("no_reply") and rig.bridge.dxl.errors[Reason.NO_REPLY] == 1


def test_modes_must_suit_the_servos() -> None:
    with pytest.raises(BridgeError, match="current mode needs MX-64"):
        BridgeCore(sm.load(AX_MAP, URDF), mode="current")
    with pytest.raises(BridgeError, match="not available for MX-64"):
        BridgeCore(SMAP, mode="position")
    with pytest.raises(config_mod.ConfigError, match="operating_mode must be 'position' or 'current'"):
        config_mod.ServoBridgeConfig(operating_mode="torque").check()


# --- the service in current mode, as a process on a real bus --------------------------------------

@pytest.mark.processes
def test_service_in_current_mode_publishes_effort(make_config, services, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    link = tmp_path / "mx-servos"
    chain = chain_from_servo_map(MX_MAP)
    for i in chain.servos:
        chain.block(i)          # the joints stay put, so the effort comes back unchanged
    with PtyServoChain(chain, link) as pty:
        cfg_path = make_config({"run": {"time_mode": "realtime"}, "bus": {"await_services": []},
                                "servo_bridge": {"port": str(link), "servo_map": str(MX_MAP),
                                                 "operating_mode": "current", "reply_timeout_s": REPLY_TIMEOUT_S,
                                                 "command_timeout_s": 0.5}})
        cfg = config_mod.load(cfg_path)
        services("router", cfg_path).wait_output("router listening")
        with Bus(cfg.bus, "test") as bus:
            states: list = []
            bus.subscribe(topics.JOINT_STATES, states.append)
            bridge = services("servo_bridge", cfg_path)
            bridge.wait_output("ready:", 30)
            pub = bus.publisher(topics.COMMAND)
            tau = [0.4, -0.8, 0.6, 0.3, 0.0, 0.0]

            def command_and_check() -> bool:
                pub.put(effort_cmd(tau))
                return bool(states) and np.allclose(states[-1].effort, tau, atol=0.02)

            wait_until(command_and_check, 20, f"the effort {tau} in the joint states")
            assert pty.call(lambda c: c.servos[2].get_signed("GOAL_CURRENT")) == round(-0.4 / NM_PER_UNIT)
            code, _ = bridge.interrupt()
        assert code == 0, bridge.output
        assert "operating mode current" in bridge.output
        assert all(pty.call(lambda c, i=i: c.servos[i].get("TORQUE_ENABLE")) == 0 for i in SMAP.servo_ids)
