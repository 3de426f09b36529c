"""Base stations along a wall longer than the arm's reach: where the mobile base stops, which bricks
the arm lays from each stop, and in what order (docs/mobile.md, Stations).

For a wall spec with a `[site]` (shared/wall.py), every station is a pose of the base on the floor,
heading along the wall at a standoff from its face, so that the base drives between stations in
straight lines parallel to the wall. The planner

  * finds, per course and standoff, the interval of along-wall offsets from which the arm (its IK,
    from the arm mount's pose on the base) reaches a brick's place pose, its approach pose and the
    straight line between them, with the base up to `reach_margin_m` off its station in any
    horizontal direction;
  * chooses the fewest stations that reach every brick (interval stabbing, greedy on the right ends,
    which is optimal), skipping positions where the footprint would come closer than `clearance_m`
    to an obstacle or a fixed feeder;
  * orders the work so every brick is laid after the bricks it rests on, even when they were laid
    from another station, with the fewest station moves (a search over the visits, each visit laying
    everything it can), and compares that with laying course by course and in one pass.

It refuses, with the reason, a brick no station reaches, a wall whose stations are all blocked, a
drive that would pass an obstacle, and more stations than `max_count`. Pure: numpy and the IK.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path

import numpy as np

from shared.kinematics import ArmIK
from shared.site import Post
from shared.wall import (
    LINE_CHECK_POINTS,
    BrickPlacement,
    Footprint,
    StationsConfig,
    WallSpec,
    WallSpecError,
    brick_size,
    housing_box,
    layout,
    magazine_counts,
    slot_pose,
    solve_down,
    tool_height_above_bottom,
)

# ROBOTIS e-Manual, TurtleBot3 > Specifications (Waffle): 281 x 306 mm, 0.26 m/s; the acceleration
# limit is turtlebot3_navigation2's waffle.yaml (docs/mobile.md, The platform's figures).
WAFFLE_LENGTH_M = 0.281
WAFFLE_WIDTH_M = 0.306
WAFFLE_MAX_SPEED_M_S = 0.26
WAFFLE_ACCEL_M_S2 = 2.5
# turtlebot3_waffle.urdf: the body's collision box is centred 64 mm behind base_footprint's origin
BODY_CENTER_X_M = -0.064
WAFFLE_URDF = Path(__file__).resolve().parents[2] / "shared" / "robots" / "turtlebot3_waffle.urdf"
STANDOFF_STEP_M = 0.01       # standoffs tried within stations.standoff_m
GRID_STEP_M = 0.002          # candidate station positions along the wall
COARSE_STEP_M = 0.01         # reach samples along the wall; each interval's ends then bisected
BISECT_TOL_M = 0.0005
MAX_OFFSET_M = 0.5           # beyond any arm this planner serves
MAX_SEARCH_STATES = 50_000   # the order search gives up past this (it needs a few hundred here)


class StationError(WallSpecError):
    """A wall the base cannot build from stations as the spec allows; the message says why."""


@dataclass(frozen=True)
class SiteBrick:
    placement: BrickPlacement
    along_m: float                   # the brick's centre along the wall from its origin end
    center_m: np.ndarray             # in the site frame (z above the floor)
    supports: tuple[int, ...]        # indices of the bricks it rests on


@dataclass(frozen=True)
class Station:
    index: int                       # along the wall from its origin end
    along_m: float                   # the arm mount's axis along the wall
    pose: tuple[float, float, float]  # base_footprint x, y (m) and heading (rad) in the site frame
    mount_m: np.ndarray              # the arm mount's origin in the site frame
    footprint: Footprint             # in the site frame, feeder included when it rides on the base


@dataclass(frozen=True)
class Visit:
    station: int
    bricks: tuple[int, ...]          # laid here, in this order


@dataclass
class StationPlan:
    spec: WallSpec
    bricks: list[SiteBrick]
    stations: list[Station]
    standoff_m: float
    reach_m: dict[int, tuple[float, float]]   # course -> mount offsets along the wall that reach it
    visits: list[Visit]
    order: str                                # which way of ordering the work this is, and why
    strategies: dict[str, int | None]         # move counts of the named orders (None: breaks the bond)
    drive_m: float                            # between stations, the plan's order
    drive_s: float
    footprint_m: tuple[float, float]          # the base's footprint, along and across its heading
    slack_m: float = 0.0                      # the least any brick's station could move along the wall and still lay it
    feeder_along_m: float | None = None       # a fixed feeder's station (feeder.placement = "table")
    feeder_trips_m: float = 0.0               # the drive to it and back, every brick
    feeder_trips_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def assignment(self) -> dict[int, int]:
        """brick index -> the station it is laid from."""
        return {b: v.station for v in self.visits for b in v.bricks}

    @property
    def moves(self) -> int:
        return len(self.visits) - 1

    @property
    def payload_kg(self) -> float:
        """What a feeder riding on the base carries at the start: every brick and spare."""
        if self.spec.feeder.placement != "base":
            return 0.0
        return sum(magazine_counts(self.spec).values()) * self.spec.brick.mass_kg


def drive_time_s(distance_m: float, speed_m_s: float = WAFFLE_MAX_SPEED_M_S,
                 accel_m_s2: float = WAFFLE_ACCEL_M_S2) -> float:
    """A straight move from rest to rest at the speed and acceleration limits (trapezoid, or
    triangle when too short to reach full speed)."""
    d = abs(distance_m)
    if d <= speed_m_s ** 2 / accel_m_s2:
        return 2.0 * math.sqrt(d / accel_m_s2)
    return d / speed_m_s + speed_m_s / accel_m_s2


def mount_offset(urdf: Path = WAFFLE_URDF, frame: str = "arm_mount") -> np.ndarray:
    """The arm mount's origin in base_footprint, from the platform's URDF (its rotation must be none:
    the arm's x axis is the base's heading)."""
    return frame_offset(urdf, frame)


def frame_offset(urdf: Path = WAFFLE_URDF, frame: str = "arm_mount") -> np.ndarray:
    """A fixed frame's origin in base_footprint, from the platform's URDF; it must not be rotated
    (the arm and the scanner face the base's heading)."""
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(urdf))
    if not model.existFrame(frame):
        raise StationError(f"{urdf} has no frame {frame!r} for the arm to stand on")
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    placement = data.oMf[model.getFrameId(frame)]
    if not np.allclose(placement.rotation, np.eye(3), atol=1e-9):
        raise StationError(f"{frame} is rotated on the base: the station planner needs it facing the base's "
                           f"heading")
    out: np.ndarray = np.array(placement.translation, float)
    return out


def site_posts(spec: WallSpec) -> tuple[Post, ...]:
    """The site's fiducial posts as the localiser's map takes them (shared/site.py); none without a site."""
    if spec.site is None:
        return ()
    return tuple(Post(np.array(c.center_m, float), c.radius_m, f"post {k}") for k, c in enumerate(spec.site.posts))


# --- the site's geometry ---------------------------------------------------------------------------

class _Site:
    """The wall's frame on the site: along (U) from its origin end, across (V) toward the base's side."""

    def __init__(self, spec: WallSpec):
        if spec.site is None:
            raise StationError("the wall spec has no [site]: stations are poses on a site's floor")
        self.spec, self.site = spec, spec.site
        h = math.radians(spec.site.heading_deg)
        self.heading = h
        self.u = np.array([math.cos(h), math.sin(h)])
        self.v = np.array([-self.u[1], self.u[0]])
        self.origin = np.asarray(spec.site.origin_m, float)

    def xy(self, along: float, across: float) -> np.ndarray:
        out: np.ndarray = self.origin + along * self.u + across * self.v
        return out

    def wall_coords(self, xy: np.ndarray) -> tuple[float, float]:
        d = np.asarray(xy, float)[:2] - self.origin
        return float(d @ self.u), float(d @ self.v)


def site_bricks(spec: WallSpec) -> list[SiteBrick]:
    """Every brick of the wall on the site, with the bricks below it that it rests on."""
    site = _Site(spec)
    w = spec.wall
    hw = math.radians(w.heading_deg)
    uw = np.array([math.cos(hw), math.sin(hw)])
    placed = layout(spec)
    along = [float((p.center_m[:2] - np.asarray(w.origin_m, float)) @ uw) for p in placed]
    out = []
    for p, a in zip(placed, along, strict=True):
        half = p.size_m[0] / 2
        sup = tuple(q.index for q, aq in zip(placed, along, strict=True) if q.course == p.course - 1
                    and min(a + half, aq + q.size_m[0] / 2) - max(a - half, aq - q.size_m[0] / 2) > 0)
        xy = site.xy(a, 0.0)
        z = site.site.surface_height_m + float(p.center_m[2])
        out.append(SiteBrick(p, a, np.array([xy[0], xy[1], z]), sup))
    return out


def base_footprint_local(spec: WallSpec, mount_m: np.ndarray) -> Footprint:
    """The base's footprint in base_footprint: the Waffle's, grown to hold a feeder riding on it."""
    corners = [np.array([BODY_CENTER_X_M + sx * WAFFLE_LENGTH_M / 2, sy * WAFFLE_WIDTH_M / 2])
               for sx in (-1, 1) for sy in (-1, 1)]
    if spec.feeder.placement == "base":
        for f in _feeder_boxes(spec):
            corners += [c + mount_m[:2] for c in f.corners()]
    pts = np.array(corners)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return Footprint("the base", (lo + hi) / 2, (hi - lo) / 2, 0.0)


def _feeder_boxes(spec: WallSpec) -> list[Footprint]:
    """The used dispensers' slots and housings, in the frame their positions are given in."""
    out = []
    for kind, n in magazine_counts(spec).items():
        if not n:
            continue
        c, yaw = slot_pose(spec, kind)
        out.append(Footprint(f"feeder.{kind} slot", c[:2], brick_size(spec, kind)[:2] / 2, yaw))
        box = housing_box(spec, kind)
        if box is not None:
            out.append(Footprint(f"feeder.{kind} housing", box[0][:2], box[1][:2], box[2]))
    return out


def _obstacles(spec: WallSpec, clearance_m: float) -> list[Footprint]:
    """Everything on the floor the footprint must keep `clearance_m` from, grown by it (a fixed
    feeder included)."""
    assert spec.site is not None
    out = [Footprint(f"obstacle {o.name!r}", np.asarray(o.center_m, float),
                     np.array(o.size_m[:2]) / 2 + clearance_m, math.radians(o.yaw_deg)) for o in spec.site.obstacles]
    if spec.feeder.placement == "table":
        out += [Footprint(f.what, f.center, f.half + clearance_m, f.yaw) for f in _feeder_boxes(spec)]
    return out


# --- reach --------------------------------------------------------------------------------------------

class ArmClearance:
    """Whether the arm, at a configuration, keeps `margin_m` from its own base: reaching down from a
    platform's plate, the upper arm comes against the base link before the IK runs out."""

    def __init__(self, arm_urdf: str | Path, joint_names: list[str], margin_m: float):
        import mujoco

        from shared.scene import build_spec

        self._mj = mujoco
        self.model = build_spec(arm_urdf, table=False).compile()
        self.data = mujoco.MjData(self.model)
        self.margin_m = margin_m
        self._qadr = [int(self.model.jnt_qposadr[self.model.joint(n).id]) for n in joint_names]
        root = 1   # the URDF's root link, the arm's base
        near = {b for b in range(self.model.nbody) if self.model.body_parentid[b] in (0, root)}
        geoms = range(self.model.ngeom)
        self._pairs = [(a, b) for a in geoms if self.model.geom_bodyid[a] not in near
                       for b in geoms if self.model.geom_bodyid[b] == root]

    def clear(self, q_arm: np.ndarray) -> bool:
        self.data.qpos[self._qadr] = q_arm
        self._mj.mj_kinematics(self.model, self.data)
        return all(self._mj.mj_geomDistance(self.model, self.data, a, b, self.margin_m, None) >= self.margin_m
                   for a, b in self._pairs)


def _reaches(ik: ArmIK, spec: WallSpec, x_m: float, y_m: float, z_tool_m: float, yaw_rad: float,
             margin_m: float, arm: ArmClearance | None = None) -> bool:
    """Tool-down place (or pick) pose, its approach and the line between, in the arm's frame, with the
    base off by `margin_m` along and across (and, with `arm`, the arm clear of its own base)."""
    offsets = [(0.0, 0.0)]
    if margin_m > 0:
        offsets += [(margin_m, 0.0), (-margin_m, 0.0), (0.0, margin_m), (0.0, -margin_m)]
    heights = z_tool_m + spec.motion.approach_m * np.linspace(1.0, 0.0, LINE_CHECK_POINTS)
    for ex, ey in offsets:
        for z in (heights[0], heights[-1], *heights[1:-1]):
            try:
                q, _ = solve_down(ik, np.array([x_m + ex, y_m + ey, z]), yaw_rad, None, "")
            except WallSpecError:
                return False
            if arm is not None and not arm.clear(q):
                return False
    return True


def place_tool_z(spec: WallSpec, course: int) -> float:
    """The tool point's height above the floor when it lets go of a brick of `course`."""
    assert spec.site is not None
    return (spec.site.surface_height_m + course * spec.brick.height_m + spec.motion.place_gap_m
            + tool_height_above_bottom(spec))


def reach_interval(spec: WallSpec, ik: ArmIK, mount_m: np.ndarray, course: int, standoff_m: float,
                   margin_m: float, arm: ArmClearance | None = None) -> tuple[float, float] | None:
    """The brick-minus-mount offsets along the wall from which the arm lays a brick of `course` with
    the margin, as [lo, hi] (the run of reachable samples nearest zero, its ends bisected); None
    when there is none."""
    y = -(spec.brick.width_m / 2 + standoff_m)
    z = place_tool_z(spec, course) - float(mount_m[2])

    def ok(dx: float) -> bool:
        return _reaches(ik, spec, dx, y, z, 0.0, margin_m, arm)

    xs = np.arange(-MAX_OFFSET_M, MAX_OFFSET_M + 1e-9, COARSE_STEP_M)
    flags = [ok(float(x)) for x in xs]
    runs: list[tuple[int, int]] = []
    for i, f in enumerate(flags):
        if f and (not runs or runs[-1][1] != i - 1):
            runs.append((i, i))
        elif f:
            runs[-1] = (runs[-1][0], i)
    if not runs:
        return None
    i0, i1 = min(runs, key=lambda r: (0 if xs[r[0]] <= 0 <= xs[r[1]] else 1, -(r[1] - r[0])))

    def edge(inside: float, outside: float) -> float:
        while abs(outside - inside) > BISECT_TOL_M:
            mid = (inside + outside) / 2
            inside, outside = (mid, outside) if ok(mid) else (inside, mid)
        return inside

    lo = edge(float(xs[i0]), float(xs[i0] - COARSE_STEP_M)) if i0 > 0 else float(xs[i0])
    hi = edge(float(xs[i1]), float(xs[i1] + COARSE_STEP_M)) if i1 < len(xs) - 1 else float(xs[i1])
    return lo, hi


# --- choosing stations ---------------------------------------------------------------------------------

@dataclass
class _Line:
    """The candidate positions of one standoff: the grid along the wall and which are free."""
    standoff_m: float
    positions: np.ndarray
    blocked_by: list[str | None]
    feeder_ok: list[float] = field(default_factory=list)   # free positions that reach a fixed feeder

    def free(self) -> np.ndarray:
        return np.array([b is None for b in self.blocked_by])


def _station(site: _Site, spec: WallSpec, mount_m: np.ndarray, local: Footprint, index: int, along: float,
             standoff: float) -> Station:
    m = site.xy(along, spec.brick.width_m / 2 + standoff)
    c, s = math.cos(site.heading), math.sin(site.heading)
    rot = np.array([[c, -s], [s, c]])
    base = m - rot @ mount_m[:2]
    fp = Footprint("the base", base + rot @ local.center, local.half, site.heading)
    # the base stands on the floor, so the mount is its height above the floor
    return Station(index, along, (float(base[0]), float(base[1]), site.heading),
                   np.array([m[0], m[1], float(mount_m[2])]), fp)


def _sweep(site: _Site, spec: WallSpec, mount_m: np.ndarray, local: Footprint, standoff: float, a: float,
           b: float) -> Footprint:
    """The floor the footprint covers driving from `a` to `b` along the wall."""
    fa = _station(site, spec, mount_m, local, 0, a, standoff).footprint
    grow = np.array([abs(b - a) / 2, 0.0])
    return Footprint("the drive", fa.center + site.u * (b - a) / 2, fa.half + grow, fa.yaw)


def _stab(intervals: list[tuple[float, float]], line: _Line, right: bool) -> list[float] | int:
    """Fewest free positions hitting every interval: greedy on the right ends (or, mirrored, on the
    left ends). An int is the index of an interval no free position hits."""
    free = line.free()
    pos = line.positions
    order = sorted(range(len(intervals)), key=lambda i: intervals[i][1] if right else -intervals[i][0])
    chosen: list[float] = []
    for i in order:
        lo, hi = intervals[i]
        if any(lo - 1e-9 <= p <= hi + 1e-9 for p in chosen):
            continue
        ok = free & (pos >= lo - 1e-9) & (pos <= hi + 1e-9)
        if not ok.any():
            return i
        chosen.append(float(pos[ok].max() if right else pos[ok].min()))
    return sorted(chosen)


def _recentre(stations: list[float], intervals: list[tuple[float, float]], line: _Line) -> list[float]:
    """Each station in turn moved to the middle of what only it covers (nearest free position), which
    keeps every brick covered and evens the margins."""
    free, pos = line.free(), line.positions
    out = list(stations)
    for k in range(len(out)):
        def covers(p: float, iv: tuple[float, float]) -> bool:
            return iv[0] - 1e-9 <= p <= iv[1] + 1e-9
        others = [out[j] for j in range(len(out)) if j != k]
        own = [iv for iv in intervals if covers(out[k], iv) and not any(covers(p, iv) for p in others)]
        if not own:
            continue
        lo, hi = max(iv[0] for iv in own), min(iv[1] for iv in own)
        ok = free & (pos >= lo - 1e-9) & (pos <= hi + 1e-9)
        if ok.any():
            cand = pos[ok]
            out[k] = float(cand[np.argmin(np.abs(cand - (lo + hi) / 2))])
    return sorted(out)


def _even(n: int, bricks: list[SiteBrick], intervals: list[tuple[float, float]], line: _Line) -> list[float] | None:
    """`n` stations spread evenly over the bricks (each at the middle of its share), on free
    positions; None when that leaves a brick unreached. The greedy placements crowd the overlaps at
    one end, and where the overlaps fall decides how many bricks over a join wait for a return."""
    a0, a1 = min(b.along_m for b in bricks), max(b.along_m for b in bricks)
    free, pos = line.free(), line.positions
    if not free.any():
        return None
    out = []
    for k in range(n):
        target = a0 + (a1 - a0) * (2 * k + 1) / (2 * n)
        cand = pos[free]
        out.append(float(cand[np.argmin(np.abs(cand - target))]))
    if any(not any(lo - 1e-9 <= p <= hi + 1e-9 for p in out) for lo, hi in intervals):
        return None
    return out


# --- ordering the work ------------------------------------------------------------------------------------

def _laying_order(bricks: list[SiteBrick]) -> list[int]:
    """Course by course, each from the wall's origin end."""
    return sorted(range(len(bricks)), key=lambda i: (bricks[i].placement.course, bricks[i].along_m))


def _lay(laid: frozenset[int], k: int, covered: list[set[int]],
         bricks: list[SiteBrick], order: list[int] | None = None) -> tuple[frozenset[int], tuple[int, ...]]:
    """Everything station k can lay once `laid` is: bricks it reaches whose supports are all laid,
    course by course from the origin end (`order`, `_laying_order`), until nothing more can be."""
    done, new = set(laid), []
    for b in order if order is not None else _laying_order(bricks):
        if b not in done and k in covered[b] and all(s in done for s in bricks[b].supports):
            done.add(b)
            new.append(b)
    return frozenset(done), tuple(new)


def _best_order(stations: list[float], covered: list[set[int]], bricks: list[SiteBrick]) -> list[Visit] | None:
    """The visits with the fewest moves that lay every brick after its supports (then the shortest
    drive): a uniform-cost search over (bricks laid, station), every visit laying all it can."""
    n, everything = len(stations), frozenset(range(len(bricks)))
    order = _laying_order(bricks)
    heap: list[tuple[int, float, int, frozenset[int], int, tuple[Visit, ...]]] = []
    tie = 0
    for k in range(n):
        laid, new = _lay(frozenset(), k, covered, bricks, order)
        if new:
            heapq.heappush(heap, (0, 0.0, tie, laid, k, (Visit(k, new),)))
            tie += 1
    seen: set[tuple[frozenset[int], int]] = set()
    while heap and len(seen) < MAX_SEARCH_STATES:
        moves, dist, _, laid, k, visits = heapq.heappop(heap)
        if laid == everything:
            return list(visits)
        if (laid, k) in seen:
            continue
        seen.add((laid, k))
        for j in range(n):
            if j == k:
                continue
            nxt, new = _lay(laid, j, covered, bricks, order)
            if new and (nxt, j) not in seen:
                step = abs(stations[j] - stations[k])
                heapq.heappush(heap, (moves + 1, dist + step, tie, nxt, j, visits + (Visit(j, new),)))
                tie += 1
    return None


def _one_pass(n: int, covered: list[set[int]], bricks: list[SiteBrick]) -> list[Visit] | None:
    """Station by station, once along the wall from its origin end (or the other way): None when the
    bond cannot be kept that way."""
    for seq in (range(n), range(n - 1, -1, -1)):
        laid: frozenset[int] = frozenset()
        visits = []
        for k in seq:
            laid, new = _lay(laid, k, covered, bricks)
            visits.append(Visit(k, new))
        if len(laid) == len(bricks):
            return [v for v in visits if v.bricks]
    return None


def _course_by_course(n: int, covered: list[set[int]], bricks: list[SiteBrick]) -> list[Visit]:
    """Each course finished before the next: one pass per course, turning at each end."""
    visits: list[Visit] = []
    laid: set[int] = set()
    courses = sorted({b.placement.course for b in bricks})
    forward = True
    for c in courses:
        for k in (range(n) if forward else range(n - 1, -1, -1)):
            new = tuple(b for b in sorted(range(len(bricks)), key=lambda i: bricks[i].along_m)
                        if bricks[b].placement.course == c and b not in laid and k in covered[b])
            if new:
                laid.update(new)
                if visits and visits[-1].station == k:
                    visits[-1] = Visit(k, visits[-1].bricks + new)
                else:
                    visits.append(Visit(k, new))
        forward = not forward
    return visits


def _drive_m(visits: list[Visit], stations: list[float]) -> float:
    return sum(abs(stations[b.station] - stations[a.station]) for a, b in pairwise(visits))


def _passes(visits: list[Visit]) -> int:
    """Runs of moves in one direction along the wall."""
    steps = [np.sign(b.station - a.station) for a, b in pairwise(visits)]
    return 1 + sum(1 for s, t in pairwise(steps) if s != t)


# --- the planner ------------------------------------------------------------------------------------------

def plan_stations(spec: WallSpec, ik: ArmIK, mount_m: np.ndarray, arm: ArmClearance | None = None) -> StationPlan:
    """The fewest stations that lay every brick of `spec`'s wall with the reach margin, and the order
    with the fewest moves that keeps the bond. StationError says why when there is none. With `arm`,
    a brick is in reach only where the arm also keeps clear of its own base."""
    spec.check()
    site = _Site(spec)
    cfg = spec.stations or StationsConfig()
    bricks = site_bricks(spec)
    mount_m = np.asarray(mount_m, float)
    local = base_footprint_local(spec, mount_m)
    obstacles = _obstacles(spec, cfg.clearance_m)
    _check_feeder_on_base(spec, ik, cfg)
    courses = sorted({b.placement.course for b in bricks})
    lo_s, hi_s = cfg.standoff_m
    standoffs = [float(s) for s in np.arange(lo_s, hi_s + 1e-9, STANDOFF_STEP_M)] or [lo_s]
    if standoffs[-1] < hi_s - 1e-9:
        standoffs.append(hi_s)
    reasons: list[tuple[int, str]] = []      # (rank, why): the most telling refusal wins
    best: tuple[tuple[int, int, float, float], StationPlan] | None = None
    for standoff in standoffs:
        # the footprint's side toward the wall, from the wall's face
        near = standoff + float((local.center[1] - mount_m[1]) - local.half[1])
        if near < cfg.clearance_m - 1e-9:
            gap = (f"comes within {near * 1e3:.0f} mm of the wall's face" if near >= 0
                   else f"overlaps the wall's face by {-near * 1e3:.0f} mm")
            reasons.append((0, f"at a standoff of {standoff * 1e3:.0f} mm the base's footprint {gap} "
                               f"(stations.clearance_m {cfg.clearance_m * 1e3:.0f} mm)"))
            continue
        reach = {c: reach_interval(spec, ik, mount_m, c, standoff, cfg.reach_margin_m, arm) for c in courses}
        out = [b for b in bricks if reach[b.placement.course] is None]
        if out:
            reasons.append((2, f"{out[0].placement.label} is out of the arm's reach from every station: no mount "
                               f"position along the wall lays it with a {cfg.reach_margin_m * 1e3:.0f} mm margin "
                               f"(standoffs {lo_s * 1e3:.0f}-{hi_s * 1e3:.0f} mm from the face)"))
            continue
        intervals = []
        for b in bricks:
            r = reach[b.placement.course]
            assert r is not None
            intervals.append((b.along_m - r[1], b.along_m - r[0]))
        grid = np.arange(min(i[0] for i in intervals) - GRID_STEP_M, max(i[1] for i in intervals) + 2 * GRID_STEP_M,
                         GRID_STEP_M)
        blocked: list[str | None] = []
        for a in grid:
            fp = _station(site, spec, mount_m, local, 0, float(a), standoff).footprint
            blocked.append(next((o.what for o in obstacles if fp.overlaps(o)), None))
        line = _Line(standoff, grid, blocked)
        if spec.feeder.placement == "table":
            line.feeder_ok = _feeder_positions(spec, ik, site, mount_m, line)
        for right in (True, False):
            chosen = _stab(intervals, line, right)
            if isinstance(chosen, int):
                b = bricks[chosen]
                lo, hi = intervals[chosen]
                mid = int(np.argmin(np.abs(grid - (lo + hi) / 2)))
                reasons.append((1, f"every station that reaches {b.placement.label} is blocked: at a standoff of "
                                   f"{standoff * 1e3:.0f} mm the base would stand within "
                                   f"{cfg.clearance_m * 1e3:.0f} mm "
                                   f"of {blocked[mid]}"))
                break
            for positions in (chosen, _recentre(chosen, intervals, line), _even(len(chosen), bricks, intervals, line)):
                if positions is None:
                    continue
                plan = _order(spec, ik, site, bricks, positions, intervals, standoff, reach, mount_m, local,
                              obstacles, line)
                if isinstance(plan, str):
                    reasons.append((1, plan))
                    continue
                # then the most slack: the stations as far inside their bricks' reach as they can be
                key = (len(plan.stations), plan.moves, round(plan.drive_m + plan.feeder_trips_m, 6),
                       -round(plan.slack_m, 6))
                if best is None or key < best[0]:
                    best = (key, plan)
    if best is None:
        # the most telling kind of refusal, and of those the one at the largest standoff tried
        raise StationError(max(enumerate(reasons), key=lambda r: (r[1][0], r[0]))[1][1] if reasons else "no standoff")
    plan = best[1]
    if len(plan.stations) > cfg.max_count:
        raise StationError(f"the wall needs {len(plan.stations)} stations, more than stations.max_count "
                           f"{cfg.max_count}")
    return plan


def _order(spec: WallSpec, ik: ArmIK, site: _Site, bricks: list[SiteBrick], positions: list[float],
           intervals: list[tuple[float, float]], standoff: float, reach: dict[int, tuple[float, float] | None],
           mount_m: np.ndarray, local: Footprint, obstacles: list[Footprint], line: _Line) -> StationPlan | str:
    """The plan for stations at `positions`, or why its drives are not clear."""
    covered = [{k for k, p in enumerate(positions) if lo - 1e-9 <= p <= hi + 1e-9} for lo, hi in intervals]
    visits = _best_order(positions, covered, bricks)
    if visits is None:
        return f"no order of visits to the stations at {positions} lays every brick after its supports"
    for a, b in pairwise(visits):
        sweep = _sweep(site, spec, mount_m, local, standoff, positions[a.station], positions[b.station])
        hit = next((o.what for o in obstacles if sweep.overlaps(o)), None)
        if hit is not None:
            return (f"the drive from station {a.station} to station {b.station} along the wall would bring the base "
                    f"within clearance of {hit}")
    one = _one_pass(len(positions), covered, bricks)
    cbc = _course_by_course(len(positions), covered, bricks)
    strategies: dict[str, int | None] = {"station by station (one pass)": None if one is None else len(one) - 1,
                                         "course by course": len(cbc) - 1}
    moves = len(visits) - 1
    if one is not None and moves == len(one) - 1:
        order = ("station by station in one pass: the stations overlap enough that every brick's supports are "
                 "laid by the time it is reached")
    elif moves == len(cbc) - 1:
        order = "course by course: the bricks over a join between stations need both stations' bricks below first"
    else:
        order = (f"{_passes(visits)} passes along the wall, each station laying everything whose supports are down: "
                 f"fewer moves than one pass per course")
    drive = _drive_m(visits, positions)
    stations = [_station(site, spec, mount_m, local, k, p, standoff) for k, p in enumerate(positions)]
    drive_s = sum(drive_time_s(abs(positions[b.station] - positions[a.station])) for a, b in pairwise(visits))
    plan = StationPlan(spec, bricks, stations, standoff, {c: r for c, r in reach.items() if r is not None}, visits,
                       order, strategies, drive, drive_s,
                       (float(2 * local.half[0]), float(2 * local.half[1])))
    plan.slack_m = min(min(positions[k] - intervals[b][0], intervals[b][1] - positions[k])
                       for b, k in plan.assignment.items())
    if spec.feeder.placement == "table":
        _fixed_feeder(plan, line)
    return plan


def _check_feeder_on_base(spec: WallSpec, ik: ArmIK, cfg: StationsConfig) -> None:
    """A feeder riding on the base stands where it would on the table, in the arm's frame: every
    slot's pick must be reachable there."""
    if spec.feeder.placement != "base":
        return
    for kind, n in magazine_counts(spec).items():
        if not n:
            continue
        c, yaw = slot_pose(spec, kind)
        z = tool_height_above_bottom(spec)
        if not _reaches(ik, spec, float(c[0]), float(c[1]), z, yaw, 0.0):
            raise StationError(f"feeder.{kind} at ({c[0]:.3f}, {c[1]:.3f}) m on the base is out of the arm's reach")


FEEDER_SCAN_STEP = 5         # every 5th candidate position (10 mm) is tried as a fixed feeder's station


def _feeder_positions(spec: WallSpec, ik: ArmIK, site: _Site, mount_m: np.ndarray, line: _Line) -> list[float]:
    """The free positions on the stations' line from which the arm picks from every slot of a feeder
    standing on the site, with the margin."""
    assert spec.site is not None
    cfg = spec.stations or StationsConfig()
    slots = []
    for kind, n in magazine_counts(spec).items():
        if n:
            c, yaw = slot_pose(spec, kind)
            along, across = site.wall_coords(c[:2])
            slots.append((along, across, yaw - site.heading))
    z = spec.site.surface_height_m + tool_height_above_bottom(spec) - float(mount_m[2])
    c_mount = spec.brick.width_m / 2 + line.standoff_m
    tried = zip(line.positions[::FEEDER_SCAN_STEP], line.blocked_by[::FEEDER_SCAN_STEP], strict=True)
    pos = [float(p) for p, b in tried if b is None]
    return [p for p in pos
            if all(_reaches(ik, spec, a - p, c - c_mount, z, y, cfg.reach_margin_m) for a, c, y in slots)]


def _fixed_feeder(plan: StationPlan, line: _Line) -> None:
    """A feeder standing on the site: its station is the free position that reaches its slots and
    costs the least driving, a trip there and back for every brick laid elsewhere."""
    if not line.feeder_ok:
        raise StationError("feeder.placement is 'table' but no free station on the line along the wall reaches the "
                           "feeder's slots: move the feeder within reach of the stations' line")
    at = {k: st.along_m for k, st in enumerate(plan.stations)}

    def cost(p: float) -> float:
        return sum(2 * drive_time_s(at[v.station] - p) * len(v.bricks) for v in plan.visits)

    best = min(line.feeder_ok, key=cost)
    plan.feeder_along_m = best
    plan.feeder_trips_s = cost(best)
    plan.feeder_trips_m = sum(2 * abs(at[v.station] - best) * len(v.bricks) for v in plan.visits)


def fixed_feeder_cost(plan: StationPlan, feeder_along_m: float) -> tuple[float, float]:
    """(metres, seconds) of driving a fixed feeder at `feeder_along_m` on the stations' line would add:
    to it and back for every brick (the arm carries one)."""
    at = [s.along_m for s in plan.stations]
    dist = sum(2 * abs(at[v.station] - feeder_along_m) * len(v.bricks) for v in plan.visits)
    time = sum(2 * drive_time_s(at[v.station] - feeder_along_m) * len(v.bricks) for v in plan.visits)
    return dist, time
