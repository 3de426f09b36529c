"""The arm on the TurtleBot3 Waffle: the platform's description as MuJoCo builds it, the base's
drive core on its own, and the two together in the mobile scene (docs/mobile.md).

The figures docs/mobile.md reports are printed by these tests: `pytest -q -s tests/test_mobile.py`.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest

from services.base.core import (
    COUNTS_PER_REV,
    DiffDrive,
    DriveError,
    DriveLimits,
    WheelGeometry,
    angle_of,
    counts_of,
    ramp,
    wheel_speeds_rad_s,
)
from services.sim.core import Simulator
from services.sim.mobile import MobileSim
from shared import config
from shared.messages import JointCommand
from shared.mobile_scene import (
    ARM_PREFIX,
    BASE_PREFIX,
    WAFFLE_URDF,
    XM430_NO_LOAD_SPEED_RAD_S,
    build_mobile_model,
)

ARM_URDF = Path(__file__).resolve().parent.parent / "shared" / "robots" / "phantomx_reactor.urdf"
DT_S = 0.001
SETTLE_S = 0.3      # the platform and the arm settle on their contacts before anything moves


# --- the description ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return build_mobile_model(ARM_URDF)


def test_the_platform_as_built_has_the_published_mass_wheels_and_track(model: mujoco.MjModel) -> None:
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    platform_kg = sum(model.body_mass[b] for b in range(model.nbody) if model.body(b).name.startswith(BASE_PREFIX))
    assert platform_kg == pytest.approx(1.8, abs=1e-6)
    left, right = (model.body(BASE_PREFIX + f"wheel_{s}_link").id for s in ("left", "right"))
    assert np.linalg.norm(d.xpos[left] - d.xpos[right]) == pytest.approx(0.287, abs=1e-6)
    for w in (left, right):
        geom = next(g for g in range(model.ngeom) if model.geom_bodyid[g] == w and model.geom_contype[g])
        # the tyre as an ellipsoid of the wheel's radius and half its width (shared/mobile_scene.py)
        assert model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_ELLIPSOID
        assert model.geom_size[geom] == pytest.approx([0.033, 0.033, 0.009])
        assert d.xpos[w][2] == pytest.approx(0.033, abs=1e-6)      # the axle one radius above the floor
    # the published envelope: 306 mm wide (wheel outer faces), 141 mm high (the LDS-01's top)
    top = max(d.geom_xpos[g][2] + model.geom_size[g][1] for g in range(model.ngeom)
              if model.body(model.geom_bodyid[g]).name == BASE_PREFIX + "base_scan")
    width = 2 * (d.xpos[left][1] + model.geom_size[next(g for g in range(model.ngeom)
                                                        if model.geom_bodyid[g] == left)][2])
    assert top == pytest.approx(0.141, abs=0.001)
    assert width == pytest.approx(0.306, abs=0.002)
    assert d.xpos[model.body(BASE_PREFIX + "base_scan").id] == pytest.approx([-0.064, 0.0, 0.132])


def test_the_urdf_inertias_are_those_of_its_shapes() -> None:
    """Every link's inertia is the solid shape's of its collision geometry and mass."""
    for link in ET.parse(WAFFLE_URDF).getroot().findall("link"):
        inertial, geometry = link.find("inertial"), link.find("collision/geometry")
        if inertial is None or geometry is None:
            continue
        mass, inertia = inertial.find("mass"), inertial.find("inertia")
        assert mass is not None and inertia is not None
        m = float(mass.get("value", "nan"))
        got = [float(inertia.get(k, "nan")) for k in ("ixx", "iyy", "izz")]
        shape = geometry[0]
        if shape.tag == "box":
            a, b, c = (float(v) for v in shape.get("size", "").split())
            want = [m * (b * b + c * c) / 12, m * (a * a + c * c) / 12, m * (a * a + b * b) / 12]
        elif shape.tag == "cylinder":
            r, h = float(shape.get("radius", "")), float(shape.get("length", ""))
            want = [m * (3 * r * r + h * h) / 12] * 2 + [m * r * r / 2]
        else:
            want = [0.4 * m * float(shape.get("radius", "")) ** 2] * 3
        assert got == pytest.approx(want, rel=2e-3), link.get("name")


def test_the_arm_stands_on_the_mount_with_its_own_joints_and_limits(model: mujoco.MjModel) -> None:
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    assert d.xpos[model.body(ARM_PREFIX + "base_link").id] == pytest.approx([-0.064, 0.0, 0.166])
    fixed = Simulator(ARM_URDF, table=False)
    for i, n in enumerate(fixed.joint_names):
        j = model.joint(ARM_PREFIX + n).id
        assert model.jnt_range[j] == pytest.approx([fixed.lower[i], fixed.upper[i]])
        assert model.actuator_ctrlrange[model.actuator(ARM_PREFIX + n).id][1] == pytest.approx(fixed.effort_max[i])


def test_the_base_section_is_optional_and_checked(tmp_path: Path) -> None:
    assert not config.load().base.enabled      # every existing launch file: no base
    text = config.DEFAULT_CONFIG.read_text()
    good = tmp_path / "mobile.toml"
    good.write_text(text + '\n[base]\nurdf = "shared/robots/turtlebot3_waffle.urdf"\ncmd_timeout_s = 0.25\n')
    cfg = config.load(good)
    assert cfg.base.enabled and cfg.base.urdf_path == WAFFLE_URDF and cfg.base.cmd_timeout_s == 0.25
    sim = MobileSim.from_config(cfg)       # the arm of [robot], on the platform of [base]
    assert sim.joint_names == Simulator(cfg.robot.urdf_path, table=False).joint_names
    assert sim.mount_pose()[0] == pytest.approx([-0.064, 0.0, 0.166])
    with pytest.raises(ValueError, match="no \\[base\\] platform"):
        MobileSim.from_config(config.load())
    for bad, says in (('urdf = "nope.urdf"', "base.urdf"), ("wheel_friction = -1.0", "base.wheel_friction"),
                      ("cmd_timeout_s = 0.0", "base.cmd_timeout_s"), ("wheels = 2", "unknown key")):
        p = tmp_path / "bad.toml"
        p.write_text(text + f"\n[base]\n{bad}\n")
        with pytest.raises(config.ConfigError, match=says):
            config.load(p)


# --- the drive core on its own ------------------------------------------------------------------

def test_commands_are_clamped_to_the_waffles_limits() -> None:
    d = DiffDrive()
    assert d.command(0.0, 1.0, -5.0) == (0.26, -1.82)
    assert d.command(0.0, -0.1, 0.5) == (-0.1, 0.5)
    with pytest.raises(DriveError, match="not finite"):
        d.command(0.0, math.nan, 0.0)
    with pytest.raises(DriveError, match="cmd_timeout_s"):
        DiffDrive(cmd_timeout_s=0.0)


def test_the_ramp_keeps_to_the_acceleration_and_deceleration_limits() -> None:
    v, dt = 0.0, 0.001
    for _ in range(50):
        nv = ramp(v, 0.26, 2.5, 1.0, dt)
        assert nv - v == pytest.approx(2.5 * dt)
        v = nv
    assert v == pytest.approx(0.125)
    assert ramp(v, 0.0, 2.5, 1.0, dt) == pytest.approx(v - 1.0 * dt)      # slowing: the deceleration limit
    assert ramp(0.001, 0.0, 2.5, 2.5, dt) == 0.0                          # no overshoot through the target


def test_wheel_speeds_and_encoder_counts() -> None:
    g = WheelGeometry()
    assert wheel_speeds_rad_s(0.2, 0.0, g) == pytest.approx([0.2 / 0.033] * 2)
    left, right = wheel_speeds_rad_s(0.0, 1.82, g)
    assert right == -left == pytest.approx(1.82 * 0.287 / 2 / 0.033)
    assert counts_of(2 * math.pi) == COUNTS_PER_REV and counts_of(-1e-9) == -1
    assert angle_of(counts_of(1.0)) <= 1.0 < angle_of(counts_of(1.0) + 1)


def test_odometry_integrates_an_arc_as_turtlebot3_node() -> None:
    """Wheels turning at constant, different speeds: the pose lies on the circle they drive."""
    g = WheelGeometry()
    d = DiffDrive(geometry=g)
    wl, wr = 4.0, 6.0                        # rad/s
    v = g.radius_m * (wl + wr) / 2
    w = g.radius_m * (wr - wl) / g.separation_m
    for k in range(2001):
        t = k * 0.01
        d.update(t, np.array([wl * t, wr * t]))
    o = d.odometry
    t_end = 20.0
    assert o.theta_rad == pytest.approx(w * t_end, abs=2e-3)
    assert o.x_m == pytest.approx(v / w * math.sin(w * t_end), abs=1e-3)
    assert o.y_m == pytest.approx(v / w * (1 - math.cos(w * t_end)), abs=1e-3)


def test_the_watchdog_and_the_estop_in_the_core() -> None:
    d = DiffDrive(cmd_timeout_s=0.5)
    d.command(0.0, 0.2, 0.0)
    t = 0.0
    for _ in range(400):
        t += 0.001
        d.update(t, np.zeros(2))
    assert d.setpoint[0] == pytest.approx(0.2) and not d.watchdog_tripped
    for _ in range(200):                  # 0.6 s after the command
        t += 0.001
        d.update(t, np.zeros(2))
    assert d.watchdog_tripped and d.setpoint == (0.0, 0.0)
    d.command(t, 0.2, 0.0)
    d.estop()
    d.command(t, 0.2, 0.0)                # ignored while e-stopped
    assert d.target == (0.0, 0.0)
    with pytest.raises(DriveError, match="time went back"):
        d.update(t - 1.0, np.zeros(2))


# --- the base in the mobile scene ---------------------------------------------------------------

def standing(sim: MobileSim) -> None:
    """The arm held where it is by its servos."""
    sim.apply(JointCommand(name=list(sim.joint_names), mode=JointCommand.MODE_POSITION,
                           position=sim.position.copy(), velocity=np.zeros(len(sim.joint_names))))


def run(sim: MobileSim, drive: DiffDrive, seconds: float, twist: tuple[float, float] | None = None,
        command_period_s: float = 0.05) -> None:
    """Step the scene with the drive in the loop, commanding `twist` every `command_period_s`
    (None: no commands)."""
    every = round(command_period_s / DT_S)
    for k in range(round(seconds / DT_S)):
        t = sim.time_ns * 1e-9
        if twist is not None and k % every == 0:
            drive.command(t, *twist)
        sim.command_wheels(drive.update(t, sim.wheel_position_rad))
        sim.step()


def mobile(**kw: object) -> tuple[MobileSim, DiffDrive]:
    sim = MobileSim(ARM_URDF, initial_position={"gripper": 0.02}, **kw)  # type: ignore[arg-type]
    standing(sim)
    drive = DiffDrive()
    run(sim, drive, SETTLE_S)
    return sim, drive


def test_driving_straight_at_0_2_m_s_for_3_s() -> None:
    sim, drive = mobile()
    x0, y0, _ = sim.base_pose()
    run(sim, drive, 3.0, (0.2, 0.0))
    x, y, yaw = sim.base_pose()
    travelled = math.hypot(x - x0, y - y0)
    # 0.6 m less what the 2.5 m/s^2 ramp up costs (0.2^2 / 2 / 2.5 = 8 mm)
    assert travelled == pytest.approx(0.6 - 0.008, rel=0.02)
    o = drive.odometry
    odo_error_m = math.hypot(o.x_m - (x - x0), o.y_m - (y - y0))
    print(f"\nstraight 3 s at 0.2 m/s: travelled {travelled * 1000:.1f} mm, "
          f"odometry off by {odo_error_m * 1000:.2f} mm, heading {math.degrees(yaw):.3f} deg")
    assert odo_error_m < 0.01 * travelled
    assert abs(yaw) < math.radians(0.5)


def test_a_command_of_1_m_s_is_clamped_to_0_26() -> None:
    sim, drive = mobile()
    run(sim, drive, 2.0, (1.0, 0.0))
    assert drive.target == (0.26, 0.0)
    v, _ = sim.base_twist()
    print(f"\ncommanded 1 m/s: the base runs at {v:.4f} m/s "
          f"(wheels at {np.mean(sim.wheel_velocity_rad_s) / XM430_NO_LOAD_SPEED_RAD_S:.1%} of no-load speed)")
    assert v == pytest.approx(0.26, rel=0.03)


def test_a_turn_in_place_at_1_82_rad_s() -> None:
    sim, drive = mobile()
    x0, y0, _ = sim.base_pose()
    run(sim, drive, 1.5, (0.0, 1.82))
    _, w = sim.base_twist()
    x, y, _ = sim.base_pose()
    print(f"\nturn in place at 1.82 rad/s: yaw rate {w:.3f} rad/s, "
          f"centre moved {math.hypot(x - x0, y - y0) * 1000:.2f} mm")
    assert w == pytest.approx(1.82, rel=0.03)
    assert math.hypot(x - x0, y - y0) < 0.005


def test_acceleration_ramps_hold_in_the_scene() -> None:
    sim, drive = mobile()
    speeds = []
    for _ in range(150):
        run(sim, drive, 0.001, (0.26, 0.0), command_period_s=0.001)
        speeds.append(sim.base_twist()[0])
    # over 20 ms windows: the wheels' loops lag the ramp by a few ms and catch up
    accel = (np.array(speeds[20:]) - np.array(speeds[:-20])) / 0.02
    print(f"\nramp up to 0.26 m/s: peak acceleration over 20 ms {accel.max():.2f} m/s^2 (limit 2.5)")
    assert accel.max() < 2.5 * 1.1
    assert speeds[50] == pytest.approx(2.5 * 0.05, abs=0.02)   # on the ramp, not a step


def test_the_watchdog_stops_a_base_whose_commands_stop() -> None:
    sim, drive = mobile()
    run(sim, drive, 1.0, (0.2, 0.0))
    drive.command(sim.time_ns * 1e-9, 0.2, 0.0)       # the last command
    run(sim, drive, 0.5)
    assert sim.base_twist()[0] == pytest.approx(0.2, abs=0.01)   # still within the timeout
    decel_s = 0.2 / DriveLimits().linear_decel_m_s2
    run(sim, drive, decel_s + 0.05)
    assert drive.watchdog_tripped
    assert abs(sim.base_twist()[0]) < 0.01


def test_an_estop_stops_at_the_deceleration_limit_and_holds() -> None:
    sim, drive = mobile()
    run(sim, drive, 1.0, (0.26, 0.0))
    drive.estop()
    run(sim, drive, 0.26 / DriveLimits().linear_decel_m_s2 + 0.05, (0.26, 0.0))   # commands keep coming: ignored
    assert abs(sim.base_twist()[0]) < 0.01
    x0, _, _ = sim.base_pose()
    wheels0 = sim.wheel_position_rad.copy()
    run(sim, drive, 1.0, (0.26, 0.0))
    held_mm = abs(sim.base_pose()[0] - x0) * 1000
    print(f"\ne-stop: held within {held_mm:.3f} mm over 1 s")
    assert held_mm < 1.0
    assert np.abs(sim.wheel_position_rad - wheels0).max() < 0.02
    drive.release()
    run(sim, drive, 0.5, (0.1, 0.0))
    assert sim.base_twist()[0] == pytest.approx(0.1, abs=0.01)


def square(sim: MobileSim, drive: DiffDrive, side_m: float = 0.4) -> float:
    """Drive a square by odometry (counter-clockwise), stop, and return how far the odometry's
    pose is from the truth (m), both measured from where the square began."""
    x0, y0, yaw0 = sim.base_pose()
    o = drive.odometry
    for _ in range(4):
        sx, sy, th = o.x_m, o.y_m, o.theta_rad
        while math.hypot(o.x_m - sx, o.y_m - sy) < side_m - 0.2 ** 2 / (2 * 2.5):
            run(sim, drive, 0.01, (0.2, 0.0), command_period_s=0.01)
        run(sim, drive, 0.2, (0.0, 0.0), command_period_s=0.01)
        while o.theta_rad - th < math.pi / 2 - 1.0 ** 2 / (2 * 3.2):
            run(sim, drive, 0.01, (0.0, 1.0), command_period_s=0.01)
        run(sim, drive, 0.3, (0.0, 0.0), command_period_s=0.01)
    x, y, _ = sim.base_pose()
    c, s = math.cos(-yaw0), math.sin(-yaw0)
    tx, ty = c * (x - x0) - s * (y - y0), s * (x - x0) + c * (y - y0)
    return math.hypot(o.x_m - tx, o.y_m - ty)


def test_odometry_drift_on_a_square_comes_from_the_contacts() -> None:
    """The same square on a dry floor and on a slippery one: slip, and with it the odometry's error,
    grows as the tyres' friction falls below what the 2.5 m/s^2 ramps ask of them."""
    dry = square(*mobile())
    slippery = square(*mobile(wheel_friction=0.1))   # below the 0.26 the 2.5 m/s^2 ramps need
    print(f"\nsquare of 0.4 m sides: odometry off by {dry * 1000:.2f} mm (friction 0.8), "
          f"{slippery * 1000:.2f} mm (friction 0.1)")
    assert dry < 0.003
    assert slippery > 3 * dry


# the launch files' reflected rotor inertia of the AX-12As (shared/config/bricklaying.toml)
ARM_ARMATURE = {"shoulder_yaw": 1e-3, "shoulder_pitch": 2e-3, "elbow_pitch": 2e-3, "wrist_pitch": 1e-3,
                "wrist_roll": 1e-3, "gripper": 0.05}


def test_the_arm_moving_on_a_standing_base() -> None:
    """A shoulder lean and a yaw swing at the planner's speed and acceleration bounds, on the standing
    base and on the fixed base: how far the platform tilts, how far the tool strays from where the
    fixed-base arm puts it, and how much of that is the mount moving (what the controller's
    fixed-base model cannot see)."""
    kw = {"initial_position": {"gripper": 0.02}, "armature": ARM_ARMATURE}
    fixed = Simulator(ARM_URDF, table=False, **kw)  # type: ignore[arg-type]
    sim = MobileSim(ARM_URDF, **kw)  # type: ignore[arg-type]
    drive = DiffDrive()                   # no command: the wheels' loops hold the base still
    both = (fixed, sim)

    def step() -> None:
        sim.command_wheels(drive.update(sim.time_ns * 1e-9, sim.wheel_position_rad))
        fixed.step()
        sim.step()

    for s_ in both:
        standing(s_)  # type: ignore[arg-type]
    for _ in range(round(SETTLE_S / DT_S)):
        step()
    p0, r0 = sim.mount_pose()
    start = fixed.position.copy()
    # min-jerk moves of 1 s: peak 1.875 x amplitude rad/s and 5.77 x amplitude rad/s^2 (planner: 2.26, 8.0)
    amplitude_rad = np.array([1.2, 0.9, 0.0, 0.0, 0.0, 0.0])    # yaw swing, forward lean
    tilt, error, mount_error = [], [], []
    tool = fixed.model.body("tool_link").id
    for k in range(round(1.5 / DT_S)):
        s = min(k * DT_S, 1.0)
        goal = start + amplitude_rad * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
        vel = amplitude_rad * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4)
        for s_ in both:
            s_.apply(JointCommand(name=list(s_.joint_names), mode=JointCommand.MODE_POSITION, position=goal,
                                  velocity=vel))
        step()
        p, r = sim.mount_pose()
        tool_m = sim.tool_position_m()
        tilt.append(sim.base_tilt_rad())
        error.append(float(np.linalg.norm(tool_m - (p0 + r0 @ fixed.data.xpos[tool]))))
        # the tool where the arm's own joints put it, had the mount stayed where it stood
        mount_error.append(float(np.linalg.norm(tool_m - (p0 + r0 @ (r.T @ (tool_m - p))))))
    x, y, yaw = sim.base_pose()
    print(f"\narm swinging on the standing base: tilt up to {math.degrees(max(tilt)):.3f} deg; tool off the "
          f"fixed-base arm's by up to {max(error) * 1000:.2f} mm ({error[-1] * 1000:.2f} mm at rest), of which "
          f"the mount's motion {max(mount_error) * 1000:.2f} mm; base moved {math.hypot(x, y) * 1000:.2f} mm, "
          f"yawed {math.degrees(yaw):.3f} deg")
    assert max(tilt) < math.radians(0.5)
    assert max(error) < 0.002 and error[-1] < 0.0005
    assert max(mount_error) < 0.001


def test_braking_at_the_limit_with_the_arm_reaching_forward_lifts_the_casters() -> None:
    """Statics says when: the base pitches forward over its axle once a * h > g * x, with x how far
    the centre of mass is behind the axle and h its height. Reaching forward (upper arm and forearm
    level) puts it 21 mm behind at 0.13 m, so braking past ~1.6 m/s^2 lifts the casters; the
    e-stop's 2.5 m/s^2 does, 1.0 m/s^2 does not."""
    outstretched = {"shoulder_pitch": math.pi / 2, "elbow_pitch": -math.pi / 2, "gripper": 0.02}
    m = build_mobile_model(ARM_URDF)
    d = mujoco.MjData(m)
    for n, v in outstretched.items():
        d.qpos[m.jnt_qposadr[m.joint(ARM_PREFIX + n).id]] = v
    mujoco.mj_forward(m, d)
    com_x_m, _, com_z_m = d.subtree_com[m.body(BASE_PREFIX + "base_footprint").id]
    tip_accel_m_s2 = 9.81 * -com_x_m / com_z_m
    assert 1.0 < tip_accel_m_s2 < 2.5
    tilt_deg = {}
    for decel in (2.5, 1.0):
        sim = MobileSim(ARM_URDF, initial_position=outstretched, armature=ARM_ARMATURE)
        standing(sim)
        drive = DiffDrive(limits=DriveLimits(linear_decel_m_s2=decel))
        run(sim, drive, SETTLE_S)
        run(sim, drive, 1.0, (0.26, 0.0))
        drive.estop()
        tilts = []
        for _ in range(100):
            run(sim, drive, 0.01)
            tilts.append(sim.base_tilt_rad())
        tilt_deg[decel] = math.degrees(max(tilts))
        assert math.degrees(tilts[-1]) < 0.1       # back on its casters
    print(f"\narm reaching forward, centre of mass {-com_x_m * 1000:.1f} mm behind the axle "
          f"at {com_z_m * 1000:.0f} mm: "
          f"tips past {tip_accel_m_s2:.2f} m/s^2; e-stop from 0.26 m/s pitches {tilt_deg[2.5]:.2f} deg at 2.5 m/s^2, "
          f"{tilt_deg[1.0]:.3f} deg at 1.0 m/s^2")
    assert tilt_deg[2.5] > 0.5
    assert tilt_deg[1.0] < 0.1


def test_the_harness_refuses_bad_wheel_targets() -> None:
    sim = MobileSim(ARM_URDF)
    with pytest.raises(ValueError, match="2 finite values"):
        sim.command_wheels(np.array([0.1, math.inf]))
    with pytest.raises(ValueError, match="2 finite values"):
        sim.command_wheels(np.zeros(3))
    with pytest.raises(ValueError, match="wheel_timeout_s"):
        MobileSim(ARM_URDF, wheel_timeout_s=0.0)


def test_the_sims_watchdog_stops_wheels_whose_targets_stop_coming() -> None:
    """A drive that stops sending (its process killed mid-drive): the motors' targets drop to zero
    after the sim's wheel timeout and the base comes to rest under the motors' own loops."""
    sim, drive = mobile()
    run(sim, drive, 1.0, (0.2, 0.0))
    assert sim.base_twist()[0] == pytest.approx(0.2, rel=0.03)
    speeds = []
    for _ in range(round(0.6 / DT_S)):          # nothing commands the wheels any more
        sim.step()
        speeds.append(sim.base_twist()[0])
    timeout_steps = round(sim.wheel_timeout_s / DT_S)
    assert min(speeds[:timeout_steps]) > 0.19     # the last target held until the timeout
    stopped = next(k for k, v in enumerate(speeds) if abs(v) < 0.01)
    print(f"\nsim watchdog: base at rest {stopped} ms after its last wheel target (timeout "
          f"{sim.wheel_timeout_s * 1e3:.0f} ms)")
    assert sim.wheel_watchdog_trips == 1
    assert stopped * DT_S < sim.wheel_timeout_s + 0.3
    assert abs(speeds[-1]) < 0.005
