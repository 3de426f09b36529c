"""sim: the arm in MuJoCo at 1 kHz, speaking exactly what the servo bridge speaks.

Reads controller/command and estop; writes joint_states every physics step, clock, diagnostics and,
in a wall scene, sim/bricks and sim/arm_contacts (for metrics and views only). In lockstep it steps
when the command for the last state arrives; in real time it is paced by the clock and holds
position on stale commands (README: Time). On an engaged e-stop or stale commands it holds the
arm where it was, within the effort limits, and diagnostics say why.
With a [base] in the launch file the arm stands on the Waffle (services/sim/mobile.py) and the sim
plays its OpenCR board and XM430s: it reads base/wheel_command (wheel speed targets) and writes
base/wheel_states, scan (the LDS-01, 5 Hz) and sim/base_pose (ground truth); wheel targets older
than the wheel timeout stop the wheels (docs/mobile.md, The base on the bus).
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np

from services.sim.core import CommandError, Simulator
from services.sim.mobile import MobileSim
from services.sim.perturb import Perturbation
from shared import nodes, service, topics
from shared.bus import Bus, Latest
from shared.config import Config
from shared.messages import (
    Clock,
    DiagnosticArray,
    DiagnosticStatus,
    EStop,
    Header,
    JointCommand,
    JointState,
    KeyValue,
    LaserScan,
    Odometry,
    Point,
    Pose,
    PoseWithCovariance,
    Quaternion,
    Time,
    Twist,
    TwistWithCovariance,
    Vector3,
)
from shared.mobile_scene import WHEEL_JOINTS
from shared.scene import Payload
from shared.timing import LoopStats
from shared.wall import WallSpec, load_spec

log = logging.getLogger("mason.sim")
READS = nodes.SIM.subscribes
WRITES = nodes.SIM.publishes
REPUBLISH_S = 0.1   # lockstep: while waiting, repeat the state so late joiners see it
WHEEL_STATE_PERIOD_S = 0.01   # base/wheel_states at 100 Hz, the base's control rate
BASE_TRUTH_PERIOD_S = 0.02    # sim/base_pose at 50 Hz
SCAN_PERIOD_S = 0.2           # the LDS-01 turns at 300 rpm: a scan every 0.2 s


def wheel_targets_of(msg: JointState) -> np.ndarray:
    """The (left, right) speed targets of a base/wheel_command, checked: both wheels named once,
    finite velocities; ValueError otherwise."""
    if len(msg.velocity) != len(msg.name) or len(set(msg.name)) != len(msg.name):
        raise ValueError(f"wheel command names {msg.name} with {len(msg.velocity)} velocities")
    missing = [n for n in WHEEL_JOINTS if n not in msg.name]
    if missing:
        raise ValueError(f"wheel command lacks {missing}")
    v = np.array([msg.velocity[msg.name.index(n)] for n in WHEEL_JOINTS], dtype=float)
    if not np.isfinite(v).all():
        raise ValueError(f"wheel command velocities {v.tolist()} are not finite")
    return v


def laser_scan(sim: MobileSim, stamp: Time) -> LaserScan:
    """The LDS-01's scan as sensor_msgs/LaserScan in base_scan."""
    s = sim.scan()
    n = len(s.ranges_m)
    return LaserScan(Header(stamp, "base_scan"), s.angle_min_rad, s.angle_min_rad + s.angle_increment_rad * (n - 1),
                     s.angle_increment_rad, s.time_increment_s, s.scan_time_s, s.range_min_m, s.range_max_m,
                     s.ranges_m.astype(np.float32), np.zeros(0, np.float32))


def base_truth(sim: MobileSim, stamp: Time) -> Odometry:
    """Ground truth of base_footprint in the world frame, as nav_msgs/Odometry (no covariance: exact)."""
    x, y, yaw = sim.base_pose()
    v, w = sim.base_twist()
    pose = Pose(Point(x, y, 0.0), Quaternion.about_z(yaw))
    return Odometry(Header(stamp, "world"), "base_footprint", PoseWithCovariance(pose, np.zeros(36)),
                    TwistWithCovariance(Twist(Vector3(v, 0.0, 0.0), Vector3(0.0, 0.0, w)), np.zeros(36)))


def make_sim(cfg: Config, wall: WallSpec | None = None, perturbation: Perturbation | None = None) -> Simulator:
    """The sim a launch file describes; `wall` in place of the file's sim.wall, `perturbation` to make
    its arm unlike the controller's model (tools/robustness.py)."""
    s = cfg.sim
    if cfg.base.enabled:
        if s.payload_kg > 0 or perturbation is not None:
            raise ValueError("the mobile scene ([base]) takes no payload or perturbation yet; leave sim.payload_kg unset")
        if wall is None and s.wall:
            wall = load_spec(s.wall)
        return MobileSim.from_config(cfg, wall, base_start(wall) if wall is not None else (0.0, 0.0, 0.0))
    if wall is None and s.wall:
        wall = load_spec(s.wall)
    payload = None
    if s.payload_kg > 0:
        x, y, z = s.payload_com_m      # the config checks it is [x, y, z]
        payload = Payload(cfg.robot.tool_frame, s.payload_kg, (x, y, z))
    return Simulator(cfg.robot.urdf_path, physics_dt_s=s.physics_dt_s, table=s.table,
                     servo_compliance_rad=s.servo_compliance_rad, servo_compliance_m=s.servo_compliance_m,
                     servo_damping=s.servo_damping, initial_position=cfg.robot.initial_position,
                     armature=cfg.robot.armature, wall=wall,
                     payload=payload, perturbation=perturbation)


def base_start(wall: WallSpec) -> tuple[float, float, float]:
    """Where a wall's site puts the base down (x m, y m, yaw rad); ValueError without one."""
    if wall.site is None or not wall.site.base_start:
        raise ValueError(f"{wall.path or 'the wall spec'}: the mobile scene needs the wall's [site] with base_start "
                         f"(where the base is put down)")
    x, y, heading_deg = wall.site.base_start
    return x, y, math.radians(heading_deg)


class SimShell:
    def __init__(self, cfg: Config, bus: Bus, stop: threading.Event):
        self.cfg, self.bus, self.stop = cfg, bus, stop
        self.sim = make_sim(cfg)
        # real time does not wait for the bus; lockstep does, which is what keeps it lossless
        loop_pub = bus.loop_publisher if cfg.run.time_mode == "realtime" else bus.publisher
        self.pub_state = loop_pub(topics.JOINT_STATES)
        self.pub_clock = loop_pub(topics.CLOCK)
        self.pub_diag = bus.publisher(topics.DIAGNOSTICS)
        self.commands: Latest[JointCommand] = Latest()
        # commands that arrived and passed the checks, lockstep or not (diagnostics: commands_received)
        self.commands_received = 0
        self.lockstep = cfg.run.time_mode == "lockstep"
        self._step_lock = threading.Lock()    # lockstep: one step at a time, whichever thread runs it
        self._last_step_mono = time.monotonic()
        # checked on arrival: a malformed command never reaches the physics
        bus.subscribe(topics.COMMAND, self.on_command)
        self.estop: EStop | None = None        # the engaging message while latched
        self.controller_alive = False
        bus.subscribe(topics.ESTOP, self.on_estop)
        bus.watch_services(self.on_service)
        self.clock_every = max(1, round(cfg.sim.clock_period_s / cfg.sim.physics_dt_s))
        self.rejected = 0
        self.holds = 0
        self.old_commands = 0   # realtime: commands answering states older than the command timeout
        self.loop_stats: LoopStats | None = None   # realtime only: latency and tick timing
        self._last_diag = 0.0
        # a wall scene: ground truth on its own topics
        self.pub_bricks = loop_pub(topics.BRICKS) if self.sim.bricks is not None else None
        self.pub_contacts = loop_pub(topics.ARM_CONTACTS) if self.sim.bricks is not None else None
        self.bricks_every = max(1, round(cfg.sim.bricks_period_s / cfg.sim.physics_dt_s))
        self.contacts_every = max(1, round(1.0 / cfg.sim.physics_dt_s))
        self._contacts_sent = (-1, -1)
        # the mobile base: the OpenCR's side of the wheels and the LDS-01
        self.mobile = self.sim if isinstance(self.sim, MobileSim) else None
        self.wheel_commands = 0
        self.wheel_rejected = 0
        if self.mobile is not None:
            self.pub_wheels = loop_pub(topics.WHEEL_STATES)
            self.pub_scan = bus.publisher(topics.SCAN)
            self.pub_truth = bus.publisher(topics.BASE_TRUTH)
            dt = cfg.sim.physics_dt_s
            self.wheels_every = max(1, round(WHEEL_STATE_PERIOD_S / dt))
            self.truth_every = max(1, round(BASE_TRUTH_PERIOD_S / dt))
            self.scan_every = max(1, round(SCAN_PERIOD_S / dt))
            bus.subscribe(topics.WHEEL_COMMAND, self.on_wheel_command)

    def on_command(self, cmd: JointCommand) -> None:
        self.sim.check(cmd)
        self.commands_received += 1
        if not self.lockstep:
            self.commands.put(cmd)
            return
        # Lockstep steps on the bus thread that delivered the answer, as the controller computes on
        # the one that delivered the state: no hand-over to another thread on the loop's path.
        with self._step_lock:
            if cmd.header.stamp.ns != self.sim.time_ns or self.stop.is_set():
                return   # a repeat of an answer already used, or one for a state not yet sent
            if not self.apply(cmd):
                self.sim.hold()
            self.sim.step()
            self.publish_state()
            self._last_step_mono = time.monotonic()

    def on_wheel_command(self, msg: JointState) -> None:
        """Goal Velocity for both XM430s; a malformed command is counted and leaves the last one in force."""
        if self.mobile is None:
            return
        try:
            targets = wheel_targets_of(msg)
        except ValueError:
            self.wheel_rejected += 1
            raise   # the bus counts it by kind and says so once
        self.mobile.command_wheels(targets)
        self.wheel_commands += 1

    def on_estop(self, msg: EStop) -> None:
        if msg.engaged and self.estop is None:
            log.warning("E-STOP engaged by %s: %s; holding position", msg.source or "?", msg.reason)
            self.estop = msg
        elif not msg.engaged and self.estop is not None:
            log.info("e-stop reset by %s", msg.source or "?")
            self.estop = None

    def on_service(self, name: str, alive: bool) -> None:
        if name == "controller" and alive != self.controller_alive:
            self.controller_alive = alive
            if alive:
                log.info("controller is on the bus")
            else:
                log.warning("controller left the bus: holding position")

    def publish_state(self) -> None:
        self.pub_state.put(self.sim.state())
        if self.sim.step_count % self.clock_every == 0:
            self.pub_clock.put(Clock(Time.from_ns(self.sim.time_ns)))
        bricks = self.sim.bricks
        if bricks is not None and self.pub_bricks is not None and self.pub_contacts is not None:
            k = self.sim.step_count
            if k % self.bricks_every == 0:
                self.pub_bricks.put(bricks.poses(self.sim.time_ns))
            counts = (bricks.contacts.events, bricks.contacts.steps)
            if counts[0] != self._contacts_sent[0] or k % self.contacts_every == 0:
                self.pub_contacts.put(bricks.contact_report(self.sim.time_ns))
                self._contacts_sent = counts
        if self.mobile is not None:
            self.publish_base(self.mobile)

    def publish_base(self, sim: MobileSim) -> None:
        k = sim.step_count
        stamp = Time.from_ns(sim.time_ns)
        if k % self.wheels_every == 0:
            # the properties index (a fresh copy each); the effort is replaced, not changed, every step
            self.pub_wheels.put(JointState(Header(stamp), list(WHEEL_JOINTS), sim.wheel_position_rad,
                                           sim.wheel_velocity_rad_s, sim.wheel_effort_nm))
        if k % self.truth_every == 0:
            self.pub_truth.put(base_truth(sim, stamp))
        if k % self.scan_every == 0:
            self.pub_scan.put(laser_scan(sim, stamp))

    def apply(self, cmd: JointCommand) -> bool:
        """Apply a command unless in a safe state; False means the sim holds instead."""
        if self.estop is not None:
            self.sim.hold()
            self.holds += 1
            return False
        try:
            self.sim.apply(cmd)
            return True
        except CommandError as exc:
            self.rejected += 1
            self.holds += 1
            log.warning("command rejected: %s", exc)
            return False

    def diagnostics(self, mode: str) -> None:
        now = time.monotonic()
        if now - self._last_diag < 1.0:
            return
        self._last_diag = now
        # commands_received: every command that reached the sim and passed its checks (the ones that
        # failed them are in "dropped controller/command: ..."), so a test can tell a command the bus
        # never delivered (secure mode: a publisher without the right) from one the sim refused
        values = {"sim_time_s": f"{self.sim.time_ns * 1e-9:.3f}", "steps": str(self.sim.step_count),
                  "commands_received": str(self.commands_received),
                  "commands_rejected": str(self.rejected), "hold_steps": str(self.holds),
                  "commands_too_old": str(self.old_commands),
                  "messages_dropped": str(sum(self.bus.dropped.values())), "time_mode": mode,
                  "messages_unsent": str(sum(self.bus.unsent().values()))}
        values |= {f"dropped {k}": str(v) for k, v in self.bus.dropped.items()}
        values |= {f"unsent {k}": str(v) for k, v in self.bus.unsent().items()}
        if self.loop_stats is not None:
            values |= {k: f"{v:.6g}" for k, v in self.loop_stats.summary().items()}
        if self.sim.bricks is not None:
            c = self.sim.bricks.contacts
            values |= {"arm_contacts": str(c.events), "arm_contact_steps": str(c.steps),
                       "bricks_dispensed": str(sum(d.dispensed for d in self.sim.bricks.dispensers))}
        if self.mobile is not None:
            values |= {"wheel_commands": str(self.wheel_commands), "wheel_commands_rejected": str(self.wheel_rejected),
                       "wheel_watchdog_trips": str(self.mobile.wheel_watchdog_trips)}
        values["estop"] = "engaged" if self.estop is not None else "off"
        values["controller"] = "alive" if self.controller_alive else "absent"
        level = DiagnosticStatus.WARN if self.rejected or self.bus.dropped else DiagnosticStatus.OK
        state = "running"
        if self.estop is not None:
            level, state = DiagnosticStatus.ERROR, f"e-stop ({self.estop.reason}): holding"
        elif not self.controller_alive:
            level, state = DiagnosticStatus.WARN, "no controller: holding"
        self.pub_diag.put(DiagnosticArray(Header(Time.from_ns(self.sim.time_ns)), [DiagnosticStatus(
            level, "sim", state, "mujoco", [KeyValue(k, v) for k, v in values.items()])]))

    def report(self, mode: str) -> None:
        while not self.stop.wait(0.2):
            self.diagnostics(mode)

    def run_lockstep(self) -> None:
        """Steps happen in on_command; this thread repeats the state the sim waits on while no answer
        comes (so late joiners see it) and publishes diagnostics."""
        log.info("lockstep: waiting for the controller's first command")
        with self._step_lock:
            self.publish_state()
        warned_at = -1
        while not self.stop.wait(REPUBLISH_S):
            with self._step_lock:
                waiting_s = time.monotonic() - self._last_step_mono
                if waiting_s >= REPUBLISH_S:
                    self.pub_state.put(self.sim.state())
                    if waiting_s > self.cfg.sim.lockstep_warn_s and warned_at != self.sim.time_ns:
                        log.info("no command for t = %.3f s yet; simulated time stands still", self.sim.time_ns * 1e-9)
                        warned_at = self.sim.time_ns
            self.diagnostics("lockstep")

    def run_realtime(self) -> None:
        dt = self.cfg.sim.physics_dt_s
        timeout = self.cfg.sim.command_timeout_s
        timeout_ns = int(timeout * 1e9)
        next_tick = time.perf_counter()
        applied_count = 0
        last_cmd_mono = -1e9
        stale, followed = True, False
        stats = self.loop_stats = LoopStats(dt)
        while not self.stop.is_set():
            cmd, count = self.commands.value, self.commands.count
            now = time.perf_counter()
            stats.tick(next_tick, now)
            if count != applied_count and cmd is not None:
                applied_count = count
                stats.answered(cmd.header.stamp.ns, self.commands.received_s)
                if self.sim.time_ns - cmd.header.stamp.ns > timeout_ns:
                    self.old_commands += 1   # it answers a state long gone (a link that was cut)
                elif self.apply(cmd):
                    last_cmd_mono = now
            if self.estop is not None:
                self.sim.hold()    # every tick, not just when a command comes: within one period
                self.holds += 1
            elif now - last_cmd_mono > timeout:
                if not stale:
                    log.warning("commands stale (> %.0f ms): holding position", timeout * 1e3)
                stale = True
                self.sim.hold()
                self.holds += 1
            elif stale:
                log.info("commands fresh: following the controller")
                stale = False
                if not followed:
                    # tick timing counts from the first command on: start-up (models loading, peers
                    # discovering each other) is not the loop's steady state
                    followed = True
                    stats = self.loop_stats = LoopStats(dt)
            self.sim.step()
            self.publish_state()
            stats.sent(self.sim.time_ns, time.perf_counter())
            next_tick += dt
            delay = next_tick - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:   # fell far behind (suspended?): do not try to catch up in a burst
                next_tick = time.perf_counter()


def run(cfg: Config, bus: Bus, stop: threading.Event) -> None:
    shell = SimShell(cfg, bus, stop)
    service.settle_heap()   # the physics model and the shell too
    service.ready(bus, log, "%d joints %s, dt %.1f ms", len(shell.sim.joint_names), shell.sim.joint_names,
                  cfg.sim.physics_dt_s * 1e3)
    if cfg.run.time_mode == "lockstep":
        shell.run_lockstep()
    else:
        # diagnostics from a thread of their own: building and sending them must not delay a tick
        reporter = threading.Thread(target=shell.report, args=("realtime",), name="sim-diagnostics", daemon=True)
        reporter.start()
        shell.run_realtime()
        reporter.join()
    log.info("stopping at t = %.3f s after %d steps", shell.sim.time_ns * 1e-9, shell.sim.step_count)
    if shell.loop_stats is not None:
        shell._last_diag = 0.0
        shell.diagnostics(cfg.run.time_mode)   # the final figures, for the recording


def main(argv: list[str] | None = None) -> int:
    return service.main("sim", __doc__ or "", READS, WRITES, run, argv, on_loop=True)


if __name__ == "__main__":
    raise SystemExit(main())
