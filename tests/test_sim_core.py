"""The simulated arm (services.sim.core): integer time, effort limits, the servo position loop,
hold, refused commands, and determinism.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from services.sim.core import CommandError, Simulator
from shared.config import load
from shared.messages import Header, JointCommand
from shared.robot import RobotModel

CFG = load()
URDF = CFG.robot.urdf_path
ARMATURE = CFG.robot.armature
NAMES = ["shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll", "gripper"]
URDF_EFFORT = np.array([1.5, 3.0, 3.0, 1.5, 1.5, 1.5])


def make_sim(**kw: object) -> Simulator:
    args: dict[str, object] = dict(armature=ARMATURE, initial_position=CFG.robot.initial_position)
    args.update(kw)
    return Simulator(URDF, **args)  # type: ignore[arg-type]


def effort_cmd(tau: np.ndarray | list[float], names: list[str] | None = None) -> JointCommand:
    return JointCommand(Header(), JointCommand.MODE_EFFORT, list(NAMES if names is None else names),
                        np.zeros(0), np.zeros(0), np.asarray(tau, float))


def position_cmd(q: np.ndarray | list[float], v: np.ndarray | list[float] | None = None) -> JointCommand:
    return JointCommand(Header(), JointCommand.MODE_POSITION, list(NAMES), np.asarray(q, float),
                        np.zeros(0) if v is None else np.asarray(v, float), np.zeros(0))


def pose(name: str, base: np.ndarray) -> np.ndarray:
    q = base.copy()
    for n, v in CFG.planner.poses[name].items():
        q[NAMES.index(n)] = v
    return q


def test_joints_limits_and_initial_state() -> None:
    sim = make_sim()
    assert sim.joint_names == NAMES
    np.testing.assert_array_equal(sim.effort_max, URDF_EFFORT)
    np.testing.assert_allclose(sim.lower, [-2.6, -np.pi / 2, -np.pi / 2, -1.7, -2.6, 0.0])
    np.testing.assert_allclose(sim.upper, [2.6, np.pi / 2, np.pi / 2, 1.9, 2.6, 0.03])
    js = sim.state()
    assert js.name == NAMES and js.header.stamp.ns == 0
    np.testing.assert_array_equal(js.position, [0, 0, 0, 0, 0, 0.02])
    np.testing.assert_array_equal(js.velocity, np.zeros(6))
    np.testing.assert_array_equal(js.effort, np.zeros(6))
    # the mimic finger starts where its constraint puts it
    mimic = sim.model.jnt_qposadr[sim.model.joint("gripper_mimic").id]
    assert sim.data.qpos[mimic] == 0.02
    # the armature of the configuration is in the MuJoCo model
    for n, a in ARMATURE.items():
        assert sim.model.dof_armature[sim.model.jnt_dofadr[sim.model.joint(n).id]] == a, n
    with pytest.raises(ValueError, match="unknown joints"):
        make_sim(initial_position={"elbow": 0.1})


@pytest.mark.parametrize(("dt_s", "dt_ns"), [(0.001, 1_000_000), (0.0005, 500_000), (0.0003, 300_000), (0.002, 2_000_000)])
def test_time_advances_by_exactly_dt_ns(dt_s: float, dt_ns: int) -> None:
    sim = make_sim(physics_dt_s=dt_s)
    assert sim.dt_ns == dt_ns and isinstance(sim.dt_ns, int)
    assert sim.model.opt.timestep == dt_s
    sim.apply(effort_cmd(np.zeros(6)))
    for k in range(1, 2001):
        sim.step()
        t = sim.state().header.stamp
        assert isinstance(t.sec, int) and isinstance(t.nanosec, int)
        assert t.ns == k * dt_ns and sim.time_ns == k * dt_ns, (k, t)
    # integer time does not drift, unlike the float sum MuJoCo keeps
    assert sim.time_ns == 2000 * dt_ns
    assert abs(sim.data.time - 2000 * dt_s) < 1e-9


def test_effort_above_the_limit_is_saturated() -> None:
    sim = make_sim()
    asked = np.array([10.0, -10.0, 4.0, -1.6, 100.0, -2.0])
    sim.apply(effort_cmd(asked))
    expected = np.array([1.5, -3.0, 3.0, -1.5, 1.5, -1.5])
    np.testing.assert_array_equal(sim.state().effort, expected)
    sim.step()
    np.testing.assert_array_equal(sim.state().effort, expected)
    # what MuJoCo applied is the saturated torque too
    applied = sim.data.actuator_force[sim._act]
    np.testing.assert_allclose(applied, expected, rtol=0, atol=1e-12)
    # within the limits, at rest, the command passes unchanged
    inside = np.array([0.5, -2.9, 2.9, 1.4, -1.4, 0.3])
    rest = make_sim()
    rest.apply(effort_cmd(inside))
    np.testing.assert_array_equal(rest.state().effort, inside)


def test_torque_falls_with_speed_as_a_dc_motor_does() -> None:
    from services.sim.core import servo_torque
    e_max, v_max = np.array([1.5]), np.array([6.0])
    lo, hi = np.array([-2.0]), np.array([2.0])
    q = np.zeros(1)
    # driving: full stall torque at rest, half at half the no-load speed, none at it, and beyond it
    # the back-EMF brakes even under a full forward command
    for v, allowed in ((0.0, 1.5), (3.0, 0.75), (6.0, 0.0), (9.0, -0.75)):
        assert servo_torque(np.array([5.0]), np.array([v]), q, e_max, v_max, lo, hi)[0] == pytest.approx(allowed)
    # braking (torque against the motion) gets the stall torque, no more; a zero command is zero
    assert servo_torque(np.array([-5.0]), np.array([3.0]), q, e_max, v_max, lo, hi)[0] == -1.5
    assert servo_torque(np.zeros(1), np.array([3.0]), q, e_max, v_max, lo, hi)[0] == pytest.approx(0.0)
    # at a limit, torque pushing further is refused; pulling back is not
    assert servo_torque(np.array([1.0]), np.zeros(1), hi, e_max, v_max, lo, hi)[0] == 0.0
    assert servo_torque(np.array([-1.0]), np.zeros(1), hi, e_max, v_max, lo, hi)[0] == -1.0


def test_full_effort_cannot_drive_a_joint_past_its_no_load_speed() -> None:
    sim = make_sim()
    tau = np.zeros(6)
    tau[0] = 1.5                       # yaw, full effort, for a whole second
    peak = 0.0
    for _ in range(1000):
        sim.apply(effort_cmd(tau))
        sim.step()
        peak = max(peak, sim.velocity[0])
        assert sim.velocity[0] <= sim.velocity_max[0] + 1e-9
    assert peak > 0.3 * sim.velocity_max[0], peak


def test_position_mode_saturates_too() -> None:
    sim = make_sim()
    sim.apply(position_cmd(sim.upper))          # a far goal: the servo model asks for more than the limit
    eff = sim.state().effort
    assert np.all(np.abs(eff) <= URDF_EFFORT), eff
    assert abs(eff[0]) == 1.5 and abs(eff[1]) == 3.0, eff


def test_position_mode_converges_to_a_reachable_goal(robot: RobotModel) -> None:
    sim = make_sim()
    goal = pose("pick", sim.position.copy())
    steps = round(2.0 / (sim.dt_ns * 1e-9))
    for _ in range(steps):
        sim.apply(position_cmd(goal))
        sim.step()
    assert sim.time_ns == 2_000_000_000
    q = sim.position.copy()
    err = np.abs(q - goal)
    # the servo loop is proportional: it settles where its torque balances gravity
    q_eq = goal - robot.gravity(q) / sim.servo_kp
    assert np.all(err < 0.05), f"after 2 s q={q.tolist()} goal={goal.tolist()} error={err.tolist()}"
    assert np.abs(q - q_eq).max() < 5e-3, f"q={q.tolist()} predicted equilibrium {q_eq.tolist()}"
    assert np.abs(sim.velocity).max() < 0.05, sim.velocity.tolist()
    # the yaw and roll axes carry no gravity load: they reach the goal closely
    assert err[0] < 1e-3 and err[4] < 1e-3, err.tolist()


def test_position_goal_outside_the_limits_is_clipped() -> None:
    sim = make_sim()
    sim.apply(position_cmd([5.0, 0, 0, 0, 0, 0.02]))
    clipped = make_sim()
    clipped.apply(position_cmd([2.6, 0, 0, 0, 0, 0.02]))
    np.testing.assert_array_equal(sim.state().effort, clipped.state().effort)


def test_position_mode_velocity_feeds_the_damping() -> None:
    sim = make_sim()
    q = sim.position.copy()
    sim.apply(position_cmd(q, np.array([1.0, 0, 0, 0, 0, 0])))
    assert sim.state().effort[0] == pytest.approx(sim.servo_kd * 1.0)
    sim.apply(position_cmd(q))
    assert sim.state().effort[0] == 0.0


def test_hold_brakes_the_arm_to_rest_and_keeps_it_there(robot: RobotModel) -> None:
    sim = make_sim()
    goal = pose("above_place", sim.position.copy())
    for _ in range(300):                   # move part of the way, then stop commanding
        sim.apply(position_cmd(goal))
        sim.step()
    assert np.abs(sim.velocity).max() > 0.1, "the arm should still be moving when the hold starts"
    efforts = []
    for _ in range(1500):
        sim.hold()
        sim.step()
        efforts.append(sim.state().effort.copy())
    brake = sim._hold
    q_end, v_end = brake.at(sim.time_ns * 1e-9)
    assert np.all(v_end == 0.0), "the braking reference ends at rest"
    # at rest where it braked to: gravity is taken out, so no droop below it
    assert np.abs(sim.velocity).max() < 0.01, sim.velocity.tolist()
    assert np.abs(sim.position - q_end).max() < 0.01, (sim.position - q_end).tolist()
    assert np.all(np.abs(np.array(efforts)) <= sim.effort_max + 1e-12), "within the effort limits throughout"
    # a new command ends the hold; the next hold brakes from the state then
    sim.apply(effort_cmd(np.zeros(6)))
    assert sim._hold is None
    for _ in range(50):
        sim.step()
    sim.hold()
    np.testing.assert_allclose(sim._hold.q0, sim.position)
    np.testing.assert_allclose(sim._hold.v0, sim.velocity)


@pytest.mark.parametrize("joint", ["shoulder_yaw", "shoulder_pitch", "elbow_pitch"])
def test_a_hold_at_full_speed_stops_without_ringing(joint: str) -> None:
    """The safe stop from ~2 rad/s (the AX-12A's no-load speed is 6.2): how fast it comes to rest,
    how far the joint goes past where it ends, and how often its velocity changes sign on the way.
    Holding the position the hold began at instead (what the sim did) overshoots it by 43-71 mrad and
    rings for 1.8-3.0 s with 21-23 velocity reversals."""
    sim = make_sim()
    j = NAMES.index(joint)
    v_cmd = np.zeros(6)
    v_cmd[j] = 2.2
    for _ in range(3000):   # at speed, as fast as the position loop takes it
        q = sim.position.copy()
        q[j] += 0.2
        sim.apply(position_cmd(q, v_cmd))
        sim.step()
        if abs(sim.velocity[j]) >= 2.0:
            break
    v0 = sim.velocity[j]
    assert abs(v0) >= 2.0
    qs, vs = [], []
    for _ in range(3000):
        sim.hold()
        sim.step()
        qs.append(sim.position.copy())
        vs.append(sim.velocity.copy())
    q, v = np.array(qs)[:, j], np.array(vs)[:, j]
    moving = np.flatnonzero(np.abs(v) > 0.01)
    rest_s = (moving[-1] + 1) * 1e-3 if len(moving) else 0.0
    overshoot_mrad = 1e3 * np.max((q - q[-1]) * np.sign(v0))
    reversals = int(np.sum(np.diff(np.sign(v[np.abs(v) > 1e-3])) != 0))
    print(f"{joint}: from {v0:.2f} rad/s at rest after {rest_s:.3f} s, {overshoot_mrad:.1f} mrad past where it "
          f"stopped, {reversals} reversals; peak {np.max(np.abs(v)):.2f} rad/s")
    assert np.max(np.abs(v)) <= abs(v0) * 1.02, "the hold never speeds the joint up"
    assert rest_s < 0.5, f"still moving {rest_s:.2f} s after the hold began"
    assert overshoot_mrad < 35.0, overshoot_mrad
    assert reversals <= 10, reversals
    assert np.all(np.abs(np.array(vs)[-100:]) < 0.01), "every joint at rest at the end"


def bad_commands() -> list[tuple[str, JointCommand, str]]:
    ok = np.full(6, 0.25)
    nan = ok.copy()
    nan[2] = np.nan
    inf = ok.copy()
    inf[4] = -np.inf
    return [
        ("wrong names", effort_cmd(ok, ["a", "b", "c", "d", "e", "f"]), "do not match"),
        ("reordered names", effort_cmd(ok, NAMES[::-1]), "do not match"),
        ("missing joint", effort_cmd(ok[:5], NAMES[:5]), "do not match"),
        ("extra joint", effort_cmd(np.full(7, 0.25), NAMES + ["gripper_mimic"]), "do not match"),
        ("short effort", effort_cmd(ok[:5]), "effort has 5 values for 6 joints"),
        ("long effort", effort_cmd(np.full(7, 0.1)), "effort has 7 values for 6 joints"),
        ("empty effort", effort_cmd(np.zeros(0)), "effort has 0 values for 6 joints"),
        ("NaN effort", effort_cmd(nan), r"effort is not finite for \['elbow_pitch'\]"),
        ("inf effort", effort_cmd(inf), r"effort is not finite for \['wrist_roll'\]"),
        ("NaN position", position_cmd(nan), r"position is not finite for \['elbow_pitch'\]"),
        ("short position", position_cmd(ok[:3]), "position has 3 values for 6 joints"),
        ("short velocity", position_cmd(ok, ok[:2]), "velocity has 2 values for 6 joints"),
        ("inf velocity", position_cmd(ok, inf), r"velocity is not finite for \['wrist_roll'\]"),
        ("unknown mode 2", JointCommand(Header(), 2, list(NAMES), ok, np.zeros(0), ok), "unknown command mode 2"),
        ("unknown mode 255", JointCommand(Header(), 255, list(NAMES), ok, np.zeros(0), ok), "unknown command mode 255"),
    ]


@pytest.mark.parametrize(("label", "cmd", "match"), bad_commands(), ids=[b[0] for b in bad_commands()])
def test_bad_commands_are_refused_and_leave_the_previous_torque(label: str, cmd: JointCommand, match: str) -> None:
    sim = make_sim()
    previous = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.05])
    sim.apply(effort_cmd(previous))
    sim.step()
    ctrl_before = sim.data.ctrl.copy()
    with pytest.raises(CommandError, match=match):
        sim.apply(cmd)
    np.testing.assert_array_equal(sim.state().effort, previous, err_msg=label)
    np.testing.assert_array_equal(sim.data.ctrl, ctrl_before, err_msg=label)
    sim.step()
    np.testing.assert_allclose(sim.data.actuator_force[sim._act], previous, atol=1e-12, err_msg=label)


def test_refused_command_does_not_end_a_hold() -> None:
    sim = make_sim()
    for _ in range(100):
        sim.apply(effort_cmd([0.3, 0.5, 0.0, 0.0, 0.0, 0.0]))
        sim.step()
    sim.hold()
    brake = sim._hold
    with pytest.raises(CommandError):
        sim.apply(effort_cmd(np.full(6, np.nan)))
    for _ in range(10):
        sim.step()
        sim.hold()
    assert sim._hold is brake, "the stop under way goes on"


def run_sequence(seed: int) -> list[bytes]:
    sim = make_sim()
    rng = np.random.default_rng(seed)
    out = []
    for k in range(1500):
        phase = (k // 100) % 3
        if phase == 0:
            sim.apply(effort_cmd(rng.uniform(-2.0, 2.0, size=6) * URDF_EFFORT))
        elif phase == 1:
            sim.apply(position_cmd(rng.uniform(sim.lower, sim.upper), rng.normal(size=6) * 0.1))
        else:
            sim.hold()
        sim.step()
        js = sim.state()
        out.append(js.encode() + sim.data.qpos.tobytes() + sim.data.qvel.tobytes() + sim.data.qacc.tobytes())
    return out


def test_same_commands_give_bit_identical_states() -> None:
    a, b = run_sequence(7), run_sequence(7)
    assert len(a) == len(b) == 1500
    for k, (x, y) in enumerate(zip(a, b)):
        assert x == y, f"step {k} differs"
    # and the sequence really moved the arm (a different seed gives a different run)
    c = run_sequence(8)
    assert a[-1] != c[-1]
    assert a[0] != a[-1]


def test_contact_with_the_table_keeps_the_arm_above_it() -> None:
    sim = make_sim()
    # drive the shoulder and elbow down with full effort: the table stops the arm
    for _ in range(1500):
        sim.apply(effort_cmd([0, 3.0, 3.0, 1.5, 0, 0]))
        sim.step()
    mujoco.mj_kinematics(sim.model, sim.data)
    zmin = min(sim.data.xpos[sim.model.body(b).id][2] for b in ("wrist_2_link", "tool_link", "gripper_guide_link"))
    assert zmin > -0.03, f"the arm went through the table: lowest body at z={zmin:.3f} m"
    assert np.all(np.isfinite(sim.data.qpos))
