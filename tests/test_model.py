"""The robot model: Pinocchio and MuJoCo read the same URDF to the same kinematics and dynamics,
and RobotModel's matrices have the structure the control laws rely on.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from shared.config import load
from shared.robot import RobotModel, urdf_joints
from shared.scene import build_model

CFG = load()
URDF = CFG.robot.urdf_path
ARMATURE = CFG.robot.armature
N_STATES = 200
SEED = 4242


class Pair:
    """Pinocchio and MuJoCo models of the URDF with the mimic joint free, and the map between them."""

    def __init__(self, armature: dict[str, float] | None = None):
        self.pm = pin.buildModelFromUrdf(str(URDF), False)
        self.pd = self.pm.createData()
        self.mm = build_model(URDF, mimic=False, armature=armature)
        self.mm.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        self.md = mujoco.MjData(self.mm)
        names = [self.pm.names[i] for i in range(1, self.pm.njoints)]
        assert self.pm.nq == self.pm.nv == self.mm.nq == self.mm.nv == len(names) == 7
        # pinocchio index i <-> mujoco address
        self.qadr = np.array([self.mm.jnt_qposadr[self.mm.joint(n).id] for n in names])
        self.vadr = np.array([self.mm.jnt_dofadr[self.mm.joint(n).id] for n in names])
        if armature:
            for n, a in armature.items():
                self.pm.armature[self.pm.joints[self.pm.getJointId(n)].idx_v] = a
        self.names = names

    def random_state(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lo, hi = self.pm.lowerPositionLimit, self.pm.upperPositionLimit
        q = rng.uniform(lo, hi)
        scale = np.where(hi - lo > 1.0, 3.0, 0.05)          # rad/s vs m/s for the gripper fingers
        return q, rng.normal(size=self.pm.nv) * scale, rng.normal(size=self.pm.nv) * 10 * scale

    def set_mujoco(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> None:
        self.md.qpos[self.qadr] = q
        self.md.qvel[self.vadr] = v
        self.md.qacc[self.vadr] = a

    def mujoco_mass_matrix(self) -> np.ndarray:
        full = np.zeros((self.mm.nv, self.mm.nv))
        mujoco.mj_fullM(self.mm, self.md, full)
        return full[np.ix_(self.vadr, self.vadr)]


@pytest.fixture(scope="module")
def pair() -> Pair:
    return Pair()


@pytest.fixture(scope="module")
def pair_armature() -> Pair:
    return Pair(ARMATURE)


def mimic_map(robot: RobotModel, pair: Pair) -> np.ndarray:
    """G with v_free = G v: the gripper finger that mimics the gripper moves with it, one to one."""
    G = np.zeros((pair.pm.nv, robot.nv))
    for k, n in enumerate(pair.names):
        G[k, robot.index[n if n in robot.index else "gripper"]] = 1.0
    return G


def test_both_models_have_the_urdf_bodies_and_joints(pair: Pair) -> None:
    pin_bodies = {f.name for f in pair.pm.frames if f.type == pin.FrameType.BODY}
    mj_bodies = {pair.mm.body(i).name for i in range(1, pair.mm.nbody)}
    assert pin_bodies == mj_bodies == {
        "base_link", "shoulder_link", "bicep_link", "forearm_link", "wrist_1_link", "wrist_2_link",
        "gripper_guide_link", "gripper_finger_left_link", "gripper_finger_right_link", "tool_link"}
    assert pair.names == [j.name for j in urdf_joints(URDF)]
    for n in pair.names:
        jid = pair.pm.getJointId(n)
        k = pair.pm.joints[jid].idx_q
        np.testing.assert_allclose(pair.mm.jnt_range[pair.mm.joint(n).id],
                                   [pair.pm.lowerPositionLimit[k], pair.pm.upperPositionLimit[k]], err_msg=n)


def test_forward_kinematics_agree(pair: Pair) -> None:
    rng = np.random.default_rng(SEED)
    bodies = [(f.name, pair.pm.getFrameId(f.name)) for f in pair.pm.frames if f.type == pin.FrameType.BODY]
    worst = 0.0
    for _ in range(N_STATES):
        q, v, a = pair.random_state(rng)
        pin.framesForwardKinematics(pair.pm, pair.pd, q)
        pair.set_mujoco(q, v, a)
        mujoco.mj_kinematics(pair.mm, pair.md)
        for name, fid in bodies:
            oMf = pair.pd.oMf[fid]
            bid = pair.mm.body(name).id
            dp = np.abs(oMf.translation - pair.md.xpos[bid]).max()
            dR = np.abs(oMf.rotation - pair.md.xmat[bid].reshape(3, 3)).max()
            worst = max(worst, dp)
            assert dp < 1e-9, f"{name}: position differs by {dp:.3g} m at q={q.tolist()}"
            assert dR < 1e-9, f"{name}: rotation differs by {dR:.3g} at q={q.tolist()}"
    assert worst < 1e-9


@pytest.mark.parametrize("with_armature", [False, True])
def test_inverse_dynamics_agree(pair: Pair, pair_armature: Pair, with_armature: bool) -> None:
    p = pair_armature if with_armature else pair
    rng = np.random.default_rng(SEED + 1)
    for _ in range(N_STATES):
        q, v, a = p.random_state(rng)
        tau_pin = pin.rnea(p.pm, p.pd, q, v, a)
        p.set_mujoco(q, v, a)
        mujoco.mj_inverse(p.mm, p.md)
        tau_mj = p.md.qfrc_inverse[p.vadr]
        err = np.abs(tau_pin - tau_mj).max()
        assert err < 1e-8, (f"rnea {tau_pin.tolist()} vs mj_inverse {tau_mj.tolist()} (err {err:.3g}) "
                            f"at q={q.tolist()} v={v.tolist()} a={a.tolist()}")


def test_mass_matrices_agree_with_armature(pair_armature: Pair, robot: RobotModel) -> None:
    p = pair_armature
    G = mimic_map(robot, p)
    rng = np.random.default_rng(SEED + 2)
    for _ in range(N_STATES):
        q, v, a = p.random_state(rng)
        M_pin = pin.crba(p.pm, p.pd, q)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        p.set_mujoco(q, v, a)
        mujoco.mj_forward(p.mm, p.md)
        M_mj = p.mujoco_mass_matrix()
        err = np.abs(M_pin - M_mj).max()
        assert err < 1e-10, f"crba vs mj_fullM differ by {err:.3g} at q={q.tolist()}"
        # RobotModel with its mimic finger is the free model restricted to the finger following the gripper
        q_red = q[[p.names.index(n) for n in robot.joint_names]]
        q_free = G @ q_red
        p.set_mujoco(q_free, v, a)
        mujoco.mj_forward(p.mm, p.md)
        M_red = G.T @ p.mujoco_mass_matrix() @ G
        err = np.abs(robot.mass_matrix(q_red) - M_red).max()
        assert err < 1e-10, f"RobotModel.mass_matrix vs MuJoCo differ by {err:.3g} at q={q_red.tolist()}"
    # the armature is really there: it is the difference between the two MuJoCo models
    bare = build_model(URDF, mimic=False)
    d0 = mujoco.MjData(bare)
    mujoco.mj_forward(bare, d0)
    M0 = np.zeros((bare.nv, bare.nv))
    mujoco.mj_fullM(bare, d0, M0)
    p.md.qpos[:] = 0
    mujoco.mj_forward(p.mm, p.md)
    M1 = np.zeros((bare.nv, bare.nv))
    mujoco.mj_fullM(p.mm, p.md, M1)
    expected = np.array([ARMATURE.get(bare.joint(bare.dof_jntid[i]).name, 0.0) for i in range(bare.nv)])
    np.testing.assert_allclose(np.diag(M1 - M0), expected, atol=1e-12)


def test_robot_model_joints_and_limits(robot: RobotModel) -> None:
    assert robot.joint_names == ["shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll", "gripper"]
    assert robot.nv == 6 and robot.model.nq == 6
    np.testing.assert_allclose(robot.lower, [-2.6, -np.pi / 2, -np.pi / 2, -1.7, -2.6, 0.0])
    np.testing.assert_allclose(robot.upper, [2.6, np.pi / 2, np.pi / 2, 1.9, 2.6, 0.03])
    np.testing.assert_allclose(robot.effort_max, [1.5, 3.0, 3.0, 1.5, 1.5, 1.5])
    np.testing.assert_allclose(robot.velocity_max, [6.178465545] * 5 + [0.1])
    np.testing.assert_allclose(robot.model.armature, [ARMATURE[n] for n in robot.joint_names])
    np.testing.assert_array_equal(robot.vector({"gripper": 0.01, "elbow_pitch": -0.5}), [0, 0, -0.5, 0, 0, 0.01])
    base = np.arange(6.0)
    np.testing.assert_array_equal(robot.vector({"wrist_roll": 9.0}, default=base), [0, 1, 2, 3, 9, 5])
    np.testing.assert_array_equal(base, np.arange(6.0))
    with pytest.raises(ValueError, match="unknown joint"):
        robot.vector({"gripper_mimic": 0.0})
    assert robot.limit_violations(np.zeros(6)) == []
    bad = robot.limit_violations(np.array([0, 2.0, 0, 0, -3.0, 0.0]))
    assert len(bad) == 2 and bad[0].startswith("shoulder_pitch 2.0000") and bad[1].startswith("wrist_roll -3.0000"), bad


def test_tool_pose_matches_mujoco(robot: RobotModel) -> None:
    mm = build_model(URDF)       # with the mimic equality, as the sim runs it
    md = mujoco.MjData(mm)
    rng = np.random.default_rng(SEED + 3)
    tool = mm.body("tool_link").id
    for _ in range(50):
        q = rng.uniform(robot.lower, robot.upper)
        for k, n in enumerate(robot.joint_names):
            md.qpos[mm.jnt_qposadr[mm.joint(n).id]] = q[k]
        md.qpos[mm.jnt_qposadr[mm.joint("gripper_mimic").id]] = q[5]
        mujoco.mj_kinematics(mm, md)
        pose = robot.tool_pose(q)
        assert np.abs(pose.translation - md.xpos[tool]).max() < 1e-9, q.tolist()
        assert np.abs(pose.rotation - md.xmat[tool].reshape(3, 3)).max() < 1e-9, q.tolist()


def test_mass_matrix_symmetric_positive_definite(robot: RobotModel) -> None:
    rng = np.random.default_rng(SEED + 4)
    for _ in range(N_STATES):
        q = rng.uniform(robot.lower, robot.upper)
        M = robot.mass_matrix(q)
        assert np.array_equal(M, M.T), q.tolist()
        eig = np.linalg.eigvalsh(M)
        assert eig.min() > 1e-4, f"eigenvalues {eig.tolist()} at q={q.tolist()}"
        # armature is a lower bound of every diagonal entry
        assert np.all(np.diag(M) >= robot.model.armature), q.tolist()


def test_mdot_minus_2c_is_skew_symmetric(robot: RobotModel) -> None:
    rng = np.random.default_rng(SEED + 5)
    eps = 1e-6
    for _ in range(N_STATES):
        q = rng.uniform(robot.lower + 0.01, robot.upper - 0.01)
        v = rng.normal(size=robot.nv) * np.where(robot.upper - robot.lower > 1.0, 2.0, 0.05)
        Mdot = (robot.mass_matrix(q + eps * v) - robot.mass_matrix(q - eps * v)) / (2 * eps)
        C = robot.coriolis(q, v)
        N = Mdot - 2 * C
        asym = np.abs(N + N.T).max()
        assert asym < 1e-7 * max(1.0, np.abs(N).max()), f"|N + N^T| = {asym:.3g} at q={q.tolist()} v={v.tolist()}"
        # x^T N x = 0 for any x: the Coriolis forces do no work
        x = rng.normal(size=robot.nv)
        assert abs(x @ N @ x) < 1e-7, (q.tolist(), v.tolist(), x.tolist())


def test_nonlinear_effects_are_coriolis_plus_gravity(robot: RobotModel) -> None:
    rng = np.random.default_rng(SEED + 6)
    for _ in range(N_STATES):
        q = rng.uniform(robot.lower, robot.upper)
        v = rng.normal(size=robot.nv) * 3
        a = rng.normal(size=robot.nv) * 10
        nle = robot.nonlinear_effects(q, v)
        C, g = robot.coriolis(q, v), robot.gravity(q)
        assert np.abs(nle - (C @ v + g)).max() < 1e-12, f"q={q.tolist()} v={v.tolist()}"
        tau = robot.inverse_dynamics(q, v, a)
        assert np.abs(tau - (robot.mass_matrix(q) @ a + nle)).max() < 1e-12, f"q={q.tolist()} v={v.tolist()} a={a.tolist()}"
        np.testing.assert_allclose(robot.nonlinear_effects(q, np.zeros(robot.nv)), g, atol=1e-14)


def test_gravity_is_the_gradient_of_potential_energy(robot: RobotModel) -> None:
    # Pinocchio's energy algorithms refuse mimic joints: take V from the free model, fingers coupled
    free = pin.buildModelFromUrdf(str(URDF), False)
    data = free.createData()
    G = mimic_map(robot, Pair())

    def V(q: np.ndarray) -> float:
        return pin.computePotentialEnergy(free, data, G @ q)

    rng = np.random.default_rng(SEED + 7)
    eps = 1e-6
    for _ in range(20):
        q = rng.uniform(robot.lower + 0.01, robot.upper - 0.01)
        grad = np.array([(V(q + eps * e) - V(q - eps * e)) / (2 * eps) for e in np.eye(robot.nv)])
        assert np.abs(grad - robot.gravity(q)).max() < 1e-7, q.tolist()


def test_gravity_torque_of_the_outstretched_arm(robot: RobotModel) -> None:
    # shoulder forward to horizontal, elbow back so the forearm and wrist continue along the bicep
    q = robot.vector({"shoulder_pitch": np.pi / 2, "elbow_pitch": -np.pi / 2})
    tool = robot.tool_pose(q).translation
    shoulder_height = 0.081 + 0.0265
    assert tool[0] > 0.44 and abs(tool[2] - shoulder_height) < 0.05, f"not outstretched: tool at {tool.tolist()}"
    g = robot.gravity(q)
    print(f"gravity torque of the outstretched arm: {g.tolist()}")
    assert 0.9 <= abs(g[robot.index["shoulder_pitch"]]) <= 1.3, g.tolist()
    assert abs(g[robot.index["shoulder_yaw"]]) < 1e-12       # vertical axis: gravity does no work on it
    assert abs(g[robot.index["elbow_pitch"]]) < abs(g[robot.index["shoulder_pitch"]])
    # it must hold within the effort limits, with a margin
    assert np.all(np.abs(g) < 0.5 * robot.effort_max), g.tolist()
    # upright, the arm is nearly balanced on the shoulder
    assert abs(robot.gravity(np.zeros(robot.nv))[robot.index["shoulder_pitch"]]) < abs(g[robot.index["shoulder_pitch"]])


def test_mimic_joint_is_not_actuated(robot: RobotModel) -> None:
    free = pin.buildModelFromUrdf(str(URDF), False)
    assert free.nv == 7 and robot.nv == 6 and len(robot.joint_names) == 6
    assert "gripper_mimic" not in robot.joint_names and "gripper_mimic" in list(robot.model.names)
    assert [j.name for j in urdf_joints(URDF) if j.mimic_of] == ["gripper_mimic"]
    assert dict((j.name, j.mimic_of) for j in urdf_joints(URDF))["gripper_mimic"] == "gripper"
    # opening the gripper moves both fingers apart symmetrically
    data = robot.model.createData()
    q = robot.vector({"gripper": 0.02})
    pin.framesForwardKinematics(robot.model, data, q)
    left = data.oMf[robot.model.getFrameId("gripper_finger_left_link")].translation
    right = data.oMf[robot.model.getFrameId("gripper_finger_right_link")].translation
    assert abs((left - right)[1] - 0.04) < 1e-12, (left.tolist(), right.tolist())
