"""The base's pure drive core: a twist command in, wheel speed targets and odometry out.

`DiffDrive` does what the Waffle's OpenCR firmware and turtlebot3_node do between /cmd_vel and
/odom: clamp the commanded twist to the Waffle's limits, ramp it by acceleration limits, turn it
into wheel speed targets, and integrate the wheel encoders into a pose. Each XM430 closes its own
velocity loop on the target (the motor's firmware; in the sim, services/sim/mobile.py). A watchdog
ramps a base whose commands stop to rest; an e-stop brakes at the deceleration limit and then holds
the wheels where they stopped. No bus, no clock: time is passed in with every call. See
docs/mobile.md for the figures and their sources.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# XM430-W210: 4096 counts per revolution (ROBOTIS e-Manual, Present Position, 0.088 deg a count);
# its velocity loop, on Present Velocity, is the motor's own (services/sim/mobile.py in the sim)
COUNTS_PER_REV = 4096
# XM430 Goal Velocity is written in units of 0.229 rev/min (ROBOTIS e-Manual, XM430 control table)
GOAL_VELOCITY_UNIT_RAD_S = 0.229 * 2.0 * math.pi / 60.0


class DriveError(ValueError):
    """A command the drive refuses; the previous command stays in force."""


def counts_of(angle_rad: float) -> int:
    """The encoder count of a wheel angle (multi-turn, the count at or below the angle)."""
    return math.floor(angle_rad / (2.0 * math.pi) * COUNTS_PER_REV)


def angle_of(counts: int) -> float:
    """The wheel angle (rad) of an encoder count."""
    return counts * 2.0 * math.pi / COUNTS_PER_REV


@dataclass(frozen=True)
class WheelGeometry:
    """turtlebot3_node's parameters for the Waffle (turtlebot3_bringup param/waffle.yaml)."""
    radius_m: float = 0.033
    separation_m: float = 0.287


@dataclass(frozen=True)
class DriveLimits:
    """Speed limits: ROBOTIS e-Manual, TurtleBot3 specifications (Waffle). Accelerations:
    turtlebot3_navigation2 param/humble/waffle.yaml, the local planner's acc_lim_x / decel_lim_x
    and acc_lim_theta / decel_lim_theta."""
    linear_m_s: float = 0.26
    angular_rad_s: float = 1.82
    linear_accel_m_s2: float = 2.5
    linear_decel_m_s2: float = 2.5
    angular_accel_rad_s2: float = 3.2
    angular_decel_rad_s2: float = 3.2


@dataclass
class Odometry:
    """The base's pose in the odometry frame and its twist, as turtlebot3_node publishes them."""
    x_m: float = 0.0
    y_m: float = 0.0
    theta_rad: float = 0.0
    v_m_s: float = 0.0
    omega_rad_s: float = 0.0


def ramp(current: float, target: float, accel: float, decel: float, dt_s: float) -> float:
    """`current` moved toward `target` by at most one step of the limits: `accel` while speeding
    up, `decel` while slowing down (toward zero, or through it)."""
    slowing = current * (target - current) < 0
    limit = (decel if slowing else accel) * dt_s
    return current + min(max(target - current, -limit), limit)


def wheel_speeds_rad_s(v_m_s: float, omega_rad_s: float, geometry: WheelGeometry) -> np.ndarray:
    """Left and right wheel speeds of a twist."""
    half = omega_rad_s * geometry.separation_m / 2.0
    return np.array([(v_m_s - half) / geometry.radius_m, (v_m_s + half) / geometry.radius_m])


@dataclass
class DiffDrive:
    """The drive: `command` a twist, `update` every control step with the wheels' encoder angles,
    send the wheel speed targets it returns to the motors; `odometry` is the integrated pose."""
    geometry: WheelGeometry = field(default_factory=WheelGeometry)
    limits: DriveLimits = field(default_factory=DriveLimits)
    hold_gain_per_s: float = 10.0    # e-stop hold: speed target per rad a wheel is off its stop angle
    cmd_timeout_s: float = 0.5       # no command for this long: ramp to rest (diff_drive_controller's cmd_vel_timeout)

    def __post_init__(self) -> None:
        if not self.cmd_timeout_s > 0:
            raise DriveError(f"cmd_timeout_s must be > 0 s, not {self.cmd_timeout_s}")
        self.odometry = Odometry()
        self.target = (0.0, 0.0)           # the clamped command (m/s, rad/s)
        self.setpoint = (0.0, 0.0)         # the ramped twist the wheels follow
        self.estopped = False
        self.watchdog_tripped = False
        self._last_cmd_s: float | None = None
        self._last_s: float | None = None
        self._last_counts: tuple[int, int] | None = None
        self._hold_rad: np.ndarray | None = None

    def command(self, t_s: float, v_m_s: float, omega_rad_s: float) -> tuple[float, float]:
        """Take a twist at time `t_s`; returns it clamped to the limits. Ignored while e-stopped."""
        if not (math.isfinite(v_m_s) and math.isfinite(omega_rad_s)):
            raise DriveError(f"twist ({v_m_s} m/s, {omega_rad_s} rad/s) is not finite")
        lim = self.limits
        clamped = (min(max(v_m_s, -lim.linear_m_s), lim.linear_m_s),
                   min(max(omega_rad_s, -lim.angular_rad_s), lim.angular_rad_s))
        if not self.estopped:
            self.target = clamped
            self._last_cmd_s = t_s
            self.watchdog_tripped = False
        return clamped

    @property
    def last_command_s(self) -> float | None:
        """When the command in force came (the drive's time, s); None before the first or after a reset."""
        return self._last_cmd_s

    def estop(self) -> None:
        """Brake at the deceleration limits and hold; commands are ignored until `release`."""
        self.estopped = True
        self.target = (0.0, 0.0)

    def release(self) -> None:
        """Leave the e-stop: the base stays at rest until the next command."""
        self.estopped = False
        self._hold_rad = None
        self._last_cmd_s = None

    def update(self, t_s: float, wheel_angle_rad: np.ndarray) -> np.ndarray:
        """One control step at `t_s`: odometry from the encoders, the ramped setpoint, and the two
        wheel speed targets (rad/s, left and right) for the motors' velocity loops."""
        counts = (counts_of(float(wheel_angle_rad[0])), counts_of(float(wheel_angle_rad[1])))
        dt_s = 0.0 if self._last_s is None else t_s - self._last_s
        if dt_s < 0:
            raise DriveError(f"time went back from {self._last_s} s to {t_s} s")
        self._integrate(counts, dt_s)
        self._last_s = t_s
        if not self.estopped and (self._last_cmd_s is None or t_s - self._last_cmd_s > self.cmd_timeout_s):
            self.watchdog_tripped = self._last_cmd_s is not None
            self.target = (0.0, 0.0)
        lim = self.limits
        v, w = self.setpoint
        self.setpoint = (ramp(v, self.target[0], lim.linear_accel_m_s2, lim.linear_decel_m_s2, dt_s),
                         ramp(w, self.target[1], lim.angular_accel_rad_s2, lim.angular_decel_rad_s2, dt_s))
        goal_rad_s = wheel_speeds_rad_s(*self.setpoint, self.geometry)
        if self.setpoint == (0.0, 0.0) and self.target == (0.0, 0.0):
            # at rest (stopped, e-stopped or timed out): a position loop around the motors' velocity
            # loops holds the stop angles, so the arm's reactions do not creep the base away
            encoder_rad = np.array([angle_of(c) for c in counts])
            if self._hold_rad is None:
                self._hold_rad = encoder_rad
            goal_rad_s = self.hold_gain_per_s * (self._hold_rad - encoder_rad)
            # as the motors take it: a target under one unit is zero, so their integrators do not wind
            # up on an error their quantised velocity cannot show (it would spin a wheel when it drives off)
            goal_rad_s = np.round(goal_rad_s / GOAL_VELOCITY_UNIT_RAD_S) * GOAL_VELOCITY_UNIT_RAD_S
        else:
            self._hold_rad = None
        return goal_rad_s

    def _integrate(self, counts: tuple[int, int], dt_s: float) -> None:
        """turtlebot3_node's odometry (turtlebot3_node/src/odometry.cpp, calculate_odometry): the
        arc length and turn of the wheel increments, the heading taken at the step's midpoint. Its
        wheels-only branch: turtlebot3 takes the turn from the IMU by default (use_imu), and the
        scene has no IMU yet."""
        last, self._last_counts = self._last_counts, counts
        if last is None or dt_s == 0:
            return
        d_left = angle_of(counts[0] - last[0])
        d_right = angle_of(counts[1] - last[1])
        g = self.geometry
        ds_m = g.radius_m * (d_right + d_left) / 2.0
        dtheta_rad = g.radius_m * (d_right - d_left) / g.separation_m
        o = self.odometry
        o.x_m += ds_m * math.cos(o.theta_rad + dtheta_rad / 2.0)
        o.y_m += ds_m * math.sin(o.theta_rad + dtheta_rad / 2.0)
        o.theta_rad += dtheta_rad
        o.v_m_s = ds_m / dt_s
        o.omega_rad_s = dtheta_rad / dt_s


# turtlebot3_node's fixed odometry covariance (turtlebot3_node src/odometry.cpp, publish): the
# diagonals of the 6 x 6 pose and twist matrices (x, y, z, roll, pitch, yaw), not a model of drift
POSE_COVARIANCE_DIAGONAL = (0.001, 0.001, 1.0e-9, 1.0e-9, 1.0e-9, 0.00172665)
TWIST_COVARIANCE_DIAGONAL = (1.0e-9, 1.0e-9, 1.0e-9, 1.0e-9, 1.0e-9, 0.0005)


def covariance(diagonal: tuple[float, ...]) -> np.ndarray:
    """A row-major 6 x 6 covariance with `diagonal` on its diagonal, as the 36 values ROS sends."""
    out: np.ndarray = np.diag(np.asarray(diagonal, dtype=float)).reshape(36)
    return out


def twist_of(linear_m_s: tuple[float, float, float], angular_rad_s: tuple[float, float, float]) -> tuple[float, float]:
    """(v, omega) of a geometry_msgs/Twist's parts for a ground robot: linear.x and angular.z. Every
    part must be finite (a NaN in an unused part still marks a broken sender); DriveError otherwise."""
    if not all(math.isfinite(c) for c in (*linear_m_s, *angular_rad_s)):
        raise DriveError(f"twist linear {linear_m_s} angular {angular_rad_s} is not finite")
    return linear_m_s[0], angular_rad_s[2]
