"""The wall measured brick by brick: the in-process run (the services' cores in lockstep through the
goal runner) and the report from a recording, for `mason wall`, the robustness study and the bench.

The metrics come from ground truth (the sim's sim/bricks and sim/arm_contacts, from the recording)
and from the planner's result; nothing here feeds back into the run:
  per brick   position error (mm, the brick's centre against the spec; also split into horizontal and
              vertical) and yaw error (deg, modulo the brick's half-turn symmetry), cycle time (from
              the end of the previous brick's retreat to the end of its own), energy (positive
              mechanical work of all joints over the cycle), regrasped
  per wall    bricks/hour in simulated time, total energy, collisions (the arm touching anything but the
              brick in its jaw: contact pairs that began), drops (bricks that left a dispenser and are
              neither in the wall within DROP_M of a place nor back in a slot)
Each wall target is matched with the nearest brick of its kind within DROP_M.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from shared import topics
from shared.config import Config
from shared.goal_client import FINAL, STATE_NAMES, send_goal
from shared.messages import (
    BrickOutcome,
    BuildWallGoal,
    JointState,
    JointTrajectory,
    TFMessage,
    TrajectoryStatus,
    WallStatus,
)
from shared.wall import WallPlan, WallSpec, slot_pose

if TYPE_CHECKING:
    from services.controller.core import JointController
    from services.planner.runner import ArmState
    from services.sim.core import Simulator
    from services.sim.perturb import Perturbation

DROP_M = 0.010               # a brick this far from every place (and slot) is not where it should be
SLOT_M = 0.005
FOLLOW_FINAL = (TrajectoryStatus.SUCCEEDED, TrajectoryStatus.ABORTED, TrajectoryStatus.REJECTED,
                TrajectoryStatus.CANCELED)
OUTCOME_NAMES = {BrickOutcome.PENDING: "pending", BrickOutcome.PLACED: "placed", BrickOutcome.FAILED: "failed"}


# --- the metrics core (pure) ------------------------------------------------------------------------

@dataclass
class BrickMetrics:
    index: int
    label: str
    outcome: str
    body: str                    # the sim body found at its place ("" when none is)
    error_mm: float              # |centre - spec|, 3-D
    error_xy_mm: float
    error_z_mm: float            # signed: + above the spec
    yaw_error_deg: float         # signed, within (-90, 90]
    cycle_s: float
    energy_j: float
    regrasped: bool
    attempts: int
    planning_s: float


@dataclass
class WallReport:
    goal: str
    state: str
    message: str
    bricks: list[BrickMetrics]
    placed: int
    total: int
    bricks_per_hour: float
    time_s: float                # simulated, from the first brick's start to the last placed brick's end
    energy_j: float
    collisions: int
    collision_steps: int
    collision_pairs: list[str]
    drops: int
    mean_error_mm: float
    max_error_mm: float
    max_yaw_error_deg: float
    regrasps: int
    payload_limit_kg: float
    extra: dict[str, float | str] = field(default_factory=dict)

    def to_json(self) -> dict:
        return asdict(self)

    def table(self) -> str:
        head = (f"{'brick':<26}{'outcome':<9}{'error mm':>9}{'xy mm':>8}{'z mm':>7}{'yaw deg':>9}"
                f"{'cycle s':>9}{'energy J':>10}  regrasped")
        lines = [head]
        for b in self.bricks:
            lines.append(f"{b.label:<26}{b.outcome:<9}{b.error_mm:>9.2f}{b.error_xy_mm:>8.2f}{b.error_z_mm:>7.2f}"
                         f"{b.yaw_error_deg:>9.3f}{b.cycle_s:>9.2f}{b.energy_j:>10.3f}  "
                         f"{'yes' if b.regrasped else 'no'}")
        lines.append(f"wall: {self.placed}/{self.total} placed ({self.state}: {self.message})")
        lines.append(f"  {self.bricks_per_hour:.0f} bricks/hour in simulated time ({self.time_s:.2f} s), "
                     f"energy {self.energy_j:.3f} J")
        lines.append(f"  placement error mean {self.mean_error_mm:.2f} mm, max {self.max_error_mm:.2f} mm, "
                     f"max yaw error {self.max_yaw_error_deg:.3f} deg")
        pairs = f": {', '.join(self.collision_pairs[:4])}" if self.collision_pairs else ""
        lines.append(f"  collisions {self.collisions} ({self.collision_steps} steps{pairs}), "
                     f"drops {self.drops}, regrasps {self.regrasps}")
        return "\n".join(lines)


Poses = dict[str, tuple[np.ndarray, np.ndarray]]   # brick body -> (centre, quaternion x y z w)


def poses_of(tf: TFMessage | None) -> Poses:
    """Each brick's pose from the sim's ground truth (sim/bricks); none without one."""
    poses: Poses = {}
    for t in tf.transforms if tf is not None else []:
        r, q = t.transform.translation, t.transform.rotation
        poses[t.child_frame_id] = (np.array([r.x, r.y, r.z]), np.array([q.x, q.y, q.z, q.w]))
    return poses


def yaw_of(quat_xyzw: np.ndarray) -> float:
    x, y, z, w = (float(v) for v in quat_xyzw)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def half_turn(a: float) -> float:
    """An angle modulo pi, in (-pi/2, pi/2]: a brick looks the same turned half a turn."""
    r = (a + math.pi / 2) % math.pi - math.pi / 2
    return r + math.pi if r <= -math.pi / 2 else r


def positive_work(t_s: np.ndarray, power_w: np.ndarray, t0_s: float, t1_s: float) -> float:
    """Integral of max(P, 0) over [t0, t1] (zero-order hold: P of a sample lasts to the next)."""
    if len(t_s) < 2:
        return 0.0
    dt = np.diff(t_s)
    mid = (t_s[:-1] >= t0_s) & (t_s[:-1] < t1_s)
    return float(np.sum(np.maximum(power_w[:-1][mid], 0.0) * dt[mid]))


def measure(plan: WallPlan, outcomes: list[BrickOutcome], poses: Poses,
            t_s: np.ndarray, power_w: np.ndarray, contacts: tuple[int, int, list[str]],
            goal: str = "", state: str = "", message: str = "", slots: list[np.ndarray] | None = None) -> WallReport:
    """The report of a wall run from ground truth: `poses` maps each brick body to (centre, quaternion
    x y z w) at the end; `t_s`, `power_w` the joint power sum(tau qd) over time; `contacts` the sim's
    (events, steps, pairs); `slots` the dispensers' slots in the world at the end (default: the
    plan's, for a feeder that stays where it is)."""
    by_index = {o.index: o for o in outcomes}
    used: set[str] = set()
    bricks: list[BrickMetrics] = []
    for p in plan.bricks:
        o = by_index.get(p.index)
        cands = [(float(np.linalg.norm(pos - p.center_m)), name) for name, (pos, _) in poses.items()
                 if name not in used and f"_{p.kind}_" in name]
        dist, name = min(cands) if cands else (math.inf, "")
        outcome = OUTCOME_NAMES.get(o.outcome, "?") if o is not None else "pending"
        if dist <= DROP_M:
            used.add(name)
            pos, quat = poses[name]
            err = pos - p.center_m
            e3, exy, ez = float(np.linalg.norm(err)) * 1e3, float(np.linalg.norm(err[:2])) * 1e3, float(err[2]) * 1e3
            yaw = math.degrees(half_turn(yaw_of(quat) - p.yaw_rad))
        else:
            name, e3, exy, ez, yaw = "", math.nan, math.nan, math.nan, math.nan
        start = o.start.ns * 1e-9 if o is not None else 0.0
        end = o.end.ns * 1e-9 if o is not None else 0.0
        was_placed = o is not None and o.outcome == BrickOutcome.PLACED
        cycle = end - start if was_placed else math.nan
        energy = positive_work(t_s, power_w, start, end) if was_placed else math.nan
        bricks.append(BrickMetrics(p.index, p.label, outcome, name, e3, exy, ez, yaw, cycle, energy,
                                   bool(o.regrasped) if o else False, int(o.attempts) if o else 0,
                                   float(o.planning_s) if o else 0.0))
    # drops: bricks in play that are neither in the wall nor standing in a dispenser's slot
    if slots is None:
        slots = [slot_pose(plan.spec, kind)[0] for kind, n in plan.magazine.items() if n]
    drops = 0
    for name, (pos, _) in poses.items():
        if name in used:
            continue
        if any(np.linalg.norm(pos - s) <= SLOT_M for s in slots):
            continue
        drops += 1
    placed = [b for b in bricks if b.outcome == "placed"]
    errors = np.array([b.error_mm for b in placed if not math.isnan(b.error_mm)])
    yaws = np.array([abs(b.yaw_error_deg) for b in placed if not math.isnan(b.yaw_error_deg)])
    starts = [by_index[b.index].start.ns * 1e-9 for b in placed]
    ends = [by_index[b.index].end.ns * 1e-9 for b in placed]
    span = (max(ends) - min(starts)) if placed else 0.0
    return WallReport(goal, state, message, bricks, len(placed), len(plan.bricks),
                      3600.0 * len(placed) / span if span > 0 else 0.0, span,
                      float(sum(b.energy_j for b in placed)), contacts[0], contacts[1], list(contacts[2]), drops,
                      float(errors.mean()) if len(errors) else math.nan,
                      float(errors.max()) if len(errors) else math.nan,
                      float(yaws.max()) if len(yaws) else math.nan, sum(b.regrasped for b in bricks),
                      plan.payload_limit_kg)


# --- the same run without the bus -----------------------------------------------------------------

@dataclass
class InProcessRun:
    report: WallReport
    sim_s: float
    wall_s: float
    notes: list[str]


class InProcessPort:
    """The goal runner's port over the sim and controller cores in this process, stepped in lockstep
    as the bus would: a trajectory goes to the controller, the controller's commands to the sim, one
    per step, until the controller's final status. Logs the joint power sum(tau qd) per step."""

    def __init__(self, sim: Simulator, ctl: JointController):
        from services.planner.runner import (
            Signals,  # the planner's cores load only for in-process runs
        )

        self.sim, self.ctl = sim, ctl
        self.signals = Signals()   # nothing cancels, stops or leaves in this process
        self.statuses: list[tuple[int, str]] = []
        self.t_s: list[float] = []
        self.power_w: list[float] = []

    def clock_s(self) -> float:
        return time.monotonic()

    def sleep(self, dt_s: float) -> None:
        time.sleep(dt_s)

    def stopping(self) -> bool:
        return False

    def arm_time_ns(self) -> int:
        return self.sim.time_ns

    def latest(self) -> ArmState:
        from services.planner.runner import ArmState

        return ArmState(self.sim.position.copy(), self.sim.velocity.copy(), self.sim.time_ns)

    def measure(self) -> ArmState:
        return self.latest()

    def states_seen(self) -> int:
        return len(self.t_s)

    def wait_state(self, seen: int, timeout_s: float) -> bool:
        return len(self.t_s) > seen

    def state_after(self, stamp_ns: int, timeout_s: float) -> ArmState:
        return self.latest()   # the sim stands where the controller decided

    def follow(self, traj: JointTrajectory, timeout_s: float,
               interrupted: Callable[[], bool]) -> TrajectoryStatus | None:
        """Step until the controller's final status; None after `timeout_s` of simulated time."""
        refused = self.ctl.submit(traj)
        if refused is not None:
            return refused
        end_ns = self.sim.time_ns + round(timeout_s * 1e9)
        while self.sim.time_ns < end_ns and not interrupted():
            js = self.sim.state()
            out = self.ctl.update(js)
            if out is None:
                raise RuntimeError(f"the controller went idle without a result for the trajectory stamped "
                                   f"{traj.header.stamp.ns} ns")
            self.t_s.append(js.header.stamp.ns * 1e-9)
            self.power_w.append(float(np.dot(js.effort, js.velocity)))
            self.sim.apply(out.command)
            self.step()
            if out.status is not None and out.status.state in FOLLOW_FINAL:
                return out.status
        return None

    def step(self) -> None:
        """One physics step of the world the arm is in."""
        self.sim.step()

    def peers_back(self) -> bool:
        return True

    def publish(self, state: int, message: str, **fields: Any) -> None:
        self.statuses.append((state, message))


def build_in_process(cfg: Config, spec: WallSpec, profile: str = "time", *, max_bricks: int | None = None,
                     sim_setup: Callable[[Simulator], None] | None = None,
                     perturbation: Perturbation | None = None) -> InProcessRun:
    """Sim, controller and planner cores stepped in lockstep in this process, as the bus would: the
    goal runner's moves go to the controller, the controller's commands to the sim, one per step.
    The sim is the sim service's own (make_sim: sim.payload_kg and all). `max_bricks` builds only
    the first bricks of the wall (quick runs); `perturbation` makes the sim's arm unlike the
    controller's model (services/sim/perturb.py, tools/robustness.py)."""
    from services.controller.__main__ import make_controller
    from services.planner.bricklaying import seed_planner
    from services.planner.limits import Limits
    from services.planner.runner import GoalRunner, outcomes, prepare_wall
    from services.sim.__main__ import make_sim
    from shared.kinematics import arm_ik
    from shared.robot import RobotModel

    t_wall = time.perf_counter()
    seed_planner(cfg.run.seed)
    sim = make_sim(cfg, spec, perturbation)   # the sim service's own, payload and all
    if sim_setup is not None:
        sim_setup(sim)
    port = InProcessPort(sim, make_controller(cfg))
    model = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    ik = arm_ik(model)
    plan, scene = prepare_wall(spec, model, ik, cfg.robot.urdf_path)
    full_plan = plan
    if max_bricks is not None:
        plan = WallPlan(plan.spec, plan.bricks[:max_bricks], plan.tasks[:max_bricks], plan.arm_joints, plan.open_m,
                        plan.grip_m, plan.payload_limit_kg, plan.worst_torque_ratio, plan.magazine)
    p = cfg.planner
    runner = GoalRunner(model, Limits.for_model(model, p.max_velocity, p.max_acceleration, p.max_jerk), p,
                        cfg.bus.wait_timeout_s)
    run = runner.run_wall(port, plan, scene, ik, profile, "in-process")
    builder = run.builder
    assert builder is not None, run.message   # the in-process port measures at once
    assert sim.bricks is not None
    poses = poses_of(sim.bricks.poses(sim.time_ns))
    c = sim.bricks.contacts
    records = run.result.records if run.result is not None else builder.records
    report = measure(plan, outcomes(plan, records, run.planning_s), poses, np.array(port.t_s), np.array(port.power_w),
                     (c.events, c.steps, c.pairs), "in-process", STATE_NAMES[run.state], run.message)
    report.extra = {"rrt_calls": builder.rrt_calls, "collision_checks": scene.checks,
                    "planning_s": round(sum(run.planning_s.values()), 3), "wall_bricks": len(full_plan.bricks)}
    return InProcessRun(report, sim.time_ns * 1e-9, time.perf_counter() - t_wall, builder.notes)


# --- from a recording ------------------------------------------------------------------------------

def from_recording(path: str | Path, plan: WallPlan, status: WallStatus | None = None,
                   until_ns: int | None = None) -> WallReport:
    """The report of a recorded wall run: ground truth and power from the file, outcomes from `status`
    (or the last planner/wall_status in the file), ground truth as it was at `until_ns` (default: the end)."""
    from shared.recording.reader import iter_messages

    keys = {topics.JOINT_STATES.key, topics.BRICKS.key, topics.ARM_CONTACTS.key, topics.WALL_STATUS.key}
    stamps: dict[int, float] = {}
    last_tf: tuple[int, object] | None = None
    contacts: tuple[int, int, list[str]] = (0, 0, [])
    final = status
    for key, msg, _, _ in iter_messages(path, keys):
        stamp = msg.header.stamp.ns if hasattr(msg, "header") else max(  # type: ignore[attr-defined]
            (tr.header.stamp.ns for tr in msg.transforms), default=-1)   # type: ignore[attr-defined]
        if until_ns is not None and stamp > until_ns and key != topics.WALL_STATUS.key:
            continue
        if key == topics.JOINT_STATES.key:
            js: JointState = msg  # type: ignore[assignment]
            if len(js.effort) == len(js.velocity):
                stamps[js.header.stamp.ns] = float(np.dot(js.effort, js.velocity))
        elif key == topics.BRICKS.key:
            if last_tf is None or stamp >= last_tf[0]:
                last_tf = (stamp, msg)
        elif key == topics.ARM_CONTACTS.key:
            if msg.events >= contacts[0]:   # type: ignore[attr-defined]
                contacts = (int(msg.events), int(msg.steps), list(msg.pairs))   # type: ignore[attr-defined]
        elif key == topics.WALL_STATUS.key and status is None and msg.state in FINAL:   # type: ignore[attr-defined]
            final = msg   # type: ignore[assignment]
    order = sorted(stamps)
    t_s = np.array(order, dtype=np.int64) * 1e-9
    power = np.array([stamps[k] for k in order])
    poses = poses_of(last_tf[1] if last_tf is not None else None)   # type: ignore[arg-type]
    outs = final.bricks if final is not None else []
    return measure(plan, outs, poses, t_s, power, contacts, final.goal_id if final else "",
                   STATE_NAMES[final.state] if final else "no result", final.message if final else "")


# --- over the bus --------------------------------------------------------------------------------------

def send_wall_goal(bus, goal: BuildWallGoal, timeout_s: float, echo: bool = True) -> tuple[WallStatus | None, float]:
    """Send a wall goal and wait for its result, printing the feedback. Returns (final status, wall seconds)."""
    def show(st: WallStatus) -> None:
        if echo and st.state == WallStatus.ACTIVE and st.phase == "approach":
            print(f"[wall      ] t = {st.header.stamp.ns * 1e-9:7.2f} s  {st.message}", flush=True)
        elif echo and st.state == WallStatus.ACCEPTED:
            print(f"[wall      ] accepted: {st.message}", flush=True)

    return send_goal(bus, goal, timeout_s, show)
