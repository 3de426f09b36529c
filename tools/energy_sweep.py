"""mason energy-sweep: the thesis's Table 6 experiment with this model, energy-optimal moves for tf = 1 ... 5 s.

For every tf the Table 4 move (mapped to the URDF's angles and clamped onto its limits where the
planner refuses it) is solved for the electrical energy and the positive work, run in the sim under
computed torque and measured, and set against the thesis's coefficients and the other profiles.
Writes table.md (every number docs/energy.md quotes) and PNG figures into --out.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from tqdm import tqdm

from services.controller.core import JointController
from services.planner import energy as E
from services.planner.core import plan_segment
from services.planner.limits import Limits, PlanningError
from services.sim.core import Simulator
from shared import config as config_mod
from shared.kinematics import THESIS_TO_URDF
from shared.messages import Duration, Header, JointTrajectory, JointTrajectoryPoint, Time, TrajectoryStatus
from shared.robot import RobotModel
from tools.lib.plot import COLORS, Figure, Series

TFS_S = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)
TABLE4_Q0 = E.TABLE4_Q0_THESIS_RAD      # thesis Table 4, rad, in the thesis's joint angles
TABLE4_Q1 = E.TABLE4_Q1_THESIS_RAD
TABLE6_W = {1.0: 1.5543, 1.5: 1.9, 2.0: 0.7765, 2.5: 0.3198, 3.0: 0.8599, 4.0: 2.6165, 5.0: 1.361}   # "power"
# Table 6's x1 .. x10 (t^7 and t^6 coefficients of joints 1 .. 5, the thesis's angles), as printed
TABLE6_X = {
    1.0: (1e-5, -0.01, 0.104, 0.02, 1e-5, 10, 1e-5, 10, 1e-5, 10),
    1.5: (0.064, -0.04, 0.005, 0.004, 0.047, 7.935, 0.036, 5.82, 1e-5, 4.93),
    2.0: (1e-5, 0.03, 1e-4, 1e-5, 7e-3, 1.78, 6e-3, 1.42, 1e-5, 1.19),
    2.5: (1e-5, -0.12, 2e-4, 1e-5, 3e-4, 0.189, 3e-4, 0.18, 1e-5, 0.20),
    3.0: (1e-5, 0.05, 8e-5, 0.034, 0.005, 0.220, 0.004, 0.17, 1e-5, 0.16),
    4.0: (2e-5, 0.02, 3e-5, 0.034, 3e-5, 0.030, 3e-5, 0.03, 1e-5, 0.02),
    5.0: (1e-5, 0.09, 1e-5, 1e-5, 1e-5, 0.012, 1e-5, 0.01, 1e-5, 0.01),
}
SETTLE_S = 1.0        # the sim runs on after tf for the controller to report success


# --- the experiment ---
@dataclass
class SimResult:
    status: str
    max_error_rad: float
    measures: E.EnergyMeasures
    saturated_steps: int
    contact_steps: int = 0                  # physics steps with the arm touching anything
    contact_pairs: tuple[str, ...] = ()


def contact_pairs(model: mujoco.MjModel, data: mujoco.MjData) -> set[str]:
    """The body pairs in contact now (the scene has a table and a floor)."""
    pairs = set()
    for c in data.contact[:data.ncon]:
        a, b = (model.body(model.geom_bodyid[g]).name for g in (c.geom1, c.geom2))
        pairs.add(" / ".join(sorted((a or "world", b or "world"))))
    return pairs


def run_in_sim(cfg: config_mod.Config, robot: RobotModel, traj: E.EnergyTrajectory, sample_period_s: float) -> SimResult:
    """Follow the trajectory in MuJoCo under computed torque, contacts on; measure energy over [0, tf]
    and count the steps with a contact."""
    sim = Simulator(cfg.robot.urdf_path, armature=cfg.robot.armature, initial_position=cfg.robot.initial_position,
                    physics_dt_s=cfg.sim.physics_dt_s)
    sim.data.qpos[sim._qadr] = traj.q0
    sim.data.qvel[:] = 0.0
    n = max(1, math.ceil(traj.tf_s / sample_period_s - 1e-9))
    times = np.minimum(np.arange(n + 1) * sample_period_s, traj.tf_s)
    q, v, a = traj.sample(times)
    msg = JointTrajectory(Header(Time.from_ns(0)), list(robot.joint_names),
                          [JointTrajectoryPoint(q[k], v[k], a[k], np.zeros(0), Duration.from_s(float(t)))
                           for k, t in enumerate(times)])
    ctrl = JointController(robot, cfg.controller.law, cfg.controller.gains, cfg.controller.kp or None,
                           cfg.controller.kd or None, state_every=1)
    if ctrl.submit(msg) is not None:
        raise RuntimeError("the controller refused the planned trajectory")
    t_s, qd, tau, err = [], [], [], []
    touched: set[str] = set()
    contact_steps = 0
    status = "no result"
    end_ns = round(traj.tf_s * 1e9)
    for _ in range(int((traj.tf_s + SETTLE_S) / (sim.dt_ns * 1e-9)) + 2):
        js = sim.state()
        out = ctrl.update(js)
        if out is None:   # only a lockstep controller idles without a command
            raise RuntimeError("the controller sent no command while following the trajectory")
        if js.header.stamp.ns <= end_ns:
            if out.state is None:   # state_every=1 publishes a state on every step
                raise RuntimeError("the controller published no state on a step")
            t_s.append(js.header.stamp.ns * 1e-9)
            qd.append(js.velocity.copy())
            tau.append(out.command.effort.copy())
            err.append(float(np.abs(out.state.error.positions).max()))
        if out.status is not None and out.status.state != TrajectoryStatus.EXECUTING:
            status = {TrajectoryStatus.SUCCEEDED: "succeeded", TrajectoryStatus.ABORTED: "aborted"}.get(
                out.status.state, str(out.status.state))
            break
        sim.apply(out.command)
        sim.step()
        if sim.data.ncon:
            contact_steps += 1
            touched |= contact_pairs(sim.model, sim.data)
    copper = E.ServoElectrics().copper_coefficient(E.servo_counts(robot))
    return SimResult(status, max(err), E.measure_energy(np.array(t_s), np.array(qd), np.array(tau), copper),
                     ctrl.saturated_steps, contact_steps, tuple(sorted(touched)))


def contacts_at(cfg: config_mod.Config, q: np.ndarray) -> list[str]:
    """The body pairs MuJoCo finds in contact with the arm at pose q (the scene has a table and a floor)."""
    sim = Simulator(cfg.robot.urdf_path, armature=cfg.robot.armature, initial_position=cfg.robot.initial_position)
    sim.data.qpos[sim._qadr] = q
    mujoco.mj_forward(sim.model, sim.data)
    return sorted(contact_pairs(sim.model, sim.data))


def contacts_along(cfg: config_mod.Config, traj: E.EnergyTrajectory, n: int = 101) -> list[str]:
    """Every body pair in contact at any of n poses along the trajectory (geometry only, no dynamics)."""
    sim = Simulator(cfg.robot.urdf_path, armature=cfg.robot.armature, initial_position=cfg.robot.initial_position)
    pairs: set[str] = set()
    for q in traj.sample(np.linspace(0, traj.tf_s, n))[0]:
        sim.data.qpos[sim._qadr] = q
        mujoco.mj_forward(sim.model, sim.data)
        pairs |= contact_pairs(sim.model, sim.data)
    return sorted(pairs)


@dataclass
class ThesisRun:
    """The thesis's own Table 6 trajectory for one tf, evaluated in this model."""
    measures: E.EnergyMeasures
    peak_velocity_rad_s: float          # the largest |qd| of any joint (the thesis's limit: 2.26)
    position_range_rad: tuple[float, float]   # the least and largest joint angle, the thesis's angles


def thesis_run(robot: RobotModel, rest: np.ndarray, tf: float, n: int = 2001) -> ThesisRun:
    """Table 6's coefficients on the mapped (unclamped) Table 4 move: inverse dynamics on n samples."""
    t = np.linspace(0, tf, n)
    q, v, a = E.thesis_table6_samples(np.array(TABLE4_Q0), np.array(TABLE4_Q1), tf, np.array(TABLE6_X[tf]), t)
    idx = [robot.index[j] for j in THESIS_TO_URDF.joint_names]
    Q, V, A = (np.tile(rest, (n, 1)), np.zeros((n, robot.nv)), np.zeros((n, robot.nv)))
    Q[:, idx], V[:, idx], A[:, idx] = q, v, a
    tau = np.array([robot.inverse_dynamics(Q[k], V[k], A[k]) for k in range(n)])
    copper = E.ServoElectrics().copper_coefficient(E.servo_counts(robot))
    q_th = THESIS_TO_URDF.from_model(q)
    return ThesisRun(E.measure_energy(t, V, tau, copper), float(np.abs(v).max()),
                     (float(q_th.min()), float(q_th.max())))


def sampled_measures(robot: RobotModel, traj_msg) -> tuple[float, E.EnergyMeasures, np.ndarray, np.ndarray]:
    """Energy of any planner profile's trajectory message: inverse dynamics on its own samples."""
    t = np.array([p.time_from_start.s for p in traj_msg.points])
    q = np.array([p.positions for p in traj_msg.points])
    v = np.array([p.velocities for p in traj_msg.points])
    a = np.array([p.accelerations for p in traj_msg.points])
    tau = np.array([robot.inverse_dynamics(q[k], v[k], a[k]) for k in range(len(t))])
    copper = E.ServoElectrics().copper_coefficient(E.servo_counts(robot))
    return float(t[-1]), E.measure_energy(t, v, tau, copper), np.abs(v).max(axis=0), np.abs(tau).max(axis=0)


def fmt(x: float, digits: int = 4) -> str:
    return f"{x:.{digits}f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason energy-sweep", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default=str(config_mod.DEFAULT_CONFIG))
    p.add_argument("--out", default="docs/energy", help="folder for table.md and the PNG figures")
    p.add_argument("--no-sim", action="store_true", help="skip the MuJoCo runs")
    args = p.parse_args(argv)
    cfg = config_mod.load(args.config)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    robot = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    thesis = E.EnergyLimits.thesis(robot)
    rest = robot.vector(cfg.robot.initial_position)
    move = E.thesis_move(robot, np.array(TABLE4_Q0), np.array(TABLE4_Q1), rest, thesis)
    refusals = {}
    for label, lim_ in (("the thesis's limits", thesis), ("the URDF's limits", None)):
        try:
            E.solve(robot, move.q0_mapped, move.q1_mapped, 2.5, lim_)
            refusals[label] = "(accepted)"
        except PlanningError as exc:
            refusals[label] = str(exc)
    q0, q1 = move.q0, move.q1
    kin = E.kinematic_tf_min(robot, q0, q1, thesis)
    opts = {"electrical": E.EnergyOptions(), "positive_work": E.EnergyOptions(objective="positive_work")}
    lim = Limits.for_model(robot, cfg.planner.max_velocity, cfg.planner.max_acceleration, cfg.planner.max_jerk)
    curve_tfs = np.unique(np.round(np.r_[kin.tf_s, kin.tf_s * 1.1, kin.tf_s * 1.25, np.linspace(0.75, 5.0, 18)], 3))
    curve_tfs = curve_tfs[curve_tfs >= kin.tf_s]
    tasks = ([("sweep", obj, tf) for obj in opts for tf in TFS_S] + ([] if args.no_sim else [("sim", "electrical", tf) for tf in TFS_S])
             + [("curve", obj, float(tf)) for obj in opts for tf in curve_tfs] + [("profiles", "", 0.0)])
    sweep: dict[tuple[str, float], E.EnergyTrajectory] = {}
    curve: dict[tuple[str, float], E.EnergyTrajectory] = {}
    sims: dict[float, SimResult] = {}
    profiles: list[tuple[str, float, E.EnergyMeasures, float, float, float]] = []
    profile_curve: list[tuple[float, E.EnergyMeasures]] = []
    for kind, obj, tf in tqdm(tasks, desc="energy sweep", unit="solve"):
        if kind == "sweep":
            t0 = time.perf_counter()
            traj = E.solve(robot, q0, q1, tf, thesis, opts[obj])
            traj.solve_time_s = time.perf_counter() - t0
            sweep[(obj, tf)] = traj
        elif kind == "sim":
            sims[tf] = run_in_sim(cfg, robot, sweep[("electrical", tf)], cfg.planner.sample_period_s)
        elif kind == "curve":
            curve[(obj, tf)] = E.solve(robot, q0, q1, tf, thesis, opts[obj])
        else:
            # the planner's profiles on the same move, under the planner's own limits (launch file)
            for name in ("time", "minjerk", "energy, duration searched"):
                t0 = time.perf_counter()
                msg = plan_segment(robot, q0, q1, lim, name.split(",")[0], cfg.planner.sample_period_s)
                dt = time.perf_counter() - t0
                duration, meas, pv, pt = sampled_measures(robot, msg)
                profiles.append((name, duration, meas, float(pv.max()), float(pt.max()), dt))
            t0 = time.perf_counter()
            msg = plan_segment(robot, q0, q1, lim, "energy", cfg.planner.sample_period_s,
                               duration_s=round(profiles[1][1], 3))
            dt = time.perf_counter() - t0
            duration, meas, pv, pt = sampled_measures(robot, msg)
            profiles.append(("energy at minjerk's duration", duration, meas, float(pv.max()), float(pt.max()), dt))
            # the energy profile's own trade-off under the planner's limits, from as fast as a 7th-order
            # polynomial may go (Ruckig's jerk-limited profile is faster still) to 2.5 s
            fastest = E.kinematic_tf_min(robot, q0, q1, E.EnergyLimits.for_model(robot, lim=lim), E.PROFILE_OPTIONS).tf_s
            for d in np.unique(np.round(np.r_[fastest, np.linspace(fastest, 2.5, 12)], 3)):
                duration, meas, _, _ = sampled_measures(
                    robot, plan_segment(robot, q0, q1, lim, "energy", cfg.planner.sample_period_s, duration_s=float(d)))
                profile_curve.append((duration, meas))

    contacts = {"mapped start": contacts_at(cfg, move.q0_mapped), "mapped target": contacts_at(cfg, move.q1_mapped),
                "start": contacts_at(cfg, q0), "target": contacts_at(cfg, q1)}
    along = {key: contacts_along(cfg, tr) for key, tr in sweep.items()}
    theirs = {tf: thesis_run(robot, rest, tf) for tf in TFS_S}
    write_table(out / "table.md", robot, move, refusals, kin, sweep, sims, curve, profiles, thesis, contacts,
                profile_curve, along, theirs)
    plot_energy_vs_tf(out / "energy_vs_tf.png", sweep, sims)
    plot_paths(out / "fig4_21.png", robot, sweep)
    plot_power(out / "fig4_22.png", robot, sweep, theirs)
    for tf in TFS_S:
        plot_trajectory(out / f"tf_{tf:g}.png", robot, sweep[("electrical", tf)], sweep[("positive_work", tf)])
    plot_tradeoff(out / "tradeoff.png", curve, profiles, profile_curve, kin.tf_s)
    print(f"wrote {out / 'table.md'} and {len(TFS_S) + 4} figures in {out}")
    best = min(TFS_S, key=lambda tf: sweep[("electrical", tf)].measures.electrical_j)
    best_pw = min(TFS_S, key=lambda tf: sweep[("positive_work", tf)].measures.positive_work_j)
    print(f"least electrical energy at tf = {best:g} s; least positive work at tf = {best_pw:g} s "
          f"(thesis: 2.5 s); shortest feasible tf {kin.tf_s:.3f} s ({kin.joint} {kin.constraint})")
    return 0


def write_table(path: Path, robot: RobotModel, move: E.ThesisMove, refusals: dict[str, str], kin: E.TfBound, sweep,
                sims, curve, profiles, lim: E.EnergyLimits, contacts: dict[str, list[str]], profile_curve,
                along: dict, theirs: dict[float, ThesisRun]) -> None:
    names = robot.joint_names
    q0, q1 = move.q0, move.q1
    L: list[str] = []
    L.append("# Energy sweep: the thesis's Table 6 experiment with this model")
    L.append("")
    L.append("Generated by `just energy-sweep` (tools/energy_sweep.py); docs/energy.md explains the measures, "
             "the model and the conclusions. Energies in J over [0, tf], powers in W; velocities rad/s; torques N m.")
    L.append("")
    L.append("## The move")
    L.append("")
    L.append("Table 4's angles are the thesis's; `THESIS_TO_URDF` (shared/kinematics.py: q_urdf = offset + sign q_thesis, "
             "offsets " + ", ".join(f"{o:+.4f}" for o in THESIS_TO_URDF.offset_rad) + " rad, signs "
             + ", ".join(f"{g:+d}" for g in THESIS_TO_URDF.sign) + ") turns them into the URDF's. The thesis's "
             "+-1.57 rad limits on q2..q4 become, intersected with the URDF's: "
             + ", ".join(f"{n} [{lim.lower[i]:.4f}, {lim.upper[i]:.4f}]" for i, n in enumerate(names[:5])) + " rad.")
    L.append("")
    L.append("| | " + " | ".join(names) + " |")
    L.append("|---|" + "---|" * len(names))
    L.append("| Table 4 start, thesis angles | " + " | ".join(fmt(x) for x in move.q0_thesis) + " | |")
    L.append("| Table 4 target, thesis angles | " + " | ".join(fmt(x) for x in move.q1_thesis) + " | |")
    L.append("| start, mapped | " + " | ".join(fmt(x) for x in move.q0_mapped) + " |")
    L.append("| target, mapped | " + " | ".join(fmt(x) for x in move.q1_mapped) + " |")
    L.append("| **start, run** | " + " | ".join(fmt(x) for x in q0) + " |")
    L.append("| **target, run** | " + " | ".join(fmt(x) for x in q1) + " |")
    L.append("")
    L.append("The planner refuses the mapped move:")
    L.append("")
    for label, msg in refusals.items():
        L.append(f"- under {label}: `{msg}`")
    for what, bad in move.violations.items():
        L.append(f"- the mapped {what} violates: {'; '.join(bad) or 'nothing'}")
    L.append("")
    L.append("Clamped onto the limits (the move that is run):")
    L.append("")
    for note in move.clamped:
        L.append(f"- {note}")
    L.append("")
    L.append(f"Limits: positions as above, |qd| <= {lim.velocity[0]:.2f} rad/s (the thesis's), the URDF efforts "
             f"({', '.join(f'{e:g}' for e in lim.effort[:5])} N m). Shortest feasible tf: **{kin.tf_s:.3f} s** "
             f"({kin.joint} {kin.constraint}).")
    L.append("")
    tool = {k: robot.tool_pose(q).translation for k, q in (("start", q0), ("target", q1))}
    L.append("Tool point of the run: " + ", ".join(f"{k} ({', '.join(f'{x:.3f}' for x in v)}) m" for k, v in tool.items())
             + ". MuJoCo contacts at the poses: " + "; ".join(f"{k}: {', '.join(v) or 'none'}" for k, v in contacts.items())
             + ". Along every optimum below (101 poses each): "
             + (", ".join(sorted({p for v in along.values() for p in v})) or "none") + ".")
    L.append("")
    # what holding the arm still at the target costs: copper losses of its gravity torques
    g1 = E._context(robot).dyn.tau(q1[None], np.zeros((1, robot.nv)), np.zeros((1, robot.nv)))[0]
    hold_w = float(np.sum(E.ServoElectrics().copper_coefficient(E.servo_counts(robot)) * g1 ** 2))
    L.append(f"Holding the arm still at the target draws {hold_w:.3f} W (copper losses of its gravity torques); "
             "\"electrical + hold to 5 s\" adds that from tf to 5 s, so that every tf is charged for the same 5 s.")
    L.append("")
    L.append("## Energy, mean and peak power of every optimum, beside the thesis's column")
    L.append("")
    L.append("Mean power is the energy over tf; peak power the largest instantaneous sum over the joints "
             "(electrical: sum_i max(tau_i qd_i + copper_i, 0); mechanical: sum_i max(tau_i qd_i, 0)), on 201 samples.")
    L.append("")
    L.append("| tf (s) | electrical optimum: energy (J) | mean (W) | peak (W) | positive-work optimum: work (J) | "
             "mean (W) | peak (W) | thesis 'power' (W) |")
    L.append("|---|---|---|---|---|---|---|---|")
    for tf in TFS_S:
        me, mp = sweep[("electrical", tf)].measures, sweep[("positive_work", tf)].measures
        L.append(f"| {tf:g} | {fmt(me.electrical_j)} | {fmt(me.mean_electrical_w)} | {fmt(me.peak_electrical_w)} | "
                 f"{fmt(mp.positive_work_j, 5)} | {fmt(mp.mean_positive_w, 5)} | {fmt(mp.peak_positive_w)} | {TABLE6_W[tf]} |")
    L.append("")
    L.append("## The thesis's own Table 6 coefficients in this model")
    L.append("")
    L.append("Table 6's x1 .. x10 with the rest of each polynomial from the boundary conditions, on the mapped Table 4 "
             "move (not clamped: the dynamics do not care that the elbow is beyond its limit), inverse dynamics on "
             "2001 samples:")
    L.append("")
    L.append("| tf (s) | peak \\|qd\\| (rad/s; limit 2.26) | joint range, thesis angles (rad) | electrical (J) | "
             "mean electrical (W) | peak electrical (W) | positive work (J) | mean positive (W) | peak positive (W) | "
             "thesis 'power' (W) |")
    L.append("|---|---|---|---|---|---|---|---|---|---|")
    for tf in TFS_S:
        r = theirs[tf]
        m = r.measures
        L.append(f"| {tf:g} | {r.peak_velocity_rad_s:.3f} | [{r.position_range_rad[0]:.3f}, {r.position_range_rad[1]:.3f}] | "
                 f"{fmt(m.electrical_j, 3)} | {fmt(m.mean_electrical_w, 3)} | {fmt(m.peak_electrical_w, 3)} | "
                 f"{fmt(m.positive_work_j)} | {fmt(m.mean_positive_w)} | {fmt(m.peak_positive_w, 3)} | {TABLE6_W[tf]} |")
    L.append("")
    for obj, title in (("electrical", "Minimising the electrical energy (the default objective)"),
                       ("positive_work", "Minimising the positive mechanical work")):
        L.append(f"## {title}")
        L.append("")
        L.append("| tf (s) | positive work | net work | electrical | copper loss | electrical + hold to 5 s | "
                 "peak qd | peak torque | solve (ms) | rounds | limits (worst ratio: qd, torque) | contacts | "
                 "thesis 'power' (W) |")
        L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for tf in TFS_S:
            tr = sweep[(obj, tf)]
            m, w = tr.measures, tr.verification.worst
            ok = "inside" if tr.verification.ok else "VIOLATED: " + "; ".join(tr.verification.violations)
            hold = m.electrical_j + hold_w * (TFS_S[-1] - tf)
            L.append(f"| {tf:g} | {fmt(m.positive_work_j)} | {fmt(m.net_work_j)} | {fmt(m.electrical_j)} | "
                     f"{fmt(m.copper_loss_j)} | {fmt(hold)} | {tr.peak_velocity.max():.3f} | {tr.peak_torque.max():.3f} | "
                     f"{tr.solve_time_s * 1e3:.1f} | {tr.rounds} | {ok} ({w['velocity']:.3f}, {w['torque']:.3f}) | "
                     f"{', '.join(along[(obj, tf)]) or 'none'} | {TABLE6_W[tf]} |")
        L.append("")
        L.append("Free coefficients found, (x_t7, x_t6) per joint as in the thesis's Table 6, in the thesis's joint "
                 "angles (the URDF's times the map's sign):")
        L.append("")
        L.append("| tf (s) | " + " | ".join(names[:5]) + " |")
        L.append("|---|" + "---|" * 5)
        for tf in TFS_S:
            c = sweep[(obj, tf)].thesis_coefficients[:5] * np.array(THESIS_TO_URDF.sign)[:, None] + 0.0   # no -0
            L.append(f"| {tf:g} | " + " | ".join(f"{c[j, 0]:.3g}, {c[j, 1]:.3g}" for j in range(5)) + " |")
        L.append("")
    if sims:
        L.append("## Measured in the sim")
        L.append("")
        L.append("The electrical optimum of each tf, sampled every 10 ms as the planner sends it, followed in "
                 "MuJoCo (contacts on) under computed torque (kp2); efforts and velocities from the sim's joint "
                 "states at 1 kHz, energy over [0, tf]:")
        L.append("")
        L.append("| tf (s) | result | max error (mrad) | electrical planned | electrical measured | difference | "
                 "positive work planned | measured | net planned | measured | steps in contact |")
        L.append("|---|---|---|---|---|---|---|---|---|---|---|")
        for tf in TFS_S:
            s, pl = sims[tf], sweep[("electrical", tf)].measures
            diff = (s.measures.electrical_j - pl.electrical_j) / pl.electrical_j * 100
            L.append(f"| {tf:g} | {s.status} | {s.max_error_rad * 1e3:.2f} | {fmt(pl.electrical_j)} | "
                     f"{fmt(s.measures.electrical_j)} | {diff:+.2f} % | {fmt(pl.positive_work_j)} | "
                     f"{fmt(s.measures.positive_work_j)} | {fmt(pl.net_work_j)} | {fmt(s.measures.net_work_j)} | "
                     f"{s.contact_steps}{' (' + ', '.join(s.contact_pairs) + ')' if s.contact_pairs else ''} |")
        L.append("")
    L.append("## Planner profiles on the same move")
    L.append("")
    L.append("Under the planner's limits from the launch file (|qd| <= 2.26 rad/s, |qdd| <= 8 rad/s^2, "
             "|jerk| <= 80 rad/s^3; `energy` also keeps every joint moving one way). Energies from inverse "
             "dynamics on each trajectory's own 10 ms samples:")
    L.append("")
    L.append("| profile | duration (s) | positive work | net work | electrical | copper loss | peak qd | "
             "peak torque | plan time (ms) |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for name, duration, m, pv, pt, dt in profiles:
        L.append(f"| {name} | {duration:.3f} | {fmt(m.positive_work_j)} | {fmt(m.net_work_j)} | "
                 f"{fmt(m.electrical_j)} | {fmt(m.copper_loss_j)} | {pv:.3f} | {pt:.3f} | {dt * 1e3:.1f} |")
    L.append("")
    L.append("The energy profile's own trade-off under the same limits (the curve in tradeoff.png, middle):")
    L.append("")
    L.append("| duration (s) | " + " | ".join(f"{d:.3f}" for d, _ in profile_curve) + " |")
    L.append("|---|" + "---|" * len(profile_curve))
    L.append("| electrical (J) | " + " | ".join(fmt(m.electrical_j) for _, m in profile_curve) + " |")
    L.append("| positive work (J) | " + " | ".join(fmt(m.positive_work_j) for _, m in profile_curve) + " |")
    L.append("")
    L.append("## Energy against duration")
    L.append("")
    L.append("Each objective's optimum at each tf (thesis limits), as plotted in tradeoff.png:")
    L.append("")
    L.append("| tf (s) | electrical (electrical optimum) | positive work (positive-work optimum) |")
    L.append("|---|---|---|")
    for tf in sorted({tf for _, tf in curve}):
        L.append(f"| {tf:.3f} | {fmt(curve[('electrical', tf)].measures.electrical_j)} | "
                 f"{fmt(curve[('positive_work', tf)].measures.positive_work_j)} |")
    L.append("")
    path.write_text("\n".join(L))


def plot_energy_vs_tf(path: Path, sweep, sims) -> None:
    tfs = np.array(TFS_S)
    fig = Figure(3, 1, "Energy against final time tf, the mapped Table 4 move")
    el = np.array([sweep[("electrical", tf)].measures.electrical_j for tf in TFS_S])
    series = [Series("electrical, planned", tfs, el, COLORS[0], markers=True)]
    if sims:
        series.append(Series("electrical, measured in sim", tfs, np.array([sims[tf].measures.electrical_j for tf in TFS_S]),
                             COLORS[3], markers=True, line=False))
    fig.panel(0, 0, "electrical energy (default objective)", "tf (s)", "J", series)
    net = [sweep[("positive_work", tf)].measures.net_work_j for tf in TFS_S]
    fig.panel(1, 0, f"positive work (its own optimum); net work {min(net):.4f} .. {max(net):.4f} J at every tf",
              "tf (s)", "J",
              [Series("positive work", tfs, np.array([sweep[("positive_work", tf)].measures.positive_work_j for tf in TFS_S]),
                      COLORS[1], markers=True)])
    fig.panel(2, 0, "the thesis's Table 6 'power'", "tf (s)", "W",
              [Series("thesis", tfs, np.array([TABLE6_W[tf] for tf in TFS_S]), COLORS[7], markers=True)])
    fig.save(path)


def _tool_path(robot: RobotModel, traj: E.EnergyTrajectory, n: int = 201) -> np.ndarray:
    return np.array([robot.tool_pose(q).translation for q in traj.sample(np.linspace(0, traj.tf_s, n))[0]])


def plot_paths(path: Path, robot: RobotModel, sweep) -> None:
    """Fig. 4.21: the end-effector paths of the optima for the same start and end, in one plot."""
    fig = Figure(3, 2, "End-effector paths of the optima, same start and end, every tf (cf. thesis Fig. 4.21)")
    for row, obj in enumerate(("electrical", "positive_work")):
        paths = {tf: _tool_path(robot, sweep[(obj, tf)]) for tf in TFS_S}
        p0 = paths[TFS_S[0]]
        line = np.linspace(p0[0], p0[-1], 201)
        label = obj.replace("_", " ") + " optima"
        top = [Series(f"tf = {tf:g} s", p[:, 0], p[:, 1], COLORS[k]) for k, (tf, p) in enumerate(paths.items())]
        side = [Series(f"tf = {tf:g} s", p[:, 0], p[:, 2], COLORS[k]) for k, (tf, p) in enumerate(paths.items())]
        s01 = np.linspace(0, 1, 201)
        dev = [Series(f"tf = {tf:g} s", s01, np.linalg.norm(p - line, axis=1) * 1e3, COLORS[k])
               for k, (tf, p) in enumerate(paths.items())]
        fig.panel(0, row, f"{label}: top view", "x (m)", "y (m)",
                  top + [Series("straight line", line[:, 0], line[:, 1], COLORS[7])], equal=True)
        fig.panel(1, row, f"{label}: side view", "x (m)", "z (m)",
                  side + [Series("straight line", line[:, 0], line[:, 2], COLORS[7])], equal=True)
        fig.panel(2, row, f"{label}: distance from the straight line", "t / tf", "mm", dev)
    fig.save(path)


def plot_power(path: Path, robot: RobotModel, sweep, theirs: dict[float, ThesisRun]) -> None:
    """Fig. 4.22: power against tf beside the thesis's column, and against time for every optimum."""
    tfs = np.array(TFS_S)
    fig = Figure(2, 2, "Power of the optima (cf. thesis Fig. 4.22, its Table 6 'power' against tf)")
    el = [sweep[("electrical", tf)].measures for tf in TFS_S]
    pw = [sweep[("positive_work", tf)].measures for tf in TFS_S]
    fig.panel(0, 0, "against tf: the optima and the thesis's column", "tf (s)", "W", [
        Series("thesis Table 6 'power'", tfs, np.array([TABLE6_W[tf] for tf in TFS_S]), COLORS[7], markers=True),
        Series("electrical optimum, mean", tfs, np.array([m.mean_electrical_w for m in el]), COLORS[0], markers=True),
        Series("electrical optimum, peak", tfs, np.array([m.peak_electrical_w for m in el]), COLORS[3], markers=True),
        Series("positive-work optimum, mean mech.", tfs, np.array([m.mean_positive_w for m in pw]), COLORS[1],
               markers=True)])
    fig.panel(1, 0, "against tf: Table 6's own coefficients in this model", "tf (s)", "W", [
        Series("thesis Table 6 'power'", tfs, np.array([TABLE6_W[tf] for tf in TFS_S]), COLORS[7], markers=True),
        Series("their mean electrical", tfs, np.array([theirs[tf].measures.mean_electrical_w for tf in TFS_S]),
               COLORS[0], markers=True),
        Series("their mean positive mech.", tfs, np.array([theirs[tf].measures.mean_positive_w for tf in TFS_S]),
               COLORS[1], markers=True)])
    ctx = E._context(robot)
    copper = E.ServoElectrics().copper_coefficient(E.servo_counts(robot))
    for col, obj, what in ((0, "electrical", "electrical power of the electrical optima"),
                           (1, "positive_work", "mechanical power sum tau qd of the positive-work optima")):
        series = []
        for k, tf in enumerate(TFS_S):
            tr = sweep[(obj, tf)]
            t = np.linspace(0, tf, 401)
            q, v, a = tr.sample(t)
            tau = ctx.dyn.tau(q, v, a)
            p = tau * v
            y = np.maximum(p + copper * tau ** 2, 0).sum(axis=1) if obj == "electrical" else p.sum(axis=1)
            series.append(Series(f"tf = {tf:g} s", t, y, COLORS[k]))
        fig.panel(col, 1, f"against time: {what}", "t (s)", "W", series)
    fig.save(path)


def plot_trajectory(path: Path, robot: RobotModel, traj: E.EnergyTrajectory, other: E.EnergyTrajectory) -> None:
    t = np.linspace(0, traj.tf_s, 401)
    q, v, a = traj.sample(t)
    tau = E._context(robot).dyn.tau(q, v, a)
    fig = Figure(3, 2, f"tf = {traj.tf_s:g} s: the electrical optimum (cf. thesis Figs. 4.1-4.20); "
                       f"{traj.measures.electrical_j:.3f} J electrical, {traj.measures.positive_work_j:.4f} J positive work")
    names = robot.joint_names[:5]
    for (col, row), data, title, unit in (((0, 0), q, "joint position", "rad"), ((1, 0), v, "joint velocity", "rad/s"),
                                          ((2, 0), a, "joint acceleration", "rad/s^2"), ((0, 1), tau, "joint torque", "N m")):
        fig.panel(col, row, title, "t (s)", unit, [Series(n, t, data[:, j], COLORS[j]) for j, n in enumerate(names)])
    p = np.array([robot.tool_pose(qk).translation for qk in q])
    po = np.array([robot.tool_pose(qk).translation for qk in other.sample(t)[0]])
    line = np.linspace(p[0], p[-1], 2)
    fig.panel(1, 1, "end-effector path, top view", "x (m)", "y (m)",
              [Series("electrical optimum", p[:, 0], p[:, 1], COLORS[0]),
               Series("positive-work optimum", po[:, 0], po[:, 1], COLORS[1]),
               Series("straight line", line[:, 0], line[:, 1], COLORS[7])], equal=True)
    fig.panel(2, 1, "end-effector path, side view", "x (m)", "z (m)",
              [Series("electrical optimum", p[:, 0], p[:, 2], COLORS[0]),
               Series("positive-work optimum", po[:, 0], po[:, 2], COLORS[1]),
               Series("straight line", line[:, 0], line[:, 2], COLORS[7])], equal=True)
    fig.save(path)


def plot_tradeoff(path: Path, curve, profiles, profile_curve, tf_min: float) -> None:
    fig = Figure(3, 1, f"Energy against duration, the mapped Table 4 move (shortest feasible tf {tf_min:.3f} s with the thesis's limits)")
    tfs = np.array(sorted({tf for _, tf in curve}))
    el = np.array([curve[("electrical", tf)].measures.electrical_j for tf in tfs])
    pw = np.array([curve[("positive_work", tf)].measures.positive_work_j for tf in tfs])
    fig.panel(0, 0, "electrical energy, thesis limits", "tf (s)", "J",
              [Series("electrical optimum at each tf", tfs, el, COLORS[0])])
    d = np.array([x for x, _ in profile_curve])
    marks = [Series(name, np.array([dur]), np.array([m.electrical_j]), COLORS[2 + k], markers=True, line=False)
             for k, (name, dur, m, *_rest) in enumerate(profiles)]
    fig.panel(1, 0, "planner profiles, planner limits: electrical", "duration (s)", "J",
              [Series("energy profile at each duration", d, np.array([m.electrical_j for _, m in profile_curve]),
                      COLORS[0])] + marks)
    fig.panel(2, 0, "positive mechanical work, thesis limits", "tf (s)", "J",
              [Series("positive-work optimum at each tf", tfs, pw, COLORS[1])])
    fig.save(path)


if __name__ == "__main__":
    sys.exit(main())
