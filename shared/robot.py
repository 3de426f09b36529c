"""The robot model, from the URDF named in the configuration: Pinocchio for kinematics and dynamics.

Nothing here knows the Reactor: joint names, limits, efforts and masses all come from the URDF.
Mimic joints (the Reactor's second gripper finger) follow their leader and are not actuated.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    type: str
    mimic_of: str | None
    velocity_max: float = float("inf")   # rad/s or m/s, the URDF <limit velocity>


def urdf_joints(urdf_path: Path) -> list[UrdfJoint]:
    """Movable joints of a URDF in file order, with the joint each mimic follows."""
    root = ET.parse(urdf_path).getroot()
    out = []
    for j in root.findall("joint"):
        if j.get("type") in ("fixed", "floating", "planar"):
            continue
        mimic = j.find("mimic")
        limit = j.find("limit")
        out.append(UrdfJoint(j.get("name", ""), j.get("type", ""), mimic.get("joint") if mimic is not None else None,
                             float(limit.get("velocity", "inf")) if limit is not None else float("inf")))
    return out



def readable(x: float) -> str:
    """A joint value for a person: 4 decimals, or 4 significant digits when that would be a wall of
    digits (a goal of -1e308 rad)."""
    return f"{x:.4f}" if abs(x) < 1e6 else f"{x:.4g}"

class RobotModel:
    """Kinematics and dynamics of the actuated joints; vectors are ordered as `joint_names`."""

    def __init__(self, urdf_path: str | Path, tool_frame: str = "tool_link",
                 armature: dict[str, float] | None = None):
        self.urdf_path = Path(urdf_path)
        self.model = pin.buildModelFromUrdf(str(self.urdf_path), True)
        self.joint_names: list[str] = [self.model.names[i] for i in range(1, self.model.njoints)
                                       if self.model.joints[i].nv > 0]
        if self.model.nv != len(self.joint_names):
            raise ValueError(f"{self.urdf_path}: only 1-DOF joints are supported")
        self.nv = self.model.nv
        # revolute (rad) vs prismatic (m) joints: errors in different units are never compared
        self.angular = np.array([not self.model.joints[i].shortname().startswith("JointModelP")
                                 for i in range(1, self.model.njoints) if self.model.joints[i].nv > 0])
        self._lower = np.tril_indices(self.nv, -1)   # strictly lower triangle, filled from the upper
        self.lower = self.model.lowerPositionLimit.copy()     # rad or m
        self.upper = self.model.upperPositionLimit.copy()
        self.velocity_max = self.model.velocityLimit.copy()   # rad/s or m/s
        self.effort_max = self.model.effortLimit.copy()       # N m or N
        if not self.model.existFrame(tool_frame):
            raise ValueError(f"{self.urdf_path}: no frame {tool_frame!r} for the tool")
        self.tool_frame = tool_frame
        self.tool_frame_id = self.model.getFrameId(tool_frame)
        self.index = {n: i for i, n in enumerate(self.joint_names)}
        # Rotor inertia seen through the gearbox (kg m^2, or kg for prismatic joints): the URDF
        # cannot say it, and for geared servos it outweighs the links near the wrist.
        self.model.armature[:] = self.vector(armature or {})
        self.data = self.model.createData()
        # pin.computeCoriolisMatrix leaves out the terms mimic joints add, so C comes from the model
        # with the mimic joints free, restricted to q_free = G q + offset: C = G^T C_free(q_free, G v) G.
        self._free = pin.buildModelFromUrdf(str(self.urdf_path), False)
        self._free_data = self._free.createData()
        self._G = np.zeros((self._free.nv, self.nv))
        self._q_src = np.zeros(self._free.nq, dtype=int)
        self._q_scale = np.zeros(self._free.nq)
        self._q_offset = np.zeros(self._free.nq)
        for i in range(1, self._free.njoints):
            jf, jm = self._free.joints[i], self.model.joints[self.model.getJointId(self._free.names[i])]
            scale, offset = 1.0, 0.0
            if jm.nv == 0:   # a mimic: its indices are the leader's
                mimic = jm.extract()
                scale, offset = mimic.scaling, mimic.offset
            self._G[jf.idx_v, jm.idx_v] = scale
            self._q_src[jf.idx_q], self._q_scale[jf.idx_q], self._q_offset[jf.idx_q] = jm.idx_q, scale, offset

    def vector(self, values: dict[str, float], default: np.ndarray | None = None) -> np.ndarray:
        """A joint vector from a name -> value table; unknown names are an error."""
        unknown = sorted(set(values) - set(self.index))
        if unknown:
            raise ValueError(f"unknown joint(s) {unknown}; the model has {self.joint_names}")
        q = np.zeros(self.nv) if default is None else default.copy()
        for n, v in values.items():
            q[self.index[n]] = v
        return q

    def limit_violations(self, q: np.ndarray, tol: float = 1e-9) -> list[str]:
        """One readable line per joint outside its position limits."""
        return [f"{n} {readable(q[i])} is outside [{self.lower[i]:.4f}, {self.upper[i]:.4f}]"
                for i, n in enumerate(self.joint_names)
                if not self.lower[i] - tol <= q[i] <= self.upper[i] + tol]

    # --- dynamics: tau = M(q) qdd + C(q, qd) qd + g(q) ---
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        M: np.ndarray = pin.crba(self.model, self.data, q)   # a fresh array holding the upper triangle
        M[self._lower] = M.T[self._lower]
        return M

    def coriolis(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """C(q, qd) with Mdot - 2 C skew-symmetric."""
        q_free = self._q_scale * np.asarray(q)[self._q_src] + self._q_offset
        C_free: np.ndarray = pin.computeCoriolisMatrix(self._free, self._free_data, q_free, self._G @ v)
        C: np.ndarray = self._G.T @ C_free @ self._G
        return C

    def gravity(self, q: np.ndarray) -> np.ndarray:
        g: np.ndarray = pin.computeGeneralizedGravity(self.model, self.data, q).copy()
        return g

    def nonlinear_effects(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """C(q, qd) qd + g(q)."""
        h: np.ndarray = pin.nonLinearEffects(self.model, self.data, q, v).copy()
        return h

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        tau: np.ndarray = pin.rnea(self.model, self.data, q, v, a).copy()
        return tau

    # --- kinematics ---
    def tool_pose(self, q: np.ndarray) -> pin.SE3:
        """oMtool: the tool frame in the base (world) frame."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.tool_frame_id].copy()
