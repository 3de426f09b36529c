"""planner: turns motion goals into time-parameterised trajectories and sees them through.

Reads  planner/goal (joint waypoints or a named pose sequence from `planner.sequences`),
       joint_states (where the arm is), controller/status (the controller's word on each segment), estop.
Sends  each rest-to-rest segment as a goal of the controller's FollowJointTrajectory action
       (shared/follow.py), and waits for its result.
Writes planner/trajectory (each segment it sends, for the record), planner/status (ACCEPTED,
       ACTIVE per segment, then SUCCEEDED, ABORTED or REJECTED), diagnostics.

One goal runs at a time; a goal that arrives while another runs is rejected, never mixed in.
An engaged e-stop aborts the goal (and new goals are rejected while it is latched). When the
controller or the sim (or servo bridge) leaves the bus a motion goal pauses (ACTIVE, "paused at
segment i: <peer> left the bus; waiting up to N s for it to return"): once they are back, within
`planner.peer_wait_s`, the interrupted segment is re-planned from where the arm is and the goal
goes on; otherwise it is aborted with the reason. A motion goal holds no state but the arm's
position, which the planner measures again, so resuming it is safe.

Wall goals (planner/wall_goal: build the wall a specification describes) run on the same worker,
one goal of either kind at a time; services/planner/wall_shell.py is their shell and
services/planner/bricklaying.py their core. They write planner/wall_status. A lost peer aborts a
wall goal at once (wall_shell.py says why it does not pause); the planner then takes new goals.
"""

from __future__ import annotations

import logging
import queue
from collections import deque
import threading
import time

import numpy as np

from services.planner.core import Limits, PlanningError, plan_segment, resolve_waypoints
from services.planner.wall_shell import WallShell
from shared import nodes, service, topics
from shared.bus import Bus
from shared.follow import TrajectoryFollower
from shared.config import Config
from shared.messages import (EStop, Header, JointState, JointTrajectory, MotionGoal, MotionStatus, Time, WallGoal,
                             TrajectoryStatus)
from shared.robot import RobotModel

log = logging.getLogger("mason.planner")
READS = nodes.PLANNER.subscribes
WRITES = nodes.PLANNER.publishes
PEERS = ("controller", "sim", "servo_bridge")   # what a goal needs on the bus
STATE_NAMES = ("accepted", "active", "succeeded", "aborted", "rejected", "canceled")
# the same numbers in MotionStatus and WallStatus
FINAL_STATES = (MotionStatus.SUCCEEDED, MotionStatus.ABORTED, MotionStatus.REJECTED, MotionStatus.CANCELED)


class PlannerShell:
    def __init__(self, cfg: Config, bus: Bus, stop: threading.Event, follower: TrajectoryFollower | None = None):
        self.cfg, self.bus, self.stop = cfg, bus, stop
        self.model = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
        p = cfg.planner
        self.limits = Limits.for_model(self.model, p.max_velocity, p.max_acceleration, p.max_jerk)
        self.follower = follower or TrajectoryFollower(bus)   # the controller's FollowJointTrajectory action
        self.pub_status = bus.publisher(topics.GOAL_STATUS)
        self.states = bus.latest(topics.JOINT_STATES)
        self.goals: queue.Queue[MotionGoal] = queue.Queue()
        self.busy = threading.Event()
        self.current = ""          # the goal id the worker runs, until its final status is out
        self.last_stamp_ns = 0
        self.goal_ids: deque[str] = deque(maxlen=256)
        self.estop = ""            # why goals are refused, empty when they are not
        self.abort_reason = ""     # set from the bus threads; the running goal stops on it
        self.peer_lost = ""        # set when a peer the goal needs leaves; the goal pauses on it
        self.alive: set[str] = set()
        self.peers_lock = threading.Lock()
        bus.subscribe(topics.GOAL, self.on_goal)
        bus.subscribe(topics.ESTOP, self.on_estop)
        bus.watch_services(self.on_service)
        self.wall = WallShell(self)   # wall goals share this worker and its busy flag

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
            if not alive and self.busy.is_set():
                self.peer_lost = f"{name} left the bus"

    def peers_back(self) -> bool:
        with self.peers_lock:
            return "controller" in self.alive and bool({"sim", "servo_bridge"} & self.alive)

    def wait_for_peers(self, goal: MotionGoal, i: int, n: int) -> bool:
        """Pause the goal until the controller and an arm are back and the arm is heard again."""
        reason = self.peer_lost
        self.status(goal, MotionStatus.ACTIVE, f"paused at segment {i}: {reason}; waiting up to "
                    f"{self.cfg.planner.peer_wait_s:.0f} s for it to return", i, n)
        deadline = time.monotonic() + self.cfg.planner.peer_wait_s
        while not self.peers_back():
            if self.stop.is_set() or self.abort_reason or time.monotonic() > deadline:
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

    def finishing(self, goal_id: str, state: int) -> None:
        """Free the worker before the running goal's final status goes out: a sender that answers a
        result with its next goal at once must find the planner free, not be told it is busy."""
        if state in FINAL_STATES and goal_id == self.current:
            self.current = ""
            self.busy.clear()

    def status(self, goal: MotionGoal, state: int, message: str, segment: int = 0, count: int = 0) -> None:
        js = self.states.value
        stamp = js.header.stamp if js is not None else Time()
        self.finishing(goal.goal_id, state)
        self.pub_status.put(MotionStatus(Header(stamp), goal.goal_id, state, segment, count, message))
        log.log(logging.WARNING if state in (MotionStatus.ABORTED, MotionStatus.REJECTED) else logging.INFO,
                "goal %s %s: %s", goal.goal_id, STATE_NAMES[state], message)

    def on_goal(self, goal: MotionGoal) -> None:
        if goal.goal_id in self.goal_ids:
            return   # a sender repeats its goal until it hears of it: take it once
        if self.estop:
            self.goal_ids.append(goal.goal_id)
            self.status(goal, MotionStatus.REJECTED, f"refused: {self.estop}")
            return
        if self.busy.is_set():
            self.status(goal, MotionStatus.REJECTED, "another goal is running; cancel it or wait for its result")
            return
        self.goal_ids.append(goal.goal_id)
        self.abort_reason = self.peer_lost = ""
        self.busy.set()
        self.goals.put(goal)

    def measured(self) -> np.ndarray:
        js: JointState = self.bus.wait_for(self.states, "joint states (is the sim or the servo bridge running?)",
                                           stop=self.stop)
        return np.array([js.position[js.name.index(n)] for n in self.model.joint_names])

    def execute(self, goal: MotionGoal) -> None:
        start = self.measured()
        try:
            wps = resolve_waypoints(self.model, self.cfg.planner.poses, self.cfg.planner.sequences,
                                    goal.named_sequence, goal.joint_names,
                                    [w.positions for w in goal.waypoints], start)
        except PlanningError as exc:
            self.status(goal, MotionStatus.REJECTED, str(exc))
            return
        profile = goal.profile or "time"
        self.status(goal, MotionStatus.ACCEPTED, f"{len(wps)} segment(s), profile {profile}", 0, len(wps))
        q = start
        retries = 0
        i = 0
        while i < len(wps):
            label, q1 = wps[i]
            js = self.states.value
            stamp_ns = max(js.header.stamp.ns if js else 0, self.last_stamp_ns + 1)
            self.last_stamp_ns = stamp_ns
            try:
                traj = plan_segment(self.model, q, q1, self.limits, profile, self.cfg.planner.sample_period_s,
                                    Time.from_ns(stamp_ns))
            except PlanningError as exc:
                self.status(goal, MotionStatus.ABORTED, f"segment {i} to {label}: {exc}", i, len(wps))
                return
            duration = traj.points[-1].time_from_start.s
            self.status(goal, MotionStatus.ACTIVE, f"to {label} in {duration:.2f} s", i, len(wps))
            result = self.follow(traj, timeout_s=self.cfg.bus.wait_timeout_s + 5.0 * duration)
            if self.peer_lost and not self.abort_reason:
                reason = self.peer_lost
                if not self.wait_for_peers(goal, i, len(wps)):
                    self.status(goal, MotionStatus.ABORTED, f"segment {i} to {label}: {reason}, and it did not "
                                f"return within {self.cfg.planner.peer_wait_s:.0f} s", i, len(wps))
                    return
                q = self.measured()
                continue
            if self.abort_reason:
                self.status(goal, MotionStatus.ABORTED, f"segment {i} to {label}: {self.abort_reason}", i, len(wps))
                return
            if result is None:
                self.status(goal, MotionStatus.ABORTED, f"segment {i} to {label}: no result from the controller", i, len(wps))
                return
            if result.state == TrajectoryStatus.ABORTED and retries < self.cfg.planner.segment_retries:
                # a transient fault (a stall, a cut link): go on from where the arm is now
                retries += 1
                log.warning("segment %d to %s aborted (%s): re-planning from the measured position (retry %d)",
                            i, label, result.message, retries)
                q = self.measured()
                continue
            if result.state != TrajectoryStatus.SUCCEEDED:
                self.status(goal, MotionStatus.ABORTED, f"segment {i} to {label}: {result.message}", i, len(wps))
                return
            q = q1
            i += 1
            retries = 0
        self.status(goal, MotionStatus.SUCCEEDED, f"{len(wps)} segment(s) done", len(wps), len(wps))

    def follow(self, traj: JointTrajectory, timeout_s: float) -> TrajectoryStatus | None:
        """Send `traj` as a goal to the controller and wait for its result; None when the goal stops
        (e-stop, a peer lost, the planner stopping: the goal is canceled) or no result came."""
        return self.follower.follow(traj, timeout_s,
                                    lambda: self.stop.is_set() or bool(self.abort_reason) or bool(self.peer_lost))

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                goal = self.goals.get(timeout=0.2)
            except queue.Empty:
                continue
            self.current = goal.goal_id
            try:
                if isinstance(goal, WallGoal):
                    self.wall.execute(goal)
                else:
                    self.execute(goal)
            finally:
                if self.current == goal.goal_id:   # it ended without a final status (an error)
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
