"""robot_state_publisher's job, pure: the URDF's transforms from joint states.

Each URDF joint is one transform, parent link -> child link, as robot_state_publisher publishes it:
the movable ones (revolute, prismatic, and the mimic finger, which follows its leader) from the
measured positions, on /tf; the fixed ones once, on /tf_static, with `world -> <root link>` (the
sim's scene puts the URDF's root at the world origin, the frame the brick poses are in).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from shared.messages import Header, JointState, Quaternion, TFMessage, Time, Transform, TransformStamped, Vector3
from shared.robot import RobotModel

WORLD_FRAME = "world"


@dataclass(frozen=True)
class _Joint:
    name: str
    fixed: bool
    parent: int    # pinocchio frame ids of the parent and child links
    child: int
    parent_link: str
    child_link: str


def transform(m: pin.SE3) -> Transform:
    x, y, z, w = pin.Quaternion(m.rotation).coeffs()   # pinocchio's order is x, y, z, w
    return Transform(Vector3(*map(float, m.translation)), Quaternion(float(x), float(y), float(z), float(w)))


class TfTree:
    def __init__(self, model: RobotModel):
        self.model = model
        root = ET.parse(model.urdf_path).getroot()
        pm = model.model
        self.joints: list[_Joint] = []
        for j in root.findall("joint"):
            parent, child = j.find("parent"), j.find("child")
            if parent is None or child is None:
                raise ValueError(f"{model.urdf_path}: joint {j.get('name')!r} has no parent or child link")
            p, c = parent.get("link", ""), child.get("link", "")
            self.joints.append(_Joint(j.get("name", ""), j.get("type") == "fixed", pm.getFrameId(p, pin.BODY),
                                      pm.getFrameId(c, pin.BODY), p, c))
        children = {j.child_link for j in self.joints}
        roots = [link.get("name", "") for link in root.findall("link") if link.get("name") not in children]
        if len(roots) != 1:
            raise ValueError(f"{model.urdf_path}: expected one root link, found {roots}")
        self.root_link = roots[0]
        self._data = pm.createData()
        self._order: list[int] | None = None
        self._names: list[str] = []

    def _relative(self, j: _Joint) -> Transform:
        d = self._data
        return transform(d.oMf[j.parent].actInv(d.oMf[j.child]))

    def _q(self, js: JointState) -> np.ndarray:
        if js.name != self._names:
            missing = sorted(set(self.model.joint_names) - set(js.name))
            if missing:
                raise ValueError(f"joint state lacks joint(s) {missing}")
            self._names = list(js.name)
            self._order = [js.name.index(n) for n in self.model.joint_names]
        return np.asarray(js.position, float)[self._order]

    def moving(self, js: JointState) -> TFMessage:
        """The movable joints' transforms at the state's positions, stamped like it."""
        pin.framesForwardKinematics(self.model.model, self._data, self._q(js))
        header = Header(js.header.stamp)
        return TFMessage([TransformStamped(Header(header.stamp, j.parent_link), j.child_link, self._relative(j))
                          for j in self.joints if not j.fixed])

    def static(self, stamp: Time) -> TFMessage:
        """The fixed joints' transforms, and the root link in the world frame."""
        pin.framesForwardKinematics(self.model.model, self._data, np.zeros(self.model.model.nq))
        out = [TransformStamped(Header(stamp, WORLD_FRAME), self.root_link, Transform())]
        out += [TransformStamped(Header(stamp, j.parent_link), j.child_link, self._relative(j))
                for j in self.joints if j.fixed]
        return TFMessage(out)
