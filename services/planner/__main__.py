"""planner: turns motion and wall goals into time-parameterised trajectories and sees them through.

Serves  planner/move (a Move action: joint waypoints or a named pose sequence from
        `planner.sequences`) and planner/build_wall (BuildWall: services/planner/wall_shell.py).
Reads   joint_states (where the arm is), controller/status (the controller's word on each segment), estop.
Sends   each rest-to-rest segment as a goal of the controller's FollowJointTrajectory action
        (shared/follow.py), and waits for its result.
Writes  for the record: planner/goal and planner/wall_goal (each accepted goal), planner/status and
        planner/wall_status (each goal's feedback and result, and every refused goal with the
        reason, which the action protocol cannot carry), planner/trajectory (each segment sent).

One goal of either kind runs at a time; a goal sent while another runs, while the e-stop is latched
or that cannot be planned is refused, never queued. A cancel brings the arm to rest where it is. An
engaged e-stop aborts the goal. When the controller or the sim (or servo bridge) leaves the bus a
Move goal pauses (ACTIVE, "paused at segment i: <peer> left the bus; waiting up to N s for it to
return"): once they are back, within `planner.peer_wait_s`, the interrupted segment is re-planned
from where the arm is and the goal goes on; otherwise it is aborted with the reason. A Move goal
holds no state but the arm's position, which the planner measures again, so resuming it is safe;
a wall goal is aborted at once (wall_shell.py says why). With `recorder.required` the recorder is
such a peer too (nothing moves unrecorded): while it is gone the goal first brakes to rest, and new
goals are refused.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any

import numpy as np

from services.planner.bricklaying import brake_trajectory
from services.planner.core import PROFILES, plan_segment, resolve_waypoints
from services.planner.limits import Limits, PlanningError
from services.planner.goals import FINAL_STATES, RECORDER_GONE, RECORDER_NEWS_S, STATE_NAMES, GoalChannel, Job
from services.planner.wall_shell import WallShell
from shared import nodes, service, topics
from shared.bus import Bus
from shared.config import Config
from shared.follow import TrajectoryFollower
from shared.messages import (UUID, EStop, Header, JointState, JointTrajectory, MotionGoal, MotionStatus,
                             MoveGoal, Time, TrajectoryStatus)
from shared.robot import RobotModel

log = logging.getLogger("mason.planner")
READS = nodes.PLANNER.subscribes
WRITES = nodes.PLANNER.publishes
PEERS = ("controller", "sim", "servo_bridge", "recorder")   # what a goal may need on the bus
PEER_LOSS_GRACE_S = 2.0


class PlannerShell:
    def __init__(self, cfg: Config, bus: Bus, stop: threading.Event, follower: TrajectoryFollower | None = None):
        self.cfg, self.bus, self.stop = cfg, bus, stop
        self.model = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
        p = cfg.planner
        self.limits = Limits.for_model(self.model, p.max_velocity, p.max_acceleration, p.max_jerk)
        self.follower = follower or TrajectoryFollower(bus)   # the controller's FollowJointTrajectory action
        self.states = bus.latest(topics.JOINT_STATES)
        self.jobs: queue.Queue[Job] = queue.Queue()
        self.pending: dict[str, Job] = {}   # checked and reserved, until the action server says accepted
        self.lock = threading.Lock()
        self.busy = threading.Event()
        self.current = ""          # the goal id the worker runs, until its final status is out
        self.last_stamp_ns = 0
        self.estop = ""            # why goals are refused, empty when they are not
        self.abort_reason = ""     # set from the bus threads; the running goal stops on it
        self.cancel_reason = ""    # a cancel of the running goal: it stops at rest
        self.peer_lost = ""        # set when a peer the goal needs leaves; the goal pauses on it
        self.alive: set[str] = set()
        self.recorder_here = threading.Event()
        self.peers_lock = threading.Lock()
        self.move = GoalChannel(self, nodes.MOVE, topics.GOAL, topics.GOAL_STATUS, self.on_goal)
        bus.subscribe(topics.ESTOP, self.on_estop)
        bus.watch_services(self.on_service)
        self.wall = WallShell(self)   # wall goals share this worker and its busy flag

    def now(self) -> Time:
        """The planner's clock: the stamp of the latest joint state (simulated time in a sim)."""
        js = self.states.value
        return Time(js.header.stamp.sec, js.header.stamp.nanosec) if js is not None else Time()

    # --- goals in ---
    def unavailable(self, wait_s: float = 0.0) -> str | None:
        """Why no goal can be taken now, whatever it asks (the same rules for both kinds); `wait_s`
        gives news of the recorder a moment (a goal sent as the recorder comes up can reach the
        planner just before the recorder's token does)."""
        if self.estop:
            return f"refused: {self.estop}"
        if self.busy.is_set():
            return "another goal is running; cancel it or wait for its result"
        if self.cfg.recorder.required and not self.recorder_here.wait(wait_s):
            return f"refused: {RECORDER_GONE}"
        return None

    def reserve(self, job: Job) -> str | None:
        """Take `job` as the one goal that runs, or say why not."""
        with self.lock:
            reason = self.unavailable()
            if reason is not None:
                return reason
            self.busy.set()
            self.current = job.id
            self.abort_reason = self.peer_lost = self.cancel_reason = ""
            self.pending[job.id] = job
            return None

    def accepted(self, uuid: UUID, goal: Any) -> None:
        with self.lock:
            job = self.pending.pop(uuid.hex)
        self.jobs.put(job)

    def on_goal(self, uuid: UUID, goal: MoveGoal) -> str | None:
        reason = self.unavailable(RECORDER_NEWS_S)
        if reason is not None:
            return reason
        if goal.profile and goal.profile not in PROFILES:
            return f"unknown profile {goal.profile!r}; known: {PROFILES}"
        # checked from where the arm is; before the first joint state (a goal sent the moment
        # everything started) from the middle of the limits, and again once it runs
        js = self.states.value
        try:
            self.waypoints(goal, self.position(js) if js is not None else (self.model.lower + self.model.upper) / 2)
        except PlanningError as exc:
            return str(exc)
        return self.reserve(Job(uuid, goal, self.move, self.execute))

    def on_cancel(self, uuid: UUID) -> None:
        if uuid.hex == self.current and not self.cancel_reason:
            self.cancel_reason = "canceled by request"
            log.info("goal %s: cancel requested", uuid.hex)

    def on_estop(self, msg: EStop) -> None:
        if msg.engaged and not self.estop:
            self.estop = f"e-stop engaged by {msg.source or '?'}: {msg.reason}"
            self.abort_reason = self.estop
        elif not msg.engaged:
            self.estop = ""

    def on_service(self, name: str, alive: bool) -> None:
        if name not in PEERS:
            return
        with self.peers_lock:
            (self.alive.add if alive else self.alive.discard)(name)
            if name == "recorder":
                (self.recorder_here.set if alive else self.recorder_here.clear)()
            if not alive and self.busy.is_set() and (name != "recorder" or self.cfg.recorder.required):
                # (a recorder that cannot write withdraws its node token, so it is gone too)
                self.peer_lost = RECORDER_GONE if name == "recorder" else f"{name} left the bus"

    def finishing(self, goal_id: str, state: int) -> None:
        """Free the worker before the running goal's final status goes out: a sender that answers a
        result with its next goal at once must find the planner free, not be told it is busy."""
        if state in FINAL_STATES and goal_id == self.current:
            self.current = ""
            self.busy.clear()

    # --- the arm ---
    def position(self, js: JointState | None) -> np.ndarray:
        if js is None:
            raise ValueError("no joint state")
        return np.array([js.position[js.name.index(n)] for n in self.model.joint_names])

    def measured(self) -> np.ndarray:
        """Where the arm is; PlanningError when no joint state comes within bus.wait_timeout_s."""
        try:
            js = self.bus.wait_for(self.states, "joint states (is the sim or the servo bridge running?)",
                                   stop=self.stop)
        except TimeoutError as exc:
            raise PlanningError(str(exc)) from None
        return self.position(js)

    def stamp(self, traj: JointTrajectory) -> None:
        """Stamp a trajectory with the arm's time, later than every one sent before."""
        js = self.states.value
        stamp_ns = max(js.header.stamp.ns if js else 0, self.last_stamp_ns + 1)
        self.last_stamp_ns = stamp_ns
        traj.header.stamp = Time.from_ns(stamp_ns)

    def stopping(self) -> str:
        """Why the running goal must stop now, or empty."""
        return (self.cancel_reason or self.abort_reason or self.peer_lost
                or ("the planner is stopping" if self.stop.is_set() else ""))

    def follow(self, traj: JointTrajectory, timeout_s: float) -> TrajectoryStatus | None:
        """Send `traj` as a goal to the controller and wait for its result; None when the goal stops
        (a cancel, an e-stop, a peer lost, the planner stopping: the controller's goal is canceled)
        or no result came."""
        result = self.follower.follow(traj, timeout_s, lambda: bool(self.stopping()))
        if result is None and not self.stopping():
            # a controller killed mid-goal ends the goal's query before its graph token goes: give
            # the token's loss the moment it takes, so the goal pauses for it instead of aborting
            deadline = time.monotonic() + PEER_LOSS_GRACE_S
            while not self.stopping() and time.monotonic() < deadline:
                time.sleep(0.02)
        return result

    def brake(self) -> None:
        """Bring the arm to rest from where it is, as fast as the limits allow (a cancel, the
        recorder gone)."""
        js = self.states.value
        if js is None:
            return
        v = np.array([js.velocity[js.name.index(n)] for n in self.model.joint_names])
        try:
            traj = brake_trajectory(self.model, self.position(js), v, self.limits, self.cfg.planner.sample_period_s)
        except PlanningError as exc:
            log.warning("cancel: no stop trajectory (%s); the controller holds its last setpoint", exc)
            return
        self.stamp(traj)
        why = (self.cancel_reason, self.peer_lost)
        self.cancel_reason = self.peer_lost = ""   # what it brakes for must not stop the brake
        try:
            self.follow(traj, self.cfg.bus.wait_timeout_s)
        finally:
            self.cancel_reason, self.peer_lost = self.cancel_reason or why[0], self.peer_lost or why[1]

    # --- Move goals ---
    def waypoints(self, goal: MoveGoal, start: np.ndarray) -> list[tuple[str, np.ndarray]]:
        return resolve_waypoints(self.model, self.cfg.planner.poses, self.cfg.planner.sequences, goal.named_sequence,
                                 goal.joint_names, [w.positions for w in goal.waypoints], start)

    def status(self, job: Job, state: int, message: str, segment: int = 0, count: int = 0) -> None:
        self.move.publish(job.uuid, self.move.record(job.id, state, message, segment=segment, segment_count=count))
        log.log(logging.WARNING if state in (MotionStatus.ABORTED, MotionStatus.REJECTED) else logging.INFO,
                "goal %s %s: %s", job.id, STATE_NAMES[state], message)

    def wait_for_peers(self, job: Job, i: int, n: int) -> bool:
        """Pause the goal until the controller and an arm are back and the arm is heard again."""
        reason = self.peer_lost
        self.status(job, MotionStatus.ACTIVE, f"paused at segment {i}: {reason}; waiting up to "
                    f"{self.cfg.planner.peer_wait_s:.0f} s for it to return", i, n)
        deadline = time.monotonic() + self.cfg.planner.peer_wait_s
        while not self.peers_back():
            if self.stop.is_set() or self.abort_reason or self.cancel_reason or time.monotonic() > deadline:
                return False
            time.sleep(0.05)
        seen = self.states.count
        while self.states.wait_newer(seen, 0.1)[1] == seen:   # a state from the arm as it is now
            if self.stop.is_set() or time.monotonic() > deadline:
                return False
        self.peer_lost = ""
        self.last_stamp_ns = 0   # a restarted sim's clock starts again from zero
        log.info("peers back after %s: resuming at segment %d", reason, i)
        return True

    def peers_back(self) -> bool:
        with self.peers_lock:
            return "controller" in self.alive and bool({"sim", "servo_bridge"} & self.alive) and (
                self.recorder_here.is_set() or not self.cfg.recorder.required)

    def execute(self, job: Job) -> None:
        goal: MoveGoal = job.goal
        self.move.pub_goal.put(MotionGoal(Header(self.now()), job.id, goal.profile, goal.joint_names, goal.waypoints,
                                          goal.named_sequence))
        try:
            start = self.measured()
            wps = self.waypoints(goal, start)
        except PlanningError as exc:
            self.status(job, MotionStatus.ABORTED, str(exc))
            return
        profile = goal.profile or "time"
        self.status(job, MotionStatus.ACCEPTED, f"{len(wps)} segment(s), profile {profile}", 0, len(wps))
        q = start
        retries = 0
        i = 0
        while i < len(wps):
            label, q1 = wps[i]
            try:
                traj = plan_segment(self.model, q, q1, self.limits, profile, self.cfg.planner.sample_period_s, Time())
            except PlanningError as exc:
                self.status(job, MotionStatus.ABORTED, f"segment {i} to {label}: {exc}", i, len(wps))
                return
            self.stamp(traj)
            duration = traj.points[-1].time_from_start.s
            self.status(job, MotionStatus.ACTIVE, f"to {label} in {duration:.2f} s", i, len(wps))
            result = self.follow(traj, timeout_s=self.cfg.bus.wait_timeout_s + 5.0 * duration)
            if self.cancel_reason:
                self.brake()
                self.status(job, MotionStatus.CANCELED, f"{self.cancel_reason} during segment {i} to {label}; "
                            "the arm is at rest", i, len(wps))
                return
            if self.peer_lost and not self.abort_reason:
                reason = self.peer_lost
                if reason == RECORDER_GONE:
                    self.brake()   # the controller is there: the arm comes to rest, not to a halt
                if not self.wait_for_peers(job, i, len(wps)):
                    why = self.cancel_reason or self.abort_reason or (
                        f"{reason}, and it did not return within {self.cfg.planner.peer_wait_s:.0f} s")
                    self.status(job, MotionStatus.CANCELED if self.cancel_reason else MotionStatus.ABORTED,
                                f"segment {i} to {label}: {why}", i, len(wps))
                    return
                q = self.measured()
                continue
            if self.abort_reason:
                self.status(job, MotionStatus.ABORTED, f"segment {i} to {label}: {self.abort_reason}", i, len(wps))
                return
            if result is None:
                self.status(job, MotionStatus.ABORTED, f"segment {i} to {label}: no result from the controller",
                            i, len(wps))
                return
            if result.state == TrajectoryStatus.ABORTED and retries < self.cfg.planner.segment_retries:
                # a transient fault (a stall, a cut link): go on from where the arm is now
                retries += 1
                log.warning("segment %d to %s aborted (%s): re-planning from the measured position (retry %d)",
                            i, label, result.message, retries)
                q = self.measured()
                continue
            if result.state != TrajectoryStatus.SUCCEEDED:
                self.status(job, MotionStatus.ABORTED, f"segment {i} to {label}: {result.message}", i, len(wps))
                return
            q = q1
            i += 1
            retries = 0
        self.status(job, MotionStatus.SUCCEEDED, f"{len(wps)} segment(s) done", len(wps), len(wps))

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                job = self.jobs.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                job.run(job)
            except Exception as exc:   # a defect: the goal must still end, or its client waits for ever
                log.exception("goal %s failed", job.id)
                if self.current == job.id:
                    job.channel.publish(job.uuid, job.channel.record(job.id, MotionStatus.ABORTED,
                                                                     f"the planner failed: {exc!r}"))
            finally:
                if self.current == job.id:
                    self.current = ""
                    self.busy.clear()


def run(cfg: Config, bus: Bus, stop: threading.Event) -> None:
    shell = PlannerShell(cfg, bus, stop)
    service.ready(bus, log, "sequences %s", sorted(cfg.planner.sequences))
    shell.run()


def main(argv: list[str] | None = None) -> int:
    return service.main("planner", __doc__ or "", READS, WRITES, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
