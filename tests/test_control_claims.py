"""The thesis's chapter 6 claims, checked on the sim's and the controller's cores run in process
(tools.compare_controllers.loop_run, the experiment of `just compare-controllers` without the bus):
computed torque's errors decay at the rates and overshoot by the amounts its gains predict, Kp2
converges faster than Kp1, what "jerkier" comes to when measured, PD tuned to computed torque's closed
loop completes the move, and every verdict of the report turns with its numbers."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from shared.config import DEFAULT_CONFIG, load
from shared.gains import gains as gain_preset
from shared.robot import RobotModel
from tools import compare_controllers as cc
from tools.compare_controllers import Case, Metrics, RunData

CFG = load()
WINDOW_S = 8.0       # kp1's slowest root (0.18 1/s) needs the whole window to leave half its start
SEED = 6106
CTC1, CTC2 = Case("ctc", "kp1", 0.0), Case("ctc", "kp2", 0.0)
PD_T, PDG_T = Case("pd", "kp2", 0.0, "tuned"), Case("pd_gravity", "kp2", 0.0, "tuned")
NAMES = ["shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll"]


@pytest.fixture(scope="module")
def runs(robot: RobotModel, tmp_path_factory: pytest.TempPathFactory) -> dict[Case, tuple[RunData, Metrics]]:
    """The four cases of the claims, 8 s each, as the tool runs them (about half a second apiece)."""
    traj, start = cc.experiment(CFG, robot, WINDOW_S)
    work = tmp_path_factory.mktemp("claims")
    out = {}
    for case in (CTC1, CTC2, PD_T, PDG_T):
        d = cc.loop_run(case, work, DEFAULT_CONFIG, traj, start, WINDOW_S, cc.case_gains(case, CFG, robot, traj))
        out[case] = (d, cc.metrics(d))
    return out


def free_response(kp: float, kd: float, e0: float, t_s: np.ndarray) -> np.ndarray:
    """e(t) of e'' + kd e' + kp e = 0 from (e0, 0), by the eigen-decomposition of its state matrix
    (an independent route to what predicted_decay and predicted_overshoot say in closed form)."""
    lam, vec = np.linalg.eig(np.array([[0.0, 1.0], [-kp, -kd]]))
    c = np.linalg.solve(vec, np.array([e0, 0.0]))
    return np.real((vec[0] * c)[None, :] @ np.exp(np.outer(lam, t_s))).ravel()


# --- the error system's numbers ------------------------------------------------------------------

def test_decay_overshoot_and_damping_follow_from_the_gains() -> None:
    kp, kd = gain_preset("kp2", 5)
    z = cc.damping_ratio(kp, kd)
    # shoulder_pitch: Kd / (2 sqrt(Kp)) = 2 / (2 sqrt(7.65)); its swing from 50 mrad at rest
    assert z[1] == pytest.approx(1.0 / np.sqrt(7.65), rel=1e-12)
    assert cc.predicted_overshoot(kp, kd)[1] * 50e-3 == pytest.approx(
        50e-3 * np.exp(-np.pi * z[1] / np.sqrt(1 - z[1] ** 2)), rel=1e-12)
    assert cc.predicted_overshoot(kp, kd)[[0, 2, 4]].tolist() == [0.0, 0.0, 0.0]   # zeta > 1: none
    rng = np.random.default_rng(SEED)
    t = np.arange(0.0, 12.0, 1e-3)
    for _ in range(30):
        zeta = float(rng.choice([rng.uniform(0.15, 0.9), rng.uniform(1.1, 4.0)]))
        wn = float(rng.uniform(1.0, 5.0))
        k, b = wn ** 2, 2 * zeta * wn
        e = free_response(k, b, 0.05, t)
        pred = cc.predicted_decay(np.array([k]), np.array([b]))[0]
        meas = cc.envelope_decay(t, e, floor=1e-9)
        os_pred = cc.predicted_overshoot(np.array([k]), np.array([b]))[0] * 0.05
        os_meas = cc.overshoot(e[:, None])[0]
        print(f"zeta {zeta:.3f} wn {wn:.2f}: decay {meas:.4f} ({pred:.4f}) 1/s, overshoot {os_meas * 1e3:.3f} "
              f"({os_pred * 1e3:.3f}) mrad")
        assert meas == pytest.approx(pred, rel=0.03), (zeta, wn)
        assert os_meas == pytest.approx(os_pred, abs=1e-6), (zeta, wn)
        if zeta < 1:
            assert cc.damping_from_overshoot(np.array([os_meas / 0.05]))[0] == pytest.approx(zeta, abs=1e-3)
    with pytest.raises(ValueError, match="Kp > 0"):
        cc.damping_ratio(np.array([0.0]), np.array([1.0]))


def test_rms_rate_is_the_derivative_s_rms() -> None:
    t = np.arange(0.0, 2.0 + 1e-9, 1e-3)
    w, amp = 2 * np.pi * 3.0, 0.4                       # six whole periods
    v = np.column_stack([amp * np.sin(w * t), np.zeros_like(t)])
    # jerk of a velocity A sin(wt) is -A w^2 sin(wt): RMS A w^2 / sqrt(2) on one column, 0 on the other
    assert cc.rms_rate(t, v, 2) == pytest.approx(amp * w ** 2 / np.sqrt(2) / np.sqrt(2), rel=1e-3)
    assert cc.rms_rate(t, 0.7 * t - 3.0, 1) == pytest.approx(0.7, rel=1e-9)
    with pytest.raises(ValueError, match="stamps"):
        cc.rms_rate(t[:-1], v, 2)
    with pytest.raises(ValueError, match="increase"):
        cc.rms_rate(np.array([0.0, 1.0, 1.0, 2.0]), np.zeros(4), 1)


# --- the claims, in the loop ---------------------------------------------------------------------

@pytest.mark.parametrize("case", [CTC1, CTC2], ids=["kp1", "kp2"])
def test_ctc_errors_decay_at_the_rates_the_gains_predict(runs, case: Case) -> None:
    kp, kd = gain_preset(case.gains, 5)
    pred, meas = cc.predicted_decay(kp, kd), runs[case][1].decay_per_s
    print(f"{case.label} decay 1/s measured {np.round(meas, 3).tolist()}, predicted {np.round(pred, 3).tolist()}")
    assert np.all(np.isfinite(meas)), meas
    assert np.all(np.abs(meas / pred - 1.0) <= cc.DECAY_REL_TOL), (meas, pred, cc.DECAY_REL_TOL)


def test_ctc_overshoots_as_its_damping_ratios_say(runs) -> None:
    for case in (CTC1, CTC2):
        kp, kd = gain_preset(case.gains, 5)
        pred = cc.predicted_overshoot(kp, kd) * cc.START_OFFSET_RAD
        meas = runs[case][1].overshoot_rad
        print(f"{case.label} overshoot mrad measured {np.round(meas * 1e3, 2).tolist()}, "
              f"predicted {np.round(pred * 1e3, 2).tolist()}, zeta {np.round(cc.damping_ratio(kp, kd), 3).tolist()}")
        assert np.all(np.abs(meas - pred) <= cc.OVERSHOOT_TOL_RAD), (case.label, meas, pred)
    # Kp2's two underdamped joints (Kd = 2): about 15 and 13 mrad past zero, the zeta they imply
    kp, kd = gain_preset("kp2", 5)
    meas = runs[CTC2][1].overshoot_rad
    assert meas[1] > 0.01 and meas[3] > 0.01, meas
    z_meas = cc.damping_from_overshoot(meas / cc.START_OFFSET_RAD)
    np.testing.assert_allclose(z_meas[[1, 3]], cc.damping_ratio(kp, kd)[[1, 3]], atol=0.03)


def test_kp2_converges_faster_than_kp1(runs) -> None:
    m1, m2 = runs[CTC1][1], runs[CTC2][1]
    print(f"settling kp1 {m1.settling_s}, kp2 {m2.settling_s} s; slowest decay {np.nanmin(m1.decay_per_s):.3f} "
          f"against {np.nanmin(m2.decay_per_s):.3f} 1/s")
    assert m2.settling_s is not None and (m1.settling_s is None or m2.settling_s < m1.settling_s)
    assert np.nanmin(m2.decay_per_s) > 2 * np.nanmin(m1.decay_per_s)
    assert "**Kp2 converges faster than Kp1.**" in cc.speed_finding(NAMES, m1, m2, gain_preset("kp1", 5), WINDOW_S)


def test_jerkier_is_the_tracking_error_not_the_joint_motion(runs) -> None:
    """Measured: the gains shape the error, whose jerk Kp2 doubles; the joints' motion is the planned
    profile's, whose jerk swamps the error's, so it is no jerkier; nor is the torque."""
    m1, m2 = runs[CTC1][1], runs[CTC2][1]
    print(f"RMS jerk joints {m1.jerk_rad_s3:.3f} / {m2.jerk_rad_s3:.3f}, error {m1.error_jerk_rad_s3:.4f} / "
          f"{m2.error_jerk_rad_s3:.4f}, reference {m1.ref_jerk_rad_s3:.3f} rad/s^3; torque rate "
          f"{m1.torque_rate_nm_s:.4f} / {m2.torque_rate_nm_s:.4f} N m/s")
    assert m2.error_jerk_rad_s3 > 1.5 * m1.error_jerk_rad_s3
    assert abs(m2.jerk_rad_s3 / m1.jerk_rad_s3 - 1.0) < cc.SAME_REL
    assert abs(m2.torque_rate_nm_s / m1.torque_rate_nm_s - 1.0) < cc.SAME_REL
    assert m1.ref_jerk_rad_s3 > 0.9 * m1.jerk_rad_s3
    assert "only its tracking error is" in cc.jerk_finding(m1, m2)


def test_tuned_pd_gains_match_computed_torques_loop(robot: RobotModel) -> None:
    traj, _ = cc.experiment(CFG, robot, WINDOW_S)
    kp, kd = gain_preset("kp2", robot.nv)
    m0 = cc.home_inertia(robot)
    with_g = cc.tuned_pd(robot, traj, kp, kd, True, 0.01)
    m_bar = with_g.inertia_kg_m2
    # K = M_bar Kp, D = M_bar Kd: on a joint of inertia M_bar, natural frequency sqrt(Kp), same zeta
    np.testing.assert_allclose((m0 * with_g.kp)[:5], (m_bar * kp)[:5], rtol=1e-12)
    np.testing.assert_allclose((m0 * with_g.kd)[:5], (m_bar * kd)[:5], rtol=1e-12)
    assert np.all(with_g.scale == 1.0) and np.all(with_g.sag_rad == 0.0)
    assert m_bar.min() > 0 and np.all(m_bar[:5] <= np.max([np.diag(robot.mass_matrix(p.positions))
                                                          for p in traj.points], axis=0)[:5] + 1e-12)
    without = cc.tuned_pd(robot, traj, kp, kd, False, 0.01)
    z = cc.damping_ratio(kp[:5], kd[:5])
    z_pd = without.damping_nm_s_rad[:5] / (2 * np.sqrt(without.stiffness_nm_rad[:5] * m_bar[:5]))
    np.testing.assert_allclose(z_pd, z, rtol=1e-12)
    print(f"pd tuned: s {np.round(without.scale[:5], 2).tolist()}, sag mrad {np.round(without.sag_rad[:5] * 1e3, 3).tolist()}, "
          f"at s = 1 {np.round(without.matched_sag_rad[:5], 2).tolist()} rad")
    assert np.all(without.sag_rad[:5] <= 0.01 + 1e-12)
    raised = without.scale[:5] > 1.0
    np.testing.assert_allclose(without.sag_rad[:5][raised], 0.01, rtol=1e-9)   # the least that fits
    assert raised.tolist() == (without.gravity_nm[:5] > 1e-9).tolist()       # only joints gravity loads
    assert np.all(without.matched_sag_rad[:5][raised] > 1.0)                  # radians at s = 1: no move
    with pytest.raises(ValueError, match="sag_limit_rad"):
        cc.tuned_pd(robot, traj, kp, kd, False, 0.0)


def test_tuned_pd_laws_complete_the_move(runs) -> None:
    for case in (PD_T, PDG_T):
        d, m = runs[case]
        print(f"{case.label}: {d.status}, RMS {cc.rms_all(m) * 1e3:.2f} mrad, end {m.final_error_rad * 1e3:.2f} mrad, "
              f"settling {m.settling_s}")
        assert d.status == "succeeded", (case.label, d.status)
        assert m.final_error_rad < CFG.controller.settle_tolerance_rad
    # with gravity cancelled and the same closed loop, computed torque's model still tracks better
    assert cc.rms_all(runs[PDG_T][1]) > 2 * cc.rms_all(runs[CTC2][1])
    line = cc.fair_finding(CTC2.label, PDG_T.label, runs[CTC2][1], runs[PDG_T][1], "succeeded", WINDOW_S)
    assert "computed torque's RMS error is" in line


# --- the verdicts turn with the numbers ----------------------------------------------------------

def test_verdicts_turn_with_the_numbers(runs) -> None:
    pred = np.array([0.18, 0.41, 0.2, 0.45, 0.26])
    assert "errors converge as the linear error system" in cc.decay_finding("x", NAMES, pred, pred * 1.05)
    slow = pred.copy()
    slow[2] *= 0.5
    line = cc.decay_finding("x", NAMES, pred, slow)
    assert "do not converge as" in line and "elbow_pitch decays at 0.10 1/s against 0.20 (-50%" in line, line
    assert "could not be measured on wrist_roll" in cc.decay_finding("x", NAMES, pred, np.r_[pred[:4], np.nan])

    kp, kd = gain_preset("kp2", 5)
    os_pred = cc.predicted_overshoot(kp, kd) * cc.START_OFFSET_RAD
    assert "overshoots as its damping ratios predict" in cc.overshoot_finding("x", NAMES, kp, kd, os_pred)
    off = os_pred + np.r_[0, 0, 0, 5e-3, 0]
    assert "does not overshoot as" in cc.overshoot_finding("x", NAMES, kp, kd, off)

    m1, m2 = runs[CTC1][1], runs[CTC2][1]
    k1 = gain_preset("kp1", 5)
    assert "**Kp2 does not converge faster than Kp1.**" in cc.speed_finding(NAMES, m2, m1, k1, WINDOW_S)
    mixed = dataclasses.replace(m2, decay_per_s=m1.decay_per_s * 0.5)
    assert "by one measure and not by the other" in cc.speed_finding(NAMES, m1, mixed, k1, WINDOW_S)

    assert "is jerkier than Kp1's, as the thesis says" in cc.jerk_finding(
        m1, dataclasses.replace(m2, jerk_rad_s3=2 * m1.jerk_rad_s3))
    assert "smoother than Kp1's" in cc.jerk_finding(m1, dataclasses.replace(m2, jerk_rad_s3=0.5 * m1.jerk_rad_s3))
    same = dataclasses.replace(m2, jerk_rad_s3=m1.jerk_rad_s3, error_jerk_rad_s3=m1.error_jerk_rad_s3)
    assert "not jerkier than Kp1's" in cc.jerk_finding(m1, same)

    better = dataclasses.replace(m2, rms_rad=m2.rms_rad * 0.2)
    assert "x's RMS error is 5.0 times smaller" in cc.fair_finding("ctc", "x", m2, better, "succeeded", WINDOW_S)
    assert "it does not complete the move (aborted)" in cc.fair_finding("ctc", "x", m2, better, "aborted", WINDOW_S)


def test_the_report_says_what_its_numbers_say(runs) -> None:
    """findings() over the real kp1/kp2 runs, then over the same runs with kp2's decay doctored below
    kp1's and its settling gone: the headings flip."""
    rd = [runs[CTC1][0], runs[CTC2][0]]
    ms = {CTC1: runs[CTC1][1], CTC2: runs[CTC2][1]}
    sag = (np.zeros(6), np.ones(6))
    text = "\n".join(cc.findings(rd, ms, WINDOW_S, NAMES, sag))
    assert text.count("the errors converge as the linear error system") == 2, text
    assert "**Kp2 converges faster than Kp1.**" in text
    bad = dict(ms)
    bad[CTC2] = dataclasses.replace(ms[CTC2], decay_per_s=ms[CTC2].decay_per_s * 0.15, settling_s=None)
    text = "\n".join(cc.findings(rd, bad, WINDOW_S, NAMES, sag))
    assert "ctc kp2: the errors do not converge as the linear error system" in text, text
    assert "**Kp2 does not converge faster than Kp1.**" in text, text


def test_in_process_quick_report(tmp_path: Path) -> None:
    out = tmp_path / "control"
    assert cc.main(["--quick", "--in-process", "--out", str(out)]) == 0
    report = (out / "report.md").read_text()
    assert "--in-process" in report and "Adaptive against computed torque under the unknown 50 g payload" in report
    for c in cc.QUICK:
        assert (out / f"{c.slug}.png").stat().st_size > 10_000
