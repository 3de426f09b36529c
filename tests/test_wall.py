"""Bricklaying without the bus: the wall specification and its validation (shared/wall.py), the pick
and place poses of every brick of several walls, the planner's collision-free transfers on seeded
random obstacle layouts (services/planner/bricklaying.py), the sim's feeder and contact counter
(services/sim/bricks.py), and the pick retry and abort in an in-process run (tools/lib/wall_run.py)."""

from __future__ import annotations

import math
from dataclasses import replace
from itertools import pairwise

import mujoco
import numpy as np
import pytest

from services.planner.bricklaying import (
    PlanningScene,
    WallBuilder,
    _Pose,
    brake_trajectory,
    check_lines,
    seed_planner,
    segment_valid,
)
from services.planner.limits import Limits
from services.sim.core import Simulator
from shared import config as config_mod
from shared.kinematics import ArmIK, arm_ik
from shared.robot import RobotModel
from shared.scene import brick_name, build_model
from shared.wall import (
    FINGER_TIP_BEYOND_TOOL_M,
    WallSpecError,
    check_layout,
    layout,
    load_spec,
    parse_spec,
    plan_wall,
    slot_pose,
    solve_down,
)
from tests.specs import edited_spec
from tools.lib.wall_run import build_in_process

LAUNCH = config_mod.load(config_mod.ROOT / "shared" / "config" / "bricklaying.toml")
URDF = LAUNCH.robot.urdf_path
BASE_TEXT = load_spec().source


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel(URDF, LAUNCH.robot.tool_frame, LAUNCH.robot.armature)


@pytest.fixture(scope="module")
def ik(robot: RobotModel) -> ArmIK:
    return arm_ik(robot)


def spec_with(**changes: object):
    """The default spec with changes given as section__key=value (feeder_full__spares: [feeder.full] spares)."""
    return edited_spec(BASE_TEXT, changes, "_")


# --- the specification --------------------------------------------------------------------------------

def test_default_spec_loads_and_plans(robot, ik):
    spec = load_spec()
    plan = plan_wall(spec, robot, ik)
    assert (spec.wall.courses, spec.wall.bricks_per_course, spec.wall.bond, spec.wall.ends) == (2, 4, "running", "half")
    assert [p.kind for p in plan.bricks] == ["full"] * 4 + ["half", "full", "full", "full", "half"]
    assert plan.magazine == {"full": 7 + 2, "half": 2 + 1}
    # the default brick is under a tenth of the arm's payload limit at this wall's poses
    assert spec.brick.mass_kg <= plan.payload_limit_kg / 10, plan.payload_limit_kg
    assert 0 < plan.worst_torque_ratio < 0.5


@pytest.mark.parametrize("text_change, needle", [
    ({"brick__length_m": 0.001}, "brick.length_m 0.001 must be within"),
    ({"brick__mass_kg": 0.0}, "brick.mass_kg 0.0 must be within"),
    ({"wall__courses": 0}, "wall.courses 0 must be within"),
    ({"wall__bond": "flemish"}, "wall.bond must be 'running' or 'stack'"),
    ({"wall__ends": "ragged"}, "wall.ends must be 'half' or 'stepped'"),
    ({"wall__joint_gap_m": -0.001}, "negative: neighbouring bricks would overlap"),
    ({"wall__joint_gap_m": 0.0005}, "below 1 mm"),
    ({"wall__origin_m": [0.2]}, "wall.origin_m [0.2] must be two finite numbers"),
    ({"feeder_full__spares": -1}, "feeder.full.spares -1 must be >= 0"),
    ({"feeder_half__housing_gap_m": 0.005}, "feeder.half.housing_gap_m 0.005 must be >= 0.015"),
    ({"motion__approach_m": 0.5}, "motion.approach_m 0.5 must be within"),
    ({"motion__finger_clearance_m": 0.012}, "leaves less than 5 mm"),
    ({"wall__unknown_key": 1}, "unknown key(s) ['unknown_key']"),
    ({"wall__courses": "two"}, "wall.courses must be an integer"),
])
def test_each_invalid_field_is_refused_by_name(text_change, needle):
    with pytest.raises(WallSpecError) as err:
        spec_with(**text_change).check()
    assert needle in str(err.value), (text_change, str(err.value))


def test_a_spec_without_site_sections_means_what_it_did():
    spec = load_spec()
    assert spec.site is None and spec.stations is None and spec.feeder.placement == "base"


@pytest.mark.parametrize("extra, needle", [
    ("[site]\nfloor = 0.0\n", "site: unknown key(s) ['floor']"),
    ("[site]\nsurface_height_m = -0.1\n", "site.surface_height_m -0.1 must be within [0, 1] m"),
    ("[site]\norigin_m = [80.0, 0.0]\n", "site.origin_m [80.0, 0.0] must lie within 50 m"),
    ("[site]\n[[site.obstacles]]\nname = \"a\"\nsize_m = [0.1, 0.1]\n",
     "site.obstacles[0].size_m [0.1, 0.1] must be three"),
    ("[site]\n[[site.obstacles]]\nname = \"a\"\n[[site.obstacles]]\nname = \"a\"\n",
     "name(s) ['a'] used more than once"),
    ("[site]\n[[site.posts]]\ncenter_m = [0.1, 0.2]\nradius_m = 0.0\n", "site.posts[0].radius_m 0.0 must be within"),
    ("[site]\n[[site.posts]]\nwhere = [0.1, 0.2]\n", "site.posts[0]: unknown key(s) ['where']"),
    ("[stations]\n", "[stations] needs a [site]"),
    ("[site]\n[stations]\nstandoff_m = [0.3, 0.2]\n", "stations.standoff_m [0.3, 0.2] must satisfy"),
    ("[site]\n[stations]\nclearance_m = 0.5\n", "stations.clearance_m 0.5 must be within [0, 0.3] m"),
    ("[site]\n[stations]\nreach_margin_m = 0.1\n", "stations.reach_margin_m 0.1 must be within"),
    ("[site]\n[stations]\nmax_count = 0\n", "stations.max_count 0 must be within [1, 50]"),
])
def test_each_invalid_site_field_is_refused_by_name(extra, needle):
    with pytest.raises(WallSpecError) as err:
        parse_spec(BASE_TEXT + "\n" + extra, "test")
    assert needle in str(err.value), (extra, str(err.value))


def test_feeder_placement_is_checked_and_a_site_leaves_the_layout_alone():
    with pytest.raises(WallSpecError, match=r"feeder.placement must be one of \['base', 'table'\], not 'roof'"):
        spec_with(feeder__placement="roof")
    spec = parse_spec(BASE_TEXT + "\n[site]\n[[site.posts]]\ncenter_m = [0.1, 0.4]\n[[site.posts]]\n"
                      "center_m = [0.1, -0.4]\nradius_m = 0.02\n", "test")
    assert [(p.center_m, p.radius_m) for p in spec.site.posts] == [([0.1, 0.4], 0.0125), ([0.1, -0.4], 0.02)]
    # a site changes nothing the fixed-base plan reads: the same layout
    assert [p.center_m.tolist() for p in layout(spec)] == [p.center_m.tolist() for p in layout(load_spec())]


@pytest.mark.parametrize("change, needle", [
    ({"wall__origin_m": [0.33, -0.085]}, "cannot take the tool-down pose"),                 # out of reach
    ({"wall__origin_m": [0.9, 0.0]}, "off the table"),
    ({"wall__origin_m": [0.0, -0.085]}, "overlaps the robot's base"),
    ({"feeder_full__position_m": [0.2, -0.02]}, "overlaps the wall"),
    ({"feeder_half__position_m": [0.085, 0.17]}, "feeder.half"),                              # onto the other dispenser
    ({"brick__mass_kg": 0.6}, "too heavy for the servos"),
    ({"brick__width_m": 0.06}, "opens to 30.0 mm"),
])
def test_a_wall_the_arm_cannot_build_is_refused_with_the_reason(robot, ik, change, needle):
    with pytest.raises(WallSpecError) as err:
        plan_wall(spec_with(**change), robot, ik)
    assert needle in str(err.value), (change, str(err.value))


def test_too_heavy_names_the_joint_the_pose_and_the_limit(robot, ik):
    with pytest.raises(WallSpecError) as err:
        plan_wall(spec_with(brick__mass_kg=0.6), robot, ik)
    msg = str(err.value)
    limit = plan_wall(load_spec(), robot, ik).payload_limit_kg
    assert "shoulder_pitch" in msg and "50% of its 3.0 N m" in msg and f"{limit:.3f} kg" in msg, msg
    # and a brick at the limit passes
    plan_wall(spec_with(brick__mass_kg=round(limit - 0.001, 3)), robot, ik)


def test_an_unsupported_brick_is_refused():
    spec = load_spec()
    bricks = layout(spec)
    top = bricks[-1]
    moved = replace(top, center_m=top.center_m + np.array([0.0, 0.03, 0.0]))   # hanging off the end
    with pytest.raises(WallSpecError, match="would not rest on the course below"):
        check_layout(spec, bricks[:-1] + [moved])


def test_a_straight_line_that_would_touch_the_feeder_is_refused(robot, ik):
    # a tall tower close to the slot, and the fingers opened wide: the descent brushes it
    spec = spec_with(feeder_full__housing_gap_m=0.015, motion__open_margin_m=0.012)
    plan = plan_wall(spec, robot, ik)
    with pytest.raises(WallSpecError,
                       match=r"straight pick line would bring gripper_finger_(left|right)_link into housing_full"):
        check_lines(plan, PlanningScene(URDF, plan, spec.motion.collision_margin_m))


# --- poses of every brick of several walls -------------------------------------------------------------

WALLS = {
    "default": {},
    "3x6 stepped": {"wall__courses": 3, "wall__bricks_per_course": 6, "wall__ends": "stepped",
                    "wall__origin_m": [0.19, -0.126]},
    "3x6 half": {"wall__courses": 3, "wall__bricks_per_course": 6, "wall__origin_m": [0.19, -0.126]},
    "stack 4x3": {"wall__courses": 4, "wall__bricks_per_course": 3, "wall__bond": "stack",
                  "wall__origin_m": [0.2, -0.06]},
    "slanted": {"wall__heading_deg": 60.0, "wall__origin_m": [0.15, -0.12], "wall__courses": 2,
                "wall__bricks_per_course": 3},
}


@pytest.mark.parametrize("name", sorted(WALLS))
def test_pick_and_place_poses_of_every_brick(robot, ik, name):
    spec = spec_with(**WALLS[name])
    plan = plan_wall(spec, robot, ik)
    L, g, h = spec.brick.length_m, spec.wall.joint_gap_m, spec.brick.height_m
    u = np.array([math.cos(math.radians(spec.wall.heading_deg)), math.sin(math.radians(spec.wall.heading_deg))])
    for task in plan.tasks:
        p = task.placement
        where = f"{name}: {p.label}"
        assert p.center_m[2] == pytest.approx(p.course * h + h / 2), where
        assert p.yaw_rad == pytest.approx(math.radians(spec.wall.heading_deg)), where
        slot, slot_yaw = slot_pose(spec, p.kind)
        for kind, grasp, center, yaw in (("pick", task.pick, slot, slot_yaw),
                                         ("place", task.place, p.center_m, p.yaw_rad)):
            for q_arm, target in ((grasp.q_tool, grasp.tool_m), (grasp.q_above, grasp.above_m)):
                q = robot.vector(dict(zip(plan.arm_joints, map(float, q_arm), strict=True)))
                assert not robot.limit_violations(q), (where, kind, robot.limit_violations(q))
                oMt = robot.tool_pose(q)
                np.testing.assert_allclose(oMt.translation, target, atol=1e-9, err_msg=f"{where} {kind}")
                x_axis, y_axis = oMt.rotation[:, 0], oMt.rotation[:, 1]
                np.testing.assert_allclose(x_axis, [0, 0, -1], atol=1e-9,
                                           err_msg=f"{where} {kind}: tool not pointing down")
                # the fingers close across the brick: tool y is perpendicular to the brick's length
                assert abs(y_axis @ np.array([math.cos(yaw), math.sin(yaw), 0.0])) < 1e-9, (where, kind)
            np.testing.assert_allclose(grasp.above_m - grasp.tool_m, [0, 0, spec.motion.approach_m], atol=1e-12)
            assert grasp.tool_m[2] == pytest.approx(center[2] - h / 2 + FINGER_TIP_BEYOND_TOOL_M
                                                    + spec.motion.finger_clearance_m
                                                    + (spec.motion.place_gap_m if kind == "place" else 0.0)), where
    # neighbours in a course are one joint gap apart; running bond courses are shifted
    for c in range(spec.wall.courses):
        row = sorted((p for p in plan.bricks if p.course == c), key=lambda p: float(p.center_m[:2] @ u))
        for a, b in pairwise(row):
            gap = float((b.center_m[:2] - a.center_m[:2]) @ u) - (a.size_m[0] + b.size_m[0]) / 2
            assert gap == pytest.approx(g), (name, c, a.label, b.label)
    if spec.wall.bond == "running" and spec.wall.ends == "half" and spec.wall.courses > 1:
        odd = [p for p in plan.bricks if p.course == 1]
        assert odd[0].kind == odd[-1].kind == "half" and odd[0].size_m[0] == pytest.approx((L - g) / 2)


def test_finger_tips_lie_where_the_spec_assumes():
    """FINGER_TIP_BEYOND_TOOL_M against the MuJoCo scene built from the URDF."""
    m = build_model(URDF)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    tool = m.body("tool_link").id
    R, p = d.xmat[tool].reshape(3, 3), d.xpos[tool]
    tips = []
    for name in ("gripper_finger_left_link", "gripper_finger_right_link"):
        b = m.body(name).id
        g = m.body_geomadr[b]
        c = R.T @ (d.geom_xpos[g] - p)
        tips.append(c[0] + m.geom_size[g][0])
    np.testing.assert_allclose(tips, FINGER_TIP_BEYOND_TOOL_M, atol=1e-9)


# --- collision-free transfers on random obstacle layouts ------------------------------------------------

def random_boxes(rng: np.random.Generator, plan, n: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Boxes on the table between the feeder and the wall, clear of both ends of the transfer."""
    keep_clear = [slot_pose(plan.spec, "full")[0][:2], plan.bricks[3].center_m[:2], np.zeros(2)]
    out = []
    while len(out) < n:
        r, a = rng.uniform(0.12, 0.24), rng.uniform(0.2, 1.0)
        c = np.array([r * math.cos(a), r * math.sin(a)])
        half = np.array([rng.uniform(0.008, 0.02), rng.uniform(0.008, 0.02), rng.uniform(0.02, 0.07)])
        if all(np.linalg.norm(c - k) > 0.06 for k in keep_clear):
            out.append((np.array([c[0], c[1], half[2]]), half, rng.uniform(0, math.pi)))
    return out


def test_transfers_are_collision_free_on_random_obstacle_layouts(robot, ik):
    seed_planner(0)
    spec = load_spec()
    plan = plan_wall(spec, robot, ik)
    lim = Limits.for_model(robot, LAUNCH.planner.max_velocity, LAUNCH.planner.max_acceleration, LAUNCH.planner.max_jerk)
    rrt_used = 0
    for seed in range(8):
        rng = np.random.default_rng(seed)
        scene = PlanningScene(URDF, plan, spec.motion.collision_margin_m, extra_boxes=random_boxes(rng, plan, 3))
        scene.set_scene(3, "full")          # three bricks laid, carrying the fourth
        builder = WallBuilder(plan, robot, ik, lim, scene, "time", plan_time_s=5.0)
        task = plan.tasks[3]
        start, goal = task.pick.q_above, task.place.q_above
        if not (scene.valid(start, spec.brick.width_m / 2) and scene.valid(goal, spec.brick.width_m / 2)):
            continue   # a layout that blocks an end of the transfer is not a planning problem
        direct_free = segment_valid(scene, start, goal, spec.brick.width_m / 2)
        traj = builder.transfer(_Pose(start, plan.grip_m), goal, True, f"seed {seed}")
        rrt_used += not direct_free
        q = np.array([p.positions for p in traj.points])
        np.testing.assert_allclose(q[0, :5], start, atol=1e-9)
        np.testing.assert_allclose(q[-1, :5], goal, atol=1e-9)
        # every sample, and the straight joint-space pieces between samples, touch nothing
        for k in range(len(q) - 1):
            for s in np.linspace(0.0, 1.0, 4):
                qk = q[k, :5] + s * (q[k + 1, :5] - q[k, :5])
                hits = scene.contacts(qk, spec.brick.width_m / 2, arm_threshold_m=0.0)
                assert not hits, f"seed {seed}: sample {k} + {s:.2f} collides: {hits}"
        for p in traj.points:
            assert np.all(np.abs(p.velocities) <= lim.velocity + 1e-9), f"seed {seed}: velocity limit"
    assert rrt_used >= 2, f"only {rrt_used} layouts needed RRT-Connect: the test does not exercise it"


def test_brake_comes_to_rest_within_the_limits(robot):
    lim = Limits.for_model(robot, 2.26, 8.0, 80.0)
    q = np.array([0.3, 0.2, 0.1, 1.2, 0.5, 0.01])
    v = np.array([2.0, -1.5, 1.0, 0.5, -2.0, 0.0])
    traj = brake_trajectory(robot, q, v, lim)
    last = traj.points[-1]
    np.testing.assert_allclose(last.velocities, 0.0, atol=1e-9)
    np.testing.assert_allclose(traj.points[0].velocities, v, atol=1e-9)
    assert traj.points[-1].time_from_start.s < 1.0
    for p in traj.points:
        assert not robot.limit_violations(p.positions)
        assert np.all(np.abs(p.accelerations) <= lim.acceleration + 1e-6)


# --- the sim's feeder and contact counter --------------------------------------------------------------

def test_the_feeder_presents_the_next_brick_after_one_is_taken():
    spec = spec_with(feeder__dispense_s=0.2)
    sim = Simulator(URDF, armature=LAUNCH.robot.armature, wall=spec)
    assert sim.bricks is not None
    slot = slot_pose(spec, "full")[0]
    first, second = sim.model.body(brick_name("full", 0)).id, sim.model.body(brick_name("full", 1)).id
    np.testing.assert_allclose(sim.data.xpos[first], slot + [0, 0, 1e-4], atol=1e-6)
    assert sim.data.xpos[second][2] < -0.1          # parked below the table
    qa = sim.model.jnt_qposadr[sim.model.body_jntadr[first]]
    sim.data.qpos[qa:qa + 3] += [0.0, 0.06, 0.0]     # taken away (pushed aside)
    for _ in range(150):
        sim.step()
    assert sim.data.xpos[second][2] < -0.1, "dispensed before feeder.dispense_s"
    for _ in range(200):
        sim.step()
    np.testing.assert_allclose(sim.data.xpos[second], slot, atol=5e-4)
    assert np.linalg.norm(sim.data.qvel[sim.model.jnt_dofadr[sim.model.body_jntadr[second]]:][:6]) < 1e-2
    poses = {t.child_frame_id for t in sim.bricks.poses(sim.time_ns).transforms}
    assert {brick_name("full", 0), brick_name("full", 1), brick_name("half", 0)} == poses


def test_arm_contacts_count_the_table_but_not_the_brick_in_the_jaw(robot, ik):
    spec = load_spec()
    plan = plan_wall(spec, robot, ik)
    sim = Simulator(URDF, armature=LAUNCH.robot.armature, wall=spec)
    assert sim.bricks is not None
    # fingers around the presented brick, closed on it: a grasp, not a collision
    task = plan.tasks[0]
    names = plan.arm_joints
    for n, v in zip(names, task.pick.q_tool, strict=True):
        sim.data.qpos[sim.model.jnt_qposadr[sim.model.joint(n).id]] = v
    for n in ("gripper", "gripper_mimic"):
        sim.data.qpos[sim.model.jnt_qposadr[sim.model.joint(n).id]] = spec.brick.width_m / 2 - 0.0005
    sim.data.qvel[:] = 0
    mujoco.mj_forward(sim.model, sim.data)
    sim.bricks._count_contacts()
    assert sim.data.ncon > 0 and sim.bricks.contacts.events == 0, sim.bricks.contacts.pairs
    # the same pose 1 cm lower: the finger tips go into the table
    q = task.pick.q_tool.copy()
    lower, _ = solve_down(ik, task.pick.tool_m - [0, 0, 0.01], task.pick.brick_yaw_rad, q, "test", task.pick.roll_rad)
    for n, v in zip(names, lower, strict=True):
        sim.data.qpos[sim.model.jnt_qposadr[sim.model.joint(n).id]] = v
    mujoco.mj_forward(sim.model, sim.data)
    sim.bricks._count_contacts()
    c = sim.bricks.contacts
    assert c.events >= 1 and any("table" in p for p in c.pairs), c.pairs
    sim.bricks._count_contacts()
    assert c.steps == 2 and c.events == len(c.active), "a lasting contact is one event"


# --- in-process runs: retry and abort --------------------------------------------------------------------

def one_brick(**changes: object):
    return spec_with(wall__courses=1, wall__bricks_per_course=1, **changes)


def take_away_first_brick(sim: Simulator) -> None:
    """Push the presented brick off its slot (far out on the table): the first pick finds nothing."""
    b = sim.model.body(brick_name("full", 0)).id
    qa = sim.model.jnt_qposadr[sim.model.body_jntadr[b]]
    sim.data.qpos[qa:qa + 2] = [0.55, 0.45]


def test_a_failed_pick_is_retried_and_counted_as_a_regrasp():
    # the dispenser refills 3 s after its brick went: between the first pick (~2.3 s) and the retry
    run = build_in_process(LAUNCH, one_brick(feeder__dispense_s=3.0), sim_setup=take_away_first_brick)
    r = run.report
    b = r.bricks[0]
    assert r.state == "succeeded", (r.message, run.notes)
    assert (b.outcome, b.attempts, b.regrasped) == ("placed", 2, True), b
    assert b.error_mm < 2.0 and abs(b.yaw_error_deg) < 1.0, b
    assert r.collisions == 0, r.collision_pairs
    assert r.drops == 1   # the brick pushed off the slot lies on the table


def test_the_task_aborts_clearly_when_picks_keep_failing():
    run = build_in_process(LAUNCH, one_brick(feeder__dispense_s=30.0), sim_setup=take_away_first_brick)
    r = run.report
    assert r.state == "aborted"
    assert "pick failed 2 time(s) at feeder.full" in r.message and "is the dispenser empty" in r.message, r.message
    assert r.bricks[0].outcome == "failed" and r.placed == 0
    assert r.collisions == 0, r.collision_pairs


# --- in-process and over the bus: the same sim --------------------------------------------------------------

class _Built(Exception):
    def __init__(self, sim: Simulator):
        self.sim = sim


def _stop_at_the_sim(sim: Simulator) -> None:
    raise _Built(sim)   # the sim as build_in_process made it; nothing runs


def test_the_in_process_run_builds_the_sim_the_sim_service_builds_payload_and_all():
    """sim.payload_kg (a mass only the sim knows) must weigh on the in-process arm as it does on the
    sim service's: both come from services/sim make_sim."""
    import threading

    from services.sim.__main__ import SimShell
    from tests.fakes import FakeBus

    def in_process(cfg: config_mod.Config) -> Simulator:
        with pytest.raises(_Built) as built:
            build_in_process(cfg, load_spec(cfg.sim.wall), sim_setup=_stop_at_the_sim)
        return built.value.sim

    def over_the_bus(cfg: config_mod.Config) -> Simulator:
        return SimShell(cfg, FakeBus(cfg, "sim"), threading.Event()).sim   # type: ignore[arg-type]

    light = config_mod.load(config_mod.ROOT / "shared" / "config" / "bricklaying.toml")
    heavy = config_mod.load(config_mod.ROOT / "shared" / "config" / "bricklaying.toml")
    heavy.sim.payload_kg, heavy.sim.payload_com_m = 0.05, [0.0, 0.0, 0.01]
    base_kg = float(over_the_bus(light).model.body_mass.sum())
    bus, local = over_the_bus(heavy), in_process(heavy)
    assert float(bus.model.body_mass.sum()) == pytest.approx(base_kg + 0.05, abs=1e-9)
    assert float(local.model.body_mass.sum()) == pytest.approx(float(bus.model.body_mass.sum()), abs=1e-12)
    assert local.model.nbody == bus.model.nbody
    np.testing.assert_array_equal(local.model.body_ipos, bus.model.body_ipos)   # the payload's centre too
    assert local.model.opt.timestep == bus.model.opt.timestep == heavy.sim.physics_dt_s
