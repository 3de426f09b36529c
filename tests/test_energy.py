"""Energy-optimal trajectories (services.planner.energy) and the planner's "energy" profile.

The parameterisation meets its boundary conditions and its closed form; solved trajectories stay
inside every limit when checked independently (RobotModel's inverse dynamics, 2001 samples) over
seeded random moves; the analytic gradients agree with finite differences; infeasible requests say
which constraint binds and the shortest tf, and that tf works; the thesis's Table 4 move, mapped into
the URDF's angles, is refused by joint and clamped; the sweep's trend against tf holds on a reduced
case, and the thesis's own Table 6 coefficients give its up-and-down; the profile goes through
plan_segment and the controller in closed loop with the sim.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace
from itertools import pairwise

import numpy as np
import pinocchio as pin
import pytest

from services.controller.core import JointController, check_trajectory
from services.planner import energy as E
from services.planner.core import plan_segment
from services.planner.limits import Limits, PlanningError
from services.sim.core import Simulator
from shared.config import load
from shared.messages import Time, TrajectoryStatus
from shared.robot import RobotModel

CFG = load()
SEED = 4242
TABLE4_Q0 = np.array([0.7071, 1.7071, 1.7071, 1.7071, 1.7071])     # the thesis's angles
TABLE4_Q1 = np.array([1.7070, 1.2217, 1.2217, 1.2217, 1.2217])
FAST = E.EnergyOptions(nodes=10, kinematic_grid=8, verify_factor=10)   # small grids: tests stay quick


def table4_move(robot: RobotModel) -> E.ThesisMove:
    """Table 4's move through THESIS_TO_URDF, the gripper where the launch file starts it."""
    return E.thesis_move(robot, TABLE4_Q0, TABLE4_Q1, robot.vector(CFG.robot.initial_position),
                         E.EnergyLimits.thesis(robot))


def table4(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """Table 4's move in the URDF's angles, as mapped (outside the limits)."""
    move = table4_move(robot)
    return move.q0_mapped, move.q1_mapped


def table4_variant(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """The nearest valid move: each joint outside the limits clamped onto them (what the sweep runs)."""
    move = table4_move(robot)
    return move.q0, move.q1


def random_move(robot: RobotModel, rng: np.random.Generator, lim: E.EnergyLimits) -> tuple[np.ndarray, np.ndarray]:
    q0 = rng.uniform(lim.lower, lim.upper)
    # moves of every size: a full sweep or a nudge
    q1 = np.clip(q0 + rng.uniform(-1, 1, robot.nv) * (lim.upper - lim.lower) * rng.choice([0.05, 0.3, 1.0]),
                 lim.lower, lim.upper)
    return q0, q1


def independent_check(robot: RobotModel, traj: E.EnergyTrajectory, lim: E.EnergyLimits, where: str) -> None:
    """Limits on 2001 samples with RobotModel's own inverse dynamics (not the module's)."""
    t = np.linspace(0, traj.tf_s, 2001)
    q, v, a = traj.sample(t)
    tau = np.array([robot.inverse_dynamics(q[k], v[k], a[k]) for k in range(len(t))])
    assert np.all(q >= lim.lower - 1e-12) and np.all(q <= lim.upper + 1e-12), \
        f"{where}: position outside by {max((lim.lower - q).max(), (q - lim.upper).max()):.3e}"
    assert np.all(np.abs(v) <= lim.velocity * (1 + 1e-12)), f"{where}: |qd|/limit {(np.abs(v) / lim.velocity).max():.9f}"
    assert np.all(np.abs(tau) <= lim.effort), f"{where}: |tau|/limit {(np.abs(tau) / lim.effort).max():.6f}"
    if lim.acceleration is not None:
        assert np.all(np.abs(a) <= lim.acceleration * (1 + 1e-12)), where
    # rest to rest, from q0 to q1
    for k, q_end in ((0, traj.q0), (-1, traj.q1)):
        np.testing.assert_allclose(q[k], q_end, atol=1e-12, err_msg=where)
        np.testing.assert_allclose(v[k], 0, atol=1e-12, err_msg=where)
        np.testing.assert_allclose(a[k], 0, atol=1e-10, err_msg=where)


# --- the parameterisation ---
def test_boundary_conditions_and_the_closed_form(robot: RobotModel) -> None:
    rng = np.random.default_rng(SEED)
    for trial in range(20):
        q0, q1 = rng.uniform(robot.lower, robot.upper), rng.uniform(robot.lower, robot.upper)
        tf = rng.uniform(0.3, 6.0)
        w = rng.normal(size=(robot.nv, 2))
        traj = E.EnergyTrajectory(robot.joint_names, q0, q1, tf, w, "electrical", None, None, None, None, 0, 0, 0, True, "")
        where = f"trial {trial}: q0={q0.tolist()} q1={q1.tolist()} tf={tf} w={w.tolist()}"
        q, v, a, _ = traj.sample(np.array([0.0, tf]), order=3)
        np.testing.assert_allclose(q, [q0, q1], atol=1e-11, err_msg=where)
        np.testing.assert_allclose(v, 0, atol=1e-10, err_msg=where)
        np.testing.assert_allclose(a, 0, atol=1e-9, err_msg=where)
        # the coefficients in t evaluate to the same trajectory ...
        c = traj.t_coefficients
        t = rng.uniform(0, tf, 7)
        np.testing.assert_allclose(np.polynomial.polynomial.polyval(t, c.T).T, traj.sample(t)[0], atol=1e-9,
                                   err_msg=where)
        # ... and, given the two free ones (t^7, t^6), the rest follow from the boundary conditions
        x7, x6 = traj.thesis_coefficients.T
        np.testing.assert_array_equal(c[:, 1:3], 0.0)           # qd(0) = qdd(0) = 0
        np.testing.assert_allclose(c[:, 0], q0, atol=1e-12)
        M = np.array([[tf ** 3, tf ** 4, tf ** 5], [3 * tf ** 2, 4 * tf ** 3, 5 * tf ** 4], [6 * tf, 12 * tf ** 2, 20 * tf ** 3]])
        rhs = np.stack([q1 - q0 - x7 * tf ** 7 - x6 * tf ** 6, -7 * x7 * tf ** 6 - 6 * x6 * tf ** 5,
                        -42 * x7 * tf ** 5 - 30 * x6 * tf ** 4])
        np.testing.assert_allclose(np.linalg.solve(M, rhs).T, c[:, 3:6], rtol=1e-8, atol=1e-9, err_msg=where)


def test_exact_extrema_of_polynomials() -> None:
    rng = np.random.default_rng(SEED + 1)
    C = rng.normal(size=(100, 8)) * rng.uniform(0.01, 100, (100, 1))
    mn, _, mx, s_mx = E._extrema_batch(C)
    s = np.linspace(0, 1, 20001)
    V = np.polynomial.polynomial.polyval(s, C.T)
    # never below what a dense scan sees, and attained where it says
    assert np.all(mx >= V.max(axis=1) - 1e-12 * np.abs(V).max(axis=1)), C[np.argmin(mx - V.max(axis=1))].tolist()
    assert np.all(mn <= V.min(axis=1) + 1e-12 * np.abs(V).max(axis=1))
    np.testing.assert_allclose(np.polynomial.polynomial.polyval(s_mx, C.T).diagonal(), mx, rtol=1e-12, atol=1e-12)


def test_servo_electrics(robot: RobotModel) -> None:
    el = E.ServoElectrics()
    assert el.resistance_ohm == pytest.approx(8.0)
    # the stall point: 1.5 N m at the horn draws 1.5 A
    assert el.current_a(np.array([1.5]), np.array([1]))[0] == pytest.approx(1.5)
    assert el.back_emf_v_s_per_rad == pytest.approx(12 / (59 * 2 * np.pi / 60 * 254))
    counts = E.servo_counts(robot)
    np.testing.assert_array_equal(counts, [1, 2, 2, 1, 1, 0])     # mirrored pairs on shoulder and elbow
    np.testing.assert_allclose(el.copper_coefficient(counts), [8, 4, 4, 8, 8, 0])
    m = E.measure_energy(np.array([0.0, 1.0]), np.array([[1.0, -2.0], [1.0, -2.0]]), np.array([[0.5, 0.5], [0.5, 0.5]]),
                         np.array([8.0, 0.0]))
    # joint 1 drives (0.5 W) and burns 8 * 0.25 = 2 W; joint 2 brakes (-1 W), returning nothing
    assert (m.positive_work_j, m.net_work_j, m.copper_loss_j, m.electrical_j) == pytest.approx((0.5, -0.5, 2.0, 2.5))
    assert (m.mean_electrical_w, m.peak_electrical_w, m.mean_positive_w, m.peak_positive_w) == pytest.approx(
        (2.5, 2.5, 0.5, 0.5))
    # mean and peak differ once the power varies: 0 W, then 3 W, then 0 W over 2 s
    t = np.array([0.0, 1.0, 2.0])
    m = E.measure_energy(t, np.array([[0.0], [1.0], [0.0]]), np.array([[0.0], [3.0], [0.0]]), np.zeros(1))
    assert (m.positive_work_j, m.mean_positive_w, m.peak_positive_w, m.peak_electrical_w) == pytest.approx(
        (3.0, 1.5, 3.0, 3.0))


# --- solving ---
def test_random_moves_stay_inside_every_limit(robot: RobotModel) -> None:
    rng = np.random.default_rng(SEED + 2)
    thesis = E.EnergyLimits.thesis(robot)
    for trial in range(20):
        lim = thesis if trial % 2 else E.EnergyLimits.for_model(robot)
        opt = replace(FAST, objective=E.OBJECTIVES[trial % 3], monotone=trial % 4 == 3)
        q0, q1 = random_move(robot, rng, lim)
        if trial == 5:                         # a start on a position limit
            q0[2] = lim.upper[2]
        tf_min = E.kinematic_tf_min(robot, q0, q1, lim, opt).tf_s
        tf = max(tf_min * rng.uniform(1.0, 2.0), 0.05)
        where = f"trial {trial} ({opt.objective}, monotone={opt.monotone}): q0={q0.tolist()} q1={q1.tolist()} tf={tf}"
        traj = E.solve(robot, q0, q1, tf, lim, opt)
        assert traj.verification.ok and not traj.verification.violations, where
        independent_check(robot, traj, lim, where)
        if opt.monotone:
            v = traj.sample(np.linspace(0, tf, 2001))[1]
            assert np.all(v * np.sign(q1 - q0) >= -1e-12), f"{where}: a joint moves backwards"


def test_the_optimum_beats_the_quintic(robot: RobotModel) -> None:
    q0, q1 = table4_variant(robot)
    lim = E.EnergyLimits.thesis(robot)
    for objective in ("electrical", "positive_work"):
        opt = replace(FAST, objective=objective)
        traj = E.solve(robot, q0, q1, 2.5, lim, opt)
        quintic = E._solve(robot, q0, q1, 2.5, lim, replace(opt, rounds=1, max_iter=0), None)[0]
        assert traj.measures.get(objective) <= quintic.measures.get(objective) + 1e-9, objective
        assert np.abs(traj.w).max() > 1e-3, f"{objective}: nothing was optimised"


def potential(robot: RobotModel, q: np.ndarray) -> float:
    """m g z of the whole arm, from Pinocchio's model with the mimic finger as a joint of its own
    (the Reactor's second finger copies the gripper joint, multiplier 1, offset 0)."""
    free = pin.buildModelFromUrdf(str(robot.urdf_path), False)
    assert [free.names[i] for i in range(1, free.njoints)] == robot.joint_names + ["gripper_mimic"]
    return float(pin.computePotentialEnergy(free, free.createData(), np.r_[q, q[-1]]))


def test_net_work_is_the_change_of_potential_energy(robot: RobotModel) -> None:
    """No friction in the model: rest to rest, the net work of the torques is m g dz, whatever the path."""
    rng = np.random.default_rng(SEED + 3)
    lim = E.EnergyLimits.for_model(robot)
    for trial in range(6):
        q0, q1 = random_move(robot, rng, lim)
        tf = max(E.kinematic_tf_min(robot, q0, q1, lim, FAST).tf_s * 1.3, 0.5)   # well clear of the torque limits
        traj = E.solve(robot, q0, q1, tf, lim, FAST)
        t = np.linspace(0, traj.tf_s, 4001)
        q, v, a = traj.sample(t)
        tau = np.array([robot.inverse_dynamics(q[k], v[k], a[k]) for k in range(len(t))])
        net = E.measure_energy(t, v, tau, np.zeros(robot.nv)).net_work_j
        dU = potential(robot, q1) - potential(robot, q0)
        assert net == pytest.approx(dU, abs=1e-5), f"trial {trial}: q0={q0.tolist()} q1={q1.tolist()}"
        # and the solver's own measure (its verification grid) agrees to the quadrature error
        assert traj.measures.net_work_j == pytest.approx(dU, abs=2e-3 * max(1.0, abs(dU)))


def test_gradients_match_finite_differences(robot: RobotModel) -> None:
    rng = np.random.default_rng(SEED + 4)
    h = 1e-6
    for trial in range(6):
        q0, q1 = rng.uniform(robot.lower, robot.upper), rng.uniform(robot.lower, robot.upper)
        tf = rng.uniform(0.8, 3.0)
        w = rng.normal(size=(robot.nv, 2)) * 0.1
        w[5] = 0.0                                        # the gripper is not optimised
        for objective in E.OBJECTIVES:
            opt = replace(FAST, objective=objective)
            f, g = E.objective_and_gradient(robot, q0, q1, tf, w, opt, smoothing_w=1e-2)
            fd = np.zeros_like(w)
            for j in range(5):
                for m in range(2):
                    d = np.zeros_like(w)
                    d[j, m] = h
                    fd[j, m] = (E.objective_and_gradient(robot, q0, q1, tf, w + d, opt, smoothing_w=1e-2)[0]
                                - E.objective_and_gradient(robot, q0, q1, tf, w - d, opt, smoothing_w=1e-2)[0]) / (2 * h)
            np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7 * max(1.0, abs(f)),
                                       err_msg=f"trial {trial} {objective}: q0={q0.tolist()} q1={q1.tolist()} tf={tf}")
        # the torque constraints' Jacobian, and the torques themselves against RobotModel
        s = rng.uniform(0, 1, 5)
        tau, J = E.torques_and_jacobian(robot, q0, q1, tf, w, s)
        traj = E.EnergyTrajectory(robot.joint_names, q0, q1, tf, w, "", None, None, None, None, 0, 0, 0, True, "")
        q, v, a = traj.sample(s * tf)
        np.testing.assert_allclose(tau, [robot.inverse_dynamics(q[k], v[k], a[k]) for k in range(len(s))], atol=1e-12)
        for j in range(5):
            for m in range(2):
                d = np.zeros_like(w)
                d[j, m] = h
                fd = (E.torques_and_jacobian(robot, q0, q1, tf, w + d, s)[0]
                      - E.torques_and_jacobian(robot, q0, q1, tf, w - d, s)[0]) / (2 * h)
                np.testing.assert_allclose(J[:, :, j, m], fd, rtol=1e-5, atol=1e-8, err_msg=f"trial {trial} w[{j},{m}]")


# --- refusals ---
def test_thesis_limits_are_mapped_into_the_urdfs_angles(robot: RobotModel) -> None:
    lim = E.EnergyLimits.thesis(robot)
    # |q2..q4| <= 1.57 in the thesis's angles: q_urdf = offset - q_thesis, then the URDF's own limits
    e = math.atan2(0.1445, 0.0385)
    np.testing.assert_allclose(lim.lower[:5], [-2.6, e - 1.57, -math.pi / 2, math.pi / 2 - 1.57, -2.6], atol=1e-12)
    np.testing.assert_allclose(lim.upper[:5], [2.6, math.pi / 2, 1.57 - e, 1.9, 2.6], atol=1e-12)
    np.testing.assert_array_equal(lim.lower[5:], robot.lower[5:])


def test_table4_through_the_map_is_refused_naming_its_joints_and_clamped(robot: RobotModel) -> None:
    move = table4_move(robot)
    np.testing.assert_allclose(move.q0_mapped[:5], [0.7071, -0.3967, -3.0175, -0.1363, 1.7071], atol=1e-4)
    np.testing.assert_allclose(move.q1_mapped[:5], [1.7070, 0.0887, -2.5321, 0.3491, 1.2217], atol=1e-4)
    q0, q1 = table4(robot)
    with pytest.raises(PlanningError) as info:
        E.solve(robot, q0, q1, 2.5, E.EnergyLimits.thesis(robot))
    msg = str(info.value)
    # the start breaks the thesis's own limits on joints 2-4, wherever its angles are measured from
    assert msg.startswith("start (the thesis's limits): "), msg
    for text in (r"shoulder_pitch -0\.3967 is outside \[-0\.2596, 1\.5708\]",
                 r"elbow_pitch -3\.0175 is outside \[-1\.5708, 0\.2596\]",
                 r"wrist_pitch -0\.1363 is outside \[0\.0008, 1\.9000\]"):
        assert re.search(text, msg), msg
    for joint in ("shoulder_yaw", "wrist_roll", "gripper"):
        assert joint not in msg, msg
    # against the URDF's own limits only the elbow, which the URDF cannot bend the thesis's way
    with pytest.raises(PlanningError, match=r"^start: elbow_pitch -3\.0175 is outside \[-1\.5708, 1\.5708\]$"):
        E.solve(robot, q0, q1, 2.5)
    assert move.violations["target"] == ["elbow_pitch -2.5321 is outside [-1.5708, 0.2596]"]
    # clamped: those four values, and nothing else
    assert [c.split(":")[0] for c in move.clamped] == ["start shoulder_pitch", "start elbow_pitch", "start wrist_pitch",
                                                       "target elbow_pitch"]
    assert "(the thesis's q3 1.7071 -> 0.2604)" in move.clamped[1]
    changed = np.flatnonzero(move.q0 != move.q0_mapped), np.flatnonzero(move.q1 != move.q1_mapped)
    assert changed[0].tolist() == [1, 2, 3] and changed[1].tolist() == [2]
    assert not E.EnergyLimits.thesis(robot).position_violations(move.q0, robot.joint_names)


def test_too_short_a_duration_names_the_limit_and_the_shortest_tf(robot: RobotModel) -> None:
    q0, q1 = table4_variant(robot)
    lim = E.EnergyLimits.thesis(robot)
    with pytest.raises(PlanningError) as info:
        E.solve(robot, q0, q1, 0.4, lim, FAST)
    msg = str(info.value)
    m = re.search(r"duration 0\.400 s is too short: shoulder_yaw cannot cover 0\.9999 within its velocity limit "
                  r"2\.260; shortest feasible tf (\d+\.\d+) s", msg)
    assert m, msg
    tf_min = float(m.group(1))
    # the family's best: the flattened 7th-order velocity profile needs 1.378 |dq| / v, the quintic 1.875
    assert 0.9999 * 1.37 / 2.26 < tf_min < 0.9999 * 1.875 / 2.26, tf_min
    independent_check(robot, E.solve(robot, q0, q1, tf_min, lim, FAST), lim, f"at the reported tf {tf_min}")
    with pytest.raises(PlanningError, match="too short"):
        E.solve(robot, q0, q1, tf_min - 0.002, lim, FAST)


@pytest.mark.slow   # the search for the shortest feasible tf: 3-5 s of CPU, 14 s on a loaded machine
def test_torque_bound_names_the_joint_and_the_shortest_tf(robot: RobotModel) -> None:
    """A weak yaw servo swinging the outstretched arm: its torque, not its speed, sets the shortest tf."""
    effort = robot.effort_max.copy()
    effort[0] = 0.05
    lim = replace(E.EnergyLimits.for_model(robot), effort=effort)
    q0 = np.array([-1.0, 1.2, -1.2, 0.0, 0.0, 0.02])
    q1 = np.array([1.0, 1.2, -1.2, 0.0, 0.0, 0.02])
    kin = E.kinematic_tf_min(robot, q0, q1, lim, FAST)
    with pytest.raises(PlanningError) as info:
        E.solve(robot, q0, q1, kin.tf_s, lim, FAST)
    msg = str(info.value)
    m = re.search(r"too short for the torque limits: shortest feasible tf (\d+\.\d+) s \((\w+) torque binds, limit 0\.050 N m\)", msg)
    assert m, msg
    tf_min, joint = float(m.group(1)), m.group(2)
    assert joint == "shoulder_yaw" and tf_min > kin.tf_s, msg
    traj = E.solve(robot, q0, q1, tf_min, lim, FAST)
    independent_check(robot, traj, lim, f"at the reported tf {tf_min}")
    assert traj.peak_torque[0] > 0.9 * effort[0]        # it does bind there


def test_other_bad_requests(robot: RobotModel) -> None:
    q0 = np.array([0.0, 0.2, -0.3, 0.4, 0.0, 0.02])
    for joint, value, text in [("elbow_pitch", 1.7, r"target: elbow_pitch 1\.7000 is outside \[-1\.5708, 1\.5708\]"),
                               ("gripper", -0.01, r"target: gripper -0\.0100 is outside \[0\.0000, 0\.0300\]")]:
        q1 = q0.copy()
        q1[robot.index[joint]] = value
        with pytest.raises(PlanningError, match=text):
            E.solve(robot, q0, q1, 2.0)
    with pytest.raises(PlanningError, match=r"target: expected 6 finite positions"):
        E.solve(robot, q0, np.r_[q0[:5], np.nan], 2.0)
    with pytest.raises(PlanningError, match="must be a positive number"):
        E.solve(robot, q0, q0 + 0.01, -1.0)
    weak = replace(E.EnergyLimits.for_model(robot), effort=np.full(robot.nv, 0.01))
    with pytest.raises(PlanningError, match=r"start: holding it needs shoulder_pitch .* no duration helps"):
        E.solve(robot, q0, q0, 1.0, weak)
    with pytest.raises(PlanningError, match="unknown energy objective 'joules'"):
        E.solve(robot, q0, q0 + 0.01, 1.0, options=E.EnergyOptions(objective="joules"))


# --- the duration search and the planner profile ---
def test_open_duration_finds_the_cheapest_tf(robot: RobotModel) -> None:
    q0, q1 = table4_variant(robot)
    lim = E.EnergyLimits.thesis(robot)
    best = E.plan(robot, q0, q1, lim, FAST)
    tf_min = E.kinematic_tf_min(robot, q0, q1, lim, FAST).tf_s
    assert best.tf_s >= tf_min
    for tf in (tf_min * 1.5, tf_min * 3):
        other = E.solve(robot, q0, q1, tf, lim, FAST)
        assert best.measures.electrical_j <= other.measures.electrical_j * 1.01, (tf, best.tf_s)
    # a move to where the arm is: a hold, exactly
    hold = E.plan(robot, q1, q1, lim, FAST)
    q, v, _ = hold.sample(np.linspace(0, hold.tf_s, 5))
    np.testing.assert_array_equal(q, np.broadcast_to(q1, q.shape))
    np.testing.assert_array_equal(v, 0.0)


def test_energy_profile_through_plan_segment(robot: RobotModel, limits: Limits) -> None:
    q0 = robot.vector(CFG.planner.poses["home"])
    q1 = robot.vector(CFG.planner.poses["above_pick"], default=q0)
    dt = CFG.planner.sample_period_s
    traj = plan_segment(robot, q0, q1, limits, "energy", dt, stamp=Time(7, 0), duration_s=2.0)
    assert traj.joint_names == robot.joint_names and traj.header.stamp == Time(7, 0)
    t = np.array([p.time_from_start.s for p in traj.points])
    assert t[-1] == pytest.approx(2.0) and np.allclose(np.diff(t), dt)
    q = np.array([p.positions for p in traj.points])
    v = np.array([p.velocities for p in traj.points])
    a = np.array([p.accelerations for p in traj.points])
    np.testing.assert_allclose(q[[0, -1]], [q0, q1], atol=1e-12)
    np.testing.assert_allclose(v[[0, -1]], 0, atol=1e-12)
    np.testing.assert_allclose(a[[0, -1]], 0, atol=1e-10)
    assert np.all(np.abs(v) <= limits.velocity * (1 + 1e-9)) and np.all(np.abs(a) <= limits.acceleration * (1 + 1e-9))
    assert np.all((q - np.minimum(q0, q1) >= -1e-12) & (np.maximum(q0, q1) - q >= -1e-12)), "the profile overshoots"
    check_trajectory(traj, robot)            # the controller takes it like any other
    # without a duration it picks one; other profiles refuse one; an infeasible one says why
    free = plan_segment(robot, q0, q1, limits, "energy", dt)
    assert free.points[-1].time_from_start.s > 0.5
    with pytest.raises(PlanningError, match="duration_s applies to the energy profile only"):
        plan_segment(robot, q0, q1, limits, "time", dt, duration_s=2.0)
    with pytest.raises(PlanningError, match=r"too short: .* shortest feasible tf \d+\.\d+ s"):
        plan_segment(robot, q0, q1, limits, "energy", dt, duration_s=0.2)


def test_energy_profile_in_closed_loop_with_the_sim(robot: RobotModel, limits: Limits) -> None:
    """The controller follows an energy segment as it follows the others, and the sim's measured
    energy is the planner's prediction give or take the feedback's corrections."""
    sim = Simulator(CFG.robot.urdf_path, armature=CFG.robot.armature, initial_position=CFG.robot.initial_position)
    q0 = robot.vector(CFG.planner.poses["home"], default=sim.position.copy())
    sim.data.qpos[sim._qadr] = q0
    q1 = robot.vector(CFG.planner.poses["above_pick"], default=q0)
    traj = plan_segment(robot, q0, q1, limits, "energy", CFG.planner.sample_period_s, stamp=Time.from_ns(0),
                        duration_s=1.5)
    ctrl = JointController(robot, "ctc", "kp2", state_every=1)
    assert ctrl.submit(traj) is None
    statuses, t_s, qd, tau, err = [], [], [], [], []
    for _ in range(int(3.0 / (sim.dt_ns * 1e-9))):
        js = sim.state()
        out = ctrl.update(js)
        if out.status is not None:
            statuses.append(out.status.state)
            if out.status.state != TrajectoryStatus.EXECUTING:
                break
        if js.header.stamp.ns <= 1_500_000_000:
            t_s.append(js.header.stamp.ns * 1e-9)
            qd.append(js.velocity.copy())
            tau.append(out.command.effort.copy())
            err.append(np.abs(out.state.error.positions).max())
        sim.apply(out.command)
        sim.step()
    assert statuses == [TrajectoryStatus.EXECUTING, TrajectoryStatus.SUCCEEDED], statuses
    assert max(err) < 0.01, max(err)
    counts = E.servo_counts(robot)
    measured = E.measure_energy(np.array(t_s), np.array(qd), np.array(tau), E.ServoElectrics().copper_coefficient(counts))
    planned = E.plan(robot, q0, q1, E.EnergyLimits.for_model(robot, lim=limits), E.PROFILE_OPTIONS, 1.5).measures
    assert measured.electrical_j == pytest.approx(planned.electrical_j, rel=0.05), (measured, planned)


def test_a_measured_start_a_hair_outside_a_limit_is_taken_from_the_limit(robot: RobotModel, limits: Limits) -> None:
    q0 = np.array([0.0, robot.upper[1] + 2e-4, 0.0, 0.0, 0.0, 0.02])     # the sim reads a resting joint just past it
    q1 = np.array([0.3, 1.0, 0.0, 0.0, 0.0, 0.02])
    traj = plan_segment(robot, q0, q1, limits, "energy", 0.01, duration_s=1.5)
    assert traj.points[0].positions[1] == robot.upper[1]
    check_trajectory(traj, robot)
    q0[1] = robot.upper[1] + 0.01                                          # ... but not a centimetre past it
    with pytest.raises(PlanningError, match=r"start: shoulder_pitch 1\.5808 is outside \[-1\.5708, 1\.5708\]"):
        plan_segment(robot, q0, q1, limits, "energy", 0.01, duration_s=1.5)


# --- the Table 6 sweep's conclusions, on a reduced case ---
def test_the_sweep_trend_against_tf(robot: RobotModel) -> None:
    """What `just energy-sweep` finds on the mapped Table 4 move, recomputed on small grids at three
    final times: electrical energy rises with tf while its mean and peak power fall, and the positive
    work falls. No measure has its minimum at the thesis's 2.5 s."""
    q0, q1 = table4_variant(robot)
    lim = E.EnergyLimits.thesis(robot)
    tfs = (1.0, 2.5, 5.0)
    el = [E.solve(robot, q0, q1, tf, lim, FAST).measures for tf in tfs]
    pw = [E.solve(robot, q0, q1, tf, lim, replace(FAST, objective="positive_work")).measures for tf in tfs]

    def rising(xs: list[float]) -> bool:
        return all(a < b for a, b in pairwise(xs))

    def falling(xs: list[float]) -> bool:
        return all(a > b for a, b in pairwise(xs))

    assert rising([m.electrical_j for m in el]), el
    assert falling([m.mean_electrical_w for m in el]) and falling([m.peak_electrical_w for m in el]), el
    assert falling([m.positive_work_j for m in pw]), pw
    assert falling([m.mean_positive_w for m in pw]) and falling([m.peak_positive_w for m in pw]), pw


def test_the_thesis_coefficients_give_its_up_and_down(robot: RobotModel) -> None:
    """Table 6's own x1..x10 on the mapped move: their mean power (electrical or mechanical) has the
    thesis's minimum at 2.5 s and rises on both sides, while their peak speed breaks the thesis's
    2.26 rad/s at 1.5, 2, 3 and 5 s: the up-and-down is in the trajectories, not in the measure."""
    from tools.energy_sweep import TABLE6_X, thesis_run
    rest = robot.vector(CFG.robot.initial_position)
    runs = {tf: thesis_run(robot, rest, tf, n=801) for tf in TABLE6_X}
    for name in ("mean_electrical_w", "mean_positive_w"):
        w = {tf: getattr(r.measures, name) for tf, r in runs.items()}
        assert min(w, key=w.get) == 2.5, (name, w)
        assert w[2.0] > w[2.5] < w[3.0] and w[1.5] > w[1.0], (name, w)
    over = [tf for tf, r in runs.items() if r.peak_velocity_rad_s > E.THESIS_VELOCITY_LIMIT_RAD_S]
    assert over == [1.5, 2.0, 3.0, 5.0], {tf: r.peak_velocity_rad_s for tf, r in runs.items()}


def test_the_mapped_move_runs_in_the_sim_with_contacts_on(robot: RobotModel) -> None:
    """The sweep's sim runs keep MuJoCo's contacts: the mapped, clamped Table 4 move touches nothing
    at its ends, along its optimum, or while the controller follows it, and the same checks do see
    a pose that pushes the gripper into the table."""
    from tools.energy_sweep import contacts_along, contacts_at, run_in_sim
    move = table4_move(robot)
    for q in (move.q0_mapped, move.q1_mapped, move.q0, move.q1):
        assert contacts_at(CFG, q) == [], q.tolist()
    traj = E.solve(robot, move.q0, move.q1, 1.0, E.EnergyLimits.thesis(robot), FAST)
    assert contacts_along(CFG, traj) == []
    sim = run_in_sim(CFG, robot, traj, CFG.planner.sample_period_s)
    assert sim.status == "succeeded" and sim.contact_steps == 0 and sim.contact_pairs == (), sim
    assert sim.measures.electrical_j == pytest.approx(traj.measures.electrical_j, rel=1e-2)
    down = np.array([0.0, 1.2, 0.3, 1.0, 0.0, 0.02])        # leaning forward, the gripper below the table top
    hits = contacts_at(CFG, down)
    assert robot.tool_pose(down).translation[2] < 0 and any("world" in h for h in hits), hits
