"""The wall specification: what to build, where the bricks come from, and whether this arm can build it.

One TOML file (`shared/config/wall.toml`) describes the brick, the wall (courses, bricks per course,
bond, joint gap, origin and heading on the table), the feeder (one dispenser for full bricks and one
for the half bricks a running bond needs at its ends) and the motion parameters of a pick-and-place
cycle. `load_spec` / `parse_spec` read it into typed dataclasses and check every field on its own;
`plan_wall` then checks the spec against the arm and returns, for every brick in laying order, where
it is picked and placed and the joint configurations that reach those poses:

  * overlap: bricks of a course, the wall, the dispensers and the robot's base must not overlap
    (with the room the fingers need around a brick), and everything must lie on the table;
  * support: every brick above the first course rests with its centre over a brick below;
  * reach: the analytic IK (tool pointing straight down, wrist roll turning the fingers across the
    brick's width) must reach every pick, place and approach pose inside the joint limits, and every
    point of the straight vertical lines between them;
  * payload: holding the brick at every pose with it in hand must need at most `TORQUE_BUDGET` of each
    servo's effort limit (gravity of the arm and the brick: Pinocchio's g(q) plus J^T m g).

A spec that fails any of these is refused with `WallSpecError` naming the field or the brick and the
limit, before anything moves.

On a mobile base (docs/mobile.md) the spec may add a `[site]` (the wall's origin and heading on the
site's floor, the work surface's height, known obstacles, fiducial posts for the localiser) and
`[stations]` (what the station planner, services/planner/stations.py, may choose), and says where the
feeder stands (`feeder.placement`). Without them every spec means what it always has.

Frames: world = the robot's base frame, z up, the table top at z = 0 (shared/scene.py). A brick's
frame is at its centre, x along its length, z up; its yaw is the angle of x from world x.

The default brick (40 x 20 x 15 mm, 25 g): the arm's payload limit at the default wall's poses (half
of each servo's stall torque, TORQUE_BUDGET) is 0.43 kg (`WallPlan.payload_limit_kg`; the shoulder pair
binds, placing the half brick at the origin end of the top course). The default mass is under a tenth
of that, which keeps the brick's share of the dynamic loads of a fast transfer small (the controller's
model does not know the brick: even 25 g sags the tool by about a millimetre at the stiff gains, which
the planner corrects), and is what a fired-clay brick of this size weighs (12 cm^3 x 1.9 g/cm^3 = 23 g).
Grasping across the 20 mm width leaves the gripper 10 mm per finger, a third of its 30 mm travel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from shared import toml_config
from shared.config import ROOT, ConfigError
from shared.kinematics import ArmIK, KinematicsError, ToolTarget, wrap_to_pi
from shared.robot import RobotModel

DEFAULT_WALL = ROOT / "shared" / "config" / "wall.toml"

# From shared/robots/phantomx_reactor.urdf: the finger boxes reach from 10.2 mm to 50.2 mm beyond
# the gripper guide and tool_link sits at 30.2 mm, so the finger tips are 20 mm past the tool point
# along the approach (tests/test_wall.py checks this against the MuJoCo scene).
FINGER_TIP_BEYOND_TOOL_M = 0.020
FINGER_THICKNESS_M = 0.006           # each finger box, across the closing direction
FINGER_PAD_WIDTH_M = 0.020           # each finger box, along the brick's length when grasping
GRIPPER_JOINT = "gripper"            # the prismatic joint: distance of each finger from the centre line
# Half of a servo's stall torque may go to holding the arm and the brick still; the other half is left
# for accelerating the arm and for the controller's corrections. (ROBOTIS's 1/5-of-stall rule is for
# continuous load; a pick-and-place cycle holds any one pose for well under a second.)
TORQUE_BUDGET = 0.5
GRAVITY_M_S2 = 9.81
MIN_JOINT_GAP_M = 0.001              # a brick is lowered beside its neighbour: room for placement error
LINE_CHECK_POINTS = 8                # IK checks along each straight vertical line (ends included)
# The robot's base box and the table top, from the URDF and shared/scene.py, for the overlap checks.
BASE_HALF_SIZE_M = 0.05
TABLE_X_M = (-0.4, 0.8)
TABLE_Y_M = (-0.6, 0.6)
FEEDER_PLACEMENTS = ("base", "table")
POST_RADIUS_M = 0.0125               # shared/site.py FIDUCIAL_POST_RADIUS_M: a 1-inch tube
SITE_EXTENT_M = 50.0                 # |x|, |y| of anything on the site: a building plot, not a city


class WallSpecError(ConfigError):
    """A wall specification that cannot be built as it is; the message names the field or the brick."""


# --- the specification --------------------------------------------------------------------------

@dataclass
class BrickConfig:
    length_m: float = 0.040     # along the wall
    width_m: float = 0.020      # across the wall: the gripper closes across it
    height_m: float = 0.015     # one course
    mass_kg: float = 0.025      # see the module docstring for why 25 g
    friction: float = 0.6       # sliding friction of the brick's faces (fired clay on clay ~0.6)

    def check(self) -> None:
        for name in ("length_m", "width_m", "height_m"):
            v = getattr(self, name)
            if not 0.005 <= v <= 0.2:
                raise WallSpecError(f"brick.{name} {v} must be within [0.005, 0.2] m")
        if not 0.0 < self.mass_kg <= 2.0:
            raise WallSpecError(f"brick.mass_kg {self.mass_kg} must be within (0, 2] kg")
        if not 0.05 <= self.friction <= 2.0:
            raise WallSpecError(f"brick.friction {self.friction} must be within [0.05, 2]")


@dataclass
class LayoutConfig:
    courses: int = 2                     # rows of bricks, bottom up
    bricks_per_course: int = 4           # full bricks in a full course
    bond: str = "running"                # running: each course shifted half a brick; stack: no shift
    # running bond only: "half" puts a half brick at both ends of every odd course (a straight end,
    # as a bricklayer builds it); "stepped" racks both ends back instead, each course half a brick in
    # and one brick shorter than the one below (no half bricks; at most bricks_per_course courses)
    ends: str = "half"
    joint_gap_m: float = 0.002           # head joint between neighbours in a course (no mortar)
    origin_m: list[float] = field(default_factory=lambda: [0.20, -0.085])   # the wall's first end, on the table
    heading_deg: float = 90.0            # the direction the wall runs from its origin, from world x

    def check(self) -> None:
        if not 1 <= self.courses <= 20:
            raise WallSpecError(f"wall.courses {self.courses} must be within [1, 20]")
        if not 1 <= self.bricks_per_course <= 50:
            raise WallSpecError(f"wall.bricks_per_course {self.bricks_per_course} must be within [1, 50]")
        if self.bond not in ("running", "stack"):
            raise WallSpecError(f"wall.bond must be 'running' or 'stack', not {self.bond!r}")
        if self.ends not in ("half", "stepped"):
            raise WallSpecError(f"wall.ends must be 'half' or 'stepped', not {self.ends!r}")
        if self.bond == "running" and self.courses > 1 and self.bricks_per_course < 2:
            raise WallSpecError("a running bond over several courses needs wall.bricks_per_course >= 2")
        if self.bond == "running" and self.ends == "stepped" and self.courses > self.bricks_per_course:
            raise WallSpecError(f"stepped ends shorten every course by one brick: wall.courses {self.courses} "
                                f"cannot exceed wall.bricks_per_course {self.bricks_per_course}")
        if self.joint_gap_m < 0:
            raise WallSpecError(f"wall.joint_gap_m {self.joint_gap_m} is negative: neighbouring bricks would overlap")
        if self.joint_gap_m < MIN_JOINT_GAP_M:
            raise WallSpecError(f"wall.joint_gap_m {self.joint_gap_m * 1e3:.2f} mm is below "
                                f"{MIN_JOINT_GAP_M * 1e3:.0f} mm: each brick is lowered beside its neighbour and "
                                f"needs that much room for placement error")
        _check_xy(self.origin_m, "wall.origin_m")


@dataclass
class DispenserConfig:
    position_m: list[float] = field(default_factory=lambda: [0.085, 0.147])  # slot centre, on the table
    yaw_deg: float = 150.0               # the presented brick's length axis, from world x
    spares: int = 2                      # bricks beyond what the wall needs: retries after a drop
    # the magazine tower beside the slot (length along the brick, width, height): an obstacle the
    # transfers must avoid; it stands `housing_gap_m` beyond the slot's far side across the brick
    housing_m: list[float] = field(default_factory=lambda: [0.05, 0.03, 0.06])
    housing_gap_m: float = 0.02

    def validate(self, where: str) -> None:
        """Checked by FeederConfig, which knows whether this is feeder.full or feeder.half."""
        _check_xy(self.position_m, f"{where}.position_m")
        if self.spares < 0:
            raise WallSpecError(f"{where}.spares {self.spares} must be >= 0")
        if len(self.housing_m) != 3 or any(not 0.0 <= v <= 0.3 for v in self.housing_m):
            raise WallSpecError(f"{where}.housing_m {self.housing_m} must be three sizes within [0, 0.3] m "
                                f"(0: no housing)")
        if self.housing_gap_m < 0.015:
            raise WallSpecError(f"{where}.housing_gap_m {self.housing_gap_m} must be >= 0.015 m: "
                                f"the finger on that side needs the room")


@dataclass
class FeederConfig:
    full: DispenserConfig = field(default_factory=DispenserConfig)
    half: DispenserConfig = field(default_factory=lambda: DispenserConfig([0.085, -0.147], 30.0, 1))
    # s of simulated time between the presented brick leaving its slot and the next one standing in it
    # (a magazine's pusher stroke); a pick that comes sooner finds the slot empty and retries
    dispense_s: float = 0.5
    # "base": the dispensers ride with the arm, their positions in the arm's base frame (a fixed base
    # on its table is the same thing); "table": they stand fixed on the site, positions in the site
    # frame, and a mobile base drives back to them for every brick (docs/mobile.md, Stations)
    placement: str = "base"

    def check(self) -> None:
        if self.placement not in FEEDER_PLACEMENTS:
            raise WallSpecError(f"feeder.placement must be one of {list(FEEDER_PLACEMENTS)}, not {self.placement!r}")
        self.full.validate("feeder.full")
        self.half.validate("feeder.half")
        if not 0.0 <= self.dispense_s <= 30.0:
            raise WallSpecError(f"feeder.dispense_s {self.dispense_s} must be within [0, 30] s")


@dataclass
class MotionConfig:
    approach_m: float = 0.035            # straight vertical descent / lift above every grasp and place pose
    finger_clearance_m: float = 0.003    # finger tips above the brick's bottom face when grasping
    open_margin_m: float = 0.004         # per finger beyond the brick's half width, approaching and releasing
    grip_squeeze_m: float = 0.004        # the closing target lies this far inside the brick's half width
    place_gap_m: float = 0.0005          # the brick's bottom above its support when it is let go
    line_speed_m_s: float = 0.10         # cap on the tool speed along the straight lines
    # acceleration and jerk limits while a brick is held, as a fraction of the planner's: a held brick
    # creeps along the finger pads in proportion to how hard the arm accelerates (shared/scene.py)
    carry_accel_scale: float = 0.5
    collision_margin_m: float = 0.005    # clearance the free-space transfers keep from everything
    plan_time_s: float = 2.0             # RRT-Connect budget per transfer (wall-clock)
    pick_retries: int = 1                # further picks of a brick after a failed one
    correction_tol_m: float = 0.0003     # measured tool error above which a pose is corrected once
    settle_s: float = 0.05               # dwell after closing and after opening the gripper

    def check(self) -> None:
        for name, lo, hi in (("approach_m", 0.01, 0.15), ("finger_clearance_m", 0.0005, 0.05),
                             ("open_margin_m", 0.001, 0.015), ("grip_squeeze_m", 0.0005, 0.01),
                             ("place_gap_m", 0.0, 0.005), ("line_speed_m_s", 0.005, 0.5),
                             ("carry_accel_scale", 0.05, 1.0),
                             ("collision_margin_m", 0.0, 0.03), ("plan_time_s", 0.05, 60.0),
                             ("correction_tol_m", 1e-5, 0.01), ("settle_s", 0.0, 2.0)):
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise WallSpecError(f"motion.{name} {v} must be within [{lo}, {hi}]")
        if not 0 <= self.pick_retries <= 5:
            raise WallSpecError(f"motion.pick_retries {self.pick_retries} must be within [0, 5]")


@dataclass
class ObstacleConfig:
    """A known obstacle on the site floor: a box (a pallet, a column, a stack of bricks)."""
    name: str = "obstacle"
    center_m: list[float] = field(default_factory=lambda: [0.0, 0.0])   # in the site frame, on the floor
    size_m: list[float] = field(default_factory=lambda: [0.1, 0.1, 0.1])  # along its yaw, across, height
    yaw_deg: float = 0.0

    def check_at(self, where: str) -> None:
        _check_site_xy(self.center_m, f"{where}.center_m")
        if len(self.size_m) != 3 or any(not 0.005 <= v <= 20.0 for v in self.size_m):
            raise WallSpecError(f"{where}.size_m {self.size_m} must be three sizes within [0.005, 20] m")
        if not -360.0 <= self.yaw_deg <= 360.0:
            raise WallSpecError(f"{where}.yaw_deg {self.yaw_deg} must be within [-360, 360]")


@dataclass
class PostConfig:
    """A fiducial post for the localiser (shared/site.py Post): a vertical cylinder at a surveyed spot."""
    center_m: list[float] = field(default_factory=lambda: [0.0, 0.0])   # in the site frame
    radius_m: float = POST_RADIUS_M

    def check_at(self, where: str) -> None:
        _check_site_xy(self.center_m, f"{where}.center_m")
        if not 0.002 <= self.radius_m <= 0.2:
            raise WallSpecError(f"{where}.radius_m {self.radius_m} must be within [0.002, 0.2] m")


@dataclass
class SiteConfig:
    """`[site]`: where the wall stands on a building site a mobile base drives on. The site frame has
    z up and the floor at z = 0; the wall's own layout (`[wall]`) is carried into it by `origin_m`
    and `heading_deg`, and stands on a work surface `surface_height_m` above the floor."""
    origin_m: list[float] = field(default_factory=lambda: [0.0, 0.0])   # the wall's first end, site frame
    heading_deg: float = 0.0             # the direction the wall runs, from site x
    surface_height_m: float = 0.0        # what the first course rests on: 0 is the floor
    obstacles: list[ObstacleConfig] = field(default_factory=list)
    posts: list[PostConfig] = field(default_factory=list)
    # where the base is put down at the start, x m, y m, heading deg in the site frame (empty: at the
    # first station); the planner takes it as its first prior, the sim starts the base there
    base_start: list[float] = field(default_factory=list)

    def check(self) -> None:
        _check_site_xy(self.origin_m, "site.origin_m")
        if self.base_start:
            if len(self.base_start) != 3:
                raise WallSpecError(f"site.base_start {self.base_start} must be [x_m, y_m, heading_deg]")
            _check_site_xy(self.base_start[:2], "site.base_start")
        if not -360.0 <= self.heading_deg <= 360.0:
            raise WallSpecError(f"site.heading_deg {self.heading_deg} must be within [-360, 360]")
        if not 0.0 <= self.surface_height_m <= 1.0:
            raise WallSpecError(f"site.surface_height_m {self.surface_height_m} must be within [0, 1] m")
        names = [o.name for o in self.obstacles]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise WallSpecError(f"site.obstacles: name(s) {dup} used more than once; each obstacle needs its own name")


@dataclass
class StationsConfig:
    """`[stations]`: what the station planner (services/planner/stations.py) may choose from."""
    # from the wall's face to the arm mount's vertical axis, across the wall; the planner picks one
    standoff_m: list[float] = field(default_factory=lambda: [0.17, 0.25])
    clearance_m: float = 0.02            # the base's footprint from the wall, the feeder and every obstacle
    # every place and approach pose must stay reachable with the base this far off its station in any
    # horizontal direction: the localiser's error (docs/localisation.md) and the drive's stopping error
    reach_margin_m: float = 0.01
    max_count: int = 8                   # the most stations the planner may use

    def check(self) -> None:
        if len(self.standoff_m) != 2 or not all(math.isfinite(v) for v in self.standoff_m):
            raise WallSpecError(f"stations.standoff_m {self.standoff_m} must be two numbers [min, max] in metres")
        lo, hi = self.standoff_m
        if not 0.02 <= lo <= hi <= 0.6:
            raise WallSpecError(f"stations.standoff_m {self.standoff_m} must satisfy 0.02 <= min <= max <= 0.6 m")
        if not 0.0 <= self.clearance_m <= 0.3:
            raise WallSpecError(f"stations.clearance_m {self.clearance_m} must be within [0, 0.3] m")
        if not 0.0 <= self.reach_margin_m <= 0.05:
            raise WallSpecError(f"stations.reach_margin_m {self.reach_margin_m} must be within [0, 0.05] m")
        if not 1 <= self.max_count <= 50:
            raise WallSpecError(f"stations.max_count {self.max_count} must be within [1, 50]")


@dataclass
class WallSpec:
    brick: BrickConfig = field(default_factory=BrickConfig)
    wall: LayoutConfig = field(default_factory=LayoutConfig)
    feeder: FeederConfig = field(default_factory=FeederConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    site: SiteConfig | None = None            # none: the fixed base on its table, as always
    stations: StationsConfig | None = None    # only with a site
    source: str = field(default="", metadata=toml_config.NOT_IN_FILE)   # the TOML text read (sent with a wall goal)
    path: str = field(default="", metadata=toml_config.NOT_IN_FILE)

    def check(self) -> None:
        b, m = self.brick, self.motion
        if m.finger_clearance_m > b.height_m - 0.005:
            raise WallSpecError(f"motion.finger_clearance_m {m.finger_clearance_m} leaves less than 5 mm of the "
                                f"{b.height_m * 1e3:.0f} mm brick between the fingers")
        if m.grip_squeeze_m >= b.width_m / 2:
            raise WallSpecError(f"motion.grip_squeeze_m {m.grip_squeeze_m} must be below half the brick width "
                                f"{b.width_m / 2}")
        if self.stations is not None and self.site is None:
            raise WallSpecError("[stations] needs a [site]: stations are poses on the site's floor")
        if self.feeder.placement == "table" and self.site is not None:
            for kind in ("full", "half"):
                _check_site_xy(getattr(self.feeder, kind).position_m, f"feeder.{kind}.position_m")

    @property
    def half_length_m(self) -> float:
        """Two half bricks and a head joint make one brick."""
        return (self.brick.length_m - self.wall.joint_gap_m) / 2


def _check_xy(v: list[float], where: str) -> None:
    if len(v) != 2 or not all(math.isfinite(x) for x in v):
        raise WallSpecError(f"{where} {v} must be two finite numbers (x, y) in metres")


def _check_site_xy(v: list[float], where: str) -> None:
    _check_xy(v, where)
    if any(abs(x) > SITE_EXTENT_M for x in v):
        raise WallSpecError(f"{where} {v} must lie within {SITE_EXTENT_M:.0f} m of the site's origin")


def parse_spec(text: str, source: str = "<wall spec>") -> WallSpec:
    """A wall spec from TOML text; WallSpecError says which key is wrong and why."""
    return _spec(text, toml_config.parse(text, source, WallSpecError), source)


def _spec(text: str, data: dict[str, Any], source: str) -> WallSpec:
    spec = toml_config.build_file(WallSpec, data, source, WallSpecError)
    spec.source, spec.path = text, source
    return spec


def load_spec(path: str | Path | None = None) -> WallSpec:
    p = Path(path) if path else DEFAULT_WALL
    if not p.is_absolute() and not p.exists():
        p = ROOT / p
    text, data = toml_config.read(p, "wall spec", WallSpecError)
    return _spec(text, data, str(p))


# --- the layout: where every brick goes ----------------------------------------------------------

@dataclass(frozen=True)
class BrickPlacement:
    index: int                  # laying order, 0-based
    course: int                 # 0 = on the table
    position: int               # in its course, from the wall's origin end
    kind: str                   # "full" or "half"
    size_m: np.ndarray          # length, width, height
    center_m: np.ndarray        # world
    yaw_rad: float              # length axis from world x

    @property
    def label(self) -> str:
        return f"course {self.course} brick {self.position} ({self.kind})"


def _axes(heading_rad: float) -> tuple[np.ndarray, np.ndarray]:
    u = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    return u, np.array([-u[1], u[0]])


def layout(spec: WallSpec) -> list[BrickPlacement]:
    """Every brick of the wall in laying order: course by course, each from the origin end."""
    b, w = spec.brick, spec.wall
    L, g, h = b.length_m, w.joint_gap_m, b.height_m
    Lh = spec.half_length_m
    heading = math.radians(w.heading_deg)
    u, _ = _axes(heading)
    origin = np.asarray(w.origin_m, float)
    out: list[BrickPlacement] = []
    for c in range(w.courses):
        pieces: list[tuple[str, float]] = []   # (kind, centre distance along the wall)
        shifted = w.bond == "running" and c % 2 == 1
        if w.bond == "running" and w.ends == "stepped":
            pieces = [("full", c * (L + g) / 2 + L / 2 + k * (L + g)) for k in range(w.bricks_per_course - c)]
        elif not shifted:
            pieces = [("full", L / 2 + k * (L + g)) for k in range(w.bricks_per_course)]
        elif w.ends == "half":
            pieces = [("half", Lh / 2)]
            pieces += [("full", Lh + g + L / 2 + k * (L + g)) for k in range(w.bricks_per_course - 1)]
            pieces.append(("half", w.bricks_per_course * L + (w.bricks_per_course - 1) * g - Lh / 2))
        for pos, (kind, s) in enumerate(pieces):
            size = np.array([L if kind == "full" else Lh, b.width_m, h])
            xy = origin + s * u
            out.append(BrickPlacement(len(out), c, pos, kind, size, np.array([xy[0], xy[1], c * h + h / 2]), heading))
    return out


def site_layout(spec: WallSpec) -> list[BrickPlacement]:
    """`layout` carried onto the site of a spec with a [site]: centres in the site frame (z above the
    floor, on the work surface), yaws from site x."""
    if spec.site is None:
        raise WallSpecError("the wall spec has no [site]: its bricks have no place on a site")
    turn = math.radians(spec.site.heading_deg - spec.wall.heading_deg)
    c, s = math.cos(turn), math.sin(turn)
    origin_wall, origin_site = np.asarray(spec.wall.origin_m, float), np.asarray(spec.site.origin_m, float)
    out = []
    for p in layout(spec):
        d = p.center_m[:2] - origin_wall
        xy = origin_site + np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])
        center = np.array([xy[0], xy[1], p.center_m[2] + spec.site.surface_height_m])
        out.append(replace(p, center_m=center, yaw_rad=p.yaw_rad + turn))
    return out


def pieces_needed(spec: WallSpec) -> dict[str, int]:
    counts = {"full": 0, "half": 0}
    for p in layout(spec):
        counts[p.kind] += 1
    return counts


def magazine_counts(spec: WallSpec) -> dict[str, int]:
    """Bricks each dispenser holds: what the wall needs plus the spares (none for an unused kind)."""
    need = pieces_needed(spec)
    return {kind: need[kind] + getattr(spec.feeder, kind).spares if need[kind] else 0 for kind in need}


def slot_pose(spec: WallSpec, kind: str) -> tuple[np.ndarray, float]:
    """(centre, yaw) of the brick a dispenser presents, resting on the table."""
    d: DispenserConfig = getattr(spec.feeder, kind)
    h = spec.brick.height_m
    return np.array([d.position_m[0], d.position_m[1], h / 2]), math.radians(d.yaw_deg)


def brick_size(spec: WallSpec, kind: str) -> np.ndarray:
    length = spec.brick.length_m if kind == "full" else spec.half_length_m
    return np.array([length, spec.brick.width_m, spec.brick.height_m])


def housing_box(spec: WallSpec, kind: str) -> tuple[np.ndarray, np.ndarray, float] | None:
    """(centre, half sizes, yaw) of a dispenser's magazine tower, or None when it has none."""
    d: DispenserConfig = getattr(spec.feeder, kind)
    if min(d.housing_m) <= 0:
        return None
    c, yaw = slot_pose(spec, kind)
    _, across = _axes(yaw)
    hl, hw, hh = (v / 2 for v in d.housing_m)
    xy = c[:2] + across * (spec.brick.width_m / 2 + d.housing_gap_m + hw)
    return np.array([xy[0], xy[1], hh]), np.array([hl, hw, hh]), yaw


# --- 2-D footprints for the overlap checks ---------------------------------------------------------

@dataclass(frozen=True)
class Footprint:
    what: str
    center: np.ndarray          # (2,)
    half: np.ndarray            # (2,) half sizes along the footprint's own axes
    yaw: float

    def corners(self) -> np.ndarray:
        u, v = _axes(self.yaw)
        return np.array([self.center + sx * self.half[0] * u + sy * self.half[1] * v
                         for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))])

    def overlaps(self, other: Footprint) -> bool:
        """Separating-axis test of two rectangles (touching counts as overlapping)."""
        a, b = self.corners(), other.corners()
        for yaw in (self.yaw, other.yaw):
            for axis in _axes(yaw):
                pa, pb = a @ axis, b @ axis
                if pa.max() < pb.min() or pb.max() < pa.min():
                    return False
        return True


def footprints(spec: WallSpec, bricks: list[BrickPlacement]) -> tuple[list[Footprint], list[Footprint]]:
    """(the wall's course-0 bricks grown by the fingers' room, the feeder's slots and housings)."""
    room = spec.brick.width_m / 2 + spec.motion.open_margin_m + FINGER_THICKNESS_M + 0.002
    wall = [Footprint(p.label, p.center_m[:2], np.array([p.size_m[0] / 2, room]), p.yaw_rad)
            for p in bricks if p.course == 0]
    feeder = []
    for kind, n in magazine_counts(spec).items():
        if not n:
            continue
        c, yaw = slot_pose(spec, kind)
        feeder.append(Footprint(f"feeder.{kind} slot", c[:2], np.array([brick_size(spec, kind)[0] / 2, room]), yaw))
        box = housing_box(spec, kind)
        if box is not None:
            feeder.append(Footprint(f"feeder.{kind} housing", box[0][:2], box[1][:2], box[2]))
    return wall, feeder


def check_layout(spec: WallSpec, bricks: list[BrickPlacement]) -> None:
    """Overlaps, the table's edge, and support from below; WallSpecError with the first problem."""
    wall, feeder = footprints(spec, bricks)
    base = Footprint("the robot's base", np.zeros(2), np.full(2, BASE_HALF_SIZE_M + 0.01), 0.0)
    for f in wall + feeder:
        c = f.corners()
        x, y = c[:, 0], c[:, 1]
        if x.min() < TABLE_X_M[0] or x.max() > TABLE_X_M[1] or y.min() < TABLE_Y_M[0] or y.max() > TABLE_Y_M[1]:
            raise WallSpecError(f"{f.what} at ({f.center[0]:.3f}, {f.center[1]:.3f}) m is off the table "
                                f"(x {TABLE_X_M}, y {TABLE_Y_M} m)")
        if f.overlaps(base):
            raise WallSpecError(f"{f.what} at ({f.center[0]:.3f}, {f.center[1]:.3f}) m overlaps the robot's base "
                                f"(|x|, |y| <= {BASE_HALF_SIZE_M + 0.01:.2f} m with margin)")
    for i, a in enumerate(feeder):
        for b in feeder[i + 1:]:
            if a.overlaps(b) and a.what.split()[0] != b.what.split()[0]:
                raise WallSpecError(f"{a.what} overlaps {b.what}: move feeder.full or feeder.half")
        for w in wall:
            if a.overlaps(w):
                raise WallSpecError(f"{a.what} at ({a.center[0]:.3f}, {a.center[1]:.3f}) m overlaps the wall at "
                                    f"{w.what} "
                                    f"(counting the {FINGER_THICKNESS_M * 1e3:.0f} mm fingers' room): "
                                    f"move the feeder or wall.origin_m")
    # every brick above the first course rests with its centre inside its support: the span from the
    # first to the last stretch where it overlaps a brick below, 1 mm in (a running-bond brick spans
    # the joint between two bricks and rests on both)
    u, _ = _axes(math.radians(spec.wall.heading_deg))
    origin = np.asarray(spec.wall.origin_m, float)
    along = {p.index: float((p.center_m[:2] - origin) @ u) for p in bricks}
    for p in bricks:
        if p.course == 0:
            continue
        s, half = along[p.index], p.size_m[0] / 2
        spans = [(max(s - half, along[q.index] - q.size_m[0] / 2), min(s + half, along[q.index] + q.size_m[0] / 2))
                 for q in bricks if q.course == p.course - 1]
        spans = [(a, b) for a, b in spans if b > a]
        if not spans or not min(a for a, _ in spans) + 0.001 <= s <= max(b for _, b in spans) - 0.001:
            raise WallSpecError(f"{p.label} would not rest on the course below: its centre is outside what supports it")


# --- poses and joint configurations ----------------------------------------------------------------

@dataclass(frozen=True)
class Grasp:
    """A brick grasped from above: tool targets and the joint configurations (chain order) reaching them."""
    brick_center_m: np.ndarray
    brick_yaw_rad: float
    roll_rad: float
    tool_m: np.ndarray          # tool point at the grasp (or release) pose
    above_m: np.ndarray         # the approach pose, `approach_m` higher
    q_tool: np.ndarray          # arm joints at tool_m
    q_above: np.ndarray         # arm joints at above_m


@dataclass(frozen=True)
class BrickTask:
    placement: BrickPlacement
    pick: Grasp                 # at the dispenser of its kind
    place: Grasp                # in the wall
    hold_torque_nm: np.ndarray  # worst |g(q)| with the brick in hand over its poses, per arm joint


@dataclass
class WallPlan:
    spec: WallSpec
    bricks: list[BrickPlacement]
    tasks: list[BrickTask]
    arm_joints: list[str]                 # the IK chain's joints, the order of every q_* above
    open_m: float                         # gripper opening (per finger) approaching and releasing
    grip_m: float                         # the closing target
    payload_limit_kg: float               # heaviest brick the TORQUE_BUDGET allows at these poses
    worst_torque_ratio: float             # max over poses and joints of |tau hold| / effort, with the brick
    magazine: dict[str, int]


def tool_height_above_bottom(spec: WallSpec) -> float:
    """The tool point's height above a grasped brick's bottom face."""
    return FINGER_TIP_BEYOND_TOOL_M + spec.motion.finger_clearance_m


def grasp_roll(heading_rad: float, brick_yaw_rad: float, roll_ref_rad: float = 0.0) -> float:
    """Wrist roll that turns the fingers' closing axis (tool y) across the brick.

    With the tool pointing down (pitch pi/2), R = Rz(heading) Ry(pi/2) Rx(roll) puts tool y at the
    horizontal angle heading + pi/2 - roll; across the brick is yaw + pi/2, so roll = heading - yaw,
    modulo pi (the gripper is symmetric). Of the two, the one nearer `roll_ref_rad` (the roll the
    wrist comes from) saves a half turn of the wrist between pick and place."""
    r = wrap_to_pi(heading_rad - brick_yaw_rad)
    return min((r, r - math.pi, r + math.pi), key=lambda x: abs(x - roll_ref_rad))


def solve_down(ik: ArmIK, position_m: np.ndarray, brick_yaw_rad: float, q_ref: np.ndarray | None,
               what: str, roll_ref_rad: float = 0.0) -> tuple[np.ndarray, float]:
    """(arm joints, roll) reaching `position_m` with the tool straight down and the fingers across a
    brick of yaw `brick_yaw_rad`; the solution nearest `q_ref` (elbow up first when there is none).
    WallSpecError names `what` and why the IK refused it."""
    try:
        first = ik.solve(ToolTarget(np.asarray(position_m, float), math.pi / 2, 0.0))
        roll = grasp_roll(first[0].heading_rad, brick_yaw_rad, roll_ref_rad)
        try:
            sols = ik.solve(ToolTarget(np.asarray(position_m, float), math.pi / 2, roll))
        except KinematicsError:   # the roll joint's limit: the other half turn
            roll = wrap_to_pi(roll + math.pi)
            sols = ik.solve(ToolTarget(np.asarray(position_m, float), math.pi / 2, roll))
    except KinematicsError as exc:
        raise WallSpecError(f"{what}: the arm cannot take the tool-down pose at "
                            f"({position_m[0]:.4f}, {position_m[1]:.4f}, {position_m[2]:.4f}) m: {exc}") from None
    if q_ref is None:
        sols.sort(key=lambda s: (s.flipped, s.elbow != "up"))
        return sols[0].q_rad, roll
    best = min(sols, key=lambda s: float(np.abs(s.q_rad - q_ref).max()))
    return best.q_rad, roll


def _grasp(spec: WallSpec, ik: ArmIK, center: np.ndarray, yaw: float, bottom_z: float,
           q_ref: np.ndarray | None, roll_ref: float, what: str) -> Grasp:
    tool = np.array([center[0], center[1], bottom_z + tool_height_above_bottom(spec)])
    above = tool + np.array([0.0, 0.0, spec.motion.approach_m])
    q_above, roll = solve_down(ik, above, yaw, q_ref, f"{what} (approach)", roll_ref)
    q_tool, _ = solve_down(ik, tool, yaw, q_above, what, roll)
    # the straight vertical line between them must stay inside the workspace all the way
    for s in np.linspace(0.0, 1.0, LINE_CHECK_POINTS)[1:-1]:
        solve_down(ik, above + s * (tool - above), yaw, q_above, f"{what} (straight line, {s:.0%} down)", roll)
    return Grasp(center, yaw, roll, tool, above, q_tool, q_above)


def plan_wall(spec: WallSpec, model: RobotModel, ik: ArmIK) -> WallPlan:
    """Check `spec` against this arm and compute every brick's pick and place poses.

    Raises WallSpecError with the reason when the wall overlaps itself, the feeder or the base, is
    off the table, has an unsupported brick, is out of reach, or is too heavy for the servos."""
    spec.check()
    bricks = layout(spec)
    check_layout(spec, bricks)
    return plan_placements(spec, model, ik, bricks)


def plan_placements(spec: WallSpec, model: RobotModel, ik: ArmIK, bricks: list[BrickPlacement]) -> WallPlan:
    """Pick and place poses of `bricks` (in the arm's frame, laid in this order) and the payload
    check, for a spec already checked: what `plan_wall` does after the layout, and what a mobile
    base's station uses for the bricks it lays from there."""
    names = ik.chain.joint_names
    missing = [n for n in names + [GRIPPER_JOINT] if n not in model.index]
    if missing:
        raise WallSpecError(f"the robot model lacks joint(s) {missing} the bricklaying task drives")
    gi = model.index[GRIPPER_JOINT]
    b, mo = spec.brick, spec.motion
    open_m = b.width_m / 2 + mo.open_margin_m
    grip_m = b.width_m / 2 - mo.grip_squeeze_m
    if open_m > model.upper[gi] - 1e-6:
        raise WallSpecError(f"a {b.width_m * 1e3:.0f} mm wide brick needs the gripper open to "
                            f"{open_m * 1e3:.1f} mm per finger; "
                            f"{GRIPPER_JOINT} opens to {model.upper[gi] * 1e3:.1f} mm")
    grip_m = max(grip_m, float(model.lower[gi]))
    com = np.array([tool_height_above_bottom(spec) - b.height_m / 2, 0.0, 0.0])   # tool x points down
    eff = model.effort_max[[model.index[n] for n in names]]   # N m
    budget = TORQUE_BUDGET * eff
    arm = [model.index[n] for n in names]
    tasks: list[BrickTask] = []
    q_prev: np.ndarray | None = None
    roll_prev = 0.0
    limit_kg = math.inf
    worst = (0.0, "", "", 0.0)   # ratio, joint, pose, torque
    for p in bricks:
        c_pick, yaw_pick = slot_pose(spec, p.kind)
        pick = _grasp(spec, ik, c_pick, yaw_pick, 0.0, q_prev, roll_prev, f"{p.label}: pick at feeder.{p.kind}")
        place = _grasp(spec, ik, p.center_m, p.yaw_rad, p.center_m[2] - p.size_m[2] / 2 + mo.place_gap_m, pick.q_above,
                       pick.roll_rad, f"{p.label}: place")
        q_prev, roll_prev = place.q_above, place.roll_rad
        worst_brick = np.zeros(len(names))
        for pose_name, q_arm in (("pick", pick.q_tool), ("lift", pick.q_above), ("above its place", place.q_above),
                                 ("place", place.q_tool)):
            q = model.vector({n: float(v) for n, v in zip(names, q_arm, strict=True)})
            g = model.gravity(q)[arm]
            t = _payload_column(model, q, com)[arm]   # N m per kg in hand
            tau = np.abs(g + b.mass_kg * t)
            worst_brick = np.maximum(worst_brick, tau)
            ratio = tau / eff
            j = int(np.argmax(ratio))
            if ratio[j] > worst[0]:
                worst = (float(ratio[j]), names[j], f"{p.label} ({pose_name})", float(tau[j]))
            # the heaviest brick this pose allows: |g_i + m t_i| <= budget_i for m >= 0
            moving = np.abs(t) > 1e-12
            if np.any(moving):
                room_nm = budget[moving] - g[moving] * np.sign(t[moving])
                limit_kg = min(limit_kg, float(np.min(room_nm / np.abs(t[moving]))))
        tasks.append(BrickTask(p, pick, place, worst_brick))
    if worst[0] > TORQUE_BUDGET:
        raise WallSpecError(
            f"brick.mass_kg {b.mass_kg} is too heavy for the servos: holding it at {worst[2]} needs "
            f"{worst[3]:.2f} N m on "
            f"{worst[1]}, above {TORQUE_BUDGET:.0%} of its {eff[names.index(worst[1])]:.1f} N m effort limit; "
            f"the heaviest brick this wall allows is {max(limit_kg, 0.0):.3f} kg")
    return WallPlan(spec, bricks, tasks, list(names), open_m, grip_m, max(limit_kg, 0.0), worst[0],
                    magazine_counts(spec))


def _payload_column(model: RobotModel, q: np.ndarray, com_offset_tool_m: np.ndarray) -> np.ndarray:
    """J^T (0, 0, g) for a unit mass at the offset: the torque one kilogram in hand adds."""
    oMt = model.tool_pose(q)
    J = pin.computeFrameJacobian(model.model, model.data, q, model.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)
    Jp = J[:3] - pin.skew(oMt.rotation @ com_offset_tool_m) @ J[3:]
    column: np.ndarray = Jp.T @ np.array([0.0, 0.0, GRAVITY_M_S2])
    return column

