"""Replay and info: a small synthetic recording becomes an .rrd that the rerun CLI verifies.

Also the bad-input contract of both tools: a missing, foreign or truncated file gives one error
line naming the file and exit code 2.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun_cli
from mcap.reader import make_reader

from services.recorder.core import McapRecorder
from shared import messages as m
from shared import topics
from shared.recording.summary import summarize
from shared.robot import RobotModel
from tools import diff, mcapinfo, play, recover, replay
from tools.lib import rerun_geometry, rerun_log, rerun_read

ROOT = Path(__file__).resolve().parent.parent
URDF = ROOT / "shared" / "robots" / "phantomx_reactor.urdf"
RERUN = Path(rerun_cli.__file__).parent / "rerun"   # the CLI that ships with the installed rerun-sdk
N_STATES, N_CONTROL = 400, 40              # 0.4 s at 1 kHz; controller/state every 10th step
# rerun's analytics pipeline switches itself off when CI is set; the tests must not phone home
RERUN_ENV = {**os.environ, "CI": "1"}


def stamp(ns: int) -> m.Header:
    return m.Header(m.Time.from_ns(ns))


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    names = RobotModel(URDF).joint_names
    n = len(names)
    path = tmp_path_factory.mktemp("rec") / "synthetic.mcap"
    with path.open("wb") as f:
        rec = McapRecorder(f, chunk_size_bytes=64 * 1024)
        rec.attach("robot.urdf", "application/xml", URDF.read_bytes(), 0)
        rec.attach("launch.toml", "application/toml", b"[run]\nname = 'synthetic'\n", 0)
        rec.add_metadata("mason", {"seed": "1", "time_mode": "lockstep"})
        wall0 = 1_700_000_000 * 10**9
        for k in range(N_STATES):
            t_ns = k * 1_000_000
            q = 0.3 * np.sin(2 * np.pi * np.arange(1, n + 1) * k / N_STATES)
            q[-1] = 0.015 + 0.01 * np.sin(k / 50)   # the gripper is prismatic: metres inside its limits
            js = m.JointState(stamp(t_ns), list(names), q, np.gradient(q), 0.1 * q)
            rec.write(topics.JOINT_STATES.key, js.encode(), wall0 + t_ns)
            if k % 10 == 0:
                desired = m.JointTrajectoryPoint(q + 0.01, np.full(n, 0.2))
                actual = m.JointTrajectoryPoint(q, np.full(n, 0.19))
                error = m.JointTrajectoryPoint(np.full(n, 0.01), np.full(n, 0.01))
                cs = m.ControllerState(stamp(t_ns), "ctc", list(names), desired, actual, error,
                                       0.5 * q, [False] * n)
                rec.write(topics.CONTROLLER_STATE.key, cs.encode(), wall0 + t_ns)
        for sn, (t_ns, state) in zip((0, 5), ((0, m.MotionStatus.ACTIVE), (300_000_000, m.MotionStatus.SUCCEEDED))):
            status = m.MotionStatus(stamp(t_ns), "g1", state, 1, 2, "ok")
            # sequence numbers 0 then 5: the recorder writes a gap, which the replay shows as a log
            rec.write(topics.GOAL_STATUS.key, status.encode(), wall0 + t_ns, "zid/1", sn)
        diag = m.DiagnosticArray(stamp(100_000_000), [m.DiagnosticStatus(m.DiagnosticStatus.WARN, "sim", "holding")])
        rec.write(topics.DIAGNOSTICS.key, diag.encode(), wall0 + 100_000_000)
        ts = m.TrajectoryStatus(stamp(350_000_000), m.Time(0, 0), m.TrajectoryStatus.ABORTED, 0.2, "too far")
        rec.write(topics.CONTROLLER_STATUS.key, ts.encode(), wall0 + 350_000_000)
        rec.finish()
    return path


@pytest.fixture(scope="module")
def converted(recording: Path) -> tuple[dict, Path]:
    rrd = recording.with_name("out.rrd")
    return rerun_log.convert(recording, rrd), rrd


def test_convert_summary(converted: tuple[dict, Path]) -> None:
    result, rrd = converted
    assert result["messages"] == {"/joint_states": N_STATES, "/controller/state": N_CONTROL,
                                  "/planner/status": 2, "/controller/status": 1, "/recorder/gaps": 1,
                                  "/diagnostics": 1}
    assert result["undecodable"] == {}
    assert result["duration_s"] == pytest.approx((N_STATES - 1) * 1e-3)
    assert result["robot"] == "phantomx_reactor" and result["joints"] == RobotModel(URDF).joint_names
    assert rrd.stat().st_size > 0 and not result["spawned"]


@pytest.mark.processes
def test_rerun_verifies_the_rrd(converted: tuple[dict, Path]) -> None:
    _, rrd = converted
    done = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, env=RERUN_ENV)
    assert done.returncode == 0, done.stderr


@pytest.mark.processes
def test_rrd_holds_robot_plots_path_and_logs(converted: tuple[dict, Path]) -> None:
    _, rrd = converted
    done = subprocess.run([str(RERUN), "rrd", "print", str(rrd)], capture_output=True, text=True, env=RERUN_ENV)
    assert done.returncode == 0, done.stderr
    out = done.stdout
    for entity in ("/transforms/shoulder_yaw", "/transforms/gripper_mimic",   # the mimic follows its leader
                   "/phantomx_reactor/visual_geometries/base_link", "/tool/path", "/tool/position",
                   "/position/elbow_pitch/measured", "/position/elbow_pitch/desired", "/velocity/wrist_roll/desired",
                   "/error/position/shoulder_pitch", "/error/velocity/shoulder_pitch", "/effort/gripper/command",
                   "/logs/planner", "/logs/controller",
                   "/logs/recorder", "/logs/diagnostics/sim",
                   "/run/launch.toml", "/run/metadata"):
        assert f"- {entity}" in out, entity


@pytest.mark.processes
def test_rerun_checks_the_mcap(recording: Path) -> None:
    done = subprocess.run([str(RERUN), "mcap", "check", str(recording)], capture_output=True, text=True, env=RERUN_ENV)
    assert done.returncode == 0, done.stdout + done.stderr


def test_tool_path_is_forward_kinematics(recording: Path) -> None:
    rec = rerun_log.read_recording(recording)
    rows = rec.rows["position/{}/measured"]
    model = RobotModel(URDF)
    assert len(rows) == 1, "one layout: all joint states decoded as one block"
    t_s, names, q = rows[0]
    assert t_s[123] == pytest.approx(0.123) and names == tuple(model.joint_names)
    np.testing.assert_allclose(rerun_log.per_joint(rows)["elbow_pitch"][1][123], q[123, 2])
    assert np.linalg.norm(model.tool_pose(q[123]).translation) > 0.1


def test_cli_defaults_next_to_the_mcap(recording: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    copy = tmp_path / "run.mcap"
    copy.write_bytes(recording.read_bytes())
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert replay.main([str(copy), "--spawn"]) == 0    # no display: saves and does not try a viewer
    assert (tmp_path / "run.rrd").is_file()
    assert "wrote" in capsys.readouterr().out


def test_logs_carry_levels_and_text(recording: Path) -> None:
    rec = rerun_log.read_recording(recording)
    assert rec.logs["logs/diagnostics/sim"] == [(0.1, "holding", "WARN")]
    (gap,) = rec.logs["logs/recorder"]
    assert gap[0] == pytest.approx(0.3) and "4 message(s) missed on /planner/status" in gap[1] and gap[2] == "WARN"
    assert [e[2] for e in rec.logs["logs/controller"]] == ["WARN"]   # ABORTED


def _random_joint_state(rng: np.random.Generator, k: int) -> m.JointState:
    names = [["a", "b"], ["c", "d"], ["a", "b", "c"]][int(rng.integers(3))]   # same sizes, other bytes
    n = len(names)
    vel = rng.normal(size=n) if rng.random() < 0.8 else np.zeros(0)          # "not reported"
    pos = rng.normal(size=n)
    if rng.random() < 0.1:
        pos[0] = np.nan
    return m.JointState(m.Header(m.Time.from_ns(k * 1_000_000), "base" if rng.random() < 0.2 else ""), names,
                        pos, vel, rng.normal(size=n))


def test_columnar_decode_equals_the_codec() -> None:
    """Seeded messages of several layouts (names that differ but take the same bytes, missing arrays,
    NaN): the column path gives exactly what decoding each message gives."""
    rng = np.random.default_rng(21)
    msgs = [_random_joint_state(rng, k) for k in range(600)]
    blocks: dict[int, list[np.ndarray]] = {}
    for msg in msgs:
        data = msg.encode()
        blocks.setdefault(len(data), []).append(np.frombuffer(data, np.uint8))
    decoded = rerun_read.decode_columns("sensor_msgs/JointState", {n: np.vstack(b) for n, b in blocks.items()},
                                     ["header.stamp.sec", "header.stamp.nanosec", "position", "velocity", "effort"])
    assert decoded.undecodable == 0 and len(decoded.groups) >= 4
    got = {}
    for first, cols in decoded.groups:
        for i in range(len(cols["position"])):
            t = int(cols["header.stamp.sec"][i, 0]) * 10**9 + int(cols["header.stamp.nanosec"][i, 0])
            got[t] = (first.header.frame_id, tuple(first.name), cols["position"][i].tobytes(),
                      cols["velocity"][i].tobytes(), cols["effort"][i].tobytes())
    for msg in decoded.singles:
        got[msg.header.stamp.ns] = (msg.header.frame_id, tuple(msg.name), msg.position.tobytes(),
                                    msg.velocity.tobytes(), msg.effort.tobytes())
    for msg in msgs:
        want = (msg.header.frame_id, tuple(msg.name), msg.position.tobytes(), msg.velocity.tobytes(),
                msg.effort.tobytes())
        assert got[msg.header.stamp.ns] == want, msg


def test_joint_transforms_match_rerun() -> None:
    from rerun.urdf import UrdfTree
    rng = np.random.default_rng(4)
    for joint in UrdfTree.from_file_path(URDF).joints():
        if joint.joint_type == "fixed":
            continue
        q = rng.uniform(-2, 2, 50) * (0.01 if joint.joint_type == "prismatic" else 1.0)
        ref = joint._inner.compute_transform_columns(q.tolist(), clamp=False)
        t, quat = rerun_geometry.joint_transforms(joint, q)
        want = np.asarray(ref["quaternions_xyzw"])
        sign = np.sign(np.sum(want * quat, axis=1))[:, None]   # q and -q are one rotation
        np.testing.assert_allclose(t, ref["translations"], atol=1e-6, err_msg=joint.name)
        np.testing.assert_allclose(quat * sign, want, atol=1e-6, err_msg=joint.name)


def test_tool_path_kinematics_match_pinocchio() -> None:
    """The replay's vectorised forward kinematics over the URDF's own joints (what the viewer draws)
    puts the tool where Pinocchio does, for seeded random joint vectors, mimic joints included."""
    from rerun.urdf import UrdfTree
    model = RobotModel(URDF)
    chain = rerun_geometry.joint_chain(UrdfTree.from_file_path(URDF), "tool_link")
    rng = np.random.default_rng(12)
    q = rng.uniform(-2.0, 2.0, size=(200, model.nv))   # past the limits too: the replay shows what was measured
    q[:, model.index["gripper"]] = rng.uniform(0.0, 0.03, 200)
    got = rerun_geometry.link_positions(chain, {name: q[:, model.index[name]] for name in model.joint_names}, len(q))
    want = np.array([model.tool_pose(row).translation for row in q])
    np.testing.assert_allclose(got, want, atol=1e-12)
    with pytest.raises(ValueError, match="no link 'nope'"):
        rerun_geometry.joint_chain(UrdfTree.from_file_path(URDF), "nope")


def test_scalars_column_is_what_rerun_builds() -> None:
    import rerun as rr
    v = np.random.default_rng(2).normal(size=97)
    (want,) = list(rr.Scalars.columns(scalars=v))
    got = rerun_log.scalars_column(v)
    assert got.component_descriptor() == want.component_descriptor()
    assert got.as_arrow_array().equals(want.as_arrow_array())


def test_decimate() -> None:
    t = np.arange(0, 0.1, 0.001)
    idx = rerun_log.decimate(t, 0.005)
    assert len(idx) == 20 and idx[0] == 0 and np.all(np.diff(idx) == 5)


def test_info_summary(recording: Path) -> None:
    info = summarize(recording)
    js = info["topics"]["/joint_states"]
    assert js["type"] == "sensor_msgs/msg/JointState" and js["count"] == N_STATES
    assert js["rate_hz"] == pytest.approx(1000.0) and js["first_stamp_ns"] == 0
    assert info["topics"]["/controller/state"]["rate_hz"] == pytest.approx(100.0)
    assert info["profile"] == "ros2" and info["message_count"] == N_STATES + N_CONTROL + 5
    assert [a["name"] for a in info["attachments"]] == ["robot.urdf", "launch.toml"]
    assert info["metadata"]["mason"]["seed"] == "1"
    text = mcapinfo.format_summary(info)
    assert "/controller/status" in text and "robot.urdf" in text and "1000.0" in text


def _bad_files(tmp: Path, recording: Path) -> dict[str, Path]:
    """One file per way a recording goes bad, each named after what is wrong with it."""
    data = recording.read_bytes()
    with recording.open("rb") as f:
        summary = make_reader(f).get_summary()
    chunk = summary.chunk_indexes[0]
    files: dict[str, bytes] = {
        "text": b"not a recording\n",
        "empty": b"",
        "truncated": data[: len(data) // 2],
    }
    flipped = bytearray(data)   # a complete file whose first chunk's compressed bytes are damaged
    flipped[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
    files["corrupt chunk"] = bytes(flipped)
    footer = bytearray(data)    # a footer that points the summary past the end of the file
    footer[-8 - 20:-8 - 12] = (len(data) * 3).to_bytes(8, "little")
    files["corrupt footer"] = bytes(footer)
    out = {"missing": tmp / "nope.mcap", "directory": tmp}
    for kind, content in files.items():
        path = tmp / f"{kind.replace(' ', '_')}.mcap"
        path.write_bytes(content)
        out[kind] = path
    return out


def _play(argv: list[str]) -> int:
    return play.main(argv)


def _diff_a(argv: list[str]) -> int:
    return diff.main([*argv, str(GOOD)])


def _diff_b(argv: list[str]) -> int:
    return diff.main([str(GOOD), *argv])


GOOD = Path()   # set by the fixture below: a good recording for the other side of a diff
KINDS = ["missing", "directory", "text", "empty", "truncated", "corrupt chunk", "corrupt footer"]
TOOLS = {"replay": replay.main, "info": mcapinfo.main, "play": _play, "diff A": _diff_a, "diff B": _diff_b,
         "recover": recover.main}


@pytest.fixture
def good(recording: Path) -> Path:
    global GOOD
    GOOD = recording
    return recording


# recover exists to read damaged files: its truncated and corrupt cases are in tests/test_recover.py
BAD_CASES = [(tool, kind) for tool in TOOLS for kind in KINDS
             if not (tool == "recover" and kind in ("truncated", "corrupt chunk", "corrupt footer"))]


@pytest.mark.parametrize(("tool", "kind"), BAD_CASES)
def test_bad_input(tool: str, kind: str, good: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _bad_files(tmp_path, good)[kind]
    assert TOOLS[tool]([str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert str(path) in err and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert not path.with_suffix(".rrd").exists()
    print(f"{tool} / {kind}: {err}")


@pytest.mark.processes
def test_bad_input_from_the_command_line(tmp_path: Path) -> None:
    bad = tmp_path / "empty.mcap"
    bad.write_bytes(b"")
    done = subprocess.run([sys.executable, "-m", "tools.replay", str(bad)], capture_output=True, text=True,
                          cwd=ROOT, env=RERUN_ENV)
    assert done.returncode == 2
    assert done.stderr.strip() == f"replay: error: {bad}: not an MCAP file (no MCAP magic at the start)"


@pytest.mark.processes
def test_one_timeline_sim_time(recording: Path, tmp_path: Path) -> None:
    """No stray log_time of the conversion in a wall replay (only the blueprint's chunks carry one),
    so the viewer's recording panel gives the run's length: bricks are logged on sim_time alone."""
    wall = tmp_path / "wall.mcap"
    with recording.open("rb") as src, wall.open("wb") as f:
        rec = McapRecorder(f)
        rec.attach("robot.urdf", "application/xml", URDF.read_bytes(), 0)
        for _schema, _channel, msg in make_reader(src).iter_messages(topics=["/joint_states"]):
            rec.write(topics.JOINT_STATES.key, msg.data, msg.log_time)
        for k in range(10):   # one brick sliding into place, stamped on the run's clock
            tf = m.TransformStamped(stamp(k * 40_000_000), "brick_full_0")
            tf.header.frame_id = "world"
            tf.transform.translation.x = 0.2 + 0.001 * k
            rec.write(topics.BRICKS.key, m.TFMessage([tf]).encode(), 1_700_000_000 * 10**9 + k * 40_000_000)
        rec.finish()
    rrd = tmp_path / "wall.rrd"
    rerun_log.convert(wall, rrd)
    done = subprocess.run([str(RERUN), "rrd", "stats", str(rrd)], capture_output=True, text=True, env=RERUN_ENV)
    assert done.returncode == 0, done.stderr
    assert "/wall/bricks" in done.stdout
    section = done.stdout.split("Num chunks per index", 1)[1].split("\n\n", 1)[0]
    counts = {k.strip(): int(v) for k, v in (line.split(":") for line in section.splitlines() if ":" in line)}
    assert counts["sim_time"] > 0 and counts.get("log_time", 0) == counts.get("blueprint", 0), counts
