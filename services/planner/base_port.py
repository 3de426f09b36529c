"""The station runner's base port over the planner's bus: /cmd_vel out, /odom and /scan in, the
base service's liveliness watched (services/planner/mobile_wall.py says what the runner does).
The drive's clock is the odometry's stamps (simulated time in a sim), so the runner's timeouts
and settling hold in lockstep and real time alike."""

from __future__ import annotations

import threading
import time

import numpy as np

from services.planner.mobile_wall import BaseLost, Pose2
from shared import topics
from shared.bus import Bus
from shared.messages import (
    Header,
    LaserScan,
    Odometry,
    Point,
    Pose,
    PoseWithCovariance,
    Quaternion,
    Time,
    Twist,
    Vector3,
)
from shared.site import Scan

CONTROL_PERIOD_S = 0.01     # how often the drive sends a twist (the base's own control rate)
ODOM_WAIT_S = 1.0           # no odometry for this long: the base is not answering
SCAN_WAIT_S = 2.0           # no scan for this long (ten LDS-01 turns): the scanner is not answering


def scan_of(msg: LaserScan) -> Scan:
    return Scan(np.asarray(msg.ranges, float), msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max,
                msg.scan_time, msg.time_increment)


def pose_of(msg: Odometry) -> Pose2:
    p = msg.pose.pose
    return p.position.x, p.position.y, p.orientation.yaw_rad


class BusBasePort:
    """`BasePort` (services/planner/mobile_wall.py) over the bus."""

    def __init__(self, bus: Bus, stop: threading.Event, alive: set[str]):
        self.bus, self.stop_event, self.alive = bus, stop, alive
        self.pub = bus.publisher(topics.CMD_VEL)
        self.odometry = bus.latest(topics.ODOM)
        self.scan_in = bus.latest(topics.SCAN)
        self.pub_fix = bus.publisher(topics.LOCALISATION)

    def _next_odom(self, seen: int) -> Odometry:
        """The first odometry after count `seen`; BaseLost when none comes or the base has left."""
        msg, _ = self.odometry.wait_newer(seen, ODOM_WAIT_S)
        if msg is None or "base" not in self.alive:
            raise BaseLost(self.lost() or f"no odometry on /odom for {ODOM_WAIT_S:.0f} s: is the base running?")
        return msg

    def _last_odom(self) -> Odometry:
        msg = self.odometry.value
        return msg if msg is not None else self._next_odom(0)

    def lost(self) -> str:
        return "" if "base" in self.alive else "the base left the bus"

    def drive(self, v_m_s: float, omega_rad_s: float) -> None:
        self.pub.put(Twist(Vector3(v_m_s, 0.0, 0.0), Vector3(0.0, 0.0, omega_rad_s)))
        seen = self.odometry.count
        t_end = time.monotonic() + CONTROL_PERIOD_S
        self._next_odom(seen)   # the twist had one of the base's periods to act
        left = t_end - time.monotonic()
        if left > 0:
            time.sleep(left)

    def odom(self) -> Pose2:
        return pose_of(self._last_odom())

    def time_s(self) -> float:
        return float(self._last_odom().header.stamp.ns * 1e-9)

    def latest_scan(self) -> tuple[int, Scan | None]:
        msg = self.scan_in.value
        return self.scan_in.count, scan_of(msg) if msg is not None else None

    def scans(self, n: int) -> list[Scan]:
        out: list[Scan] = []
        seen = self.scan_in.count
        while len(out) < n:
            self.pub.put(Twist())   # standing: keep the base's watchdog fed with a zero twist
            msg, seen_now = self.scan_in.wait_newer(seen, SCAN_WAIT_S)
            if msg is None:
                raise BaseLost(self.lost() or f"no scan on /scan for {SCAN_WAIT_S:.0f} s: is the sim's LDS-01 running?")
            seen = seen_now
            out.append(scan_of(msg))
        return out

    def stop(self) -> None:
        self.pub.put(Twist())

    def fixed(self, pose: Pose2, covariance: np.ndarray) -> None:
        cov = np.zeros((6, 6))
        cov[np.ix_([0, 1, 5], [0, 1, 5])] = covariance
        stamp = Time.from_ns(round(self.time_s() * 1e9))
        self.pub_fix.put(Odometry(Header(stamp, "site"), "base_footprint", PoseWithCovariance(
            Pose(Point(pose[0], pose[1], 0.0), Quaternion.about_z(pose[2])), cov.reshape(36))))
