"""base: the mobile base's drive on the bus, as the real robot's turtlebot3_node.

Reads  cmd_vel (geometry_msgs/Twist: linear.x m/s, angular.z rad/s), estop, base/wheel_states (the
       wheels' encoders, from the sim or a real OpenCR board).
Writes base/wheel_command (wheel speed targets, rad/s, for the XM430s' velocity loops), odom
       (nav_msgs/Odometry, odom -> base_footprint, turtlebot3_node's fixed covariance), tf (the same
       transform), diagnostics.
The drive (services/base/core.py) steps on every wheel state, in the sim's time. A twist that is not
finite is refused and counted. No /cmd_vel for base.cmd_timeout_s: the base ramps to rest (logged
once per episode); an engaged e-stop brakes at the deceleration limit and holds until reset. On the
way out the wheels get a zero target (docs/mobile.md, The base on the bus).
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import threading
import time

import numpy as np

from services.base.core import (
    POSE_COVARIANCE_DIAGONAL,
    TWIST_COVARIANCE_DIAGONAL,
    DiffDrive,
    DriveError,
    Odometry,
    covariance,
    twist_of,
)
from shared import nodes, service, topics
from shared.bus import Bus
from shared.config import Config
from shared.messages import (
    DiagnosticArray,
    DiagnosticStatus,
    EStop,
    Header,
    JointState,
    KeyValue,
    Point,
    Pose,
    PoseWithCovariance,
    Quaternion,
    TFMessage,
    Time,
    Transform,
    TransformStamped,
    Twist,
    TwistWithCovariance,
    Vector3,
)
from shared.messages import Odometry as OdometryMsg
from shared.mobile_scene import WHEEL_JOINTS

log = logging.getLogger("mason.base")
READS = nodes.BASE.subscribes
WRITES = nodes.BASE.publishes
ODOM_FRAME, BASE_FRAME = "odom", "base_footprint"
ODOM_EVERY = 2            # /odom and /tf on every second wheel state: 50 Hz from the sim's 100 Hz
WHEELS_STALE_S = 1.0      # no wheel state for this long (wall clock): diagnostics say the wheels are silent


# turtlebot3_node's fixed covariances, made once: every /odom shares them and nothing writes them
POSE_COVARIANCE = covariance(POSE_COVARIANCE_DIAGONAL)
TWIST_COVARIANCE = covariance(TWIST_COVARIANCE_DIAGONAL)
POSE_COVARIANCE.flags.writeable = TWIST_COVARIANCE.flags.writeable = False


def odometry_message(o: Odometry, stamp: Time) -> OdometryMsg:
    """turtlebot3_node's /odom: the pose in odom, the twist in base_footprint."""
    return OdometryMsg(Header(stamp, ODOM_FRAME), BASE_FRAME,
                       PoseWithCovariance(Pose(Point(o.x_m, o.y_m, 0.0), Quaternion.about_z(o.theta_rad)),
                                          POSE_COVARIANCE),
                       TwistWithCovariance(Twist(Vector3(o.v_m_s, 0.0, 0.0), Vector3(0.0, 0.0, o.omega_rad_s)),
                                           TWIST_COVARIANCE))


def odom_transform(o: Odometry, stamp: Time) -> TFMessage:
    """odom -> base_footprint, the transform turtlebot3_node broadcasts with its odometry."""
    q = Quaternion.about_z(o.theta_rad)
    return TFMessage([TransformStamped(Header(stamp, ODOM_FRAME), BASE_FRAME,
                                       Transform(Vector3(o.x_m, o.y_m, 0.0), q))])


def wheel_command(targets_rad_s: np.ndarray, stamp: Time) -> JointState:
    return JointState(Header(stamp), list(WHEEL_JOINTS), np.zeros(0), np.asarray(targets_rad_s, dtype=float),
                      np.zeros(0))


class BaseShell:
    def __init__(self, cfg: Config, bus: Bus):
        self.bus = bus
        self.drive = DiffDrive(cmd_timeout_s=cfg.base.cmd_timeout_s)
        self.lock = threading.Lock()
        self.now = Time()                  # the latest wheel state's stamp: the drive's clock
        self.clocked = False
        self.wheel_states = 0
        self.cmd_received = 0
        self.cmd_rejected = 0
        self.watchdog_trips = 0
        self._tripped = False
        self._last_wheels_mono: float | None = None
        self._stopped = False   # set on the way out: from then on every wheel target is zero
        self._early: tuple[float, float] | None = None   # a /cmd_vel that came before the sim's time
        self.pub_command = bus.loop_publisher(topics.WHEEL_COMMAND)
        self.pub_odom = bus.publisher(topics.ODOM)
        self.pub_tf = bus.publisher(topics.TF)
        self.pub_diag = bus.publisher(topics.DIAGNOSTICS)
        bus.subscribe(topics.WHEEL_STATES, self.on_wheels)
        bus.subscribe(topics.CMD_VEL, self.on_cmd_vel)
        bus.subscribe(topics.ESTOP, self.on_estop)

    def on_cmd_vel(self, msg: Twist) -> None:
        try:
            v, w = twist_of((msg.linear.x, msg.linear.y, msg.linear.z), (msg.angular.x, msg.angular.y, msg.angular.z))
        except DriveError:
            with self.lock:
                self.cmd_rejected += 1
            raise   # a ValueError: the bus counts it by kind and says so once
        with self.lock:
            self.cmd_received += 1
            if not self.clocked:   # no sim time yet: stamped 0 it would look stale at the first wheel state
                self._early = (v, w)
                return
            self.drive.command(self.now.ns * 1e-9, v, w)

    def on_estop(self, msg: EStop) -> None:
        with self.lock:
            if msg.engaged and not self.drive.estopped:
                log.warning("E-STOP engaged by %s: %s; braking to rest and holding", msg.source or "?", msg.reason)
                self.drive.estop()
            elif not msg.engaged and self.drive.estopped:
                log.info("e-stop reset by %s; /cmd_vel is followed again", msg.source or "?")
                self.drive.release()

    def on_wheels(self, msg: JointState) -> None:
        if list(msg.name) != list(WHEEL_JOINTS) or len(msg.position) != 2:
            raise ValueError(f"wheel states must name {list(WHEEL_JOINTS)} with 2 positions, not {msg.name}")
        with self.lock:
            if self.clocked and msg.header.stamp.ns < self.now.ns:
                return   # a repeat from a sim that started over, or out of order: the drive's time only goes on
            self.now, self.clocked = msg.header.stamp, True
            if self._early is not None:   # followed from the first wheel state on, as if it came then
                self.drive.command(self.now.ns * 1e-9, *self._early)
                self._early = None
            targets = self.drive.update(self.now.ns * 1e-9, np.asarray(msg.position, dtype=float))
            if self._stopped:   # a state that came in while the service stops must not turn the wheels again
                targets = np.zeros(2)
            self.wheel_states += 1
            self._last_wheels_mono = time.monotonic()
            if self.drive.watchdog_tripped and not self._tripped:
                self.watchdog_trips += 1
                log.warning("no /cmd_vel for %.2f s: ramping the base to rest", self.drive.cmd_timeout_s)
            self._tripped = self.drive.watchdog_tripped
            odom = None
            if self.wheel_states % ODOM_EVERY == 0:
                odom = dataclasses.replace(self.drive.odometry)
            stamp = self.now
        self.pub_command.put(wheel_command(targets, stamp))
        if odom is not None:
            self.pub_odom.put(odometry_message(odom, stamp))
            self.pub_tf.put(odom_transform(odom, stamp))

    def stop_wheels(self) -> None:
        """Torque off, as far as the base can: both wheels' targets to zero, now and for any state after."""
        with self.lock:
            self._stopped = True
            stamp = self.now
        self.pub_command.put(wheel_command(np.zeros(2), stamp))

    def diagnostics(self) -> None:
        with self.lock:
            d, o = self.drive, self.drive.odometry
            silent = self._last_wheels_mono is None or time.monotonic() - self._last_wheels_mono > WHEELS_STALE_S
            values = {"cmd_vel_received": str(self.cmd_received), "cmd_vel_rejected": str(self.cmd_rejected),
                      "watchdog": "tripped" if d.watchdog_tripped else "ok",
                      "watchdog_trips": str(self.watchdog_trips), "wheel_states": str(self.wheel_states),
                      "last_cmd_vel_s": "none" if d.last_command_s is None else f"{d.last_command_s:.3f}",
                      "estop": "engaged" if d.estopped else "off",
                      "odom_x_m": f"{o.x_m:.4f}", "odom_y_m": f"{o.y_m:.4f}", "odom_theta_rad": f"{o.theta_rad:.4f}",
                      "setpoint_m_s": f"{d.setpoint[0]:.4f}", "setpoint_rad_s": f"{d.setpoint[1]:.4f}",
                      "messages_dropped": str(sum(self.bus.dropped.values()))}
            values |= {f"dropped {k}": str(v) for k, v in self.bus.dropped.items()}
            level, state = DiagnosticStatus.OK, "running"
            if d.estopped:
                level, state = DiagnosticStatus.ERROR, "e-stop: braking and holding"
            elif silent:
                level, state = DiagnosticStatus.WARN, "no wheel states: the base is not driven"
            elif d.watchdog_tripped:
                level, state = DiagnosticStatus.WARN, f"no /cmd_vel for {d.cmd_timeout_s:g} s: at rest"
            elif self.cmd_rejected:
                level = DiagnosticStatus.WARN
            stamp = self.now
        self.pub_diag.put(DiagnosticArray(Header(stamp), [DiagnosticStatus(
            level, "base", state, "turtlebot3_waffle", [KeyValue(k, v) for k, v in values.items()])]))


def run(cfg: Config, bus: Bus, stop: threading.Event) -> None:
    if not cfg.base.enabled:
        raise ValueError(f"{cfg.path or 'the configuration'} has no [base] (base.urdf): no base to drive")
    shell = BaseShell(cfg, bus)
    try:
        service.ready(bus, log, "wheels %s, /cmd_vel timeout %.2f s", list(WHEEL_JOINTS), cfg.base.cmd_timeout_s)
        while not stop.wait(1.0):
            shell.diagnostics()
    finally:
        shell.stop_wheels()
        log.info("wheels stopped; odometry at x %.3f m, y %.3f m, theta %.3f rad", shell.drive.odometry.x_m,
                 shell.drive.odometry.y_m, shell.drive.odometry.theta_rad)


def main(argv: list[str] | None = None) -> int:
    return service.main("base", (__doc__ or "").splitlines()[0], READS, WRITES, run, argv)


if __name__ == "__main__":
    sys.exit(main())
