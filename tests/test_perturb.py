"""The sim's perturbations (services/sim/perturb.py): each changes the physics it names, and only it."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from services.sim.core import Simulator
from services.sim.perturb import (
    AX12A_RAD_PER_COUNT,
    PLAY_SUFFIX,
    Perturbation,
    PerturbationError,
)
from shared.config import ROOT
from shared.messages import Header, JointCommand, Time
from shared.scene import PAYLOAD_BODY

URDF = ROOT / "shared" / "robots" / "phantomx_reactor.urdf"
ARMATURE = {"shoulder_yaw": 1e-3, "shoulder_pitch": 2e-3, "elbow_pitch": 2e-3, "wrist_pitch": 1e-3,
            "wrist_roll": 1e-3, "gripper": 0.05}
POSE = {"shoulder_pitch": 0.4, "elbow_pitch": -0.5, "wrist_pitch": 0.3, "gripper": 0.01}
ARM = 5


def sim(p: Perturbation | None = None, gravity: bool = True, **kw) -> Simulator:
    s = Simulator(URDF, table=False, armature=ARMATURE, initial_position=POSE, perturbation=p, **kw)
    if not gravity:
        s.model.opt.gravity[:] = 0.0
    return s


def effort(s: Simulator, tau: list[float]) -> None:
    s.apply(JointCommand(Header(Time.from_ns(s.time_ns)), mode=JointCommand.MODE_EFFORT, name=list(s.joint_names),
                         effort=np.array(tau, float)))


def run(s: Simulator, tau: list[float], seconds: float) -> None:
    effort(s, tau)
    for _ in range(round(seconds / (s.dt_ns * 1e-9))):
        s.step()


def test_no_perturbation_is_bit_identical_to_the_plain_sim():
    tau = [0.05, 0.3, -0.2, 0.05, 0.01, 0.1]
    runs = []
    for p in (None, Perturbation()):
        s = sim(p)
        assert s.perturbation is None
        run(s, tau, 0.3)
        runs.append((s.data.qpos.copy(), s.data.qvel.copy(), s.state()))
    (q0, v0, js0), (q1, v1, js1) = runs
    assert np.array_equal(q0, q1) and np.array_equal(v0, v1)
    assert np.array_equal(js0.position, js1.position) and np.array_equal(js0.velocity, js1.velocity)


def test_mass_scale_scales_gravity_torque_by_its_factor():
    base, heavy = sim(), sim(Perturbation(mass_scale=1.3))
    for s in (base, heavy):
        mujoco.mj_forward(s.model, s.data)
    g0, g1 = base.data.qfrc_bias[base._vadr[:ARM]], heavy.data.qfrc_bias[heavy._vadr[:ARM]]
    loaded = np.abs(g0) > 1e-3          # shoulder and elbow and wrist pitch carry weight at this pose
    assert loaded.sum() >= 3
    np.testing.assert_allclose(g1[loaded] / g0[loaded], 1.3, rtol=1e-9)


def test_link_mass_scale_changes_that_link_alone_and_inertia_scale_leaves_masses():
    base = sim()
    s = sim(Perturbation(link_mass_scale=(("forearm_link", 0.8),), inertia_scale=1.2))
    fa = s.model.body("forearm_link").id
    heavy = np.flatnonzero(base.model.body_mass > 0)
    ratio = dict(zip(heavy, s.model.body_mass[heavy] / base.model.body_mass[heavy]))
    assert ratio.pop(fa) == pytest.approx(0.8)
    assert len(ratio) >= 6 and np.allclose(list(ratio.values()), 1.0)
    np.testing.assert_allclose(s.model.body_inertia[fa] / base.model.body_inertia[fa], 0.8 * 1.2)
    bicep = s.model.body("bicep_link").id
    np.testing.assert_allclose(s.model.body_inertia[bicep] / base.model.body_inertia[bicep], 1.2)


def test_coulomb_friction_holds_a_joint_below_its_friction_torque():
    f = 0.05
    yaw = 0
    for tau, moves in ((0.6 * f, False), (2.0 * f, True)):
        s = sim(Perturbation(friction_nm=f), gravity=False)
        q0 = s.position[yaw]
        run(s, [tau, 0, 0, 0, 0, 0], 0.3)
        assert (abs(s.position[yaw] - q0) > 0.01) == moves, (tau, s.position[yaw] - q0)
    plain = sim(gravity=False)
    run(plain, [0.6 * f, 0, 0, 0, 0, 0], 0.3)
    assert abs(plain.position[yaw]) > 0.05        # the same torque turns a frictionless joint


def test_viscous_damping_gives_the_terminal_speed_tau_over_d():
    d, tau = 0.05, 0.02
    s = sim(Perturbation(damping_nm_s_per_rad=d), gravity=False)
    run(s, [tau, 0, 0, 0, 0, 0], 4.0)
    assert s.velocity[0] == pytest.approx(tau / d, rel=0.02)   # the arm swings out a little: slow to settle


def test_armature_scale_adds_rotor_inertia_to_the_mass_matrix():
    def diag(s: Simulator) -> np.ndarray:
        full = np.zeros((s.model.nv, s.model.nv))
        mujoco.mj_forward(s.model, s.data)
        mujoco.mj_fullM(s.model, s.data, full)
        return full[s._vadr, s._vadr]
    d0, d1 = diag(sim()), diag(sim(Perturbation(armature_scale=2.0)))
    expected = np.array([ARMATURE[n] for n in sim().joint_names[:ARM]])
    np.testing.assert_allclose((d1 - d0)[:ARM], expected, rtol=1e-9)
    assert d1[ARM] == pytest.approx(d0[ARM])     # the gripper slide is left alone


def test_effort_scale_is_the_torque_the_servo_really_gives():
    s = sim(Perturbation(effort_scale=0.8))
    effort(s, [10.0] * 6)
    nominal = np.array([1.5, 3.0, 3.0, 1.5, 1.5, 1.5])     # the URDF's effort limits
    np.testing.assert_allclose(s.effort, 0.8 * nominal)


def test_backlash_lets_the_motor_turn_through_the_gap_before_the_link_follows():
    b = math.radians(1.0)
    s = sim(Perturbation(backlash_rad=b), gravity=False)
    play = s.model.jnt_qposadr[s.model.joint("shoulder_yaw" + PLAY_SUFFIX).id]
    assert s.model.jnt_range[s.model.joint("shoulder_yaw" + PLAY_SUFFIX).id].tolist() == pytest.approx([-b / 2, b / 2])
    run(s, [0.05, 0, 0, 0, 0, 0], 0.2)
    # driving forward, the link rests on the gap's trailing stop: output = motor - b/2
    assert s.data.qpos[play] == pytest.approx(-b / 2, abs=0.15 * b)
    assert s.position[0] == pytest.approx(s.motor_position[0] + s.data.qpos[play], abs=1e-12)
    assert s.state().position[0] == s.position[0]          # the encoder reads the link
    motor_before = s.motor_position[0]
    link_before = s.position[0]
    run(s, [-0.05, 0, 0, 0, 0, 0], 0.2)
    assert s.data.qpos[play] == pytest.approx(b / 2, abs=0.15 * b)    # reversed: the other stop
    assert s.motor_position[0] - motor_before != pytest.approx(s.position[0] - link_before, abs=0.5 * b)


def test_backlash_without_the_motors_armature_is_refused():
    with pytest.raises(PerturbationError, match="armature"):
        Simulator(URDF, table=False, perturbation=Perturbation(backlash_rad=0.01))


def test_quantised_positions_lie_on_the_ax12a_grid():
    s = sim(Perturbation(quantise=True))
    run(s, [0.02, 0.1, -0.1, 0.05, 0.01, 0.0], 0.2)
    js = s.state()
    counts = js.position[:ARM] / AX12A_RAD_PER_COUNT
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    assert np.all(np.abs(js.position[:ARM] - s.position[:ARM]) <= AX12A_RAD_PER_COUNT / 2 + 1e-12)
    assert js.position[ARM] == s.position[ARM]            # the gripper slide is not quantised
    assert pytest.approx(math.radians(300 / 1023)) == AX12A_RAD_PER_COUNT


def test_delay_gives_the_state_of_that_many_steps_ago_stamped_now():
    s = sim(Perturbation(delay_s=0.002))
    effort(s, [0.05, 0.3, -0.2, 0.05, 0.01, 0.1])
    truth = [s.position.copy()]
    seen = [s.state()]
    for _ in range(20):
        s.step()
        truth.append(s.position.copy())
        seen.append(s.state())
    for k in range(2, 21):
        assert np.array_equal(seen[k].position, truth[k - 2])
        assert seen[k].header.stamp.ns == k * s.dt_ns
    assert np.array_equal(seen[1].position, truth[0])      # before two steps exist: the oldest


@pytest.mark.parametrize("p, word", [
    (Perturbation(mass_scale=-1.0), "mass_scale"),
    (Perturbation(friction_nm=float("nan")), "friction_nm"),
    (Perturbation(delay_s=0.0015), "whole number"),
    (Perturbation(backlash_rad=1.0), "backlash_rad"),
    (Perturbation(brick_mass_kg=0.0), "brick_mass_kg"),
    (Perturbation(link_mass_scale=(("forearm_link", 0.0),)), "link_mass_scale"),
])
def test_a_bad_perturbation_is_refused_naming_the_field(p, word):
    with pytest.raises(PerturbationError, match=word):
        p.check(0.001)
    with pytest.raises(PerturbationError, match=word):
        sim(p)


def test_an_unknown_link_is_named():
    with pytest.raises(PerturbationError, match="elbow_link"):
        sim(Perturbation(link_mass_scale=(("elbow_link", 1.1),)))


def test_payload_and_brick_mass():
    s = sim(Perturbation(payload_kg=0.05))
    assert s.model.body_mass[s.model.body(PAYLOAD_BODY).id] == pytest.approx(0.05)
    assert s.model.body(PAYLOAD_BODY).parentid == s.model.body("tool_link").id
    from shared.wall import load_spec
    w = Simulator(URDF, armature=ARMATURE, wall=load_spec(ROOT / "shared" / "config" / "wall.toml"),
                  perturbation=Perturbation(brick_mass_kg=0.1))
    masses = [w.model.body_mass[b] for b in range(w.model.nbody) if w.model.body(b).name.startswith("brick_")]
    assert len(masses) > 5 and np.allclose(masses, 0.1)
