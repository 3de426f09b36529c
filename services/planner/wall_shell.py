"""The planner's shell for wall goals: planner/wall_goal in, trajectories out, planner/wall_status back.

Part of the planner process (services/planner/__main__.py creates it and runs its goals on the same
worker as motion goals, so one goal of either kind runs at a time; a goal that arrives while another
runs is rejected, never mixed in or queued behind it).

Reads  planner/wall_goal (a wall spec as TOML text and a profile), planner/wall_cancel, and through
       the planner shell joint_states, controller/status, estop and the peers' liveliness.
Writes planner/trajectory (every motion of every brick), planner/wall_status: REJECTED with the
       reason when the spec cannot be built (checked before anything moves: shared/wall.py and the
       straight lines' clearance), ACCEPTED, ACTIVE on every phase (brick i of N, phase), then
       SUCCEEDED, ABORTED or CANCELED with every brick's outcome.

Cancel: the running trajectory is replaced by a stop from the measured state (as fast as the
limits allow, services.planner.bricklaying.brake_trajectory); the arm ends at rest where it stopped
and the gripper keeps its state, so a brick in hand is not dropped. An e-stop aborts the goal (the
sim and the controller already hold). A lost controller or sim (or servo bridge) aborts it at once,
ABORTED with the brick, the phase and the peer named ("brick 2 of 9 (descend): controller left the
bus; ...") and every brick's outcome. Unlike a motion goal it does not pause for the peer's return:
its plan depends on a world the planner cannot measure (which bricks lie where, whether one is in
the gripper), and a restarted sim starts from a fresh scene, so resuming mid-brick could place a
brick on nothing or drop one. Once the peer is back the planner accepts a new wall goal.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from services.planner.bricklaying import (BrickRecord, MoveResult, PlanningScene, WallBuilder, WallResult,
                                          brake_trajectory, check_lines, seed_planner)
from services.planner.core import PROFILES, PlanningError
from shared import topics
from shared.kinematics import REACTOR_DH, YawPitchArmIK
from shared.messages import (BrickOutcome, GoalCancel, Header, JointState, JointTrajectory, Quaternion, Time,
                             TrajectoryStatus, Transform, Vector3, WallGoal, WallStatus)
from shared.wall import WallPlan, WallSpecError, parse_spec, plan_wall

if TYPE_CHECKING:
    from services.planner.__main__ import PlannerShell

log = logging.getLogger("mason.planner")
STATE_NAMES = ("accepted", "active", "succeeded", "aborted", "rejected", "canceled")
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
        self.bus = shell.bus
        self.pub_status = self.bus.publisher(topics.WALL_STATUS)
        self.ik = YawPitchArmIK(REACTOR_DH)
        seed_planner(shell.cfg.run.seed)
        self.goal_ids: deque[str] = deque(maxlen=256)
        self.running: str = ""          # the goal id being built
        self.cancel_reason = ""
        self._lock = threading.Lock()
        self.bus.subscribe(topics.WALL_GOAL, self.on_goal)
        self.bus.subscribe(topics.WALL_CANCEL, self.on_cancel)

    # --- bus callbacks ---
    def status(self, goal: WallGoal, state: int, message: str, brick: int = 0, count: int = 0, phase: str = "",
               bricks: list[BrickOutcome] | None = None) -> None:
        js = self.shell.states.value
        stamp = js.header.stamp if js is not None else Time()
        self.shell.finishing(goal.goal_id, state)
        self.pub_status.put(WallStatus(Header(stamp), goal.goal_id, state, brick, count, phase, message, bricks or []))
        level = logging.WARNING if state in (WallStatus.ABORTED, WallStatus.REJECTED) else logging.INFO
        if state != WallStatus.ACTIVE or phase in ("approach", "return"):
            log.log(level, "wall goal %s %s: %s", goal.goal_id, STATE_NAMES[state], message)

    def on_goal(self, goal: WallGoal) -> None:
        if goal.goal_id in self.goal_ids:
            return   # a sender repeats its goal until it hears of it: take it once
        self.goal_ids.append(goal.goal_id)
        if self.shell.estop:
            self.status(goal, WallStatus.REJECTED, f"refused: {self.shell.estop}")
            return
        if self.shell.busy.is_set():
            self.status(goal, WallStatus.REJECTED, "another goal is running; cancel it or wait for its result")
            return
        self.shell.abort_reason = ""
        if hasattr(self.shell, "peer_lost"):
            self.shell.peer_lost = ""
        self.cancel_reason = ""
        self.shell.busy.set()
        self.shell.goals.put(goal)   # type: ignore[arg-type]

    def on_cancel(self, msg: GoalCancel) -> None:
        with self._lock:
            if self.running and msg.goal_id in ("", self.running) and not self.cancel_reason:
                self.cancel_reason = f"canceled: {msg.reason or 'by request'}"
                log.info("wall goal %s: cancel requested (%s)", self.running, msg.reason or "no reason given")

    # --- the worker ---
    def _stopping(self) -> str:
        """Why the goal must stop now, or empty."""
        if self.cancel_reason:
            return self.cancel_reason
        if self.shell.abort_reason:
            return self.shell.abort_reason
        lost = getattr(self.shell, "peer_lost", "")
        if lost:
            return lost
        if self.shell.stop.is_set():
            return "the planner is stopping"
        return ""

    def follow(self, traj: JointTrajectory, timeout_s: float) -> tuple[TrajectoryStatus | None, JointState | None]:
        """Send `traj` as a goal to the controller and wait for its result; returns the result and
        the joint state it was decided on (or newer)."""
        shell = self.shell
        st = shell.follower.follow(traj, timeout_s, lambda: bool(self._stopping()))
        if st is None:
            return None, shell.states.value
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:   # the state the controller decided on, or a newer one
            js = shell.states.value
            if js is not None and js.header.stamp.ns >= st.header.stamp.ns:
                return st, js
            shell.states.wait_newer(shell.states.count, 0.05)
        return st, shell.states.value

    def stamp(self, traj: JointTrajectory) -> None:
        js = self.shell.states.value
        stamp_ns = max(js.header.stamp.ns if js else 0, self.shell.last_stamp_ns + 1)
        self.shell.last_stamp_ns = stamp_ns
        traj.header.stamp = Time.from_ns(stamp_ns)

    def brake(self, js: JointState | None) -> None:
        """Bring the arm to rest from where it is (cancel)."""
        if js is None:
            return
        model = self.shell.model
        q = np.array([js.position[js.name.index(n)] for n in model.joint_names])
        v = np.array([js.velocity[js.name.index(n)] for n in model.joint_names])
        try:
            traj = brake_trajectory(model, q, v, self.shell.limits, self.shell.cfg.planner.sample_period_s)
        except PlanningError as exc:
            log.warning("cancel: no stop trajectory (%s); the controller holds its last setpoint", exc)
            return
        self.stamp(traj)
        saved, self.cancel_reason = self.cancel_reason, ""
        try:
            self.follow(traj, self.shell.cfg.bus.wait_timeout_s)
        finally:
            self.cancel_reason = saved

    def execute(self, goal: WallGoal) -> None:
        shell = self.shell
        plan: WallPlan | None = None
        try:
            if goal.profile and goal.profile not in PROFILES:
                raise WallSpecError(f"unknown profile {goal.profile!r}; known: {PROFILES}")
            spec = parse_spec(goal.spec_toml, f"wall goal {goal.goal_id}")
            plan = plan_wall(spec, shell.model, self.ik)
            scene = PlanningScene(shell.cfg.robot.urdf_path, plan, spec.motion.collision_margin_m)
            check_lines(plan, scene)
        except (WallSpecError, PlanningError) as exc:
            self.status(goal, WallStatus.REJECTED, str(exc))
            return
        n = len(plan.bricks)
        builder = WallBuilder(plan, shell.model, self.ik, shell.limits, scene, goal.profile or "time",
                              shell.cfg.planner.sample_period_s)
        js0 = shell.bus.wait_for(shell.states, "joint states (is the sim or the servo bridge running?)", stop=shell.stop)
        q0 = np.array([js0.position[js0.name.index(nm)] for nm in shell.model.joint_names])
        with self._lock:
            self.running = goal.goal_id
        self.status(goal, WallStatus.ACCEPTED, f"{n} bricks, {plan.spec.wall.courses} courses, payload limit "
                    f"{plan.payload_limit_kg:.2f} kg, profile {goal.profile or 'time'}", 0, n)
        planning: dict[int, float] = {}
        gen = builder.run(q0, js0.header.stamp.ns)
        result: WallResult | None = None
        res: MoveResult | None = None
        last_phase = ("", -1)
        try:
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
                    self.status(goal, WallStatus.ACTIVE, f"brick {move.brick + 1} of {n}: {move.phase}", move.brick, n, move.phase)
                self.stamp(move.trajectory)
                duration = move.trajectory.points[-1].time_from_start.s
                st, js = self.follow(move.trajectory, shell.cfg.bus.wait_timeout_s + 5.0 * duration)
                why = self._stopping()
                if why:
                    gen.close()
                    if self.cancel_reason:
                        self.brake(shell.states.value)
                        self.status(goal, WallStatus.CANCELED, f"{why} during brick {move.brick + 1} ({move.phase}); "
                                    f"the arm is at rest", move.brick, n, move.phase,
                                    outcomes(plan, builder.records, planning))
                    else:
                        if why == getattr(shell, "peer_lost", ""):
                            why += "; a wall goal does not wait for a lost peer (the scene may have changed)"
                        self.status(goal, WallStatus.ABORTED, f"brick {move.brick + 1} of {n} ({move.phase}): {why}",
                                    move.brick, n, move.phase, outcomes(plan, builder.records, planning))
                    return
                if st is None or js is None:
                    gen.close()
                    self.status(goal, WallStatus.ABORTED, f"brick {move.brick + 1} ({move.phase}): no result from the "
                                f"controller", move.brick, n, move.phase, outcomes(plan, builder.records, planning))
                    return
                q = np.array([js.position[js.name.index(nm)] for nm in shell.model.joint_names])
                res = MoveResult(st.state, st.message, q, js.header.stamp.ns)
        finally:
            with self._lock:
                self.running = ""
        for note in builder.notes:
            log.info("wall goal %s: %s", goal.goal_id, note)
        assert result is not None
        state = WallStatus.SUCCEEDED if result.succeeded else WallStatus.ABORTED
        self.status(goal, state, result.message, n - 1 if result.succeeded else 0, n, "",
                    outcomes(plan, result.records, planning))
