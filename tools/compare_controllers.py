"""The thesis's chapter 6 experiment, over the bus: one trajectory under every control law and gain preset,
with and without a payload the controller's model does not know.

    python -m tools.compare_controllers [--out docs/control] [--quick] [--jobs 2] [--window-s 8]
                                        [--keep DIR] [--reuse DIR]

Each case is a real launch (router, recorder, sim, controller as OS processes, lockstep, on a private
bus from tools/variants.py): the sim starts 0.05 rad off the trajectory's start on every arm joint,
as the thesis's error system starts from a non-zero error; this tool sends the controller one
trajectory (home -> above_pick of the launch file, planned by the planner's core, then held) and
waits for its end. Everything reported is read back from each run's MCAP recording, over the same
window for every case. The payload is a 50 g brick at the tool frame (sim.payload_kg), which only the
sim knows.

Writes into --out: report.md (tables of RMS and max tracking error per joint, settling time, peak
torque, energy, and what they show) and PNG figures: <case>.png (joint position, velocity and error
against time, the thesis's Figs. 6.1-6.6) and comparison.png (every case's largest error against
time, and the adaptive law's payload estimate).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.controller.laws import AdaptiveComputedTorque, Sample
from services.planner.core import Limits, plan_segment
from shared import config as config_mod
from shared import topics
from shared.bus import Bus
from shared.follow import TrajectoryFollower
from shared.config import ROOT
from shared.gains import gains as gain_preset
from shared.messages import Duration, JointTrajectory, JointTrajectoryPoint, Time, TrajectoryStatus
from shared.robot import RobotModel
from tools.analysis import iter_messages
from tools.energy_sweep import COLORS, Figure, Series
from tools.launch import Launcher, run_goal
from tools.variants import write_variant

PAYLOAD_KG = 0.05             # a 50 g brick in the gripper
START_OFFSET_RAD = 0.05       # initial error on every arm joint
SETTLE_BAND_RAD = 1e-3        # settled: every arm joint's error stays below this (2 % of the offset)
FROM_POSE, TO_POSE = "home", "above_pick"
ARM_JOINTS = 5                # the thesis's five; the gripper is held and left out of the tables


@dataclass(frozen=True)
class Case:
    law: str
    gains: str
    payload_kg: float

    @property
    def label(self) -> str:
        return f"{self.law} {self.gains}" + (f" + {self.payload_kg * 1e3:g} g" if self.payload_kg else "")

    @property
    def slug(self) -> str:
        return f"{self.law}_{self.gains}" + ("_payload" if self.payload_kg else "")


LAWS_AND_GAINS = [("ctc", "kp1"), ("ctc", "kp2"), ("pd", "kp2"), ("pd_gravity", "kp2"), ("adaptive", "kp2")]
FULL = [Case(law, g, m) for m in (0.0, PAYLOAD_KG) for law, g in LAWS_AND_GAINS]
QUICK = [Case("ctc", "kp2", PAYLOAD_KG), Case("adaptive", "kp2", PAYLOAD_KG)]


def experiment(cfg: config_mod.Config, robot: RobotModel, window_s: float) -> tuple[JointTrajectory, np.ndarray]:
    """The trajectory (planned move, then held until `window_s`) and the arm's start, off by the offset."""
    lim = Limits.for_model(robot, cfg.planner.max_velocity, cfg.planner.max_acceleration, cfg.planner.max_jerk)
    q0 = robot.vector(cfg.planner.poses[FROM_POSE], default=robot.vector(cfg.robot.initial_position))
    q1 = robot.vector(cfg.planner.poses[TO_POSE], default=q0)
    traj = plan_segment(robot, q0, q1, lim, "time", cfg.planner.sample_period_s, stamp=Time.from_ns(0))
    end = traj.points[-1]
    if window_s > end.time_from_start.s:
        traj.points.append(JointTrajectoryPoint(end.positions.copy(), np.zeros(robot.nv), np.zeros(robot.nv),
                                                np.zeros(0), Duration.from_s(window_s)))
    start = q0.copy()
    start[:ARM_JOINTS] += START_OFFSET_RAD
    return traj, start


def send_trajectory(bus: Bus, traj: JointTrajectory, timeout_s: float) -> tuple[TrajectoryStatus | None, float]:
    """Send the trajectory as a FollowJointTrajectory goal; its final status and how long it took."""
    t0 = time.monotonic()
    st = TrajectoryFollower(bus).follow(traj, timeout_s)
    return st, time.monotonic() - t0


def run_case(case: Case, workdir: Path, base: Path, traj: JointTrajectory, start: np.ndarray,
             joint_names: list[str]) -> Path:
    """One launch; returns its recording."""
    overrides = {
        "run": {"name": f"cmp-{case.slug}", "time_mode": "lockstep"},
        "robot": {"initial_position": {n: float(x) for n, x in zip(joint_names, start)}},
        # the experiment is about control: no table for a sagging arm to land on
        "sim": {"table": False, "payload_kg": case.payload_kg},
        "controller": {"law": case.law, "gains": case.gains, "settle_timeout_s": 0.2},
        "launch": {"services": ["router", "recorder", "sim", "controller"]},
    }
    path = write_variant(workdir / case.slug, overrides, base=base)
    session = run_goal(Launcher(path, echo=False), "compare", lambda bus: send_trajectory(bus, traj, 300.0))
    why = session.failed()
    if why:
        raise RuntimeError(f"{case.label}: {why}")
    assert session.recording is not None
    return Path(session.recording)


# --- what a recording says ---
@dataclass
class RunData:
    case: Case
    joint_names: list[str]
    t_s: np.ndarray                  # joint states, one per stamp
    q: np.ndarray
    v: np.ndarray
    effort: np.ndarray               # what the sim applied
    t_cs: np.ndarray                 # controller states
    error: np.ndarray                # desired - actual
    estimate: list[tuple[float, float]] = field(default_factory=list)   # (t, payload kg) from diagnostics
    status: str = ""


def read_run(case: Case, path: Path, window_s: float) -> RunData:
    js: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    cs_t, cs_e, est = [], [], []
    names: list[str] = []
    status = ""
    keys = {topics.JOINT_STATES.key, topics.CONTROLLER_STATE.key, topics.DIAGNOSTICS.key, topics.CONTROLLER_STATUS.key}
    end_ns = int(round(window_s * 1e9))
    for key, msg, _, _ in iter_messages(path, keys):
        if key == topics.JOINT_STATES.key:
            t = msg.header.stamp.ns
            if t <= end_ns:
                js.setdefault(t, (msg.position.copy(), msg.velocity.copy(), msg.effort.copy()))   # lockstep repeats
            names = names or list(msg.name)
        elif key == topics.CONTROLLER_STATE.key:
            if msg.header.stamp.ns <= end_ns:
                cs_t.append(msg.header.stamp.ns * 1e-9)
                cs_e.append(np.asarray(msg.error.positions, float))
        elif key == topics.CONTROLLER_STATUS.key:
            status = {TrajectoryStatus.SUCCEEDED: "succeeded", TrajectoryStatus.ABORTED: "aborted",
                      TrajectoryStatus.REJECTED: "rejected"}.get(msg.state, status)
        else:
            for st in msg.status:
                if st.name == "controller":
                    for kv in st.values:
                        if kv.key == "payload_mass_kg" and msg.header.stamp.ns <= end_ns:
                            est.append((msg.header.stamp.ns * 1e-9, float(kv.value)))
    ts = sorted(js)
    q, v, tau = (np.array([js[t][i] for t in ts]) for i in range(3))
    order = np.argsort(cs_t, kind="stable")
    return RunData(case, names, np.array(ts) * 1e-9, q, v, tau, np.array(cs_t)[order], np.array(cs_e)[order],
                   est, status)


@dataclass
class Metrics:
    rms_rad: np.ndarray              # per arm joint
    max_rad: np.ndarray
    settling_s: float | None         # None: not settled within the window
    peak_tau_nm: np.ndarray          # per arm joint, |applied torque|
    positive_work_j: float
    final_error_rad: float           # largest arm-joint error at the end of the window
    decay_per_s: np.ndarray          # measured envelope decay rate per arm joint (nan where too few points)
    estimate_kg: float | None        # the adaptive law's last reported payload estimate


def envelope_decay(t: np.ndarray, e: np.ndarray, floor: float = 2e-4) -> float:
    """Exponential decay rate (1/s) of |e|'s envelope (its running maximum from the end), fitted where it
    lies between `floor` and half its start, so the initial transient and the noise floor stay out."""
    env = np.maximum.accumulate(np.abs(e)[::-1])[::-1]
    keep = (env > floor) & (env < 0.5 * env[0])
    if keep.sum() < 20:
        return float("nan")
    slope = np.polyfit(t[keep], np.log(env[keep]), 1)[0]
    return float(-slope)


def metrics(d: RunData) -> Metrics:
    e = d.error[:, :ARM_JOINTS]
    big = np.abs(e).max(axis=1)
    above = np.flatnonzero(big >= SETTLE_BAND_RAD)
    if not len(above):
        settling: float | None = 0.0
    elif above[-1] + 1 < len(big):
        settling = float(d.t_cs[above[-1] + 1])
    else:
        settling = None
    # zero-order hold: the torque applied at state k acts until state k+1; each servo is its own motor,
    # so one joint's braking does not pay for another's driving: clamp per joint, then add
    power = np.maximum(d.effort * d.v, 0.0).sum(axis=1)
    work = float(np.sum(power[:-1] * np.diff(d.t_s)))
    return Metrics(np.sqrt(np.mean(e ** 2, axis=0)), np.abs(e).max(axis=0), settling,
                   np.abs(d.effort[:, :ARM_JOINTS]).max(axis=0), work, float(big[-1]),
                   np.array([envelope_decay(d.t_cs, e[:, i]) for i in range(ARM_JOINTS)]),
                   d.estimate[-1][1] if d.estimate else None)


def predicted_decay(kp: np.ndarray, kd: np.ndarray) -> np.ndarray:
    """The slowest decay rate of e'' + Kd e' + Kp e = 0 per joint: the smallest -Re of its roots."""
    return np.array([min(-np.roots([1.0, b, k]).real) for k, b in zip(kp, kd)])


# --- figures ---
def plot_run(path: Path, d: RunData, window_s: float) -> None:
    every = max(1, len(d.t_s) // 1500)
    t = d.t_s[::every]
    fig = Figure(3, 1, f"{d.case.label}: {FROM_POSE} -> {TO_POSE} from a {START_OFFSET_RAD} rad initial error "
                       f"(cf. thesis Figs. 6.1-6.6)", panel_px=(560, 360))
    names = d.joint_names[:ARM_JOINTS]
    fig.panel(0, 0, "joint position", "t (s)", "rad",
              [Series(n, t, d.q[::every, i], COLORS[i]) for i, n in enumerate(names)])
    fig.panel(1, 0, "joint velocity", "t (s)", "rad/s",
              [Series(n, t, d.v[::every, i], COLORS[i]) for i, n in enumerate(names)])
    fig.panel(2, 0, "tracking error (desired - actual)", "t (s)", "rad",
              [Series(n, d.t_cs, d.error[:, i], COLORS[i]) for i, n in enumerate(names)])
    fig.save(path)


def plot_comparison(path: Path, runs: list[RunData]) -> None:
    fig = Figure(3, 1, "largest arm-joint error, log10 (rad), and the adaptive law's payload estimate", panel_px=(560, 360))
    for col, with_payload in enumerate((False, True)):
        series = []
        for k, d in enumerate(r for r in runs if (r.case.payload_kg > 0) == with_payload):
            big = np.abs(d.error[:, :ARM_JOINTS]).max(axis=1)
            series.append(Series(f"{d.case.law} {d.case.gains}", d.t_cs, np.log10(np.maximum(big, 1e-6)), COLORS[k]))
        if series:
            fig.panel(col, 0, f"{'with' if with_payload else 'without'} the unknown {PAYLOAD_KG * 1e3:g} g payload",
                      "t (s)", "log10 rad", series)
    est = []
    for k, d in enumerate(r for r in runs if r.estimate):
        ts, ms = np.array(d.estimate).T
        est.append(Series(d.case.label, ts, ms * 1e3, COLORS[k], markers=True))
    if est:
        t_end = max(s.x.max() for s in est)
        est.append(Series("true payload", np.array([0.0, t_end]), np.array([PAYLOAD_KG * 1e3] * 2), COLORS[7]))
        fig.panel(2, 0, "payload estimate (diagnostics, ~1 Hz)", "t (s)", "g", est)
    fig.save(path)


# --- the report ---
def fmt_s(x: float | None, window_s: float) -> str:
    return f"> {window_s:g}" if x is None else f"{x:.2f}"


def report(runs: list[RunData], ms: dict[Case, Metrics], window_s: float, wall_s: float, quick: bool,
           cfg: config_mod.Config, robot: RobotModel, reused: bool = False) -> str:
    names = robot.joint_names[:ARM_JOINTS]
    L = ["# Controller comparison (thesis chapter 6, reproduced and extended)", "",
         "Generated by `just compare-controllers`" + (" --quick" if quick else "") +
         f" (tools/compare_controllers.py){'' if reused else f' in {wall_s:.0f} s of wall time'}. Every case is a lockstep run of the "
         "router, recorder, sim and controller as separate processes on a private bus; every number below is read "
         "back from that run's MCAP recording.", "",
         f"**The experiment.** The planned move {FROM_POSE} -> {TO_POSE} of `shared/config/demo.toml` (time-optimal "
         f"profile, {max(0.0, window_s):g} s window: the move, then a hold), with the arm starting "
         f"{START_OFFSET_RAD} rad off the trajectory's start on each of the five arm joints, as the thesis's error "
         f"system starts from a non-zero error. \"+ {PAYLOAD_KG * 1e3:g} g\" runs give the sim a {PAYLOAD_KG * 1e3:g} g "
         "brick at the tool frame (`sim.payload_kg`) that the controller's model does not have. Gains: the "
         "thesis's Kp1/Kd1 and Kp2/Kd2 (`shared/gains.py`); pd and pd_gravity scale them by diag M(q_home); the "
         "adaptive law is Slotine-Li with the same gains (K_D = M0 Kd, Lambda = Kp/Kd) and "
         f"Gamma = {cfg.controller.adaptive_gamma_mass:g} kg^2/(N m) on the payload mass (docs/control.md). "
         "Errors are desired - actual, from `controller/state` (100 Hz); torques and energy from "
         "`joint_states` (1 kHz, the torque the sim applied). Energy is the positive mechanical work "
         "sum_i integral max(tau_i q_i', 0) dt (servos do not recover braking energy).", ""]
    L += ["## Tracking error per joint", "", "RMS error over the window (mrad):", "",
          "| case | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for d in runs:
        L.append(f"| {d.case.label} | " + " | ".join(f"{x * 1e3:.2f}" for x in ms[d.case].rms_rad) + " |")
    L += ["", "Max |error| over the window (mrad):", "",
          "| case | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for d in runs:
        L.append(f"| {d.case.label} | " + " | ".join(f"{x * 1e3:.1f}" for x in ms[d.case].max_rad) + " |")
    L += ["", "## Settling, torque, energy", "",
          f"Settling time: from the start until every arm joint's error stays below {SETTLE_BAND_RAD * 1e3:g} mrad "
          f"({SETTLE_BAND_RAD / START_OFFSET_RAD:.0%} of the initial error) to the end of the window.", "",
          "| case | settling time (s) | error at the end (mrad) | peak torque (N m, joint) | energy (J) | "
          "payload estimate (g) | outcome |", "|---|---:|---:|---|---:|---:|---|"]
    for d in runs:
        m = ms[d.case]
        j = int(np.argmax(m.peak_tau_nm))
        est = "—" if m.estimate_kg is None else f"{m.estimate_kg * 1e3:.1f}"
        L.append(f"| {d.case.label} | {fmt_s(m.settling_s, window_s)} | {m.final_error_rad * 1e3:.2f} | "
                 f"{m.peak_tau_nm[j]:.3f} ({names[j]}) | {m.positive_work_j:.3f} | {est} | {d.status or '—'} |")
    L += ["", "## What it shows", ""]
    L += findings(runs, ms, window_s, names, payload_sag(cfg, robot))
    L += ["", "## Figures", "",
          "Each case's joint positions, velocities and errors against time (the thesis's Figs. 6.1-6.3 are "
          "ctc kp1, Figs. 6.4-6.6 ctc kp2):", ""]
    for d in runs:
        L.append(f"- {d.case.label}: ![{d.case.slug}]({d.case.slug}.png)")
    L += ["", "All cases at once, and the payload estimate:", "", "![comparison](comparison.png)", ""]
    return "\n".join(L)


def findings(runs: list[RunData], ms: dict[Case, Metrics], window_s: float, names: list[str],
             sag: tuple[np.ndarray, np.ndarray]) -> list[str]:
    by = {d.case: ms[d.case] for d in runs}
    L: list[str] = []

    def rms_all(c: Case) -> float:
        return float(np.sqrt(np.mean(by[c].rms_rad ** 2)))

    c1, c2 = Case("ctc", "kp1", 0.0), Case("ctc", "kp2", 0.0)
    for c in (c1, c2):
        if c in by:
            kp, kd = gain_preset(c.gains, len(names))
            pred = predicted_decay(kp, kd)
            meas = by[c].decay_per_s
            L.append(f"- **{c.label}: the errors converge as the linear error system e'' + Kd e' + Kp e = 0 says.** "
                     f"Largest error {START_OFFSET_RAD * 1e3:.0f} mrad at the start, "
                     f"{by[c].final_error_rad * 1e3:.2f} mrad after {window_s:g} s. Envelope decay rate per joint, "
                     "measured (predicted from the gains' slowest root), 1/s: " +
                     ", ".join(f"{n} {m:.2f} ({p:.2f})" if np.isfinite(m) else f"{n} — ({p:.2f})"
                               for n, m, p in zip(names, meas, pred)) + ".")
    if c1 in by and c2 in by:
        s1, s2 = by[c1].settling_s, by[c2].settling_s
        slow = predicted_decay(*gain_preset("kp1", len(names)))
        j = int(np.argmin(slow))
        L.append(f"- **Kp2 responds faster.** Settling time {fmt_s(s2, window_s)} s with Kp2 against "
                 f"{fmt_s(s1, window_s)} s with Kp1; RMS error over all arm joints {rms_all(c2) * 1e3:.2f} against "
                 f"{rms_all(c1) * 1e3:.2f} mrad. Kp1's slowest root ({names[j]}, {slow[j]:.2f} 1/s) needs about "
                 f"{np.log(START_OFFSET_RAD / SETTLE_BAND_RAD) / slow[j]:.0f} s to bring its error into the band.")
    for law in ("pd", "pd_gravity"):
        c = Case(law, "kp2", 0.0)
        if c in by and c2 in by:
            L.append(f"- **Computed torque against {law} (Kp2, no payload):** RMS error over all arm joints "
                     f"{rms_all(c) * 1e3:.1f} against {rms_all(c2) * 1e3:.2f} mrad, "
                     f"{rms_all(c) / rms_all(c2):.1f} times smaller with ctc; max error {by[c].max_rad.max() * 1e3:.0f} "
                     f"against {by[c2].max_rad.max() * 1e3:.0f} mrad.")
    ca, cc = Case("adaptive", "kp2", PAYLOAD_KG), Case("ctc", "kp2", PAYLOAD_KG)
    if ca in by and cc in by:
        ratio = by[cc].rms_rad / by[ca].rms_rad
        est = by[ca].estimate_kg
        g_p, stiff = sag
        L.append(f"- **Adaptive against computed torque under the unknown {PAYLOAD_KG * 1e3:g} g payload (Kp2):** "
                 f"RMS error over all arm joints {rms_all(ca) * 1e3:.2f} against {rms_all(cc) * 1e3:.1f} mrad, "
                 f"{rms_all(cc) / rms_all(ca):.1f} times smaller; per joint " +
                 ", ".join(f"{n} {r:.1f}x" for n, r in zip(names, ratio)) +
                 f". Error at the end of the window {by[ca].final_error_rad * 1e3:.2f} against "
                 f"{by[cc].final_error_rad * 1e3:.0f} mrad. Computed torque with a model that lacks the brick "
                 f"only has its feedback against the brick's weight, and the thesis's gains are soft: at "
                 f"{TO_POSE} the brick asks " + ", ".join(f"{names[i]} {abs(g_p[i]):.3f} N m" for i in (1, 2)) +
                 " while the error feedback M(q) Kp gives " +
                 ", ".join(f"{names[i]} {stiff[i]:.3f}" for i in (1, 2, 3)) +
                 " N m per rad, so the arm sags by a good part of a radian (and further, as the sag turns the "
                 "wrist from vertical and the brick's weight starts to act on it). The adaptive law learns the "
                 "brick" + (f" (last reported estimate {est * 1e3:.1f} g)" if est is not None else "") +
                 " and its error converges as without a payload.")
        c0 = Case("adaptive", "kp2", 0.0)
        if c0 in by and c2 in by:
            L.append(f"- **Without a payload** the adaptive law's RMS error is {rms_all(c0) * 1e3:.2f} against "
                     f"{rms_all(c2) * 1e3:.2f} mrad under computed torque ({rms_all(c0) / rms_all(c2):.2f} times), and "
                     f"it settles in {fmt_s(by[c0].settling_s, window_s)} against {fmt_s(by[c2].settling_s, window_s)} s; "
                     f"its last reported estimate is {(by[c0].estimate_kg or 0.0) * 1e3:.1f} g. Its feedback K_D s "
                     "is diagonal in the joints while M(q) is not, so the initial errors of the shoulder and elbow "
                     "disturb the wrist (the larger wrist_pitch error above), where computed torque decouples the "
                     "joints exactly.")
    return L


def payload_sag(cfg: config_mod.Config, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """At the goal pose: the payload's weight torque per joint (N m) and computed torque's error
    stiffness diag M(q) Kp (N m/rad) with Kp2, the numbers behind the sag."""
    kp, kd = gain_preset("kp2", robot.nv)
    law = AdaptiveComputedTorque(robot, kp, kd, cfg.controller)
    q = robot.vector(cfg.planner.poses[TO_POSE], default=robot.vector(cfg.robot.initial_position))
    zero = np.zeros(robot.nv)
    law.torque(q, zero, Sample(q, zero, zero))
    return law.regressor[:, 0] * PAYLOAD_KG, np.diag(robot.mass_matrix(q)) * kp


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason compare-controllers", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default=str(config_mod.DEFAULT_CONFIG), help="base launch file (poses, robot)")
    p.add_argument("--out", default=str(ROOT / "docs" / "control"), help="where report.md and the PNGs go")
    p.add_argument("--quick", action="store_true", help="two cases (ctc, adaptive; with the payload), a 1.5 s window")
    p.add_argument("--window-s", type=float, default=None, help="simulated time per case (default 8, quick 1.5)")
    p.add_argument("--jobs", type=int, default=2, help="cases run at once (each is a lockstep launch)")
    p.add_argument("--keep", default="", help="keep the runs' launch files and recordings in this folder")
    p.add_argument("--reuse", default="", help="analyse the recordings a --keep run left in this folder, run nothing")
    args = p.parse_args(argv)
    window_s = args.window_s or (1.5 if args.quick else 8.0)
    cases = QUICK if args.quick else FULL
    try:
        cfg = config_mod.load(args.config)
    except config_mod.ConfigError as exc:
        print(f"mason compare-controllers: {exc}", file=sys.stderr)
        return 2
    robot = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    traj, start = experiment(cfg, robot, window_s)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="mason-compare-") as tmp:
        work = Path(args.keep) if args.keep else Path(tmp)

        def one(case: Case) -> RunData:
            t_case = time.monotonic()
            if args.reuse:
                found = sorted((Path(args.reuse) / case.slug / "recordings").glob("*.mcap"))
                if not found:
                    raise RuntimeError(f"{case.label}: no recording under {Path(args.reuse) / case.slug}")
                rec = found[-1]
            else:
                rec = run_case(case, work, Path(args.config), traj, start, robot.joint_names)
            d = read_run(case, rec, window_s)
            print(f"  {case.label:<22} {d.status or 'no status':<10} {time.monotonic() - t_case:5.1f} s", flush=True)
            return d

        print(f"compare-controllers: {len(cases)} cases, {window_s:g} s each, {args.jobs} at a time")
        try:
            with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
                runs = list(pool.map(one, cases))
        except RuntimeError as exc:
            print(f"mason compare-controllers: {exc}", file=sys.stderr)
            return 1
    wall_s = time.monotonic() - t0
    ms = {d.case: metrics(d) for d in runs}
    for d in runs:
        plot_run(out / f"{d.case.slug}.png", d, window_s)
    plot_comparison(out / "comparison.png", runs)
    (out / "report.md").write_text(report(runs, ms, window_s, wall_s, args.quick, cfg, robot, bool(args.reuse)))
    print(f"wrote {out / 'report.md'} and {len(runs) + 1} figures in {wall_s:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
