"""The MuJoCo scene, generated from the same URDF Pinocchio reads: floor, table, the arm, actuators.

One torque actuator per actuated joint, limited to the URDF effort; position commands are turned
into torques by the sim's servo model, so both command modes meet the same limit. Mimic joints
become equality constraints (MuJoCo's URDF importer does this).

With a wall specification (`wall=`, shared/wall.py) the scene also holds the bricks, as free bodies
with contact and friction, and the feeder: each dispenser's magazine tower, the brick it presents in
its slot, and the rest of its magazine parked below the table (weightless and 10 cm apart, touching
nothing, until the sim's feeder puts one in the slot, see services/sim/bricks.py). The finger pads get rubber
friction, and the contact model is set up for holding things (see `add_wall`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco

from shared.robot import urdf_joints

if TYPE_CHECKING:
    from shared.wall import WallSpec

TABLE_HEIGHT_M = 0.02   # a thin table top under the base; the floor is below it
LIMIT_TIMECONST_S = 0.005


def build_spec(urdf_path: str | Path, *, table: bool = True, timestep_s: float = 0.001,
               mimic: bool = True, armature: dict[str, float] | None = None,
               wall: WallSpec | None = None, payload: Payload | None = None) -> mujoco.MjSpec:
    """The scene as an editable spec; `mimic=False` leaves mimic joints free (used by tests);
    `wall` adds the bricks and the feeder of a wall specification; `payload` a mass held by the arm."""
    spec = mujoco.MjSpec.from_file(str(urdf_path))
    spec.compiler.fusestatic = False     # keep fixed links (tool frame) as bodies
    spec.option.timestep = timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    if not mimic:
        for eq in list(spec.equalities):
            spec.delete(eq)
    world = spec.worldbody
    # The URDF's root link sits at the world origin: put the table top there, the floor below.
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1],
                   pos=[0, 0, -0.75], rgba=[0.3, 0.32, 0.35, 1])
    if table:
        world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.6, 0.6, TABLE_HEIGHT_M / 2],
                       pos=[0.2, 0, -TABLE_HEIGHT_M / 2 - 1e-4], rgba=[0.55, 0.4, 0.25, 1])
    world.add_light(pos=[0, 0, 2], dir=[0, 0, -1])
    # Sibling links (the two fingers on the gripper guide) touch by design; MuJoCo already skips
    # parent-child pairs, and this skips siblings.
    bodies = [b for b in spec.bodies if b.name != "world"]
    for i, a in enumerate(bodies):
        for b in bodies[i + 1:]:
            if a.parent is b.parent and a.parent.name != "world":
                spec.add_exclude(bodyname1=a.name, bodyname2=b.name)
    joints = {j.name: j for j in spec.joints}
    for j in joints.values():
        # a servo's end stop is hard: 5 ms constraint time constant (MuJoCo's default 20 ms lets a
        # joint arriving at full speed sink ~0.05 rad past its limit)
        j.solref_limit = [LIMIT_TIMECONST_S, 1.0]
    for name, value in (armature or {}).items():
        if name not in joints:
            raise ValueError(f"armature given for unknown joint {name!r}")
        joints[name].armature = value
    for j in urdf_joints(Path(urdf_path)):
        if j.mimic_of is None:
            act = spec.add_actuator(name=j.name, target=j.name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            act.gainprm[0] = 1.0
    if wall is not None:
        add_wall(spec, wall)
    if payload is not None and payload.mass_kg > 0:
        add_payload(spec, payload)
    return spec


@dataclass(frozen=True)
class Payload:
    """A rigid mass fixed to one of the arm's bodies (a brick in the gripper), with no geometry, so it
    changes the dynamics and nothing else."""
    body: str                                 # the body (URDF link) it is fixed to
    mass_kg: float
    com_m: tuple[float, float, float] = (0.0, 0.0, 0.0)   # its centre of mass in that body's frame
    size_m: tuple[float, float, float] = (0.04, 0.02, 0.015)   # a solid box of this size gives its inertia


PAYLOAD_BODY = "payload"


def add_payload(spec: mujoco.MjSpec, payload: Payload) -> None:
    parent = spec.body(payload.body)
    if parent is None:
        raise ValueError(f"payload body {payload.body!r} is not in the scene")
    x, y, z = payload.size_m
    m = payload.mass_kg
    parent.add_body(name=PAYLOAD_BODY, pos=list(payload.com_m), mass=m, explicitinertial=True,
                    inertia=[m / 12 * (y * y + z * z), m / 12 * (x * x + z * z), m / 12 * (x * x + y * y)])


# --- bricks and the feeder ------------------------------------------------------------------------

BRICK_PREFIX = "brick_"                  # brick bodies: brick_<kind>_<nn>, e.g. brick_full_03
HOUSING_PREFIX = "feeder_"               # dispenser towers: feeder_<kind>_housing
FINGER_BODIES = ("gripper_finger_left_link", "gripper_finger_right_link")
# Rubber finger pads on a brick: sliding friction 1.2 (rubber on fired clay is about 1 to 1.5),
# torsional 0.01 m so the brick cannot pivot about the line between the pads, condim 4 to have it.
PAD_FRICTION = (1.2, 0.01, 0.0001)
PAD_CONDIM = 4
# Holding a brick at a 1 N squeeze: MuJoCo's soft friction lets a held object creep. Elliptic cones
# with impratio 10 make friction stiff next to the normal force (a brick held against gravity creeps
# ten times less than with MuJoCo's defaults; MuJoCo documentation, "Contact"). What remains is a creep
# along the pads while the arm accelerates, which scales with the contacts' time constant and not with
# friction, squeeze or the noslip pass (measured: unchanged with noslip_iterations 10 or 50, which
# cost 110 us a step): the pads' contacts get the stiffest time constant that is stable at a 1 ms step
# (two steps), which halves it (1.3 -> 0.7 mm on the longest transfer at 8 rad/s^2; the planner also
# carries bricks at reduced acceleration, motion.carry_accel_scale).
IMPRATIO = 10.0
PAD_SOLREF = (0.002, 1.0)
TRAY_RIM_M = 0.01                        # a mobile feeder's tray beyond the presented brick, each side
TRAY_HALF_THICKNESS_M = 0.003
PARKED_Z_M = -0.3                        # the magazines below the table top (the floor is at -0.75)
# Bricks resting on the table or on each other sink into it by 0.2 mm at MuJoCo's default contact
# time constant; with the pads' 2 ms (and priority over the table, so their contacts use it) by
# about a hundredth of that.


def brick_name(kind: str, k: int) -> str:
    return f"{BRICK_PREFIX}{kind}_{k:02d}"


def yaw_quat(yaw_rad: float) -> list[float]:
    """MuJoCo's (w, x, y, z) for a rotation about z."""
    return [math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)]


def add_wall(spec: mujoco.MjSpec, wall: WallSpec, *, arm_prefix: str = "", feeder: mujoco.MjsBody | None = None,
             parked_z_m: float = PARKED_Z_M) -> None:
    """Bricks, dispenser towers, finger pads and the contact options of a wall scene.

    Each dispenser's first brick stands in its slot; the others are parked below the table with
    `gravcomp = 1`, 10 cm apart, so they touch nothing and cost the solver nothing until they are
    dispensed. (Their geoms must collide from the start: MuJoCo leaves geoms compiled without
    contact bits out of its bounding-volume hierarchy, so they could never be switched on.)
    On a mobile base (`feeder`: the body the dispensers ride on, in the arm's frame) every brick
    starts parked at `parked_z_m`, and the sim's feeder presents the first ones where the base is."""
    from shared.wall import brick_size, housing_box, magazine_counts, slot_pose

    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = IMPRATIO
    # The second finger follows the first through an equality constraint; at MuJoCo's default time
    # constant (20 ms) a 1 N squeeze lets it give 1.4 mm, which puts a held brick 0.7 mm off the tool's
    # centre line. The same stiff time constant as the pads makes it follow within 0.02 mm.
    for eq in spec.equalities:
        eq.solref = list(PAD_SOLREF)
    for g in spec.geoms:
        if g.parent is not None and g.parent.name in {arm_prefix + f for f in FINGER_BODIES}:
            g.friction = list(PAD_FRICTION)
            g.condim = PAD_CONDIM
            g.solref = list(PAD_SOLREF)
            g.priority = 2   # a pad's friction and stiffness win over the brick's
    world = spec.worldbody
    holder = feeder if feeder is not None else world
    mu = wall.brick.friction
    parked = 0
    for kind, count in magazine_counts(wall).items():
        if not count:
            continue
        box = housing_box(wall, kind)
        if box is not None:
            center, half, yaw = box
            holder.add_geom(name=f"{HOUSING_PREFIX}{kind}_housing", type=mujoco.mjtGeom.mjGEOM_BOX,
                           size=half.tolist(), pos=center.tolist(), quat=yaw_quat(yaw), rgba=[0.35, 0.45, 0.6, 1])
        size = brick_size(wall, kind)
        slot, slot_yaw = slot_pose(wall, kind)
        if feeder is not None:   # off the mount's plate a presented brick stands on the dispenser's tray
            holder.add_geom(name=f"{HOUSING_PREFIX}{kind}_tray", type=mujoco.mjtGeom.mjGEOM_BOX,
                            size=[size[0] / 2 + TRAY_RIM_M, size[1] / 2 + TRAY_RIM_M, TRAY_HALF_THICKNESS_M],
                            pos=[slot[0], slot[1], slot[2] - size[2] / 2 - TRAY_HALF_THICKNESS_M],
                            quat=yaw_quat(slot_yaw), rgba=[0.35, 0.45, 0.6, 1])
        for k in range(count):
            presented = k == 0 and feeder is None
            if presented:
                pos, quat = [slot[0], slot[1], slot[2] + 1e-4], yaw_quat(slot_yaw)
            else:
                pos, quat = [0.1 * (parked % 8), 0.1 * (parked // 8), parked_z_m], yaw_quat(0.0)
                parked += 1
            body = world.add_body(name=brick_name(kind, k), pos=pos, quat=quat,
                                  gravcomp=0.0 if presented else 1.0)
            body.add_freejoint(name=f"{brick_name(kind, k)}_free")
            body.add_geom(name=f"{brick_name(kind, k)}_geom", type=mujoco.mjtGeom.mjGEOM_BOX,
                          size=(size / 2).tolist(), mass=wall.brick.mass_kg, friction=[mu, 0.005, 0.0001],
                          solref=list(PAD_SOLREF), priority=1,
                          rgba=[0.72, 0.3, 0.18, 1] if kind == "full" else [0.8, 0.45, 0.25, 1])


def build_model(urdf_path: str | Path, edit: Callable[[mujoco.MjSpec], None] | None = None,
                **kw: object) -> mujoco.MjModel:
    """The compiled scene; `edit` changes the spec before it is compiled (services/sim/perturb.py)."""
    spec = build_spec(urdf_path, **kw)  # type: ignore[arg-type]  # build_spec's keywords, checked by its signature
    if edit is not None:
        edit(spec)
    model = spec.compile()
    # Actuators saturate at the joint effort limits (MuJoCo reads URDF effort into actfrcrange).
    for i in range(model.nu):
        jid = model.actuator_trnid[i, 0]
        lim = model.jnt_actfrcrange[jid]
        if lim[1] > lim[0]:
            model.actuator_ctrllimited[i] = 1
            model.actuator_ctrlrange[i] = lim
    return model
