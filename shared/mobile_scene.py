"""The mobile scene in MuJoCo: the Reactor standing on a TurtleBot3 Waffle on a concrete floor.

The arm is shared/scene.py's `build_spec` (its actuators, mimic constraint and contact exclusions),
attached at the platform's `arm_mount` frame; the platform is the Waffle's URDF as a free body on
the floor, with no table. The wheels are hinge joints that touch the floor through MuJoCo's
contacts, so slip and odometry drift come from the contact physics; the ball casters are spheres
with almost no friction. Each wheel has a torque actuator limited to the XM430-W210's stall
torque; the torque-speed line of the motor is applied by the harness (services/sim/mobile.py), as
the sim does for the arm's servos. See docs/mobile.md.

MuJoCo names carry a prefix per robot, since both URDFs have a `base_link`: `waffle/...` for the
platform and `arm/...` for the arm.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco

from shared.scene import add_wall, build_spec, yaw_quat

if TYPE_CHECKING:
    from shared.wall import WallSpec

ROBOTS = Path(__file__).resolve().parent / "robots"
WAFFLE_URDF = ROBOTS / "turtlebot3_waffle.urdf"
BASE_PREFIX = "waffle/"
ARM_PREFIX = "arm/"
FREE_JOINT = BASE_PREFIX + "free"
FOOTPRINT_BODY = BASE_PREFIX + "base_footprint"
BASE_BODY = BASE_PREFIX + "base_link"
WHEEL_JOINTS = ("wheel_left_joint", "wheel_right_joint")   # URDF names; left first, as turtlebot3_node
CASTER_LINKS = ("caster_back_left_link", "caster_back_right_link")
MOUNT_FRAME = "arm_mount"
SCAN_FRAME = "base_scan"   # the LDS-01's frame in the Waffle's URDF

# The Waffle's wheel motors, Dynamixel XM430-W210-T at 12 V (ROBOTIS e-Manual, DYNAMIXEL X series
# table of stall torque and no-load speed: 3.0 N m at 12.0 V, 2.3 A; 77 rev/min at 12.0 V).
XM430_STALL_TORQUE_NM = 3.0
XM430_NO_LOAD_SPEED_RAD_S = 77.0 * 2.0 * math.pi / 60.0
# The motor's rotor seen at the wheel through the 212.6:1 gearbox (e-Manual, TurtleBot3 appendix
# DYNAMIXEL): an estimate, as the arm's AX-12A, of a ~1.5e-8 kg m^2 rotor times 212.6^2. It is most
# of what a wheel's velocity loop drives when its tyre slips.
XM430_GEAR_RATIO = 212.6
WHEEL_ARMATURE_KG_M2 = 1.5e-8 * XM430_GEAR_RATIO ** 2
# Rubber tyre on dry concrete: sliding friction about 0.6 to 0.85 in engineering tables (e.g. the
# Engineering ToolBox's friction coefficients); 0.8 is the dry, clean floor.
WHEEL_FRICTION = 0.8
# MuJoCo's soft contacts let a tyre under a steady traction force creep: at the default 20 ms time
# constant the casters' drag alone made the wheels turn 0.7 % more than the base moved, straight and
# in a turn (measured). A 5 ms time constant (five steps at 1 kHz) leaves 0.05 %, and the slip that
# remains is where friction runs out.
TYRE_SOLREF = (0.005, 1.0)
# A ball caster rolls: what resists is rolling resistance, not sliding friction; 0.01 stands for it.
CASTER_FRICTION = 0.01
FOOTING_RIM_M = 0.005       # a footing's edge beyond the wall's first course, each side
POST_HEIGHT_M = 0.30         # a fiducial post stands above the scan plane (the LDS-01 at 0.132 m)
PARKED_HIGH_Z_M = 2.0        # a mobile scene's magazines wait in the air, above everything on the site


def build_mobile_spec(arm_urdf: str | Path, base_urdf: str | Path = WAFFLE_URDF, *, timestep_s: float = 0.001,
                      armature: dict[str, float] | None = None, wheel_friction: float = WHEEL_FRICTION,
                      start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                      mount_frame: str = MOUNT_FRAME, wall: WallSpec | None = None) -> mujoco.MjSpec:
    """The editable mobile scene: floor, the platform as a free body at `start_pose` (x m, y m,
    yaw rad), the arm on its mount, a torque actuator per wheel and per arm joint. With a `wall`
    that has a [site], the site's obstacles and posts stand on the floor, and the feeder rides on
    the mount (its dispensers in the arm's frame) with every brick parked until it is presented."""
    if not wheel_friction > 0:
        raise ValueError(f"wheel_friction must be > 0, not {wheel_friction}")
    arm = build_spec(arm_urdf, table=False, timestep_s=timestep_s, armature=armature)
    # the arm's scene brings its own floor (0.75 m below its base) and light: the mobile scene has its own
    for g in [g for g in arm.geoms if g.name == "floor"]:
        arm.delete(g)
    for light in list(arm.lights):
        arm.delete(light)
    base = mujoco.MjSpec.from_file(str(base_urdf))
    base.compiler.fusestatic = False    # keep the fixed links (mount, scan frame) as bodies
    base.option.timestep = arm.option.timestep
    base.option.integrator = arm.option.integrator

    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    spec.option.timestep = arm.option.timestep
    spec.option.integrator = arm.option.integrator
    # MuJoCo's soft contacts let a wheel creep under traction; with its default pyramidal cones the
    # creep grows with the friction coefficient, so a dry floor drifted more than a wet one. Elliptic
    # cones with friction ten times stiffer than the normal direction (as the wall scene holds its
    # bricks, shared/scene.py) leave creep small and slip where friction really runs out.
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    world = spec.worldbody
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.1], rgba=[0.55, 0.55, 0.52, 1])
    world.add_light(pos=[0, 0, 3], dir=[0, 0, -1])
    x_m, y_m, yaw_rad = start_pose
    start = world.add_frame(pos=[x_m, y_m, 0.0], quat=[math.cos(yaw_rad / 2), 0, 0, math.sin(yaw_rad / 2)])
    spec.attach(base, prefix=BASE_PREFIX, frame=start)
    footprint = spec.body(FOOTPRINT_BODY)
    if footprint is None:
        raise ValueError(f"{base_urdf}: the platform's root link must be base_footprint")
    footprint.add_freejoint(name=FREE_JOINT)
    mount = spec.body(BASE_PREFIX + mount_frame)
    if mount is None:
        raise ValueError(f"{base_urdf} has no link {mount_frame!r} for the arm to stand on")
    spec.attach(arm, prefix=ARM_PREFIX, frame=mount.add_frame())

    platform = [b for b in spec.bodies if b.name.startswith(BASE_PREFIX)]
    for b in platform:
        # the arm's base sits on the plate: its box touches the platform by design
        spec.add_exclude(bodyname1=ARM_PREFIX + "base_link", bodyname2=b.name)
        for g in b.geoms:
            if b.name in (BASE_PREFIX + w.replace("_joint", "_link") for w in WHEEL_JOINTS):
                # The tyre touches the floor on its centre line: an ellipsoid of the wheel's radius and
                # half its width. The URDF's cylinder touches with its two rim edges, which scrub in a
                # turn and act as a track 2 mm wider than the 0.287 m the odometry uses (measured).
                radius_m, half_width_m = g.size[0], g.size[1]
                g.type = mujoco.mjtGeom.mjGEOM_ELLIPSOID
                g.size = [radius_m, radius_m, half_width_m]
                g.friction = [wheel_friction, 0.005, 0.0001]
                g.solref = list(TYRE_SOLREF)
                g.priority = 1   # the tyre's friction and stiffness, not the floor's defaults, make the pair
            elif b.name in (BASE_PREFIX + c for c in CASTER_LINKS):
                g.friction = [CASTER_FRICTION, 0.0, 0.0]
                g.priority = 1
    if wall is not None:
        add_site(spec, wall)
        add_wall(spec, wall, arm_prefix=ARM_PREFIX, feeder=mount, parked_z_m=PARKED_HIGH_Z_M)
    for name in WHEEL_JOINTS:
        spec.joint(BASE_PREFIX + name).armature = WHEEL_ARMATURE_KG_M2
        act = spec.add_actuator(name=BASE_PREFIX + name, target=BASE_PREFIX + name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.gainprm[0] = 1.0
        act.ctrllimited = True
        act.ctrlrange = [-XM430_STALL_TORQUE_NM, XM430_STALL_TORQUE_NM]
    return spec


def add_site(spec: mujoco.MjSpec, wall: WallSpec) -> None:
    """The site's known obstacles (boxes on the floor) and fiducial posts (cylinders), in the world."""
    if wall.site is None:
        raise ValueError("a wall built from a mobile base needs a [site] in its spec (shared/wall.py)")
    world = spec.worldbody
    site = wall.site
    if site.surface_height_m > 0:   # the footing the wall is built on, under its whole length
        from shared.wall import layout

        first = [p for p in layout(wall) if p.course == 0]
        h = math.radians(site.heading_deg - wall.wall.heading_deg)
        c, s = math.cos(h), math.sin(h)
        shift = [v - w for v, w in zip(site.origin_m, _rotate(wall.wall.origin_m, c, s), strict=True)]
        ends = [_rotate(list(p.center_m[:2]), c, s) for p in (first[0], first[-1])]
        mid = [(ends[0][i] + ends[1][i]) / 2 + shift[i] for i in range(2)]
        half_len = math.dist(ends[0], ends[1]) / 2 + first[0].size_m[0] / 2 + FOOTING_RIM_M
        half_h = site.surface_height_m / 2
        world.add_geom(name="site/footing", type=mujoco.mjtGeom.mjGEOM_BOX,
                       size=[half_len, wall.brick.width_m / 2 + FOOTING_RIM_M, half_h], pos=[*mid, half_h],
                       quat=yaw_quat(math.radians(site.heading_deg)), rgba=[0.6, 0.6, 0.6, 1])
    for k, o in enumerate(wall.site.obstacles):
        half = [v / 2 for v in o.size_m]
        world.add_geom(name=f"site/obstacle_{k}", type=mujoco.mjtGeom.mjGEOM_BOX, size=half,
                       pos=[o.center_m[0], o.center_m[1], half[2]], quat=yaw_quat(math.radians(o.yaw_deg)),
                       rgba=[0.5, 0.5, 0.55, 1])
    for k, post in enumerate(wall.site.posts):
        world.add_geom(name=f"site/post_{k}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                       size=[post.radius_m, POST_HEIGHT_M / 2, 0], pos=[*post.center_m, POST_HEIGHT_M / 2],
                       rgba=[0.9, 0.85, 0.1, 1])


def _rotate(xy: list[float], c: float, s: float) -> list[float]:
    return [c * xy[0] - s * xy[1], s * xy[0] + c * xy[1]]


def build_mobile_model(arm_urdf: str | Path, base_urdf: str | Path = WAFFLE_URDF,
                       **kw: object) -> mujoco.MjModel:
    """The compiled mobile scene; every arm actuator saturates at its URDF effort, as in shared/scene.py."""
    model = build_mobile_spec(arm_urdf, base_urdf, **kw).compile()  # type: ignore[arg-type]
    for i in range(model.nu):
        lim = model.jnt_actfrcrange[model.actuator_trnid[i, 0]]
        if model.actuator(i).name.startswith(ARM_PREFIX) and lim[1] > lim[0]:
            model.actuator_ctrllimited[i] = 1
            model.actuator_ctrlrange[i] = lim
    return model
