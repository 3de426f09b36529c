"""RobotModel's M(q), C(q, qd) qd and g(q) (Pinocchio) against an independent Lagrangian model written
here from the thesis's equations 3.6-3.19, sharing nothing with Pinocchio but the URDF file:

- the URDF is parsed here (ElementTree) and every link placed by composing its joint origins and
  joint motions; the link Jacobians are the thesis's (eqs. 3.9-3.10 and the table after them):
  column j of link i is [z_j x (p_ci - p_j); z_j] for a revolute ancestor j, [z_j; 0] for a
  prismatic one, 0 for joints that do not move link i;
- M(q) = sum_i m_i J_vi^T J_vi + J_wi^T R_i I_i R_i^T J_wi (eq. 3.16), plus the rotor term;
- C from the Christoffel symbols of that M by central finite differences: the thesis's
  h_ijk = dM_ij/dq_k - 1/2 dM_jk/dq_i (eq. 3.19) for C qd, and
  c_ijk = 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) for the matrix itself;
- g(q) = dU/dq with U = -sum_i m_i g0^T p_ci (eq. 3.17), by central finite differences.

The gripper: the model keeps it, mimic finger included, exactly as RobotModel does. The second
finger's joint moves as multiplier x the gripper joint, so its Jacobian column is folded into the
gripper's column; M, C and g are then the 6-joint quantities RobotModel reports. (Pinocchio's
Coriolis matrix leaves the mimic's terms out, which RobotModel repairs; agreeing with it here over
all 6 joints checks that repair as well.)

Rotors (the thesis's motor terms, eqs. 3.12-3.15): RobotModel and the MuJoCo scene model a geared
servo as its reflected rotor inertia k_r^2 I_m on the joint's own axis (`robot.armature`), leaving
out the rotor's mass (it is in the link's) and the small gyroscopic coupling k_r I_m z_m . w_(i-1).
So the rotor adds diag(armature) to M here too; a constant, it adds nothing to C or g.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from shared.config import load
from shared.robot import RobotModel

CFG = load()
SEED = 3306
N_STATES = 150
G0 = np.array([0.0, 0.0, -9.81])      # m/s^2 in the base frame (Pinocchio's default, checked below)


def _vec(text: str | None, default: str = "0 0 0") -> np.ndarray:
    return np.array([float(v) for v in (text or default).split()])


def _child(element: ET.Element, tag: str) -> ET.Element:
    """The element's `tag` child; the URDF is malformed without it."""
    found = element.find(tag)
    if found is None:
        raise ValueError(f"URDF <{element.tag} name={element.get('name')!r}> has no <{tag}>")
    return found


def _attr(element: ET.Element, key: str) -> str:
    """The element's `key` attribute; the URDF is malformed without it."""
    value = element.get(key)
    if value is None:
        raise ValueError(f"URDF <{element.tag} name={element.get('name')!r}> has no {key}=")
    return value


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    """URDF rpy: R = Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K


@dataclass
class _Joint:
    name: str
    kind: str                 # revolute | prismatic | fixed
    parent: str
    child: str
    R0: np.ndarray            # origin rotation in the parent link
    p0: np.ndarray            # origin translation in the parent link
    axis: np.ndarray          # unit, in the joint frame
    coord: int | None         # index into q (None: fixed)
    scale: float              # q_joint = scale q[coord] + offset (mimic); 1, 0 otherwise
    offset: float


@dataclass
class _Body:
    link: str
    mass: float
    com: np.ndarray           # in the link frame
    inertia: np.ndarray       # about the com, in the link frame


class LagrangianModel:
    """Eqs. 3.6-3.19 for a URDF tree of revolute, prismatic, fixed and mimic joints."""

    def __init__(self, urdf_path: Path, joint_names: list[str], armature: dict[str, float] | None = None):
        root = ET.parse(urdf_path).getroot()
        self.joint_names = list(joint_names)
        coord = {n: i for i, n in enumerate(self.joint_names)}
        self.bodies: list[_Body] = []
        for link in root.findall("link"):
            inertial = link.find("inertial")
            if inertial is None:
                continue
            o = inertial.find("origin")
            Ro = _rpy(*_vec(o.get("rpy") if o is not None else None))
            com = _vec(o.get("xyz") if o is not None else None)
            i = _child(inertial, "inertia").attrib
            inertia = np.array([[float(i["ixx"]), float(i["ixy"]), float(i["ixz"])],
                                [float(i["ixy"]), float(i["iyy"]), float(i["iyz"])],
                                [float(i["ixz"]), float(i["iyz"]), float(i["izz"])]])
            self.bodies.append(_Body(_attr(link, "name"), float(_attr(_child(inertial, "mass"), "value")), com,
                                     Ro @ inertia @ Ro.T))
        self.joints: list[_Joint] = []
        for xj in root.findall("joint"):
            kind = _attr(xj, "type")
            if kind == "continuous":
                kind = "revolute"
            if kind not in ("revolute", "prismatic", "fixed"):
                raise ValueError(f"joint {xj.get('name')}: type {kind} not handled here")
            o = xj.find("origin")
            ax = xj.find("axis")
            axis = _vec(ax.get("xyz") if ax is not None else None, "1 0 0")
            mimic = xj.find("mimic")
            name = _attr(xj, "name")
            c: int | None
            if kind == "fixed":
                c, scale, off = None, 0.0, 0.0
            elif mimic is not None:
                c, scale, off = (coord[_attr(mimic, "joint")], float(mimic.get("multiplier", 1)),
                                 float(mimic.get("offset", 0)))
            else:
                c, scale, off = coord[name], 1.0, 0.0
            parent, child = _attr(_child(xj, "parent"), "link"), _attr(_child(xj, "child"), "link")
            self.joints.append(_Joint(name, kind, parent, child,
                                      _rpy(*_vec(o.get("rpy") if o is not None else None)),
                                      _vec(o.get("xyz") if o is not None else None), axis / np.linalg.norm(axis), c, scale, off))
        children = {j.child for j in self.joints}
        roots = [b.link for b in self.bodies if b.link not in children] + \
                [j.parent for j in self.joints if j.parent not in children]
        self.root = roots[0]
        self.by_parent: dict[str, list[_Joint]] = {}
        for j in self.joints:
            self.by_parent.setdefault(j.parent, []).append(j)
        self.armature = np.array([(armature or {}).get(n, 0.0) for n in self.joint_names])
        self.n = len(self.joint_names)

    def kinematics(self, q: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray, list[tuple[_Joint, np.ndarray, np.ndarray]]]]:
        """link -> (R, p in world, [(joint, world axis, world origin) for every moving ancestor joint])."""
        out: dict[str, tuple[np.ndarray, np.ndarray, list[tuple[_Joint, np.ndarray, np.ndarray]]]] = {
            self.root: (np.eye(3), np.zeros(3), [])}
        stack = [self.root]
        while stack:
            parent = stack.pop()
            Rp, pp, chain = out[parent]
            for j in self.by_parent.get(parent, []):
                Rj, pj = Rp @ j.R0, pp + Rp @ j.p0          # the joint frame before it moves
                anc = chain
                if j.kind == "fixed":
                    R, p = Rj, pj
                else:
                    v = j.scale * q[j.coord] + j.offset
                    z = Rj @ j.axis
                    if j.kind == "revolute":
                        R, p = Rj @ _axis_angle(j.axis, v), pj
                    else:
                        R, p = Rj, pj + z * v
                    anc = chain + [(j, z, pj)]
                out[j.child] = (R, p, anc)
                stack.append(j.child)
        return out

    def link_jacobians(self, q: np.ndarray) -> list[tuple[_Body, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """(body, J_v at its com, J_w, R, p_com) for every body with mass."""
        kin = self.kinematics(q)
        out = []
        for b in self.bodies:
            R, p, anc = kin[b.link]
            pc = p + R @ b.com
            Jv, Jw = np.zeros((3, self.n)), np.zeros((3, self.n))
            for j, z, pj in anc:
                if j.kind == "revolute":
                    Jv[:, j.coord] += j.scale * np.cross(z, pc - pj)
                    Jw[:, j.coord] += j.scale * z
                else:
                    Jv[:, j.coord] += j.scale * z
            out.append((b, Jv, Jw, R, pc))
        return out

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        M = np.diag(self.armature)
        for b, Jv, Jw, R, _ in self.link_jacobians(q):
            M += b.mass * Jv.T @ Jv + Jw.T @ R @ b.inertia @ R.T @ Jw
        return M

    def potential(self, q: np.ndarray) -> float:
        kin = self.kinematics(q)
        return -sum(b.mass * G0 @ (kin[b.link][1] + kin[b.link][0] @ b.com) for b in self.bodies)

    def dM(self, q: np.ndarray, h: float = 1e-5) -> np.ndarray:
        """dM[k] = dM/dq_k by central differences."""
        out = np.empty((self.n, self.n, self.n))
        for k in range(self.n):
            e = np.zeros(self.n)
            e[k] = h
            out[k] = (self.mass_matrix(q + e) - self.mass_matrix(q - e)) / (2 * h)
        return out

    def coriolis_vector(self, q: np.ndarray, v: np.ndarray, dM: np.ndarray | None = None) -> np.ndarray:
        """sum_jk h_ijk qd_k qd_j with the thesis's h_ijk = dM_ij/dq_k - 1/2 dM_jk/dq_i (eq. 3.19)."""
        dM = self.dM(q) if dM is None else dM
        h = np.einsum("kij->ijk", dM) - 0.5 * dM          # h[i, j, k]; dM[i][j, k] = dM_jk/dq_i
        return np.einsum("ijk,j,k->i", h, v, v)

    def coriolis_matrix(self, q: np.ndarray, v: np.ndarray, dM: np.ndarray | None = None) -> np.ndarray:
        """C_ij = sum_k c_ijk qd_k with the Christoffel symbols of the first kind."""
        dM = self.dM(q) if dM is None else dM
        c = 0.5 * (np.einsum("kij->ijk", dM) + np.einsum("jik->ijk", dM) - dM)
        return np.einsum("ijk,k->ij", c, v)

    def gravity(self, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
        g = np.empty(self.n)
        for k in range(self.n):
            e = np.zeros(self.n)
            e[k] = h
            g[k] = (self.potential(q + e) - self.potential(q - e)) / (2 * h)
        return g

    def gravity_from_jacobians(self, q: np.ndarray) -> np.ndarray:
        """The same gradient in closed form: g = -sum_i m_i J_vi^T g0."""
        total = np.zeros(self.n)
        for b, Jv, _, _, _ in self.link_jacobians(q):
            total += b.mass * Jv.T @ G0
        return -total


@pytest.fixture(scope="module")
def lagrange(robot: RobotModel) -> LagrangianModel:
    return LagrangianModel(CFG.robot.urdf_path, robot.joint_names, CFG.robot.armature)


def random_state(robot: RobotModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    q = rng.uniform(robot.lower, robot.upper)
    scale = np.where(robot.upper - robot.lower > 1.0, 3.0, 0.05)      # rad/s, m/s for the gripper
    return q, rng.normal(size=robot.nv) * scale


def test_same_gravity_and_bodies(robot: RobotModel, lagrange: LagrangianModel) -> None:
    np.testing.assert_array_equal(robot.model.gravity.linear, G0)
    moving = sum(b.mass for b in lagrange.bodies if b.link != lagrange.root)
    pin_moving = sum(robot.model.inertias[i].mass for i in range(1, robot.model.njoints))
    assert math.isclose(moving, pin_moving, rel_tol=1e-12), (moving, pin_moving)


def test_mass_matrix(robot: RobotModel, lagrange: LagrangianModel) -> None:
    rng = np.random.default_rng(SEED)
    for _ in range(N_STATES):
        q, _ = random_state(robot, rng)
        M_l, M_p = lagrange.mass_matrix(q), robot.mass_matrix(q)
        err = np.abs(M_l - M_p).max()
        assert err < 1e-12, f"M differs by {err:.3g} at q={q.tolist()}:\n{M_l - M_p}"


def test_armature_is_the_rotor_term(robot: RobotModel, lagrange: LagrangianModel) -> None:
    bare_robot = RobotModel(CFG.robot.urdf_path)
    bare = LagrangianModel(CFG.robot.urdf_path, robot.joint_names)
    assert np.any(lagrange.armature > 0)
    rng = np.random.default_rng(SEED + 1)
    for _ in range(20):
        q, v = random_state(robot, rng)
        np.testing.assert_allclose(lagrange.mass_matrix(q) - bare.mass_matrix(q), np.diag(lagrange.armature), atol=1e-15)
        np.testing.assert_allclose(bare.mass_matrix(q), bare_robot.mass_matrix(q), atol=1e-12, err_msg=str(q.tolist()))
        # a constant inertia changes neither the Coriolis nor the gravity terms, in either model
        np.testing.assert_allclose(robot.coriolis(q, v), bare_robot.coriolis(q, v), atol=1e-14)
        np.testing.assert_allclose(robot.gravity(q), bare_robot.gravity(q), atol=1e-14)
        np.testing.assert_allclose(lagrange.coriolis_vector(q, v), bare.coriolis_vector(q, v), atol=1e-10)


def test_coriolis_from_christoffel_symbols(robot: RobotModel, lagrange: LagrangianModel) -> None:
    rng = np.random.default_rng(SEED + 2)
    worst_vec = worst_mat = 0.0
    for _ in range(N_STATES):
        q, v = random_state(robot, rng)
        dM = lagrange.dM(q)
        Cv_l = lagrange.coriolis_vector(q, v, dM)
        C_p = robot.coriolis(q, v)
        err = np.abs(Cv_l - C_p @ v).max()
        worst_vec = max(worst_vec, err)
        assert err < 1e-9, f"C qd differs by {err:.3g} at q={q.tolist()} v={v.tolist()}: {Cv_l.tolist()} vs {(C_p @ v).tolist()}"
        # Pinocchio's C is the Christoffel one (not just any C with the same C qd)
        C_l = lagrange.coriolis_matrix(q, v, dM)
        err = np.abs(C_l - C_p).max()
        worst_mat = max(worst_mat, err)
        assert err < 1e-9, f"C differs by {err:.3g} at q={q.tolist()} v={v.tolist()}:\n{C_l - C_p}"
        # the thesis's C from eq. 3.19 gives the same C qd as the Christoffel form
        np.testing.assert_allclose(C_l @ v, Cv_l, atol=1e-12)
    print(f"Coriolis: worst |C qd| difference {worst_vec:.2e} N m, worst |C| difference {worst_mat:.2e}")


def test_gravity_from_the_potential(robot: RobotModel, lagrange: LagrangianModel) -> None:
    rng = np.random.default_rng(SEED + 3)
    for _ in range(N_STATES):
        q, _ = random_state(robot, rng)
        g_p = robot.gravity(q)
        g_fd, g_j = lagrange.gravity(q), lagrange.gravity_from_jacobians(q)
        assert np.abs(g_fd - g_p).max() < 1e-8, f"dU/dq {g_fd.tolist()} vs {g_p.tolist()} at q={q.tolist()}"
        assert np.abs(g_j - g_p).max() < 1e-12, f"-J^T m g0 {g_j.tolist()} vs {g_p.tolist()} at q={q.tolist()}"


def test_equation_of_motion(robot: RobotModel, lagrange: LagrangianModel) -> None:
    """tau = M qdd + C qd + g (eq. 3.18) against Pinocchio's recursive Newton-Euler."""
    rng = np.random.default_rng(SEED + 4)
    for _ in range(30):
        q, v = random_state(robot, rng)
        a = rng.normal(size=robot.nv) * np.where(robot.upper - robot.lower > 1.0, 20.0, 0.3)
        tau_l = lagrange.mass_matrix(q) @ a + lagrange.coriolis_vector(q, v) + lagrange.gravity_from_jacobians(q)
        tau_p = robot.inverse_dynamics(q, v, a)
        assert np.abs(tau_l - tau_p).max() < 1e-9, f"q={q.tolist()} v={v.tolist()} a={a.tolist()}: {tau_l.tolist()} vs {tau_p.tolist()}"
