"""controller: computed-torque, PD, adaptive or a user's control of the arm, following trajectories.

Serves controller/follow_joint_trajectory (control_msgs/action/FollowJointTrajectory), as ros2_control's
       joint_trajectory_controller does, so the planner, MoveIt 2 or any ROS 2 action client
       drives the arm: a goal is refused (with the reason on controller/status) when its joints,
       points or limits are wrong or the e-stop is engaged; an accepted goal preempts the one
       running; feedback every `controller.state_every` steps; cancel holds where the arm is.
Reads  joint_states (from the sim or the servo bridge), estop; planner/trajectory only to refuse
       and count what comes that way (a stray publisher, a replayed recording).
Writes controller/command (one per joint state), controller/state (every `controller.state_every`
steps), controller/status (on each change: EXECUTING, SUCCEEDED, ABORTED, REJECTED, CANCELED, with
the goal's id and control_msgs' error code), diagnostics.
A trajectory SUCCEEDS once, after its last point, every position and velocity error has stayed
within the goal tolerances (by default `controller.settle_tolerance_rad` and
`settle_velocity_rad_s`) for `settle_dwell_s`; it is ABORTED (GOAL_TOLERANCE_VIOLATED) if that has
not happened `settle_timeout_s` (the goal's goal_time_tolerance) after the end, and at once
(PATH_TOLERANCE_VIOLATED) when the goal's path tolerances are exceeded on the way.

The command for a state is computed on the bus thread that delivered the state, the shortest path
from measurement to torque. In lockstep the controller sends nothing while it has no trajectory,
so simulated time stands still until there is work.

An engaged e-stop aborts the trajectory and refuses new ones until reset; when the sim (or bridge)
leaves the bus the trajectory is aborted and the controller holds wherever the arm is next seen.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

import numpy as np

from services.controller.core import JointController, TrajectoryError, check_trajectory, goal_tolerances
from shared import nodes, service, topics
from shared.actions import ActionServer
from shared.bus import Bus
from shared.config import Config
from shared.messages import (
    UUID,
    DiagnosticArray,
    DiagnosticStatus,
    EStop,
    FollowJointTrajectoryFeedback,
    FollowJointTrajectoryFeedback6,
    FollowJointTrajectoryGoal,
    FollowJointTrajectoryResult,
    GoalStatus,
    Header,
    JointState,
    JointTrajectory,
    KeyValue,
    Time,
    TrajectoryStatus,
)
from shared.robot import RobotModel

log = logging.getLogger("mason.controller")
BEAT_S = 0.05
STATE_NAMES = ("idle", "executing", "succeeded", "aborted", "rejected", "canceled")


def goal_id_of(tag: str) -> UUID:
    """The action's goal id a trajectory's tag (its hex) names."""
    return UUID(np.frombuffer(bytes.fromhex(tag), np.uint8).copy())
READS = nodes.CONTROLLER.subscribes
WRITES = nodes.CONTROLLER.publishes


def make_controller(cfg: Config) -> JointController:
    c = cfg.controller
    model = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    return JointController(model, c.law, c.gains, c.kp, c.kd, state_every=c.state_every,
                           settle_tolerance_rad=c.settle_tolerance_rad, settle_timeout_s=c.settle_timeout_s,
                           settle_velocity_rad_s=c.settle_velocity_rad_s, settle_dwell_s=c.settle_dwell_s,
                           pause_when_idle=cfg.run.time_mode == "lockstep", resume_gap_s=c.resume_gap_s,
                           config=c, output=c.output)


class ControllerShell:
    def __init__(self, cfg: Config, bus: Bus):
        self.ctl = make_controller(cfg)
        self.pub_cmd = bus.publisher(topics.COMMAND)
        self.pub_state = bus.publisher(topics.CONTROLLER_STATE)
        self.pub_status = bus.publisher(topics.CONTROLLER_STATUS)
        self.pub_diag = bus.publisher(topics.DIAGNOSTICS)
        self.bus = bus
        self.lock = threading.Lock()
        self.latest: JointState | None = None
        self.answered_ns = -1
        self.last_cmd_bytes = b""
        self.states_seen = 0
        self.last_state_mono = time.monotonic()
        self.last_beat = time.monotonic()   # the main thread's, every BEAT_S: when it is old too, we were stopped
        self.stalled = (0.0, 0.0)           # (when, how long) the main thread last found itself not run
        self.realtime = cfg.run.time_mode == "realtime"
        self.abort_after_silence_s = cfg.controller.abort_after_silence_s

        self.bad_states = 0
        self.stray_trajectories = 0
        self.goal_stamps: deque[int] = deque(maxlen=64)   # of accepted goals' trajectories: their record copies
        self.action = ActionServer(bus, nodes.FOLLOW_JOINT_TRAJECTORY, self.on_goal, self.on_accepted,
                                   self.on_cancel, self.now)
        bus.subscribe(topics.TRAJECTORY, self.on_stray_trajectory)
        bus.subscribe(topics.JOINT_STATES, self.on_state)
        bus.subscribe(topics.ESTOP, self.on_estop)
        bus.watch_services(self.on_service)

    def now(self) -> Time:
        """The controller's clock: the stamp of the latest joint state (simulated time in a sim)."""
        js = self.latest
        return Time(js.header.stamp.sec, js.header.stamp.nanosec) if js is not None else Time()

    def _abort(self, reason: str) -> None:
        if self.ctl.abort(reason) is not None:
            log.warning("trajectory aborted: %s", reason)
        self._pass_on()

    def _pass_on(self) -> None:
        """The core's statuses onto controller/status and into the goals' states and results."""
        for tag, st in self.ctl.take_events():
            if st.header.stamp.ns == 0 and self.latest is not None:
                st.header = Header(self.latest.header.stamp)
            self.pub_status.put(st)
            if not tag:   # every trajectory here comes with a goal; the core allows none
                continue
            uuid = goal_id_of(tag)
            if st.state == TrajectoryStatus.EXECUTING:
                self.action.executing(uuid)
                continue
            status = {TrajectoryStatus.SUCCEEDED: GoalStatus.STATUS_SUCCEEDED,
                      TrajectoryStatus.CANCELED: GoalStatus.STATUS_CANCELED}.get(st.state, GoalStatus.STATUS_ABORTED)
            self.action.finish(uuid, status, FollowJointTrajectoryResult(st.error_code, st.message))

    def on_goal(self, goal_id: UUID, goal: FollowJointTrajectoryGoal) -> str | None:
        """Accept (None) or refuse a FollowJointTrajectory goal, with the reason."""
        try:   # outside the lock: a long trajectory takes milliseconds to check, the loop runs meanwhile
            goal_tolerances(goal, self.ctl.model)
            check_trajectory(goal.trajectory, self.ctl.model)
            reason = ""
        except TrajectoryError as exc:
            reason = str(exc)
        with self.lock:
            reason = (self.ctl.locked and f"refused: {self.ctl.locked}") or reason
            if not reason:
                self.goal_stamps.append(goal.trajectory.header.stamp.ns)
                return None
            self.pub_status.put(TrajectoryStatus(Header(self.now()), goal.trajectory.header.stamp,
                                                 TrajectoryStatus.REJECTED, 0.0, reason, goal_id.hex,
                                                 FollowJointTrajectoryResult.INVALID_GOAL))
            return reason

    def on_accepted(self, goal_id: UUID, goal: FollowJointTrajectoryGoal) -> None:
        tag = goal_id.hex
        # checked in on_goal; a refusal now (the state lacks a joint) ends the goal in _pass_on
        ready = self.ctl.prepare(goal.trajectory, goal_tolerances(goal, self.ctl.model), tag, start=self.latest)
        with self.lock:
            self.ctl.submit(ready)
            log.info("goal %s accepted: %d points", tag[:8], len(goal.trajectory.points))
            self._pass_on()
            if self.latest is not None and self.latest.header.stamp.ns != self.answered_ns:
                self._answer(self.latest)   # lockstep: the sim is waiting on this state

    def on_cancel(self, goal_id: UUID) -> None:
        with self.lock:
            if self.ctl.cancel(goal_id.hex) is None:   # it ended as the cancel came: its result stands
                return
            log.info("goal %s canceled: holding where the arm is", goal_id.hex[:8])
            self._pass_on()

    def on_stray_trajectory(self, traj: JointTrajectory) -> None:
        """A trajectory not brought by an accepted goal: never run, counted and said once (the
        planner's record of a goal it sent, stamped like it, is no stray)."""
        if traj.header.stamp.ns and traj.header.stamp.ns in self.goal_stamps:
            return
        self.stray_trajectories += 1
        if self.stray_trajectories == 1:
            log.warning("refused a trajectory on %s: trajectories run only as %s goals (further ones are counted)",
                        self.bus.name(topics.TRAJECTORY.key), self.bus.name(nodes.FOLLOW_JOINT_TRAJECTORY.key))

    def on_estop(self, msg: EStop) -> None:
        with self.lock:
            if msg.engaged and not self.ctl.locked:
                self.ctl.locked = f"e-stop engaged by {msg.source or '?'}: {msg.reason}"
                self._abort(self.ctl.locked)
            elif not msg.engaged and self.ctl.locked:
                self.ctl.locked = ""
                log.info("e-stop reset: trajectories accepted again")

    def on_service(self, name: str, alive: bool) -> None:
        if name in ("sim", "servo_bridge") and not alive:
            log.warning("%s left the bus: stopping, holding wherever the arm is next seen", name)
            with self.lock:
                self._abort(f"{name} left the bus")
                self.latest, self.answered_ns, self.last_cmd_bytes = None, -1, b""

    def on_state(self, js: JointState) -> None:
        self.ctl.check_state(js)   # a ValueError here is counted by the bus and the state dropped
        now = time.monotonic()
        with self.lock:
            silence = now - self.last_state_mono
            self.last_state_mono = now
            if self.realtime and silence > self.abort_after_silence_s and self.states_seen:
                # A cut link or a stalled sim: the states that arrive now may be old and the arm has
                # been holding. Drop the trajectory; the planner re-plans from where the arm is.
                # If the main thread's beat was as silent (still, or as it found when it woke
                # first), this process was the one not running.
                stalled_at, stalled_s = self.stalled
                if now - self.last_beat > 0.5 * silence or (now - stalled_at < silence and stalled_s > 0.5 * silence):
                    self._abort(f"the controller itself did not run for {silence * 1e3:.0f} ms (stopped or "
                                f"starved of CPU); the sim held meanwhile")
                else:
                    self._abort(f"joint states stopped for {silence * 1e3:.0f} ms")
            self.latest = js
            self.states_seen += 1
            if js.header.stamp.ns == self.answered_ns:
                # The sim repeats a state it is still waiting on: repeat the answer.
                if self.last_cmd_bytes:
                    self.pub_cmd.put_bytes(self.last_cmd_bytes)
                return
            self._answer(js)

    def _answer(self, js: JointState) -> None:
        try:
            out = self.ctl.update(js)
        except TrajectoryError as exc:
            self.bad_states += 1
            log.warning("joint state refused: %s", exc)
            return
        if out is None:
            return
        data = out.command.encode()
        self.pub_cmd.put_bytes(data)
        self.answered_ns, self.last_cmd_bytes = js.header.stamp.ns, data
        if out.state is not None:
            self.pub_state.put(out.state)
            if out.tag:
                s = out.state
                fb = FollowJointTrajectoryFeedback(s.header, s.joint_names, s.desired, s.actual, s.error)
                self.action.feedback(goal_id_of(out.tag), fb, FollowJointTrajectoryFeedback6.of(fb, out.point))
        if out.status is not None:
            level = logging.INFO if out.status.state != TrajectoryStatus.ABORTED else logging.WARNING
            log.log(level, "trajectory %s: %s", STATE_NAMES[out.status.state], out.status.message)
        self._pass_on()

    def diagnostics(self) -> None:
        with self.lock:
            values = {"law": self.ctl.law, "steps": str(self.ctl.steps), "states_seen": str(self.states_seen),
                      "saturated_steps": str(self.ctl.saturated_steps), "bad_states": str(self.bad_states),
                      "state_gaps": str(self.ctl.gaps), "goals_refused": str(self.action.refused),
                      "trajectories_refused_not_goals": str(self.stray_trajectories),
                      "messages_dropped": str(sum(self.bus.dropped.values()))}
            values |= {f"dropped {k}": str(v) for k, v in self.bus.dropped.items()}
            values |= self.ctl.law_diagnostics()   # e.g. the adaptive law's payload estimate
            stamp = self.latest.header.stamp if self.latest else None
        self.pub_diag.put(DiagnosticArray(Header(stamp) if stamp else Header(), [DiagnosticStatus(
            DiagnosticStatus.OK, "controller", "idle" if self.ctl.idle else "following a trajectory", "",
            [KeyValue(k, v) for k, v in values.items()])]))


def run(cfg: Config, bus: Bus, stop: threading.Event) -> None:
    shell = ControllerShell(cfg, bus)
    service.settle_heap()   # the model and the shell too
    service.ready(bus, log, "law %s, gains %s, joints %s", cfg.controller.law, cfg.controller.gains,
                  shell.ctl.model.joint_names)
    next_diag = time.monotonic() + 1.0
    while not stop.wait(BEAT_S):
        now = time.monotonic()
        if now - shell.last_beat > 10 * BEAT_S:
            shell.stalled = (now, now - shell.last_beat)
        shell.last_beat = now
        if now >= next_diag:
            next_diag = now + 1.0
            shell.diagnostics()
    # Let the in-flight callback finish before the session closes.
    with shell.lock:
        time.sleep(0)


def main(argv: list[str] | None = None) -> int:
    return service.main("controller", __doc__ or "", READS, WRITES, run, argv, on_loop=True)


if __name__ == "__main__":
    raise SystemExit(main())
