"""Motion planning (services.planner.core): rest-to-rest segments within the limits, for both
profiles, and the resolution of goals into checked joint-space waypoints.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.planner.core import PROFILES, plan_segment, resolve_waypoints
from services.planner.limits import Limits, PlanningError
from shared.config import load
from shared.messages import Time
from shared.robot import RobotModel

# the energy profile solves an optimisation per segment: tests/test_energy.py covers it on its own
FAST_PROFILES = tuple(p for p in PROFILES if p != "energy")

CFG = load()
SEED = 31337
N_PAIRS = 200
TOL = 1e-6


def arrays(traj) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    t = np.array([p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec for p in traj.points])
    q = np.array([p.positions for p in traj.points])
    v = np.array([p.velocities for p in traj.points])
    a = np.array([p.accelerations for p in traj.points])
    return t, q, v, a


def test_limits_follow_the_config_and_the_urdf(robot: RobotModel, limits: Limits) -> None:
    np.testing.assert_allclose(limits.velocity, [2.26] * 5 + [0.1])
    np.testing.assert_allclose(limits.acceleration, [8.0] * 5 + [8.0 * 0.1 / 2.26])
    np.testing.assert_allclose(limits.jerk, [80.0] * 5 + [80.0 * 0.1 / 2.26])
    fast = Limits.for_model(robot, 100.0, 8.0, 80.0)
    np.testing.assert_allclose(fast.velocity, robot.velocity_max)   # never above the URDF


@pytest.mark.parametrize("profile", FAST_PROFILES)
def test_random_segments_are_rest_to_rest_within_limits(robot: RobotModel, limits: Limits, profile: str) -> None:
    rng = np.random.default_rng([SEED, FAST_PROFILES.index(profile)])
    dt_ns = round(CFG.planner.sample_period_s * 1e9)
    for trial in range(N_PAIRS):
        q0 = rng.uniform(robot.lower, robot.upper)
        q1 = rng.uniform(robot.lower, robot.upper)
        where = f"{profile} trial {trial}: q0={q0.tolist()} q1={q1.tolist()}"
        traj = plan_segment(robot, q0, q1, limits, profile, CFG.planner.sample_period_s, stamp=Time(3, 4))
        assert traj.joint_names == robot.joint_names and traj.header.stamp == Time(3, 4), where
        t, q, v, a = arrays(traj)
        assert len(t) >= 2, where
        assert t[0] == 0 and np.all(np.diff(t) > 0), f"{where}: times {t.tolist()}"
        # evenly spaced, except the last step, which ends the segment
        assert np.all(np.diff(t)[:-1] == dt_ns) and 0 < t[-1] - t[-2] <= dt_ns, where
        np.testing.assert_allclose(q[0], q0, rtol=0, atol=1e-12, err_msg=where)
        np.testing.assert_allclose(q[-1], q1, rtol=0, atol=1e-9, err_msg=where)
        for end in (0, -1):
            np.testing.assert_allclose(v[end], 0.0, atol=1e-9, err_msg=f"{where} velocity at {end}")
            np.testing.assert_allclose(a[end], 0.0, atol=1e-9, err_msg=f"{where} acceleration at {end}")
        over_v = np.abs(v) / limits.velocity
        over_a = np.abs(a) / limits.acceleration
        assert over_v.max() <= 1 + TOL, f"{where}: |v|/limit = {over_v.max():.9f} at joint {np.argmax(over_v.max(axis=0))}"
        assert over_a.max() <= 1 + TOL, f"{where}: |a|/limit = {over_a.max():.9f} at joint {np.argmax(over_a.max(axis=0))}"
        # the positions stay within the joint limits and between the two ends
        assert not any(robot.limit_violations(qk, tol=1e-9) for qk in q), where
        lo, hi = np.minimum(q0, q1) - 1e-9, np.maximum(q0, q1) + 1e-9
        assert np.all((q >= lo) & (q <= hi)), f"{where}: overshoot"
        # the samples are consistent: integrating the velocity gives the positions
        ts = t * 1e-9
        integrated = q0 + np.concatenate([np.zeros((1, robot.nv)), np.cumsum((v[1:] + v[:-1]) / 2 * np.diff(ts)[:, None], axis=0)])
        assert np.abs(integrated - q).max() < 5e-3, where


def test_time_profile_is_faster_than_minjerk(robot: RobotModel, limits: Limits) -> None:
    rng = np.random.default_rng(SEED + 5)
    for trial in range(30):
        q0, q1 = rng.uniform(robot.lower, robot.upper), rng.uniform(robot.lower, robot.upper)
        fast = plan_segment(robot, q0, q1, limits, "time").points[-1].time_from_start.s
        smooth = plan_segment(robot, q0, q1, limits, "minjerk").points[-1].time_from_start.s
        assert fast <= smooth + 1e-9, (trial, q0.tolist(), q1.tolist(), fast, smooth)


def test_minjerk_duration_is_set_by_the_binding_limit(robot: RobotModel, limits: Limits) -> None:
    q0 = np.zeros(robot.nv)
    q1 = q0.copy()
    q1[0] = 2.0                         # long move of the yaw: velocity-bound
    traj = plan_segment(robot, q0, q1, limits, "minjerk")
    _, _, v, _ = arrays(traj)
    T = 2.0 * 15 / 8 / 2.26
    assert traj.points[-1].time_from_start.s == pytest.approx(T, abs=1e-9)
    assert np.abs(v[:, 0]).max() == pytest.approx(2.26, rel=2e-3)     # reaches the limit (sampled near the peak)


def test_same_start_and_target(robot: RobotModel, limits: Limits) -> None:
    q = robot.vector(CFG.planner.poses["pick"])
    for profile in FAST_PROFILES:
        t, qs, v, _ = arrays(plan_segment(robot, q, q, limits, profile))
        assert np.all(np.diff(t) > 0), (profile, t.tolist())
        np.testing.assert_array_equal(qs, np.broadcast_to(q, qs.shape))
        np.testing.assert_array_equal(v, 0.0)


@pytest.mark.parametrize("profile", FAST_PROFILES)
def test_target_outside_the_limits_names_the_joint(robot: RobotModel, limits: Limits, profile: str) -> None:
    q0 = np.zeros(robot.nv)
    for joint, value, text in [("elbow_pitch", 1.7, r"elbow_pitch 1\.7000 is outside \[-1\.5708, 1\.5708\]"),
                               ("wrist_pitch", -1.8, r"wrist_pitch -1\.8000 is outside \[-1\.7000, 1\.9000\]"),
                               ("gripper", 0.031, r"gripper 0\.0310 is outside \[0\.0000, 0\.0300\]"),
                               ("shoulder_yaw", np.nan, r"not finite for joint\(s\) \['shoulder_yaw'\]")]:
        q1 = q0.copy()
        q1[robot.index[joint]] = value
        with pytest.raises(PlanningError, match=text) as info:
            plan_segment(robot, q0, q1, limits, profile)
        assert str(info.value).startswith("target"), str(info.value)


def test_unknown_profile(robot: RobotModel, limits: Limits) -> None:
    with pytest.raises(PlanningError, match="unknown profile 'warp'"):
        plan_segment(robot, np.zeros(robot.nv), np.full(robot.nv, 0.01), limits, "warp")


def resolve(robot: RobotModel, **kw):
    args = dict(poses=CFG.planner.poses, sequences=CFG.planner.sequences, named_sequence="", joint_names=[],
                waypoints=[], start=robot.vector(CFG.robot.initial_position))
    args.update(kw)
    return resolve_waypoints(robot, **args)


def test_demo_sequence_resolves(robot: RobotModel) -> None:
    out = resolve(robot, named_sequence="demo")
    assert [label for label, _ in out] == CFG.planner.sequences["demo"]
    by_label = dict(out)
    np.testing.assert_array_equal(by_label["home"], [0, 0, 0, 0, 0, 0.02])
    # `grip` names only the gripper: the arm joints come from the waypoint before it (`pick`)
    labels = [label for label, _ in out]
    grip = out[labels.index("grip")][1]
    pick = out[labels.index("pick")][1]
    np.testing.assert_array_equal(grip[:5], pick[:5])
    assert grip[5] == 0.0
    # and `above_pick` after it keeps the closed gripper
    assert out[labels.index("grip") + 1][1][5] == 0.0
    # `release` opens it again where `place` left the arm
    release = out[labels.index("release")][1]
    np.testing.assert_array_equal(release[:5], out[labels.index("place")][1][:5])
    assert release[5] == 0.02


def test_pose_leaving_joints_out_inherits_them(robot: RobotModel) -> None:
    poses = {"yaw": {"shoulder_yaw": 0.4}, "elbow": {"elbow_pitch": -0.3}, "open": {"gripper": 0.025}}
    start = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.01])
    out = resolve(robot, poses=poses, sequences={"s": ["yaw", "elbow", "open", "yaw"]}, named_sequence="s", start=start)
    q = [v for _, v in out]
    np.testing.assert_array_equal(q[0], [0.4, 0.2, 0.3, 0.4, 0.5, 0.01])      # from the start
    np.testing.assert_array_equal(q[1], [0.4, 0.2, -0.3, 0.4, 0.5, 0.01])
    np.testing.assert_array_equal(q[2], [0.4, 0.2, -0.3, 0.4, 0.5, 0.025])
    np.testing.assert_array_equal(q[3], q[2])
    np.testing.assert_array_equal(start, [0.1, 0.2, 0.3, 0.4, 0.5, 0.01])    # the start is not modified
    # explicit waypoints naming some joints inherit the rest in the same way
    out = resolve(robot, joint_names=["gripper", "wrist_roll"], waypoints=[np.array([0.0, 1.0]), np.array([0.03, -1.0])],
                  start=start)
    assert [label for label, _ in out] == ["waypoint 0", "waypoint 1"]
    np.testing.assert_array_equal(out[0][1], [0.1, 0.2, 0.3, 0.4, 1.0, 0.0])
    np.testing.assert_array_equal(out[1][1], [0.1, 0.2, 0.3, 0.4, -1.0, 0.03])


def test_unknown_sequence(robot: RobotModel) -> None:
    with pytest.raises(PlanningError, match=r"unknown sequence 'dmeo'; known: \['demo'\]"):
        resolve(robot, named_sequence="dmeo")


def test_unknown_pose_joint(robot: RobotModel) -> None:
    poses = dict(CFG.planner.poses, twist={"wrist_rol": 0.5})
    with pytest.raises(PlanningError, match=r"pose 'twist': unknown joint\(s\) \['wrist_rol'\]"):
        resolve(robot, poses=poses, sequences={"s": ["home", "twist"]}, named_sequence="s")


def test_sequence_naming_a_missing_pose(robot: RobotModel) -> None:
    with pytest.raises(PlanningError, match="pose 'nowhere'"):
        resolve(robot, sequences={"s": ["home", "nowhere"]}, named_sequence="s")


def test_wrong_waypoint_length(robot: RobotModel) -> None:
    names = robot.joint_names
    with pytest.raises(PlanningError, match="waypoint 1 has 5 positions for 6 joints"):
        resolve(robot, joint_names=names, waypoints=[np.zeros(6), np.zeros(5)])
    with pytest.raises(PlanningError, match="waypoint 0 has 7 positions for 2 joints"):
        resolve(robot, joint_names=names[:2], waypoints=[np.zeros(7)])


def test_other_refused_goals(robot: RobotModel) -> None:
    with pytest.raises(PlanningError, match=r"goal names joint\(s\) \['elbow'\] the model lacks"):
        resolve(robot, joint_names=["elbow"], waypoints=[np.zeros(1)])
    with pytest.raises(PlanningError, match="no waypoints and no named sequence"):
        resolve(robot)
    with pytest.raises(PlanningError, match=r"waypoint 1: shoulder_pitch 1\.6000 is outside"):
        resolve(robot, joint_names=["shoulder_pitch"], waypoints=[np.array([0.5]), np.array([1.6])])
    poses = dict(CFG.planner.poses, high={"wrist_pitch": 2.0})
    with pytest.raises(PlanningError, match=r"high: wrist_pitch 2\.0000 is outside"):
        resolve(robot, poses=poses, sequences={"s": ["home", "high"]}, named_sequence="s")


def test_demo_sequence_plans_end_to_end(robot: RobotModel, limits: Limits) -> None:
    out = resolve(robot, named_sequence="demo")
    q = robot.vector(CFG.robot.initial_position)
    total = 0.0
    for label, target in out:
        traj = plan_segment(robot, q, target, limits, "time")
        np.testing.assert_allclose(traj.points[-1].positions, target, atol=1e-9, err_msg=label)
        total += traj.points[-1].time_from_start.s
        q = target
    assert 3.0 < total < 20.0, total
