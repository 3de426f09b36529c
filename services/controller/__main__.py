"""controller: computed-torque, PD, adaptive or a user's control of the arm, following the planner's trajectories.

Reads  joint_states (from the sim or the servo bridge), planner/trajectory, estop.
Writes controller/command (one per joint state), controller/state (every `controller.state_every`
steps), controller/status (on each change: EXECUTING, SUCCEEDED, ABORTED, REJECTED), diagnostics.
A trajectory SUCCEEDS once, after its last point, every position and velocity error has stayed
within `controller.settle_tolerance_rad` and `settle_velocity_rad_s` for `settle_dwell_s`; it is
ABORTED if that has not happened `settle_timeout_s` after the end.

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

from services.controller.core import JointController, TrajectoryError
from shared import nodes, service, topics
from shared.bus import Bus
from shared.config import Config
from shared.messages import (DiagnosticArray, DiagnosticStatus, EStop, Header, JointState, JointTrajectory,
                             KeyValue, TrajectoryStatus)
from shared.robot import RobotModel

log = logging.getLogger("mason.controller")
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
        self.realtime = cfg.run.time_mode == "realtime"
        self.abort_after_silence_s = cfg.controller.abort_after_silence_s

        self.bad_states = 0
        bus.subscribe(topics.TRAJECTORY, self.on_trajectory)
        bus.subscribe(topics.JOINT_STATES, self.on_state)
        bus.subscribe(topics.ESTOP, self.on_estop)
        bus.watch_services(self.on_service)

    def _abort(self, reason: str) -> None:
        status = self.ctl.abort(reason)
        if status is not None:
            if self.latest is not None:
                status.header = Header(self.latest.header.stamp)
            self.pub_status.put(status)
            log.warning("trajectory aborted: %s", reason)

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
                self._abort(f"joint states stopped for {silence * 1e3:.0f} ms")
            self.latest = js
            self.states_seen += 1
            if js.header.stamp.ns == self.answered_ns:
                # The sim repeats a state it is still waiting on: repeat the answer.
                if self.last_cmd_bytes:
                    self.pub_cmd.put_bytes(self.last_cmd_bytes)
                return
            self._answer(js)

    def on_trajectory(self, traj: JointTrajectory) -> None:
        with self.lock:
            if self.ctl.knows(traj):
                return
            rejected = self.ctl.submit(traj)
            if rejected is not None:
                self.bus.drop(topics.TRAJECTORY, TrajectoryError(rejected.message))
                self.pub_status.put(rejected)
                return
            log.info("trajectory accepted: %d points", len(traj.points))
            if self.latest is not None and self.latest.header.stamp.ns != self.answered_ns:
                self._answer(self.latest)   # lockstep: the sim is waiting on this state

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
        if out.status is not None:
            self.pub_status.put(out.status)
            level = logging.INFO if out.status.state != TrajectoryStatus.ABORTED else logging.WARNING
            log.log(level, "trajectory %s: %s", ("idle", "executing", "succeeded", "aborted", "rejected")[out.status.state],
                    out.status.message)

    def diagnostics(self) -> None:
        with self.lock:
            values = {"law": self.ctl.law, "steps": str(self.ctl.steps), "states_seen": str(self.states_seen),
                      "saturated_steps": str(self.ctl.saturated_steps), "bad_states": str(self.bad_states),
                      "state_gaps": str(self.ctl.gaps),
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
    while not stop.wait(1.0):
        shell.diagnostics()
    # Let the in-flight callback finish before the session closes.
    with shell.lock:
        time.sleep(0)


def main(argv: list[str] | None = None) -> int:
    return service.main("controller", __doc__ or "", READS, WRITES, run, argv, on_loop=True)


if __name__ == "__main__":
    raise SystemExit(main())
