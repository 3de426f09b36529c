"""shared.kinematics against an independent implementation: the DH table's forward kinematics and
Jacobian against Pinocchio's URDF kinematics, the analytic IK round trip (FK -> IK -> FK) with
Pinocchio as the FK, the singular configurations docs/kinematics.md lists, and the damped-least-
squares fallback.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import minimize

from shared.config import load
from shared.kinematics import (
    REACTOR_DH,
    THESIS_DH,
    THESIS_TO_URDF,
    DHChain,
    DHRow,
    JointAxis,
    JointLimitError,
    JointMap,
    KinematicsError,
    NumericArmIK,
    SingularTargetError,
    ToolTarget,
    UnreachableError,
    YawPitchArmIK,
    arm_ik,
    chain_from_axes,
    chain_from_model,
    check_chain,
    homogeneous,
    manipulability,
    rot_x,
    rot_y,
    rot_z,
    rotation_log,
    singularity,
    solve_dls,
    wrap_to_pi,
)
from shared.robot import RobotModel

CFG = load()
SEED = 3303
N_FK = 10_000
N_IK = 10_000


@pytest.fixture(scope="module")
def ik() -> YawPitchArmIK:
    return YawPitchArmIK(REACTOR_DH)


def arm_index(robot: RobotModel) -> list[int]:
    return [robot.index[n] for n in REACTOR_DH.joint_names]


def random_model_q(robot: RobotModel, rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(robot.lower, robot.upper, size=(n, robot.nv))


# --- the DH table ---------------------------------------------------------------------------------

def test_dh_table_names_and_limits_are_the_urdfs(robot: RobotModel) -> None:
    assert REACTOR_DH.joint_names == robot.joint_names[:5]
    idx = arm_index(robot)
    np.testing.assert_array_equal(REACTOR_DH.lower, robot.lower[idx])
    np.testing.assert_array_equal(REACTOR_DH.upper, robot.upper[idx])


def test_dh_forward_kinematics_match_pinocchio(robot: RobotModel) -> None:
    """Tool pose, joint axes and link frames over 10,000 seeded configurations, to 1e-9."""
    rng = np.random.default_rng(SEED)
    Q = random_model_q(robot, rng, N_FK)       # the gripper moves too: the tool frame must not care
    idx = arm_index(robot)
    m, d = robot.model, robot.model.createData()
    jids = [m.getJointId(n) for n in REACTOR_DH.joint_names]
    pin.computeJointJacobians(m, d, np.zeros(robot.nv))
    axis_local = np.array([pin.getJointJacobian(m, d, j, pin.LOCAL)[3:, m.joints[j].idx_v] for j in jids])
    oMtool = np.empty((N_FK, 4, 4))
    oMi = np.empty((N_FK, 5, 4, 4))
    for k, q in enumerate(Q):
        pin.framesForwardKinematics(m, d, q)
        oMtool[k] = d.oMf[robot.tool_frame_id].homogeneous
        for i, j in enumerate(jids):
            oMi[k, i] = d.oMi[j].homogeneous
    F = REACTOR_DH.frames(Q[:, idx])                 # (N, 6, 4, 4): DH frames 0..5
    T = REACTOR_DH.fk(Q[:, idx])

    worst: dict[str, float] = {}

    def check(err: np.ndarray, what: str) -> None:
        k = int(np.argmax(err))
        worst[what] = float(err[k])
        assert err[k] < 1e-9, f"{what}: {err[k]:.3g} at q={Q[k].tolist()}"

    check(np.abs(T[:, :3, 3] - oMtool[:, :3, 3]).max(axis=1), "tool position (m)")
    check(np.abs(T[:, :3, :3] - oMtool[:, :3, :3]).max(axis=(1, 2)), "tool rotation")
    for i, name in enumerate(REACTOR_DH.joint_names):
        # DH frame i-1 carries joint i: its z is the URDF axis and the URDF joint origin is on that line
        axis_w = np.einsum("nij,j->ni", oMi[:, i, :3, :3], axis_local[i])
        check(np.abs(F[:, i, :3, 2] - axis_w).max(axis=1), f"{name} axis")
        r = oMi[:, i, :3, 3] - F[:, i, :3, 3]
        check(np.linalg.norm(np.cross(r, F[:, i, :3, 2]), axis=1), f"{name} origin off the DH z axis (m)")
        # DH frame i is fixed to the link joint i moves: a constant transform from the URDF's frame
        X = np.linalg.inv(F[:, i + 1]) @ oMi[:, i]
        check(np.abs(X - X[0]).max(axis=(1, 2)), f"{name} link frame vs DH frame {i + 1}")
    print("DH vs Pinocchio, worst over 10,000 configurations: " + ", ".join(f"{k} {v:.1e}" for k, v in worst.items()))


def test_single_and_batched_forward_kinematics_agree() -> None:
    rng = np.random.default_rng(SEED + 1)
    Q = rng.uniform(REACTOR_DH.lower, REACTOR_DH.upper, size=(50, 5))
    T = REACTOR_DH.fk(Q)
    for q, Tk in zip(Q, T, strict=False):
        np.testing.assert_allclose(REACTOR_DH.fk(q), Tk, atol=1e-15, err_msg=str(q.tolist()))
        np.testing.assert_allclose(REACTOR_DH.frames(q)[-1] @ REACTOR_DH.tool, Tk, atol=1e-15)


def test_zero_pose_is_the_urdfs() -> None:
    # at q = 0 the upper arm points up and the rest of the arm is horizontal, along +x
    T = REACTOR_DH.fk(np.zeros(5))
    np.testing.assert_allclose(T[:3, 3], [0.0385 + 0.1535 + 0.071 + 0.05 + 0.0302, 0.00175, 0.081 + 0.0265 + 0.1445],
                               atol=1e-15)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-15)


# --- the Jacobian ---------------------------------------------------------------------------------

def test_jacobian_matches_finite_differences_and_pinocchio(robot: RobotModel) -> None:
    rng = np.random.default_rng(SEED + 2)
    m, d = robot.model, robot.model.createData()
    idx = arm_index(robot)
    h = 1e-6
    for q_model in random_model_q(robot, rng, 300):
        q = q_model[idx]
        J = REACTOR_DH.jacobian(q)
        J_fd = np.zeros((6, 5))
        for j in range(5):
            dq = np.zeros(5)
            dq[j] = h
            Tp, Tm = REACTOR_DH.fk(q + dq), REACTOR_DH.fk(q - dq)
            J_fd[:3, j] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            J_fd[3:, j] = rotation_log(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * h)
        assert np.abs(J - J_fd).max() < 1e-8, f"DH Jacobian vs finite differences at q={q.tolist()}:\n{J - J_fd}"
        J_pin = pin.computeFrameJacobian(m, d, q_model, robot.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)
        assert np.abs(J - J_pin[:, idx]).max() < 1e-12, f"DH Jacobian vs Pinocchio at q={q_model.tolist()}"
        assert np.abs(J_pin[:, robot.index["gripper"]]).max() == 0.0   # the tool frame is on the guide


# --- singularities --------------------------------------------------------------------------------

def test_manipulability_measures() -> None:
    rng = np.random.default_rng(SEED + 3)
    for _ in range(50):
        q = rng.uniform(REACTOR_DH.lower, REACTOR_DH.upper)
        J = REACTOR_DH.jacobian(q)
        s = singularity(REACTOR_DH, q)
        Jp = J[:3]
        assert math.isclose(s.position.yoshikawa, math.sqrt(max(np.linalg.det(Jp @ Jp.T), 0.0)),
                            rel_tol=1e-7, abs_tol=1e-15)
        assert math.isclose(s.full.yoshikawa, math.sqrt(max(np.linalg.det(J.T @ J), 0.0)), rel_tol=1e-6, abs_tol=1e-15)
        assert math.isclose(s.position.sigma_min, math.sqrt(max(np.linalg.eigvalsh(Jp @ Jp.T)[0], 0.0)),
                            rel_tol=1e-6, abs_tol=1e-9)
        assert s.full.condition >= 1.0
    m = manipulability(np.diag([2.0, 0.5, 0.0]))
    assert m.sigma_min == 0.0 and m.yoshikawa == 0.0 and m.condition == math.inf


def tool_over_yaw_axis(ik: YawPitchArmIK, pitch_rad: float, z_m: float) -> np.ndarray:
    """A configuration with the tool point in the yaw axis's plane across the arm (u_T = 0)."""
    p = np.array([0.0, ik.lateral_m, z_m])
    return ik.solve(ToolTarget(p, pitch_rad, 0.3))[0].q_rad


def singular_cases(ik: YawPitchArmIK) -> dict[str, tuple[np.ndarray, str]]:
    """The configurations docs/kinematics.md lists: name -> (q, which Jacobian loses rank)."""
    q3 = ik.elbow_straight_rad
    return {
        "elbow straight (boundary)": (np.array([0.4, 0.7, q3, -0.5, 1.0]), "full"),
        "outstretched: elbow and wrist straight (boundary)": (np.array([-1.0, 1.2, q3, 0.0, 0.3]), "position"),
        "tool point over the yaw axis (internal)": (tool_over_yaw_axis(ik, 0.0, 0.32), "position"),
        "tool vertical over the yaw axis: yaw and roll dependent (internal)":
            (tool_over_yaw_axis(ik, -math.pi / 2, 0.40), "full"),
    }


def test_listed_singular_configurations_are_singular(ik: YawPitchArmIK) -> None:
    for name, (q, which) in singular_cases(ik).items():
        REACTOR_DH.check_limits(q)
        s = singularity(REACTOR_DH, q)
        got = getattr(s, which).sigma_min
        print(f"{name}: q={np.round(q, 4).tolist()} sigma_min({which}) = {got:.2e}")
        assert got < 1e-12, f"{name}: sigma_min of the {which} Jacobian {got:.3g} at q={q.tolist()}"
        # and 1 mrad away from the singular set the arm recovers, linearly
        dq = np.zeros(5)
        if "elbow" in name or "outstretched" in name:
            dq[2] = 1e-3
        else:
            dq[1] = 1e-3
        near = getattr(singularity(REACTOR_DH, q + dq), which).sigma_min
        assert 1e-6 < near < 1e-2, f"{name}: sigma_min {near:.3g} 1 mrad away, at q={(q + dq).tolist()}"
    # the tool pointing along the yaw axis is singular only when the tool point is over that axis
    q_vert = singular_cases(ik)["tool vertical over the yaw axis: yaw and roll dependent (internal)"][0]
    T = REACTOR_DH.fk(q_vert)
    assert abs(abs(T[2, 0]) - 1.0) < 1e-12 and math.hypot(*T[:2, 3]) - ik.lateral_m < 1e-12
    q_away = ik.solve(ToolTarget(np.array([0.2, 0.05, 0.05]), math.pi / 2, 0.3))[0].q_rad
    assert singularity(REACTOR_DH, q_away).full.sigma_min > 1e-3


def test_no_other_singularities_inside_the_limits(ik: YawPitchArmIK) -> None:
    """Away from the elbow-straight and tool-over-yaw-axis sets the Jacobians keep their rank."""
    rng = np.random.default_rng(SEED + 4)
    q3 = ik.elbow_straight_rad
    checked = 0
    for q in rng.uniform(REACTOR_DH.lower, REACTOR_DH.upper, size=(3000, 5)):
        if abs(q[2] - q3) < 0.05 or abs(ik.tool_plane_u(q)) < 0.01:
            continue
        checked += 1
        s = singularity(REACTOR_DH, q)
        assert s.full.sigma_min > 1e-4, f"full J sigma_min {s.full.sigma_min:.3g} at q={q.tolist()}"
        assert s.position.sigma_min > 1e-4, f"J_p sigma_min {s.position.sigma_min:.3g} at q={q.tolist()}"
    assert checked > 2000


# --- analytic IK ----------------------------------------------------------------------------------

def reactor_target(q: np.ndarray, oMtool: np.ndarray) -> ToolTarget:
    """The ToolTarget a configuration reaches, from Pinocchio's pose and the Reactor's joint layout:
    heading q1, pitch q2+q3+q4, roll q5, read the other way when the tool is behind the yaw axis."""
    q234 = q[1] + q[2] + q[3]
    R = rot_z(q[0]) @ rot_y(q234) @ rot_x(q[4])
    assert np.abs(R - oMtool[:3, :3]).max() < 1e-9, f"the tool orientation is not Rz Ry Rx at q={q.tolist()}"
    p = oMtool[:3, 3]
    if p[0] * math.cos(q[0]) + p[1] * math.sin(q[0]) >= 0.0:
        return ToolTarget(p, wrap_to_pi(q234), wrap_to_pi(q[4]))
    return ToolTarget(p, wrap_to_pi(math.pi - q234), wrap_to_pi(q[4] + math.pi))


def test_ik_round_trip(robot: RobotModel, ik: YawPitchArmIK) -> None:
    """FK (Pinocchio) -> IK -> FK (Pinocchio) over 10,000 seeded configurations inside the limits."""
    rng = np.random.default_rng(SEED + 5)
    idx = arm_index(robot)
    m, d = robot.model, robot.model.createData()
    worst_p = worst_r = worst_q = 0.0
    counts = np.zeros(9, int)
    for q_model in random_model_q(robot, rng, N_IK):
        q = q_model[idx]
        pin.framesForwardKinematics(m, d, q_model)
        target = reactor_target(q, d.oMf[robot.tool_frame_id].homogeneous)
        sols = ik.solve(target)
        counts[len(sols)] += 1
        dist = min(float(np.abs(s.q_rad - q).max()) for s in sols)
        worst_q = max(worst_q, dist)
        assert dist < 1e-6, \
            f"the sampled configuration is not among the {len(sols)} solutions: q={q.tolist()} target={target}"
        for s in sols:
            REACTOR_DH.check_limits(s.q_rad, tol=0.0)
            q_back = q_model.copy()
            q_back[idx] = s.q_rad
            pin.framesForwardKinematics(m, d, q_back)
            oM = d.oMf[robot.tool_frame_id]
            ep = float(np.abs(oM.translation - target.position_m).max())
            R_want = rot_z(s.heading_rad) @ rot_y(target.pitch_rad) @ rot_x(target.roll_rad)
            er = float(np.abs(oM.rotation - R_want).max())
            worst_p, worst_r = max(worst_p, ep), max(worst_r, er)
            assert ep < 1e-6, f"position error {ep:.3g} m for {s} from target {target} (sampled q={q.tolist()})"
            assert er < 1e-9, f"pitch/roll not reproduced ({er:.3g}) by {s} for {target} (sampled q={q.tolist()})"
    print(f"IK round trip: worst position error {worst_p:.2e} m, rotation {worst_r:.2e}, "
          f"sampled q found to {worst_q:.2e} rad; solutions per target {dict(enumerate(counts.tolist()))}")
    assert counts[0] == 0 and counts[4] > 0 and counts[2] > 0


def test_ik_task_map_is_the_same_target(robot: RobotModel, ik: YawPitchArmIK) -> None:
    rng = np.random.default_rng(SEED + 6)
    m, d = robot.model, robot.model.createData()
    idx = arm_index(robot)
    for q_model in random_model_q(robot, rng, 500):
        pin.framesForwardKinematics(m, d, q_model)
        want = reactor_target(q_model[idx], d.oMf[robot.tool_frame_id].homogeneous)
        got, _ = ik.task(q_model[idx])
        np.testing.assert_allclose(got.position_m, want.position_m, atol=1e-12)
        assert abs(wrap_to_pi(got.pitch_rad - want.pitch_rad)) < 1e-12 \
            and abs(wrap_to_pi(got.roll_rad - want.roll_rad)) < 1e-12, (q_model.tolist(), got, want)


def test_ik_elbows_and_branches(ik: YawPitchArmIK) -> None:
    # a brick-pick pose, gripper pointing down: elbow up only, since the elbow can bend past
    # straight (-1.3104 rad) by just 0.26 rad before its -pi/2 limit
    sols = ik.solve(ToolTarget(np.array([0.22, 0.0, 0.12]), math.pi / 2, 0.0))
    assert [s.elbow for s in sols] == ["up"], sols
    # reaching down and forward near the edge of the workspace, both elbows fit
    sols = ik.solve(ToolTarget(np.array([0.33, 0.0, 0.15]), 1.0, 0.0))
    assert sorted(s.elbow for s in sols if not s.flipped) == ["down", "up"], sols
    for s in sols:
        W = REACTOR_DH.frames(s.q_rad)[3, :3, 3]        # wrist pitch axis
        E = REACTOR_DH.frames(s.q_rad)[2, :3, 3]        # elbow axis
        S = REACTOR_DH.frames(s.q_rad)[1, :3, 3]
        above = E[2] - (S[2] + (W[2] - S[2]) * (E[0] - S[0]) / (W[0] - S[0]))
        assert (above > 0) == (s.elbow == "up"), (s, above)
    # high up beside the base, tool level: both elbows, and both again with the yaw turned half a
    # turn and the arm leaning back over the base
    behind = ToolTarget(np.array([0.1, 0.2, 0.4]), 0.0, 1.0)
    sols = ik.solve(behind)
    want = [(False, "down"), (False, "up"), (True, "down"), (True, "up")]
    assert sorted((s.flipped, s.elbow) for s in sols) == want, sols
    yaw = sorted({round(float(s.q_rad[0]), 9) for s in sols})
    assert len(yaw) == 2 and math.isclose(yaw[1] - yaw[0], math.pi + 2 * math.atan2(ik.lateral_m, math.hypot(0.1, 0.2)),
                                          rel_tol=1e-2), yaw
    # nearest solution to a reference
    for s in sols:
        assert ik.solve_nearest(behind, s.q_rad + 1e-4).q_rad is not None
        np.testing.assert_array_equal(ik.solve_nearest(behind, s.q_rad + 1e-4).q_rad, s.q_rad)


def test_ik_at_the_boundary_singularity(ik: YawPitchArmIK) -> None:
    q = np.array([0.3, 1.0, ik.elbow_straight_rad, 0.2, -0.4])
    target, _ = ik.task(q)
    sols = ik.solve(target)
    straight = [s for s in sols if abs(s.q_rad[2] - ik.elbow_straight_rad) < 1e-6]
    assert len(straight) == 1 and np.abs(straight[0].q_rad - q).max() < 1e-6, sols
    np.testing.assert_allclose(REACTOR_DH.fk(straight[0].q_rad)[:3, 3], target.position_m, atol=1e-9)


def test_ik_keeps_the_gripper(robot: RobotModel, ik: YawPitchArmIK) -> None:
    q_now = robot.vector({"gripper": 0.017, "shoulder_pitch": 0.3})
    target = ToolTarget(np.array([0.2, 0.1, 0.15]), 1.0, 0.2)
    s = ik.solve_nearest(target, REACTOR_DH.select(q_now, robot.joint_names))
    q_new = REACTOR_DH.embed(s.q_rad, q_now, robot.joint_names)
    assert q_new[robot.index["gripper"]] == 0.017 and q_now[robot.index["shoulder_pitch"]] == 0.3
    np.testing.assert_allclose(robot.tool_pose(q_new).translation, target.position_m, atol=1e-12)


def test_ik_refuses_unreachable_targets(ik: YawPitchArmIK) -> None:
    with pytest.raises(UnreachableError) as err:
        ik.solve(ToolTarget(np.array([0.5, 0.2, 0.3]), 0.0, 0.0))
    e = err.value
    assert e.distance_m > e.reach_m and math.isclose(e.reach_m, math.hypot(0.0385, 0.1445) + 0.1535)
    assert "shoulder_pitch" in str(e) and f"{e.reach_m:.6g}" in str(e), str(e)
    with pytest.raises(UnreachableError, match=r"inside the 0\.00175 m lateral offset") as err:
        ik.solve(ToolTarget(np.array([0.001, 0.0, 0.3]), 0.0, 0.0))
    assert err.value.distance_m == pytest.approx(0.001)
    with pytest.raises(KinematicsError, match="not finite"):
        ik.solve(ToolTarget(np.array([0.2, np.nan, 0.1]), 0.0, 0.0))


def test_ik_names_the_joint_limit(ik: YawPitchArmIK) -> None:
    # reachable geometrically, but the roll would need 3.0 rad (limit 2.6) and the flipped yaw is out
    with pytest.raises(JointLimitError) as err:
        ik.solve(ToolTarget(np.array([0.25, 0.0, 0.15]), 0.5, 3.0))
    e = err.value
    assert e.joint == "wrist_roll" and e.value == pytest.approx(3.0) and e.upper == 2.6, str(e)
    assert "wrist_roll 3.0000 outside [-2.6000, 2.6000]" in str(e)
    narrow = YawPitchArmIK(REACTOR_DH.with_limits({"shoulder_yaw": (-0.5, 0.5)}))
    with pytest.raises(JointLimitError) as err:
        narrow.solve(ToolTarget(np.array([0.1, 0.2, 0.15]), 0.5, 0.0))
    assert err.value.joint == "shoulder_yaw" and "shoulder_yaw" in str(err.value)


def test_free_yaw_is_a_singular_target() -> None:
    rows = list(REACTOR_DH.rows)
    rows[3] = DHRow(**{**rows[3].__dict__, "d_m": 0.0})          # no lateral offset
    ik0 = YawPitchArmIK(DHChain(tuple(rows), REACTOR_DH.base, REACTOR_DH.tool))
    with pytest.raises(SingularTargetError, match="yaw is free"):
        ik0.solve(ToolTarget(np.array([0.0, 0.0, 0.35]), -math.pi / 2, 0.0))


def synthetic_arm() -> DHChain:
    """Another arm of the same shape with every sign and offset the Reactor does not have: a tilted-
    in-place base, a shoulder offset from the yaw axis, lateral offsets on both pitch links, the
    roll axis reversed, a rotated tool and zero offsets everywhere."""
    rows = (
        DHRow("yaw", 0.02, math.pi / 2, 0.10, 0.3, lower=-3.0, upper=3.0),
        DHRow("shoulder", 0.20, 0.0, 0.01, 0.4, lower=-2.0, upper=2.0),
        DHRow("elbow", 0.18, 0.0, -0.02, -0.2, lower=-2.5, upper=2.5),
        DHRow("wrist", 0.0, -math.pi / 2, 0.005, 0.1, lower=-2.0, upper=2.0),
        DHRow("roll", 0.0, 0.0, 0.09, 0.25, lower=-4.0, upper=4.0),
    )
    return DHChain(rows, base=homogeneous(rot_z(0.7), [0.1, -0.2, 0.05]),
                   tool=homogeneous(rot_y(math.pi / 2) @ rot_x(0.3), [0.0, 0.0, 0.02]))


def test_ik_on_another_arm_of_the_same_shape() -> None:
    chain = synthetic_arm()
    ik = YawPitchArmIK(chain)
    rng = np.random.default_rng(SEED + 7)
    multi = 0
    for q in rng.uniform(chain.lower, chain.upper, size=(2000, 5)):
        target, _ = ik.task(q)
        sols = ik.solve(target)
        multi += any(s.q_rad[4] != sols[0].q_rad[4] for s in sols)
        assert min(float(np.abs(s.q_rad - q).max()) for s in sols) < 1e-6, f"q={q.tolist()} not found in {sols}"
        for s in sols:
            T = chain.fk(s.q_rad)
            R_want = rot_z(s.heading_rad) @ rot_y(target.pitch_rad) @ rot_x(target.roll_rad)
            assert np.abs(T[:3, 3] - target.position_m).max() < 1e-9, (q.tolist(), s)
            assert np.abs(T[:3, :3] - R_want).max() < 1e-9, (q.tolist(), s)
    assert multi > 0   # the roll's 8 rad of travel gives two roll values for some targets


def test_ik_refuses_chains_of_another_shape() -> None:
    rows = list(REACTOR_DH.rows)
    rows[2] = DHRow(**{**rows[2].__dict__, "alpha_rad": 0.3})
    with pytest.raises(ValueError, match=r"wrist_pitch: axis .* is not parallel"):
        YawPitchArmIK(DHChain(tuple(rows), REACTOR_DH.base, REACTOR_DH.tool))
    with pytest.raises(ValueError, match="off the wrist_roll axis"):
        YawPitchArmIK(DHChain(REACTOR_DH.rows, REACTOR_DH.base, REACTOR_DH.tool @ homogeneous(None, [0.0, 0.01, 0.0])))


# --- the damped-least-squares fallback ------------------------------------------------------------

def test_dls_converges_from_nearby_seeds(ik: YawPitchArmIK) -> None:
    rng = np.random.default_rng(SEED + 8)
    for _ in range(100):
        q = rng.uniform(REACTOR_DH.lower + 0.1, REACTOR_DH.upper - 0.1)
        T = REACTOR_DH.fk(q)
        seed = q + rng.normal(size=5) * 0.1
        r = solve_dls(REACTOR_DH, T[:3, 3], T[:3, :3], seed)
        assert r.position_error_m < 1e-9 and r.orientation_error_rad < 1e-8, (q.tolist(), seed.tolist(), r)
        r = solve_dls(REACTOR_DH, T[:3, 3], None, seed)
        assert r.position_error_m < 1e-9, (q.tolist(), seed.tolist(), r)


def best_orientation_error(ik: YawPitchArmIK, p: np.ndarray, R: np.ndarray, start: ToolTarget) -> float:
    """Reference for a pose the arm cannot take: the least orientation error over every (pitch, roll)
    the analytic solver can reach at p, by Nelder-Mead from a grid and from `start`."""
    def err(x: np.ndarray) -> float:
        try:
            sols = ik.solve(ToolTarget(p, x[0], x[1]))
        except KinematicsError:
            return 10.0
        return min(float(np.linalg.norm(rotation_log(REACTOR_DH.fk(s.q_rad)[:3, :3].T @ R))) for s in sols)
    best = 10.0
    starts = [(start.pitch_rad, start.roll_rad)] + [(b, r) for b in np.linspace(-3, 3, 7)
                                                    for r in np.linspace(-3, 3, 7)]
    for x0 in starts:
        if err(np.array(x0)) < 10.0:
            best = min(best, minimize(err, x0, method="Nelder-Mead", options={"xatol": 1e-9, "fatol": 1e-12}).fun)
    assert best < 10.0, "no reachable pitch and roll at all"
    return best


def test_solve_pose_exact_and_fallback(ik: YawPitchArmIK) -> None:
    rng = np.random.default_rng(SEED + 9)
    for _ in range(4):
        q = rng.uniform(REACTOR_DH.lower + 0.2, REACTOR_DH.upper - 0.2)
        T = REACTOR_DH.fk(q)
        q_exact, dls = ik.solve_pose(T, q + 0.05)
        assert dls is None and np.abs(REACTOR_DH.fk(q_exact) - T).max() < 1e-9, q.tolist()
        # turn the pose about the vertical: no 5-DOF configuration has it, the fallback gets close
        R_bad = rot_z(0.25) @ T[:3, :3]
        q_fb, dls = ik.solve_pose(homogeneous(R_bad, T[:3, 3]), q)
        assert dls is not None and dls.position_error_m < 1e-9, (q.tolist(), dls)
        ref = best_orientation_error(ik, T[:3, 3], R_bad, ik.task(q)[0])
        print(f"fallback orientation error {dls.orientation_error_rad:.6f} rad, best possible {ref:.6f} rad")
        assert dls.orientation_error_rad <= ref + 1e-5, (q.tolist(), dls, ref)
        REACTOR_DH.check_limits(q_fb)


def test_dls_on_a_six_joint_chain() -> None:
    """The fallback is not tied to the Reactor: a 6-DOF chain with a spherical wrist (PUMA-like)."""
    chain = DHChain((
        DHRow("j1", 0.0, -math.pi / 2, 0.6, lower=-3, upper=3), DHRow("j2", 0.43, 0.0, 0.15, lower=-3, upper=3),
        DHRow("j3", 0.02, math.pi / 2, 0.0, lower=-3, upper=3), DHRow("j4", 0.0, -math.pi / 2, 0.43, lower=-3, upper=3),
        DHRow("j5", 0.0, math.pi / 2, 0.0, lower=-3, upper=3), DHRow("j6", 0.0, 0.0, 0.1, lower=-3, upper=3)))
    rng = np.random.default_rng(SEED + 10)
    for _ in range(50):
        q = rng.uniform(-2.5, 2.5, size=6)
        T = chain.fk(q)
        r = solve_dls(chain, T[:3, 3], T[:3, :3], q + rng.normal(size=6) * 0.1)
        assert r.position_error_m < 1e-9 and r.orientation_error_rad < 1e-8, (q.tolist(), r)


def test_dls_errors_name_the_reach_and_the_limit() -> None:
    with pytest.raises(UnreachableError) as err:
        solve_dls(REACTOR_DH, np.array([0.8, 0.0, 0.2]), None, np.zeros(5))
    assert err.value.distance_m > 0.8 and "position error" in str(err.value)
    narrow = REACTOR_DH.with_limits({"shoulder_yaw": (-0.5, 0.5)})
    with pytest.raises(JointLimitError) as err:
        solve_dls(narrow, np.array([0.0, 0.25, 0.2]), None, np.zeros(5))
    assert err.value.joint == "shoulder_yaw" and "shoulder_yaw pinned at 0.5000" in str(err.value), str(err.value)


def test_without_limits_every_target_has_four_solutions() -> None:
    """Two elbows times two yaw branches, generically; the limits are what thin them out."""
    free = DHChain(tuple(DHRow(**{**r.__dict__, "lower": -math.inf, "upper": math.inf}) for r in REACTOR_DH.rows),
                   REACTOR_DH.base, REACTOR_DH.tool)
    ik = YawPitchArmIK(free)
    rng = np.random.default_rng(SEED + 11)
    for q in rng.uniform(-3.0, 3.0, size=(500, 5)):
        target, _ = ik.task(q)
        sols = ik.solve(target)
        assert len(sols) == 4 and sorted((s.flipped, s.elbow) for s in sols) == \
            [(False, "down"), (False, "up"), (True, "down"), (True, "up")], (q.tolist(), sols)
        for s in sols:
            assert np.abs(free.fk(s.q_rad)[:3, 3] - target.position_m).max() < 1e-9
            assert np.all(np.abs(s.q_rad) <= math.pi)


# --- the thesis's joint angles in the URDF's ------------------------------------------------------

N_MAP = 3000


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angle between unit vectors, row by row (accurate near 0 and pi)."""
    return np.arctan2(np.linalg.norm(np.cross(u, v), axis=-1), np.einsum("ni,ni->n", u, v))


def _urdf_shape(robot: RobotModel, Q_arm: np.ndarray) -> dict[str, np.ndarray]:
    """Link directions of the URDF arm through Pinocchio: the pitch axis, the in-plane directions
    shoulder -> elbow -> wrist pitch -> tool point (lateral offsets along the pitch axis removed), the
    tool's approach (x) and in-plane (z) axes; and the tool point."""
    m, d = robot.model, robot.model.createData()
    jids = [m.getJointId(n) for n in REACTOR_DH.joint_names]
    out = {k: np.empty((len(Q_arm), 3)) for k in ("yaw", "pitch", "upper", "fore", "wrist", "approach", "tool_z", "p")}
    for k, qa in enumerate(Q_arm):
        q = np.zeros(robot.nv)
        q[:5] = qa
        pin.framesForwardKinematics(m, d, q)
        o = [d.oMi[j] for j in jids]
        tool = d.oMf[robot.tool_frame_id]
        out["yaw"][k] = o[0].rotation @ [0, 0, 1]            # the URDF's axes, local: yaw 0 0 1,
        a = o[1].rotation @ [0, 0, -1]                        # shoulder 0 0 -1
        out["pitch"][k] = a
        S, El, W, T = o[1].translation, o[2].translation, o[3].translation, tool.translation

        out["upper"][k], out["fore"][k], out["wrist"][k] = (v - (v @ a) * a for v in (El - S, W - El, T - W))
        out["approach"][k], out["tool_z"][k], out["p"][k] = tool.rotation[:, 0], tool.rotation[:, 2], T
    for key in ("upper", "fore", "wrist"):
        out[key] = _unit(out[key])
    return out


def _thesis_shape(Q_thesis: np.ndarray) -> dict[str, np.ndarray]:
    """The same directions from the thesis's own DH frames (Table 1 lengths, Table 2 angles)."""
    F = THESIS_DH.frames(Q_thesis)
    return {"yaw": F[:, 0, :3, 2], "pitch": F[:, 1, :3, 2], "upper": F[:, 2, :3, 0], "fore": F[:, 3, :3, 0],
            "wrist": F[:, 4, :3, 2], "approach": F[:, 4, :3, 2], "tool_z": F[:, 5, :3, 0], "p": F[:, 5, :3, 3]}


def _shape_errors(robot: RobotModel, Q_thesis: np.ndarray, joint_map: JointMap) -> dict[str, np.ndarray]:
    th, ur = _thesis_shape(Q_thesis), _urdf_shape(robot, joint_map.to_model(Q_thesis))
    # the thesis's pitch axes point along -y where the URDF's point along +y (alpha_1 = +90 deg)
    ur["pitch"] = -ur["pitch"]
    return {k: _angle(th[k], ur[k]) for k in th if k != "p"}


def test_thesis_angles_through_the_map_give_the_thesis_arm_shape(robot: RobotModel) -> None:
    """The thesis's FK with its own parameters and the URDF's through THESIS_TO_URDF: the same link
    directions at 3000 seeded configurations (every angle in [-pi, pi], limits aside), to 1e-12; the
    tool points differ by exactly the link-length differences along those directions."""
    rng = np.random.default_rng(SEED + 20)
    Q = rng.uniform(-math.pi, math.pi, size=(N_MAP, 5))
    err = _shape_errors(robot, Q, THESIS_TO_URDF)
    for k, e in err.items():
        assert e.max() < 1e-12, f"{k}: {e.max():.3g} rad at thesis q={Q[int(np.argmax(e))].tolist()}"
    # positions: thesis tool point - URDF tool point = the length differences along the shared
    # directions; the lateral offsets sit on the pitch axis (thesis d_2 at the shoulder along its
    # z_1, the URDF's 1.75 mm at the wrist along its +y pitch axis, i.e. -z_1)
    F = THESIS_DH.frames(Q)
    ur = _urdf_shape(robot, THESIS_TO_URDF.to_model(Q))
    th_rows, ur_rows = THESIS_DH.rows, REACTOR_DH.rows
    expected = ((th_rows[0].d_m - ur_rows[0].d_m) * F[:, 0, :3, 2]
                + (th_rows[1].a_m - ur_rows[1].a_m) * F[:, 2, :3, 0]
                + (th_rows[2].a_m - ur_rows[2].a_m) * F[:, 3, :3, 0]
                + (th_rows[4].d_m - ur_rows[4].d_m) * F[:, 4, :3, 2]
                + (th_rows[1].d_m + ur_rows[3].d_m) * F[:, 1, :3, 2])
    gap = F[:, 5, :3, 3] - ur["p"]
    np.testing.assert_allclose(gap, expected, atol=1e-12)
    # ... which is up to 0.19 m: the shapes agree, the sizes do not
    assert 0.1 < np.linalg.norm(gap, axis=1).max() < 0.2


def test_the_raw_angles_and_the_other_roll_zero_are_told_apart(robot: RobotModel) -> None:
    """The test above can fail: the thesis's angles applied raw bend the arm elsewhere; the roll's
    other in-plane zero (offset pi) keeps every link direction and flips only the tool's in-plane
    axis, which is the one thing the thesis leaves open (the assumption in docs/kinematics.md)."""
    rng = np.random.default_rng(SEED + 21)
    Q = rng.uniform(-math.pi, math.pi, size=(200, 5))
    raw = _shape_errors(robot, Q, JointMap(THESIS_TO_URDF.joint_names, (0.0,) * 5, (1,) * 5))
    for k in ("upper", "fore", "wrist", "tool_z"):
        assert np.median(raw[k]) > 0.5 and raw[k].max() > 2.5, (k, np.median(raw[k]), raw[k].max())
    other = JointMap(THESIS_TO_URDF.joint_names, THESIS_TO_URDF.offset_rad[:4] + (math.pi,), THESIS_TO_URDF.sign)
    err = _shape_errors(robot, Q, other)
    assert max(err[k].max() for k in ("yaw", "pitch", "upper", "fore", "wrist", "approach")) < 1e-12
    np.testing.assert_allclose(err["tool_z"], math.pi, atol=1e-7)


def test_joint_map_values_and_round_trip() -> None:
    # the offsets are the URDF's elbow geometry: atan2(0.1445, 0.0385) and the wrist's quarter turn
    np.testing.assert_allclose(THESIS_TO_URDF.offset_rad, [0, 1.3104093, -1.3104093, math.pi / 2, 0], atol=1e-7)
    assert THESIS_TO_URDF.sign == (1, -1, -1, -1, 1)
    rng = np.random.default_rng(SEED + 22)
    Q = rng.uniform(-3, 3, size=(100, 5))
    np.testing.assert_allclose(THESIS_TO_URDF.from_model(THESIS_TO_URDF.to_model(Q)), Q, atol=1e-15)
    lo, hi = THESIS_TO_URDF.interval_to_model(-np.ones(5), np.ones(5))
    np.testing.assert_allclose(lo, [-1, 0.3104093, -2.3104093, math.pi / 2 - 1, -1], atol=1e-7)
    np.testing.assert_allclose(hi, [1, 2.3104093, -0.3104093, math.pi / 2 + 1, 1], atol=1e-7)
    with pytest.raises(ValueError, match="expected 5 angles"):
        THESIS_TO_URDF.to_model(np.zeros(6))
    # the thesis's zero pose in the URDF: the elbow line level, forearm in line, wrist link down
    T = REACTOR_DH.fk(THESIS_TO_URDF.to_model(np.zeros(5)))
    np.testing.assert_allclose(T[:3, 0], [0, 0, -1], atol=1e-15)


# --- the thesis's Table 1 against its printed A-matrices ------------------------------------------

def _printed_a_matrices(q: np.ndarray, d1: float = 3.0) -> dict[int, np.ndarray]:
    """A_k^0 (top three rows, cm) as the thesis prints them in sec. 2.5, numbers and all; A_1^0 has
    d_1 as a symbol, given here."""
    c1, c2, c3, c4, c5 = np.cos(q)
    s1, s2, s3, s4, s5 = np.sin(q)
    c234, s234 = math.cos(q[1] + q[2] + q[3]), math.sin(q[1] + q[2] + q[3])
    s23 = math.sin(q[1] + q[2])
    p3 = [4 * s1 + 15 * c1 * c2 + 15 * c1 * c2 * c3 - 15 * c1 * s2 * s3,
          15 * c2 * s1 - 4 * c1 - 15 * s1 * s2 * s3 + 15 * c2 * c3 * s1,
          15 * s2 * c3 + 15 * s2 + 3]
    px = (4 * s1 + 15 * c1 * c2 + 8 * c4 * (c1 * c2 * s3 + c1 * c3 * s2) + 8 * s4 * (c1 * c2 * c3 - c1 * s2 * s3)
          + 15 * c1 * c2 * c3 - 15 * c1 * s2 * s3)
    py = (-4 * c1 + 15 * s1 * c2 + 8 * c4 * (s1 * c2 * s3 + s1 * c3 * s2) + 8 * s4 * (s1 * s2 * s3 - s1 * c2 * s3)
          + 15 * c1 * c2 * c3 - 15 * c1 * s2 * s3)
    pz = 15 * s23 - 8 * c234 + 15 * s23          # "15 s_23 - 8 c_234 + 15 s_2+3"
    return {
        1: np.array([[c1, 0, s1, 0], [s1, 0, -c1, 0], [0, 1, 0, d1]]),
        2: np.array([[c1 * c2, -c1 * s2, s1, 4 * s1 + 15 * c1 * c2], [c2 * s1, -s1 * s2, -c1, 15 * c2 * s1 - 4 * c1],
                     [s2, c2, 0, 15 * s2 + 3]]),
        3: np.array([[c1 * c2 * c3, -c1 * s2 * c3, s1, p3[0]], [c2 * c3 * s1, -s1 * s2 * c3, -c1, p3[1]],
                     [s2 * c3, c2 * c3, 0, p3[2]]]),
        4: np.array([[c1 * c2 * c3 * c4, s1, c1 * s2 * c3 * c4, p3[0]],
                     [c2 * c3 * c4 * s1, -c1, s2 * c3 * c4 * s1, p3[1]],
                     [s2 * c3 * c4, 0, -c2 * c3 * c4, p3[2]]]),
        5: np.array([[s1 * s5 + c1 * c5 * c234, c5 * s1 - c234 * c1 * s5, c1 * s234, px],
                     [c234 * s1, -c1, s234 * s1, py], [s234, 0, -c234, pz]]),
    }


def _thesis_chain_cm(d1: float, d2: float, a2: float, a3: float, d5: float) -> DHChain:
    """Table 2's shape with the given lengths (cm, so the numbers read as the thesis prints them)."""
    lengths = {0: (0, d1), 1: (a2, d2), 2: (a3, 0), 3: (0, 0), 4: (0, d5)}
    return DHChain(tuple(DHRow(r.joint, lengths[i][0], r.alpha_rad, lengths[i][1])
                         for i, r in enumerate(THESIS_DH.rows)))


def _mismatches(chain: DHChain, Q: np.ndarray, tol: float = 1e-9) -> set[tuple[int, int, int]]:
    """(k, row, column) of every printed A_k^0 entry that differs from the chain's frame k somewhere in Q."""
    bad = set()
    for q in Q:
        F = chain.frames(q)
        for k, A in _printed_a_matrices(q, chain.rows[0].d_m).items():
            for r, c in zip(*np.nonzero(np.abs(A - F[k, :3, :]) > tol), strict=False):
                bad.add((k, int(r), int(c)))
    return bad


# Where the printed matrices break the DH product even with their own numbers: A_3^0's rotation
# (c2c3 for c23) and z (15 s2c3 for 15 s23), A_4^0's first and third columns and z, A_5^0's second and
# third rows past the approach column (A_4^0's at q_5 = 0) and P_y, P_z.
PRINTED_TYPOS = ({(3, r, c) for r in range(3) for c in range(2)} | {(3, 2, 3)}
                 | {(4, r, c) for r in range(3) for c in (0, 2)} | {(4, 2, 3)}
                 | {(5, 1, 0), (5, 1, 1), (5, 2, 0), (5, 2, 1), (5, 1, 3), (5, 2, 3)})


def test_table1_and_the_printed_a_matrices_disagree_exactly_here() -> None:
    rng = np.random.default_rng(SEED + 23)
    Q = rng.uniform(-math.pi, math.pi, size=(40, 5))
    # the lengths the printed matrices use, fitted from the entries that have the DH form
    rows_a2, rhs_a2, rows_a3, rhs_a3, rows_d5, rhs_d5 = [], [], [], [], [], []
    for q in Q:
        c1, c2, s1, s2 = math.cos(q[0]), math.cos(q[1]), math.sin(q[0]), math.sin(q[1])
        c23, s234 = math.cos(q[1] + q[2]), math.sin(q[1] + q[2] + q[3])
        A = _printed_a_matrices(q)
        # A_2^0 position = (a2 c1c2 + d2 s1, a2 s1c2 - d2 c1, a2 s2 + d1): unknowns (d1, d2, a2)
        rows_a2 += [[0, s1, c1 * c2], [0, -c1, s1 * c2], [1, 0, s2]]
        rhs_a2 += list(A[2][:, 3])
        # A_3^0 x and y add a3 c1 c23 and a3 s1 c23 to A_2^0's; A_5^0's P_x adds d5 c1 s234 to A_3^0's x
        rows_a3 += [[c1 * c23], [s1 * c23]]
        rhs_a3 += list(A[3][:2, 3] - A[2][:2, 3])
        rows_d5.append([c1 * s234])
        rhs_d5.append(A[5][0, 3] - A[3][0, 3])
    def fit(M: list, b: list) -> tuple:
        return np.linalg.lstsq(np.array(M, float), np.array(b), rcond=None)

    (d1, d2, a2), res_a2, *_ = fit(rows_a2, rhs_a2)
    (a3,), res_a3, *_ = fit(rows_a3, rhs_a3)
    (d5,), res_d5, *_ = fit(rows_d5, rhs_d5)
    assert max(res_a2[0], res_a3[0], res_d5[0]) < 1e-20            # they are exactly of that form
    printed = {"d1": 3.0, "d2": 4.0, "a2": 15.0, "a3": 15.0, "d5": 8.0}
    np.testing.assert_allclose([d1, d2, a2, a3, d5], list(printed.values()), atol=1e-12)
    table1 = {"d1": THESIS_DH.rows[0].d_m * 100, "d2": THESIS_DH.rows[1].d_m * 100, "a2": THESIS_DH.rows[1].a_m * 100,
              "a3": THESIS_DH.rows[2].a_m * 100, "d5": THESIS_DH.rows[4].d_m * 100}
    np.testing.assert_allclose(list(table1.values()), [4.0, 3.97, 14.611, 14.551, 4.6], atol=1e-12)
    assert all(printed[k] != table1[k] for k in printed)              # every length differs
    # with their own numbers, the matrices break the DH product in exactly these entries ...
    assert _mismatches(_thesis_chain_cm(**printed), Q) == PRINTED_TYPOS
    # ... with Table 1's, also in every position entry that has a number in it
    positions = {(k, r, 3) for k in range(2, 6) for r in range(3)}
    assert _mismatches(_thesis_chain_cm(**table1), Q) == PRINTED_TYPOS | positions
    # A_5^0's wrong rotation entries are A_4^0's columns: right at q_5 = 0 only
    Q0 = Q.copy()
    Q0[:, 4] = 0.0
    assert {e for e in _mismatches(_thesis_chain_cm(**printed), Q0) if e[0] == 5} == {(5, 1, 3), (5, 2, 3)}


# --- the IK from the robot model: the DH chain derived from the URDF ---------------------------------

def _rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    R: np.ndarray = np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * k @ k
    return R


def _screw_fk(axes: list[JointAxis], T0: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Product of exponentials about the zero-pose axis lines: an FK that knows nothing of DH."""
    T = np.eye(4)
    for ax, v in zip(axes, q, strict=True):
        M = np.eye(4)
        if ax.prismatic:
            M[:3, 3] = ax.direction * v
        else:
            R = _rodrigues(ax.direction, float(v))
            M[:3, :3], M[:3, 3] = R, ax.point_m - R @ ax.point_m
        T = T @ M
    out: np.ndarray = T @ T0
    return out


def test_chain_from_axes_reproduces_any_serial_arm() -> None:
    """Random axis lines (skew, parallel, intersecting, collinear, a prismatic joint) and tool pose:
    the derived DH chain's FK equals the screw FK at every seeded configuration, to 1e-12."""
    rng = np.random.default_rng(SEED + 30)
    for trial in range(40):
        n = int(rng.integers(1, 8))
        axes: list[JointAxis] = []
        for i in range(n):
            d = rng.normal(size=3)
            p = rng.normal(size=3) * 0.2
            kind = rng.integers(0, 4) if i else 0
            if kind == 1:            # parallel to the previous axis
                d = axes[-1].direction.copy()
            elif kind == 2:          # through a point of the previous axis
                p = axes[-1].point_m + 0.1 * axes[-1].direction
            elif kind == 3 and i:    # the previous axis itself
                d, p = axes[-1].direction.copy(), axes[-1].point_m + 0.05 * axes[-1].direction
            axes.append(JointAxis(f"j{i}", p, d / np.linalg.norm(d), prismatic=bool(rng.random() < 0.15)))
        T0 = homogeneous(rot_z(rng.normal()) @ rot_y(rng.normal()) @ rot_x(rng.normal()), rng.normal(size=3) * 0.3)
        chain = chain_from_axes(axes, T0)
        assert [r.prismatic for r in chain.rows] == [a.prismatic for a in axes]
        for q in rng.uniform(-3.0, 3.0, size=(25, n)):
            np.testing.assert_allclose(chain.fk(q), _screw_fk(axes, T0, q), atol=1e-12, err_msg=f"trial {trial}")


def test_the_reactors_derived_chain_is_reactor_dh(robot: RobotModel) -> None:
    """The chain arm_ik derives from the Reactor's URDF is the hand-written table: every parameter,
    the base and the tool to 1e-12 (so its FK matches Pinocchio like the table's does, above)."""
    chain = chain_from_model(robot)
    assert chain.joint_names == REACTOR_DH.joint_names
    for got, want in zip(chain.rows, REACTOR_DH.rows, strict=True):
        assert got.joint == want.joint and got.prismatic == want.prismatic
        np.testing.assert_allclose([got.a_m, got.alpha_rad, got.d_m, got.theta_offset_rad, got.lower, got.upper],
                                   [want.a_m, want.alpha_rad, want.d_m, want.theta_offset_rad, want.lower, want.upper],
                                   atol=1e-12, err_msg=got.joint)
    np.testing.assert_allclose(chain.base, REACTOR_DH.base, atol=1e-12)
    np.testing.assert_allclose(chain.tool, REACTOR_DH.tool, atol=1e-12)
    ik = arm_ik(robot)
    assert isinstance(ik, YawPitchArmIK)
    ref = YawPitchArmIK(REACTOR_DH)
    rng = np.random.default_rng(SEED + 31)
    for q in rng.uniform(REACTOR_DH.lower, REACTOR_DH.upper, size=(200, 5)):
        target, _ = ref.task(q)
        a, b = ik.solve(target), ref.solve(target)
        assert len(a) == len(b)
        for s, t in zip(a, b, strict=True):
            np.testing.assert_allclose(s.q_rad, t.q_rad, atol=1e-9)


def test_check_chain_names_the_joint_where_it_breaks(robot: RobotModel) -> None:
    check_chain(REACTOR_DH, robot)   # the table passes
    rows = list(REACTOR_DH.rows)
    rows[1] = DHRow(**{**rows[1].__dict__, "a_m": rows[1].a_m + 1e-6})   # the upper arm 1 um long: moves the elbow axis
    with pytest.raises(KinematicsError, match="breaks at joint 'elbow_pitch'"):
        check_chain(DHChain(tuple(rows), REACTOR_DH.base, REACTOR_DH.tool), robot)
    rows = list(REACTOR_DH.rows)
    rows[3] = DHRow(**{**rows[3].__dict__, "alpha_rad": rows[3].alpha_rad + 1e-6})
    with pytest.raises(KinematicsError, match="breaks at joint 'wrist_roll'"):
        check_chain(DHChain(tuple(rows), REACTOR_DH.base, REACTOR_DH.tool), robot)
    with pytest.raises(KinematicsError, match="breaks at the tool frame 'tool_link'"):
        moved = REACTOR_DH.tool @ homogeneous(None, [0.0, 0.0, 1e-6])
        check_chain(DHChain(REACTOR_DH.rows, REACTOR_DH.base, moved), robot)


def test_a_mimic_between_base_and_tool_is_refused() -> None:
    finger = RobotModel(CFG.robot.urdf_path, "gripper_finger_right_link")
    with pytest.raises(KinematicsError, match="joint 'gripper_mimic' between the base and the tool frame "
                                              "'gripper_finger_right_link' is not actuated"):
        arm_ik(finger)


def _urdf(tmp_path: object, text: str, name: str) -> RobotModel:
    from pathlib import Path
    path = Path(str(tmp_path)) / f"{name}.urdf"
    path.write_text(text)
    return RobotModel(path, "flange")


def test_another_arm_gets_the_numerical_ik(tmp_path: object) -> None:
    """The 6-DOF arm of tests/test_integration.py (yaw, two pitches, roll, pitch, roll): not the
    Reactor's shape, so NumericArmIK on its derived chain; its tool-down solutions put Pinocchio's
    tool frame on the target to 1e-9."""
    from tests.test_integration import arm6_urdf
    model = _urdf(tmp_path, arm6_urdf(), "arm6")
    ik = arm_ik(model)
    assert isinstance(ik, NumericArmIK) and ik.chain.joint_names == model.joint_names
    rng = np.random.default_rng(SEED + 32)
    q_prev = None
    for _ in range(30):
        p = np.array([rng.uniform(0.15, 0.3), rng.uniform(-0.15, 0.15), rng.uniform(0.05, 0.2)])
        target = ToolTarget(p, math.pi / 2, float(rng.uniform(-1.0, 1.0)))
        s = ik.solve(target)[0] if q_prev is None else ik.solve_nearest(target, q_prev)
        q_prev = s.q_rad
        M = model.tool_pose(s.q_rad)
        R = rot_z(math.atan2(p[1], p[0])) @ rot_y(math.pi / 2) @ rot_x(target.roll_rad)
        assert math.isclose(s.heading_rad, math.atan2(p[1], p[0]), abs_tol=1e-12)
        np.testing.assert_allclose(M.translation, p, atol=1e-9)
        np.testing.assert_allclose(M.rotation, R, atol=1e-8)
        ik.chain.check_limits(s.q_rad)
    with pytest.raises(UnreachableError):
        ik.solve(ToolTarget(np.array([2.0, 0.0, 0.1]), math.pi / 2, 0.0))


def test_a_five_joint_arm_of_another_shape_is_refused(tmp_path: object) -> None:
    """The 6-DOF arm with its last joint fixed: yaw, pitch, pitch, roll, pitch. No closed form, too few
    joints for the numerical solver's full pose; the refusal says both."""
    from tests.test_integration import arm6_urdf
    text = arm6_urdf().replace('<joint name="joint_6" type="revolute">', '<joint name="joint_6" type="fixed">')
    model = _urdf(tmp_path, text, "arm5")
    assert model.joint_names == [f"joint_{i}" for i in range(1, 6)]
    with pytest.raises(KinematicsError, match=r"no IK for the arm \['joint_1', .*'joint_5'\]: it is not a "
                                              r"yaw-pitch-pitch-pitch-roll arm \(joint_4: axis .* is not parallel"):
        arm_ik(model)
