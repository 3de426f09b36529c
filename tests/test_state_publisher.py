"""The state publisher's core: the URDF's transforms from joint states, as robot_state_publisher
makes them, checked against Pinocchio's forward kinematics of the whole chain."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from services.state_publisher.core import WORLD_FRAME, TfTree
from shared.config import load
from shared.messages import Header, JointState, Time, Transform
from shared.robot import RobotModel


@pytest.fixture(scope="module")
def tree() -> TfTree:
    cfg = load()
    return TfTree(RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame))


def se3(t: Transform) -> pin.SE3:
    q = t.rotation
    return pin.SE3(pin.Quaternion(q.w, q.x, q.y, q.z).toRotationMatrix(),
                   np.array([t.translation.x, t.translation.y, t.translation.z]))


def test_the_chain_of_transforms_puts_the_tool_where_the_model_does(tree: TfTree) -> None:
    model = tree.model
    rng = np.random.default_rng(4)
    static = {t.child_frame_id: t for t in tree.static(Time()).transforms}
    assert static["base_link"].header.frame_id == WORLD_FRAME and tree.root_link == "base_link"
    for _ in range(20):
        q = rng.uniform(model.lower, model.upper)
        names = list(model.joint_names)[::-1]   # any order of names
        js = JointState(Header(Time(3, 5)), names, q[::-1].copy(), np.zeros(model.nv), np.zeros(model.nv))
        moving = {t.child_frame_id: t for t in tree.moving(js).transforms}
        assert all(t.header.stamp == Time(3, 5) for t in moving.values())
        edges = moving | static
        # walk tool_link up to the world through the parents the transforms name
        frame, pose = "tool_link", pin.SE3.Identity()
        while frame != WORLD_FRAME:
            t = edges[frame]
            pose = se3(t.transform) * pose
            frame = t.header.frame_id
        np.testing.assert_allclose(pose.homogeneous, model.tool_pose(q).homogeneous, atol=1e-9)


def test_every_link_has_one_transform_and_the_mimic_finger_follows(tree: TfTree) -> None:
    model = tree.model
    q = np.zeros(model.nv)
    q[model.index["gripper"]] = 0.012
    js = JointState(Header(), list(model.joint_names), q, np.zeros(model.nv), np.zeros(model.nv))
    moving = {t.child_frame_id: t for t in tree.moving(js).transforms}
    static = {t.child_frame_id: t for t in tree.static(Time()).transforms}
    import xml.etree.ElementTree as ET
    links = {link.get("name") for link in ET.parse(model.urdf_path).getroot().findall("link")}
    assert set(moving) | set(static) == links and not set(moving) & set(static)
    left, right = moving["gripper_finger_left_link"].transform, moving["gripper_finger_right_link"].transform
    q[model.index["gripper"]] = 0.0
    closed = {t.child_frame_id: t.transform for t in tree.moving(
        JointState(Header(), list(model.joint_names), q, np.zeros(model.nv), np.zeros(model.nv))).transforms}
    # each finger opens by the gripper's 12 mm, in opposite directions
    assert abs(abs(left.translation.y - closed["gripper_finger_left_link"].translation.y) - 0.012) < 1e-9
    assert abs(abs(right.translation.y - closed["gripper_finger_right_link"].translation.y) - 0.012) < 1e-9


def test_a_state_without_every_joint_is_refused(tree: TfTree) -> None:
    with pytest.raises(ValueError, match="lacks joint"):
        tree.moving(JointState(Header(), ["shoulder_yaw"], np.zeros(1), np.zeros(1), np.zeros(1)))
