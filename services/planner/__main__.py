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

These rules are the goal runner's (services/planner/runner.py, a pure core tested without a bus);
this shell admits goals, keeps the runner's signals from the bus's news and gives it its port
(BusPort: joint_states, the controller's action, the goal's own action channel).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from services.planner.base_port import BusBasePort
from services.planner.core import PROFILES
from services.planner.goals import FINAL_STATES, RECORDER_GONE, RECORDER_NEWS_S, GoalChannel, Job
from services.planner.limits import Limits, PlanningError
from services.planner.runner import ArmState, GoalRunner, Port, Signals, lost_peer, peers_back
from services.planner.wall_shell import WallShell
from shared import nodes, service, topics
from shared.bus import Bus
from shared.config import Config
from shared.follow import TrajectoryFollower
from shared.messages import (
    UUID,
    EStop,
    Header,
    JointState,
    JointTrajectory,
    MotionGoal,
    MotionStatus,
    MoveGoal,
    Time,
    TrajectoryStatus,
)
from shared.robot import RobotModel

log = logging.getLogger("mason.planner")
READS = nodes.PLANNER.subscribes
WRITES = nodes.PLANNER.publishes


class PlannerShell:
    """The planner on the bus: admits goals of both kinds, runs them one at a time on its worker
    through the goal runner, and keeps the runner's signals from the bus's news."""

    def __init__(self, cfg: Config, bus: Bus, stop: threading.Event, follower: TrajectoryFollower | None = None):
        self.cfg, self.bus, self.stop = cfg, bus, stop
        self.model = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
        p = cfg.planner
        self.limits = Limits.for_model(self.model, p.max_velocity, p.max_acceleration, p.max_jerk)
        self.runner = GoalRunner(self.model, self.limits, p, cfg.bus.wait_timeout_s)
        self.follower = follower or TrajectoryFollower(bus)   # the controller's FollowJointTrajectory action
        self.states = bus.newest(topics.JOINT_STATES)   # 1 kHz: read when needed, not per message
        self.jobs: queue.Queue[Job] = queue.Queue()
        self.pending: dict[str, Job] = {}   # checked and reserved, until the action server says accepted
        self.lock = threading.Lock()
        self.busy = threading.Event()
        self.current = ""          # the goal id the worker runs, until its final status is out
        self.estop = ""            # why goals are refused, empty when they are not
        self.signals = Signals()   # set from the bus threads; the running goal stops or pauses on them
        self.alive: set[str] = set()
        self.recorder_here = threading.Event()
        self.peers_lock = threading.Lock()
        self.move = GoalChannel(self, nodes.MOVE, topics.GOAL, topics.GOAL_STATUS, self.on_goal)
        bus.subscribe(topics.ESTOP, self.on_estop)
        bus.watch_services(self.on_service)
        # wall goals share this worker and its busy flag; a wall with a [site] also drives the base
        self.wall = WallShell(self, cfg, self.model, self.runner,
                              (lambda: BusBasePort(bus, stop, self.alive)) if cfg.base.enabled else None)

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
            self.signals.clear()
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
            start = self.position(js) if js is not None else (self.model.lower + self.model.upper) / 2
            self.runner.waypoints(goal, start)
        except PlanningError as exc:
            return str(exc)
        return self.reserve(Job(uuid, goal, self.move, self.execute))

    def on_cancel(self, uuid: UUID) -> None:
        if uuid.hex == self.current and not self.signals.cancel:
            self.signals.cancel = "canceled by request"
            log.info("goal %s: cancel requested", uuid.hex)

    def on_estop(self, msg: EStop) -> None:
        if msg.engaged and not self.estop:
            self.estop = f"e-stop engaged by {msg.source or '?'}: {msg.reason}"
            self.signals.abort = self.estop
        elif not msg.engaged:
            self.estop = ""

    def on_service(self, name: str, alive: bool) -> None:
        with self.peers_lock:
            (self.alive.add if alive else self.alive.discard)(name)
            if name == "recorder":
                (self.recorder_here.set if alive else self.recorder_here.clear)()
            lost = lost_peer(name, self.cfg.recorder.required)
            if not alive and lost and self.busy.is_set():
                self.signals.peer_lost = lost

    def peers_back(self) -> bool:
        with self.peers_lock:
            return peers_back(self.alive, self.cfg.recorder.required)

    def finishing(self, goal_id: str, state: int) -> None:
        """Free the worker before the running goal's final status goes out: a sender that answers a
        result with its next goal at once must find the planner free, not be told it is busy."""
        if state in FINAL_STATES and goal_id == self.current:
            self.current = ""
            self.busy.clear()

    # --- the arm ---
    def position(self, js: JointState) -> np.ndarray:
        return np.array([js.position[js.name.index(n)] for n in self.model.joint_names])

    def arm(self, js: JointState) -> ArmState:
        v = np.array([js.velocity[js.name.index(n)] for n in self.model.joint_names])
        return ArmState(self.position(js), v, js.header.stamp.ns)

    # --- Move goals ---
    def execute(self, job: Job, port: Port) -> None:
        goal: MoveGoal = job.goal
        self.move.pub_goal.put(MotionGoal(Header(self.now()), job.id, goal.profile, goal.joint_names, goal.waypoints,
                                          goal.named_sequence))
        self.runner.run_move(port, goal, job.id)

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                job = self.jobs.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                job.run(job, BusPort(self, job))
            except Exception as exc:   # a defect: the goal must still end, or its client waits for ever
                log.exception("goal %s failed", job.id)
                if self.current == job.id:
                    job.channel.publish(job.uuid, job.channel.record(job.id, MotionStatus.ABORTED,
                                                                     f"the planner failed: {exc!r}"))
            finally:
                if self.current == job.id:
                    self.current = ""
                    self.busy.clear()


class BusPort:
    """The goal runner's port for one goal, over the planner's bus: joint_states, the controller's
    FollowJointTrajectory action and the goal's own action channel."""

    def __init__(self, shell: PlannerShell, job: Job):
        self.shell, self.job = shell, job
        self.signals = shell.signals

    def clock_s(self) -> float:
        return time.monotonic()

    def sleep(self, dt_s: float) -> None:
        time.sleep(dt_s)

    def stopping(self) -> bool:
        return self.shell.stop.is_set()

    def arm_time_ns(self) -> int:
        js = self.shell.states.value
        return js.header.stamp.ns if js is not None else 0

    def latest(self) -> ArmState | None:
        js = self.shell.states.value
        return self.shell.arm(js) if js is not None else None

    def measure(self) -> ArmState:
        try:
            js = self.shell.bus.wait_for(self.shell.states, "joint states (is the sim or the servo bridge running?)",
                                         stop=self.shell.stop)
        except TimeoutError as exc:
            raise PlanningError(str(exc)) from None
        return self.shell.arm(js)

    def states_seen(self) -> int:
        return self.shell.states.count

    def wait_state(self, seen: int, timeout_s: float) -> bool:
        return self.shell.states.wait_newer(seen, timeout_s)[1] != seen

    def state_after(self, stamp_ns: int, timeout_s: float) -> ArmState | None:
        states = self.shell.states
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:   # the state the controller decided on, or a newer one
            js = states.value
            if js is not None and js.header.stamp.ns >= stamp_ns:
                return self.shell.arm(js)
            states.wait_newer(states.count, 0.05)
        return self.latest()

    def follow(self, traj: JointTrajectory, timeout_s: float,
               interrupted: Callable[[], bool]) -> TrajectoryStatus | None:
        return self.shell.follower.follow(traj, timeout_s, interrupted)

    def peers_back(self) -> bool:
        return self.shell.peers_back()

    def publish(self, state: int, message: str, **fields: Any) -> None:
        ch = self.job.channel
        ch.publish(self.job.uuid, ch.record(self.job.id, state, message, **fields))


def run(cfg: Config, bus: Bus, stop: threading.Event) -> None:
    shell = PlannerShell(cfg, bus, stop)
    service.ready(bus, log, "sequences %s", sorted(cfg.planner.sequences))
    shell.run()


def main(argv: list[str] | None = None) -> int:
    return service.main("planner", __doc__ or "", READS, WRITES, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
