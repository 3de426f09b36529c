"""Kinematics and dynamics cost: analytic IK per target (median and p95 over seeded reachable
targets), the damped-least-squares fallback, DH forward kinematics and Jacobian against Pinocchio's,
and Pinocchio's M, C, g against the independent Lagrangian model of tests/test_dynamics_lagrange.py.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from bench._stats import median_iqr, row, time_per_call_us
from shared.config import load
from shared.kinematics import REACTOR_DH, YawPitchArmIK, homogeneous, rot_z
from shared.robot import RobotModel
from tests.test_dynamics_lagrange import LagrangianModel

SEED = 7


def _ik_rows(ik: YawPitchArmIK, quick: bool) -> list[dict]:
    rng = np.random.default_rng(SEED)
    n_targets, repeats = (300, 3) if quick else (5000, 7)
    targets = [ik.task(q)[0] for q in rng.uniform(REACTOR_DH.lower, REACTOR_DH.upper, size=(n_targets, 5))]
    medians, p95s, counts = [], [], []
    for _ in range(repeats):
        per = np.empty(n_targets)
        for k, t in enumerate(targets):
            t0 = time.perf_counter()
            sols = ik.solve(t)
            per[k] = time.perf_counter() - t0
            counts.append(len(sols))
        medians.append(float(np.median(per)) * 1e6)
        p95s.append(float(np.percentile(per, 95)) * 1e6)
    med, med_s = median_iqr(medians)
    p95, p95_s = median_iqr(p95s)
    note = (f"{n_targets} seeded reachable targets x {repeats} repeats, every solution in the limits "
            f"(mean {np.mean(counts):.2f} per target); target < 100 µs")
    rows = [row("IK analytic, median over targets", med, "µs", med_s, note=note),
            row("IK analytic, p95 over targets", p95, "µs", p95_s, note=note)]
    # the fallback: 6-D poses the 5-DOF arm cannot take (turned about the vertical)
    n_poses = 10 if quick else 100
    poses, seeds = [], []
    for q in rng.uniform(REACTOR_DH.lower + 0.2, REACTOR_DH.upper - 0.2, size=(n_poses, 5)):
        T = REACTOR_DH.fk(q)
        poses.append(homogeneous(rot_z(0.2) @ T[:3, :3], T[:3, 3]))
        seeds.append(q)
    per_fallback: list[float] = []
    for T, q in zip(poses, seeds, strict=True):
        t0 = time.perf_counter()
        ik.solve_pose(T, q)
        per_fallback.append((time.perf_counter() - t0) * 1e6)
    v, s = median_iqr(per_fallback)
    rows.append(row("IK fallback, damped least squares for a 6-D pose", v, "µs", s,
                    note=f"{n_poses} poses no 5-DOF configuration has: position exact, nearest orientation"))
    return rows


def _fk_rows(robot: RobotModel, quick: bool) -> list[dict]:
    number, repeats = (300, 3) if quick else (5000, 7)
    rng = np.random.default_rng(SEED + 1)
    q_model = rng.uniform(robot.lower, robot.upper)
    idx = [robot.index[n] for n in REACTOR_DH.joint_names]
    q = q_model[idx]
    m, d, fid = robot.model, robot.model.createData(), robot.tool_frame_id

    def pin_fk() -> None:
        pin.framesForwardKinematics(m, d, q_model)
        _ = d.oMf[fid].homogeneous   # the 4x4 is built on access: part of what a caller pays

    def pin_jac() -> None:
        pin.computeFrameJacobian(m, d, q_model, fid, pin.LOCAL_WORLD_ALIGNED)

    rows = []
    pv, ps = time_per_call_us(pin_fk, number, repeats)
    rows.append(row("Pinocchio FK (tool pose)", pv, "µs", ps, note="framesForwardKinematics + oMf"))
    dv, ds = time_per_call_us(lambda: REACTOR_DH.fk(q), number, repeats)
    rows.append(row("DH FK (tool pose), numpy", dv, "µs", ds, "Pinocchio FK (tool pose)", dv / pv,
                    note="shared.kinematics.DHChain.fk, one configuration"))
    Q = rng.uniform(REACTOR_DH.lower, REACTOR_DH.upper, size=(10_000, 5))
    bv, bs = time_per_call_us(lambda: REACTOR_DH.fk(Q), 1 if quick else 5, repeats)
    rows.append(row("DH FK, batch of 10,000 (per configuration)", bv / 10_000, "µs", bs / 10_000,
                    "Pinocchio FK (tool pose)", bv / 10_000 / pv, note="vectorised over configurations"))
    jv, js = time_per_call_us(pin_jac, number, repeats)
    rows.append(row("Pinocchio Jacobian (tool, LOCAL_WORLD_ALIGNED)", jv, "µs", js, note="computeFrameJacobian"))
    kv, ks = time_per_call_us(lambda: REACTOR_DH.jacobian(q), number, repeats)
    rows.append(row("DH geometric Jacobian (eq. 3.3), numpy", kv, "µs", ks,
                    "Pinocchio Jacobian (tool, LOCAL_WORLD_ALIGNED)", kv / jv))
    return rows


def _dynamics_rows(robot: RobotModel, quick: bool) -> list[dict]:
    cfg = load()
    lag = LagrangianModel(cfg.robot.urdf_path, robot.joint_names, cfg.robot.armature)
    rng = np.random.default_rng(SEED + 2)
    q = rng.uniform(robot.lower, robot.upper)
    v = rng.normal(size=robot.nv)
    repeats = 3 if quick else 7

    def pin_mcg() -> None:
        robot.mass_matrix(q)
        robot.coriolis(q, v)
        robot.gravity(q)

    def lag_mcg() -> None:
        dM = lag.dM(q)
        lag.mass_matrix(q)
        lag.coriolis_matrix(q, v, dM)
        lag.gravity_from_jacobians(q)

    pm, pm_s = time_per_call_us(lambda: robot.mass_matrix(q), 300 if quick else 5000, repeats)
    lm, lm_s = time_per_call_us(lambda: lag.mass_matrix(q), 20 if quick else 300, repeats)
    pv, ps = time_per_call_us(pin_mcg, 200 if quick else 3000, repeats)
    lv, ls = time_per_call_us(lag_mcg, 2 if quick else 30, repeats)
    return [
        row("Pinocchio M(q) (RobotModel.mass_matrix, CRBA)", pm, "µs", pm_s),
        row("Lagrangian M(q) (link Jacobians, eq. 3.16)", lm, "µs", lm_s,
            "Pinocchio M(q) (RobotModel.mass_matrix, CRBA)", lm / pm, note="tests/test_dynamics_lagrange.py, numpy"),
        row("Pinocchio M, C, g (RobotModel)", pv, "µs", ps, note="mass_matrix + coriolis + gravity"),
        row("Lagrangian M, C, g (Christoffel symbols by finite differences)", lv, "µs", ls,
            "Pinocchio M, C, g (RobotModel)", lv / pv, note="2n+1 mass matrices per C; the ratio is the row's"),
    ]


def run(quick: bool) -> list[dict]:
    cfg = load()
    robot = RobotModel(cfg.robot.urdf_path, armature=cfg.robot.armature)
    ik = YawPitchArmIK(REACTOR_DH)
    return _ik_rows(ik, quick) + _fk_rows(robot, quick) + _dynamics_rows(robot, quick)


if __name__ == "__main__":
    import sys
    for r in run("--quick" in sys.argv):
        ratio = f"  ({r['ratio']:.3g} x {r['baseline']})" if r["ratio"] is not None else ""
        print(f"{r['name']:68s} {r['value']:10.3f} {r['unit']}{ratio}")
