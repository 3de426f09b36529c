"""The chapter-6 move both control studies run (compare-controllers, robustness): the thesis's
error-system experiment, a planned move from a 0.05 rad initial error on every arm joint."""

from __future__ import annotations

import numpy as np

from services.planner.core import plan_segment
from services.planner.limits import Limits
from shared import config as config_mod
from shared.messages import Duration, JointTrajectory, JointTrajectoryPoint, Time
from shared.robot import RobotModel

START_OFFSET_RAD = 0.05       # initial error on every arm joint
SETTLE_BAND_RAD = 1e-3        # settled: every arm joint's error stays below this (2 % of the offset)
FROM_POSE, TO_POSE = "home", "above_pick"
ARM_JOINTS = 5                # the thesis's five; the gripper is held and left out of the tables


def experiment(cfg: config_mod.Config, robot: RobotModel, window_s: float) -> tuple[JointTrajectory, np.ndarray]:
    """The trajectory (planned move, then held until `window_s`) and the arm's start, off by the offset."""
    lim = Limits.for_model(robot, cfg.planner.max_velocity, cfg.planner.max_acceleration, cfg.planner.max_jerk)
    q0 = robot.vector(cfg.planner.poses[FROM_POSE], default=robot.vector(cfg.robot.initial_position))
    q1 = robot.vector(cfg.planner.poses[TO_POSE], default=q0)
    traj = plan_segment(robot, q0, q1, lim, "time", cfg.planner.sample_period_s, stamp=Time.from_ns(0))
    end = traj.points[-1]
    if window_s > end.time_from_start.s:
        traj.points.append(JointTrajectoryPoint(end.positions.copy(), np.zeros(robot.nv), np.zeros(robot.nv),
                                                np.zeros(0), Duration.from_s(window_s)))
    start = q0.copy()
    start[:ARM_JOINTS] += START_OFFSET_RAD
    return traj, start
