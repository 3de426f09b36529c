"""tools/robustness.py's logic on small cases: the brick's route, the integral law, the abort reasons."""

from __future__ import annotations

import numpy as np
import pytest

from services.sim.perturb import Perturbation
from shared import config as config_mod
from shared.messages import (
    Duration,
    Header,
    JointTrajectory,
    JointTrajectoryPoint,
    Time,
)
from shared.robot import RobotModel
from tools import robustness as R


def test_the_unknown_brick_is_a_payload_on_the_move_and_the_bricks_mass_on_the_wall():
    c = R.Case("b", "b", "", Perturbation(friction_nm=0.01), 0.1)
    assert c.for_move() == Perturbation(friction_nm=0.01, payload_kg=0.1)
    assert c.for_wall() == Perturbation(friction_nm=0.01, brick_mass_kg=0.1)
    assert R.Case("n", "n", "", Perturbation()).for_move().nominal


def hold_error_mrad(law: str, p: Perturbation, seconds: float = 1.5) -> float:
    """Largest arm-joint error after holding the move's goal pose for `seconds` under `law`."""
    cfg, wall_cfg = config_mod.load(str(R.MOVE_LAUNCH)), config_mod.load(str(R.WALL_LAUNCH))
    robot = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    q = robot.vector(cfg.planner.poses[R.TO_POSE], default=robot.vector(cfg.robot.initial_position))
    z = np.zeros(robot.nv)
    traj = JointTrajectory(Header(Time.from_ns(0)), list(robot.joint_names),
                           [JointTrajectoryPoint(q, z, z, np.zeros(0), Duration.from_s(seconds))])
    lc = R.gains_config(cfg, wall_cfg, law, "stiff")
    m = R.run_move(lc, robot, traj, q, law, p, seconds, "hold", "stiff")
    return m.final_mrad


def test_integral_action_removes_the_steady_error_a_heavier_arm_leaves_under_computed_torque():
    heavy = Perturbation(mass_scale=1.3)
    ctc, ctc_i = hold_error_mrad("ctc", heavy), hold_error_mrad("ctc_i", heavy)
    assert ctc > 10.0                 # 30 % of the shoulder's gravity against M Kp: about 24 mrad
    assert ctc_i < 0.1 * ctc
    assert hold_error_mrad("ctc", Perturbation()) < 0.01   # the nominal arm holds exactly


@pytest.mark.parametrize("message, drops, words", [
    (("brick 0: approach: the controller reported error 0.0653 rad, 0.0116 rad/s still above the goal tolerance "
     "(0.02 rad, 0.03 rad/s at the tightest) 1 s after the end"), 0, "steady error of 65 mrad"),
    (("brick 0: descend: the controller reported error 0.0009 rad, 0.0486 rad/s still above the goal tolerance "
     "(0.02 rad, 0.03 rad/s at the tightest) 1 s after the end"), 0, "never comes to rest: 0.049 rad/s"),
    ("brick 0: feeder.full is empty: 9 bricks taken, 2 spares included", 0, "slips out of the gripper"),
])
def test_an_abort_is_told_in_the_terms_of_the_analysis(message, drops, words):
    w = R.WallResult("ctc", "x", "", 0, 9, "aborted", float("nan"), float("nan"), float("nan"), 0, drops, 0,
                     0.0, 0.0, [], message)
    assert words in R.why_broken(w)
    assert not w.held
