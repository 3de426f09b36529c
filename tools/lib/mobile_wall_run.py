"""A wall from a mobile base, in one process: the sim, controller, base drive and station runner
cores stepped in lockstep as the bus would, and the report that ground truth gives (docs/mobile.md,
The long wall). For `mason wall` with a wall spec that has a [site], the bench and the tests.

The report is the fixed-base wall's (tools/lib/wall_run.py `measure`, every brick against its place
on the site) and, per stop, the localisation error (the estimate against the sim's ground truth
when the fix was taken), and for the wall its straightness (each course's largest deviation of a
brick's centre from the straight line fitted through the course) and the alignment of bricks laid
from adjacent stations (neighbours in a course laid from different stops: the difference of their
across-the-wall offsets and the error of the joint between them).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from itertools import pairwise
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from services.base.core import DiffDrive, WheelGeometry
from shared import topics
from shared.config import Config
from shared.goal_client import STATE_NAMES
from shared.messages import BrickOutcome, WallStatus
from shared.site import Scan
from shared.wall import WallPlan, WallSpec
from tools.lib.wall_run import InProcessPort, Poses, WallReport, measure, poses_of

if TYPE_CHECKING:
    from services.controller.core import JointController
    from services.planner.mobile_wall import MobileRun, Pose2
    from services.planner.stations import StationPlan
    from services.sim.mobile import MobileSim

BASE_PERIOD_S = 0.01      # the base's control period (turtlebot3_node's 100 Hz)
SCAN_PERIOD_S = 0.2       # the LDS-01 at 300 rpm
# where the base is put down against where the plan starts it: by hand, a centimetre and a degree off
PLACEMENT_ERROR = (0.012, -0.008, math.radians(0.8))
TOLERANCE_MM, TOLERANCE_DEG = 2.0, 1.0   # every brick within this of its place on the site


class MobilePort(InProcessPort):
    """The goal runner's port and the station runner's base port over one mobile sim: every physics
    step also runs the base's drive at 100 Hz and the LDS-01 at 5 Hz."""

    def __init__(self, sim: MobileSim, ctl: JointController, drive: DiffDrive | None = None):
        super().__init__(sim, ctl)
        self.msim = sim
        self.drive_core = drive or DiffDrive()
        self.scan_seq = 0
        self.scan: Scan | None = None
        self.truth_at: dict[float, tuple[float, float, float]] = {}   # ground truth after each `scans` call, by time
        self.base_path: list[tuple[float, float, float, float]] = []   # t, x, y, yaw (ground truth, 10 Hz)
        self.fixes: list[tuple[float, Pose2, np.ndarray]] = []         # the station runner's fixes
        self._base_every = round(BASE_PERIOD_S * 1e9 / sim.dt_ns)
        self._scan_every = round(SCAN_PERIOD_S * 1e9 / sim.dt_ns)

    def step(self) -> None:
        sim = self.msim
        sim.step()
        n = sim.step_count
        if n % self._base_every == 0:
            sim.command_wheels(self.drive_core.update(sim.time_ns * 1e-9, sim.wheel_position_rad))
            if n % (10 * self._base_every) == 0:
                self.base_path.append((sim.time_ns * 1e-9, *sim.base_pose()))
        if n % self._scan_every == 0:
            self.scan = sim.scan()
            self.scan_seq += 1

    def standing_step(self) -> None:
        """A step while no trajectory runs: the controller holds the arm where its last one ended,
        as it does on the bus between goals."""
        out = self.ctl.update(self.sim.state())
        if out is not None:
            self.sim.apply(out.command)
        self.step()

    # --- BasePort ---
    def drive(self, v_m_s: float, omega_rad_s: float) -> None:
        self.drive_core.command(self.time_s(), v_m_s, omega_rad_s)
        for _ in range(self._base_every):
            self.standing_step()

    def odom(self) -> Pose2:
        o = self.drive_core.odometry
        return o.x_m, o.y_m, o.theta_rad

    def time_s(self) -> float:
        return float(self.msim.time_ns * 1e-9)

    def latest_scan(self) -> tuple[int, Scan | None]:
        return self.scan_seq, self.scan

    def scans(self, n: int) -> list[Scan]:
        out: list[Scan] = []
        seen = self.scan_seq
        while len(out) < n:
            self.standing_step()
            if self.scan_seq != seen and self.scan is not None:
                seen = self.scan_seq
                out.append(self.scan)
        self.truth_at[self.time_s()] = self.msim.base_pose()
        return out

    def stop(self) -> None:
        self.drive_core.command(self.time_s(), 0.0, 0.0)

    def lost(self) -> str:
        return ""   # the base's drive runs in this process: it cannot leave

    def fixed(self, pose: Pose2, covariance: np.ndarray) -> None:
        self.fixes.append((self.time_s(), pose, covariance))


@dataclass
class StopReport:
    visit: int
    station: int
    drive_m: float
    drive_s: float
    scans: int
    status: str
    error_mm: float            # the estimate's position against ground truth at the fix
    error_deg: float
    sigma_mm: float
    sigma_deg: float
    bricks: int


@dataclass
class MobileReport:
    wall: WallReport
    stops: list[StopReport]
    bricks_per_hour_with_moves: float   # placed bricks over the time from the goal's start to the last brick's end
    time_s: float
    straightness_mm: float
    straightness_by_course_mm: list[float]
    alignment_across_mm: float          # neighbours from different stops: largest difference of across-wall offsets
    joint_error_mm: float               # ... and largest error of the joint between them
    alignment_pairs: int
    path: list[tuple[float, float, float, float]] = field(default_factory=list, repr=False)

    @property
    def ok(self) -> bool:
        """Every brick placed within the tolerance, nothing hit, nothing dropped."""
        w = self.wall
        return (w.state == "succeeded" and w.placed == w.total and w.collisions == 0 and w.drops == 0
                and w.max_error_mm <= TOLERANCE_MM and w.max_yaw_error_deg <= TOLERANCE_DEG)

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["wall"] = self.wall.to_json()
        return out

    def table(self) -> str:
        lines = [self.wall.table(), "stops:"]
        lines.append(f"  {'visit':>5}{'station':>8}{'drive m':>9}{'drive s':>9}{'scans':>7}{'error mm':>10}"
                     f"{'error deg':>10}{'sigma mm':>10}{'bricks':>8}  status")
        for s in self.stops:
            lines.append(f"  {s.visit:>5}{s.station:>8}{s.drive_m:>9.3f}{s.drive_s:>9.2f}{s.scans:>7}"
                         f"{s.error_mm:>10.2f}{s.error_deg:>10.3f}{s.sigma_mm:>10.2f}{s.bricks:>8}  {s.status}")
        lines.append(f"  {self.bricks_per_hour_with_moves:.0f} bricks/hour with the base's moves and the "
                     f"localisation ({self.time_s:.1f} s simulated)")
        courses = ", ".join(f"{v:.2f}" for v in self.straightness_by_course_mm)
        lines.append(f"  straightness {self.straightness_mm:.2f} mm (by course: {courses}); across stops "
                     f"({self.alignment_pairs} pairs): offsets differ by at most {self.alignment_across_mm:.2f} mm, "
                     f"joints off by at most {self.joint_error_mm:.2f} mm")
        return "\n".join(lines)


def straightness_mm(points: np.ndarray) -> float:
    """The largest distance (mm) of `points` (N, 2) from the straight line fitted through them."""
    if len(points) < 3:
        return 0.0
    c = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    normal = vt[-1]
    return float(np.abs(c @ normal).max() * 1e3)


def wall_metrics(plan: StationPlan, report: WallReport, poses: Poses
                 ) -> tuple[list[float], float, float, int]:
    """(straightness by course mm, alignment across stops mm, joint error mm, pairs)."""
    spec = plan.spec
    assert spec.site is not None
    h = math.radians(spec.site.heading_deg)
    u, v = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
    where = {b.index: poses[b.body][0] for b in report.bricks if b.body}
    by_station = plan.assignment
    site = {b.placement.index: b for b in plan.bricks}
    courses: dict[int, list[int]] = {}
    for i in sorted(where):
        courses.setdefault(site[i].placement.course, []).append(i)
    straight = [straightness_mm(np.array([where[i][:2] for i in idx])) for _, idx in sorted(courses.items())]
    across, joint, pairs = 0.0, 0.0, 0
    gap = spec.wall.joint_gap_m
    for idx in courses.values():
        idx.sort(key=lambda i: site[i].along_m)
        for a, b in pairwise(idx):
            if by_station.get(a) == by_station.get(b) or site[b].placement.position != site[a].placement.position + 1:
                continue   # laid from one stop, or not neighbours (a brick between them is missing)
            pairs += 1
            ea, eb = where[a][:2] - site[a].center_m[:2], where[b][:2] - site[b].center_m[:2]
            across = max(across, abs(float((ea - eb) @ v)) * 1e3)
            half_a, half_b = site[a].placement.size_m[0] / 2, site[b].placement.size_m[0] / 2
            joint_m = float((where[b][:2] - where[a][:2]) @ u) - half_a - half_b
            joint = max(joint, abs(joint_m - gap) * 1e3)
    return straight, across, joint, pairs


def site_plan(plan: StationPlan) -> WallPlan:
    """The wall's bricks on the site (for `measure`: centres and yaws in the site frame)."""
    from shared.wall import magazine_counts, site_layout

    spec = plan.spec
    return WallPlan(spec, site_layout(spec), [], [], 0.0, 0.0, 0.0, 0.0, magazine_counts(spec))


@dataclass
class MobileInProcessRun:
    report: MobileReport
    run: MobileRun
    sim_s: float
    wall_s: float
    run_plan: StationPlan
    poses: Poses   # every brick's at the end (ground truth)
    base_speed_m_s: float       # at the end, ground truth
    arm_speed_rad_s: float      # the fastest joint at the end
    base_clearance_m: float     # the robot's least distance to the site's obstacles at the end


def robot_clearance_m(sim: MobileSim) -> float:
    """The least distance (m) from any geom of the robot to the site's obstacles (inf without any)."""
    import mujoco

    m, d = sim.model, sim.data
    names = [m.geom(g).name for g in range(m.ngeom)]
    site = [g for g, n in enumerate(names) if n.startswith("site/obstacle")]
    robot = [g for g in range(m.ngeom) if m.body(int(m.geom_bodyid[g])).name.startswith(("waffle/", "arm/"))]
    best = math.inf
    for a in robot:
        for b in site:
            best = min(best, mujoco.mj_geomDistance(m, d, a, b, 1.0, None))
    return float(best)


def build_mobile_in_process(cfg: Config, spec: WallSpec, profile: str = "time", *,
                            placement_error: Pose2 = PLACEMENT_ERROR, max_bricks: int | None = None,
                            sim_spec: WallSpec | None = None) -> MobileInProcessRun:
    """The wall of `spec` (with a [site]) built from the base of `cfg` ([base]), in this process.
    The base starts where the site puts it (site.base_start, else the first stop's station), put
    down `placement_error` off it (x m, y m, yaw rad in its own frame); the planner knows only
    where it should be. `max_bricks` lays only the
    first bricks of the plan's order (quick runs); `sim_spec` is the site as it really is, when it
    is not as the planner's spec says (an obstacle nobody mapped, a post that is gone)."""
    from services.controller.__main__ import make_controller
    from services.planner.bricklaying import seed_planner
    from services.planner.limits import Limits
    from services.planner.mobile_wall import compose, start_pose, station_runner
    from services.planner.runner import GoalRunner
    from services.sim.mobile import MobileSim
    from shared.kinematics import arm_ik
    from shared.robot import RobotModel

    t_wall = time.perf_counter()
    seed_planner(cfg.run.seed)
    model = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    ik = arm_ik(model)
    p = cfg.planner
    arm = GoalRunner(model, Limits.for_model(model, p.max_velocity, p.max_acceleration, p.max_jerk), p,
                     cfg.bus.wait_timeout_s)
    runner = station_runner(spec, cfg, model, ik, arm)
    if max_bricks is not None:
        runner.plan = _first_bricks(runner.plan, max_bricks)
    splan = runner.plan
    sim = MobileSim.from_config(cfg, sim_spec or spec, compose(start_pose(spec, splan), placement_error))
    port = MobilePort(sim, make_controller(cfg))
    t0_s = port.time_s()
    run = runner.run(port, port, profile, "in-process")
    report = mobile_report(splan, run, port, t0_s)
    v, w = sim.base_twist()
    return MobileInProcessRun(report, run, sim.time_ns * 1e-9, time.perf_counter() - t_wall, splan,
                              _brick_poses(sim), math.hypot(v, w * WheelGeometry().separation_m / 2),
                              float(np.abs(sim.velocity[:-1]).max()), robot_clearance_m(sim))


def _brick_poses(sim: MobileSim) -> Poses:
    assert sim.bricks is not None
    return poses_of(sim.bricks.poses(sim.time_ns))


def _first_bricks(plan: StationPlan, n: int) -> StationPlan:
    from services.planner.stations import Visit

    visits, left = [], n
    for v in plan.visits:
        if left <= 0:
            break
        visits.append(Visit(v.station, v.bricks[:left]))
        left -= len(visits[-1].bricks)
    return replace(plan, visits=visits)


def mobile_report(plan: StationPlan, run: MobileRun, port: MobilePort, t0_s: float) -> MobileReport:
    sim = port.msim
    assert sim.bricks is not None
    poses = _brick_poses(sim)
    outs = [run.outcomes[i] for i in sorted(run.outcomes)]
    laid_plan = site_plan(plan)
    in_plan = {i for v in plan.visits for i in v.bricks}
    laid_plan.bricks = [b for b in laid_plan.bricks if b.index in in_plan]
    slots = [sim.bricks.slot_in_world(d)[0] for d in sim.bricks.dispensers]
    c = sim.bricks.contacts
    wall = measure(laid_plan, outs, poses, np.array(port.t_s), np.array(port.power_w), (c.events, c.steps, c.pairs),
                   "in-process", STATE_NAMES[run.state], run.message, slots=slots)
    stops = []
    for s in run.stops:
        truth = port.truth_at.get(s.fix_s) if s.status == "good" else None
        err_mm = err_deg = math.nan
        if truth is not None:
            err_mm = math.hypot(s.estimate[0] - truth[0], s.estimate[1] - truth[1]) * 1e3
            err_deg = math.degrees((s.estimate[2] - truth[2] + math.pi) % (2 * math.pi) - math.pi)
        bricks = len(plan.visits[s.visit].bricks) if s.run is not None else 0
        stops.append(StopReport(s.visit, s.station, s.drive_m, s.drive_s, s.scans, s.status, err_mm, err_deg,
                                s.sigma_m * 1e3, s.sigma_deg, bricks))
    ends = [b.end.ns * 1e-9 for b in outs if b.outcome == BrickOutcome.PLACED]
    span = (max(ends) - t0_s) if ends else 0.0
    straight, across, joint, pairs = wall_metrics(plan, wall, poses)
    return MobileReport(wall, stops, 3600.0 * wall.placed / span if span > 0 else 0.0, span,
                        max(straight, default=math.nan), straight, across, joint, pairs, list(port.base_path))


def station_plan_of(cfg: Config, spec: WallSpec) -> StationPlan:
    """The station plan the planner makes for `spec` with the arm and base of `cfg`."""
    from services.planner.mobile_wall import plan_for
    from shared.kinematics import arm_ik
    from shared.robot import RobotModel

    model = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    return plan_for(spec, cfg, arm_ik(model))[0]


def mobile_from_recording(path: str | Path, plan: StationPlan, cfg: Config, status: WallStatus | None = None
                          ) -> MobileReport:
    """The report of a recorded mobile wall run: ground truth from the file (sim/bricks, sim/base_pose,
    sim/arm_contacts), the planner's fixes (planner/localisation) and outcomes (`status`, or the
    last final planner/wall_status)."""
    from services.planner.base_port import pose_of
    from services.planner.mobile_wall import compose
    from services.planner.stations import frame_offset
    from shared.goal_client import FINAL
    from shared.recording.reader import iter_messages
    from shared.wall import slot_pose

    keys = {topics.JOINT_STATES.key, topics.BRICKS.key, topics.ARM_CONTACTS.key, topics.WALL_STATUS.key,
            topics.BASE_TRUTH.key, topics.LOCALISATION.key, topics.SCAN.key}
    power: dict[int, float] = {}
    last_tf: Any = None
    contacts: tuple[int, int, list[str]] = (0, 0, [])
    final, accepted_s = status, math.nan
    truth: list[tuple[float, Pose2]] = []
    fixes: list[tuple[float, Pose2, float, float]] = []
    scans_at: list[float] = []
    localising_s: list[float] = []
    for key, msg, _, _ in iter_messages(path, keys):
        if key == topics.JOINT_STATES.key:
            if len(msg.effort) == len(msg.velocity):
                power[msg.header.stamp.ns] = float(np.dot(msg.effort, msg.velocity))
        elif key == topics.BRICKS.key:
            last_tf = msg
        elif key == topics.ARM_CONTACTS.key:
            if msg.events >= contacts[0]:
                contacts = (int(msg.events), int(msg.steps), list(msg.pairs))
        elif key == topics.BASE_TRUTH.key:
            truth.append((msg.header.stamp.ns * 1e-9, pose_of(msg)))
        elif key == topics.SCAN.key:
            scans_at.append(msg.header.stamp.ns * 1e-9)
        elif key == topics.LOCALISATION.key:
            c = np.asarray(msg.pose.covariance).reshape(6, 6)
            fixes.append((msg.header.stamp.ns * 1e-9, pose_of(msg), math.sqrt(max(np.linalg.eigvalsh(c[:2, :2]))),
                          math.degrees(math.sqrt(c[5, 5]))))
        elif key == topics.WALL_STATUS.key:
            if msg.state == WallStatus.ACCEPTED and math.isnan(accepted_s):
                accepted_s = msg.header.stamp.ns * 1e-9
            if msg.state == WallStatus.ACTIVE and msg.phase == "localise":
                localising_s.append(msg.header.stamp.ns * 1e-9)
            if status is None and msg.state in FINAL:
                final = msg
    poses = poses_of(last_tf)
    order = sorted(power)
    outs = list(final.bricks) if final is not None else []
    laid_plan = site_plan(plan)
    slots = []
    if truth:
        mount = frame_offset(cfg.base.urdf_path, cfg.base.mount_frame)
        arm = compose(truth[-1][1], (float(mount[0]), float(mount[1]), 0.0))
        for kind, n in laid_plan.magazine.items():
            if n:
                c, _ = slot_pose(plan.spec, kind)
                x, y, _ = compose(arm, (float(c[0]), float(c[1]), 0.0))
                slots.append(np.array([x, y, float(mount[2]) + float(c[2])]))
    wall = measure(laid_plan, outs, poses, np.array(order, dtype=np.int64) * 1e-9, np.array([power[k] for k in order]),
                   contacts, final.goal_id if final else "", STATE_NAMES[final.state] if final else "no result",
                   final.message if final else "", slots=slots)
    truth_t = np.array([t for t, _ in truth])
    stops = []
    prev: Pose2 | None = truth[0][1] if truth else None
    for k, (t_s, est, sig_m, sig_deg) in enumerate(fixes):
        j = int(np.argmin(np.abs(truth_t - t_s))) if len(truth_t) else -1
        tp = truth[j][1] if j >= 0 else (math.nan, math.nan, math.nan)
        drive = math.hypot(tp[0] - prev[0], tp[1] - prev[1]) if prev is not None else math.nan
        prev = tp
        began = max([s for s in localising_s if s <= t_s], default=t_s)
        n_scans = sum(1 for s in scans_at if began < s <= t_s)
        err_deg = math.degrees((est[2] - tp[2] + math.pi) % (2 * math.pi) - math.pi)
        visit = plan.visits[k] if k < len(plan.visits) else None
        stops.append(StopReport(k, visit.station if visit else -1, drive, math.nan, n_scans, "good",
                                math.hypot(est[0] - tp[0], est[1] - tp[1]) * 1e3, err_deg, sig_m * 1e3, sig_deg,
                                len(visit.bricks) if visit else 0))
    ends = [b.end.ns * 1e-9 for b in outs if b.outcome == BrickOutcome.PLACED]
    span = (max(ends) - accepted_s) if ends and not math.isnan(accepted_s) else 0.0
    straight, across, joint, pairs = wall_metrics(plan, wall, poses)
    trail = [(t, *p) for t, p in truth[::5]]
    return MobileReport(wall, stops, 3600.0 * wall.placed / span if span > 0 else 0.0, span,
                        max(straight, default=math.nan), straight, across, joint, pairs, trail)
