"""The recorder: MCAP files that an independent CDR implementation (rosbags) reads back exactly.

Covers the pure writer (services.recorder.core), the service shell with a stand-in bus (queue,
writer thread, drain on stop, attachments, metadata, log lines), and one run of the real service
process on Zenoh, stopped with SIGTERM.
"""

from __future__ import annotations

import dataclasses
import io
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from argparse import Namespace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from services.recorder import __main__ as shell
from services.recorder.core import GapDetector, McapRecorder
from shared import messages, rmw, rosidl, topics
from shared.config import ROOT, Config
from shared.recording.format import (
    GAPS_TOPIC,
    PEERS_TOPIC,
    RAW_SCHEMA,
    Gap,
    channel_topic,
    message_stamp_ns,
    msgtype_of_schema,
    peer_events,
    ros_type_name,
    schema_stamp_kind,
    stamp_kind,
)
from shared.recording.summary import summarize
from tests.fakes import FakeBus
from tests.waits import read_until, stop_cleanly

_INTS = ("int8", "uint8", "byte", "char", "int16", "uint16", "int32", "uint32", "int64", "uint64")
_NUMPY = {"float64": "<f8", "float32": "<f4", "int32": "<i4", "uint32": "<u4", "int64": "<i8", "uint64": "<u8",
          "int16": "<i2", "uint16": "<u2", "int8": "i1", "uint8": "u1", "byte": "u1"}   # decoded as arrays


def fill(msgtype: str, rng: np.random.Generator) -> Any:
    """A message of `msgtype` with every field set to a non-default value, exactly representable."""
    fields, _ = messages.parse_msg(messages.msg_text(msgtype), msgtype.split("/")[0])
    values = []
    for f in fields:
        def one(f: Any = f) -> Any:   # bound now: called within this iteration only
            if f.type == "string":
                return f"{f.name}-{int(rng.integers(1000))}"
            if f.type == "bool":
                return bool(rng.integers(2))
            if f.type.startswith("float"):
                return float(rng.integers(-64, 64)) / 8   # k/8: exact in float32 too
            if f.type in _INTS:
                hi = 1_000_000_000 if f.name == "nanosec" else 100
                return int(rng.integers(0, hi))
            return fill(f.type, rng)

        if not f.is_sequence:
            values.append(one())
        elif f.type in _NUMPY:
            values.append(np.array([one() for _ in range(3)], dtype=_NUMPY[f.type]))
        else:
            values.append([one() for _ in range(2)])
    return messages.message_type(msgtype)(*values)


def plain(x: Any) -> Any:
    """Dataclasses (ours or rosbags'), arrays and lists as nested plain Python values."""
    if dataclasses.is_dataclass(x):
        # rosbags keeps the type name and the .msg constants as fields: not values of the message
        return {f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)
                if not f.name.startswith("__") and not f.name.isupper()}
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def ros_name(msgtype: str) -> str:
    """`pkg/msg/Type` for either spelling (the recorder writes this one; older files have `pkg/Type`)."""
    return ros_type_name(msgtype_of_schema(msgtype))


def read_back(data: bytes) -> tuple[Any, Any, list[tuple[Any, Any, Any]], list[Any], list[Any]]:
    reader = make_reader(io.BytesIO(data))
    msgs = list(reader.iter_messages())
    attachments, metadata = list(reader.iter_attachments()), list(reader.iter_metadata())
    return reader.get_header(), reader.get_summary(), msgs, attachments, metadata


Recorded = tuple[bytes, dict[str, list[Any]], McapRecorder]   # file, messages sent per key, the writer
SEND_TO_RECEIPT_NS = 250_000   # how long each message of the fixture took from its publisher to the recorder


@pytest.fixture(scope="module")
def recorded() -> Recorded:
    rng = np.random.default_rng(7)
    buf = io.BytesIO()
    rec = McapRecorder(buf, chunk_size_bytes=2048, compression="zstd")   # small chunks: several of them
    rec.attach("robot.urdf", "application/xml", b"<robot name='r'/>", 1)
    rec.add_metadata("mason", {"seed": "3", "time_mode": "lockstep"})
    sent: dict[str, list[Any]] = {}
    for i in range(20):
        for topic in topics.ALL:
            msg = fill(topic.msgtype, rng)
            sent.setdefault(topic.key, []).append(msg)
            rec.write(topic.key, msg.encode(), 10**18 + i, publish_time_ns=10**18 + i - SEND_TO_RECEIPT_NS)
    rec.write("vendor/blob", b"\x01\x02\x03", 10**18)
    rec.finish()
    return buf.getvalue(), sent, rec


def test_every_message_decodes_identically_with_rosbags(recorded: Recorded) -> None:
    data, sent, _ = recorded
    _, summary, msgs, _, _ = read_back(data)
    store = get_typestore(Stores.EMPTY)
    for schema in summary.schemas.values():
        if schema.name == RAW_SCHEMA:
            continue
        assert schema.encoding == "ros2msg"
        store.register(get_types_from_msg(schema.data.decode(), ros_name(schema.name)))
    got: dict[str, list[Any]] = {}
    for schema, channel, m in msgs:
        if not schema.encoding:
            continue   # the raw channel
        assert channel.message_encoding == "cdr"
        decoded = store.deserialize_cdr(m.data, ros_name(schema.name))
        got.setdefault(channel.topic, []).append(plain(decoded))
    for key, originals in sent.items():
        assert got[channel_topic(key)] == [plain(o) for o in originals], key


def test_schemas_channels_profile_and_times(recorded: Recorded) -> None:
    data, sent, rec = recorded
    header, summary, msgs, _, _ = read_back(data)
    assert header.profile == "ros2"
    by_topic = {c.topic: c for c in summary.channels.values()}
    for topic in topics.ALL:
        ch = by_topic[channel_topic(topic.key)]
        assert summary.schemas[ch.schema_id].name == ros_type_name(topic.msgtype)
        assert summary.schemas[ch.schema_id].data.decode() == topic.type.schema()
    assert len(summary.schemas) == len(topics.ALL) + 1   # one per type, registered once; + the raw one
    for schema, _, m in msgs:
        if schema is not None and schema.encoding:   # one clock: sent, then received; sim time stays in the header
            assert m.publish_time == m.log_time - SEND_TO_RECEIPT_NS and m.log_time >= 10**18
    assert rec.counts == {**{k: len(v) for k, v in sent.items()}, "vendor/blob": 1}
    assert summary.statistics.message_count == rec.message_count


def test_unknown_keys_are_kept_raw(recorded: Recorded) -> None:
    data, _, rec = recorded
    _, _, msgs, _, _ = read_back(data)
    raw = [(c, m) for s, c, m in msgs if c.topic == "/vendor/blob"]
    assert len(raw) == 1
    channel, m = raw[0]
    assert channel.message_encoding == "application/octet-stream"
    schema = read_back(data)[1].schemas[channel.schema_id]   # rosbag2 wants a schema for every channel
    assert (schema.name, schema.encoding, schema.data) == (RAW_SCHEMA, "", b"")
    assert m.data == b"\x01\x02\x03" and m.publish_time == m.log_time
    assert rec.unknown == {"vendor/blob": 1}


def test_attachments_and_metadata(recorded: Recorded) -> None:
    _, _, _, attachments, metadata = read_back(recorded[0])
    assert [(a.name, a.media_type, a.data) for a in attachments] == [
        ("robot.urdf", "application/xml", b"<robot name='r'/>")]
    assert (metadata[0].name, metadata[0].metadata) == ("mason", {"seed": "3", "time_mode": "lockstep"})
    assert [m.name for m in metadata] == ["mason", "rosbag2"]


def test_publish_time_is_the_send_time_else_the_receipt_time() -> None:
    """rosbag2's convention: log time the receipt, publish time the send (the receipt without
    one); the header stamp is never either: it stays in the message."""
    assert all(stamp_kind(t.msgtype) == "first" for t in topics.ALL)
    assert stamp_kind("tf2_msgs/TFMessage") == "first item" and stamp_kind("std_msgs/String") == ""
    buf = io.BytesIO()
    rec = McapRecorder(buf, compression="none")
    stamped = messages.JointState(messages.Header(messages.Time(3, 0))).encode()
    rec.write(topics.JOINT_STATES.key, stamped, 50, publish_time_ns=41)
    rec.write(topics.JOINT_STATES.key, stamped, 51)                        # no attachment: no send time
    rec.write(topics.JOINT_STATES.key, stamped, 52, publish_time_ns=-5)   # before the epoch: not an MCAP time
    rec.write(topics.JOINT_STATES.key, b"\x00\x01\x00\x00", 53, publish_time_ns=44)   # too short for a stamp
    rec.finish()
    _, _, msgs, _, _ = read_back(buf.getvalue())
    assert [(m.publish_time, m.log_time) for _, _, m in msgs] == [(41, 50), (51, 51), (52, 52), (44, 53)]
    assert rec.last_stamp_ns == 3 * 10**9   # the run's "now": the latest header stamp


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_other_compressions(compression: str) -> None:
    buf = io.BytesIO()
    rec = McapRecorder(buf, compression=compression)
    msg = messages.Clock(messages.Time(5, 6))
    rec.write(topics.CLOCK.key, msg.encode(), 7)
    rec.finish()
    rec.finish()
    _, _, msgs, _, _ = read_back(buf.getvalue())
    assert messages.Clock.decode(msgs[0][2].data) == msg and msgs[0][2].publish_time == msgs[0][2].log_time == 7


def test_bad_compression_is_refused() -> None:
    with pytest.raises(ValueError, match="compression"):
        McapRecorder(io.BytesIO(), compression="gzip")


# --- the service shell ---------------------------------------------------------------------------

class FakeSample:
    def __init__(self, key: str, data: bytes):
        self.key_expr = key
        self.payload = Namespace(to_bytes=lambda: data)
        self.attachment = None


def start_recorder(cfg: Config, bus: FakeBus, stop: threading.Event) -> tuple[threading.Thread, list[BaseException]]:
    """The recorder's shell in a thread, once it listens; the SystemExit it ends with, if any."""
    exits: list[BaseException] = []

    def run() -> None:
        try:
            shell.run(cfg, bus, stop)
        except SystemExit as exc:
            exits.append(exc)

    worker = threading.Thread(target=run)
    worker.start()
    deadline = time.monotonic() + 10
    while bus.announced_after is None and time.monotonic() < deadline:
        time.sleep(0.01)
    return worker, exits


def test_a_recorder_that_cannot_write_leaves_the_graph_at_once_and_says_why(tmp_path: Path, monkeypatch) -> None:
    """A full disk: the recorder takes its node token back within a fraction of a second (the
    planner, with recorder.required, then brings the arm to rest), says why on diagnostics, and
    exits with an error for the launcher to restart it."""
    cfg = Config()
    cfg.source = "[run]\nname = 'full'\n"
    cfg.args = Namespace(output=str(tmp_path / "full.mcap"))  # type: ignore[attr-defined]
    bus, stop = FakeBus(), threading.Event()
    real = McapRecorder.write
    calls = [0]

    def fill_up(self: McapRecorder, *args: Any, **kwargs: Any) -> Any:
        calls[0] += 1
        if calls[0] > 20:
            raise OSError(28, "No space left on device")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(McapRecorder, "write", fill_up)
    worker, exits = start_recorder(cfg, bus, stop)
    js = messages.JointState(messages.Header(messages.Time(1, 500)), ["a"], np.ones(1), np.zeros(1), np.zeros(1))
    for _ in range(40):
        bus.callbacks[0](FakeSample(_key("", topics.JOINT_STATES), js.encode()))
    sent = time.monotonic()
    worker.join(10)
    try:
        assert not worker.is_alive(), "the recorder went on after it could not write"
        assert bus.withdrawn_at is not None and bus.withdrawn_at - sent < 1.0, "its node token stayed"
        assert exits and exits[0].code == shell.service.EXIT_ERROR
        diag = bus.publishers[topics.DIAGNOSTICS.key].sent[-1].status[0]
        assert diag.level == messages.DiagnosticStatus.ERROR and "No space left on device" in diag.message, diag
    finally:
        stop.set()
        worker.join(10)


def test_a_recorder_short_of_disk_warns_then_stops_cleanly(tmp_path: Path, monkeypatch) -> None:
    """Free space falling: a warning on diagnostics below 4 x recorder.min_free_bytes, then, below it,
    the file finished whole while there is room for its summary, the node token taken back and an
    exit with an error."""
    cfg = Config()
    cfg.source = "[run]\nname = 'low'\n"
    cfg.recorder.min_free_bytes = 100 << 20
    out = tmp_path / "low.mcap"
    cfg.args = Namespace(output=str(out))  # type: ignore[attr-defined]
    free = [1 << 40]
    monkeypatch.setattr(shell, "free_bytes", lambda _d: free[0])
    bus, stop = FakeBus(), threading.Event()
    worker, exits = start_recorder(cfg, bus, stop)
    js = messages.JointState(messages.Header(messages.Time(1, 500)), ["a"], np.ones(1), np.zeros(1), np.zeros(1))
    for _ in range(30):
        bus.callbacks[0](FakeSample(_key("", topics.JOINT_STATES), js.encode()))
    free[0] = 300 << 20   # under 4 x 100 MB: a warning, still recording
    diags = bus.publishers[topics.DIAGNOSTICS.key].sent
    deadline = time.monotonic() + 10
    while not any(d.status[0].level == messages.DiagnosticStatus.WARN for d in diags) and time.monotonic() < deadline:
        time.sleep(0.05)
    warn = next(d.status[0] for d in diags if d.status[0].level == messages.DiagnosticStatus.WARN)
    assert warn.message.startswith("disk nearly full: 315 MB free; the recording stops at 105 MB"), warn.message
    assert bus.withdrawn_at is None and worker.is_alive()
    free[0] = 90 << 20
    worker.join(10)
    try:
        assert not worker.is_alive() and exits and exits[0].code == shell.service.EXIT_ERROR
        assert bus.withdrawn_at is not None, "still in the graph with no room to record"
        last = diags[-1].status[0]
        assert last.level == messages.DiagnosticStatus.ERROR, last
        assert last.message.startswith("stopped: only 94 MB free"), last
        with out.open("rb") as f:   # finished whole: a summary, every message in it
            reader = make_reader(f)
            assert reader.get_summary().statistics.message_count >= 30
    finally:
        stop.set()
        worker.join(10)


def test_a_recorder_started_short_of_disk_writes_no_file(tmp_path: Path, monkeypatch,
                                                         caplog: pytest.LogCaptureFixture) -> None:
    """Restarted onto a full disk, the recorder refuses at once, naming the free space, and leaves
    no near-empty file behind for each try (the launcher retries it ever later)."""
    cfg = Config()
    cfg.source = "[run]\nname = 'full'\n"
    cfg.recorder.min_free_bytes = 100 << 20
    out = tmp_path / "new" / "full.mcap"
    cfg.args = Namespace(output=str(out))  # type: ignore[attr-defined]
    seen: list[Path] = []
    monkeypatch.setattr(shell, "free_bytes", lambda d: seen.append(d) or 20 << 20)
    bus = FakeBus()
    with pytest.raises(SystemExit) as exc:
        shell.run(cfg, bus, threading.Event())
    assert exc.value.code == shell.service.EXIT_ERROR
    assert seen == [tmp_path]   # the nearest directory that exists: its own is not made
    assert not out.parent.exists() and bus.announced_after is None
    assert f"cannot record to {out}: only 21 MB free (recorder.min_free_bytes 105 MB)" in caplog.text


def test_shell_records_until_stopped(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cfg = Config()
    cfg.source = "[run]\nname = 'shell'\n"
    cfg.args = Namespace(output=str(tmp_path / "out" / "shell.mcap"))  # type: ignore[attr-defined]
    bus, stop = FakeBus(), threading.Event()
    caplog.set_level(logging.INFO, logger="mason.recorder")
    worker = threading.Thread(target=shell.run, args=(cfg, bus, stop))
    worker.start()
    deadline = time.monotonic() + 10
    while not bus.callbacks and time.monotonic() < deadline:
        time.sleep(0.01)
    js = messages.JointState(messages.Header(messages.Time(1, 500)), ["a"], np.ones(1), np.zeros(1), np.zeros(1))
    for _ in range(100):
        bus.callbacks[0](FakeSample(_key("", topics.JOINT_STATES), js.encode()))
    bus.callbacks[0](FakeSample("mason/sim/joint_states", js.encode()))   # not a ROS 2 key: not recorded
    bus.callbacks[0](FakeSample(_key("", topics.CLOCK), messages.Clock(messages.Time(1, 0)).encode()))
    # another ROS 2 node's topics: a type the recorder has the definition of, one it has not, a hidden one
    string_hash = rosidl.LIBRARY.type_hash("std_msgs/msg/String")
    for text in ("hello", "from", "ros"):
        bus.callbacks[0](FakeSample(rmw.data_key(0, "/chatter", "std_msgs/msg/String", string_hash),
                                    messages.String(text).encode()))
    for _ in range(2):
        bus.callbacks[0](FakeSample(rmw.data_key(0, "/imu", "sensor_msgs/msg/Imu", "RIHS01_" + "ab" * 32),
                                    b"\0\1\0\0"))
    bus.callbacks[0](FakeSample(rmw.data_key(0, "/arm/_action/status", "action_msgs/msg/GoalStatusArray",
                                             rosidl.LIBRARY.type_hash("action_msgs/msg/GoalStatusArray")), b"\0\1\0\0"))
    for name, alive in (("sim", True), ("recorder", True), ("sim", False)):
        bus.watchers[0](name, alive)   # the recorder's own token is not news
    stop.set()
    worker.join(10)
    assert not worker.is_alive()
    assert bus.subscribed == ["**"]   # Bus.subscribe_raw puts the domain and namespace in front
    assert bus.announced_after == ["**"], "the recorder announces itself only once it listens"
    assert set(bus.declared) == set(shell.READS), "the ROS graph shows it subscribed to every topic it records"

    path = tmp_path / "out" / "shell.mcap"
    assert f"recording to {path}" in caplog.text
    assert f"wrote 106 messages on 4 topics to {path}" in caplog.text
    _, _, msgs, attachments, metadata = read_back(path.read_bytes())
    assert len(msgs) == 106
    assert {c.topic for _, c, _ in msgs} == {"/joint_states", "/clock", "/recorder/peers", "/chatter"}
    chatter = [(s.name, m.data) for s, c, m in msgs if c.topic == "/chatter"]
    assert chatter == [("std_msgs/msg/String", messages.String(t).encode()) for t in ("hello", "from", "ros")]
    assert bus.graph_subscriptions == [("chatter", "std_msgs/msg/String")]
    skipped = {m.name: m.metadata for m in metadata}["mason.skipped"]
    assert skipped["/imu"].startswith("2 messages: no definition of sensor_msgs/msg/Imu"), skipped
    assert skipped["/arm/_action/status"].startswith("1 messages: a hidden topic"), skipped
    peers = [peer_events(m.data) for _, c, m in msgs if c.topic == PEERS_TOPIC]
    assert peers == [[("sim", True)], [("sim", False)]]
    assert {a.name: a.media_type for a in attachments} == {
        "robot.urdf": "application/xml", "launch.toml": "application/toml"}
    assert next(a.data for a in attachments if a.name == "launch.toml") == cfg.source.encode()
    meta = {m.name: m.metadata for m in metadata}["mason"]
    assert meta["seed"] == "0" and meta["time_mode"] == "lockstep" and meta["python"]
    assert meta["project_version"] != "unknown" and "version.mcap" in meta and "host" in meta


def test_default_output_path() -> None:
    cfg = Config()
    cfg.run.name = "demo"
    p = shell.output_path(cfg, None)
    assert p.parent == cfg.recorder.path and p.name.startswith("demo-") and p.suffix == ".mcap"
    assert len(p.stem) == len("demo-20250101-120000")
    assert shell.output_path(cfg, "x/y.mcap") == Path("x/y.mcap")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _key(ns: str, topic: topics.Topic, name: str = "") -> str:
    """The data key of a topic (or of another name with the topic's type) in namespace /ns."""
    return rmw.data_key(0, f"/{ns}/{name or topic.key}".replace("//", "/"), topic.type_name, topic.type_hash)


def _recorder_config(tmp_path: Path, port: int, prefix: str, extra: str = "") -> Path:
    cfg_path = tmp_path / "launch.toml"
    cfg_path.write_text(f"""[run]\nname = "zen"\n[bus]\nnamespace = "/{prefix}"\nconnect = []\n"""
                        f"""listen = ["tcp/127.0.0.1:{port}"]\n[recorder]\ndirectory = "{tmp_path}"\n{extra}""")
    return cfg_path


def _client(port: int):
    import zenoh
    zc = zenoh.Config()
    zc.insert_json5("mode", '"client"')
    zc.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
    zc.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(zc)


def _start_recorder(cfg_path: Path, out: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "services.recorder", "--config", str(cfg_path), "--output", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    head = read_until(proc.stderr, "recording to")
    assert f"recording to {out}" in head, head
    return proc


def _wait_written(session: Any, prefix: str, key: str, n: int, timeout_s: float = 15.0, *,
                  key_value: str = "", each: Any = None) -> None:
    """Until the recorder's own diagnostics say it wrote n messages on key (or, with `key_value`,
    until that value reaches n), calling `each` every 0.25 s meanwhile."""
    seen: list[int] = [0]
    name = key_value or f"written {key}"

    def on_diag(sample: Any) -> None:
        for st in messages.DiagnosticArray.decode(sample.payload.to_bytes()).status:
            if st.name == "recorder":
                seen[0] = max(seen[0], int({kv.key: kv.value for kv in st.values}.get(name, 0)))

    sub = session.declare_subscriber(_key(prefix, topics.DIAGNOSTICS), on_diag)
    deadline = time.monotonic() + timeout_s
    next_each = 0.0
    while seen[0] < n:
        assert time.monotonic() < deadline, f"the recorder's {name!r} reached {seen[0]}, not {n}"
        if each is not None and time.monotonic() > next_each:
            each()
            next_each = time.monotonic() + 0.25
        time.sleep(0.02)
    sub.undeclare()


def _wait_matched(pub: Any) -> None:
    deadline = time.monotonic() + 10
    while not pub.matching_status.matching:   # until the recorder's subscription has reached us
        assert time.monotonic() < deadline, "the recorder's subscription never arrived"
        time.sleep(0.02)


@pytest.mark.processes
def test_service_on_zenoh_stops_on_sigterm(tmp_path: Path) -> None:
    port, prefix = _free_port(), f"rectest{os.getpid()}"
    out = tmp_path / "zen.mcap"
    proc = _start_recorder(_recorder_config(tmp_path, port, prefix), out)
    try:
        with _client(port) as session:
            pub = session.declare_publisher(_key(prefix, topics.CLOCK))
            _wait_matched(pub)
            for i in range(20):
                pub.put(messages.Clock(messages.Time(i, 0)).encode())
            _wait_written(session, prefix, "clock", 20)
        rest = stop_cleanly(proc, signal.SIGTERM)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert re.search(rf"wrote \d+ messages on \d+ topics to {re.escape(str(out))}", rest), rest
    _, _, msgs, _, _ = read_back(out.read_bytes())
    clock = [m for _, c, m in msgs if c.topic == "/clock"]
    assert [messages.stamp_ns_of(m.data) for m in clock] == [i * 1_000_000_000 for i in range(20)]
    assert all(m.publish_time == m.log_time for m in clock), "no attachment: no send time, the receipt stands in"
    assert [m.sequence for m in clock] == list(range(20)), "no attachment: the recorder counts per topic"


@pytest.mark.processes
def test_live_gaps_are_detected_written_and_shown(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A publisher whose sequence numbers jump (messages deliberately never sent) and a shared.bus
    publisher (numbered by the bus) on one session: the jump is written and shown, the rest is clean."""
    from shared.bus import Publisher
    from tools import mcapinfo
    port, prefix = _free_port(), f"recgap{os.getpid()}"
    out = tmp_path / "gaps.mcap"
    proc = _start_recorder(_recorder_config(tmp_path, port, prefix), out)
    sent = [*range(10), *range(15, 20), *range(40, 42)]   # 5 then 20 messages "lost"
    try:
        with _client(port) as session:
            raw = session.declare_publisher(_key(prefix, topics.CLOCK))
            numbered = Publisher(session, _key(prefix, topics.CONTROLLER_STATUS), topics.CONTROLLER_STATUS)
            _wait_matched(raw)
            gid = bytes(range(16))
            for sn in sent:   # rmw_zenoh's attachment, as a ROS 2 publisher writes it
                raw.put(messages.Clock(messages.Time(sn, 0)).encode(),
                        attachment=rmw.attachment(sn, time.time_ns(), gid))
            for i in range(30):
                numbered.put(messages.TrajectoryStatus(messages.Header(messages.Time(i, 0))))
            _wait_written(session, prefix, "controller/status", 30)
            raw_id = gid.hex()
        rest = stop_cleanly(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "5 message(s) missed on /clock" in rest and "2 gap(s) in the sequence numbers, 25 message(s)" in rest
    _, _, msgs, _, _ = read_back(out.read_bytes())
    assert [m.sequence for _, c, m in msgs if c.topic == "/clock"] == sent   # the publisher's own numbers
    assert [m.sequence for _, c, m in msgs if c.topic == "/controller/status"] == list(range(1, 31))
    info = summarize(out)
    assert [(g["topic"], g["publisher"], g["expected_sn"], g["received_sn"], g["missed"]) for g in info["gaps"]] == [
        ("/clock", raw_id, 10, 15, 5), ("/clock", raw_id, 20, 40, 20)]
    assert info["topics"]["/clock"]["missed"] == 25 and info["topics"]["/controller/status"]["gaps"] == 0
    assert mcapinfo.main([str(out)]) == 0
    text = capsys.readouterr().out
    assert "gaps (25 messages missed)" in text and "25 in 2 gap(s)" in text and "5 missed" in text


@pytest.mark.processes
def test_one_clock_for_every_topic_sim_time_in_the_headers(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """mason's publishers on the bus, a stamped topic (joint states, sim time at half the wall
    clock's pace) and /sim/bricks (TFMessage: empty ones have no stamp): every message's publish
    and log times are the system clock's, sent then received; `mason info` gives the header stamps'
    span as sim time and the receipts' as wall time, and play paces the bricks on the run's time."""
    from shared.bus import Publisher
    from tools import mcapinfo, play
    port, prefix = _free_port(), f"recclk{os.getpid()}"
    out = tmp_path / "clock.mcap"
    proc = _start_recorder(_recorder_config(tmp_path, port, prefix), out)
    n, step_ns = 20, 10_000_000
    try:
        with _client(port) as session:
            js = Publisher(session, _key(prefix, topics.JOINT_STATES), topics.JOINT_STATES)
            bricks = Publisher(session, _key(prefix, topics.BRICKS), topics.BRICKS)
            from tests.waits import wait_until
            wait_until(lambda: js.matched() and bricks.matched(), 10, "the recorder's subscriptions")
            t_start = time.time_ns()
            for k in range(n):
                stamp = messages.Time.from_ns(k * step_ns)
                js.put(messages.JointState(messages.Header(stamp)))
                if k % 5 == 2:   # the first two empty, as before any brick is in play
                    tf = [messages.TransformStamped(messages.Header(stamp, "world"), "brick_0")] if k > 10 else []
                    bricks.put(messages.TFMessage(tf))
                time.sleep(2 * step_ns * 1e-9)   # paced on purpose: sim time at half the wall clock's pace
            _wait_written(session, prefix, "sim/bricks", 4)
            _wait_written(session, prefix, "joint_states", n)
        rest = stop_cleanly(proc)
        t_end = time.time_ns()
    finally:
        if proc.poll() is None:
            proc.kill()
    _, _, msgs, _, _ = read_back(out.read_bytes())
    assert {c.topic for _, c, _ in msgs} >= {"/joint_states", "/sim/bricks", "/diagnostics"}, rest
    for _, c, m in msgs:   # one clock: the system's, each message sent before it was received
        assert t_start - 5 * 10**9 < m.publish_time <= m.log_time + 50_000_000 and m.log_time < t_end, c.topic
        assert m.log_time - m.publish_time < 5 * 10**9, c.topic
    info = summarize(out)
    # the recorder's own stamps lie within
    assert (info["first_stamp_ns"], info["last_stamp_ns"]) == (0, (n - 1) * step_ns)
    assert info["sim_duration_s"] == pytest.approx((n - 1) * step_ns * 1e-9)
    assert 2 * (n - 1) * step_ns * 1e-9 * 0.9 < info["wall_duration_s"] < (t_end - t_start) * 1e-9
    j, b = info["topics"]["/joint_states"], info["topics"]["/sim/bricks"]
    assert (j["rate_clock"], j["stamped"]) == ("sim", n) and j["rate_hz"] == pytest.approx(1e9 / step_ns)
    assert (b["rate_clock"], b["stamped"], b["count"]) == ("wall", 2, 4)   # two empty ones: per wall second
    assert (b["first_stamp_ns"], b["last_stamp_ns"]) == (12 * step_ns, 17 * step_ns)
    assert 1e9 / (2 * step_ns) / 5 * 0.5 < b["rate_hz"] < 1e9 / (2 * step_ns) / 5 * 1.2   # one in 5 wall steps
    assert mcapinfo.main([str(out)]) == 0
    text = capsys.readouterr().out
    assert f"messages  {info['message_count']} over {(n - 1) * step_ns * 1e-9:.3f} s of sim time" in text
    # played on the run's time: each brick goes out at its iteration's sim time, the empty ones too
    clock, sent = [0.0], []

    def sleep(s: float) -> None:
        clock[0] += s

    play.play(out, ["joint_states", "sim/bricks"], lambda k, d: sent.append((k, clock[0])), sleep=sleep,
              now=lambda: clock[0])
    at = [t for k, t in sent if k == "sim/bricks"]
    assert len(at) == 4 and clock[0] == pytest.approx((n - 1) * step_ns * 1e-9, abs=0.005)
    for t, k in zip(at, (2, 7, 12, 17), strict=True):
        assert t == pytest.approx(k * step_ns * 1e-9, abs=0.03)


@pytest.mark.processes
def test_peers_joining_and_leaving_are_written(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A service's liveliness token comes and goes: the recording says so on /recorder/peers, and
    `mason info` lists it."""
    from tools import mcapinfo
    port, prefix = _free_port(), f"recpeer{os.getpid()}"
    out = tmp_path / "peers.mcap"
    proc = _start_recorder(_recorder_config(tmp_path, port, prefix), out)
    try:
        with _client(port) as session:
            probe = rmw.Entity(0, "0123abcd", 0, 0, rmw.NODE, f"/{prefix}", "probe")
            token = session.liveliness().declare_token(probe.token())
            _wait_written(session, prefix, "recorder/peers", 1)
            token.undeclare()
            _wait_written(session, prefix, "recorder/peers", 2)
        stop_cleanly(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    info = summarize(out)
    assert [(e["service"], e["alive"]) for e in info["peers"]] == [("probe", True), ("probe", False)]
    assert info["topics"]["/recorder/peers"]["type"] == "diagnostic_msgs/msg/DiagnosticArray"
    assert mcapinfo.main([str(out)]) == 0
    text = capsys.readouterr().out
    assert re.search(r"peers \(services joining and leaving the bus\)\n"
                     r" +[\d.]+ s  probe +joined.*\n +[\d.]+ s  probe +LEFT", text), text


@pytest.mark.processes
@pytest.mark.parametrize("block_timeout_s, lossless", [(30.0, True), (1.0, False)])
def test_a_stalled_recorder_loses_nothing_within_the_block_timeout(tmp_path: Path, block_timeout_s: float,
                                                                     lossless: bool) -> None:
    """The recorder is stopped (SIGSTOP) for 7 s, longer than zenoh's own 5 s, while a shared.bus
    publisher sends 24 MB: within bus.block_timeout_s the put waits and every message arrives; past
    it the link is cut, and what was lost shows as a gap once the publisher is heard again."""
    import zenoh

    from shared.bus import Publisher, zenoh_config
    from shared.config import BusConfig
    port, prefix = _free_port(), f"recstall{os.getpid()}"
    out = tmp_path / "stall.mcap"
    proc = _start_recorder(_recorder_config(tmp_path, port, prefix), out)
    n, blob = 1500, os.urandom(16_384)
    bus_cfg = BusConfig(mode="client", connect=[f"tcp/127.0.0.1:{port}"], block_timeout_s=block_timeout_s)
    try:
        with zenoh.open(zenoh_config(bus_cfg)) as session:
            pub = Publisher(session, _key(prefix, topics.CONTROLLER_STATUS, "test/bulk"), topics.CONTROLLER_STATUS)
            _wait_matched(pub._pub)
            proc.send_signal(signal.SIGSTOP)
            putter = threading.Thread(target=lambda: [pub.put_bytes(blob) for _ in range(n)], daemon=True)
            t0 = time.monotonic()
            putter.start()
            time.sleep(7.0)   # deliberately: the recorder stays stopped this long, the stall the put must survive
            blocked_s = time.monotonic() - t0 if putter.is_alive() else None
            proc.send_signal(signal.SIGCONT)
            putter.join(60)
            assert not putter.is_alive(), "the put never came back after the recorder resumed"
            if lossless:
                pub.put_bytes(b"last")
                _wait_written(session, prefix, "test/bulk", n + 1, 60)
            else:   # the client reconnects on its own: "last" until the recorder hears it and sees the gap
                _wait_written(session, prefix, "test/bulk", 1, 60, key_value="gaps",
                              each=lambda: pub.put_bytes(b"last"))
        rest = stop_cleanly(proc, timeout_s=30.0)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)
            proc.kill()
    _, _, msgs, _, _ = read_back(out.read_bytes())
    got = [m for _, c, m in msgs if c.topic == "/test/bulk"]
    if lossless:
        assert blocked_s is not None, "the put never blocked: the flood did not fill the link"
        assert len(got) == n + 1 and [m.sequence for m in got] == list(range(1, n + 2)), len(got)
        assert "gap" not in rest, rest
    else:
        # (what the cut link had already handed to the kernel still arrives, around "last")
        assert len(got) < n + 1 and b"last" in [m.data for m in got], len(got)
        assert re.search(r"\d+ message\(s\) missed on /test/bulk", rest), rest


# --- gap detection, pure ------------------------------------------------------------------------

def test_gap_detector_finds_every_seeded_drop() -> None:
    rng = np.random.default_rng(11)
    det = GapDetector()
    expected: list[tuple[str, str, int, int]] = []
    for trial in range(40):
        pub, topic = f"zid{trial % 5}/{trial}", f"/t{trial % 3}"
        sn, last = int(rng.integers(0, 1000)), None   # first heard mid-stream: a baseline, not a gap
        for _ in range(int(rng.integers(20, 200))):
            if last is not None and sn != last + 1:
                expected.append((topic, pub, last + 1, sn))
            det.check(topic, pub, sn, 0, 0)
            last = sn
            sn += 1 + (int(rng.integers(1, 30)) if rng.random() < 0.05 else 0)
    got = [(g.topic, g.publisher, g.expected_sn, g.received_sn) for g in det.gaps]
    assert got == expected, \
        f"first difference at {next(i for i, (a, b) in enumerate(zip(got, expected, strict=False)) if a != b)}"
    assert det.missed == sum(r - e for _, _, e, r in expected)


def test_gap_detector_wraps_and_tells_reordering_from_loss() -> None:
    det = GapDetector()
    top = (1 << 32) - 2
    for sn in (top, top + 1, 0, 1):          # u32 wrap-around: no gap
        det.check("/a", "p/1", sn & 0xFFFFFFFF, 0, 0)
    assert det.gaps == []
    det.check("/a", "p/1", 5, 0, 0)          # 2, 3, 4 lost
    late = det.check("/a", "p/1", 3, 0, 0)   # one of them arrives late
    det.check("/a", "p/1", 6, 0, 0)          # the stream goes on from 6: no new gap
    assert [(g.expected_sn, g.received_sn, g.missed, g.kind) for g in det.gaps] == [(2, 5, 3, "gap"),
                                                                                    (6, 3, 0, "out of order")]
    assert late is not None and "out-of-order" in late.describe()


def test_gap_records_round_trip_through_the_file() -> None:
    buf = io.BytesIO()
    rec = McapRecorder(buf)
    for sn in (0, 1, 2, 7, 8):
        rec.write(topics.CLOCK.key, messages.Clock(messages.Time(sn, 0)).encode(), 10**18 + sn, "pub/3", sn)
    rec.finish()
    _, _, msgs, _, _ = read_back(buf.getvalue())
    gaps = [(c, m) for _, c, m in msgs if c.topic == GAPS_TOPIC]
    assert len(gaps) == 1
    _, m = gaps[0]
    arr = messages.DiagnosticArray.decode(m.data)
    assert arr.status[0].level == messages.DiagnosticStatus.WARN and "4 message(s) missed" in arr.status[0].message
    assert Gap.from_message(arr, m.log_time) == [Gap("/clock", "pub/3", 3, 7, 10**18 + 7, 7 * 10**9)]
    # stamped as the message after the gap, so it lines up with the data in a replay; written by
    # the recorder itself, so sent when received
    assert arr.header.stamp.ns == 7 * 10**9 and m.publish_time == m.log_time == 10**18 + 7


# --- crash safety, pure --------------------------------------------------------------------------

def test_flush_puts_everything_in_the_file_for_streaming_readers() -> None:
    from mcap.exceptions import EndOfFile
    from mcap.stream_reader import StreamReader

    buf = io.BytesIO()
    rec = McapRecorder(buf, chunk_size_bytes=1 << 20)
    rec.attach("robot.urdf", "application/xml", b"<robot/>", 1)
    for i in range(100):
        rec.write(topics.CLOCK.key, messages.Clock(messages.Time(i, 0)).encode(), 10**18 + i)
    assert rec.buffered_messages == 100   # in the open chunk: a crash now would lose them

    def readable(data: bytes) -> int:
        n = 0
        try:
            for r in StreamReader(io.BytesIO(data), validate_crcs=True).records:
                n += type(r).__name__ == "Message"
        except EndOfFile:   # no footer: the stream simply ends
            pass
        return n

    assert readable(buf.getvalue()) == 0
    rec.flush()
    assert rec.buffered_messages == 0 and readable(buf.getvalue()) == 100
    rec.write(topics.CLOCK.key, messages.Clock(messages.Time(100, 0)).encode(), 10**18 + 100)
    assert readable(buf.getvalue()) == 100
    rec.finish()
    assert readable(buf.getvalue()) == 101


def test_writer_summary_and_chunks_check_out() -> None:
    """The summary CRC as the MCAP spec defines it, chunk CRCs, and message indexes that point at
    the messages (read back in log-time order across many small chunks)."""
    import struct
    import zlib

    from mcap.stream_reader import StreamReader
    buf = io.BytesIO()
    rec = McapRecorder(buf, chunk_size_bytes=4096)
    rng = np.random.default_rng(5)
    times = rng.permutation(3000) + 10**18   # receipt order is not time order
    for i, t in enumerate(times):
        rec.write(topics.CLOCK.key, messages.Clock(messages.Time(i, 0)).encode(), int(t))
    rec.finish()
    data = buf.getvalue()
    footer = data[-8 - 29:-8]
    opcode, _length, summary_start, offsets_start, crc = struct.unpack("<BQQQI", footer)
    assert opcode == 0x02 and offsets_start > summary_start
    assert crc == zlib.crc32(data[summary_start:len(data) - 8 - 4])
    records = StreamReader(io.BytesIO(data), validate_crcs=True).records
    assert sum(type(r).__name__ == "Message" for r in records) == 3000
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    assert len(reader.get_summary().chunk_indexes) > 10
    assert [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)] == sorted(int(t) for t in times)



def test_the_recordings_time_span_is_live_across_chunks() -> None:
    """The first and last receipt times, as the shell reads them while writing (first_log_ns, the
    bag metadata) and as the Statistics record keeps them: the extremes so far, in any receipt order
    and across chunk boundaries."""
    buf = io.BytesIO()
    rec = McapRecorder(buf, chunk_size_bytes=1024)
    assert rec.first_log_ns is None
    times = np.random.default_rng(7).permutation(500) * 1000 + 10**18
    for i, t in enumerate(times):
        rec.write(topics.CLOCK.key, messages.Clock(messages.Time(i, 0)).encode(), int(t))
        seen = times[:i + 1]
        bag = rec.bag_file()
        assert (rec.first_log_ns, bag.start_ns, bag.end_ns) == (seen.min(), seen.min(), seen.max()), i
    assert rec.buffered_messages < 500   # several chunks were written meanwhile
    rec.finish()
    stats = make_reader(io.BytesIO(buf.getvalue())).get_summary().statistics
    assert (stats.message_count, stats.message_start_time, stats.message_end_time) == (500, times.min(), times.max())


# --- metadata ROS 2 tools expect -----------------------------------------------------------------

def test_ros2_metadata_is_what_rosbag2_reads(recorded: Recorded) -> None:
    from ruamel.yaml import YAML
    data, _, rec = recorded
    header, summary, _, _, metadata = read_back(data)
    assert header.profile == "ros2"
    yaml = YAML(typ="safe")
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id]   # rosbag2 refuses a channel without a schema record
        if ch.message_encoding == "cdr":
            assert schema.encoding == "ros2msg" and re.fullmatch(r"\w+/msg/\w+", schema.name), schema.name
        qos = yaml.load(ch.metadata["offered_qos_profiles"])
        assert qos == [{"history": "keep_all", "depth": 0, "reliability": "reliable", "durability": "volatile",
                        "deadline": {"sec": 9223372036, "nsec": 854775807},
                        "lifespan": {"sec": 9223372036, "nsec": 854775807}, "liveliness": "automatic",
                        "liveliness_lease_duration": {"sec": 9223372036, "nsec": 854775807},
                        "avoid_ros_namespace_conventions": False}], ch.topic
    meta = {m.name: m.metadata for m in metadata}["rosbag2"]
    bag = yaml.load(meta["serialized_metadata"])
    assert bag["version"] == 9 and bag["storage_identifier"] == "mcap"
    assert bag["message_count"] == summary.statistics.message_count
    assert bag["starting_time"]["nanoseconds_since_epoch"] == summary.statistics.message_start_time
    assert bag["duration"]["nanoseconds"] == summary.statistics.message_end_time - summary.statistics.message_start_time
    by_topic = {c.topic: (summary.schemas[c.schema_id].name, c.message_encoding,
                          summary.statistics.channel_message_counts[cid]) for cid, c in summary.channels.items()}
    assert {t["topic_metadata"]["name"]: (t["topic_metadata"]["type"], t["topic_metadata"]["serialization_format"],
                                           t["message_count"]) for t in bag["topics_with_message_count"]} == by_topic
    for t in bag["topics_with_message_count"]:
        assert t["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "reliable"
        assert t["topic_metadata"]["type_description_hash"] == ""
    assert bag["files"] == [{"path": rec.file_name, "starting_time": bag["starting_time"], "duration": bag["duration"],
                             "message_count": bag["message_count"]}]
    assert bag["relative_file_paths"] == [rec.file_name] and bag["ros_distro"] == ""
    assert {"compression_format", "compression_mode", "custom_data"} <= set(bag)


def test_rosbags_opens_it_as_a_rosbag2_bag(recorded: Recorded, tmp_path: Path) -> None:
    """rosbags' rosbag2 reader (its own MCAP parser, QoS from the channel metadata) reads the file
    as a bag and every message deserialises with types built from the schemas in the file."""
    from rosbags.interfaces import QosReliability
    from rosbags.rosbag2 import Reader
    data, sent, _ = recorded
    path = tmp_path / "bag.mcap"
    path.write_bytes(data)
    store = get_typestore(Stores.EMPTY)
    with Reader(path) as bag:
        for conn in bag.connections:
            assert conn.ext.offered_qos_profiles[0].reliability == QosReliability.RELIABLE, conn.topic
            if conn.msgdef.data:
                store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        assert bag.message_count == sum(len(v) for v in sent.values()) + 1
        got: dict[str, list[Any]] = {}
        for conn, _t, raw in bag.messages():
            if conn.msgtype == RAW_SCHEMA:
                continue
            got.setdefault(conn.topic, []).append(plain(store.deserialize_cdr(raw, conn.msgtype)))
    for key, originals in sent.items():
        assert got[channel_topic(key)] == [plain(o) for o in originals], key


def test_an_old_backlog_is_written_in_whole_chunks() -> None:
    """A writer that fell behind (its backlog already older than the flush interval) must catch up in
    whole chunks, not end a chunk, flush and fsync after every message: that would make it slower
    exactly when it is behind."""
    rec = McapRecorder(io.BytesIO())
    inbox = shell.Inbox()
    old_ns = time.time_ns() - 1_000_000_000          # received 1 s ago, the interval is 0.5 s
    data = messages.JointState(messages.Header(messages.Time(1, 0)), ["a"], np.zeros(1)).encode()
    for _ in range(20_000):
        inbox.put((topics.JOINT_STATES.key, data, old_ns, None))
    inbox.close()
    syncs: list[int] = []
    stats = shell.ShellStats()
    shell.writer_loop(rec, inbox, [], 0.5, lambda: syncs.append(1), stats)
    assert rec.message_count == 20_000
    # a flush at most every margin (50 ms) while catching up, and one at the end
    assert stats.flushes <= 25, stats.flushes
    assert len(syncs) == stats.flushes


def test_a_full_inbox_holds_the_bus_back_and_loses_nothing() -> None:
    """A writer slower than the bus (a slow disk): the inbox never holds much more than its bound;
    puts wait for room (so the bus thread, and the publishers behind it, slow down) and every
    message is written, in order; the diagnostics say the queue filled."""
    inbox = shell.Inbox(max_bytes=2 << 20)
    blob = bytes(10_000)
    n = 1_000                                         # 10 MB through a 2 MiB inbox
    peak = [0]

    class SlowRecorder:
        def __init__(self) -> None:
            self.seen: list[int] = []

        def write(self, key: str, data: bytes, t_ns: int, publisher: Any, sn: Any, sent_ns: Any) -> None:
            peak[0] = max(peak[0], inbox.bytes)
            self.seen.append(t_ns)
            time.sleep(0.0002)                        # 50 MB/s: slower than the puts
            return None

        def flush(self) -> None:
            pass

    rec = SlowRecorder()
    writer = threading.Thread(target=shell.writer_loop, args=(rec, inbox, [], 0.5, lambda: None), daemon=True)
    writer.start()
    for k in range(n):
        inbox.put((topics.JOINT_STATES.key, blob, k, None))
    inbox.close()
    writer.join(30)
    assert not writer.is_alive() and rec.seen == list(range(n))
    assert inbox.full_waits > 0 and inbox.bytes == 0
    # the bound, plus what was queued before the writer gave room back (one step) and one message
    assert peak[0] <= (2 << 20) + shell.Inbox.GIVE_BACK_BYTES + len(blob), peak[0]
    inbox.put((topics.JOINT_STATES.key, blob, n, None))   # closed: nothing more gets in, nothing waits
    assert len(inbox) == 0
    diag = shell.diagnostics(McapRecorder(io.BytesIO()), inbox, shell.ShellStats(), [], Path("x.mcap"))
    values = {kv.key: kv.value for kv in diag.status[0].values}
    assert int(values["queue_full_waits"]) == inbox.full_waits and values["queue_bytes"] == "0"


def test_a_tf_message_is_on_the_clock_of_its_first_transform() -> None:
    """/tf and /sim/bricks carry their stamps inside: the first transform's is the message's sim
    time (a gap after it is placed there); an empty one has none. The MCAP times are the send and
    receipt times either way: one clock for every topic."""
    buf = io.BytesIO()
    rec = McapRecorder(buf, compression="none")
    stamp = messages.Time(12, 345)
    tf = messages.TFMessage([messages.TransformStamped(messages.Header(stamp, "world"), "brick_0")])
    rec.write(topics.BRICKS.key, tf.encode(), 10**18, "p/1", 1, 10**18 - 9)
    assert rec.last_stamp_ns == stamp.ns
    rec.write(topics.BRICKS.key, messages.TFMessage([]).encode(), 10**18 + 1, "p/1", 3, 10**18 - 8)
    rec.finish()
    _, _, msgs, _, _ = read_back(buf.getvalue())
    assert [(c.topic, m.publish_time, m.log_time) for _, c, m in msgs] == [
        ("/sim/bricks", 10**18 - 9, 10**18), ("/sim/bricks", 10**18 - 8, 10**18 + 1),
        (GAPS_TOPIC, 10**18 + 1, 10**18 + 1)]
    kind = schema_stamp_kind(msgs[0][0].name, msgs[0][0].encoding, msgs[0][0].data)
    assert [message_stamp_ns(kind, m.data) for _, _, m in msgs[:2]] == [stamp.ns, None]
    # the gap after the empty one is placed at the latest sim time the recorder had seen
    assert messages.DiagnosticArray.decode(msgs[2][2].data).header.stamp.ns == stamp.ns


def test_a_goodbye_makes_a_leave_a_stop() -> None:
    from services.recorder.core import goodbye_of
    from shared.recording.format import peer_event
    bye = messages.DiagnosticArray(status=[messages.DiagnosticStatus(
        messages.DiagnosticStatus.OK, "planner/lifecycle", "stopping", "planner",
        [messages.KeyValue("stopping", "true")])]).encode()
    plain = messages.DiagnosticArray(status=[messages.DiagnosticStatus(
        messages.DiagnosticStatus.OK, "planner", "stopping soon", "", [])]).encode()
    assert goodbye_of(bye) == "planner" and goodbye_of(plain) is None and goodbye_of(b"stopping\x00garbage") is None
    crash = messages.DiagnosticArray.decode(peer_event("sim", False, 5, said_goodbye=False)).status[0]
    stop = messages.DiagnosticArray.decode(peer_event("sim", False, 5, said_goodbye=True)).status[0]
    assert crash.level == messages.DiagnosticStatus.ERROR and "without stopping" in crash.message
    assert stop.level == messages.DiagnosticStatus.OK and stop.message == "stopped and left the bus"
