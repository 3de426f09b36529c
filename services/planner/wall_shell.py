"""The planner's shell for wall goals: the planner/build_wall action in, trajectories out.

Part of the planner process (services/planner/__main__.py creates it and runs its goals on the same
worker as Move goals, by the same rules: one goal of either kind at a time, a goal sent while
another runs is refused).

Serves  planner/build_wall (a BuildWall goal: a wall spec as TOML text and a profile). A goal is
        refused with the reason (on planner/wall_status) when the spec cannot be built, checked
        before anything moves: shared/wall.py and the straight lines' clearance. Feedback: ACCEPTED,
        ACTIVE on every phase (brick i of N, phase); result: SUCCEEDED, ABORTED or CANCELED with
        every brick's outcome.
Writes  planner/wall_goal and planner/wall_status for the record, planner/trajectory (every motion
        of every brick).

Cancel: the running trajectory is replaced by a stop from the measured state (as fast as the
limits allow); the arm ends at rest where it stopped and the gripper keeps its state, so a brick
in hand is not dropped. An e-stop aborts the goal (the sim and the controller already hold). A lost
controller or sim (or servo bridge) aborts it at once, with the brick, the phase and the peer named
("brick 2 of 9 (descend): controller left the bus; ...") and every brick's outcome. Unlike a Move
goal it does not pause for the peer's return: its plan depends on a world the planner cannot
measure (which bricks lie where, whether one is in the gripper), and a restarted sim starts from a
fresh scene, so resuming mid-brick could place a brick on nothing or drop one. Once the peer is
back the planner accepts a new wall goal.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

import numpy as np

from services.planner.bricklaying import (BrickRecord, MoveResult, PlanningScene, WallBuilder, WallResult,
                                          check_lines, seed_planner)
from services.planner.core import PROFILES, PlanningError
from services.planner.goals import RECORDER_GONE, RECORDER_NEWS_S, STATE_NAMES, GoalChannel, Job
from shared import nodes, topics
from shared.kinematics import ArmIK, KinematicsError, arm_ik
from shared.messages import (UUID, BrickOutcome, BuildWallGoal, Header, JointState, JointTrajectory, Quaternion, Time,
                             TrajectoryStatus, Transform, Vector3, WallGoal, WallStatus)
from shared.wall import WallPlan, WallSpecError, parse_spec, plan_wall


if TYPE_CHECKING:
    from services.planner.__main__ import PlannerShell

log = logging.getLogger("mason.planner")
OUTCOMES = {"pending": BrickOutcome.PENDING, "placed": BrickOutcome.PLACED, "failed": BrickOutcome.FAILED}


def outcomes(plan: WallPlan | None, records: list[BrickRecord], planning_s: dict[int, float]) -> list[BrickOutcome]:
    if plan is None:
        return []
    out = []
    for p, r in zip(plan.bricks, records):
        q = np.array([0.0, 0.0, np.sin(p.yaw_rad / 2), np.cos(p.yaw_rad / 2)])
        out.append(BrickOutcome(p.index, p.course, p.position, p.kind, OUTCOMES[r.outcome], r.attempts, r.regrasped,
                                Time.from_ns(max(r.start_ns, 0)), Time.from_ns(max(r.end_ns, 0)),
                                Transform(Vector3(*map(float, p.center_m)), Quaternion(*map(float, q))),
                                r.grip_opening_m, planning_s.get(p.index, 0.0), r.message))
    return out


class WallShell:
    def __init__(self, shell: "PlannerShell"):
        self.shell = shell
        self.channel = GoalChannel(shell, nodes.BUILD_WALL, topics.WALL_GOAL, topics.WALL_STATUS, self.on_goal)
        self.ik: ArmIK | None = None   # on the first wall goal: an arm without an IK still serves motions
        seed_planner(shell.cfg.run.seed)

    def status(self, job: Job, state: int, message: str, brick: int = 0, count: int = 0, phase: str = "",
               bricks: list[BrickOutcome] | None = None) -> None:
        self.channel.publish(job.uuid, self.channel.record(job.id, state, message, brick=brick, brick_count=count,
                                                           phase=phase, bricks=bricks or []))
        level = logging.WARNING if state in (WallStatus.ABORTED, WallStatus.REJECTED) else logging.INFO
        if state != WallStatus.ACTIVE or phase in ("approach", "return"):
            log.log(level, "wall goal %s %s: %s", job.id, STATE_NAMES[state], message)

    def on_goal(self, uuid: UUID, goal: BuildWallGoal) -> str | None:
        """Everything that can be checked before the arm moves; None to accept."""
        shell = self.shell
        reason = shell.unavailable(RECORDER_NEWS_S)
        if reason is not None:
            return reason
        try:
            if goal.profile and goal.profile not in PROFILES:
                raise WallSpecError(f"unknown profile {goal.profile!r}; known: {PROFILES}")
            spec = parse_spec(goal.spec_toml, f"wall goal {uuid.hex}")
            self.ik = self.ik or arm_ik(shell.model)
            plan = plan_wall(spec, shell.model, self.ik)
            scene = PlanningScene(shell.cfg.robot.urdf_path, plan, spec.motion.collision_margin_m)
            check_lines(plan, scene)
        except (WallSpecError, PlanningError, KinematicsError) as exc:
            return str(exc)
        return shell.reserve(Job(uuid, goal, self.channel, self.execute, (plan, scene)))

    def follow(self, traj: JointTrajectory, timeout_s: float) -> tuple[TrajectoryStatus | None, JointState | None]:
        """Send `traj` as a goal to the controller and wait for its result; returns the result and
        the joint state it was decided on (or newer)."""
        shell = self.shell
        st = shell.follow(traj, timeout_s)
        if st is None:
            return None, shell.states.value
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:   # the state the controller decided on, or a newer one
            js = shell.states.value
            if js is not None and js.header.stamp.ns >= st.header.stamp.ns:
                return st, js
            shell.states.wait_newer(shell.states.count, 0.05)
        return st, shell.states.value

    def execute(self, job: Job) -> None:
        shell = self.shell
        goal: BuildWallGoal = job.goal
        plan, scene = job.prepared
        self.channel.pub_goal.put(WallGoal(Header(shell.now()), job.id, goal.profile, goal.spec_toml))
        n = len(plan.bricks)
        builder = WallBuilder(plan, shell.model, self.ik, shell.limits, scene, goal.profile or "time",
                              shell.cfg.planner.sample_period_s)
        js0 = shell.bus.wait_for(shell.states, "joint states (is the sim or the servo bridge running?)", stop=shell.stop)
        self.status(job, WallStatus.ACCEPTED, f"{n} bricks, {plan.spec.wall.courses} courses, payload limit "
                    f"{plan.payload_limit_kg:.2f} kg, profile {goal.profile or 'time'}", 0, n)
        planning: dict[int, float] = {}
        gen = builder.run(shell.position(js0), js0.header.stamp.ns)
        result: WallResult | None = None
        res: MoveResult | None = None
        last_phase = ("", -1)
        while True:
            t0 = time.perf_counter()
            try:
                move = next(gen) if res is None else gen.send(res)
            except StopIteration as done:
                result = done.value
                break
            planning[move.brick] = planning.get(move.brick, 0.0) + time.perf_counter() - t0
            if (move.phase, move.brick) != last_phase:
                last_phase = (move.phase, move.brick)
                self.status(job, WallStatus.ACTIVE, f"brick {move.brick + 1} of {n}: {move.phase}", move.brick, n,
                            move.phase)
            shell.stamp(move.trajectory)
            duration = move.trajectory.points[-1].time_from_start.s
            st, js = self.follow(move.trajectory, shell.cfg.bus.wait_timeout_s + 5.0 * duration)
            why = shell.stopping()
            if why:
                gen.close()
                where = f"brick {move.brick + 1} of {n} ({move.phase})"
                if shell.cancel_reason:
                    shell.brake()
                    self.status(job, WallStatus.CANCELED, f"{why} during {where}; the arm is at rest", move.brick, n,
                                move.phase, outcomes(plan, builder.records, planning))
                else:
                    if why == RECORDER_GONE:
                        shell.brake()
                    if why == shell.peer_lost:
                        why += "; a wall goal does not wait for a lost peer (the scene may have changed)"
                    self.status(job, WallStatus.ABORTED, f"{where}: {why}", move.brick, n, move.phase,
                                outcomes(plan, builder.records, planning))
                return
            if st is None or js is None:
                gen.close()
                self.status(job, WallStatus.ABORTED, f"brick {move.brick + 1} ({move.phase}): no result from the "
                            f"controller", move.brick, n, move.phase, outcomes(plan, builder.records, planning))
                return
            res = MoveResult(st.state, st.message, shell.position(js), js.header.stamp.ns)
        for note in builder.notes:
            log.info("wall goal %s: %s", job.id, note)
        assert result is not None
        state = WallStatus.SUCCEEDED if result.succeeded else WallStatus.ABORTED
        self.status(job, state, result.message, n - 1 if result.succeeded else 0, n, "",
                    outcomes(plan, result.records, planning))
