"""The planner's goal runner: a Move goal or a wall goal seen through, one trajectory at a time.

Pure core: no bus, no threads. It meets the world only through a `Port` (measure the arm, follow a
trajectory and hear the controller's result, publish the goal's statuses, the clock, whether the
peers a goal needs are there) and reads why it must stop from the port's `Signals`, which the
shell's callbacks set. The planner's bus shell (services/planner/__main__.py) and the in-process
wall run (tools/lib/wall_run.py) implement the port; the rules live here once:

  - every trajectory is stamped with the arm's time, later than every one sent before;
  - a Move segment the controller aborts is re-planned from the measured position, up to
    `planner.segment_retries` times in a row;
  - a lost peer pauses a Move goal ("paused at segment i: <peer> left the bus; waiting up to N s for
    it to return"); once the peers are back within `planner.peer_wait_s` the interrupted segment is
    re-planned from where the arm is, otherwise the goal is aborted with the reason. A wall goal is
    aborted at once (services/planner/wall_shell.py says why);
  - an e-stop aborts the goal; a cancel brakes the arm to rest and ends the goal CANCELED; the
    recorder gone (`recorder.required`: nothing moves unrecorded) brakes first, then pauses or aborts.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from services.planner.bricklaying import (
    BrickRecord,
    MoveResult,
    PlanningScene,
    WallBuilder,
    WallResult,
    brake_trajectory,
    check_lines,
)
from services.planner.core import plan_segment, resolve_waypoints
from services.planner.limits import Limits, PlanningError
from shared.config import PlannerConfig
from shared.goal_client import STATE_NAMES
from shared.kinematics import ArmIK
from shared.messages import (
    BrickOutcome,
    JointTrajectory,
    MotionStatus,
    MoveGoal,
    Quaternion,
    Time,
    TrajectoryStatus,
    Transform,
    Vector3,
)
from shared.robot import RobotModel
from shared.wall import WallPlan, WallSpec, plan_wall

log = logging.getLogger("mason.planner")
RECORDER_GONE = "the recorder is not recording (recorder.required: nothing moves unrecorded)"
PEERS = ("controller", "sim", "servo_bridge", "recorder")   # what a goal may need on the bus
ARMS = ("sim", "servo_bridge")                              # either one moves the arm
PEER_LOSS_GRACE_S = 2.0   # a controller killed mid-goal ends its goal's query this long before its token goes
POLL_S = 0.05
OUTCOMES = {"pending": BrickOutcome.PENDING, "placed": BrickOutcome.PLACED, "failed": BrickOutcome.FAILED}
# the same numbers in MotionStatus and WallStatus
ACCEPTED, ACTIVE, SUCCEEDED, ABORTED, CANCELED = (MotionStatus.ACCEPTED, MotionStatus.ACTIVE, MotionStatus.SUCCEEDED,
                                                  MotionStatus.ABORTED, MotionStatus.CANCELED)


@dataclass
class ArmState:
    """One measurement of the arm, joints in the model's order."""
    q: np.ndarray    # rad (m for the gripper)
    v: np.ndarray    # rad/s (m/s)
    t_ns: int        # its stamp, on the arm's clock (simulated time in a sim)


@dataclass
class Signals:
    """Why the running goal must stop, set from the shell's threads; empty when it need not."""
    cancel: str = ""      # a cancel of the running goal: it stops at rest
    abort: str = ""       # an e-stop: it stops at once
    peer_lost: str = ""   # a peer the goal needs left: a Move goal pauses, a wall goal aborts

    def clear(self) -> None:
        self.cancel = self.abort = self.peer_lost = ""


class Port(Protocol):
    """What a goal needs of the world."""
    signals: Signals

    def clock_s(self) -> float:
        """Monotonic seconds, for the waits."""
    def sleep(self, dt_s: float) -> None: ...
    def stopping(self) -> bool:
        """The planner itself is stopping."""
    def arm_time_ns(self) -> int:
        """The stamp of the latest joint state, 0 before the first."""
    def latest(self) -> ArmState | None:
        """The latest joint state, at once."""
    def measure(self) -> ArmState:
        """A joint state, waiting for the first; PlanningError when none comes in time."""
    def states_seen(self) -> int:
        """How many joint states have come so far."""
    def wait_state(self, seen: int, timeout_s: float) -> bool:
        """True once more than `seen` joint states have come, False after `timeout_s`."""
    def state_after(self, stamp_ns: int, timeout_s: float) -> ArmState | None:
        """A joint state stamped `stamp_ns` or later (the one a result was decided on), or None."""
    def follow(self, traj: JointTrajectory, timeout_s: float,
               interrupted: Callable[[], bool]) -> TrajectoryStatus | None:
        """Send `traj` to the controller and wait for its final status; None when `interrupted()`
        turned true (the controller's goal is then canceled) or no result came in `timeout_s`."""
    def peers_back(self) -> bool:
        """The controller and an arm (and the recorder, if required) are on the bus."""
    def publish(self, state: int, message: str, **fields: Any) -> None:
        """The goal's status (feedback or result), with its kind's fields."""


def peers_back(alive: set[str], recorder_required: bool) -> bool:
    """Whether the peers a goal needs are among `alive`."""
    return "controller" in alive and bool(set(ARMS) & alive) and ("recorder" in alive or not recorder_required)


def lost_peer(name: str, recorder_required: bool) -> str:
    """What the running goal is told when peer `name` leaves the bus; empty when it need not care."""
    if name not in PEERS or (name == "recorder" and not recorder_required):
        return ""
    # (a recorder that cannot write withdraws its node token, so it is gone too)
    return RECORDER_GONE if name == "recorder" else f"{name} left the bus"


def prepare_wall(spec: WallSpec, model: RobotModel, ik: ArmIK, urdf_path: str | Path
                 ) -> tuple[WallPlan, PlanningScene]:
    """Everything about a wall that can be checked before the arm moves: its plan and planning scene
    (WallSpecError or PlanningError with the reason)."""
    plan = plan_wall(spec, model, ik)
    scene = PlanningScene(urdf_path, plan, spec.motion.collision_margin_m)
    check_lines(plan, scene)
    return plan, scene


def outcomes(plan: WallPlan | None, records: list[BrickRecord], planning_s: dict[int, float]) -> list[BrickOutcome]:
    """Every brick's outcome as the wall goal's status carries it."""
    if plan is None:
        return []
    out = []
    for p, r in zip(plan.bricks, records, strict=True):
        out.append(BrickOutcome(p.index, p.course, p.position, p.kind, OUTCOMES[r.outcome], r.attempts, r.regrasped,
                                Time.from_ns(max(r.start_ns, 0)), Time.from_ns(max(r.end_ns, 0)),
                                Transform(Vector3(*map(float, p.center_m)), Quaternion.about_z(float(p.yaw_rad))),
                                r.grip_opening_m, planning_s.get(p.index, 0.0), r.message))
    return out


@dataclass
class WallRun:
    """How a wall goal ended: its final state and message, and what the builder worked out."""
    state: int
    message: str
    builder: WallBuilder | None = None
    result: WallResult | None = None      # None when the goal stopped before the builder's end
    planning_s: dict[int, float] = field(default_factory=dict)   # planning time per brick


class GoalRunner:
    """Runs goals one after the other through ports; keeps only the last stamp it sent."""

    def __init__(self, model: RobotModel, limits: Limits, planner: PlannerConfig, wait_timeout_s: float):
        self.model, self.limits, self.planner = model, limits, planner
        self.wait_timeout_s = wait_timeout_s   # added to 5 x a trajectory's duration for its result
        self.last_stamp_ns = 0

    # --- what both kinds share ---
    def stamp(self, port: Port, traj: JointTrajectory) -> None:
        """Stamp `traj` with the arm's time, later than every trajectory sent before."""
        stamp_ns = max(port.arm_time_ns(), self.last_stamp_ns + 1)
        self.last_stamp_ns = stamp_ns
        traj.header.stamp = Time.from_ns(stamp_ns)

    @staticmethod
    def stopping(port: Port) -> str:
        """Why the running goal must stop now, or empty."""
        s = port.signals
        return s.cancel or s.abort or s.peer_lost or ("the planner is stopping" if port.stopping() else "")

    def follow(self, port: Port, traj: JointTrajectory, timeout_s: float,
               interrupted: Callable[[], bool] | None = None) -> TrajectoryStatus | None:
        """`traj` to the controller and its final status; None when the goal must stop or no result came."""
        stop = interrupted or (lambda: bool(self.stopping(port)))
        result = port.follow(traj, timeout_s, stop)
        if result is None and not stop():
            # a controller killed mid-goal ends the goal's query before its graph token goes: give
            # the token's loss the moment it takes, so the goal pauses for it instead of aborting
            deadline = port.clock_s() + PEER_LOSS_GRACE_S
            while not stop() and port.clock_s() < deadline:
                port.sleep(0.02)
        return result

    def brake(self, port: Port) -> None:
        """Bring the arm to rest from where it is, as fast as the limits allow (a cancel, the
        recorder gone); the reason it brakes for does not stop the brake, a new one does."""
        st = port.latest()
        if st is None:
            return
        try:
            traj = brake_trajectory(self.model, st.q, st.v, self.limits, self.planner.sample_period_s)
        except PlanningError as exc:
            log.warning("cancel: no stop trajectory (%s); the controller holds its last setpoint", exc)
            return
        self.stamp(port, traj)
        s = port.signals
        cancel, peer = s.cancel, s.peer_lost
        self.follow(port, traj, self.wait_timeout_s, lambda: bool(
            s.abort or port.stopping() or s.cancel not in ("", cancel) or s.peer_lost not in ("", peer)))

    # --- Move goals ---
    def waypoints(self, goal: MoveGoal, start: np.ndarray) -> list[tuple[str, np.ndarray]]:
        """The goal's waypoints (labelled), from `start`; PlanningError when it names what is not there."""
        p = self.planner
        return resolve_waypoints(self.model, p.poses, p.sequences, goal.named_sequence, goal.joint_names,
                                 [w.positions for w in goal.waypoints], start)

    def run_move(self, port: Port, goal: MoveGoal, goal_id: str = "") -> int:
        """See a Move goal through, segment by segment; returns its final state."""
        def status(state: int, message: str, segment: int = 0, count: int = 0) -> int:
            port.publish(state, message, segment=segment, segment_count=count)
            log.log(logging.WARNING if state == ABORTED else logging.INFO, "goal %s %s: %s", goal_id,
                    STATE_NAMES[state], message)
            return state

        try:
            start = port.measure().q
            wps = self.waypoints(goal, start)
        except PlanningError as exc:
            return status(ABORTED, str(exc))
        n = len(wps)
        profile = goal.profile or "time"
        status(ACCEPTED, f"{n} segment(s), profile {profile}", 0, n)
        s = port.signals
        q, retries, i = start, 0, 0
        while i < n:
            label, q1 = wps[i]
            try:
                traj = plan_segment(self.model, q, q1, self.limits, profile, self.planner.sample_period_s, Time())
            except PlanningError as exc:
                return status(ABORTED, f"segment {i} to {label}: {exc}", i, n)
            self.stamp(port, traj)
            duration_s = traj.points[-1].time_from_start.s
            status(ACTIVE, f"to {label} in {duration_s:.2f} s", i, n)
            result = self.follow(port, traj, self.wait_timeout_s + 5.0 * duration_s)
            if s.cancel:
                self.brake(port)
                return status(CANCELED, f"{s.cancel} during segment {i} to {label}; the arm is at rest", i, n)
            if s.peer_lost and not s.abort:
                reason = s.peer_lost
                if reason == RECORDER_GONE:
                    self.brake(port)   # the controller is there: the arm comes to rest, not to a halt
                status(ACTIVE, f"paused at segment {i}: {reason}; waiting up to {self.planner.peer_wait_s:.0f} s "
                       "for it to return", i, n)
                if not self.wait_for_peers(port):
                    why = s.cancel or s.abort or (
                        f"{reason}, and it did not return within {self.planner.peer_wait_s:.0f} s")
                    return status(CANCELED if s.cancel else ABORTED, f"segment {i} to {label}: {why}", i, n)
                log.info("peers back after %s: resuming at segment %d", reason, i)
            elif s.abort:
                return status(ABORTED, f"segment {i} to {label}: {s.abort}", i, n)
            elif result is None:
                return status(ABORTED, f"segment {i} to {label}: no result from the controller", i, n)
            elif result.state == TrajectoryStatus.ABORTED and retries < self.planner.segment_retries:
                # a transient fault (a stall, a cut link): go on from where the arm is now
                retries += 1
                log.warning("segment %d to %s aborted (%s): re-planning from the measured position (retry %d)",
                            i, label, result.message, retries)
            elif result.state != TrajectoryStatus.SUCCEEDED:
                return status(ABORTED, f"segment {i} to {label}: {result.message}", i, n)
            else:
                q, i, retries = q1, i + 1, 0
                continue
            try:   # the segment again, from where the arm is now
                q = port.measure().q
            except PlanningError as exc:
                return status(ABORTED, f"segment {i} to {label}: {exc}", i, n)
        return status(SUCCEEDED, f"{n} segment(s) done", n, n)

    def wait_for_peers(self, port: Port) -> bool:
        """Wait, within `planner.peer_wait_s`, for the controller and an arm to be back and the arm
        heard again; False when they are not, or the goal is canceled or aborted meanwhile."""
        s = port.signals
        deadline = port.clock_s() + self.planner.peer_wait_s
        while not port.peers_back():
            if port.stopping() or s.abort or s.cancel or port.clock_s() > deadline:
                return False
            port.sleep(POLL_S)
        seen = port.states_seen()
        while not port.wait_state(seen, 0.1):   # a state from the arm as it is now
            if port.stopping() or port.clock_s() > deadline:
                return False
        s.peer_lost = ""
        self.last_stamp_ns = 0   # a restarted sim's clock starts again from zero
        return True

    # --- wall goals ---
    def run_wall(self, port: Port, plan: WallPlan, scene: PlanningScene, ik: ArmIK, profile: str = "",
                 goal_id: str = "") -> WallRun:
        """Lay the bricks of `plan` (checked by `prepare_wall`), following every move the builder
        yields; publishes the goal's statuses and returns how it ended."""
        n = len(plan.bricks)
        profile = profile or "time"

        def status(state: int, message: str, brick: int = 0, phase: str = "",
                   bricks: list[BrickOutcome] | None = None) -> None:
            port.publish(state, message, brick=brick, brick_count=n, phase=phase, bricks=bricks or [])
            if state != ACTIVE or phase in ("approach", "return"):
                log.log(logging.WARNING if state == ABORTED else logging.INFO, "wall goal %s %s: %s", goal_id,
                        STATE_NAMES[state], message)

        def end(state: int, message: str, brick: int = 0, phase: str = "", run: WallRun | None = None) -> WallRun:
            run = run or WallRun(state, message, builder, None, planning)
            run.state, run.message = state, message
            records = run.result.records if run.result is not None else builder.records
            status(state, message, brick, phase, outcomes(plan, records, planning))
            return run

        builder = WallBuilder(plan, self.model, ik, self.limits, scene, profile, self.planner.sample_period_s)
        planning: dict[int, float] = {}
        try:
            st0 = port.measure()
        except PlanningError as exc:
            return end(ABORTED, str(exc))
        status(ACCEPTED, f"{n} bricks, {plan.spec.wall.courses} courses, payload limit {plan.payload_limit_kg:.2f} kg, "
               f"profile {profile}")
        gen = builder.run(st0.q, st0.t_ns)
        res: MoveResult | None = None
        last_phase = ("", -1)
        s = port.signals
        while True:
            t0_s = port.clock_s()
            try:
                move = next(gen) if res is None else gen.send(res)
            except StopIteration as done:
                result: WallResult = done.value
                break
            planning[move.brick] = planning.get(move.brick, 0.0) + port.clock_s() - t0_s
            if (move.phase, move.brick) != last_phase:
                last_phase = (move.phase, move.brick)
                status(ACTIVE, f"brick {move.brick + 1} of {n}: {move.phase}", move.brick, move.phase)
            self.stamp(port, move.trajectory)
            timeout_s = self.wait_timeout_s + 5.0 * move.trajectory.points[-1].time_from_start.s
            st = self.follow(port, move.trajectory, timeout_s)
            why = self.stopping(port)
            where = f"brick {move.brick + 1} of {n} ({move.phase})"
            if why:
                gen.close()
                if s.cancel:
                    self.brake(port)
                    return end(CANCELED, f"{why} during {where}; the arm is at rest", move.brick, move.phase)
                if why == RECORDER_GONE:
                    self.brake(port)
                if why == s.peer_lost:
                    why += "; a wall goal does not wait for a lost peer (the scene may have changed)"
                return end(ABORTED, f"{where}: {why}", move.brick, move.phase)
            arm = port.state_after(st.header.stamp.ns, timeout_s) if st is not None else None
            if st is None or arm is None:
                gen.close()
                return end(ABORTED, f"brick {move.brick + 1} ({move.phase}): no result from the controller",
                           move.brick, move.phase)
            res = MoveResult(st.state, st.message, arm.q, arm.t_ns)
        for note in builder.notes:
            log.info("wall goal %s: %s", goal_id, note)
        run = WallRun(SUCCEEDED if result.succeeded else ABORTED, result.message, builder, result, planning)
        return end(run.state, result.message, n - 1 if result.succeeded else 0, "", run)
