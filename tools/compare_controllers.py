"""mason compare-controllers: the thesis's chapter 6 experiment, over the bus (or in process): one
trajectory under every control law and gain preset, with and without a payload the controller's
model does not know.

Each case is a real launch on a private bus (or, `--in-process`, the same cores without one); the
arm starts 0.05 rad off on every arm joint and everything reported is read back from the run's
recording. Writes report.md and PNG figures into --out; the method and the findings: docs/control.md
(The chapter 6 experiment).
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

from services.controller.__main__ import make_controller
from services.controller.laws import AdaptiveComputedTorque, Sample, home_inertia
from services.sim.__main__ import make_sim
from shared import config as config_mod
from shared import topics
from shared.bus import Bus
from shared.config import ROOT
from shared.follow import TrajectoryFollower
from shared.gains import gains as gain_preset
from shared.laws import AdaptiveSettings
from shared.messages import ControllerState, DiagnosticArray, JointState, JointTrajectory, TrajectoryStatus
from shared.recording.reader import iter_messages
from shared.robot import RobotModel
from tools.lib.chapter6 import ARM_JOINTS, FROM_POSE, SETTLE_BAND_RAD, START_OFFSET_RAD, TO_POSE, experiment
from tools.lib.launcher import Launcher, run_goal
from tools.lib.plot import COLORS, Figure, Series
from tools.lib.variants import write_variant

PAYLOAD_KG = 0.05             # a 50 g brick in the gripper
DECAY_REL_TOL = 0.10          # "converge as predicted": every measured decay rate within 10 % of its root
OVERSHOOT_TOL_RAD = 2e-3      # "overshoot as predicted": every joint within 2 mrad of the error system's
SAME_REL = 0.05               # two RMS jerks or torque rates within 5 % are "about the same"
TUNED_SAG_SHARE = 0.5         # tuned pd: gravity's static error at most this share of the settle tolerance
PD_LAWS = ("pd", "pd_gravity")
SAG_RAD = 10 * SETTLE_BAND_RAD  # the payload finding's "the arm sags": more error than this left at the end


@dataclass(frozen=True)
class Case:
    law: str
    gains: str
    payload_kg: float
    tuning: str = ""          # "tuned": pd laws with tuned_pd's gains; "": the preset as the law scales it

    @property
    def label(self) -> str:
        tune = " tuned" if self.tuning else (" untuned" if self.law in PD_LAWS else "")
        return f"{self.law} {self.gains}{tune}" + (f" + {self.payload_kg * 1e3:g} g" if self.payload_kg else "")

    @property
    def slug(self) -> str:
        return f"{self.law}_{self.gains}" + (f"_{self.tuning}" if self.tuning else "") + (
            "_payload" if self.payload_kg else "")


LAWS_AND_GAINS = [("ctc", "kp1", ""), ("ctc", "kp2", ""), ("pd", "kp2", "tuned"), ("pd_gravity", "kp2", "tuned"),
                  ("pd", "kp2", ""), ("pd_gravity", "kp2", ""), ("adaptive", "kp2", "")]
FULL = [Case(law, g, m, t) for m in (0.0, PAYLOAD_KG) for law, g, t in LAWS_AND_GAINS]
QUICK = [Case("ctc", "kp2", PAYLOAD_KG), Case("adaptive", "kp2", PAYLOAD_KG)]


@dataclass(frozen=True)
class PDTuning:
    """Gains for a pd law matched to computed torque's closed loop (see tuned_pd)."""
    kp: np.ndarray                 # 1/s^2, in the PD laws' units (they multiply by M0 = diag M(q_home))
    kd: np.ndarray                 # 1/s
    inertia_kg_m2: np.ndarray      # the move's mean diag M(q), which the match is made at
    scale: np.ndarray              # natural frequency over computed torque's, per joint (1: the same)
    stiffness_nm_rad: np.ndarray   # M0 kp: the torque per rad of error
    damping_nm_s_rad: np.ndarray   # M0 kd
    gravity_nm: np.ndarray         # the largest |g(q)| along the reference
    sag_rad: np.ndarray            # gravity's static error the law leaves: 0 with gravity, |g| / stiffness without
    matched_sag_rad: np.ndarray    # the same without a gravity term at s = 1: why pure PD needs s > 1


def reference_inertia(robot: RobotModel, traj: JointTrajectory) -> np.ndarray:
    """diag M(q) along the trajectory's points, averaged over time (trapezoid): the inertia the arm
    has during the run, the hold at the goal included."""
    t = np.array([p.time_from_start.s for p in traj.points])
    m = np.array([np.diag(robot.mass_matrix(p.positions)) for p in traj.points])
    if len(t) < 2 or t[-1] <= t[0]:
        return m[0]
    return np.sum(0.5 * (m[1:] + m[:-1]) * np.diff(t)[:, None], axis=0) / (t[-1] - t[0])


def tuned_pd(robot: RobotModel, traj: JointTrajectory, kp: np.ndarray, kd: np.ndarray, gravity: bool,
             sag_limit_rad: float) -> PDTuning:
    """PD gains with computed torque's closed loop on each arm joint. With M_bar the move's mean diag M,
    the PD torque M_bar (s^2 Kp e + s Kd e') makes M_bar e'' + M_bar s Kd e' + M_bar s^2 Kp e = 0 about
    the reference: natural frequency s sqrt(Kp) and the same damping ratio Kd / (2 sqrt(Kp)). s = 1 with
    the gravity term. Without it, gravity is a disturbance whose static error at stiffness M_bar s^2 Kp
    is |g| / (M_bar s^2 Kp): at s = 1 several radians for the thesis's gains, so the law could not
    finish the move; s is raised per joint to the least that keeps it within `sag_limit_rad`."""
    if not sag_limit_rad > 0:
        raise ValueError(f"sag_limit_rad must be > 0, not {sag_limit_rad}")
    n = min(ARM_JOINTS, robot.nv)
    m0, m_bar = home_inertia(robot), reference_inertia(robot, traj)
    g_max = np.max(np.abs([robot.gravity(p.positions) for p in traj.points]), axis=0)
    scale = np.ones(robot.nv)
    if not gravity:
        with np.errstate(divide="ignore"):
            need = np.sqrt(g_max[:n] / (m_bar[:n] * kp[:n] * sag_limit_rad))
        scale[:n] = np.maximum(1.0, need)
    out_kp, out_kd = kp.astype(float).copy(), kd.astype(float).copy()
    ratio = m_bar[:n] / m0[:n]
    out_kp[:n] = kp[:n] * scale[:n] ** 2 * ratio
    out_kd[:n] = kd[:n] * scale[:n] * ratio
    stiff = m0 * out_kp
    sag = np.zeros(robot.nv) if gravity else g_max / stiff
    matched = np.zeros(robot.nv)
    matched[:n] = g_max[:n] / (m_bar[:n] * kp[:n])
    return PDTuning(out_kp, out_kd, m_bar, scale, stiff, m0 * out_kd, g_max, sag, matched)


def case_gains(case: Case, cfg: config_mod.Config, robot: RobotModel, traj: JointTrajectory
               ) -> tuple[np.ndarray, np.ndarray]:
    """The (Kp, Kd) a case runs with: its preset, or tuned_pd's for a tuned pd law."""
    kp, kd = gain_preset(case.gains, robot.nv)
    if not case.tuning:
        return kp, kd
    if case.tuning != "tuned" or case.law not in PD_LAWS:
        raise ValueError(f"{case.label}: tuning {case.tuning!r} is only defined for {PD_LAWS} ('tuned')")
    t = tuned_pd(robot, traj, kp, kd, case.law == "pd_gravity", TUNED_SAG_SHARE * cfg.controller.settle_tolerance_rad)
    return t.kp, t.kd


def case_overrides(case: Case, start: np.ndarray, joint_names: list[str], kp: np.ndarray, kd: np.ndarray
                   ) -> dict:
    """The launch-file sections that make a case, for the launch and the in-process run alike."""
    return {
        "run": {"name": f"cmp-{case.slug}", "time_mode": "lockstep"},
        "robot": {"initial_position": {n: float(x) for n, x in zip(joint_names, start)}},
        # the experiment is about control: no table for a sagging arm to land on
        "sim": {"table": False, "payload_kg": case.payload_kg},
        "controller": {"law": case.law, "gains": "custom", "kp": [float(x) for x in kp],
                       "kd": [float(x) for x in kd], "settle_timeout_s": 0.2},
        "launch": {"services": ["router", "recorder", "sim", "controller"]},
    }


def send_trajectory(bus: Bus, traj: JointTrajectory, timeout_s: float) -> tuple[TrajectoryStatus | None, float]:
    """Send the trajectory as a FollowJointTrajectory goal; its final status and how long it took."""
    t0 = time.monotonic()
    st = TrajectoryFollower(bus).follow(traj, timeout_s)
    return st, time.monotonic() - t0


def run_case(case: Case, workdir: Path, base: Path, traj: JointTrajectory, start: np.ndarray,
             joint_names: list[str], gains: tuple[np.ndarray, np.ndarray] | None = None) -> Path:
    """One launch; returns its recording. `gains`: (Kp, Kd) to run with, case_gains' (default: the case's
    preset, which a tuned case does not run with)."""
    if gains is None and case.tuning:
        raise ValueError(f"{case.label}: pass its gains (case_gains)")
    kp, kd = gains if gains is not None else gain_preset(case.gains, len(joint_names))
    path = write_variant(workdir / case.slug, case_overrides(case, start, joint_names, kp, kd), base=base)
    session = run_goal(Launcher(path, echo=False), "compare", lambda bus: send_trajectory(bus, traj, 300.0))
    why = session.failed()
    if why:
        raise RuntimeError(f"{case.label}: {why}")
    assert session.recording is not None
    return Path(session.recording)


STATUS_NAMES = {TrajectoryStatus.SUCCEEDED: "succeeded", TrajectoryStatus.ABORTED: "aborted",
                TrajectoryStatus.REJECTED: "rejected"}


def loop_run(case: Case, workdir: Path, base: Path, traj: JointTrajectory, start: np.ndarray, window_s: float,
             gains: tuple[np.ndarray, np.ndarray] | None = None) -> RunData:
    """The case in this process: the sim's and the controller's cores built from the same launch file
    as run_case's, stepped in lockstep for `window_s`, sampled as the services publish (joint states
    every step, controller state every controller.state_every steps, diagnostics once a second)."""
    if gains is None and case.tuning:
        raise ValueError(f"{case.label}: pass its gains (case_gains)")
    cfg0 = config_mod.load(base)
    names = RobotModel(cfg0.robot.urdf_path, cfg0.robot.tool_frame, cfg0.robot.armature).joint_names
    kp, kd = gains if gains is not None else gain_preset(case.gains, len(names))
    cfg = config_mod.load(write_variant(workdir / case.slug, case_overrides(case, start, names, kp, kd), base=base))
    sim, ctl = make_sim(cfg), make_controller(cfg)
    if ctl.submit(traj) is not None:
        raise RuntimeError(f"{case.label}: the controller refused the trajectory")
    js_t, js_q, js_v, js_tau = [], [], [], []
    cs_t, cs_e, cs_ev, cs_qdd, est = [], [], [], [], []
    status = ""
    end_ns = round(window_s * 1e9)
    diag_every = round(1e9 / sim.dt_ns)
    # past the window only until the controller's verdict on the goal (it comes after the last point)
    last_ns = end_ns + round((cfg.controller.settle_timeout_s + 1.0) * 1e9)
    while sim.time_ns <= end_ns or (not status and sim.time_ns <= last_ns):
        st = sim.state()
        inside = st.header.stamp.ns <= end_ns
        if inside:
            js_t.append(st.header.stamp.ns * 1e-9)
            js_q.append(st.position.copy())
            js_v.append(st.velocity.copy())
            js_tau.append(st.effort)
        out = ctl.update(st)
        for _, ev in ctl.take_events():
            status = STATUS_NAMES.get(ev.state, status)
        if out is not None:
            if out.state is not None and inside:
                cs_t.append(out.state.header.stamp.ns * 1e-9)
                cs_e.append(np.asarray(out.state.error.positions, float).copy())
                cs_ev.append(np.asarray(out.state.error.velocities, float).copy())
                cs_qdd.append(np.asarray(out.state.desired.accelerations, float).copy())
            sim.apply(out.command)
        if (inside and isinstance(ctl.control_law, AdaptiveComputedTorque)
                and sim.step_count % diag_every == 0):
            est.append((sim.time_ns * 1e-9, ctl.control_law.payload_mass_kg))
        sim.step()
    return RunData(case, list(sim.joint_names), np.array(js_t), np.array(js_q), np.array(js_v), np.array(js_tau),
                   np.array(cs_t), np.array(cs_e), est, status, np.array(cs_ev), np.array(cs_qdd))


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
    error_v: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))   # rad/s, at the controller states
    ref_qdd: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))   # desired acceleration, rad/s^2


def read_run(case: Case, path: Path, window_s: float) -> RunData:
    js: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    cs_t, cs_e, cs_ev, cs_qdd, est = [], [], [], [], []
    names: list[str] = []
    status = ""
    keys = {topics.JOINT_STATES.key, topics.CONTROLLER_STATE.key, topics.DIAGNOSTICS.key, topics.CONTROLLER_STATUS.key}
    end_ns = round(window_s * 1e9)
    # each of the four topics has its own message type, so the type tells them apart
    for _, msg, _, _ in iter_messages(path, keys):
        if isinstance(msg, JointState):
            t = msg.header.stamp.ns
            if t <= end_ns:
                js.setdefault(t, (msg.position.copy(), msg.velocity.copy(), msg.effort.copy()))   # lockstep repeats
            names = names or list(msg.name)
        elif isinstance(msg, ControllerState):
            if msg.header.stamp.ns <= end_ns:
                cs_t.append(msg.header.stamp.ns * 1e-9)
                cs_e.append(np.asarray(msg.error.positions, float))
                cs_ev.append(np.asarray(msg.error.velocities, float))
                cs_qdd.append(np.asarray(msg.desired.accelerations, float))
        elif isinstance(msg, TrajectoryStatus):
            status = STATUS_NAMES.get(msg.state, status)
        elif isinstance(msg, DiagnosticArray):
            for st in msg.status:
                if st.name == "controller":
                    for kv in st.values:
                        if kv.key == "payload_mass_kg" and msg.header.stamp.ns <= end_ns:
                            est.append((msg.header.stamp.ns * 1e-9, float(kv.value)))
    ts = sorted(js)
    q, v, tau = (np.array([js[t][i] for t in ts]) for i in range(3))
    order = np.argsort(cs_t, kind="stable")
    return RunData(case, names, np.array(ts) * 1e-9, q, v, tau, np.array(cs_t)[order], np.array(cs_e)[order],
                   est, status, np.array(cs_ev)[order], np.array(cs_qdd)[order])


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
    overshoot_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))   # per arm joint, past zero
    jerk_rad_s3: float = float("nan")         # RMS jerk of the arm joints' motion (1 kHz joint states)
    error_jerk_rad_s3: float = float("nan")   # RMS jerk of their tracking error (controller states)
    ref_jerk_rad_s3: float = float("nan")     # RMS jerk of the reference itself (controller states)
    torque_rate_nm_s: float = float("nan")    # RMS rate of change of the applied arm torques


def envelope_decay(t: np.ndarray, e: np.ndarray, floor: float = 2e-4) -> float:
    """Exponential decay rate (1/s) of |e|'s envelope (its running maximum from the end), fitted where it
    lies between `floor` and half its start, so the initial transient and the noise floor stay out."""
    env = np.maximum.accumulate(np.abs(e)[::-1])[::-1]
    keep = (env > floor) & (env < 0.5 * env[0])
    if keep.sum() < 20:
        return float("nan")
    slope = np.polyfit(t[keep], np.log(env[keep]), 1)[0]
    return float(-slope)


def overshoot(e: np.ndarray) -> np.ndarray:
    """Per column: how far the error goes past zero, to the side opposite its start (>= 0)."""
    e = np.atleast_2d(np.asarray(e, float).T).T
    return np.maximum(0.0, (-np.sign(e[0]) * e).max(axis=0))


def rms_rate(t_s: np.ndarray, x: np.ndarray, order: int = 1) -> float:
    """RMS over time and columns of the `order`-th time derivative of x, by repeated finite differences
    (each at the midpoints of the last): order 1 of a torque is its rate, order 2 of a velocity its jerk."""
    t, d = np.asarray(t_s, float), np.asarray(x, float)
    if len(t) != len(d):
        raise ValueError(f"{len(t)} stamps for {len(d)} samples")
    if len(t) < order + 2:
        return float("nan")
    for _ in range(order):
        dt = np.diff(t)
        if not np.all(dt > 0):
            raise ValueError("stamps must increase")
        d = np.diff(d, axis=0) / dt.reshape(-1, *([1] * (d.ndim - 1)))
        t = 0.5 * (t[1:] + t[:-1])
    return float(np.sqrt(np.mean(d ** 2)))


def jerk_share_near(t_s: np.ndarray, v: np.ndarray, at_s: list[float], within_s: float) -> float:
    """The share of the summed squared jerk (second differences of v) within `within_s` of the times `at_s`."""
    a = np.diff(v, axis=0) / np.diff(t_s)[:, None]
    j = np.diff(a, axis=0) / np.diff(t_s)[1:, None]
    t = t_s[1:-1]
    sq = (j ** 2).sum(axis=1)
    near = np.zeros(len(t), bool)
    for x in at_s:
        near |= np.abs(t - x) <= within_s
    total = sq.sum()
    return float(sq[near].sum() / total) if total > 0 else float("nan")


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
    has_cs = d.error_v.ndim == 2 and len(d.error_v) == len(d.t_cs)
    return Metrics(np.sqrt(np.mean(e ** 2, axis=0)), np.abs(e).max(axis=0), settling,
                   np.abs(d.effort[:, :ARM_JOINTS]).max(axis=0), work, float(big[-1]),
                   np.array([envelope_decay(d.t_cs, e[:, i]) for i in range(ARM_JOINTS)]),
                   d.estimate[-1][1] if d.estimate else None,
                   overshoot(e),
                   rms_rate(d.t_s, d.v[:, :ARM_JOINTS], 2),
                   rms_rate(d.t_cs, d.error_v[:, :ARM_JOINTS], 2) if has_cs else float("nan"),
                   rms_rate(d.t_cs, d.ref_qdd[:, :ARM_JOINTS], 1) if has_cs else float("nan"),
                   # the first state's torque is the sim's before any command: leave that step out
                   rms_rate(d.t_s[1:], d.effort[1:, :ARM_JOINTS], 1))


def limit_hits(d: RunData, lower: np.ndarray, upper: np.ndarray, within_rad: float = 2e-3) -> list[tuple[int, float]]:
    """(arm joint, first time) of every arm joint that came within `within_rad` of a joint limit."""
    out = []
    for i in range(min(ARM_JOINTS, d.q.shape[1])):
        near = np.flatnonzero((d.q[:, i] > upper[i] - within_rad) | (d.q[:, i] < lower[i] + within_rad))
        if len(near):
            out.append((i, float(d.t_s[near[0]])))
    return out


def predicted_decay(kp: np.ndarray, kd: np.ndarray) -> np.ndarray:
    """The slowest decay rate of e'' + Kd e' + Kp e = 0 per joint: the smallest -Re of its roots."""
    return np.array([min(-np.roots([1.0, b, k]).real) for k, b in zip(kp, kd)])


def damping_ratio(kp: np.ndarray, kd: np.ndarray) -> np.ndarray:
    """zeta = Kd / (2 sqrt(Kp)) of e'' + Kd e' + Kp e = 0 per joint (natural frequency sqrt(Kp) rad/s)."""
    kp, kd = np.asarray(kp, float), np.asarray(kd, float)
    if np.any(kp <= 0) or np.any(kd < 0):
        raise ValueError(f"the error system needs Kp > 0 and Kd >= 0, not Kp {kp.tolist()}, Kd {kd.tolist()}")
    return kd / (2.0 * np.sqrt(kp))


def predicted_overshoot(kp: np.ndarray, kd: np.ndarray) -> np.ndarray:
    """Per joint, as a share of the initial error: how far e'' + Kd e' + Kp e = 0, released at rest,
    swings past zero. exp(-pi zeta / sqrt(1 - zeta^2)) when underdamped; none from zeta = 1 up."""
    z = damping_ratio(kp, kd)
    out = np.zeros_like(z)
    under = z < 1.0
    out[under] = np.exp(-np.pi * z[under] / np.sqrt(1.0 - z[under] ** 2))
    return out


def damping_from_overshoot(share: np.ndarray) -> np.ndarray:
    """The damping ratio an overshoot (share of the initial error, from rest) implies: the inverse of
    predicted_overshoot; nan where there is none to measure (zeta >= 1 gives no overshoot)."""
    s = np.asarray(share, float)
    out = np.full(s.shape, np.nan)
    ok = (s > 0) & (s < 1)
    ln = np.log(s[ok])
    out[ok] = -ln / np.sqrt(np.pi ** 2 + ln ** 2)
    return out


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
            series.append(Series(d.case.label.split(" + ")[0], d.t_cs, np.log10(np.maximum(big, 1e-6)), COLORS[k]))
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


def rms_all(m: Metrics) -> float:
    """RMS error over all arm joints (rad)."""
    return float(np.sqrt(np.mean(m.rms_rad ** 2)))


def times(a: float, b: float) -> str:
    """`a` against `b` as words: "3.2 times larger", "2.0 times smaller", "about the same"."""
    if not (np.isfinite(a) and np.isfinite(b)) or a <= 0 or b <= 0:
        return "not comparable"
    r = a / b
    if abs(r - 1.0) <= SAME_REL:
        return f"about the same, {r:.3f} times"
    return f"{r:.2f} times larger" if r > 1 else f"{1 / r:.2f} times smaller"


def decay_finding(label: str, names: list[str], predicted: np.ndarray, measured: np.ndarray,
                  tol: float = DECAY_REL_TOL) -> str:
    """Whether the measured envelope decay rates are the error system's slowest roots, within `tol`."""
    pred, meas = np.asarray(predicted, float), np.asarray(measured, float)
    known = np.isfinite(meas)
    off = np.full(len(pred), np.nan)
    off[known] = meas[known] / pred[known] - 1.0
    bad = [i for i in range(len(pred)) if known[i] and abs(off[i]) > tol]
    missing = [names[i] for i in range(len(pred)) if not known[i]]
    if bad:
        head = (f"**{label}: the errors do not converge as the linear error system e'' + Kd e' + Kp e = 0 "
                f"predicts.** " + "; ".join(f"{names[i]} decays at {meas[i]:.2f} 1/s against {pred[i]:.2f} "
                                            f"({off[i]:+.0%}, beyond the {tol:.0%} tolerance)" for i in bad) + ".")
    elif missing:
        head = (f"**{label}: the decay could not be measured on {', '.join(missing)}** (too few points of its "
                f"error envelope between 0.2 mrad and half its start within the window)" +
                (f"; where it could, it is within {tol:.0%} of the error system's." if known.any() else "."))
    else:
        j = int(np.nanargmax(np.abs(off)))
        head = (f"**{label}: the errors converge as the linear error system e'' + Kd e' + Kp e = 0 predicts.** "
                f"Every joint's measured envelope decay rate is within {tol:.0%} of the gains' slowest root "
                f"(the largest difference {off[j]:+.1%}, {names[j]}).")
    per = ", ".join(f"{n} {m:.2f} ({p:.2f})" if np.isfinite(m) else f"{n} — ({p:.2f})"
                    for n, m, p in zip(names, meas, pred))
    return f"- {head} Measured (predicted), 1/s: {per}."


def overshoot_finding(label: str, names: list[str], kp: np.ndarray, kd: np.ndarray, measured_rad: np.ndarray,
                      start_rad: float = START_OFFSET_RAD, tol_rad: float = OVERSHOOT_TOL_RAD) -> str:
    """Whether each joint swings past zero as far as its damping ratio says (within `tol_rad`)."""
    z = damping_ratio(kp, kd)
    pred = predicted_overshoot(kp, kd) * start_rad
    meas = np.asarray(measured_rad, float)
    z_meas = damping_from_overshoot(meas / start_rad)
    under = [i for i in range(len(z)) if z[i] < 1.0]
    over = [i for i in range(len(z)) if z[i] >= 1.0]
    bad = [i for i in range(len(z)) if abs(meas[i] - pred[i]) > tol_rad]
    if bad:
        head = (f"**{label} does not overshoot as its damping ratios predict** (tolerance {tol_rad * 1e3:g} mrad): " +
                "; ".join(f"{names[i]} swings {meas[i] * 1e3:.1f} mrad past zero against {pred[i] * 1e3:.1f} "
                          f"(zeta {z[i]:.2f})" for i in bad) + ".")
    elif under:
        head = (f"**{label} overshoots as its damping ratios predict** (within {tol_rad * 1e3:g} mrad), on the "
                f"underdamped joints: " +
                "; ".join(f"{names[i]} zeta = {z[i]:.2f}, {pred[i] * 1e3:.1f} mrad predicted, {meas[i] * 1e3:.1f} "
                          f"measured (a zeta of {z_meas[i]:.2f} by that overshoot)" for i in under) + ".")
    else:
        head = f"**{label} does not overshoot, as its damping ratios, all >= 1, predict.**"
    if over:
        head += (" The joints with zeta >= 1 (" + ", ".join(f"{names[i]} {z[i]:.2f}" for i in over) +
                 f") swing {max(meas[i] for i in over) * 1e3:.2f} mrad past zero at most.")
    return f"- {head}"


def speed_finding(names: list[str], m1: Metrics, m2: Metrics, kp1: tuple[np.ndarray, np.ndarray],
                  window_s: float) -> str:
    """Whether Kp2 converges faster than Kp1: it settles sooner and its slowest joint decays faster."""
    s1 = np.inf if m1.settling_s is None else m1.settling_s
    s2 = np.inf if m2.settling_s is None else m2.settling_s
    d1 = np.nanmin(m1.decay_per_s) if np.isfinite(m1.decay_per_s).any() else np.nan
    d2 = np.nanmin(m2.decay_per_s) if np.isfinite(m2.decay_per_s).any() else np.nan
    by_settling = None if s1 == s2 == np.inf else s2 < s1
    by_decay = None if not (np.isfinite(d1) and np.isfinite(d2)) else d2 > d1
    votes = [v for v in (by_settling, by_decay) if v is not None]
    if not votes:
        head = "**Whether Kp2 converges faster than Kp1 cannot be told from this run** (neither settles, no decay rate)."
    elif all(votes):
        head = "**Kp2 converges faster than Kp1.**"
    elif not any(votes):
        head = "**Kp2 does not converge faster than Kp1.**"
    else:
        head = ("**Kp2 converges faster than Kp1 by one measure and not by the other** (" +
                ("it settles sooner, its slowest joint decays more slowly" if by_settling else
                 "its slowest joint decays faster, it settles later") + ").")
    slow = predicted_decay(*kp1)[:len(names)]
    j = int(np.argmin(slow))
    return (f"- {head} Settling time {fmt_s(m2.settling_s, window_s)} s with Kp2 against "
            f"{fmt_s(m1.settling_s, window_s)} s with Kp1; slowest measured decay rate {d2:.2f} against {d1:.2f} 1/s; "
            f"RMS error over all arm joints {rms_all(m2) * 1e3:.2f} against {rms_all(m1) * 1e3:.2f} mrad. Kp1's slowest "
            f"root ({names[j]}, {slow[j]:.2f} 1/s) needs about {np.log(START_OFFSET_RAD / SETTLE_BAND_RAD) / slow[j]:.0f} s "
            f"to bring its error into the {SETTLE_BAND_RAD * 1e3:g} mrad band.")


def jerk_finding(m1: Metrics, m2: Metrics) -> str:
    """Whether Kp2's motion is jerkier than Kp1's (thesis section 6.1), by the arm's motion, its
    tracking error and its torque, each measured; the verdict is the joint motion's."""
    def ratio(a: float, b: float) -> float:
        return b / a if a > 0 else float("nan")

    rj, re = ratio(m1.jerk_rad_s3, m2.jerk_rad_s3), ratio(m1.error_jerk_rad_s3, m2.error_jerk_rad_s3)
    if rj > 1 + SAME_REL:
        head = "**Kp2's motion is jerkier than Kp1's, as the thesis says.**"
    elif rj < 1 - SAME_REL:
        head = "**Kp2's motion is smoother than Kp1's, against the thesis's \"jerkier motion\".**"
    elif re > 1 + SAME_REL:
        head = (f"**Kp2's joint motion is not measurably jerkier than Kp1's (within {SAME_REL:.0%}); only its "
                f"tracking error is.**")
    else:
        head = f"**Kp2's motion is not jerkier than Kp1's (within {SAME_REL:.0%}), in its joints nor in its error.**"
    share = m1.ref_jerk_rad_s3 / m1.jerk_rad_s3 if m1.jerk_rad_s3 > 0 else float("nan")
    ref = (f"; the planned move's own RMS jerk is {m1.ref_jerk_rad_s3:.2f} rad/s^3" +
           (", most of either" if share > 0.5 else ""))
    return (f"- {head} The thesis (section 6.1): with Kp2 \"the manipulator has a faster response but exhibits "
            f"jerkier motion\". RMS jerk of the arm joints' motion {m2.jerk_rad_s3:.2f} against "
            f"{m1.jerk_rad_s3:.2f} rad/s^3 ({times(m2.jerk_rad_s3, m1.jerk_rad_s3)}){ref}. RMS jerk of the "
            f"tracking error, the part the gains shape: "
            f"{m2.error_jerk_rad_s3:.3f} against {m1.error_jerk_rad_s3:.3f} rad/s^3 "
            f"({times(m2.error_jerk_rad_s3, m1.error_jerk_rad_s3)}). RMS rate of the applied torque "
            f"{m2.torque_rate_nm_s:.4f} against {m1.torque_rate_nm_s:.4f} N m/s "
            f"({times(m2.torque_rate_nm_s, m1.torque_rate_nm_s)}).")


def fair_finding(ctc_label: str, pd_label: str, mc: Metrics, mp: Metrics, pd_status: str, window_s: float,
                 how: str = "", hits: str = "") -> str:
    """Computed torque against a PD law, both measured: which tracks better, by how much, and at what cost."""
    a, b = rms_all(mp), rms_all(mc)
    r = a / b if b > 0 else float("nan")
    if not np.isfinite(r):
        head = f"**{ctc_label} against {pd_label}: not comparable** (an RMS error of zero)."
    elif r > 1 + SAME_REL:
        head = f"**{ctc_label} against {pd_label}: computed torque's RMS error is {r:.1f} times smaller.**"
    elif r < 1 - SAME_REL:
        head = f"**{ctc_label} against {pd_label}: {pd_label}'s RMS error is {1 / r:.1f} times smaller.**"
    else:
        head = f"**{ctc_label} against {pd_label}: about the same RMS error ({r:.2f} times).**"
    if mp.settling_s is None and mc.settling_s is not None:
        head = head[:-3] + f"; it does not settle within {window_s:g} s, computed torque does.**"
    elif mc.settling_s is None and mp.settling_s is not None:
        head = head[:-3] + f"; it settles within {window_s:g} s, computed torque does not.**"
    done = ("it completes the move" if pd_status == "succeeded" else
            f"it does not complete the move ({pd_status or 'no status'})")
    if mp.settling_s is None:
        settle = (f"it does not settle into the {SETTLE_BAND_RAD * 1e3:g} mrad band within {window_s:g} s "
                  f"(error at the end {mp.final_error_rad * 1e3:.2f} mrad), computed torque in "
                  f"{fmt_s(mc.settling_s, window_s)} s")
    elif mc.settling_s is None:
        settle = f"it settles in {mp.settling_s:.2f} s, computed torque not within {window_s:g} s"
    else:
        settle = (f"it settles in {mp.settling_s:.2f} s against {mc.settling_s:.2f} s "
                  f"({times(mp.settling_s, mc.settling_s)})")
    return (f"- {head} {how}{hits}RMS error over all arm joints {a * 1e3:.2f} against {b * 1e3:.2f} mrad, max error "
            f"{mp.max_rad.max() * 1e3:.1f} against {mc.max_rad.max() * 1e3:.1f} mrad; {done}; {settle}. Peak torque "
            f"{mp.peak_tau_nm.max():.3f} against {mc.peak_tau_nm.max():.3f} N m, RMS torque rate "
            f"{mp.torque_rate_nm_s:.3f} against {mc.torque_rate_nm_s:.3f} N m/s, RMS jerk of the joint motion "
            f"{mp.jerk_rad_s3:.2f} against {mc.jerk_rad_s3:.2f} rad/s^3.")


def report(runs: list[RunData], ms: dict[Case, Metrics], window_s: float, wall_s: float, quick: bool,
           cfg: config_mod.Config, robot: RobotModel, reused: bool = False,
           tunings: dict[Case, PDTuning] | None = None, in_process: bool = False) -> str:
    names = robot.joint_names[:ARM_JOINTS]
    tunings = tunings or {}
    how = ("the sim's and the controller's cores stepped in lockstep in one process (`--in-process`, no bus); "
           "every number below is read from those runs' samples" if in_process else
           "a lockstep run of the router, recorder, sim and controller as separate processes on a private bus; "
           "every number below is read back from that run's MCAP recording")
    L = ["# Controller comparison (thesis chapter 6, reproduced and extended)", "",
         "Generated by `just compare-controllers`" + (" --quick" if quick else "") + (" --in-process" if in_process else "") +
         f" (tools/compare_controllers.py){'' if reused else f' in {wall_s:.0f} s of wall time'}. Every case is {how}. "
         "Every verdict below is chosen by the measured numbers.", "",
         (f"**The experiment.** The planned move {FROM_POSE} -> {TO_POSE} of `shared/config/demo.toml` (time-optimal "
         f"profile, {max(0.0, window_s):g} s window: the move, then a hold), with the arm starting "
         f"{START_OFFSET_RAD} rad off the trajectory's start on each of the five arm joints, as the thesis's error "
         f"system starts from a non-zero error. \"+ {PAYLOAD_KG * 1e3:g} g\" runs give the sim a {PAYLOAD_KG * 1e3:g} g "
         "brick at the tool frame (`sim.payload_kg`) that the controller's model does not have. Gains: the "
         "thesis's Kp1/Kd1 and Kp2/Kd2 (`shared/gains.py`). pd and pd_gravity \"untuned\" scale Kp2 by "
         "diag M(q_home) as the laws do; \"tuned\" run with gains matched to computed torque's closed loop "
         "(below). The adaptive law is Slotine-Li with the same gains (K_D = M0 Kd, Lambda = Kp/Kd) and "
         f"Gamma = {cfg.controller.settings(AdaptiveSettings).gamma_mass:g} kg^2/(N m) on the payload mass "
         "(docs/control.md). "
         "Errors are desired - actual, from `controller/state` (100 Hz); torques and energy from "
         "`joint_states` (1 kHz, the torque the sim applied). Energy is the positive mechanical work "
         "sum_i integral max(tau_i q_i', 0) dt (servos do not recover braking energy)."), ""]
    L += ["## What it shows", ""]
    L += findings(runs, ms, window_s, names, payload_sag(cfg, robot), tunings, (robot.lower, robot.upper))
    L += ["", "## Tracking error per joint", "", "RMS error over the window (mrad):", "",
          "| case | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for d in runs:
        L.append(f"| {d.case.label} | " + " | ".join(f"{x * 1e3:.2f}" for x in ms[d.case].rms_rad) + " |")
    L += ["", "Max |error| over the window (mrad):", "",
          "| case | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for d in runs:
        L.append(f"| {d.case.label} | " + " | ".join(f"{x * 1e3:.1f}" for x in ms[d.case].max_rad) + " |")
    L += ["", "## Settling, torque, energy", "",
          (f"Settling time: from the start until every arm joint's error stays below {SETTLE_BAND_RAD * 1e3:g} mrad "
          f"({SETTLE_BAND_RAD / START_OFFSET_RAD:.0%} of the initial error) to the end of the window. Outcome: the "
          f"controller's verdict on the goal ({cfg.controller.settle_tolerance_rad * 1e3:g} mrad within 0.2 s of its "
          "end)."), "",
          ("| case | settling time (s) | error at the end (mrad) | peak torque (N m, joint) | energy (J) | "
          "payload estimate (g) | outcome |"), "|---|---:|---:|---|---:|---:|---|"]
    for d in runs:
        m = ms[d.case]
        j = int(np.argmax(m.peak_tau_nm))
        est = "—" if m.estimate_kg is None else f"{m.estimate_kg * 1e3:.1f}"
        L.append(f"| {d.case.label} | {fmt_s(m.settling_s, window_s)} | {m.final_error_rad * 1e3:.2f} | "
                 f"{m.peak_tau_nm[j]:.3f} ({names[j]}) | {m.positive_work_j:.3f} | {est} | {d.status or '—'} |")
    L += damping_table(runs, ms, names, robot)
    L += ["", "## Smoothness", "",
          ("RMS jerk of the arm joints' motion: second differences of the sim's joint velocities (1 kHz); of the "
          "tracking error and of the reference: second differences of `controller/state`'s error velocities and "
          "first of its desired accelerations (100 Hz); RMS torque rate: first differences of the applied arm "
          "torques (1 kHz, from the first command on). Each is the RMS over the five arm joints and the window."), "",
          "| case | joint motion (rad/s^3) | tracking error (rad/s^3) | reference (rad/s^3) | torque rate (N m/s) |",
          "|---|---:|---:|---:|---:|"]
    for d in runs:
        m = ms[d.case]
        L.append(f"| {d.case.label} | {m.jerk_rad_s3:.3f} | {m.error_jerk_rad_s3:.3f} | {m.ref_jerk_rad_s3:.3f} | "
                 f"{m.torque_rate_nm_s:.4f} |")
    L += tuning_table(tunings, names, robot)
    L += ["", "## Figures", "",
          ("Each case's joint positions, velocities and errors against time (the thesis's Figs. 6.1-6.3 are "
          "ctc kp1, Figs. 6.4-6.6 ctc kp2):"), ""]
    for d in runs:
        L.append(f"- {d.case.label}: ![{d.case.slug}]({d.case.slug}.png)")
    L += ["", "All cases at once, and the payload estimate:", "", "![comparison](comparison.png)", ""]
    return "\n".join(L)


def damping_table(runs: list[RunData], ms: dict[Case, Metrics], names: list[str], robot: RobotModel) -> list[str]:
    """Per computed-torque gain set without a payload: the error system's numbers beside the measured."""
    rows = [d for d in runs if d.case.law == "ctc" and not d.case.payload_kg and not d.case.tuning]
    if not rows:
        return []
    L = ["", "## Damping, decay and overshoot (computed torque)", "",
         (f"From the gains: natural frequency sqrt(Kp), damping ratio zeta = Kd / (2 sqrt(Kp)), slowest decay "
         f"rate (the smallest -Re of the roots of s^2 + Kd s + Kp) and the overshoot of the error released at "
         f"rest from {START_OFFSET_RAD * 1e3:g} mrad, {START_OFFSET_RAD * 1e3:g} exp(-pi zeta / sqrt(1 - zeta^2)) "
         f"mrad when zeta < 1. Measured: the envelope decay rate of each joint's error, its largest swing past "
         f"zero and the zeta that swing implies."), "",
         ("| gains | joint | Kp (1/s^2) | Kd (1/s) | omega_n (rad/s) | zeta | decay predicted (1/s) | decay measured | "
         "overshoot predicted (mrad) | overshoot measured | zeta from the overshoot |"),
         "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for d in rows:
        kp, kd = gain_preset(d.case.gains, robot.nv)
        kp, kd = kp[:ARM_JOINTS], kd[:ARM_JOINTS]
        m = ms[d.case]
        z, pred, os_pred = damping_ratio(kp, kd), predicted_decay(kp, kd), predicted_overshoot(kp, kd) * START_OFFSET_RAD
        z_meas = damping_from_overshoot(m.overshoot_rad / START_OFFSET_RAD)
        for i, n in enumerate(names):
            zm = "—" if not np.isfinite(z_meas[i]) else f"{z_meas[i]:.2f}"
            dm = "—" if not np.isfinite(m.decay_per_s[i]) else f"{m.decay_per_s[i]:.3f}"
            L.append(f"| {d.case.gains} | {n} | {kp[i]:g} | {kd[i]:g} | {np.sqrt(kp[i]):.2f} | {z[i]:.2f} | "
                     f"{pred[i]:.3f} | {dm} | {os_pred[i] * 1e3:.2f} | {m.overshoot_rad[i] * 1e3:.2f} | {zm} |")
    return L


def tuning_table(tunings: dict[Case, PDTuning], names: list[str], robot: RobotModel) -> list[str]:
    """The tuned pd laws' gains, against what computed torque's loop is at the same inertia."""
    seen: dict[str, PDTuning] = {}
    for c, t in tunings.items():
        seen.setdefault(c.law, t)
    if not seen:
        return []
    m0 = home_inertia(robot)
    first = next(iter(seen.values()))
    L = ["", "## The tuned PD laws", "",
         "Computed torque makes each joint e'' + Kd e' + Kp e = 0. A PD law tau = K e + D e' on a joint of inertia "
         "M gives M e'' + D e' + K e = (gravity, coupling); with M the move's mean diag M(q) (M_bar, the "
         "trajectory's points averaged over time, the hold included) K = M_bar Kp and D = M_bar Kd give the "
         "same natural frequency and damping ratio. pd_gravity tuned takes exactly that (gravity is cancelled). "
         "pd tuned cannot: at that stiffness gravity's static error |g| / K is " +
         ", ".join(f"{names[i]} {first.matched_sag_rad[i]:.2f} rad" for i in range(ARM_JOINTS)
                   if first.matched_sag_rad[i] > 1e-3) +
         f" (the largest |g| along the reference), so it could not finish the move; each such joint's natural "
         f"frequency is raised by the least factor s that keeps it within {TUNED_SAG_SHARE:g} x the settle tolerance "
         "(K = s^2 M_bar Kp, D = s M_bar Kd: the same damping ratio). The laws take the gains in their own units: "
         "Kp = K / M0, Kd = D / M0 with M0 = diag M(q_home).", "",
         ("| law | joint | M0 (kg m^2) | M_bar (kg m^2) | s | omega_n (rad/s) | K (N m/rad) | D (N m s/rad) | "
         "Kp (1/s^2) | Kd (1/s) | largest gravity torque (N m) | static error (mrad) |"),
         "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    kp2 = gain_preset("kp2", robot.nv)[0]
    for law, t in seen.items():
        for i, n in enumerate(names):
            L.append(f"| {law} tuned | {n} | {m0[i]:.5f} | {t.inertia_kg_m2[i]:.5f} | {t.scale[i]:.2f} | "
                     f"{t.scale[i] * np.sqrt(kp2[i]):.2f} | {t.stiffness_nm_rad[i]:.3f} | {t.damping_nm_s_rad[i]:.4f} | "
                     f"{t.kp[i]:.2f} | {t.kd[i]:.3f} | {t.gravity_nm[i]:.3f} | {t.sag_rad[i] * 1e3:.2f} |")
    return L


def findings(runs: list[RunData], ms: dict[Case, Metrics], window_s: float, names: list[str],
             sag: tuple[np.ndarray, np.ndarray], tunings: dict[Case, PDTuning] | None = None,
             limits: tuple[np.ndarray, np.ndarray] | None = None) -> list[str]:
    by = {d.case: ms[d.case] for d in runs}
    run_of = {d.case: d for d in runs}
    status = {d.case: d.status for d in runs}
    tunings = tunings or {}
    n = len(names)
    L: list[str] = []
    c1, c2 = Case("ctc", "kp1", 0.0), Case("ctc", "kp2", 0.0)
    for c in (c1, c2):
        if c in by:
            kp, kd = (g[:n] for g in gain_preset(c.gains, n))
            L.append(decay_finding(c.label, names, predicted_decay(kp, kd), by[c].decay_per_s))
            L.append(overshoot_finding(c.label, names, kp, kd, by[c].overshoot_rad))
    if c1 in by and c2 in by:
        L.append(speed_finding(names, by[c1], by[c2], gain_preset("kp1", n), window_s))
        L.append(jerk_finding(by[c1], by[c2]))
    for law in PD_LAWS:
        c = Case(law, "kp2", 0.0, "tuned")
        if c in by and c2 in by:
            t = tunings.get(c)
            how = ""
            if t is not None:
                raised = [f"{names[i]} {t.scale[i]:.1f}" for i in range(n) if t.scale[i] > 1.0 + 1e-9]
                how = ("Tuned to computed torque's natural frequencies and damping ratios at the move's inertia. "
                       if not raised else
                       "Tuned to computed torque's damping ratios, its natural frequencies raised until gravity's "
                       f"static error is at most {t.sag_rad.max() * 1e3:.1f} mrad (by " + ", ".join(raised) + "). ")
            hits = ""
            if limits is not None:
                found = limit_hits(run_of[c], *limits)
                if found:
                    d = run_of[c]
                    share = jerk_share_near(d.t_s, d.v[:, :ARM_JOINTS], [t for _, t in found], 0.05)
                    hits = ("It drives " + ", ".join(f"{names[i]} into its joint limit at {t:.2f} s" for i, t in found) +
                            f" ({share:.0%} of its squared jerk falls within 50 ms of that). ")
            L.append(fair_finding(c2.label, c.label, by[c2], by[c], status[c], window_s, how, hits))
    untuned = [c for c in (Case(law, "kp2", 0.0) for law in PD_LAWS) if c in by]
    if untuned and c2 in by:
        L.append("- **Untuned, for reference only:** " + "; ".join(
            f"{c.label} ({status[c] or 'no status'}): RMS error {rms_all(by[c]) * 1e3:.1f} mrad against computed "
            f"torque's {rms_all(by[c2]) * 1e3:.2f} ({times(rms_all(by[c]), rms_all(by[c2]))})" for c in untuned) +
            ". Their gains are the preset scaled by diag M(q_home): computed torque's feedback without its gravity "
            "term (pd) or its inertia at the move, so the ratio measures the preset, not the law.")
    ca, cc = Case("adaptive", "kp2", PAYLOAD_KG), Case("ctc", "kp2", PAYLOAD_KG)
    if ca in by and cc in by:
        ratio = by[cc].rms_rad / by[ca].rms_rad
        est = by[ca].estimate_kg
        g_p, stiff = sag
        better = rms_all(by[cc]) / rms_all(by[ca])
        verdict = (f"the adaptive law's RMS error is {better:.1f} times smaller" if better > 1 + SAME_REL else
                   f"the adaptive law's RMS error is {1 / better:.1f} times larger" if better < 1 - SAME_REL else
                   "about the same RMS error")
        ctc_end = by[cc].final_error_rad
        sagged = ctc_end > SAG_RAD
        learnt = est is not None and abs(est - PAYLOAD_KG) <= 0.1 * PAYLOAD_KG
        line = (f"- **Adaptive against computed torque under the unknown {PAYLOAD_KG * 1e3:g} g payload (Kp2): "
                f"{verdict}.** RMS error over all arm joints {rms_all(by[ca]) * 1e3:.2f} against "
                f"{rms_all(by[cc]) * 1e3:.1f} mrad; per joint " +
                ", ".join(f"{nm} {r:.1f}x" for nm, r in zip(names, ratio)) +
                f". Error at the end of the window {by[ca].final_error_rad * 1e3:.2f} against "
                f"{ctc_end * 1e3:.1f} mrad. ")
        if sagged:
            line += (f"Computed torque, whose model lacks the brick, has only its feedback against the brick's weight: "
                     f"at {TO_POSE} the brick asks " + ", ".join(f"{names[i]} {abs(g_p[i]):.3f} N m" for i in (1, 2)) +
                     " while the error feedback M(q) Kp gives " +
                     ", ".join(f"{names[i]} {stiff[i]:.3f}" for i in (1, 2, 3)) +
                     f" N m per rad, and the arm sags ({ctc_end * 1e3:.0f} mrad left after {window_s:g} s). ")
        if est is None:
            line += "The adaptive law reported no payload estimate."
        else:
            line += (f"The adaptive law {'learns' if learnt else 'does not learn'} the brick (last reported estimate "
                     f"{est * 1e3:.1f} g against {PAYLOAD_KG * 1e3:g} g, tolerance 10 %)")
            c0 = Case("ctc", "kp2", 0.0)
            if c0 in by:
                s_a, s_0 = by[ca].settling_s, by[c0].settling_s
                line += (f"; it settles in {fmt_s(s_a, window_s)} s against {fmt_s(s_0, window_s)} s for computed "
                         f"torque without a payload.")
            else:
                line += "."
        L.append(line)
    c0, ca0 = Case("adaptive", "kp2", 0.0), Case("ctc", "kp2", 0.0)
    if c0 in by and ca0 in by:
        r = by[c0].rms_rad / by[ca0].rms_rad
        j = int(np.argmax(r))
        rr = rms_all(by[c0]) / rms_all(by[ca0])
        line = (f"- **Without a payload the adaptive law's RMS error is {times(rms_all(by[c0]), rms_all(by[ca0]))} than "
                f"computed torque's** ({rms_all(by[c0]) * 1e3:.2f} against {rms_all(by[ca0]) * 1e3:.2f} mrad); it "
                f"settles in {fmt_s(by[c0].settling_s, window_s)} against {fmt_s(by[ca0].settling_s, window_s)} s; its "
                f"last reported estimate is {(by[c0].estimate_kg or 0.0) * 1e3:.1f} g.")
        if rr > 1 + SAME_REL:
            line += (f" The largest excess is on {names[j]} ({r[j]:.1f} times computed torque's RMS error): its "
                     "feedback K_D s is diagonal in the joints while M(q) is not, so the joints' initial errors "
                     "disturb one another, where computed torque decouples them exactly.")
        L.append(line)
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
    p.add_argument("--in-process", action="store_true",
                   help="step the sim's and the controller's cores in this process (no bus, no recording): "
                        "the same numbers in a fraction of the time")
    args = p.parse_args(argv)
    if args.in_process and args.reuse:
        p.error("--in-process runs the cases; --reuse reads recordings: choose one")
    window_s = args.window_s or (1.5 if args.quick else 8.0)
    cases = QUICK if args.quick else FULL
    try:
        cfg = config_mod.load(args.config)
    except config_mod.ConfigError as exc:
        print(f"mason compare-controllers: {exc}", file=sys.stderr)
        return 2
    robot = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    traj, start = experiment(cfg, robot, window_s)
    gains = {c: case_gains(c, cfg, robot, traj) for c in cases}
    kp2 = gain_preset("kp2", robot.nv)
    tunings = {c: tuned_pd(robot, traj, *kp2, c.law == "pd_gravity",
                           TUNED_SAG_SHARE * cfg.controller.settle_tolerance_rad) for c in cases if c.tuning}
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
            elif args.in_process:
                rec = None
                d = loop_run(case, work, Path(args.config), traj, start, window_s, gains[case])
            else:
                rec = run_case(case, work, Path(args.config), traj, start, robot.joint_names, gains[case])
            if rec is not None:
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
    (out / "report.md").write_text(report(runs, ms, window_s, wall_s, args.quick, cfg, robot, bool(args.reuse),
                                          tunings, args.in_process))
    print(f"wrote {out / 'report.md'} and {len(runs) + 1} figures in {wall_s:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
