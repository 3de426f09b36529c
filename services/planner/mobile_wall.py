"""A wall longer than the arm's reach, built from a mobile base station by station (docs/mobile.md,
The long wall). Pure core: no bus, no threads; it meets the base through a `BasePort` and the arm
through the goal runner's `Port`.

For each visit of the station plan (services/planner/stations.py) the runner
  * drives the base to the station along the stations' line (`drive_twist`: a speed profile on the
    distance left, heading and cross-track held by feedback on the pose estimate), watching every
    scan for something in the way that the site map does not hold (`in_the_way`);
  * localises it from standing scans against the site map (services/planner/localise.py), from the
    prior that odometry carries since the last fix, taking more scans while the estimate is only
    uncertain and aborting with the localiser's reason when it is lost;
  * re-plans the visit's bricks in the arm's frame from that estimate (`station_plan`), the bricks
    laid from earlier stations standing as obstacles, and lays them with the goal runner.
The estimate of where the base is comes only from odometry and scans; ground truth stays in the sim.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Protocol, cast

import numpy as np

from services.planner.bricklaying import PlanningScene, check_lines
from services.planner.localise import GOOD, LOST, UNCERTAIN, Localisation, LocaliseConfig, localise, wrap
from services.planner.runner import (
    ABORTED,
    ACCEPTED,
    ACTIVE,
    CANCELED,
    SUCCEEDED,
    GoalRunner,
    Port,
    Signals,
    WallRun,
    outcomes,
)
from services.planner.stations import (
    BODY_CENTER_X_M,
    WAFFLE_LENGTH_M,
    WAFFLE_WIDTH_M,
    StationPlan,
)
from shared.config import Config
from shared.kinematics import ArmIK
from shared.messages import BrickOutcome, Quaternion, Transform, Vector3
from shared.mobile_scene import SCAN_FRAME
from shared.robot import RobotModel
from shared.site import Scan, SiteMap, site_features
from shared.wall import BrickPlacement, WallPlan, WallSpec, plan_placements, site_layout

Pose2 = tuple[float, float, float]   # x m, y m, heading rad


def compose(a: Pose2, b: Pose2) -> Pose2:
    """a ⊕ b: pose b given in the frame of pose a."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap(a[2] + b[2])


def inverse(a: Pose2) -> Pose2:
    c, s = math.cos(a[2]), math.sin(a[2])
    return -c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2]


@dataclass(frozen=True)
class DriveConfig:
    """How the base drives between stations. Below the Waffle's 0.26 m/s and 2.5 m/s^2: the presented
    bricks ride loose on the feeder's trays, and a gentle stop leaves the base where odometry says."""
    speed_m_s: float = 0.15
    accel_m_s2: float = 0.3
    heading_gain_per_s: float = 3.0
    cross_gain_per_m_s: float = 6.0
    stop_tol_m: float = 0.002          # along the line: done within this of the station
    settle_s: float = 0.5              # standing still before the scans (the base's rocking dies out)
    timeout_margin_s: float = 10.0     # beyond the profile's own time
    look_ahead_m: float = 0.10         # a return this far beyond the front (or back) in the way stops the base
    corridor_margin_m: float = 0.01    # beside the footprint, within the stations' clearance


@dataclass(frozen=True)
class LocaliseRounds:
    """Scans taken at a station: `batch` at a time until the estimate is good, at most `max_scans`."""
    batch: int = 10
    max_scans: int = 200
    first_sigma_m: float = 0.02        # where the base was put down by hand
    first_sigma_rad: float = math.radians(2.0)
    drift_per_m: float = 0.02          # odometry's position error grows by this per metre driven
    drift_rad_per_m: float = math.radians(1.0)
    floor_sigma_m: float = 0.003       # and never below this (a stop, the wheels' backlash)
    floor_sigma_rad: float = math.radians(0.2)


@dataclass(frozen=True)
class BaseFrames:
    """Fixed frames on the base, in base_footprint (from its URDF)."""
    scan_m: np.ndarray      # base_scan origin (x, y, z)
    mount_m: np.ndarray     # the arm's base (x, y, z)
    length_m: float = WAFFLE_LENGTH_M
    width_m: float = WAFFLE_WIDTH_M
    body_center_x_m: float = BODY_CENTER_X_M
    # turtlebot3_waffle.urdf: the body's box tops out at 0.104 m; above it, under the arm, the LDS-01
    # and the 0.12 m mount plate up to the arm's base
    body_top_m: float = 0.104
    plate_half_m: float = 0.06


class BaseLost(RuntimeError):
    """The base (or its odometry, or its scanner) stopped answering; the message says which."""


class BasePort(Protocol):
    """What the station runner needs of the base. A method may raise BaseLost."""

    def lost(self) -> str:
        """Why the base cannot be driven now ('' when it can): it left the bus."""

    def fixed(self, pose: Pose2, covariance: np.ndarray) -> None:
        """Where the base was found at a stop (base_footprint, site frame) and the fix's 3 x 3 covariance."""

    def drive(self, v_m_s: float, omega_rad_s: float) -> None:
        """Command a twist and let one control period pass (10 ms)."""

    def odom(self) -> Pose2:
        """The base's pose in the odometry frame, now."""

    def time_s(self) -> float:
        """The base's clock (simulated time in a sim)."""

    def latest_scan(self) -> tuple[int, Scan | None]:
        """The newest scan and its sequence number (0 before the first)."""

    def scans(self, n: int) -> list[Scan]:
        """`n` fresh scans of the standing base."""

    def stop(self) -> None:
        """Zero twist now; the drive ramps to rest."""


@dataclass
class Stop:
    """What happened at one visit: the drive, the localisation and the bricks."""
    visit: int
    station: int
    drive_m: float = 0.0
    drive_s: float = 0.0
    scans: int = 0
    estimate: Pose2 = (math.nan, math.nan, math.nan)   # base_footprint in the site frame
    sigma_m: float = math.nan
    sigma_deg: float = math.nan
    status: str = ""
    fix_s: float = math.nan     # when the fix's last scan came
    start_s: float = 0.0
    end_s: float = 0.0
    run: WallRun | None = None


@dataclass
class MobileRun:
    state: int
    message: str
    stops: list[Stop] = field(default_factory=list)
    outcomes: dict[int, BrickOutcome] = field(default_factory=dict)   # every brick's, by the wall's numbers


def drive_twist(pose: Pose2, target: Pose2, v_now_m_s: float, cfg: DriveConfig,
                dt_s: float = 0.01) -> tuple[float, float, float]:
    """(v, omega, distance left along the line) to drive from `pose` to `target` on the line through
    `target` along its heading: speed from the distance left (stopping at `accel_m_s2`) and from
    `v_now_m_s` (speeding up at it, one step of `dt_s`), heading and cross-track error fed back to
    the turn rate."""
    c, s = math.cos(target[2]), math.sin(target[2])
    dx, dy = target[0] - pose[0], target[1] - pose[1]
    along = c * dx + s * dy            # + : the station is ahead (along its heading)
    cross = -s * dx + c * dy           # + : the line is to the left
    v_max = min(cfg.speed_m_s, math.sqrt(2.0 * cfg.accel_m_s2 * max(abs(along) - cfg.stop_tol_m / 2, 0.0)),
                abs(v_now_m_s) + cfg.accel_m_s2 * dt_s)
    v = math.copysign(v_max, along)
    # the turn that brings heading and cross-track to the line, driving forward or backward
    heading_err = wrap(target[2] - pose[2])
    omega = cfg.heading_gain_per_s * heading_err + cfg.cross_gain_per_m_s * cross * v
    return v, omega, along


def in_the_way(scan: Scan, forward: bool, frames: BaseFrames, cfg: DriveConfig) -> float | None:
    """The distance ahead of the footprint's front (behind its back when not `forward`) of the nearest
    return in the base's corridor within `look_ahead_m`, or None when the way is clear."""
    pts, _ = scan.points_m()
    if not len(pts):
        return None
    x = pts[:, 0] + frames.scan_m[0] - frames.body_center_x_m   # from the body's centre
    y = pts[:, 1] + frames.scan_m[1]
    half_l, half_w = frames.length_m / 2, frames.width_m / 2 + cfg.corridor_margin_m
    beyond = x - half_l if forward else -x - half_l
    hit = (np.abs(y) <= half_w) & (beyond > 0) & (beyond <= cfg.look_ahead_m)
    return float(beyond[hit].min()) if hit.any() else None


REST_M = 0.00005        # odometry moving less than this in a control period: at rest
REST_WAIT_S = 1.5       # the longest a stop from full speed needs, with margin


def brake_to_rest(base: BasePort) -> bool:
    """Zero twists until odometry says the base is at rest (the drive ramps it down); False when
    it still moves after REST_WAIT_S."""
    t_end = base.time_s() + REST_WAIT_S
    last = base.odom()
    while base.time_s() < t_end:
        base.drive(0.0, 0.0)
        now = base.odom()
        if math.hypot(now[0] - last[0], now[1] - last[1]) < REST_M and abs(wrap(now[2] - last[2])) < REST_M:
            return True
        last = now
    return False


def scanner_pose(base: Pose2, frames: BaseFrames) -> Pose2:
    return compose(base, (float(frames.scan_m[0]), float(frames.scan_m[1]), 0.0))


def base_from_scanner(scanner: Pose2, frames: BaseFrames) -> Pose2:
    return compose(scanner, inverse((float(frames.scan_m[0]), float(frames.scan_m[1]), 0.0)))


def footprint_covariance(scanner_cov: np.ndarray, heading_rad: float, frames: BaseFrames) -> np.ndarray:
    """The covariance of base_footprint's pose from the scanner's: the scanner's offset on the base
    turns a heading error into a position error."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    sx, sy = float(frames.scan_m[0]), float(frames.scan_m[1])
    # footprint = scanner - R(heading) s: its derivative by the heading is -R'(heading) s
    j = np.array([[1.0, 0.0, s * sx + c * sy], [0.0, 1.0, -c * sx + s * sy], [0.0, 0.0, 1.0]])
    cov: np.ndarray = j @ scanner_cov @ j.T
    return cov


def station_plan(spec: WallSpec, model: RobotModel, ik: ArmIK, urdf_path: str, base: Pose2, frames: BaseFrames,
                 lay: list[BrickPlacement], laid: list[BrickPlacement]) -> tuple[WallPlan, PlanningScene]:
    """The visit's plan in the arm's frame with the base at `base` (site frame): `lay` (site frame,
    in laying order) re-posed and planned, the bricks `laid` before standing as obstacles, the floor
    below and the platform's body under the arm as obstacles too."""
    mount = compose(base, (float(frames.mount_m[0]), float(frames.mount_m[1]), 0.0))
    to_arm = inverse(mount)
    z0 = float(frames.mount_m[2])

    def arm_frame(p: BrickPlacement, index: int) -> BrickPlacement:
        x, y, yaw = compose(to_arm, (float(p.center_m[0]), float(p.center_m[1]), p.yaw_rad))
        return replace(p, index=index, center_m=np.array([x, y, float(p.center_m[2]) - z0]), yaw_rad=yaw)

    bricks = [arm_frame(p, k) for k, p in enumerate(lay)]
    plan = plan_placements(spec, model, ik, bricks)
    boxes = [(b.center_m, b.size_m / 2, b.yaw_rad) for b in (arm_frame(p, 0) for p in laid)]
    # the platform under the arm: its body, then the scanner and the plate up to the arm's base
    body_x = frames.body_center_x_m - float(frames.mount_m[0])
    top = frames.body_top_m - z0
    boxes.append((np.array([body_x, 0.0, (top - z0) / 2]),
                  np.array([frames.length_m / 2, frames.width_m / 2, (top + z0) / 2]), 0.0))
    boxes.append((np.array([0.0, 0.0, top / 2]), np.array([frames.plate_half_m, frames.plate_half_m, -top / 2]), 0.0))
    scene = PlanningScene(urdf_path, plan, spec.motion.collision_margin_m, extra_boxes=boxes, table_top_z_m=-z0)
    check_lines(plan, scene)
    return plan, scene


class StationRunner:
    """Drives, localises and lays the bricks of a station plan (see the module's docstring)."""

    def __init__(self, plan: StationPlan, site: SiteMap, frames: BaseFrames, arm: GoalRunner, model: RobotModel,
                 ik: ArmIK, urdf_path: str, start: Pose2, drive: DriveConfig | None = None,
                 rounds: LocaliseRounds | None = None, localiser: LocaliseConfig | None = None):
        self.plan, self.site, self.frames, self.arm = plan, site, frames, arm
        self.model, self.ik, self.urdf_path = model, ik, urdf_path
        self.start = start
        self.drive_cfg = drive or DriveConfig()
        self.rounds = rounds or LocaliseRounds()
        self.localiser = localiser or LocaliseConfig()
        self.site_from_odom: Pose2 | None = None   # set at the first fix
        self.driven_m = 0.0                         # since the last fix
        self.standing_at: Pose2 | None = None       # the last fix, while the base has not driven since
        self.signals: Signals | None = None         # the goal's, while it runs

    def estimate(self, base: BasePort) -> Pose2:
        """Where the base is now: the last fix carried on by odometry (the start pose before any)."""
        odom = base.odom()
        if self.site_from_odom is None:
            return compose(self.start, odom)
        return compose(self.site_from_odom, odom)

    def prior_cov(self) -> np.ndarray:
        r = self.rounds
        if self.site_from_odom is None:
            return np.diag([r.first_sigma_m ** 2, r.first_sigma_m ** 2, r.first_sigma_rad ** 2])
        s_m = max(r.floor_sigma_m, r.drift_per_m * self.driven_m)
        s_rad = max(r.floor_sigma_rad, r.drift_rad_per_m * self.driven_m)
        return np.diag([s_m ** 2, s_m ** 2, s_rad ** 2])

    def drive_to(self, base: BasePort, target: Pose2, stop: Stop) -> str:
        """Drive to `target`; '' when there, else why not (the base is stopped)."""
        cfg = self.drive_cfg
        t0 = base.time_s()
        if self.standing_at is not None:
            # The base stood still since the fix, held by its motors, while the arm worked: what the
            # encoders counted meanwhile is the wheels rocking under the arm's reactions, not travel
            # (it drifted the heading by up to a degree over a station's bricks, measured).
            self.site_from_odom = compose(self.standing_at, inverse(base.odom()))
            self.standing_at = None
        first = self.estimate(base)
        dist = math.hypot(target[0] - first[0], target[1] - first[1])
        deadline = t0 + dist / cfg.speed_m_s + cfg.speed_m_s / cfg.accel_m_s2 + cfg.timeout_margin_s
        start_odom = base.odom()
        first_scan = base.scans(1)[0]   # nothing moves before the scanner has looked ahead
        seen, _ = base.latest_scan()
        ahead = (target[0] - first[0]) * math.cos(target[2]) + (target[1] - first[1]) * math.sin(target[2]) > 0
        gap = in_the_way(first_scan, ahead, self.frames, cfg)
        if gap is not None and dist > cfg.stop_tol_m:
            return (f"blocked: something not on the site map {gap * 1e3:.0f} mm {'ahead of' if ahead else 'behind'} "
                    f"the base, before it drove to station {stop.station}")
        v, t_prev = 0.0, base.time_s()
        while True:
            pose = self.estimate(base)
            now = base.time_s()
            v, omega, along = drive_twist(pose, target, v, cfg, max(now - t_prev, 0.01))
            t_prev = now
            if abs(along) <= cfg.stop_tol_m:
                break
            why = base.lost() or self._signal()
            if why:
                base.stop()
                return f"{why} while driving to station {stop.station} ({abs(along) * 1e3:.0f} mm short)"
            seq, scan = base.latest_scan()
            if scan is not None and seq != seen:
                seen = seq
                gap = in_the_way(scan, along > 0, self.frames, cfg)
                if gap is not None:
                    base.stop()
                    brake_to_rest(base)
                    return (f"blocked: something not on the site map {gap * 1e3:.0f} mm "
                            f"{'ahead of' if along > 0 else 'behind'} the base, {abs(along) * 1e3:.0f} mm short of "
                            f"station {stop.station}")
            if base.time_s() > deadline:
                base.stop()
                return (f"the base did not reach station {stop.station} in {deadline - t0:.1f} s "
                        f"({abs(along) * 1e3:.0f} mm short): blocked or slipping")
            base.drive(v, omega)
        base.stop()
        t_settle = base.time_s() + cfg.settle_s
        while base.time_s() < t_settle:
            base.drive(0.0, 0.0)
        end_odom = base.odom()
        stop.drive_m = math.hypot(end_odom[0] - start_odom[0], end_odom[1] - start_odom[1])
        stop.drive_s = base.time_s() - t0
        self.driven_m += stop.drive_m
        return ""

    def _signal(self) -> str:
        """Why the goal must stop (a cancel, an e-stop, a lost peer), '' when it need not."""
        sig = self.signals
        return (sig.abort or sig.cancel or sig.peer_lost) if sig is not None else ""

    def fix(self, base: BasePort, stop: Stop) -> Localisation | str:
        """Localise the standing base: the fix, or why there is none."""
        r = self.rounds
        prior_base = self.estimate(base)
        odom = base.odom()
        prior = np.array(scanner_pose(prior_base, self.frames))
        cov = self.prior_cov()
        scans: list[Scan] = []
        loc: Localisation | None = None
        while len(scans) < r.max_scans:
            scans += base.scans(min(r.batch, r.max_scans - len(scans)))
            loc = localise(scans, self.site, prior, cov, self.localiser)
            if loc.status not in (GOOD, UNCERTAIN) and len(scans) >= 2 * r.batch:
                break   # more scans of the same view will not find a map that does not fit
            if loc.good:
                break
        assert loc is not None
        stop.fix_s = base.time_s()
        stop.scans = len(scans)
        stop.status = loc.status
        stop.sigma_m = loc.sigma_position_m
        stop.sigma_deg = math.degrees(loc.sigma_heading_rad)
        if not loc.good:
            what = "localisation lost" if loc.status == LOST else "localisation not good enough"
            return f"{what} at station {stop.station} after {len(scans)} scans: {loc.reason}"
        pose = base_from_scanner((float(loc.pose[0]), float(loc.pose[1]), float(loc.pose[2])), self.frames)
        stop.estimate = pose
        base.fixed(pose, footprint_covariance(loc.covariance, float(loc.pose[2]), self.frames))
        self.site_from_odom = compose(pose, inverse(odom))
        self.driven_m = 0.0
        self.standing_at = pose
        return loc

    def run(self, base: BasePort, arm_port: Port, profile: str = "time", goal_id: str = "") -> MobileRun:
        """Every visit of the plan in turn; publishes the wall goal's statuses through `arm_port`
        (each visit's as feedback, with the wall's brick numbers) and its result, every brick's
        outcome in it."""
        plan = self.plan
        self.signals = arm_port.signals
        site_placement = {p.index: p for p in site_layout(plan.spec)}
        out = MobileRun(SUCCEEDED, "")
        out.outcomes = {i: _pending(p) for i, p in site_placement.items()}
        laid: list[BrickPlacement] = []
        total = len(plan.bricks)
        arm_port.publish(ACCEPTED, f"{total} bricks from {len(plan.visits)} stops at {len(plan.stations)} stations, "
                                   f"{plan.drive_m:.2f} m of driving, profile {profile}", brick_count=total)
        for k, visit in enumerate(plan.visits):
            station = plan.stations[visit.station]
            stop = Stop(k, visit.station, start_s=base.time_s())
            out.stops.append(stop)
            where = f"stop {k + 1} of {len(plan.visits)}, station {visit.station}"
            arm_port.publish(ACTIVE, f"{where}: driving", brick=visit.bricks[0], brick_count=total, phase="drive")
            doing = "driving"
            try:
                why = self.drive_to(base, station.pose, stop)
                if why:
                    return self._end(out, stop, base, arm_port, why)
                arm_port.publish(ACTIVE, f"{where}: localising", brick=visit.bricks[0], brick_count=total,
                                 phase="localise")
                doing = "localising"
                loc = self.fix(base, stop)
            except BaseLost as exc:
                return self._end(out, stop, base, arm_port, f"{where}: {exc} while {doing}")
            if isinstance(loc, str):
                return self._end(out, stop, base, arm_port, loc)
            lay = [site_placement[i] for i in visit.bricks]
            try:
                arm_plan, scene = station_plan(plan.spec, self.model, self.ik, self.urdf_path, stop.estimate,
                                               self.frames, lay, laid)
            except ValueError as exc:
                return self._end(out, stop, base, arm_port, f"{where}: {exc}")
            run = self.arm.run_wall(cast(Port, _VisitPort(arm_port, visit.bricks, total, where)), arm_plan, scene,
                                    self.ik, profile, goal_id)
            stop.run = run
            stop.end_s = base.time_s()
            records = run.result.records if run.result is not None else (run.builder.records if run.builder else [])
            for o, i in zip(outcomes(arm_plan, records, run.planning_s), visit.bricks, strict=False):
                p = site_placement[i]
                out.outcomes[i] = replace(o, index=i, course=p.course, position=p.position,
                                          target=Transform(Vector3(*map(float, p.center_m)), Quaternion.about_z(p.yaw_rad)))
                if o.outcome == BrickOutcome.PLACED:
                    laid.append(p)
            if run.state != SUCCEEDED:
                return self._end(out, stop, base, arm_port, f"{where}: {run.message}", run.state)
        placed = sum(o.outcome == BrickOutcome.PLACED for o in out.outcomes.values())
        out.message = f"{placed} of {total} bricks placed from {len(plan.visits)} stops"
        self._final(arm_port, out)
        return out

    def _end(self, out: MobileRun, stop: Stop, base: BasePort, arm_port: Port, why: str,
             state: int = ABORTED) -> MobileRun:
        """The goal ends here: the base stopped, the arm at rest (the goal runner left it so)."""
        try:
            base.stop()
            brake_to_rest(base)
            t_end = base.time_s() + self.drive_cfg.settle_s   # and the arm's sway from the stop dies out
            while base.time_s() < t_end:
                base.drive(0.0, 0.0)
            stop.end_s = base.time_s()
        except BaseLost:
            pass   # a base that is gone is stopped by the wheels' own watchdog
        out.state, out.message = (CANCELED if state == CANCELED else ABORTED), why
        self._final(arm_port, out)
        return out

    @staticmethod
    def _final(arm_port: Port, out: MobileRun) -> None:
        bricks = [out.outcomes[i] for i in sorted(out.outcomes)]
        arm_port.publish(out.state, out.message, brick_count=len(bricks), bricks=bricks)


def _pending(p: BrickPlacement) -> BrickOutcome:
    return BrickOutcome(p.index, p.course, p.position, p.kind, BrickOutcome.PENDING,
                        target=Transform(Vector3(*map(float, p.center_m)), Quaternion.about_z(p.yaw_rad)))


class _VisitPort:
    """The goal runner's port for one visit: the arm port itself, but the visit's statuses are the
    wall goal's feedback, with the wall's brick numbers, and its end is not the goal's."""

    def __init__(self, port: Port, bricks: tuple[int, ...], total: int, where: str):
        self._port, self._bricks, self._total, self._where = port, bricks, total, where

    def __getattr__(self, name: str) -> object:
        return getattr(self._port, name)

    def publish(self, state: int, message: str, **fields: object) -> None:
        if state != ACTIVE:
            return   # the visit's acceptance and end: the station runner says what the goal's are
        local = fields.get("brick", 0)
        brick = self._bricks[local] if isinstance(local, int) and 0 <= local < len(self._bricks) else 0
        self._port.publish(ACTIVE, f"{self._where}: {message}", brick=brick, brick_count=self._total,
                           phase=fields.get("phase", ""))


def start_pose(spec: WallSpec, plan: StationPlan) -> Pose2:
    """Where the base starts: the site's base_start, or the first stop's station."""
    assert spec.site is not None
    if spec.site.base_start:
        x, y, heading_deg = spec.site.base_start
        return x, y, math.radians(heading_deg)
    return plan.stations[plan.visits[0].station].pose


def plan_for(spec: WallSpec, cfg: Config, ik: ArmIK) -> tuple[StationPlan, BaseFrames]:
    """The station plan of `spec` for the arm and base of launch file `cfg`, the arm kept clear of
    its own base, and the base's frames (StationError when no stations build the wall)."""
    from services.planner.stations import ArmClearance, frame_offset, plan_stations

    mount = frame_offset(cfg.base.urdf_path, cfg.base.mount_frame)
    frames = BaseFrames(frame_offset(cfg.base.urdf_path, SCAN_FRAME), mount)
    clear = ArmClearance(cfg.robot.urdf_path, ik.chain.joint_names, spec.motion.collision_margin_m)
    return plan_stations(spec, ik, mount, clear), frames


def station_runner(spec: WallSpec, cfg: Config, model: RobotModel, ik: ArmIK, arm: GoalRunner) -> StationRunner:
    """The station plan of `spec` for the arm and base of launch file `cfg`, and its runner."""
    plan, frames = plan_for(spec, cfg, ik)
    site = site_features(spec, float(frames.scan_m[2]))
    return StationRunner(plan, site, frames, arm, model, ik, str(cfg.robot.urdf_path), start_pose(spec, plan))
