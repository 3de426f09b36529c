"""Replay to the bus and re-simulation: a recorded lockstep session played into a live controller,
re-simulated bit-identically from its own recording, and compared with `mason diff`."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from services.recorder.core import McapRecorder
from shared import config as config_mod
from shared import messages as m
from shared import topics
from shared.bus import Bus
from shared.config import ROOT
from shared.goal_client import send_goal
from shared.recording.format import bus_key, message_stamp_ns, schema_stamp_kind
from shared.recording.summary import summarize
from tests.conftest import wait_until, write_config
from tests.waits import stop_cleanly
from tools import diff, mcapinfo, play
from tools.lib.launcher import Launcher

ONE_MOVE = {"planner": {"sequences": {"one": ["above_pick"]}}}


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One short recorded lockstep session (module scope: the tests below share it)."""
    cfg = write_config(tmp_path_factory.mktemp("session"), ONE_MOVE)
    launcher = Launcher(cfg, echo=False)
    try:
        launcher.start()
        with Bus(launcher.cfg.bus, "test") as bus:
            st, _ = send_goal(bus, m.MoveGoal(named_sequence="one"), 120)
    finally:
        codes = launcher.stop()
    assert all(c == 0 for c in codes.values()), codes
    assert st is not None and st.state == m.MotionStatus.SUCCEEDED, st
    assert launcher.recording_path is not None
    return launcher.recording_path


def distinct_states(path: Path) -> list[tuple[int, bytes]]:
    """(header stamp, payload) of every distinct joint state."""
    out: dict[int, bytes] = {}
    with path.open("rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/joint_states"]):
            t = m.stamp_ns_of(msg.data)
            assert t is not None and out.setdefault(t, msg.data) == msg.data, f"two states stamped {t}"
    return sorted(out.items())


def _stamp(schema, data: bytes) -> int | None:
    return message_stamp_ns(schema_stamp_kind(schema.name, schema.encoding, schema.data) if schema else "", data)


@pytest.mark.processes
def test_resim_is_bit_identical(session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "resim.mcap"
    assert diff.main(["--resim", str(session), "-o", str(out)]) == 0, capsys.readouterr()
    text = capsys.readouterr().out
    # the recorded goal's id
    assert re.search(r"^goal [0-9a-f]{32}: SUCCEEDED \(recorded: SUCCEEDED\)$", text, re.M), text
    assert text.rstrip().endswith("identical")
    (js,) = diff.diff(session, out, ["joint_states"])
    assert js.identical and js.compared > 500, js
    a, b = dict(distinct_states(session)), dict(distinct_states(out))
    # a state either recording lacks was lost on the bus to that recorder, and its gap record says so
    assert len(a.keys() ^ b.keys()) == js.lost_a + js.lost_b
    for t in sorted(a.keys() & b.keys()):
        assert a[t] == b[t], f"first divergence at t = {t} ns"
    # the re-run is recorded like any run: its own launch file, on its own bus
    with out.open("rb") as f:
        names = {att.name for att in make_reader(f).iter_attachments()}
    assert {"robot.urdf", "launch.toml"} <= names


def _rewrite(src: Path, dst: Path, change) -> None:
    """Copy a recording message for message through the recorder core, letting `change` edit
    payloads or drop messages (None); joint states keep their sequence numbers, so the recorder
    core sees a dropped one as a gap, as it would live."""
    with src.open("rb") as f, dst.open("wb") as out:
        rec = McapRecorder(out)
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=True):
            key = bus_key(channel.topic)
            if key == "recorder/gaps":
                continue
            data = change(key, _stamp(schema, msg.data), msg.data)
            if data is not None:
                numbered = key == topics.JOINT_STATES.key
                rec.write(key, data, msg.log_time, "sim/1" if numbered else None, msg.sequence if numbered else None,
                          msg.publish_time)
        rec.finish()


@pytest.mark.processes
def test_diff_names_the_field_and_the_first_divergence(session: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    states = distinct_states(session)
    t_bad = states[len(states) // 2][0]
    delta = 1e-6

    def nudge(key: str, stamp: int | None, data: bytes) -> bytes:
        if key != topics.JOINT_STATES.key or stamp is None or stamp < t_bad:
            return data
        js = m.JointState.decode(data)
        js.position[2] += delta
        return js.encode()

    b = tmp_path / "nudged.mcap"
    _rewrite(session, b, nudge)
    result = {td.topic: td for td in diff.diff(session, b, ["joint_states", "controller/command"])}
    js = result["/joint_states"]
    assert not js.identical and js.first_divergence_ns == t_bad and js.only_a == js.only_b == 0
    assert set(js.fields) == {"position"}
    assert js.fields["position"].max_abs == pytest.approx(delta, rel=1e-6)
    assert js.fields["position"].first_stamp_ns == t_bad
    assert js.fields["position"].mismatches == sum(1 for t, _ in states if t >= t_bad)
    assert result["/controller/command"].identical
    assert diff.main([str(session), str(b), "--topics", "joint_states"]) == 1
    text = capsys.readouterr().out
    assert f"first at {t_bad * 1e-9:.6f} s" in text and "position" in text and "different" in text
    trace = js.fields["position"].trace   # what the plot draws: every difference from t_bad on
    assert trace[0][0] == t_bad and [d for _, d in trace] == pytest.approx([delta] * len(trace), rel=1e-6)
    png = session.with_suffix(".diff.png")
    assert f"plot: {png}" in text and png.stat().st_size > 0
    same = tmp_path / "same.mcap"
    _rewrite(session, same, lambda k, t, d: d)
    assert diff.main([str(session), str(same)]) == 0, capsys.readouterr().out


@pytest.mark.processes
def test_diff_tells_a_recording_gap_from_a_difference(session: Path, tmp_path: Path) -> None:
    states = distinct_states(session)
    t_gone = states[100][0]
    lossy = tmp_path / "lossy.mcap"
    _rewrite(session, lossy, lambda k, t, d: None if k == topics.JOINT_STATES.key and t == t_gone else d)
    (js,) = diff.diff(session, lossy, ["joint_states"])
    assert js.identical and js.lost_b == 1 and js.only_a == 0, js   # B's recorder logged the gap
    (back,) = diff.diff(lossy, session, ["joint_states"])
    assert back.identical and back.lost_a == 1
    # the same message missing with no gap on record: a real difference
    silent = tmp_path / "silent.mcap"
    with session.open("rb") as f, silent.open("wb") as out:
        rec = McapRecorder(out)
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=True):
            if not (channel.topic == "/joint_states" and _stamp(schema, msg.data) == t_gone):
                rec.write(bus_key(channel.topic), msg.data, msg.log_time, publish_time_ns=msg.publish_time)
        rec.finish()
    (js,) = diff.diff(session, silent, ["joint_states"])
    assert not js.identical and js.only_a == 1 and js.first_divergence_ns == t_gone


def test_field_difference_rules() -> None:
    assert diff.field_difference(np.array([1.0, np.nan]), np.array([1.5, np.nan])) == 0.5
    assert diff.field_difference(np.array([1.0]), np.array([np.nan])) == float("inf")
    assert diff.field_difference(np.array([1.0]), np.array([1.0, 2.0])) == float("inf")
    assert diff.field_difference(["a", "b"], ["a", "c"]) is None
    assert diff.field_difference(3, 5) == 2 and diff.field_difference("x", "x") == 0


@pytest.mark.processes
def test_play_into_a_live_controller(session: Path, make_config, services) -> None:
    """The recorded joint states, played at 4x into a controller in real-time mode: it answers every
    one of them with a command stamped like the state (as `ros2 bag play` feeds a new node)."""
    cfg_path = make_config({"run": {"time_mode": "realtime"}, "bus": {"await_services": []}})
    cfg = config_mod.load(cfg_path)
    services("router", cfg_path).wait_output("router listening")
    played = {t for t, _ in distinct_states(session)}
    answered: set[int] = set()
    lock = threading.Lock()

    def on_command(cmd: m.JointCommand) -> None:
        with lock:
            answered.add(cmd.header.stamp.ns)

    with Bus(cfg.bus, "test") as bus:
        bus.subscribe(topics.COMMAND, on_command)
        ctl = services("controller", cfg_path)
        ctl.wait_output("ready:")
        done = subprocess.run([sys.executable, "-m", "tools.play", str(session), "--topics", "joint_states",
                               "--rate", "4", "--config", str(cfg_path)], cwd=ROOT, capture_output=True, text=True,
                              timeout=60)
        assert done.returncode == 0, done.stderr
        assert f"played {sum(1 for _ in _messages(session, '/joint_states'))} messages on 1 topics" in done.stdout
        wait_until(lambda: answered >= played, 20, "a command for every played joint state")
    with lock:
        assert answered == played, f"commands for stamps never played: {sorted(answered - played)[:5]}"


def _messages(path: Path, topic: str):
    with path.open("rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=[topic]):
            yield msg


def test_pacer() -> None:
    p = play.Pacer(2.0)
    assert [p.offset_s(t) for t in (10**9, 2 * 10**9, 15 * 10**8, 3 * 10**9)] == [0.0, 0.5, 0.5, 1.0]
    fast = play.Pacer(0.0)
    assert [fast.offset_s(t) for t in (0, 10**9)] == [0.0, 0.0]
    with pytest.raises(ValueError, match="rate"):
        play.Pacer(-1.0)


def test_play_selects_paces_and_loops(tmp_path: Path) -> None:
    path = tmp_path / "small.mcap"
    with path.open("wb") as f:
        rec = McapRecorder(f)
        for k in range(50):
            rec.write(topics.CLOCK.key, m.Clock(m.Time.from_ns(k * 10_000_000)).encode(), 10**18 + k)
            rec.write(topics.DIAGNOSTICS.key, m.DiagnosticArray(m.Header(m.Time.from_ns(k * 10_000_000))).encode(),
                      10**18 + k)
        rec.finish()
    clock = [0.0]
    naps: list[float] = []

    def sleep(s: float) -> None:
        naps.append(s)
        clock[0] += s

    sent: list[tuple[str, int]] = []
    result = play.play(path, ["clock"], lambda k, d: sent.append((k, m.Clock.decode(d).clock.ns)),
                       rate=2.0, loops=2, sleep=sleep, now=lambda: clock[0])
    assert result.loops == 2 and result.counts == {"clock": 100}
    assert sent == [("clock", k * 10_000_000) for k in range(50)] * 2
    assert clock[0] == pytest.approx(2 * 49 * 0.01 / 2)   # 0.49 s of stamps at rate 2, twice
    stop = threading.Event()
    stop.set()
    assert play.play(path, ["clock"], lambda k, d: None, loops=None, stop=stop).interrupted


def _paced(path: Path, keys: list[str], clock: str) -> list[tuple[str, float]]:
    """(key, seconds after the start) of each message `play` sends, on a clock that only moves when it sleeps."""
    now, sent = [0.0], []

    def sleep(s: float) -> None:
        now[0] += s

    play.play(path, keys, lambda k, d: sent.append((k, now[0])), clock=clock, sleep=sleep, now=lambda: now[0])
    return sent


def test_play_and_info_on_a_headerless_topic(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A lockstep run's shape: joint states stamped every 10 ms of sim time but received every 20 ms
    of wall clock, and empty TFMessages (no stamp) on /sim/bricks between them. Each clock paces
    every topic on one timeline; `mason info` keeps the sim and the wall spans apart."""
    t0, n = 1_797_831_170 * 10**9, 50   # wall clock: ns since the epoch
    path = tmp_path / "bricks.mcap"
    with path.open("wb") as f:
        rec = McapRecorder(f)
        for k in range(n):
            sent_ns = t0 + k * 20_000_000
            rec.write(topics.JOINT_STATES.key, m.JointState(m.Header(m.Time.from_ns(k * 10_000_000))).encode(),
                      sent_ns + 1_000_000, "sim/1", k + 1, sent_ns)
            if k % 10 == 5:
                rec.write(topics.BRICKS.key, m.TFMessage([]).encode(), sent_ns + 3_000_000, "sim/2", k // 10 + 1,
                          sent_ns + 2_000_000)
        rec.finish()
    bricks = [5, 15, 25, 35, 45]
    on = {c: [t for key, t in _paced(path, ["joint_states", "sim/bricks"], c) if key == "sim/bricks"]
          for c in play.CLOCKS}
    # the run's time: the state before it (k * 10 ms) and the 2 ms its receipt came after that state's
    assert on["stamp"] == pytest.approx([k * 0.010 + 0.002 for k in bricks])
    assert on["log"] == pytest.approx([k * 0.020 + 0.002 for k in bricks])       # receipts since the first
    assert on["publish"] == pytest.approx([k * 0.020 + 0.002 for k in bricks])   # sends since the first
    alone = [t for _, t in _paced(path, ["sim/bricks"], "stamp")]   # no stamp at all: the receipts' spacing
    assert alone == pytest.approx([(k - 5) * 0.020 for k in bricks])
    info = summarize(path)
    assert info["sim_duration_s"] == pytest.approx((n - 1) * 0.010) and info["first_stamp_ns"] == 0
    assert info["wall_duration_s"] == pytest.approx((n - 1) * 0.020)
    js, b = info["topics"]["/joint_states"], info["topics"]["/sim/bricks"]
    assert (js["rate_clock"], js["rate_hz"]) == ("sim", pytest.approx(100.0))
    assert (b["rate_clock"], b["rate_hz"], b["first_stamp_ns"]) == ("wall", pytest.approx(5.0), None)
    assert mcapinfo.main([str(path)]) == 0
    text = capsys.readouterr().out
    assert f"messages  {n + 5} over 0.490 s of sim time (header stamps 0.000 to 0.490 s), 0.980 s of wall clock" in text


@pytest.mark.processes
def test_play_refuses_unknown_topics(session: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert play.main([str(session), "--topics", "no/such/topic"]) == 2
    err = capsys.readouterr().err
    assert "no/such/topic" in err and "not in the recording" in err


@pytest.mark.processes
def test_view_streams_a_live_run(make_config, services, tmp_path: Path) -> None:
    """`mason view` on a running sim (real time, holding): the live .rrd holds the moving robot,
    the plots and the diagnostics logs, and rerun verifies it."""
    import os
    import re

    cfg_path = make_config({"run": {"time_mode": "realtime"}, "bus": {"await_services": []}})
    services("router", cfg_path).wait_output("router listening")
    services("sim", cfg_path).wait_output("ready:")
    rrd = tmp_path / "live.rrd"
    env = {**os.environ, "CI": "1", "PYTHONUNBUFFERED": "1"}
    view = subprocess.Popen([sys.executable, "-m", "tools.view", "--config", str(cfg_path), "--save", str(rrd)],
                            cwd=ROOT, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert view.stderr is not None
        seen = 0
        for line in view.stderr:   # the viewer's own count, once a second
            found = re.search(r"streamed (\d+) messages", line)
            if found and (seen := int(found.group(1))) >= 2200:   # > 2 s: the 1 Hz diagnostics are in
                break
        assert seen >= 2200, "the view stopped before streaming 2200 messages"
        stop_cleanly(view)
    finally:
        if view.poll() is None:
            view.kill()
    rerun = ROOT / ".venv" / "bin" / "rerun"
    verify = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True, text=True, env=env)
    assert verify.returncode == 0, verify.stderr
    printed = subprocess.run([str(rerun), "rrd", "print", str(rrd)], capture_output=True, text=True, env=env).stdout
    for entity in ("/transforms/shoulder_yaw", "/transforms/gripper_mimic", "/tool/position", "/tool/path",
                   "/position/elbow_pitch/measured", "/effort/gripper/measured", "/logs/diagnostics/sim",
                   "/phantomx_reactor/visual_geometries/base_link"):
        assert f"- {entity}" in printed, entity


@pytest.mark.processes
def test_rosbags_decodes_every_message_of_a_real_recording(session: Path) -> None:
    """The second, independent reader on a real run: rosbags' rosbag2 reader and CDR deserialiser,
    with types built from the schema text in the file, agree with our codec on every message."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from shared.recording.format import msgtype_of_schema
    from tests.test_recorder import plain
    store = get_typestore(Stores.EMPTY)
    counts: dict[str, int] = {}
    with Reader(session) as bag:
        for conn in bag.connections:
            assert conn.msgdef.data, conn.topic
            store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        for conn, _t, raw in bag.messages():
            ours = m.message_type(msgtype_of_schema(conn.msgtype)).decode(raw)
            theirs = store.deserialize_cdr(raw, conn.msgtype)
            assert plain(theirs) == plain(ours), (conn.topic, ours)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
        assert sum(counts.values()) == bag.message_count
    assert counts["/joint_states"] > 500 and {"/planner/goal", "/controller/command", "/diagnostics"} <= set(counts)


@pytest.mark.processes
def test_a_clean_stop_leaves_the_bus_without_an_error(session: Path) -> None:
    """The launcher stopped every service with SIGINT: each said goodbye first (shared/service.py),
    so the recorder notes its leaving as a stop (OK), and the replay logs it as INFO, not ERROR."""
    from shared.recording.format import PEERS_TOPIC
    from tools.lib.viewmodel import log_entries
    left = []
    with session.open("rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=[PEERS_TOPIC]):
            peers = m.DiagnosticArray.decode(msg.data)
            for st in peers.status:
                if {kv.key: kv.value for kv in st.values}.get("alive") == "false":
                    left.append((st.name, st.level, st.message))
                    assert [e[3] for e in log_entries("recorder/peers", peers)] == ["INFO"]
    assert {name for name, _, _ in left} >= {"planner", "controller", "sim"}, left
    assert all(level == m.DiagnosticStatus.OK and message == "stopped and left the bus"
               for _, level, message in left), left
