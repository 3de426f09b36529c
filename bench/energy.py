"""Energy-optimal trajectory cost: the solve for the thesis's Table 4 move (mapped into the URDF's
joint angles, its nearest valid variant) and for seeded random moves (median and p95), the planner's
"energy" profile with its duration search, and a check that every returned trajectory is inside every
limit (2001 samples, RobotModel's own inverse dynamics, independent of the solver's check). Target: median < 100 ms,
the thesis's fmincon runs being the anchor.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import TypeVar

import numpy as np

from bench._stats import median_iqr, row
from services.planner import energy as E
from services.planner.core import plan_segment
from services.planner.limits import Limits
from shared.config import load
from shared.robot import RobotModel

T = TypeVar("T")

SEED = 2026
TARGET_MS = 100.0
TABLE4_Q0 = np.array(E.TABLE4_Q0_THESIS_RAD)     # the thesis's joint angles
TABLE4_Q1 = np.array(E.TABLE4_Q1_THESIS_RAD)


def _violations(robot: RobotModel, traj: E.EnergyTrajectory, lim: E.EnergyLimits) -> int:
    """1 if any of 2001 samples is outside a position, velocity or torque limit, else 0."""
    t = np.linspace(0, traj.tf_s, 2001)
    q, v, a = traj.sample(t)
    tau = np.array([robot.inverse_dynamics(q[k], v[k], a[k]) for k in range(len(t))])
    bad = (np.any(q < lim.lower - 1e-12) or np.any(q > lim.upper + 1e-12)
           or np.any(np.abs(v) > lim.velocity * (1 + 1e-12)) or np.any(np.abs(tau) > lim.effort))
    return int(bad)


CPU_MS: list[float] = []      # process CPU time of every timed call: what load on a shared machine cannot inflate


def _timed(fn: Callable[[], T]) -> tuple[float, T]:
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    CPU_MS.append((time.process_time() - c0) * 1e3)
    return (time.perf_counter() - t0) * 1e3, out


def run(quick: bool) -> list[dict]:
    cfg = load()
    robot = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    thesis = E.EnergyLimits.thesis(robot)
    # mapped into the URDF's angles, clamped onto the limits: the move `just energy-sweep` runs
    move = E.thesis_move(robot, TABLE4_Q0, TABLE4_Q1, robot.vector(cfg.robot.initial_position), thesis)
    q0, q1 = move.q0, move.q1
    E.solve(robot, q0, q1, 2.5, thesis)            # warm: the model's free-mimic copy, numpy's caches
    rows: list[dict] = []
    violations = 0
    checked = 0
    anchor = f"target {TARGET_MS:g} ms (thesis: fmincon)"

    # Table 4 variant at the thesis's best tf, and over the whole sweep
    repeats = 3 if quick else 15
    per = []
    for _ in range(repeats):
        ms, traj = _timed(lambda: E.solve(robot, q0, q1, 2.5, thesis))
        per.append(ms)
    violations += _violations(robot, traj, thesis)
    checked += 1
    v, s = median_iqr(per)
    rows.append(row("Table 4 variant, tf = 2.5 s", v, "ms", s, anchor, v / TARGET_MS,
                    f"median of {repeats} solves, electrical objective, thesis limits"))
    per = []
    for tf in (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0):
        ms, traj = _timed(functools.partial(E.solve, robot, q0, q1, tf, thesis))
        per.append(ms)
        violations += _violations(robot, traj, thesis)
        checked += 1
    v, s = median_iqr(per)
    rows.append(row("Table 4 variant, tf = 1 ... 5 s (Table 6)", v, "ms", s, anchor, v / TARGET_MS,
                    "median over the 7 final times of the sweep"))

    # seeded random moves, thesis limits, tf between the shortest feasible and twice that
    rng = np.random.default_rng(SEED)
    n_moves = 10 if quick else 60
    per, saving = [], []
    for _ in range(n_moves):
        a = rng.uniform(thesis.lower, thesis.upper)
        b = rng.uniform(thesis.lower, thesis.upper)
        tf = max(E.kinematic_tf_min(robot, a, b, thesis).tf_s * rng.uniform(1.0, 2.0), 0.1)
        ms, traj = _timed(functools.partial(E.solve, robot, a, b, tf, thesis))
        per.append(ms)
        violations += _violations(robot, traj, thesis)
        checked += 1
        quintic = E._solve(robot, a, b, tf, thesis, E.EnergyOptions(rounds=1, max_iter=0), None)[0]
        if quintic is not None:
            saving.append(1 - traj.measures.electrical_j / quintic.measures.electrical_j)
    cpu = CPU_MS[-n_moves:]
    note = (f"{n_moves} seeded moves, tf uniform in [1, 2] x the shortest feasible, thesis limits; "
            f"CPU time median {np.median(cpu):.1f} ms, p95 {np.percentile(cpu, 95):.1f} ms")
    rows.append(row("random moves, median", float(np.median(per)), "ms",
                    float(np.subtract(*np.percentile(per, [75, 25]))), anchor, float(np.median(per)) / TARGET_MS, note))
    rows.append(row("random moves, p95", float(np.percentile(per, 95)), "ms", None, anchor,
                    float(np.percentile(per, 95)) / TARGET_MS, note))
    rows.append(row("electrical energy saved against the quintic at the same tf, median",
                    float(np.median(saving)) * 100, "%", None, None, None,
                    f"the quintic is the x = 0 start of every solve; {len(saving)} moves"))

    # the planner profile, duration left open: the 1-D search over tf included
    lim = Limits.for_model(robot, cfg.planner.max_velocity, cfg.planner.max_acceleration, cfg.planner.max_jerk)
    n_plans = 5 if quick else 50
    per = []
    CPU_MS.clear()
    for _ in range(n_plans):
        a, b = rng.uniform(robot.lower, robot.upper), rng.uniform(robot.lower, robot.upper)
        ms, _ = _timed(functools.partial(plan_segment, robot, a, b, lim, "energy", cfg.planner.sample_period_s))
        per.append(ms)
    v, s = median_iqr(per)
    rows.append(row("planner profile 'energy', duration searched, median", v, "ms", s, None, None,
                    f"{n_plans} seeded moves, planner limits; p95 {np.percentile(per, 95):.0f} ms; "
                    f"CPU time median {np.median(CPU_MS):.0f} ms"))
    rows.append(row("returned trajectories outside a limit", violations, "count", None, None, None,
                    f"of {checked} checked on 2001 samples with RobotModel's inverse dynamics"))
    return rows


if __name__ == "__main__":
    for r in run(quick=True):
        print(r)
