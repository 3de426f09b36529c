"""mason robustness: how the control laws and the wall fare when the sim's arm is not the controller's model.

Every case perturbs the sim only (services/sim/perturb.py); the controller keeps the nominal URDF.
Three tasks, in process and in lockstep, for ctc, pd_gravity and adaptive: the chapter-6 move
(tools/lib/chapter6.py), the planner's energy-optimal move (predicted against measured energy) and
the default wall. Writes docs/robustness.md, its PNG figures and bench/robustness.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from services.controller.core import ControlOutput, JointController
from services.controller.laws import ComputedTorque, Sample
from services.planner import energy as E
from services.planner.limits import Limits
from services.sim.__main__ import make_sim as service_sim
from services.sim.core import Simulator
from services.sim.perturb import AX12A_RAD_PER_COUNT, Perturbation
from shared import config as config_mod
from shared.config import ROOT, Config, ControllerConfig
from shared.gains import gains as gain_preset
from shared.kinematics import arm_ik
from shared.laws import AdaptiveSettings
from shared.messages import (
    ControllerState,
    Duration,
    Header,
    JointState,
    JointTrajectory,
    JointTrajectoryPoint,
    Time,
    TrajectoryStatus,
)
from shared.robot import RobotModel, urdf_joints
from shared.wall import load_spec, plan_wall
from tools.lib.chapter6 import (
    ARM_JOINTS,
    FROM_POSE,
    SETTLE_BAND_RAD,
    TO_POSE,
    experiment,
)
from tools.lib.plot import COLORS, Figure, Series

LAWS = ("ctc", "pd_gravity", "adaptive")
# the chapter-6 comparison's gains (the thesis's Kp2/Kd2), and the bricklaying launch file's stiff ones
MOVE_GAINS = ("kp2", "stiff")
MOVE_WINDOW_S = 8.0
ENERGY_TF_S = 2.0
WALL_LAUNCH = ROOT / "shared" / "config" / "bricklaying.toml"
MOVE_LAUNCH = ROOT / "shared" / "config" / "demo.toml"
WALL_TOLERANCE_MM = 2.0
WALL_TOLERANCE_DEG = 1.0
STATE_EVERY = 1


@dataclass(frozen=True)
class Case:
    """One perturbation; `brick_kg` is the unknown brick: a payload at the tool on the move (which
    holds nothing otherwise), the real mass of every brick on the wall."""
    slug: str
    label: str
    why: str
    perturbation: Perturbation
    brick_kg: float | None = None

    def for_move(self) -> Perturbation:
        return replace(self.perturbation, payload_kg=self.brick_kg or 0.0)

    def for_wall(self) -> Perturbation:
        return replace(self.perturbation, brick_mass_kg=self.brick_kg)


def cases(payload_limit_kg: float) -> list[Case]:
    """The single perturbations, then the default combination (the last)."""
    deg = math.radians
    return [
        Case("nominal", "nominal", "the sim is the controller's model", Perturbation()),
        Case("mass_up", "link masses +30 %", "every arm link 30 % heavier (mass and inertia)", Perturbation(mass_scale=1.3)),
        Case("mass_down", "link masses -30 %", "every arm link 30 % lighter", Perturbation(mass_scale=0.7)),
        Case("inertia_up", "link inertias +30 %", "rotational inertia alone, mass and centre of mass kept",
             Perturbation(inertia_scale=1.3)),
        Case("friction", "friction 0.05 N m + 0.02 N m s/rad",
             "Coulomb (dof_frictionloss) and viscous (dof_damping) friction on every arm joint, "
             "about 3 % of the stall torque", Perturbation(friction_nm=0.05, damping_nm_s_per_rad=0.02)),
        Case("armature", "armature x2", "reflected rotor inertia twice the launch file's estimate",
             Perturbation(armature_scale=2.0)),
        Case("backlash", "backlash 1 deg", "1 deg of play in every arm joint's gear train",
             Perturbation(backlash_rad=deg(1.0))),
        Case("brick_100g", "unknown brick 100 g", "4 x the wall's 25 g brick, unknown to the controller",
             Perturbation(), 0.1),
        Case("brick_limit", f"unknown brick {payload_limit_kg * 1e3:.0f} g (payload limit)",
             "the heaviest brick the wall planner's torque budget allows", Perturbation(), round(payload_limit_kg, 3)),
        Case("torque", "torque limit 83 %", "the servos' stall torque at a 10 V supply instead of 12 V "
             "(torque goes with voltage): 1.25 N m a servo", Perturbation(effort_scale=10.0 / 12.0)),
        Case("delay_1ms", "delay 1 ms", "joint states reach the controller 1 ms late", Perturbation(delay_s=0.001)),
        Case("delay_2ms", "delay 2 ms", "2 ms late (eight AX-12A read one by one, return delay 0)",
             Perturbation(delay_s=0.002)),
        Case("quantise", "AX-12A encoder", f"positions on the 0.293 deg grid ({AX12A_RAD_PER_COUNT * 1e3:.2f} mrad), "
             "speeds on the 0.111 rpm unit", Perturbation(quantise=True)),
        DEFAULT,
    ]


DEFAULT = Case(
    "default", "default set",
    "a realistic combination: link masses bicep +15 %, forearm -10 %, wrist links +20 %, gripper guide +25 % "
    "(screws, cables, horns the URDF lacks), inertias +15 %, friction 0.03 N m + 0.01 N m s/rad, armature "
    "x1.5, backlash 0.5 deg, a 50 g brick (twice the spec's), stall torque at 11.1 V (a 3S LiPo: 92.5 %), "
    "1 ms delay, the AX-12A encoder grid",
    Perturbation(link_mass_scale=(("bicep_link", 1.15), ("forearm_link", 0.9), ("wrist_1_link", 1.2),
                                  ("wrist_2_link", 1.2), ("gripper_guide_link", 1.25)),
                 inertia_scale=1.15, friction_nm=0.03, damping_nm_s_per_rad=0.01, armature_scale=1.5,
                 backlash_rad=math.radians(0.5), effort_scale=11.1 / 12.0, delay_s=0.001, quantise=True),
    0.05)


DEFAULT_NO_BACKLASH = Case("default_no_backlash", "default set without backlash", "the default set, backlash 0",
                           replace(DEFAULT.perturbation, backlash_rad=0.0), DEFAULT.brick_kg)
EXTRA = [DEFAULT_NO_BACKLASH,
         Case("backlash_0.25deg", "backlash 0.25 deg", "a quarter degree of play", Perturbation(backlash_rad=math.radians(0.25))),
         Case("backlash_0.1deg", "backlash 0.1 deg", "a tenth of a degree", Perturbation(backlash_rad=math.radians(0.1)))]


@dataclass(frozen=True)
class Change:
    """A change to the wall's controller, to try a fix: arm-joint gain factors, the goal's velocity tolerance."""
    kp_scale: float = 1.0
    kd_scale: float = 1.0
    settle_velocity_rad_s: float | None = None

    def describe(self, kp: float, kd: float) -> str:
        parts = []
        if (self.kp_scale, self.kd_scale) != (1.0, 1.0):
            parts.append(f"arm kp x{self.kp_scale:g}, kd x{self.kd_scale:g} ({kp:g} / s^2, {kd:g} / s)")
        if self.settle_velocity_rad_s is not None:
            parts.append(f"goal velocity tolerance {self.settle_velocity_rad_s:g} rad/s")
        return "; ".join(parts) or "as configured"


STIFFER = Change(4.0, 2.0)
# what might fix a broken wall: (case, law, change); ctc_i is IntegralComputedTorque
FIX_PROBES = [("mass_up", "ctc_i", Change()), ("mass_up", "ctc", STIFFER), ("mass_down", "ctc_i", Change()),
              ("friction", "ctc_i", Change()), ("friction", "ctc", STIFFER), ("brick_100g", "ctc_i", Change()),
              ("backlash", "ctc", Change(settle_velocity_rad_s=1.0)),
              ("backlash_0.25deg", "ctc", Change()), ("backlash_0.1deg", "ctc", Change()),
              ("default_no_backlash", "ctc", STIFFER),
              ("default", "ctc", STIFFER), ("default", "ctc_i", Change(settle_velocity_rad_s=1.0)),
              ("default", "ctc", Change(4.0, 2.0, 1.0)), ("default", "adaptive", Change(4.0, 2.0, 1.0))]


class IntegralComputedTorque(ComputedTorque):
    """Computed torque with integral action on the arm's revolute joints, the textbook answer to a
    wrong model: a = qdd_d + Kd e' + Kp e + Ki integral(e), the integral clamped (anti-windup).
    A user law (controller.law = "tools.robustness:IntegralComputedTorque"), tried here as a fix;
    controller.params: ki (1/s^3; with the stiff gains s^3 + 40 s^2 + 400 s + ki is stable below
    16000) and integral_max_rad_s."""

    def __init__(self, model: RobotModel, kp: np.ndarray, kd: np.ndarray, config: ControllerConfig | None = None):
        super().__init__(model, kp, kd, config)
        self.ki = float(self.config.params.get("ki", 4000.0))
        self.limit = float(self.config.params.get("integral_max_rad_s", 0.02))
        kinds = {j.name: j.type for j in urdf_joints(model.urdf_path)}
        self.mask = np.array([kinds[n] in ("revolute", "continuous") for n in model.joint_names])
        self.reset()

    def reset(self) -> None:
        self.integral = np.zeros(self.model.nv)
        self._last_ns: int | None = None

    def torque(self, q_rad: np.ndarray, v_rad_s: np.ndarray, ref: Sample) -> np.ndarray:
        dt = 0.0 if self._last_ns is None else max(ref.stamp_ns - self._last_ns, 0) * 1e-9
        self._last_ns = ref.stamp_ns
        self.integral[self.mask] = np.clip(self.integral[self.mask] + (ref.q - q_rad)[self.mask] * dt,
                                           -self.limit, self.limit)
        a = ref.qdd + self.kd * (ref.qd - v_rad_s) + self.kp * (ref.q - q_rad) + self.ki * self.integral
        return self.model.inverse_dynamics(q_rad, v_rad_s, a)


INTEGRAL_LAW = "tools.robustness:IntegralComputedTorque"
LAW_NAMES = {"ctc_i": INTEGRAL_LAW}


def law_config(cfg: Config, law: str, gains: str | None = None) -> Config:
    c = replace(cfg.controller, law=LAW_NAMES.get(law, law), gains=gains or cfg.controller.gains)
    return replace(cfg, controller=c)


def make_ctl(cfg: Config, robot: RobotModel) -> JointController:
    c = cfg.controller
    return JointController(robot, c.law, c.gains, c.kp or None, c.kd or None, state_every=STATE_EVERY,
                           settle_tolerance_rad=c.settle_tolerance_rad, settle_timeout_s=0.2,
                           settle_velocity_rad_s=c.settle_velocity_rad_s, settle_dwell_s=c.settle_dwell_s,
                           config=c)


def make_sim(cfg: Config, start: np.ndarray, joint_names: list[str], p: Perturbation) -> Simulator:
    """The sim service's own, started at `start`, with no table, no wall and no payload of the file's
    (the move's unknown brick is the perturbation's)."""
    sim_cfg = replace(cfg.sim, table=False, wall="", payload_kg=0.0)
    robot = replace(cfg.robot, initial_position=dict(zip(joint_names, map(float, start))))
    return service_sim(replace(cfg, sim=sim_cfg, robot=robot), perturbation=p)


# --- the move ---
@dataclass
class MoveResult:
    law: str
    gains: str
    case: str
    rms_mrad: float              # over all arm joints and the window
    max_mrad: float
    final_mrad: float            # largest arm-joint error at the end
    settling_s: float | None     # every arm joint within SETTLE_BAND_RAD to the end; None: never
    peak_torque_nm: list[float]  # per arm joint, |applied torque|
    saturated_steps: int
    status: str
    estimate_kg: float | None
    t_s: list[float] = dataclasses.field(default_factory=list, repr=False)       # for the figure (every 10 ms)
    err_mrad: list[float] = dataclasses.field(default_factory=list, repr=False)


def gains_config(cfg: Config, wall_cfg: Config, law: str, gains: str) -> Config:
    """`gains` "stiff": the wall's custom gains (shared/config/bricklaying.toml); else a preset name."""
    if gains == "stiff":
        c = replace(cfg.controller, law=LAW_NAMES.get(law, law), gains="custom", kp=list(wall_cfg.controller.kp),
                    kd=list(wall_cfg.controller.kd))
        return replace(cfg, controller=c)
    return law_config(cfg, law, gains)


def _step(ctl: JointController, js: JointState, law: str) -> tuple[ControlOutput, ControllerState]:
    """The step's output and its state; make_ctl's controller (not lockstep, state_every=1) has both."""
    out = ctl.update(js)
    if out is None or out.state is None:
        raise RuntimeError(f"{law}: the controller gave no command or no state on a step")
    return out, out.state


def run_move(cfg: Config, robot: RobotModel, traj: JointTrajectory, start: np.ndarray, law: str,
             p: Perturbation, window_s: float, case: str, gains: str = "kp2") -> MoveResult:
    """The chapter-6 move in lockstep: the sim's true output against the controller's reference;
    `cfg` has the law and gains already (gains_config)."""
    lc = cfg
    sim = make_sim(lc, start, robot.joint_names, p)
    ctl = make_ctl(lc, robot)
    if ctl.submit(traj) is not None:
        raise RuntimeError(f"{law}: the controller refused the chapter-6 trajectory")
    n = round(window_s / (sim.dt_ns * 1e-9))
    err = np.zeros((n, ARM_JOINTS))
    t = np.zeros(n)
    peak = np.zeros(ARM_JOINTS)
    status = "executing"
    for k in range(n):
        js = sim.state()
        truth = sim.position
        out, state = _step(ctl, js, law)
        desired = state.desired.positions
        err[k] = (desired - truth)[:ARM_JOINTS]
        t[k] = sim.time_ns * 1e-9
        if out.status is not None and out.status.state in (TrajectoryStatus.SUCCEEDED, TrajectoryStatus.ABORTED):
            status = "succeeded" if out.status.state == TrajectoryStatus.SUCCEEDED else "aborted"
        sim.apply(out.command)
        sim.step()
        peak = np.maximum(peak, np.abs(sim.effort[:ARM_JOINTS]))
    big = np.abs(err).max(axis=1)
    above = np.flatnonzero(big >= SETTLE_BAND_RAD)
    settling = 0.0 if not len(above) else (float(t[above[-1] + 1]) if above[-1] + 1 < n else None)
    diag = ctl.law_diagnostics()
    est = float(diag["payload_mass_kg"]) if "payload_mass_kg" in diag else None
    every = 10
    return MoveResult(law, gains, case, float(np.sqrt(np.mean(err ** 2))) * 1e3, float(big.max()) * 1e3, float(big[-1]) * 1e3,
                      settling, peak.round(4).tolist(), ctl.saturated_steps, status, est, t[::every].round(4).tolist(),
                      (big[::every] * 1e3).round(5).tolist())


# --- the planner's energy, predicted and measured ---
@dataclass
class EnergyResult:
    law: str
    case: str
    predicted_j: float           # electrical, the planner's (services/planner/energy.py)
    measured_j: float            # electrical, from the perturbed sim's applied torques and motor speeds
    predicted_work_j: float      # positive mechanical work
    measured_work_j: float
    max_error_mrad: float

    @property
    def ratio(self) -> float:
        return self.measured_j / self.predicted_j


def energy_move(cfg: Config, robot: RobotModel) -> E.EnergyTrajectory:
    lim = Limits.for_model(robot, cfg.planner.max_velocity, cfg.planner.max_acceleration, cfg.planner.max_jerk)
    q0 = robot.vector(cfg.planner.poses[FROM_POSE], default=robot.vector(cfg.robot.initial_position))
    q1 = robot.vector(cfg.planner.poses[TO_POSE], default=q0)
    return E.plan(robot, q0, q1, E.EnergyLimits.for_model(robot, lim=lim), E.PROFILE_OPTIONS, ENERGY_TF_S)


def run_energy(cfg: Config, robot: RobotModel, et: E.EnergyTrajectory, law: str, p: Perturbation, case: str) -> EnergyResult:
    """Follow the energy-optimal move from rest on it; measure over [0, tf] as the planner predicts.
    `cfg` has the law and gains already (gains_config)."""
    lc = cfg
    sim = make_sim(lc, et.q0, robot.joint_names, p)
    ctl = make_ctl(lc, robot)
    period = cfg.planner.sample_period_s
    times = np.minimum(np.arange(math.ceil(et.tf_s / period - 1e-9) + 1) * period, et.tf_s)
    q, v, a = et.sample(times)
    msg = JointTrajectory(Header(Time.from_ns(0)), list(robot.joint_names),
                          [JointTrajectoryPoint(q[k], v[k], a[k], np.zeros(0), Duration.from_s(float(x)))
                           for k, x in enumerate(times)])
    if ctl.submit(msg) is not None:
        raise RuntimeError(f"{law}: the controller refused the energy-optimal trajectory")
    n = round(et.tf_s / (sim.dt_ns * 1e-9))
    t_s, qd, tau = np.zeros(n + 1), np.zeros((n + 1, robot.nv)), np.zeros((n + 1, robot.nv))
    worst = 0.0
    for k in range(n + 1):
        out, state = _step(ctl, sim.state(), law)
        worst = max(worst, float(np.abs((state.desired.positions - sim.position)[:ARM_JOINTS]).max()))
        sim.apply(out.command)
        # the torque that acts over the coming step, at the motor's speed (with backlash the motor
        # turns through the gap while the link does not)
        t_s[k], qd[k], tau[k] = sim.time_ns * 1e-9, sim.motor_velocity, sim.effort
        sim.step()
    copper = E.ServoElectrics().copper_coefficient(E.servo_counts(robot))
    m = E.measure_energy(t_s, qd, tau, copper)
    return EnergyResult(law, case, et.measures.electrical_j, m.electrical_j, et.measures.positive_work_j,
                        m.positive_work_j, worst * 1e3)


# --- the wall ---
@dataclass
class WallResult:
    law: str
    case: str
    variant: str                 # "" or what was changed to try a fix (gains)
    placed: int
    total: int
    state: str
    mean_error_mm: float
    max_error_mm: float
    max_yaw_deg: float
    collisions: int
    drops: int
    regrasps: int
    energy_j: float
    time_s: float
    errors_mm: list[float]
    message: str

    @property
    def held(self) -> bool:
        return (self.placed == self.total and self.max_error_mm <= WALL_TOLERANCE_MM
                and self.max_yaw_deg <= WALL_TOLERANCE_DEG)


def run_wall(cfg: Config, law: str, p: Perturbation, case: str, max_bricks: int | None,
             change: Change | None = None) -> WallResult:
    """The wall in-process (tools/lib/wall_run.py); `change` alters the controller to try a fix."""
    from tools.lib.wall_run import build_in_process

    spec = load_spec(cfg.sim.wall)
    lc = law_config(cfg, law)
    variant = ""
    if change is not None:
        c = lc.controller
        kp = [x * change.kp_scale for x in c.kp[:ARM_JOINTS]] + list(c.kp[ARM_JOINTS:])
        kd = [x * change.kd_scale for x in c.kd[:ARM_JOINTS]] + list(c.kd[ARM_JOINTS:])
        lc = replace(lc, controller=replace(c, kp=kp, kd=kd, settle_velocity_rad_s=change.settle_velocity_rad_s or
                                            c.settle_velocity_rad_s))
        variant = change.describe(kp[0], kd[0])
    run = build_in_process(lc, spec, max_bricks=max_bricks, perturbation=p)
    r = run.report
    return WallResult(law, case, variant, r.placed, r.total, r.state, r.mean_error_mm, r.max_error_mm, r.max_yaw_error_deg,
                      r.collisions, r.drops, r.regrasps, r.energy_j, r.time_s,
                      [b.error_mm for b in r.bricks], r.message)


# --- figures ---
def plot_moves(path: Path, moves: list[MoveResult], case_list: list[Case]) -> None:
    fig = Figure(len(LAWS), len(MOVE_GAINS), "chapter-6 move: largest arm-joint error (reference - true output), "
                 "log10 rad", panel_px=(560, 380))
    shown = ("nominal", "mass_up", "friction", "backlash", "brick_100g", "quantise", "delay_2ms", "default")
    for col, law in enumerate(LAWS):
        for row, gains in enumerate(MOVE_GAINS):
            series = []
            for k, slug in enumerate(shown):
                m = next((m for m in moves if (m.law, m.case, m.gains) == (law, slug, gains)), None)
                if m is not None:
                    y = np.log10(np.maximum(np.array(m.err_mrad) * 1e-3, 1e-5))
                    series.append(Series(slug, np.array(m.t_s), y, COLORS[k] if slug != "default" else (0, 0, 0)))
            fig.panel(col, row, f"{law}, {gains} gains", "t (s)", "log10 rad", series)
    fig.save(path)


def plot_energy(path: Path, energies: list[EnergyResult], case_list: list[Case]) -> None:
    fig = Figure(1, 1, f"energy-optimal move {FROM_POSE} -> {TO_POSE} in {ENERGY_TF_S:g} s: measured / predicted "
                       "electrical energy", panel_px=(900, 420))
    x = np.arange(len(case_list))
    series = []
    for k, law in enumerate(LAWS):
        y = np.array([next((e.ratio for e in energies if e.law == law and e.case == c.slug), np.nan) for c in case_list])
        series.append(Series(law, x + 0.1 * (k - 1), y, COLORS[k], markers=True, line=False))
    series.append(Series("", np.array([x[0] - 0.5, x[-1] + 0.5]), np.ones(2), (160, 160, 160)))
    fig.panel(0, 0, f"x = 0 ... {len(case_list) - 1}: the perturbations, numbered as in the report "
                    f"(0 nominal, {len(case_list) - 1} the default set)", "case", "ratio", series)
    fig.save(path)


def plot_walls(path: Path, walls: list[WallResult], case_list: list[Case]) -> None:
    """Max placement error and max yaw error per case and law (a wall not built to the end: left out)."""
    fig = Figure(1, 2, f"wall: largest placement error (mm, top) and yaw error (deg, bottom); limits "
                       f"{WALL_TOLERANCE_MM:g} mm, {WALL_TOLERANCE_DEG:g} deg; only walls with every brick placed",
                 panel_px=(1100, 360))
    slugs = [c.slug for c in case_list]
    probes = sorted({(w.case, w.law, w.variant) for w in walls if w.variant}, key=lambda k: [x for x in k])
    x_of = {**{(c, law, ""): float(i) for i, c in enumerate(slugs) for law in LAWS + ("ctc_i",)},
            **{k: float(len(slugs) + i) for i, k in enumerate(probes)}}
    n = len(slugs) + len(probes)
    for row, (attr, limit, unit) in enumerate((("max_error_mm", WALL_TOLERANCE_MM, "mm"),
                                               ("max_yaw_deg", WALL_TOLERANCE_DEG, "deg"))):
        series = []
        for k, law in enumerate(LAWS + ("ctc_i",)):
            pts = [(x_of[(w.case, w.law, w.variant)], getattr(w, attr)) for w in walls
                   if w.law == law and w.placed == w.total and (w.case, w.law, w.variant) in x_of]
            if pts:
                x, y = np.array(pts).T
                series.append(Series(law, x, y, COLORS[k], markers=True, line=False))
        series.append(Series("", np.array([-0.5, n - 0.5]), np.full(2, limit), (0, 0, 0)))
        title = (f"x = 0 ... {len(slugs) - 1}: the perturbations, {len(slugs)} ... {n - 1}: the fixes tried, "
                 "numbered as in the report")
        fig.panel(0, row, title, "case", unit, series)
    fig.save(path)


# --- the report ---
def fmt(x: float | None, d: int = 2, none: str = "—") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return none
    return f"{x:.{d}f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mason robustness", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(ROOT / "docs" / "robustness"), help="where the PNG figures go")
    ap.add_argument("--doc", default=str(ROOT / "docs" / "robustness.md"), help="the report")
    ap.add_argument("--json", default=str(ROOT / "bench" / "robustness.json"), help="the figures as JSON")
    ap.add_argument("--quick", action="store_true", help="nominal and default only, 1.5 s move, 2 bricks")
    args = ap.parse_args(argv)
    try:
        move_cfg, wall_cfg = config_mod.load(str(MOVE_LAUNCH)), config_mod.load(str(WALL_LAUNCH))
    except config_mod.ConfigError as exc:
        print(f"mason robustness: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    robot = RobotModel(move_cfg.robot.urdf_path, move_cfg.robot.tool_frame, move_cfg.robot.armature)
    wall_robot = RobotModel(wall_cfg.robot.urdf_path, wall_cfg.robot.tool_frame, wall_cfg.robot.armature)
    limit_kg = plan_wall(load_spec(wall_cfg.sim.wall), wall_robot, arm_ik(wall_robot)).payload_limit_kg
    all_cases = cases(limit_kg)
    if args.quick:
        all_cases = [all_cases[0], all_cases[-1]]
    window_s = 1.5 if args.quick else MOVE_WINDOW_S
    traj, start = experiment(move_cfg, robot, window_s)
    et = energy_move(move_cfg, robot)
    moves: list[MoveResult] = []
    energies: list[EnergyResult] = []
    for c in all_cases:
        for law in LAWS:
            for gains in MOVE_GAINS:
                t1 = time.perf_counter()
                lc = gains_config(move_cfg, wall_cfg, law, gains)
                moves.append(run_move(lc, robot, traj, start, law, c.for_move(), window_s, c.slug, gains))
                m = moves[-1]
                print(f"  move   {c.slug:<12} {law:<10} {gains:<5} rms {m.rms_mrad:8.3f} mrad  max {m.max_mrad:7.2f}  "
                      f"settle {fmt(m.settling_s)}  {time.perf_counter() - t1:5.1f} s", flush=True)
            # the planner's moves run under the wall's stiff gains
            energies.append(run_energy(gains_config(move_cfg, wall_cfg, law, "stiff"), robot, et, law, c.for_move(), c.slug))
            e = energies[-1]
            print(f"  energy {c.slug:<12} {law:<10} {e.measured_j:.4f} / {e.predicted_j:.4f} J", flush=True)
    walls: list[WallResult] = []
    for c in all_cases:
        for law in LAWS:
            t1 = time.perf_counter()
            walls.append(run_wall(wall_cfg, law, c.for_wall(), c.slug, 2 if args.quick else None))
            w = walls[-1]
            print(f"  wall   {c.slug:<12} {law:<10} {w.placed}/{w.total} max {w.max_error_mm:.2f} mm "
                  f"{w.max_yaw_deg:.3f} deg  {'held' if w.held else 'BROKEN'}  {time.perf_counter() - t1:5.1f} s", flush=True)
    for slug, law, change in FIX_PROBES:
        probe = next((c for c in all_cases + EXTRA if c.slug == slug), None)
        if probe is None or (args.quick and slug != "default"):
            continue
        walls.append(run_wall(wall_cfg, law, probe.for_wall(), probe.slug, 2 if args.quick else None, change))
        w = walls[-1]
        print(f"  fix    {probe.slug:<12} {law:<10} {w.variant or 'as configured'}: {w.placed}/{w.total} "
              f"max {w.max_error_mm:.2f} mm {w.max_yaw_deg:.3f} deg  {'held' if w.held else 'BROKEN'}", flush=True)
    elapsed = time.perf_counter() - t0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plot_moves(out / "move_error.png", moves, all_cases)
    plot_energy(out / "energy.png", energies, all_cases)
    plot_walls(out / "wall_error.png", walls, all_cases)
    doc = Path(args.doc)
    doc.write_text(report(all_cases, moves, energies, walls, limit_kg, elapsed, args.quick, doc, out,
                          error_stiffness(robot, move_cfg, wall_cfg), robot.joint_names[:ARM_JOINTS],
                          robot.effort_max[:ARM_JOINTS]))
    data = {"generated_by": "just robustness" + (" --quick" if args.quick else ""), "elapsed_s": round(elapsed, 1),
            "payload_limit_kg": limit_kg, "default": DEFAULT.label, "default_why": DEFAULT.why,
            "cases": [{"slug": c.slug, "label": c.label, "why": c.why, "brick_kg": c.brick_kg,
                       "perturbation": {k: v for k, v in c.perturbation.changed().items()}} for c in all_cases],
            "move": [{k: v for k, v in dataclasses.asdict(m).items() if k not in ("t_s", "err_mrad")} for m in moves],
            "energy": [dict(dataclasses.asdict(e), ratio=e.ratio) for e in energies],
            "wall": [dict(dataclasses.asdict(w), held=w.held) for w in walls]}
    Path(args.json).write_text(json.dumps(data, indent=1, allow_nan=True))
    print(f"wrote {doc}, {args.json} and 3 figures in {out} ({elapsed:.0f} s)")
    return 0


def probe_keys(walls: list[WallResult]) -> list[tuple[str, str, str]]:
    """The fixes tried, in the order the figure and the report number them."""
    return sorted({(w.case, w.law, w.variant) for w in walls if w.variant})


def error_stiffness(robot: RobotModel, cfg: Config, wall_cfg: Config) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """diag M(q), computed torque's error stiffness diag M(q) Kp (N m/rad) with the wall's gains, and
    |g(q)|, at the move's goal pose: how far an unmodelled torque pushes each joint off (dtau / (M Kp))."""
    q = robot.vector(cfg.planner.poses[TO_POSE], default=robot.vector(cfg.robot.initial_position))
    m = np.diag(robot.mass_matrix(q))[:ARM_JOINTS]
    return m, m * np.array(wall_cfg.controller.kp[:ARM_JOINTS]), np.abs(robot.gravity(q)[:ARM_JOINTS])


def report(case_list: list[Case], moves: list[MoveResult], energies: list[EnergyResult], walls: list[WallResult],
           limit_kg: float, elapsed_s: float, quick: bool, doc: Path, figs: Path,
           stiffness: tuple[np.ndarray, np.ndarray, np.ndarray], joint_names: list[str],
           effort_max: np.ndarray) -> str:
    rel = figs.relative_to(doc.parent) if figs.is_relative_to(doc.parent) else figs
    window = MOVE_WINDOW_S if not quick else 1.5
    L = ["# Robustness: the controller's model against a different arm", "",
         (f"Generated by `just robustness`{' --quick' if quick else ''} (tools/robustness.py) in {elapsed_s:.0f} s "
          "of wall time on a shared 2-core machine. Each case perturbs the **sim's** MuJoCo model and measurement "
          "path only (`services/sim/perturb.py`); the controller and the planner keep the nominal URDF. Every run "
          "is the sim and controller cores in lockstep in one process (the wall: `tools/lib/wall_run.py`'s in-process "
          "build, the same cores as `just wall --in-process`). The figures are in `bench/robustness.json`."), "",
         "## The perturbations", "", "| # | case | what | physics (services/sim/perturb.py fields) |",
         "|---:|---|---|---|"]
    for i, c in enumerate(case_list):
        phys = c.perturbation.describe()
        if c.brick_kg:
            phys = (phys + "; " if phys != "nominal" else "") + f"brick {c.brick_kg * 1e3:g} g"
        L.append(f"| {i} | {c.slug} | {c.label}: {c.why} | {phys} |")
    L += ["", (f"**The default set** (`tools/robustness.py` `DEFAULT`) is the last row: {DEFAULT.why}. "
               f"The payload limit ({limit_kg * 1e3:.0f} g) is the wall planner's: the heaviest brick whose weight "
               "needs at most half of each servo's stall torque at the wall's poses (shared/wall.py). On the move "
               "the brick is a payload at the tool frame; on the wall it is the real mass of every brick (the spec "
               "says 25 g, and the planner and controller plan with that)."),
          "", "## Results", "",
          (f"**Move**: the chapter-6 experiment of `tools/compare_controllers.py` ({FROM_POSE} -> {TO_POSE}, "
           f"time-optimal, held to {window:g} s, 0.05 rad initial error on every arm joint), with the thesis's "
           "kp2 gains and with the wall's stiff gains (Kp 400 / s^2, Kd 40 / s); error = reference - **true** "
           "output position over the five arm joints (not what the controller measured); RMS / max / at the end "
           f"of the window, mrad; settling: every arm joint within {SETTLE_BAND_RAD * 1e3:g} mrad to the end. "
           "**Wall**: the default wall (shared/config/wall.toml, 9 bricks) with the bricklaying launch file's "
           "gains; placement error = each brick's centre against the spec (3-D) and its yaw; the wall "
           f"**holds** when every brick is placed within {WALL_TOLERANCE_MM:g} mm and {WALL_TOLERANCE_DEG:g} deg."), "",
          "| case | law | " + " | ".join(f"move, {g}: RMS / max / end, settling (s)" for g in MOVE_GAINS) +
          " | bricks placed | placement max (mm) | mean (mm) | yaw max (deg) | wall |",
          "|---|---|" + "---|" * len(MOVE_GAINS) + "---:|---:|---:|---:|---|"]
    for c in case_list:
        for law in LAWS:
            ms = [next((m for m in moves if (m.case, m.law, m.gains) == (c.slug, law, g)), None) for g in MOVE_GAINS]
            w = next((w for w in walls if (w.case, w.law, w.variant) == (c.slug, law, "")), None)
            move = [("—" if m is None else f"{m.rms_mrad:.1f} / {m.max_mrad:.0f} / {m.final_mrad:.1f}, "
                     f"{fmt(m.settling_s, 2, f'> {window:g}')}") for m in ms]
            L.append(f"| {c.slug} | {law} | " + " | ".join(move) + " | " + " | ".join(wall_cells(w)) + " |")
    keys = probe_keys(walls)
    if keys:
        L += ["", ("**Fixes tried on the wall** (ctc_i: computed torque with integral action on the arm joints, "
                   "`IntegralComputedTorque` in tools/robustness.py, run as a user law, Ki 4000 / s^3):"), "",
              "| # | case | law | change | bricks placed | placement max (mm) | mean (mm) | yaw max (deg) | wall |",
              "|---:|---|---|---|---:|---:|---:|---:|---|"]
        for i, k in enumerate(keys):
            w = next(w for w in walls if (w.case, w.law, w.variant) == k)
            L.append(f"| {len(case_list) + i} | {w.case} | {w.law} | {w.variant} | " + " | ".join(wall_cells(w)) + " |")
    L += ["", "## Energy: the planner's prediction against the perturbed arm", "",
          (f"The energy-optimal move {FROM_POSE} -> {TO_POSE} in {ENERGY_TF_S:g} s (services/planner/energy.py, "
           "the planner's `energy` profile), followed from rest on the trajectory under the wall's stiff gains. "
           "Predicted: the planner's electrical energy (the work the servos cannot recover plus copper losses, "
           "AX-12A constants) and positive mechanical work, on its own model. Measured: the same measures "
           "(`measure_energy`) from the torques the perturbed sim applied (after its saturation) at the motors' "
           "speeds, over [0, tf]."), "",
          ("| case | law | predicted electrical (J) | measured (J) | measured / predicted | predicted work (J) | "
          "measured work (J) | max error (mrad) |"), "|---|---|---:|---:|---:|---:|---:|---:|"]
    for e in energies:
        L.append(f"| {e.case} | {e.law} | {e.predicted_j:.4f} | {e.measured_j:.4f} | {e.ratio:.4f} | "
                 f"{e.predicted_work_j:.4f} | {e.measured_work_j:.4f} | {e.max_error_mrad:.2f} |")
    L += ["", "## What it shows", ""]
    L += findings(case_list, moves, energies, walls, stiffness, joint_names, effort_max)
    L += ["", "## Figures", "",
          "Each law's largest arm-joint error on the move, under a selection of the perturbations:", "",
          f"![move error]({rel}/move_error.png)", "",
          "The planner's energy against the perturbed sim's, per case (x: the case's number above):", "",
          f"![energy]({rel}/energy.png)", "",
          "The wall's largest placement and yaw errors (x: the numbers of the two tables above):", "",
          f"![wall error]({rel}/wall_error.png)", "",
          "## How each perturbation is modelled", "",
          ("- **Masses, inertias, friction, damping, armature, torque limit**: MuJoCo model parameters "
           "(`body_mass`, `body_inertia`, `dof_frictionloss`, `dof_damping`, `dof_armature`, `actuator_ctrlrange`), "
           "set after compiling, then `mj_setConst`. Friction and damping act on the five arm joints; the torque "
           "limit on every servo (the gripper too)."),
          ("- **Backlash**: a second hinge in series with each arm joint, on the same axis and anchor, free within "
           "+-b/2 between stops as stiff as the servo's end stops (5 ms constraint time constant); the motor joint "
           "keeps the armature, so when the torque reverses the motor turns through the gap while the link coasts. "
           "The encoder reads the link (the AX-12A's potentiometer is on the output shaft); `Simulator.position` "
           "is the link, `motor_position` the motor."),
          ("- **An unknown brick**: on the move a point-like box of that mass at the tool frame "
           "(`shared.scene.Payload`); on the wall every brick body's mass and inertia, scaled to that mass."),
          ("- **Delay**: the controller receives the joint state of d physics steps ago, stamped now (its clock "
           "runs on; the arm's state is old)."),
          (f"- **Quantisation**: positions rounded to the AX-12A's count ({AX12A_RAD_PER_COUNT * 1e3:.3f} mrad, "
           "300 deg over counts 0 ... 1023, as services/servo_bridge/units.py converts them), speeds to its "
           "0.111 rpm unit."),
          "",
          ("Without a perturbation (or with the neutral one) the Simulator builds and steps exactly as before: "
           "tests/test_perturb.py checks bit-identical states, and that each perturbation changes the physics it "
           "names (gravity torque by the mass factor, the friction torque a joint must overcome, the terminal "
           "speed tau / d, M(q)'s armature, the saturated torque, the gap the motor turns through, the encoder "
           "grid, the delay in steps) and that a bad one is refused naming its field."), ""]
    return "\n".join(L)


def wall_cells(w: WallResult | None) -> list[str]:
    if w is None:
        return ["—"] * 5
    verdict = "held" if w.held else f"**broken** ({w.state}; collisions {w.collisions}, drops {w.drops})"
    return [f"{w.placed}/{w.total}", fmt(w.max_error_mm), fmt(w.mean_error_mm), fmt(w.max_yaw_deg, 3), verdict]


def wall_gains_kp(case_list: list[Case]) -> list[float]:
    return list(config_mod.load(str(WALL_LAUNCH)).controller.kp[:ARM_JOINTS])


def why_broken(w: WallResult) -> str:
    """The wall's abort in the terms of the analysis: a steady error, a joint that never rests, a lost grip."""
    m = re.search(r"error ([0-9.]+) rad, ([0-9.]+) rad/s still above the goal tolerance \(([0-9.]+) rad, ([0-9.]+) rad/s",
                  w.message)
    if "is empty" in w.message:
        return "the brick slips out of the gripper on the way (the dispenser is emptied by regrasps)"
    if m:
        err, verr, tol, vtol = (float(x) for x in m.groups())
        if err >= tol:
            return f"a steady error of {err * 1e3:.0f} mrad at the end of a move, above the {tol * 1e3:.0f} mrad goal tolerance"
        if verr >= vtol:
            return (f"a joint that never comes to rest: {verr:.3f} rad/s at the end of a move (goal tolerance "
                    f"{vtol:g} rad/s) while the position error is only {err * 1e3:.1f} mrad")
    if w.placed == w.total:
        return f"placed, but off by up to {fmt(w.max_error_mm)} mm / {fmt(w.max_yaw_deg, 2)} deg"
    return w.message


def findings(case_list: list[Case], moves: list[MoveResult], energies: list[EnergyResult], walls: list[WallResult],
             stiffness: tuple[np.ndarray, np.ndarray, np.ndarray], joint_names: list[str],
             effort_max: np.ndarray) -> list[str]:
    L: list[str] = []
    label = {c.slug: c.label for c in case_list + EXTRA}
    main = {(w.case, w.law): w for w in walls if not w.variant}
    probes = {(w.case, w.law, w.variant): w for w in walls if w.variant}
    move_by = {(m.case, m.law, m.gains): m for m in moves}
    wall_cfg = config_mod.load(str(WALL_LAUNCH))
    d = [(law, main.get(("default", law))) for law in LAWS]
    singles = [c.slug for c in case_list if c.slug not in ("nominal", "default") and all(
        main.get((c.slug, law)) is not None and not main[(c.slug, law)].held for law in LAWS)]
    fixed = [(k, w) for k, w in sorted(probes.items()) if k[0] == "default" and w.held]
    if any(w is not None for _, w in d):
        verdict = ("holds" if all(w is not None and w.held for _, w in d) else
                   "does not hold for any of the three laws" if not any(w is not None and w.held for _, w in d) else
                   "holds for " + ", ".join(law for law, w in d if w is not None and w.held) + " only")
        alone = ("The perturbations that break it alone for every law are " + ", ".join(label[k] for k in singles) +
                 "; the default set has friction, backlash and link-mass errors at once. ") if singles else ""
        L.append(f"- **Verdict: with the default set the wall {verdict}.** " + alone +
                 ("With the controller changed it holds: " + "; ".join(
                     f"{law}, {variant}: {w.placed}/{w.total} placed, max {fmt(w.max_error_mm)} mm, "
                     f"{fmt(w.max_yaw_deg, 2)} deg" for (_, law, variant), w in fixed) + ". " if fixed else
                  "None of the changes tried made it hold. ") +
                 "Why, and what each change does, below.")
    if any(w is not None for _, w in d):
        L.append("- **The default set on the wall**: " + "; ".join(
            f"{law} {w.placed}/{w.total} placed, " + ("**holds**, max " + f"{fmt(w.max_error_mm)} mm, "
                                                         f"{fmt(w.max_yaw_deg, 2)} deg" if w.held else
                                                         "**breaks**: " + why_broken(w))
            for law, w in d if w is not None) + ".")
    held = [c.slug for c in case_list if c.slug != "nominal" and any(
        main.get((c.slug, law)) is not None and main[(c.slug, law)].held for law in LAWS)]
    if held:
        L.append("- **The wall holds under** " + ", ".join(
            f"{label[k]} ({', '.join(law for law in LAWS if main.get((k, law)) is not None and main[(k, law)].held)})"
            for k in held) + ".")
    broken = [c.slug for c in case_list if c.slug not in ("nominal", "default") and any(
        main.get((c.slug, law)) is not None and not main[(c.slug, law)].held for law in LAWS)]
    for k in broken:
        ws = [(law, main[(k, law)]) for law in LAWS if main.get((k, law)) is not None and not main[(k, law)].held]
        L.append(f"- **{label[k]} breaks the wall** for " + "; ".join(f"{law} ({w.placed}/{w.total} placed: "
                                                                      f"{why_broken(w)})" for law, w in ws) + ".")
    m_diag, k_err, grav = stiffness
    softer = np.array(wall_gains_kp(case_list)) / gain_preset("kp2", ARM_JOINTS)[0][:ARM_JOINTS]
    L.append("- **Why a model error breaks the wall: computed torque's error stiffness is M(q) Kp, and M is small "
             "at the wrist.** With the wall's Kp = 400 / s^2, at the move's goal pose, diag M(q) = " +
             ", ".join(f"{n} {x * 1e3:.2f}" for n, x in zip(joint_names, m_diag)) + " g m^2 and the restoring "
             "torque per radian of error is " + ", ".join(f"{n} {x:.2f}" for n, x in zip(joint_names, k_err)) +
             " N m/rad. An unmodelled torque dtau leaves a steady error dtau / (M Kp): 0.05 N m of Coulomb friction "
             "is " + ", ".join(f"{n} {0.05 / x * 1e3:.0f}" for n, x in zip(joint_names, k_err)) + " mrad, and a "
             f"30 % error of the shoulder's gravity load ({grav[1]:.2f} N m there) is "
             f"{0.3 * grav[1] / k_err[1] * 1e3:.0f} mrad: the wrist's friction error and the shoulder's gravity error are above the "
             "20 mrad goal tolerance the controller checks before the planner moves on, and above the 10 mrad that "
             "a 2 mm placement allows at 0.2 m of reach. The thesis's kp2 gains are "
             f"{softer.min():.0f}-{softer.max():.0f} times softer still, which is why every model "
             "error on the move with kp2 costs hundreds of mrad. Neither ctc nor pd_gravity has anything that "
             "grows against a steady error; the adaptive law's only unknown is a payload at the tool, which can "
             "stand in for some of a link-mass error at one pose but not for friction.")
    for (case, law, variant), w in sorted(probes.items()):
        L.append(f"- Fix tried, **{label.get(case, case)}** with {law}, {variant}: {w.placed}/{w.total} placed, " +
                 (f"**holds** (max {fmt(w.max_error_mm)} mm, {fmt(w.max_yaw_deg, 2)} deg)" if w.held else
                  f"still broken: {why_broken(w)}") + ".")
    fr = probes.get(("friction", "ctc_i", "as configured"))
    if fr is not None and not fr.held:
        L.append("- **Integral action does not fix Coulomb friction** (ctc_i under friction: "
                 f"{why_broken(fr)}): the integral winds up while the joint sticks, breaks it loose, overshoots, "
                 "and the joint hunts about the target (stick-slip). It does fix a steady torque error: link masses "
                 "and an unknown brick (table above). Friction wants stiffer gains, or a friction feed-forward "
                 "identified on the arm.")
    ad_up, ad_down = main.get(("mass_up", "adaptive")), main.get(("mass_down", "adaptive"))
    if ad_up is not None and ad_down is not None and ad_up.held and not ad_down.held:
        L.append("- **The adaptive law holds under heavier links and a heavier brick but not lighter links**: its "
                 "payload estimate at the tool takes up extra weight, but is kept within "
                 f"[0, {wall_cfg.controller.settings(AdaptiveSettings).mass_max_kg:g}] kg "
                 "(controller.law_settings.adaptive.mass_max_kg), and a "
                 "lighter arm would need a negative payload.")
    tq = move_by.get(("torque", "ctc", "stiff"))
    tc = next((c for c in case_list if c.slug == "torque"), None)
    if tq is not None and tc is not None:
        lim = tc.perturbation.effort_scale * effort_max
        L.append(f"- **The {tc.label}** changes nothing measurable: the largest torques of the move under the stiff "
                 "gains (" + ", ".join(f"{n} {x:.2f}" for n, x in zip(joint_names, tq.peak_torque_nm)) +
                 " N m) stay below the lowered limits (" + ", ".join(f"{x:.2f}" for x in lim) + " N m; the "
                 "shoulder and elbow are mirrored pairs).")
    qm = move_by.get(("quantise", "ctc", "stiff"))
    qw = main.get(("quantise", "ctc"))
    if qm is not None and qw is not None:
        L.append(f"- **The AX-12A encoder grid** ({AX12A_RAD_PER_COUNT * 1e3:.2f} mrad a count) keeps the move from "
                 f"settling into the {SETTLE_BAND_RAD * 1e3:g} mrad band (end error {qm.final_mrad:.1f} mrad under "
                 f"ctc, stiff gains): the controller cannot see an error below half a count. The wall holds with it "
                 f"(ctc max {fmt(qw.max_error_mm)} mm against {fmt(main[('nominal', 'ctc')].max_error_mm)} nominal).")
    L.append("- **Backlash** decouples the link from the motor inside the gap. The arm's shoulder and elbow are "
             "loaded by gravity and rest against one side; the yaw, the wrist pitch near vertical and the wrist "
             "roll carry almost no load, and under a stiff effort-mode loop the motor, whose only inertia is its "
             "armature, crosses the gap back and forth: a limit cycle whose speed, not its amplitude (at most the "
             "gap), fails the goal's 0.03 rad/s velocity check. With that check relaxed the same arm places the "
             "bricks (table above). What would fix it on the real arm: a controller that judges rest on a filtered "
             "or motor-side speed and drops its derivative gain inside the gap (or a backlash inverse), or "
             "preloaded (anti-backlash) gearing; and the AX-12A in its own position mode closes its loop on the "
             "same potentiometer, so it sees the same gap.")
    if ("brick_limit", "ctc") in main:
        L.append("- **A brick at the planner's payload limit is not a torque problem but a grip problem**: the "
                 "squeeze is about 1.05 N (the gripper's gain times its 3 mm closing target, below its 1.5 N effort "
                 "limit), and two rubber pads (friction 1.2) hold 2 x 1.2 x 1.05 N = 2.5 N, about 0.26 kg at rest "
                 "and less while the arm accelerates. The payload limit the wall planner checks "
                 "(half of each servo's stall torque) should also bound the brick by the grip: m <= 2 mu F / g.")
    for gains in MOVE_GAINS:
        parts = []
        for law in LAWS:
            n = move_by.get(("nominal", law, gains))
            dm = move_by.get(("default", law, gains))
            if n is not None and dm is not None:
                parts.append(f"{law} {n.rms_mrad:.1f} -> {dm.rms_mrad:.1f} mrad RMS (end {n.final_mrad:.1f} -> "
                             f"{dm.final_mrad:.1f})")
        if parts:
            L.append(f"- **The move, {gains} gains, nominal -> default set**: " + "; ".join(parts) + ".")
    for law in LAWS:
        en = [e for e in energies if e.law == law]
        if en:
            lo, hi = min(en, key=lambda e: e.ratio), max(en, key=lambda e: e.ratio)
            nom = next((e for e in en if e.case == "nominal"), None)
            L.append(f"- **Energy, {law}**: measured / predicted {nom.ratio:.4f} nominal (the prediction is the sim's "
                     f"own model), from {lo.ratio:.2f} ({label[lo.case]}) to {hi.ratio:.2f} ({label[hi.case]}); "
                     f"the default set {next((e.ratio for e in en if e.case == 'default'), float('nan')):.2f}." if nom
                     else f"- **Energy, {law}**: see the table.")
    L.append("- **What the energy figures mean**: the planner's electrical energy is dominated by copper losses, "
             "which go with the square of the torque, so a heavier arm or brick costs more than its weight ratio "
             "(the prediction is a lower bound only for an arm at least as heavy as the model); friction can "
             "lower it on a move that goes down, since it brakes for free what the motors would brake with current.")
    return L


if __name__ == "__main__":
    raise SystemExit(main())
