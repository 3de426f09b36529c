"""Control laws (services/controller/laws.py): the registry, the adaptive law against the dynamics it
claims and against a simulated arm carrying a payload its model lacks, and user laws loaded from the
configuration (the worked example in docs/examples, a package, and every way a name can be wrong)."""

from __future__ import annotations

import dataclasses
import re
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from services.controller.__main__ import make_controller
from services.controller.core import JointController
from services.controller.laws import (
    PD,
    AdaptiveComputedTorque,
    ControlLaw,
    PDGravity,
    Sample,
    home_inertia,
    load_law_class,
    make_law,
)
from services.planner.core import plan_segment
from services.planner.limits import Limits
from services.sim.core import Simulator
from shared.config import DEFAULT_CONFIG, ROOT, ConfigError, ControllerConfig, load
from shared.gains import gains as gain_preset
from shared.laws import LAWS, AdaptiveSettings
from shared.messages import Duration, JointTrajectoryPoint, Time
from shared.robot import RobotModel
from shared.scene import Payload

CFG = load()
SEED = 3303
EXAMPLE = "docs/examples/my_controller.py:PidGravity"


@pytest.fixture(scope="module")
def kp2(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    return gain_preset("kp2", robot.nv)


def test_every_law_in_the_table_is_built_with_its_own_settings(robot: RobotModel,
                                                               kp2: tuple[np.ndarray, np.ndarray]) -> None:
    """Each entry of shared/laws.py names a class the controller builds by the law's name, handing it
    that law's settings from the configuration; every law has its own settings type."""
    assert tuple(LAWS) == JointController.LAWS
    assert len({law.settings for law in LAWS.values()}) == len(LAWS)
    cc = ControllerConfig()
    for name, entry in LAWS.items():
        law = make_law(name, robot, *kp2, cc)
        assert f"{type(law).__module__}:{type(law).__name__}" == entry.implementation
        assert isinstance(law, ControlLaw) and law.settings is cc.law_settings[name], name
        assert type(law.settings) is entry.settings and cc.settings(entry.settings) is law.settings, name


def test_every_law_has_documented_settings_and_working_defaults(tmp_path: Path, robot: RobotModel) -> None:
    """Each law of the table: a settings dataclass whose every key docs/control.md's table of laws names
    in the law's row, and defaults that load from an empty section and give a finite torque."""
    rows = {line.split("|")[1].strip(): line for line in (ROOT / "docs/control.md").read_text().splitlines()
            if line.startswith("| `")}
    q = robot.vector(CFG.planner.poses["above_pick"])
    zero = np.zeros(robot.nv)
    path = tmp_path / "launch.toml"
    for name, entry in LAWS.items():
        assert dataclasses.is_dataclass(entry.settings) and entry.summary, name
        row = rows[f"`{name}`"]
        keys = [f.name for f in dataclasses.fields(entry.settings)]
        assert all(f"`{k}`" in row for k in keys) and (keys or row.rstrip().endswith("| none |")), (name, keys, row)
        path.write_text(edited('law = "ctc"\n', f'law = "{name}"\n') + f"\n[controller.law_settings.{name}]\n")
        cfg = load(path)
        assert cfg.controller.law_settings[name] == entry.settings(), name
        tau = make_controller(cfg).control_law.torque(q, zero, Sample(q + 0.01, zero, zero))
        assert tau.shape == (robot.nv,) and np.all(np.isfinite(tau)) and np.any(tau != 0), (name, tau)


def test_pd_laws_keep_their_numbers(robot: RobotModel, kp2) -> None:
    kp, kd = kp2
    m0 = np.diag(robot.mass_matrix(np.clip(np.zeros(robot.nv), robot.lower, robot.upper)))
    np.testing.assert_array_equal(home_inertia(robot), m0)
    pd, pdg = PD(robot, kp, kd), PDGravity(robot, kp, kd)
    rng = np.random.default_rng(SEED)
    for _ in range(20):
        q, v = rng.uniform(robot.lower, robot.upper), rng.normal(size=robot.nv)
        ref = Sample(q + rng.normal(size=robot.nv) * 0.05, rng.normal(size=robot.nv), rng.normal(size=robot.nv))
        want = m0 * (kp * (ref.q - q) + kd * (ref.qd - v))
        np.testing.assert_array_equal(pd.torque(q, v, ref), want, err_msg=str(q.tolist()))
        np.testing.assert_array_equal(pdg.torque(q, v, ref), want + robot.gravity(q), err_msg=str(q.tolist()))


def test_ctc_is_eq_3_20_written_out(robot: RobotModel, kp2) -> None:
    """The law must equal M(q) a + C(q, q') q' + g(q) with C from the Christoffel symbols, with
    a = qdd_d + Kd e' + Kp e, and the inverse dynamics at acceleration a."""
    kp, kd = kp2
    ctc = make_law("ctc", robot, kp, kd)
    rng = np.random.default_rng(SEED + 1)
    for _ in range(50):
        q, v = rng.uniform(robot.lower, robot.upper), rng.normal(size=robot.nv)
        ref = Sample(q + rng.normal(size=robot.nv) * 0.05, rng.normal(size=robot.nv), rng.normal(size=robot.nv))
        a = ref.qdd + kd * (ref.qd - v) + kp * (ref.q - q)
        want = robot.mass_matrix(q) @ a + robot.coriolis(q, v) @ v + robot.gravity(q)
        np.testing.assert_allclose(ctc.torque(q, v, ref), want, rtol=0, atol=1e-12, err_msg=str(q.tolist()))
        np.testing.assert_allclose(robot.inverse_dynamics(q, v, a), want, rtol=0, atol=1e-12, err_msg=str(q.tolist()))


# --- the adaptive law ---------------------------------------------------------------------------

def with_payload(robot: RobotModel, mass_kg: float, com_m: np.ndarray) -> tuple[pin.Model, pin.Data]:
    """The arm's Pinocchio model with a point mass added at the tool frame: the truth the law estimates."""
    m = robot.model.copy()
    frame = robot.model.frames[robot.tool_frame_id]
    m.appendBodyToJoint(frame.parentJoint, pin.Inertia(mass_kg, com_m, np.zeros((3, 3))), frame.placement)
    return m, m.createData()


@pytest.mark.parametrize("estimate_com", [False, True])
def test_adaptive_torque_is_slotine_li_on_the_model_with_the_payload(robot: RobotModel,
                                                                     kp2: tuple[np.ndarray, np.ndarray],
                                                                     estimate_com: bool) -> None:
    """With theta at the true payload, tau = M q_r'' + C(q, q') q_r' + g - K_D s of the arm plus payload,
    M, C, g taken from Pinocchio directly (crba, computeCoriolisMatrix, gravity)."""
    com = np.array([0.01, 0.0, -0.005])
    settings = AdaptiveSettings(gamma_com=0.5 if estimate_com else 0.0, com_m=com.tolist())
    law = AdaptiveComputedTorque(robot, *kp2, settings=settings)
    mass = 0.07
    law.theta[:] = [mass, *(mass * com)] if estimate_com else [mass]
    full, full_data = with_payload(robot, mass, com)
    arm_data = robot.model.createData()
    rng = np.random.default_rng(SEED + 1)
    for _ in range(20):
        q, v = rng.uniform(robot.lower, robot.upper), rng.normal(size=robot.nv)
        ref = Sample(q + rng.normal(size=robot.nv) * 0.01, rng.normal(size=robot.nv), rng.normal(size=robot.nv))
        tau = law.torque(q, v, ref)
        q_err, v_err = q - ref.q, v - ref.qd
        s = v_err + law.lam * q_err
        v_r, a_r = ref.qd - law.lam * q_err, ref.qdd - law.lam * v_err
        M = pin.crba(full, full_data, q)
        M = np.triu(M) + np.triu(M, 1).T
        # computeCoriolisMatrix leaves out the mimic finger's terms in both models alike: the payload's
        # share is the difference, the arm's share comes from RobotModel.coriolis (which has them)
        c_payload = (pin.computeCoriolisMatrix(full, full_data, q, v)
                     - pin.computeCoriolisMatrix(robot.model, arm_data, q, v))
        want = (M @ a_r + (c_payload + robot.coriolis(q, v)) @ v_r + pin.computeGeneralizedGravity(full, full_data, q)
                - law.k_d * s)
        np.testing.assert_allclose(tau, want, atol=1e-12, err_msg=f"q={q.tolist()} v={v.tolist()}")


def payload_run(robot: RobotModel, limits: Limits, law: str, payload_kg: float, duration_s: float,
                config: ControllerConfig | None = None) -> tuple[np.ndarray, list[float], JointController]:
    """home -> above_pick from a 0.05 rad initial error, then held, in the sim with a payload at the tool
    frame; returns the arm joints' errors per step, the payload estimate per step, the controller."""
    sim = Simulator(CFG.robot.urdf_path, armature=CFG.robot.armature, initial_position=CFG.robot.initial_position,
                    table=False, payload=Payload(CFG.robot.tool_frame, payload_kg) if payload_kg else None)
    q0 = robot.vector(CFG.planner.poses["home"], default=sim.position.copy())
    q1 = robot.vector(CFG.planner.poses["above_pick"], default=q0)
    sim.data.qpos[sim._qadr] = q0 + np.r_[np.full(5, 0.05), 0.0]
    traj = plan_segment(robot, q0, q1, limits, "time", CFG.planner.sample_period_s, stamp=Time.from_ns(0))
    end = traj.points[-1]
    traj.points.append(JointTrajectoryPoint(end.positions.copy(), np.zeros(robot.nv), np.zeros(robot.nv), np.zeros(0),
                                            Duration.from_s(duration_s + 1.0)))
    cfg = config or ControllerConfig(law=law)
    ctrl = JointController(robot, law, "kp2", state_every=1, config=cfg)
    assert ctrl.submit(traj) is None
    errors, estimate = [], []
    for _ in range(int(duration_s / (sim.dt_ns * 1e-9))):
        out = ctrl.update(sim.state())
        errors.append(out.state.error.positions[:5].copy())
        if isinstance(ctrl.control_law, AdaptiveComputedTorque):
            estimate.append(ctrl.control_law.payload_mass_kg)
        sim.apply(out.command)
        sim.step()
    return np.array(errors), estimate, ctrl


@pytest.fixture(scope="module")
def payload_runs(robot: RobotModel, limits: Limits
                 ) -> dict[tuple[str, float], tuple[np.ndarray, list[float], JointController]]:
    rng = np.random.default_rng(SEED + 2)
    masses = [0.05, round(float(rng.uniform(0.02, 0.15)), 4)]
    runs = {("adaptive", m): payload_run(robot, limits, "adaptive", m, 3.0) for m in masses}
    runs[("ctc", 0.05)] = payload_run(robot, limits, "ctc", 0.05, 3.0)
    runs[("adaptive", 0.0)] = payload_run(robot, limits, "adaptive", 0.0, 1.5)
    return runs


def test_the_payload_estimate_moves_to_the_true_mass(payload_runs) -> None:
    for (law, mass), (_, estimate, ctrl) in payload_runs.items():
        if law != "adaptive":
            continue
        est = np.array(estimate)
        print(f"payload {mass} kg: estimate at 0.5 s {est[499]:.4f}, 1 s {est[999]:.4f}, end {est[-1]:.4f} kg")
        assert np.all((est >= 0.0) & (est <= ctrl.control_law.mass_max_kg)), (mass, est.min(), est.max())
        if mass == 0.0:
            # the initial error's transient moves it for a while (nothing tells it apart from a payload
            # until gravity has had its say); by the end it is back at nothing
            assert est[-1] < 0.001, f"no payload, yet the estimate is {est[-1]:.4f} kg after 1.5 s"
            continue
        assert abs(est[-1] - mass) < 0.1 * mass, f"true {mass} kg, estimate {est[-1]:.4f} kg after 3 s"
        assert abs(est[-1] - mass) < abs(est[0] - mass), (mass, est[0], est[-1])


def test_adaptive_tracks_the_payload_far_better_than_ctc(payload_runs) -> None:
    e_ad, _, _ = payload_runs[("adaptive", 0.05)]
    e_ctc, _, _ = payload_runs[("ctc", 0.05)]
    rms_ad, rms_ctc = np.sqrt(np.mean(e_ad ** 2)), np.sqrt(np.mean(e_ctc ** 2))
    last_ad, last_ctc = np.abs(e_ad[-500:]).max(), np.abs(e_ctc[-500:]).max()
    print(f"unknown 50 g: RMS error adaptive {rms_ad * 1e3:.2f} mrad, ctc {rms_ctc * 1e3:.1f} mrad; "
          f"over the last 0.5 s {last_ad * 1e3:.3f} against {last_ctc * 1e3:.0f} mrad")
    assert rms_ad < 0.1 * rms_ctc, (rms_ad, rms_ctc)
    assert last_ad < 0.005 and last_ctc > 0.1, (last_ad, last_ctc)


def law_at_rest(robot: RobotModel, kp2: tuple[np.ndarray, np.ndarray],
                **settings: Any) -> tuple[AdaptiveComputedTorque, np.ndarray, Sample]:
    """An adaptive law and a state below its reference in the arm's outstretched pose, arranged so that
    the mass estimate rises (the arm sags as if it held something)."""
    law = AdaptiveComputedTorque(robot, *kp2, settings=AdaptiveSettings(**settings))
    q = robot.vector(CFG.planner.poses["above_pick"])
    offset = np.r_[0.0, 0.01, 0.01, 0.01, 0.0, 0.0]
    law.torque(q, np.zeros(robot.nv), Sample(q + offset, np.zeros(robot.nv), np.zeros(robot.nv)))
    if law._rate[0] < 0:
        offset = -offset
    law.reset()
    return law, q, Sample(q + offset, np.zeros(robot.nv), np.zeros(robot.nv))


def test_the_estimate_is_integrated_over_the_state_stamps(robot: RobotModel, kp2) -> None:
    fine, q, ref = law_at_rest(robot, kp2)
    coarse, _, _ = law_at_rest(robot, kp2)
    zero = np.zeros(robot.nv)
    for k in range(11):                    # 10 ms in 1 ms steps
        ref.stamp_ns = k * 1_000_000
        fine.torque(q, zero, ref)
    for k in range(6):                     # the same 10 ms in 2 ms steps
        ref.stamp_ns = k * 2_000_000
        coarse.torque(q, zero, ref)
    assert fine.theta[0] > 0
    # the rate depends on the state, not on theta: both integrate the same rate over the same 10 ms
    np.testing.assert_allclose(fine.theta, coarse.theta, rtol=1e-12)
    before = fine.theta.copy()
    ref.stamp_ns += int(CFG.controller.resume_gap_s * 1e9) + 1   # a silence: not integrated across
    fine.torque(q, zero, ref)
    np.testing.assert_array_equal(fine.theta, before)
    ref.stamp_ns += 1_000_000
    fine.torque(q, zero, ref)
    assert fine.theta[0] > before[0]


def test_a_saturated_step_does_not_adapt(robot: RobotModel, kp2) -> None:
    law, q, ref = law_at_rest(robot, kp2)
    zero = np.zeros(robot.nv)
    law.effort_max = np.full(robot.nv, 1e-3)     # servos too weak for the torque this state asks
    for k in range(3):
        ref.stamp_ns = k * 1_000_000
        tau = law.torque(q, zero, ref)
    assert np.any(np.abs(tau) > law.effort_max), tau.tolist()
    assert law.theta[0] == 0.0 and law.frozen_steps == 3
    law.effort_max = robot.effort_max            # the same state, within the limits: it adapts
    for k in range(3, 5):
        ref.stamp_ns = k * 1_000_000
        law.torque(q, zero, ref)
    assert law.theta[0] > 0.0 and law.frozen_steps == 3


def test_projection_keeps_the_estimate_physical(robot: RobotModel, kp2: tuple[np.ndarray, np.ndarray]) -> None:
    law, q, ref = law_at_rest(robot, kp2, mass_max_kg=0.1)
    law._last_ns, law._rate[:] = 0, 1e3        # a huge push up for 1 ms
    ref.stamp_ns = 1_000_000
    law.torque(q, np.zeros(robot.nv), ref)
    assert law.theta[0] == 0.1
    law._rate[:] = -1e3
    ref.stamp_ns = 2_000_000
    law.torque(q, np.zeros(robot.nv), ref)
    assert law.theta[0] == 0.0
    com = AdaptiveComputedTorque(robot, *kp2, settings=AdaptiveSettings(gamma_com=1.0, com_bound_m=0.02))
    com.theta[:] = [0.05, 1.0, -1.0, 0.0]
    com.project()
    np.testing.assert_allclose(com.theta, [0.05, 0.001, -0.001, 0.0])
    np.testing.assert_allclose(com.payload_com_m, [0.02, -0.02, 0.0])


def test_adaptive_gains_are_checked(robot: RobotModel, kp2: tuple[np.ndarray, np.ndarray]) -> None:
    with pytest.raises(ConfigError, match=r"controller\.law_settings\.adaptive\.lambda_per_s has 3 values for the "
                                          r"model's 6 joints"):
        AdaptiveComputedTorque(robot, *kp2, settings=AdaptiveSettings(lambda_per_s=[1.0, 2.0, 3.0]))
    kp, kd = kp2
    kd = kd.copy()
    kd[3] = 0.0
    with pytest.raises(ConfigError, match=r"Lambda from Kp/Kd of the gains \(set controller\.law_settings\.adaptive\."
                                          r"lambda_per_s\) .* for every joint: \['wrist_pitch inf'\]"):
        AdaptiveComputedTorque(robot, kp, kd, ControllerConfig())
    # the law's settings come from the configuration's [controller.law_settings.adaptive] ...
    cc = ControllerConfig(law_settings={"adaptive": AdaptiveSettings(lambda_per_s=[2.0] * 6)})
    np.testing.assert_array_equal(AdaptiveComputedTorque(robot, *kp2, cc).lam, np.full(6, 2.0))
    built = make_law("adaptive", robot, *kp2, cc)
    assert isinstance(built, AdaptiveComputedTorque)
    np.testing.assert_array_equal(built.lam, np.full(6, 2.0))
    # ... and default to Kp/Kd
    np.testing.assert_allclose(AdaptiveComputedTorque(robot, *kp2).lam, kp2[0] / kp2[1])


def edited(old: str, new: str) -> str:
    text = DEFAULT_CONFIG.read_text()
    assert text.count(old) == 1, f"demo.toml no longer contains {old!r} exactly once"
    return text.replace(old, new)


SECTION = "controller.law_settings.adaptive"


@pytest.mark.parametrize(("lines", "key"), [
    (f"[{SECTION}]\ngamma_mass = -1.0", rf"{SECTION}.gamma_mass must be finite and >= 0, not -1.0"),
    (f"[{SECTION}]\ngamma_com = -0.1", rf"{SECTION}.gamma_com must be finite and >= 0, not -0.1"),
    (f"[{SECTION}]\ncom_bound_m = inf", rf"{SECTION}.com_bound_m must be finite and >= 0, not inf"),
    (f"[{SECTION}]\nmass_max_kg = 0.0", rf"{SECTION}.mass_max_kg must be finite and > 0, not 0.0"),
    (f"[{SECTION}]\nlambda_per_s = [1.0, -2.0]", rf"{SECTION}.lambda_per_s must be finite and > 0 for every joint, "
                                                  r"not \[-2.0\]"),
    (f"[{SECTION}]\ncom_m = [0.0, 0.0]", rf"{SECTION}.com_m must be \[x, y, z\] in m, not \[0.0, 0.0\]"),
    (f"[{SECTION}]\ngamma_mass = \"fast\"", rf"{SECTION}.gamma_mass must be a number, not 'fast'"),
    (f"[{SECTION}]\ncom_m = 0.0", rf"{SECTION}.com_m must be a list, not 0.0"),
    (f"[{SECTION}]\ngama_mass = 1.0", rf"{SECTION}: unknown key\(s\) \['gama_mass'\]; known: \['com_bound_m', "
                                       r"'com_m', 'gamma_com', 'gamma_mass', 'lambda_per_s', 'mass_max_kg'\]"),
    ("[controller.law_settings.ctc]\nkp = 1.0", r"controller.law_settings.ctc: unknown key\(s\) \['kp'\]; "
                                                r"this section takes no keys"),
    ("[controller.law_settings.adaptve]\ngamma_mass = 1.0",
     r"controller.law_settings: unknown key\(s\) \['adaptve'\]; known: \['adaptive', 'ctc', 'pd', 'pd_gravity'\]"),
    ("[controller]\nlaw_settings = 3", r"controller.law_settings must be a table, not 3"),
    ('law = "lqr"', "controller.law must be one of ctc, pd, pd_gravity, adaptive or a user's class"),
    ('law = "docs/examples/nope.py:Nope"',
     r"controller.law 'docs/examples/nope.py:Nope': file .*nope.py does not exist"),
])
def test_bad_law_settings_are_refused_on_load(tmp_path: Path, lines: str, key: str) -> None:
    """Each message names the section, the key, the value and what is expected."""
    if lines.startswith("law"):
        text = edited('law = "ctc"\n', lines + "\n")
    elif lines.startswith("[controller]"):
        text = edited('[controller]\nlaw = "ctc"\n', f'{lines}\nlaw = "ctc"\n')
    else:
        text = edited('law = "ctc"\n', 'law = "adaptive"\n') + f"\n{lines}\n"
    path = tmp_path / "launch.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=key) as info:
        load(path)
    assert str(info.value).startswith(f"{path}: "), info.value


def test_law_settings_are_read_into_the_laws_own_type(tmp_path: Path) -> None:
    path = tmp_path / "launch.toml"
    path.write_text(edited('law = "ctc"\n', 'law = "adaptive"\n')
                    + f"\n[{SECTION}]\ngamma_mass = 2\ngamma_com = 0.5\ncom_m = [0.01, 0, -0.005]\n")
    cfg = load(path)
    s = cfg.controller.settings(AdaptiveSettings)
    assert s == AdaptiveSettings(gamma_mass=2.0, gamma_com=0.5, com_m=[0.01, 0.0, -0.005])
    assert isinstance(s.gamma_mass, float) and all(isinstance(x, float) for x in s.com_m)
    law = make_controller(cfg).control_law
    assert isinstance(law, AdaptiveComputedTorque)
    np.testing.assert_array_equal(law.gamma, [2.0, 0.5, 0.5, 0.5])
    np.testing.assert_array_equal(law.com0_m, [0.01, 0.0, -0.005])
    # the other laws keep their defaults; so does a configuration without the section
    assert load(DEFAULT_CONFIG).controller.law_settings == ControllerConfig().law_settings


def test_law_settings_given_in_python_are_checked() -> None:
    with pytest.raises(ConfigError, match=r"controller.law_settings: unknown law\(s\) \['lqr'\]"):
        ControllerConfig(law_settings={"lqr": AdaptiveSettings()})
    with pytest.raises(ConfigError,
                       match=r"controller\.law_settings\.ctc must be a CtcSettings, not a AdaptiveSettings"):
        ControllerConfig(law_settings={"ctc": AdaptiveSettings()})


def test_sim_payload_is_checked(tmp_path: Path) -> None:
    path = tmp_path / "launch.toml"
    path.write_text(edited("physics_dt_s = 0.001\n", "physics_dt_s = 0.001\npayload_kg = -0.05\n"))
    with pytest.raises(ConfigError, match=r"sim\.payload_kg must be >= 0, not -0\.05"):
        load(path)


# --- user laws ----------------------------------------------------------------------------------

def test_the_worked_example_through_the_configuration(tmp_path: Path, robot: RobotModel, limits: Limits) -> None:
    """docs/examples/my_controller.py named in a launch file runs in the controller core; its integral
    action takes out much of the steady error an unknown payload leaves under pd_gravity."""
    path = tmp_path / "launch.toml"
    path.write_text(edited('law = "ctc"\n', f'law = "{EXAMPLE}"\nparams = {{ ki = 4.0 }}\n'))
    cfg = load(path)
    cfg.run.time_mode = "realtime"          # commands while idle too
    ctl = make_controller(cfg)
    assert type(ctl.control_law).__name__ == "PidGravity" and ctl.control_law.ki == 4.0
    out = ctl.update(Simulator(CFG.robot.urdf_path, armature=CFG.robot.armature).state())
    assert out.state is not None and out.state.controller == EXAMPLE
    errors = {}
    for law, config in (("pd_gravity", None), (EXAMPLE, cfg.controller)):
        e, _, ctrl = payload_run(robot, limits, law, 0.05, 3.0, config)
        errors[law] = np.abs(e[-500:]).max()
    print(f"unknown 50 g, largest error over the last 0.5 s: pd_gravity {errors['pd_gravity'] * 1e3:.0f} mrad, "
          f"PidGravity {errors[EXAMPLE] * 1e3:.0f} mrad")
    assert errors[EXAMPLE] < 0.7 * errors["pd_gravity"], errors
    assert float(ctrl.law_diagnostics()["integral_max_rad_s"]) > 0
    ctrl.abort("test")      # reset() is called: the integral starts again
    assert float(ctrl.law_diagnostics()["integral_max_rad_s"]) == 0


PACKAGE_LAW = '''
import numpy as np
from services.controller.laws import ControlLaw


class Hold(ControlLaw):
    """Gravity only: the smallest law there is."""

    def torque(self, q_rad, v_rad_s, ref):
        return self.model.gravity(q_rad) * self.config.params.get("scale", 1.0)


class NoTorque:
    def __init__(self, model, kp, kd, config):
        pass


class Inherits(ControlLaw):
    pass


NOT_A_CLASS = 3
'''


@pytest.fixture
def user_package(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    pkg = tmp_path / "site" / f"userlaws_{SEED}"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "laws.py").write_text(textwrap.dedent(PACKAGE_LAW))
    (pkg / "broken.py").write_text("import numpy as np\nraise RuntimeError('calibration file missing')\n")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    return pkg


def test_a_law_from_a_package(robot: RobotModel, kp2, user_package: Path) -> None:
    law = make_law(f"{user_package.name}.laws:Hold", robot, *kp2, ControllerConfig(params={"scale": 2.0}))
    q = robot.vector(CFG.planner.poses["above_pick"])
    np.testing.assert_allclose(law.torque(q, np.zeros(robot.nv), Sample(q, q * 0, q * 0)), 2 * robot.gravity(q))
    ctrl = JointController(robot, f"{user_package.name}.laws:Hold", "kp2")
    assert isinstance(ctrl.control_law, ControlLaw)


@pytest.mark.parametrize(("spec", "message"), [
    ("userlaws_{seed}.nope:Law", r"no module named 'userlaws_{seed}.nope' on the Python path"),
    ("nopackage_{seed}.laws:Law", r"no module named 'nopackage_{seed}' on the Python path"),
    ("userlaws_{seed}.laws:Missing",
     r"userlaws_{seed}.laws has no 'Missing'; classes defined there: \['Hold', 'Inherits', 'NoTorque'\]"),
    ("userlaws_{seed}.laws:NOT_A_CLASS", r"NOT_A_CLASS in userlaws_{seed}.laws is a int, not a class"),
    ("userlaws_{seed}.laws:NoTorque", r"class NoTorque has no torque\(q_rad, v_rad_s, ref\) method"),
    ("userlaws_{seed}.laws:Inherits", r"class Inherits has no torque\(q_rad, v_rad_s, ref\) method"),
    ("userlaws_{seed}.broken:Law", r"importing userlaws_{seed}.broken failed: RuntimeError: calibration file missing"),
    ("docs/examples/missing.py:PidGravity", r"file .*docs/examples/missing.py does not exist"),
    ("docs/examples/my_controller.py:PIDGravity",
     r"docs/examples/my_controller.py has no 'PIDGravity'; classes defined there: \['PidGravity'\]"),
    ("lqr", r"'lqr' is neither a built-in law \['adaptive', 'ctc', 'pd', 'pd_gravity'\] \(shared/laws.py\) nor "
            r"'package.module:Class'"),
    (":Law", r"is neither a built-in law"),
])
def test_user_law_errors_say_what_is_missing(robot: RobotModel, kp2, user_package: Path, spec: str,
                                             message: str) -> None:
    spec, message = spec.format(seed=SEED), message.format(seed=SEED)
    with pytest.raises(ConfigError) as info:
        make_law(spec, robot, *kp2)
    text = str(info.value)
    print(text)
    assert text.startswith(f"controller.law {spec!r}"), text
    assert re.search(message, text), text


def test_the_example_file_is_found_from_anywhere(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.chdir(tmp_path)      # relative paths are the project root's, not the working directory's
    assert load_law_class(EXAMPLE).__name__ == "PidGravity"
    assert load_law_class(str(ROOT / EXAMPLE.split(":")[0]) + ":PidGravity").__name__ == "PidGravity"


def test_unknown_params_of_the_example_are_refused(robot: RobotModel, kp2) -> None:
    with pytest.raises(ConfigError, match=r"controller.params \['kii'\] are not parameters of PidGravity"):
        make_law(EXAMPLE, robot, *kp2, ControllerConfig(params={"kii": 1.0}))
