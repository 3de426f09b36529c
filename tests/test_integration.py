"""The whole system as real processes over Zenoh on loopback: a short lockstep session, recorded,
checked with independent readers; run twice for determinism; run again with a different arm."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from shared import topics
from shared.bus import Bus
from shared.goal_client import send_goal
from shared.messages import MotionStatus, MoveGoal
from shared.recording.analysis import summarize_run
from shared.recording.reader import iter_messages
from tests.conftest import write_config
from tools.lib.launcher import Launcher

pytestmark = pytest.mark.processes   # services, the router or tools as processes

RERUN = Path(__file__).resolve().parent.parent / ".venv" / "bin" / "rerun"
SHORT = {"planner": {"sequences": {"short": ["above_pick", "pick", "grip", "above_place", "home"]}}}


def run_session(config: Path, sequence: str, profile: str = "time") -> tuple[MotionStatus, Path]:
    launcher = Launcher(config, echo=False)
    try:
        launcher.start()
        with Bus(launcher.cfg.bus, "test") as bus:
            st, _ = send_goal(bus, MoveGoal(profile=profile, named_sequence=sequence), 240)
    finally:
        codes = launcher.stop()
    assert all(c == 0 for c in codes.values()), codes
    assert st is not None, "no result from the planner"
    assert launcher.recording_path is not None and launcher.recording_path.exists()
    return st, launcher.recording_path


def distinct_states(path: Path) -> list[tuple[int, bytes, bytes, bytes]]:
    """The joint-state stream, one entry per stamp (lockstep repeats a state while it waits)."""
    out: dict[int, tuple[int, bytes, bytes, bytes]] = {}
    for _, js, _, _ in iter_messages(path, {topics.JOINT_STATES.key}):
        t = js.header.stamp.ns
        entry = (t, js.position.tobytes(), js.velocity.tobytes(), js.effort.tobytes())
        assert out.setdefault(t, entry) == entry, f"two different states stamped {t}"
    return [out[t] for t in sorted(out)]


@pytest.fixture(scope="module")
def short_runs(tmp_path_factory):
    """Two identical lockstep sessions (module scope: the tests below share them)."""
    return [run_session(write_config(tmp_path_factory.mktemp(f"run{i}"), SHORT), "short") for i in range(2)]


def test_session_succeeds_and_tracks(short_runs):
    status, path = short_runs[0]
    assert status.state == MotionStatus.SUCCEEDED, status.message
    s = summarize_run(path)
    assert s.duration_s > 1.0
    for name in s.joint_names:
        assert s.tracking[name].max_error < 0.02, (name, s.tracking[name])
    assert s.positive_work_j > 0


def test_recording_passes_independent_readers(short_runs):
    _, path = short_runs[0]
    check = subprocess.run([str(RERUN), "mcap", "check", str(path)], capture_output=True, text=True, timeout=120,
                           check=False)
    assert check.returncode == 0, check.stdout + check.stderr
    # mcap_ros2's own CDR decoder, from the schema text in the file: every message decodes
    factory = DecoderFactory()
    seen: dict[str, int] = {}
    last_stamp: dict[str, int] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert reader.get_header().profile == "ros2"
        for schema, channel, msg in reader.iter_messages():
            assert schema is not None and schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            decoded = factory.decoder_for("cdr", schema)(msg.data)
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            if channel.topic == "/joint_states":
                t = decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec
                assert t >= last_stamp.get(channel.topic, 0), "joint-state stamps go backwards"
                last_stamp[channel.topic] = t
                # one clock, the system's: sent (the attachment's timestamp), then received; sim time is the stamp
                assert 0 <= msg.log_time - msg.publish_time < 5 * 10**9
        names = {a.name for a in reader.iter_attachments()}
    assert {"robot.urdf", "launch.toml"} <= names
    assert summary is not None and summary.statistics is not None
    expected = {"/" + t.key for t in topics.ALL if t is not topics.ESTOP}   # no e-stop in a normal run
    assert expected <= set(seen), f"missing topics {expected - set(seen)}"


def test_same_run_twice_is_bit_identical(short_runs):
    (_, a), (_, b) = short_runs
    sa, sb = distinct_states(a), distinct_states(b)
    assert len(sa) > 1000
    assert len(sa) == len(sb)
    for x, y in zip(sa, sb, strict=False):
        assert x == y, f"first divergence at t = {x[0]} ns"


ARM6 = """<?xml version="1.0"?>
<robot name="arm6">
  {links}
  <link name="flange"/>
  {joints}
  <joint name="flange_joint" type="fixed"><parent link="l6"/><child link="flange"/><origin xyz="0.05 0 0"/></joint>
  {gripper}
</robot>
"""

# The Reactor's gripper (shared/robots/phantomx_reactor.urdf: guide, two fingers, the second a mimic,
# the tool point between the finger tips), bolted to the flange. The wall planner and the sim grasp a
# brick with these joint and link names, so an arm that lays bricks carries this gripper.
REACTOR_GRIPPER = """<link name="gripper_guide_link"><inertial><origin xyz="0.005 0 0"/><mass value="0.02487"/>
    <inertia ixx="5e-6" ixy="0" ixz="0" iyy="5e-6" iyz="0" izz="5e-6"/></inertial></link>
  <link name="gripper_finger_left_link"><inertial><origin xyz="0.02 0 0"/><mass value="0.01"/>
    <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
    <collision><origin xyz="0.02 0.003 0"/><geometry><box size="0.04 0.006 0.02"/></geometry></collision></link>
  <link name="gripper_finger_right_link"><inertial><origin xyz="0.02 0 0"/><mass value="0.01"/>
    <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
    <collision><origin xyz="0.02 -0.003 0"/><geometry><box size="0.04 0.006 0.02"/></geometry></collision></link>
  <link name="tool_link"/>
  <joint name="gripper_guide" type="fixed"><parent link="flange"/><child link="gripper_guide_link"/></joint>
  <joint name="gripper" type="prismatic"><parent link="gripper_guide_link"/><child link="gripper_finger_left_link"/>
    <origin xyz="0.0102 0 0"/><axis xyz="0 1 0"/><limit lower="0" upper="0.03" effort="1.5" velocity="0.1"/></joint>
  <joint name="gripper_mimic" type="prismatic"><parent link="gripper_guide_link"/>
    <child link="gripper_finger_right_link"/>
    <origin xyz="0.0102 0 0"/><axis xyz="0 -1 0"/><limit lower="0" upper="0.03" effort="1.5" velocity="0.1"/>
    <mimic joint="gripper" multiplier="1" offset="0"/></joint>
  <joint name="tool" type="fixed"><parent link="gripper_guide_link"/><child link="tool_link"/>
    <origin xyz="0.0302 0 0"/></joint>"""


def arm6_urdf(gripper: bool = False) -> str:
    """A 6-DOF arm unlike the Reactor: other names, six revolute joints, no gripper, no mimic; with
    `gripper`, the Reactor's gripper on its flange."""
    axes = ["0 0 1", "0 1 0", "0 1 0", "1 0 0", "0 1 0", "1 0 0"]
    origins = ["0 0 0.1", "0 0 0.05", "0 0 0.25", "0.1 0 0", "0.12 0 0", "0.05 0 0"]
    masses = [1.0, 1.2, 0.8, 0.4, 0.3, 0.1]
    links = ['<link name="base"/>'] + [
        f'<link name="l{i + 1}"><inertial><origin xyz="0.02 0 0.02"/><mass value="{m}"/>'
        f'<inertia ixx="{m * 2e-3}" ixy="0" ixz="0" iyy="{m * 2e-3}" iyz="0" izz="{m * 1e-3}"/></inertial>'
        f'<collision><geometry><sphere radius="0.01"/></geometry></collision></link>' for i, m in enumerate(masses)]
    joints = [
        f'<joint name="joint_{i + 1}" type="revolute"><parent link="{"base" if i == 0 else f"l{i}"}"/>'
        f'<child link="l{i + 1}"/><origin xyz="{origins[i]}"/><axis xyz="{axes[i]}"/>'
        f'<limit lower="-2.5" upper="2.5" effort="{30 if i < 3 else 10}" velocity="3"/></joint>' for i in range(6)]
    return ARM6.format(links="\n  ".join(links), joints="\n  ".join(joints), gripper=REACTOR_GRIPPER if gripper else "")


def test_lockstep_loop_runs_a_different_arm(make_config, tmp_path):
    urdf = tmp_path / "arm6.urdf"
    urdf.write_text(arm6_urdf())
    names = [f"joint_{i}" for i in range(1, 7)]
    poses = {"zero": dict.fromkeys(names, 0.0),
             "reach": dict(zip(names, [0.8, 0.5, -0.6, 0.4, 0.7, -0.5], strict=True))}
    cfg = make_config({
        "robot": {"urdf": str(urdf), "tool_frame": "flange", "initial_position": {},
                  "armature": dict.fromkeys(names, 0.01)},
        "controller": {"gains": "stiff"},
        "planner": {"poses": poses, "sequences": {"there_and_back": ["reach", "zero"]}},
    })
    status, path = run_session(cfg, "there_and_back", profile="minjerk")
    assert status.state == MotionStatus.SUCCEEDED, status.message
    s = summarize_run(path)
    assert s.joint_names == names
    for n in names:
        assert s.tracking[n].max_error < 0.02, (n, s.tracking[n])


def test_a_different_arm_builds_a_small_wall(tmp_path: Path) -> None:
    """The 6-DOF arm, with the Reactor's gripper (the task grasps with it), plans and lays two bricks in
    process: its IK is the numerical one (arm_ik: not the Reactor's shape), its gains 'stiff' on the
    six revolute joints and the gripper's squeeze as in bricklaying.toml."""
    from shared import config as config_mod
    from shared.kinematics import NumericArmIK, arm_ik
    from shared.robot import RobotModel
    from shared.wall import load_spec, parse_spec
    from tools.lib.variants import write_variant
    from tools.lib.wall_run import build_in_process

    urdf = tmp_path / "arm6_gripper.urdf"
    urdf.write_text(arm6_urdf(gripper=True))
    names = [f"joint_{i}" for i in range(1, 7)]
    cfg = config_mod.load(write_variant(tmp_path, {
        "robot": {"urdf": str(urdf), "tool_frame": "tool_link", "initial_position": {"gripper": 0.02},
                  "armature": {**dict.fromkeys(names, 0.01), "gripper": 0.05}},
        "controller": {"gains": "custom", "kp": [400.0] * 6 + [5000.0], "kd": [40.0] * 6 + [141.0]},
    }, "arm6.toml", base=config_mod.ROOT / "shared" / "config" / "bricklaying.toml"))
    assert isinstance(arm_ik(RobotModel(urdf, "tool_link")), NumericArmIK)
    src = load_spec().source
    assert "courses = 2" in src and "bricks_per_course = 4" in src
    spec = parse_spec(src.replace("courses = 2", "courses = 1")
                      .replace("bricks_per_course = 4", "bricks_per_course = 2"))
    run = build_in_process(cfg, spec)
    r = run.report
    assert r.state == "succeeded", (r.message, run.notes)
    assert r.placed == 2 and len(r.bricks) == 2, r.table()
    for b in r.bricks:
        assert b.outcome == "placed" and b.error_mm < 1.0 and abs(b.yaw_error_deg) < 0.5, b
    assert r.collisions == 0 and r.drops == 0, r.table()


def test_services_started_one_by_one_in_any_order(make_config, services):
    """As a user would in five terminals, router last: everyone finds everyone and the motion runs."""
    from shared import config as config_mod
    cfg_path = make_config({"planner": {"sequences": {"s": ["above_pick", "grip", "home"]}}})
    cfg = config_mod.load(cfg_path)
    started = [services(n, cfg_path) for n in ("planner", "controller", "sim", "recorder", "router")]
    with Bus(cfg.bus, "test") as bus:
        st, _ = send_goal(bus, MoveGoal(named_sequence="s"), 120)
    assert st is not None and st.state == MotionStatus.SUCCEEDED, st
    for s in started:
        code, _ = s.interrupt()
        assert code == 0, s.output


@pytest.mark.parametrize("profile", ["minjerk", "energy"])
def test_planner_profiles_switch_in_a_live_run(make_config, profile):
    """The same goal under another profile: the controller follows whatever the planner sends."""
    cfg = make_config({"planner": {"sequences": {"two": ["above_pick", "home"]}}})
    status, path = run_session(cfg, "two", profile=profile)
    assert status.state == MotionStatus.SUCCEEDED, status.message
    s = summarize_run(path)
    for name in s.joint_names:
        assert s.tracking[name].max_error < 0.02, (profile, name, s.tracking[name])
    trajectories = [m for _, m, _, _ in iter_messages(path, {topics.TRAJECTORY.key})]
    assert len({t.header.stamp.ns for t in trajectories}) == 2
