"""Joint-space control (services.controller.core) in closed loop with the simulator, in one process.

Simulator + JointController + a planned trajectory between two poses of demo.toml: the arm
follows it, the status goes EXECUTING then SUCCEEDED, torques stay within the limits; bad
trajectories are rejected by name while the controller holds; the sampler hits its knots.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field

import numpy as np
import pytest

from services.controller.core import JointController, TrajectoryError, TrajectorySampler, check_trajectory
from services.planner.core import plan_segment
from services.planner.limits import Limits
from services.sim.core import Simulator
from shared.config import load
from shared.messages import Duration, Header, JointState, JointTrajectory, JointTrajectoryPoint, Time, TrajectoryStatus
from shared.robot import RobotModel

CFG = load()
URDF = CFG.robot.urdf_path
ARMATURE = CFG.robot.armature
SEED = 9001


def pose(robot: RobotModel, name: str, base: np.ndarray) -> np.ndarray:
    return robot.vector(CFG.planner.poses[name], default=base)


@dataclass
class Run:
    traj: JointTrajectory
    q1: np.ndarray
    errors: list[np.ndarray] = field(default_factory=list)        # desired - actual, every step
    efforts: list[np.ndarray] = field(default_factory=list)
    saturated: list[list[bool]] = field(default_factory=list)
    statuses: list[tuple[int, int, str, float]] = field(default_factory=list)   # step, state, message, error
    final_q: np.ndarray | None = None
    controller: JointController | None = None

    @property
    def error_array(self) -> np.ndarray:
        return np.array(self.errors)


def closed_loop(robot: RobotModel, limits: Limits, *, law: str = "ctc", gains: str = "kp2",
                kp: list[float] | None = None, kd: list[float] | None = None, start: str = "home",
                goal: str = "above_pick", profile: str = "time", steps: int | None = None) -> Run:
    sim = Simulator(URDF, armature=ARMATURE, initial_position=CFG.robot.initial_position)
    q0 = pose(robot, start, sim.position.copy())
    sim.data.qpos[sim._qadr] = q0
    q1 = pose(robot, goal, q0)
    traj = plan_segment(robot, q0, q1, limits, profile, CFG.planner.sample_period_s, stamp=Time.from_ns(0))
    ctrl = JointController(robot, law, gains, kp, kd, state_every=1)
    assert ctrl.submit(traj) is None
    run = Run(traj, q1, controller=ctrl)
    n = steps if steps is not None else int((traj.points[-1].time_from_start.s + 1.5) / (sim.dt_ns * 1e-9))
    for k in range(n):
        out = ctrl.update(sim.state())
        assert out is not None and out.state is not None
        run.errors.append(out.state.error.positions.copy())
        run.efforts.append(out.command.effort.copy())
        run.saturated.append(list(out.state.saturated))
        if out.status is not None:
            run.statuses.append((k, out.status.state, out.status.message, out.status.max_position_error))
        sim.apply(out.command)
        sim.step()
        if steps is None and out.status is not None and out.status.state != TrajectoryStatus.EXECUTING:
            break
    run.final_q = sim.position.copy()
    return run


@pytest.mark.parametrize(("start", "goal", "profile"), [("home", "above_pick", "time"),
                                                        ("above_pick", "above_place", "minjerk")])
def test_ctc_follows_the_planned_trajectory(robot: RobotModel, limits: Limits, start: str, goal: str, profile: str) -> None:
    run = closed_loop(robot, limits, start=start, goal=goal, profile=profile)
    err = np.abs(run.error_array).max()
    assert err < 0.01, f"max position error {err:.4f} rad from {start} to {goal} ({profile})"
    states = [s for _, s, _, _ in run.statuses]
    assert states == [TrajectoryStatus.EXECUTING, TrajectoryStatus.SUCCEEDED], run.statuses
    assert run.statuses[0][0] == 0 and "following" in run.statuses[0][2]
    duration = run.traj.points[-1].time_from_start.s
    step_done, _, msg, final_err = run.statuses[1]
    # settles right at the end of the trajectory, well within the settle timeout
    assert duration <= step_done * 1e-3 <= duration + 0.1, (step_done, duration)
    assert msg == "reached the last point" and final_err < 0.02
    assert np.abs(run.final_q - run.q1).max() < 0.01, (run.final_q.tolist(), run.q1.tolist())
    assert run.controller is not None and run.controller.idle and run.controller.saturated_steps == 0


def test_pd_is_measurably_worse_than_ctc(robot: RobotModel, limits: Limits) -> None:
    n = int(run_steps(robot, limits))
    ctc = closed_loop(robot, limits, law="ctc", steps=n)
    pd = closed_loop(robot, limits, law="pd", steps=n)
    rms_ctc = float(np.sqrt(np.mean(ctc.error_array ** 2)))
    rms_pd = float(np.sqrt(np.mean(pd.error_array ** 2)))
    print(f"RMS position error over {n} steps: ctc {rms_ctc:.5f} rad, pd {rms_pd:.5f} rad")
    assert rms_pd > 10 * rms_ctc, (rms_ctc, rms_pd)
    assert np.abs(pd.error_array).max() > 0.05      # pd without gravity compensation sags visibly


def run_steps(robot: RobotModel, limits: Limits) -> float:
    q0 = pose(robot, "home", robot.vector(CFG.robot.initial_position))
    traj = plan_segment(robot, q0, pose(robot, "above_pick", q0), limits, "time")
    return (traj.points[-1].time_from_start.s + 0.3) * 1000


def test_torque_stays_within_limits_and_saturation_is_flagged(robot: RobotModel, limits: Limits) -> None:
    normal = closed_loop(robot, limits, steps=600)
    eff = np.array(normal.efforts)
    assert np.all(np.abs(eff) <= robot.effort_max), np.abs(eff).max(axis=0).tolist()
    assert not any(any(s) for s in normal.saturated)
    huge = closed_loop(robot, limits, gains="custom", kp=[1e7] * 6, kd=[1e4] * 6, steps=600)
    eff = np.array(huge.efforts)
    assert np.all(np.abs(eff) <= robot.effort_max), np.abs(eff).max(axis=0).tolist()
    sat = np.array(huge.saturated)
    assert sat.any(axis=0).sum() >= 3, sat.any(axis=0).tolist()
    # where saturation is flagged, the command sits exactly at the limit
    np.testing.assert_array_equal(np.abs(eff[sat]), np.broadcast_to(robot.effort_max, sat.shape)[sat])
    assert huge.controller is not None and huge.controller.saturated_steps == int(sat.any(axis=1).sum()) > 0


def joint_state(robot: RobotModel, q: np.ndarray, t_ns: int, v: np.ndarray | None = None) -> JointState:
    return JointState(Header(Time.from_ns(t_ns)), list(robot.joint_names), q.copy(),
                      np.zeros(robot.nv) if v is None else v.copy(), np.zeros(robot.nv))


def good_trajectory(robot: RobotModel, limits: Limits) -> JointTrajectory:
    q0 = pose(robot, "home", robot.vector(CFG.robot.initial_position))
    return plan_segment(robot, q0, pose(robot, "pick", q0), limits, "time", stamp=Time.from_ns(5_000_000))


def _nan_position(t: JointTrajectory) -> None:
    t.points[5].positions[2] = np.nan


def _nan_velocity(t: JointTrajectory) -> None:
    t.points[7].velocities[0] = np.inf


def _nan_acceleration(t: JointTrajectory) -> None:
    t.points[3].accelerations[4] = np.nan


def _unknown_joint(t: JointTrajectory) -> None:
    t.joint_names[1] = "shoulder_pich"


def _outside_upper(t: JointTrajectory) -> None:
    t.points[-1].positions[1] = 2.0


def _outside_lower(t: JointTrajectory) -> None:
    t.points[10].positions[5] = -0.01


def _equal_times(t: JointTrajectory) -> None:
    t.points[3].time_from_start = copy.copy(t.points[2].time_from_start)


def _decreasing_times(t: JointTrajectory) -> None:
    t.points[4].time_from_start = Duration.from_s(0.001)


def _missing_joint(t: JointTrajectory) -> None:
    t.joint_names.pop()
    for p in t.points:
        p.positions, p.velocities, p.accelerations = p.positions[:-1], p.velocities[:-1], p.accelerations[:-1]


def _duplicate_joint(t: JointTrajectory) -> None:
    t.joint_names[5] = t.joint_names[0]


def _no_points(t: JointTrajectory) -> None:
    t.points.clear()


def _short_point(t: JointTrajectory) -> None:
    t.points[2].positions = t.points[2].positions[:4]


def _no_velocities(t: JointTrajectory) -> None:
    t.points[6].velocities = np.zeros(0)


BAD = [
    ("nan position", _nan_position, r"point 5 positions is not finite for joint\(s\) \['elbow_pitch'\]"),
    ("inf velocity", _nan_velocity, r"point 7 velocities is not finite for joint\(s\) \['shoulder_yaw'\]"),
    ("nan acceleration", _nan_acceleration, r"point 3 accelerations is not finite for joint\(s\) \['wrist_roll'\]"),
    ("unknown joint", _unknown_joint, r"names joint\(s\) \['shoulder_pich'\] the model lacks"),
    ("outside upper", _outside_upper, r"point \d+: shoulder_pitch 2\.0000 is outside \[-1\.5708, 1\.5708\]"),
    ("outside lower", _outside_lower, r"point 10: gripper -0\.0100 is outside \[0\.0000, 0\.0300\]"),
    ("equal times", _equal_times, "times must increase strictly"),
    ("decreasing times", _decreasing_times, "times must increase strictly"),
    ("missing joint", _missing_joint, r"leaves out joint\(s\) \['gripper'\]"),
    ("duplicate joint", _duplicate_joint, "names a joint twice"),
    ("no points", _no_points, "has no points"),
    ("short point", _short_point, "point 2 positions has 4 values for 6 joints"),
    ("no velocities", _no_velocities, "point 6 has no velocities"),
]


@pytest.mark.parametrize(("label", "spoil", "match"), BAD, ids=[b[0] for b in BAD])
def test_bad_trajectories_are_rejected_and_the_hold_goes_on(robot: RobotModel, limits: Limits,
                                                            label: str, spoil, match: str) -> None:
    ctrl = JointController(robot, "ctc", "kp2", state_every=1)
    rng = np.random.default_rng(SEED)
    q_start = pose(robot, "above_pick", robot.vector(CFG.robot.initial_position))
    first = ctrl.update(joint_state(robot, q_start, 0))
    assert first is not None and first.status is None
    np.testing.assert_array_equal(ctrl.setpoint, q_start)
    traj = good_trajectory(robot, limits)
    bad = copy.deepcopy(traj)
    spoil(bad)
    with pytest.raises(TrajectoryError, match=match):
        check_trajectory(bad, robot)
    status = ctrl.submit(bad)
    assert status is not None and status.state == TrajectoryStatus.REJECTED, label
    assert re.search(match, status.message), f"{label}: {status.message}"
    assert status.trajectory_stamp == bad.header.stamp
    assert ctrl.idle
    # the controller keeps holding its previous setpoint, whatever the arm does
    for k in range(1, 20):
        q = q_start + rng.normal(size=robot.nv) * 0.01
        out = ctrl.update(joint_state(robot, q, k * 1_000_000))
        assert out is not None and out.status is None, label
        np.testing.assert_array_equal(out.state.desired.positions, q_start, err_msg=label)
        np.testing.assert_array_equal(out.state.desired.velocities, np.zeros(robot.nv))
    # the unspoilt trajectory is accepted afterwards
    assert ctrl.submit(traj) is None
    out = ctrl.update(joint_state(robot, q_start, 30_000_000))
    assert out.status is not None and out.status.state == TrajectoryStatus.EXECUTING


def test_rejected_trajectory_does_not_interrupt_the_running_one(robot: RobotModel, limits: Limits) -> None:
    ctrl = JointController(robot, "ctc", "kp2", state_every=1, resume_gap_s=1.0)   # states 300 ms apart here
    traj = good_trajectory(robot, limits)
    q0 = traj.points[0].positions.copy()
    assert ctrl.submit(traj) is None
    out = ctrl.update(joint_state(robot, q0, 5_000_000))
    assert out.status.state == TrajectoryStatus.EXECUTING
    bad = copy.deepcopy(traj)
    bad.header.stamp = Time.from_ns(7_000_000)      # a new trajectory, not a repeat of the running one
    _outside_upper(bad)
    status = ctrl.submit(bad)
    assert status is not None and status.state == TrajectoryStatus.REJECTED
    assert "shoulder_pitch" in status.message and status.trajectory_stamp == Time.from_ns(7_000_000)
    sampler = check_trajectory(traj, robot)
    t_ns = 5_000_000 + 300_000_000
    out = ctrl.update(joint_state(robot, q0, t_ns))
    np.testing.assert_allclose(out.state.desired.positions, sampler.sample(0.3).q, atol=1e-12)
    assert not ctrl.idle


def test_prepare_changes_nothing_and_submits_as_the_trajectory_would(robot: RobotModel, limits: Limits) -> None:
    """The controller shell checks a goal outside its loop's lock: prepare must leave the controller
    as it was, and its result must run exactly as submitting the trajectory itself does."""
    traj = good_trajectory(robot, limits)
    q0 = traj.points[0].positions.copy()
    outs = []
    for via_prepare in (False, True):
        ctrl = JointController(robot, "ctc", "kp2", state_every=1)
        ctrl.update(joint_state(robot, q0, 0))
        if via_prepare:
            ready = ctrl.prepare(traj, tag="g")
            assert ctrl.idle and not ctrl.take_events() and ready.run is not None
            assert ctrl.submit(ready) is None
        else:
            assert ctrl.submit(traj, tag="g") is None
        outs.append([ctrl.update(joint_state(robot, q0, k * 1_000_000)).command.effort for k in range(1, 50)])
    np.testing.assert_array_equal(outs[0], outs[1])
    # a refusal found by prepare is the one submit reports, and the late point is named
    long = copy.deepcopy(traj)
    long.points = [copy.deepcopy(long.points[-1]) for _ in range(3000)]
    for k, p in enumerate(long.points):
        p.time_from_start = Duration.from_s(0.01 * (k + 1))
    long.points[2345].velocities[1] = np.nan
    ctrl = JointController(robot, "ctc", "kp2", state_every=1)
    ready = ctrl.prepare(long)
    assert ready.run is None and ready.reason == "point 2345 velocities is not finite for joint(s) ['shoulder_pitch']"
    status = ctrl.submit(ready)
    assert status is not None and status.state == TrajectoryStatus.REJECTED and status.message == ready.reason


def test_pause_when_idle(robot: RobotModel, limits: Limits) -> None:
    ctrl = JointController(robot, "ctc", "kp2", pause_when_idle=True)
    q0 = pose(robot, "home", robot.vector(CFG.robot.initial_position))
    for k in range(5):
        assert ctrl.update(joint_state(robot, q0, k * 1_000_000)) is None
    q1 = q0.copy()
    q1[0] += 0.05
    traj = plan_segment(robot, q0, q1, limits, "time", stamp=Time.from_ns(5_000_000))
    assert ctrl.submit(traj) is None
    out = ctrl.update(joint_state(robot, q0, 5_000_000))
    assert out is not None and out.status.state == TrajectoryStatus.EXECUTING
    end_ns = 5_000_000 + int(traj.points[-1].time_from_start.s * 1e9)
    # pretend the arm followed exactly: feed the sampled trajectory back
    sampler = check_trajectory(traj, robot)
    t_ns = 6_000_000
    while True:
        s = sampler.sample((t_ns - 5_000_000) * 1e-9)
        out = ctrl.update(joint_state(robot, s.q, t_ns, s.qd))
        assert out is not None, f"no command while executing at t={t_ns} ns"
        if out.status is not None:
            break
        t_ns += 1_000_000
    assert out.status.state == TrajectoryStatus.SUCCEEDED and t_ns >= end_ns
    assert ctrl.update(joint_state(robot, q1, t_ns + 1_000_000)) is None
    assert ctrl.idle


def test_a_trajectory_succeeds_only_once_the_arm_is_at_rest(robot: RobotModel, limits: Limits) -> None:
    """On the last point but still turning (a brake that ended while the wrist moved on) is not done,
    nor is a wrist whose velocity chatters through zero: the status waits until position and
    velocity have stayed within their bounds for settle_dwell_s, and aborts if they never do."""
    q0 = pose(robot, "home", robot.vector(CFG.robot.initial_position))
    q1 = q0.copy()
    q1[0] += 0.05
    traj = plan_segment(robot, q0, q1, limits, "time", stamp=Time.from_ns(0))
    end_ns = int(traj.points[-1].time_from_start.s * 1e9)
    dwell_s = 0.03

    def wrist(after_end_s: float, case: str) -> float:
        """The wrist's velocity, rad/s, on the final position."""
        if case == "settles":
            return 0.06 if after_end_s < 0.2 else 0.02           # below the bound from 0.2 s on
        if case == "chatters":                                    # stick-slip: 0, 0.08, 0, ... for 0.3 s
            return (0.08 if int(after_end_s * 200) % 2 else 0.0) if after_end_s < 0.3 else 0.01
        return 0.06                                               # never settles

    for case, calm_from_s in (("settles", 0.2), ("chatters", 0.3), ("turns", None)):
        ctrl = JointController(robot, "ctc", "kp2", settle_velocity_rad_s=0.03, settle_dwell_s=dwell_s,
                               settle_timeout_s=0.5)
        ctrl.submit(traj)
        ctrl.update(joint_state(robot, q0, 0))
        t_ns, status = end_ns, None
        while status is None:
            v = np.zeros(robot.nv)
            v[3] = wrist((t_ns - end_ns) * 1e-9, case)
            out = ctrl.update(joint_state(robot, q1, t_ns, v))
            status = out.status if out is not None else None
            t_ns += 1_000_000
        waited_s = (t_ns - end_ns) * 1e-9
        if calm_from_s is not None:
            assert status.state == TrajectoryStatus.SUCCEEDED, (case, status)
            assert calm_from_s + dwell_s <= waited_s < calm_from_s + dwell_s + 0.01, (case, waited_s)
        else:
            assert status.state == TrajectoryStatus.ABORTED and waited_s >= 0.5, (status, waited_s)
            assert "0.0600 rad/s still above" in status.message, status.message


def test_joint_state_order_does_not_matter(robot: RobotModel) -> None:
    rng = np.random.default_rng(SEED + 1)
    a = JointController(robot, "ctc", "kp2")
    b = JointController(robot, "ctc", "kp2")
    perm = rng.permutation(robot.nv)
    for k in range(10):
        q = rng.uniform(robot.lower, robot.upper)
        v = rng.normal(size=robot.nv)
        js = joint_state(robot, q, k * 1_000_000, v)
        shuffled = JointState(js.header, [robot.joint_names[i] for i in perm], q[perm], v[perm], np.zeros(robot.nv))
        ta, tb = a.update(js).command.effort, b.update(shuffled).command.effort
        np.testing.assert_array_equal(ta, tb, err_msg=f"q={q.tolist()} perm={perm.tolist()}")
    with pytest.raises(TrajectoryError, match="lacks joint"):
        a.update(JointState(js.header, robot.joint_names[:5], q[:5], v[:5], np.zeros(5)))


def test_ctc_torque_is_the_inverse_dynamics(robot: RobotModel) -> None:
    ctrl = JointController(robot, "ctc", "kp2")
    rng = np.random.default_rng(SEED + 2)
    kp, kd = ctrl.kp, ctrl.kd
    for _ in range(50):
        q = rng.uniform(robot.lower, robot.upper)
        v = rng.normal(size=robot.nv)
        ref = TrajectorySampler(np.array([0.0]), q[None] + 0.01, v[None] * 0.5, rng.normal(size=(1, robot.nv))).sample(0.0)
        tau = ctrl.law_torque(q, v, ref)
        a = ref.qdd + kd * (ref.qd - v) + kp * (ref.q - q)
        np.testing.assert_allclose(tau, robot.inverse_dynamics(q, v, a), atol=1e-12, err_msg=str(q.tolist()))


def random_sampler(rng: np.random.Generator, n_knots: int, n_joints: int = 6) -> TrajectorySampler:
    t = np.cumsum(np.r_[rng.uniform(0.0, 0.2), rng.uniform(0.02, 0.4, n_knots - 1)])
    return TrajectorySampler(t, rng.normal(size=(n_knots, n_joints)), rng.normal(size=(n_knots, n_joints)) * 2,
                             rng.normal(size=(n_knots, n_joints)) * 10)


def test_sampler_reproduces_the_knots(robot: RobotModel) -> None:
    rng = np.random.default_rng(SEED + 3)
    for trial in range(50):
        s = random_sampler(rng, int(rng.integers(1, 12)))
        for i, t in enumerate(s.t_s):
            x = s.sample(float(t))
            for got, want, what in ((x.q, s.q[i], "q"), (x.qd, s.qd[i], "qd"), (x.qdd, s.qdd[i], "qdd")):
                np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12,
                                           err_msg=f"trial {trial} knot {i} of {len(s.t_s)} ({what}) t={t}")
        # before the start and after the end it holds the end points at rest
        before, after = s.sample(float(s.t_s[0]) - 0.1), s.sample(s.duration_s + 0.1)
        np.testing.assert_array_equal(before.q, s.q[0])
        np.testing.assert_array_equal(after.q, s.q[-1])
        for z in (before.qd, before.qdd, after.qd, after.qdd):
            np.testing.assert_array_equal(z, np.zeros(6))


def test_sampler_is_continuous_and_consistent_between_knots() -> None:
    rng = np.random.default_rng(SEED + 4)
    for trial in range(30):
        s = random_sampler(rng, int(rng.integers(2, 10)))
        # the left limit at every interior and final knot equals the knot (C2 at the knots)
        for i in range(1, len(s.t_s)):
            t = float(s.t_s[i])
            d = 1e-11   # segments as short as 20 ms have jerks near 1e7 rad/s^3
            left = s.sample(t - d)
            for got, want, what in ((left.q, s.q[i], "q"), (left.qd, s.qd[i], "qd"), (left.qdd, s.qdd[i], "qdd")):
                scale = 1.0 + np.abs(want).max()
                assert np.abs(got - want).max() < 1e-4 * scale, f"trial {trial} knot {i} {what}: {got} vs {want}"
        # inside the segments, qd and qdd are the derivatives of q and qd
        for t in rng.uniform(s.t_s[0], s.duration_s, 40):
            h = 1e-6
            lo, mid, hi = s.sample(t - h), s.sample(t), s.sample(t + h)
            if np.any(np.abs(s.t_s - t) < 2 * h):
                continue
            np.testing.assert_allclose((hi.q - lo.q) / (2 * h), mid.qd, rtol=1e-5, atol=1e-5, err_msg=f"trial {trial} t={t}")
            np.testing.assert_allclose((hi.qd - lo.qd) / (2 * h), mid.qdd, rtol=1e-4, atol=1e-4, err_msg=f"trial {trial} t={t}")


def test_planned_trajectory_through_the_sampler(robot: RobotModel, limits: Limits) -> None:
    traj = good_trajectory(robot, limits)
    s = check_trajectory(traj, robot)
    assert len(s.t_s) == len(traj.points)
    for k, p in enumerate(traj.points):
        x = s.sample(p.time_from_start.s)
        np.testing.assert_allclose(x.q, p.positions, rtol=1e-12, atol=1e-12, err_msg=f"point {k}")
        np.testing.assert_allclose(x.qd, p.velocities, rtol=1e-12, atol=1e-12, err_msg=f"point {k}")
        np.testing.assert_allclose(x.qdd, p.accelerations, rtol=1e-12, atol=1e-12, err_msg=f"point {k}")
    # a trajectory in another joint order is reordered to the model's
    perm = [5, 3, 1, 0, 2, 4]
    shuffled = JointTrajectory(traj.header, [traj.joint_names[i] for i in perm],
                               [JointTrajectoryPoint(p.positions[perm], p.velocities[perm], p.accelerations[perm],
                                                     np.zeros(0), p.time_from_start) for p in traj.points])
    s2 = check_trajectory(shuffled, robot)
    np.testing.assert_array_equal(s2.q, s.q)
    np.testing.assert_array_equal(s2.qd, s.qd)



def test_a_silence_in_the_states_pauses_the_trajectory(robot: RobotModel, limits: Limits) -> None:
    """A cut link: states stop for 0.5 s while the arm holds; afterwards the reference carries on
    from where it was instead of jumping 0.5 s ahead."""
    ctrl = JointController(robot, "ctc", "kp2", state_every=1, resume_gap_s=0.05)
    traj = good_trajectory(robot, limits)
    sampler = check_trajectory(traj, robot)
    q0 = traj.points[0].positions.copy()
    ctrl.submit(traj)
    t0 = 5_000_000
    for k in range(100):                                   # 0.1 s of 1 kHz states
        ctrl.update(joint_state(robot, q0, t0 + k * 1_000_000))
    out = ctrl.update(joint_state(robot, q0, t0 + 99_000_000 + 500_000_000))   # then 0.5 s of nothing
    np.testing.assert_allclose(out.state.desired.positions, sampler.sample(0.1).q, atol=1e-12)
    assert ctrl.gaps == 1


# --- FollowJointTrajectory semantics: tolerances, result codes, preemption, cancel -----------------

def _still_arm(robot: RobotModel, limits: Limits) -> tuple[JointController, JointTrajectory, np.ndarray]:
    q0 = np.zeros(robot.nv)
    q1 = pose(robot, "above_pick", q0)
    traj = plan_segment(robot, q0, q1, limits, "time", CFG.planner.sample_period_s, stamp=Time.from_ns(0))
    return JointController(robot, "ctc", "kp2", state_every=1), traj, q0


def _feed(ctrl: JointController, robot: RobotModel, q: np.ndarray, steps: int, t0_ms: int = 0) -> list[tuple[str, TrajectoryStatus]]:
    """States of an arm that does not move at all; every status event the core gives on the way."""
    events = []
    for k in range(steps):
        ctrl.update(JointState(Header(Time.from_ns((t0_ms + k) * 1_000_000)), list(robot.joint_names), q.copy(),
                               np.zeros(robot.nv), np.zeros(robot.nv)))
        events += ctrl.take_events()
    return events


def test_a_path_tolerance_aborts_with_its_code_and_the_joint(robot: RobotModel, limits: Limits) -> None:
    from services.controller.core import Tolerances
    from shared.messages import FollowJointTrajectoryResult as R
    ctrl, traj, q0 = _still_arm(robot, limits)
    tight = np.full(robot.nv, np.inf)
    tight[robot.index["shoulder_yaw"]] = 0.01
    assert ctrl.submit(traj, Tolerances(path_position=tight), tag="g1") is None
    events = _feed(ctrl, robot, q0, 2000)
    states = [(tag, st.state, st.error_code) for tag, st in events]
    assert states == [("g1", TrajectoryStatus.EXECUTING, 0), ("g1", TrajectoryStatus.ABORTED, R.PATH_TOLERANCE_VIOLATED)]
    msg = events[-1][1].message
    assert "path tolerance of shoulder_yaw violated" in msg and "tolerance 0.01" in msg and events[-1][1].goal_id == "g1"


def test_a_goal_tolerance_not_met_in_the_goal_time_aborts_with_its_code(robot: RobotModel, limits: Limits) -> None:
    from services.controller.core import Tolerances
    from shared.messages import FollowJointTrajectoryResult as R
    ctrl, traj, q0 = _still_arm(robot, limits)
    assert ctrl.submit(traj, Tolerances(goal_time_s=0.1), tag="g2") is None
    duration_ms = int(traj.points[-1].time_from_start.s * 1000)
    events = _feed(ctrl, robot, q0, duration_ms + 200)
    tag, st = events[-1]
    assert (tag, st.state, st.error_code) == ("g2", TrajectoryStatus.ABORTED, R.GOAL_TOLERANCE_VIOLATED)
    assert "0.1 s after the end" in st.message
    # ... met at once when the goal's own tolerance is loose enough for an arm that never moved
    ctrl, traj, q0 = _still_arm(robot, limits)
    loose = np.full(robot.nv, 10.0)
    assert ctrl.submit(traj, Tolerances(goal_position=loose, goal_velocity=loose), tag="g3") is None
    tag, st = _feed(ctrl, robot, q0, duration_ms + 200)[-1]
    assert (tag, st.state, st.error_code) == ("g3", TrajectoryStatus.SUCCEEDED, R.SUCCESSFUL)


def test_a_new_goal_preempts_the_running_one_and_cancel_holds(robot: RobotModel, limits: Limits) -> None:
    ctrl, traj, q0 = _still_arm(robot, limits)
    assert ctrl.submit(traj, tag="first") is None
    _feed(ctrl, robot, q0, 50)
    assert ctrl.submit(traj, tag="second") is None
    events = _feed(ctrl, robot, q0, 5, t0_ms=50)
    assert [(t, st.state) for t, st in events] == [("first", TrajectoryStatus.ABORTED), ("second", TrajectoryStatus.EXECUTING)]
    assert "preempted" in events[0][1].message
    assert ctrl.cancel("nobody") is None
    st = ctrl.cancel("second")
    assert st is not None and st.state == TrajectoryStatus.CANCELED and ctrl.idle
    assert [(t, s.state) for t, s in ctrl.take_events()] == [("second", TrajectoryStatus.CANCELED)]


def test_goal_tolerances_from_a_follow_joint_trajectory_goal(robot: RobotModel) -> None:
    from services.controller.core import goal_tolerances
    from shared.messages import FollowJointTrajectoryGoal, JointTolerance, MultiDOFJointTrajectory
    goal = FollowJointTrajectoryGoal(path_tolerance=[JointTolerance("elbow_pitch", 0.05, -1.0),
                                                     JointTolerance("wrist_roll", 0.0, 0.2)],
                                     goal_time_tolerance=Duration.from_s(0.5))
    tol = goal_tolerances(goal, robot)
    e, w = robot.index["elbow_pitch"], robot.index["wrist_roll"]
    assert tol.path_position[e] == 0.05 and tol.path_velocity[e] == np.inf   # < 0: not checked
    assert np.isnan(tol.path_position[w]) and tol.path_velocity[w] == 0.2    # 0: the controller's default
    assert tol.goal_position is None and tol.goal_time_s == 0.5
    with pytest.raises(TrajectoryError, match="names joint 'elbow' the model lacks"):
        goal_tolerances(FollowJointTrajectoryGoal(goal_tolerance=[JointTolerance("elbow", 0.1)]), robot)
    with pytest.raises(TrajectoryError, match="multi-DOF"):
        goal_tolerances(FollowJointTrajectoryGoal(multi_dof_trajectory=MultiDOFJointTrajectory(joint_names=["base"])),
                        robot)


def test_a_goal_whose_first_point_lies_ahead_begins_where_the_arm_is(robot: RobotModel) -> None:
    """`ros2 action send_goal` with one point 2 s ahead: the reference starts at the measured
    position and reaches the point at 2 s, with no jump (joint_trajectory_controller's rule)."""
    ctrl = JointController(robot, "ctc", "kp2", state_every=1)
    q_now = np.zeros(robot.nv)
    q_now[robot.index["elbow_pitch"]] = -0.2
    target = q_now.copy()
    target[robot.index["shoulder_yaw"]] = 0.3
    names = list(robot.joint_names)
    js = JointState(Header(), names, q_now.copy(), np.zeros(robot.nv), np.zeros(robot.nv))
    traj = JointTrajectory(Header(), names, [JointTrajectoryPoint(target, np.zeros(robot.nv), np.zeros(0),
                                                                  np.zeros(0), Duration(2, 0))])
    assert ctrl.submit(traj, tag="one", start=js) is None
    first = ctrl.update(js)
    assert first is not None and first.state is not None
    np.testing.assert_allclose(first.state.desired.positions, q_now, atol=1e-12)   # no jump
    ref = ctrl._traj.sampler.sample(2.0)
    np.testing.assert_allclose(ref.q, target, atol=1e-12)
