"""Gain presets on arms of other shapes: which joint gets which gain, and which presets are refused."""

from __future__ import annotations

import numpy as np
import pytest

from shared.config import load
from shared.gains import EXTRA_KD, EXTRA_KP, PRESETS, gains
from shared.robot import RobotModel


def test_the_reactor_takes_the_thesis_preset_and_the_gripper_the_extra_gains() -> None:
    cfg = load()
    robot = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    kp, kd = gains("kp2", robot.nv, prismatic=[not a for a in robot.angular])
    assert robot.joint_names[-1] == "gripper"
    np.testing.assert_array_equal(kp, list(PRESETS["kp2"][0]) + [EXTRA_KP])
    np.testing.assert_array_equal(kd, list(PRESETS["kp2"][1]) + [EXTRA_KD])
    # without the joint kinds the sixth joint is taken for the gripper, as before
    for a, b in zip(gains("kp2", robot.nv), (kp, kd), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_gripper_anywhere_takes_the_extra_gains_and_the_roles_skip_it() -> None:
    kp, kd = gains("kp1", 6, prismatic=[False, False, True, False, False, False])
    np.testing.assert_array_equal(kp, [1.8, 0.65, EXTRA_KP, 2.0, 0.7, 2.5])
    np.testing.assert_array_equal(kd, [10.0, 2.0, EXTRA_KD, 10.0, 2.0, 10.0])


@pytest.mark.parametrize("n_revolute", [4, 6])
def test_a_per_role_preset_is_refused_on_another_number_of_arm_joints(n_revolute: int) -> None:
    slides = [False] * n_revolute + [True]
    with pytest.raises(ValueError, match=rf"'kp2' has one gain per joint of the Reactor's 5 arm joints .* "
                                         rf"this arm has {n_revolute} revolute joint\(s\): use gains = 'custom'"):
        gains("kp2", n_revolute + 1, prismatic=slides)
    with pytest.raises(ValueError, match="has 4 revolute"):   # was: the preset cut to four, silently
        gains("kp1", 4)


def test_a_uniform_preset_fits_any_arm() -> None:
    kp, kd = gains("stiff", 7, prismatic=[False] * 6 + [True])
    np.testing.assert_array_equal(kp, [400.0] * 6 + [EXTRA_KP])
    np.testing.assert_array_equal(kd, [40.0] * 6 + [EXTRA_KD])
    kp3, _ = gains("stiff", 3)
    np.testing.assert_array_equal(kp3, [400.0] * 3)


def test_bad_input_is_named() -> None:
    with pytest.raises(ValueError, match="2 flags for 3 joints"):
        gains("stiff", 3, prismatic=[False, True])
    with pytest.raises(ValueError, match="unknown gain preset 'kp3'"):
        gains("kp3", 5)
    with pytest.raises(ValueError, match="custom gains need kp and kd with 6 values each"):
        gains("custom", 6, [1.0] * 5, [1.0] * 5)
