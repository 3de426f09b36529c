"""Split recordings: parts by size or by duration, each a complete MCAP file, none losing or
repeating a message, gap detection across parts, and the tools reading the set as one run.

The pure SplitRecorder is checked with seeded messages into memory; then the recorder service
splits two live recordings on Zenoh (one by size, one by duration), whose parts pass `rerun mcap
check` and decode with rosbags, and which `mason info`, `mason replay` and `mason diff` take whole.
"""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import time
from argparse import Namespace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from rosbags.rosbag2 import Reader as BagReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from ruamel.yaml import YAML

from services.recorder import __main__ as shell
from services.recorder.split import SplitPolicy, SplitRecorder
from shared import config as config_mod
from shared import messages as m
from shared import rmw, topics
from shared.config import ROOT, ConfigError, RecorderConfig
from shared.recording.format import GAPS_TOPIC, Gap
from shared.recording.layout import MAGIC
from shared.recording.reader import BadInput
from shared.recording.split import BAG_METADATA_FILE, SPLIT_END_METADATA, SPLIT_METADATA, part_name, recording_files
from shared.recording.summary import summarize_recording
from tests.conftest import free_port, wait_until
from tests.waits import read_until, stop_cleanly
from tools import diff, mcapinfo
from tools.lib import rerun_log

RERUN = ROOT / ".venv" / "bin" / "rerun"
RERUN_ENV = {**os.environ, "CI": "1"}   # rerun's analytics stay off under CI
NAMES = ["a", "b", "c", "d", "e", "f"]
T0_NS = 1_700_000_000 * 10**9


class MemorySink:
    """split.PartSink into memory: the parts as bytes, and metadata.yaml as written last."""

    def __init__(self) -> None:
        self.files: dict[str, io.BytesIO] = {}
        self.closed: list[str] = []
        self.index = ""

    def open(self, name: str) -> io.BytesIO:
        assert name not in self.files, f"{name} opened twice"
        self.files[name] = io.BytesIO()
        return self.files[name]

    def close(self, stream: io.BytesIO) -> None:
        self.closed.append(next(n for n, s in self.files.items() if s is stream))

    def write_index(self, text: str) -> None:
        self.index = text


def joint_state(k: int, rng: np.random.Generator) -> bytes:
    q = rng.normal(size=len(NAMES))
    return m.JointState(m.Header(m.Time.from_ns(k * 1_000_000)), NAMES, q, q, q).encode()


def record(policy: SplitPolicy, n: int, *, skip_at: int | None = None, chunk_size_bytes: int = 8192,
           seed: int = 3) -> tuple[SplitRecorder, MemorySink]:
    """n joint states 1 ms apart from one numbered publisher (its sequence jumps by 7 at `skip_at`),
    a clock every 10th without a publisher's number, written through a SplitRecorder."""
    rng = np.random.default_rng(seed)
    sink = MemorySink()
    rec = SplitRecorder(sink, stem="run", policy=policy, recording_id="rid-1", chunk_size_bytes=chunk_size_bytes)
    rec.attach("robot.urdf", "application/xml", (ROOT / "shared/robots/phantomx_reactor.urdf").read_bytes(), T0_NS)
    rec.add_metadata("mason", {"seed": "3", "run_name": "run"})
    for k in range(n):
        sn = k + (7 if skip_at is not None and k >= skip_at else 0)
        rec.write(topics.JOINT_STATES.key, joint_state(k, rng), T0_NS + k * 1_000_000, "zid/1", sn)
        if k % 10 == 0:
            rec.write(topics.CLOCK.key, m.Clock(m.Time.from_ns(k * 1_000_000)).encode(), T0_NS + k * 1_000_000 + 1)
    rec.finish()
    return rec, sink


def read_part(data: bytes) -> dict[str, Any]:
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    summary = reader.get_summary()
    assert summary is not None and data[-8:] == MAGIC, "a complete file: summary and footer"
    return {"messages": [(c.topic, msg) for _, c, msg in reader.iter_messages(log_time_order=False)],
            "metadata": {r.name: dict(r.metadata) for r in reader.iter_metadata()},
            "attachments": {a.name: bytes(a.data) for a in reader.iter_attachments()},
            "summary": summary,
            "closing_offset": next(i.offset for i in summary.metadata_indexes if i.name == SPLIT_END_METADATA)}


def check_parts(sink: MemorySink, policy: SplitPolicy) -> list[dict[str, Any]]:
    """Every part complete and self-describing, linked to its neighbours; returns them parsed."""
    names = list(sink.files)
    assert names == [part_name("run", i) for i in range(len(names))] and sink.closed == names
    parts = [read_part(sink.files[n].getvalue()) for n in names]
    for i, p in enumerate(parts):
        split, end = p["metadata"][SPLIT_METADATA], p["metadata"][SPLIT_END_METADATA]
        assert split == {"recording_id": "rid-1", "stem": "run", "part": str(i),
                         "previous": names[i - 1] if i else "", "split_size_bytes": str(policy.size_bytes),
                         "split_duration_s": f"{policy.duration_s:g}"}
        last = i == len(parts) - 1
        assert end["next"] == ("" if last else names[i + 1]) and end["last"] == str(last).lower()
        assert end["part_count"] == str(i + 1) and (end["reason"] == "end") == last
        assert set(p["attachments"]) == {"robot.urdf"} and p["metadata"]["mason"] == {"seed": "3", "run_name": "run"}
        for topic, _ in p["messages"]:   # a schema and a channel for every message, in the part itself
            assert topic in {c.topic for c in p["summary"].channels.values()}
    return parts


def sequences(parts: list[dict[str, Any]], topic: str) -> list[int]:
    return [msg.sequence for p in parts for t, msg in p["messages"] if t == topic]


def test_split_by_size_keeps_every_message_once() -> None:
    policy = SplitPolicy(size_bytes=64 * 1024)
    rec, sink = record(policy, 3000)
    parts = check_parts(sink, policy)
    assert len(parts) >= 3, len(parts)
    for i, p in enumerate(parts):
        # the data before the closing records fits, and a part is only ended when the next message
        # would not have fitted: within one open chunk (counted uncompressed) of the limit
        assert p["closing_offset"] <= policy.size_bytes, (i, p["closing_offset"])
        if i < len(parts) - 1:
            assert p["closing_offset"] > policy.size_bytes - 8192 - 2048, (i, p["closing_offset"])
            assert p["metadata"][SPLIT_END_METADATA]["reason"] == "size"
    assert sequences(parts, "/joint_states") == list(range(3000))
    assert sequences(parts, "/clock") == list(range(300)), "unnumbered messages count on across parts"
    assert [msg.log_time for p in parts for t, msg in p["messages"] if t == "/joint_states"] == \
        [T0_NS + k * 1_000_000 for k in range(3000)]
    assert not any(t == GAPS_TOPIC for p in parts for t, _ in p["messages"]), "a split is not a gap"
    assert rec.message_count == 3300 and rec.counts == {"joint_states": 3000, "clock": 300}


def test_split_by_duration_and_a_gap_at_the_boundary() -> None:
    """1 s parts of receipt time; the publisher skips 7 numbers exactly where the third part starts."""
    policy = SplitPolicy(duration_s=1.0)
    rec, sink = record(policy, 3500, skip_at=2000)
    parts = check_parts(sink, policy)
    assert len(parts) == 4
    js = [[msg for t, msg in p["messages"] if t == "/joint_states"] for p in parts]
    assert [len(x) for x in js] == [1000, 1000, 1000, 500]
    for x in js:
        assert x[-1].log_time - x[0].log_time < 1_000_000_000
    assert [p["metadata"][SPLIT_END_METADATA]["reason"] for p in parts] == ["duration"] * 3 + ["end"]
    got = sequences(parts, "/joint_states")
    assert got == [*range(2000), *range(2007, 3507)]
    gaps = [(i, Gap.from_message(m.DiagnosticArray.decode(msg.data), msg.log_time))
            for i, p in enumerate(parts) for t, msg in p["messages"] if t == GAPS_TOPIC]
    assert len(gaps) == 1, gaps
    part_index, (gap,) = gaps[0]
    assert part_index == 2 and (gap.expected_sn, gap.received_sn, gap.missed) == (2000, 2007, 7)
    assert gap.stamp_ns == 2000 * 1_000_000 and len(rec.gaps.gaps) == 1   # the header stamp after it


def test_rosbag2_metadata_lists_the_parts_so_far() -> None:
    rec, sink = record(SplitPolicy(duration_s=1.0), 2500)
    yaml = YAML(typ="safe")
    names = list(sink.files)
    for i, name in enumerate(names):
        meta = read_part(sink.files[name].getvalue())["metadata"]["rosbag2"]
        bag = yaml.load(meta["serialized_metadata"])
        assert bag["relative_file_paths"] == names[:i + 1]   # what rosbag2's writer has when it closes file i
        counts = [f["message_count"] for f in bag["files"]]
        assert bag["message_count"] == sum(counts)
    index = yaml.load(sink.index)["rosbag2_bagfile_information"]
    assert index["relative_file_paths"] == names and index["message_count"] == rec.message_count == 2750
    by_topic = {t["topic_metadata"]["name"]: t["message_count"] for t in index["topics_with_message_count"]}
    assert by_topic == {"/joint_states": 2500, "/clock": 250}


def test_every_part_is_crash_safe_while_written() -> None:
    """After a split the part being written is flushed like the first one: a streaming reader reads
    every flushed message of it (what a kill -9 leaves), while the part before is complete."""
    rng = np.random.default_rng(9)
    sink = MemorySink()
    rec = SplitRecorder(sink, stem="run", policy=SplitPolicy(duration_s=1.0), recording_id="r")
    for k in range(1500):
        rec.write(topics.JOINT_STATES.key, joint_state(k, rng), T0_NS + k * 1_000_000)
    rec.flush()
    first, second = sink.files.values()
    assert read_part(first.getvalue())["summary"].statistics.message_count == 1000
    streamed = []
    try:
        for r in StreamReader(io.BytesIO(second.getvalue()), validate_crcs=True).records:
            if isinstance(r, Message):
                streamed.append(r.sequence)
    except EndOfFile:   # no footer yet: the stream simply ends
        pass
    assert streamed == list(range(1000, 1500)) and rec.buffered_messages == 0


def test_a_crash_leaves_finished_parts_and_a_recoverable_last_one(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """The recorder dies while writing part 1: part 0 is complete, part 1 ends after its last
    flushed chunk; `mason recover DIR` finishes it, and the directory then reads (and plays) as the
    run up to the crash, the recovered part standing in for the unfinished one."""
    from tools import play, recover
    rng = np.random.default_rng(5)
    sink = MemorySink()
    rec = SplitRecorder(sink, stem="run", policy=SplitPolicy(duration_s=1.0), recording_id="crash")
    for k in range(1600):
        rec.write(topics.JOINT_STATES.key, joint_state(k, rng), T0_NS + k * 1_000_000, "zid/1", k)
    rec.flush()
    for k in range(1600, 1700):   # not flushed: lost with the process
        rec.write(topics.JOINT_STATES.key, joint_state(k, rng), T0_NS + k * 1_000_000, "zid/1", k)
    directory = tmp_path / "run"
    first, second = _write_parts(directory, sink)   # what the disk holds after a kill -9
    with pytest.raises(BadInput, match=r"truncated MCAP file .* `mason recover"):
        recording_files([directory])
    assert play.main([str(directory)]) == 2 and "mason recover" in capsys.readouterr().err
    assert recover.main([str(directory)]) == 0
    out = capsys.readouterr().out
    assert f"recovered 600 messages on 1 topics from {second} into {directory / 'run_001.recovered.mcap'}" in out
    assert "recovered 1 part(s); 1 part(s) were complete already" in out
    assert recover.main([str(directory)]) == 0 and "nothing to recover" in capsys.readouterr().out
    assert recover.main([str(directory), "-o", str(tmp_path / "x.mcap")]) == 2
    assert "-o takes a single file" in capsys.readouterr().err
    files = recording_files([directory])
    assert files.paths == [first, directory / "run_001.recovered.mcap"] and files.whole
    sent: list[int] = []
    played = play.play(files, play.recorded_keys(files),
                       lambda k, d: sent.append(m.JointState.decode(d).header.stamp.ns), rate=0)
    assert played.counts == {"joint_states": 1600} and sent == [k * 1_000_000 for k in range(1600)]
    info = summarize_recording(files)
    assert info["topics"]["/joint_states"]["count"] == 1600 and info["gaps"] == []
    assert "up to where the recorder stopped: part 1 was never closed" in mcapinfo.format_summary(info)


@pytest.mark.parametrize(("field", "value", "message"), [
    ("split_size_bytes", 1000, "recorder.split_size_bytes must be 0 (never split) or at least 65536 bytes"),
    ("split_size_bytes", -1, "recorder.split_size_bytes must be 0"),
    ("split_duration_s", 0.5, "recorder.split_duration_s must be 0 (never split) or at least 1 s, not 0.5"),
    ("split_duration_s", -2.0, "recorder.split_duration_s must be 0"),
])
def test_split_settings_are_checked(tmp_path: Path, field: str, value: float, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(f"[recorder]\n{field} = {value}\n")
    with pytest.raises(ConfigError) as err:
        config_mod.load(path)
    assert str(path) in str(err.value) and message in str(err.value)


def test_split_flags_override_and_are_checked() -> None:
    cfg = config_mod.Config(recorder=RecorderConfig(split_duration_s=5.0))
    assert shell.split_policy(cfg, Namespace(split_size=None, split_duration=None)) == SplitPolicy(0, 5.0)
    assert shell.split_policy(cfg, Namespace(split_size=1 << 20, split_duration=0.0)) == SplitPolicy(1 << 20, 0.0)
    with pytest.raises(ConfigError, match=r"--split-size/--split-duration: recorder.split_size_bytes must be 0"):
        shell.split_policy(cfg, Namespace(split_size=10, split_duration=None))
    big_chunks = config_mod.Config(recorder=RecorderConfig(chunk_size_bytes=1 << 20))
    with pytest.raises(ConfigError,
                       match=r"split_size_bytes 100000 is smaller than recorder\.chunk_size_bytes 1048576"):
        shell.split_policy(big_chunks, Namespace(split_size=100_000, split_duration=None))


def _write_parts(directory: Path, sink: MemorySink) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    out = []
    for name, buf in sink.files.items():
        (directory / name).write_bytes(buf.getvalue())
        out.append(directory / name)
    return out


def test_recording_files_takes_one_split_recording_and_says_what_else_to_pass(tmp_path: Path) -> None:
    _, sink = record(SplitPolicy(duration_s=1.0), 3500)
    parts = _write_parts(tmp_path / "run", sink)
    whole = recording_files([tmp_path / "run"])
    assert whole.paths == parts and whole.name == "run" and whole.split
    some = recording_files([parts[2], parts[1]])   # any order, a contiguous run of parts
    assert some.paths == parts[1:3] and some.label.endswith("and 1 more part(s)")
    assert recording_files([parts[0]]).paths == [parts[0]]   # one part alone: a plain file

    with pytest.raises(BadInput, match=r"part\(s\) \[1\] of split recording rid-1 are missing"):
        recording_files([parts[0], parts[2]])
    other = tmp_path / "other.mcap"
    other.write_bytes(read_back_single())
    with pytest.raises(BadInput, match="not a part of a split recording; several files must be parts"):
        recording_files([parts[0], other])
    (tmp_path / "run" / "stray.mcap").write_bytes(other.read_bytes())
    with pytest.raises(BadInput, match=r"stray.mcap is not a part of a split recording.*pass .*stray.mcap"):
        recording_files([tmp_path / "run"])
    (tmp_path / "run" / "stray.mcap").unlink()
    _, sink2 = record(SplitPolicy(duration_s=1.0), 1500, seed=4)
    sink2.files = {"zz_" + k: v for k, v in sink2.files.items()}
    for name, buf in sink2.files.items():   # the same names would be refused by the recorder; here they differ
        data = buf.getvalue().replace(b"rid-1", b"rid-2")
        (tmp_path / "run" / name).write_bytes(data)
    with pytest.raises(BadInput, match="parts of 2 different split recordings"):
        recording_files([tmp_path / "run"])
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(BadInput, match=r"no \.mcap files in this directory"):
        recording_files([empty])


def test_a_split_wall_run_gives_the_wall_replay_every_brick(tmp_path: Path) -> None:
    """tools.replay_wall reads one file: for a split recording the replay hands it the bricks of
    every part, in order, gathered into one."""
    sink = MemorySink()
    rec = SplitRecorder(sink, stem="wall", policy=SplitPolicy(duration_s=1.0), recording_id="w")
    for k in range(250):   # 50 Hz for 5 s: five parts
        tf = m.TFMessage([m.TransformStamped(m.Header(m.Time.from_ns(k * 20_000_000), "world"), f"brick_{k % 3}")])
        rec.write(topics.BRICKS.key, tf.encode(), T0_NS + k * 20_000_000)
    rec.finish()
    files = recording_files([_write_parts(tmp_path / "wall", sink)[0].parent])
    assert len(files.paths) == 5
    merged = rerun_log._wall_source(files, tmp_path)
    with merged.open("rb") as f:
        got = [m.TFMessage.decode(msg.data).transforms[0].header.stamp.ns
               for _, _, msg in make_reader(f).iter_messages()]
    assert got == [k * 20_000_000 for k in range(250)]


def read_back_single() -> bytes:
    from services.recorder.core import McapRecorder
    buf = io.BytesIO()
    rec = McapRecorder(buf)
    rec.write(topics.CLOCK.key, m.Clock(m.Time(1, 0)).encode(), T0_NS)
    rec.finish()
    return buf.getvalue()


# --- live: the recorder service splits what it hears -------------------------------------------------

def _recorder_config(tmp_path: Path, port: int, prefix: str, extra: str) -> Path:
    cfg_path = tmp_path / "launch.toml"
    cfg_path.write_text(f"""[run]\nname = "split"\n[bus]\nnamespace = "/{prefix}"\nconnect = []\n"""
                        f"""listen = ["tcp/127.0.0.1:{port}"]\n[recorder]\ndirectory = "{tmp_path}"\n{extra}""")
    return cfg_path


def _key(ns: str, topic: Any) -> str:
    return rmw.data_key(0, f"/{ns}/{topic.key}", topic.type_name, topic.type_hash)


def _client(port: int) -> Any:
    import zenoh
    zc = zenoh.Config()
    zc.insert_json5("mode", '"client"')
    zc.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
    zc.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(zc)


def live_split(tmp_path: Path, extra_config: str, flags: list[str], n: int, period_s: float) -> tuple[Path, str]:
    """Run the recorder service, publish n numbered joint states (stamp k ms, position[0] = k) from a
    blocking shared.bus publisher, stop it with SIGINT; returns the recording's directory and the log."""
    from shared.bus import Publisher
    port, prefix = free_port(), f"split{os.getpid()}{len(flags)}"
    out = tmp_path / "live.mcap"
    cmd = [sys.executable, "-m", "services.recorder", "--config", str(_recorder_config(tmp_path, port, prefix,
                                                                                        extra_config)),
           "--output", str(out), *flags]
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        head = read_until(proc.stderr, "recording to")
        assert f"recording to {tmp_path / 'live'} " in head, head
        with _client(port) as session:
            pub = Publisher(session, _key(prefix, topics.JOINT_STATES), topics.JOINT_STATES)
            wait_until(pub.matched, 15, "the recorder's subscription")
            written = [0]

            def on_diag(sample: Any) -> None:
                for st in m.DiagnosticArray.decode(sample.payload.to_bytes()).status:
                    if st.name == "recorder":
                        kv = {v.key: v.value for v in st.values}
                        written[0] = max(written[0], int(kv.get("written joint_states", 0)))

            sub = session.declare_subscriber(_key(prefix, topics.DIAGNOSTICS), on_diag)
            rng = np.random.default_rng(n)
            t0 = time.monotonic()
            for k in range(n):
                q = np.array([float(k), 0, 0, 0, 0, 0])
                # random velocities and efforts: data that compresses like real measurements, not to nothing
                pub.put(m.JointState(m.Header(m.Time.from_ns(k * 1_000_000)), NAMES, q, rng.normal(size=6),
                                     rng.normal(size=6)))
                ahead_s = t0 + k * period_s - time.monotonic()
                if period_s and k % 20 == 19 and ahead_s > 0:   # paced in bursts: sleeps are coarse on a busy machine
                    time.sleep(ahead_s)
            wait_until(lambda: written[0] >= n, 30, f"the recorder to write {n} joint states")
            sub.undeclare()
        rest = stop_cleanly(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return tmp_path / "live", head + rest


def check_live(directory: Path, log_text: str, n: int) -> list[Path]:
    """What every live split recording must be; returns its parts."""
    parts = sorted(directory.glob("*.mcap"))
    assert [p.name for p in parts] == [part_name("live", i) for i in range(len(parts))] and len(parts) >= 3, parts
    wrote = re.search(rf"wrote (\d+) messages on \d+ topics to {re.escape(str(directory))} \({len(parts)} parts\)",
                      log_text)
    assert wrote, log_text[-2000:]
    store = get_typestore(Stores.EMPTY)
    got: list[int] = []
    seqs: list[int] = []
    total = 0
    for part in parts:
        check = subprocess.run([str(RERUN), "mcap", "check", str(part)], capture_output=True, text=True,
                               env=RERUN_ENV, timeout=60)
        assert check.returncode == 0, check.stdout + check.stderr
        with BagReader(part) as bag:   # an independent MCAP and CDR implementation, types from the file
            for conn in bag.connections:
                if conn.msgtype not in store.types:
                    store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
            for conn, _t, raw in bag.messages():
                # the recorder's own 1 Hz diagnostics come along; no /recorder/gaps: a split is not a gap
                assert conn.topic in ("/joint_states", "/diagnostics"), conn.topic
                msg = store.deserialize_cdr(raw, conn.msgtype)
                total += 1
                if conn.topic == "/joint_states":
                    got.append(int(msg.position[0]))
        with part.open("rb") as f:
            reader = make_reader(f, validate_crcs=True)
            seqs += [msg.sequence for _, c, msg in reader.iter_messages(log_time_order=False)
                     if c.topic == "/joint_states"]
            meta = {r.name: r.metadata for r in reader.iter_metadata()}
            assert {"mason", SPLIT_METADATA, SPLIT_END_METADATA, "rosbag2"} <= set(meta)
            assert {a.name for a in reader.iter_attachments()} == {"robot.urdf", "launch.toml"}
    assert got == list(range(n)), "every message once, in order, across the parts"
    assert seqs == list(range(1, n + 1)), \
        "the publisher's own numbers (rmw_zenoh counts from 1), none missing or repeated"
    assert int(wrote.group(1)) == total
    with BagReader(directory) as bag:   # the directory as a rosbag2 bag, through metadata.yaml
        assert bag.message_count == total and len(list(bag.messages())) == total
    assert (directory / BAG_METADATA_FILE).is_file()
    return parts


@pytest.mark.processes
def test_live_split_by_size_then_info_and_replay_take_the_set(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    n = 3000
    directory, log_text = live_split(tmp_path, "chunk_size_bytes = 16384\n", ["--split-size", "131072"], n, 0.0)
    parts = check_live(directory, log_text, n)
    for p in parts:
        with p.open("rb") as f:
            idx = {i.name: i.offset for i in make_reader(f).get_summary().metadata_indexes}
        assert idx[SPLIT_END_METADATA] <= 131072

    info = summarize_recording(recording_files([directory]))
    assert info["topics"]["/joint_states"]["count"] == n
    assert info["split"]["parts"] == len(parts) and info["split"]["complete"]
    assert info["topics"]["/joint_states"]["rate_hz"] > 0 and info["gaps"] == []
    assert mcapinfo.main([str(directory)]) == 0
    text = capsys.readouterr().out
    assert f"split     {len(parts)} part(s)" in text and parts[-1].name in text and "end" in text

    result = rerun_log.convert(directory)
    rrd = Path(result["rrd"])
    assert rrd == directory / "live.rrd" and result["messages"]["/joint_states"] == n
    assert result["parts"] == [str(p) for p in parts]
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True,
                            env=RERUN_ENV, timeout=120)
    assert verify.returncode == 0, verify.stderr
    rec = rerun_log.read_recording(directory)
    measured = rerun_log.per_joint(rec.rows["position/{}/measured"])["a"]
    np.testing.assert_array_equal(measured[1], np.arange(n, dtype=float))   # one run, in order, all of it

    assert diff.main([str(directory), str(directory)]) == 0
    assert "identical" in capsys.readouterr().out
    assert diff.main([str(parts[0]), str(parts[1])]) == 2
    err = capsys.readouterr().err
    assert "are parts 0 and 1 of one split recording" in err and str(directory) in err


@pytest.mark.processes
def test_live_split_by_duration(tmp_path: Path) -> None:
    n = 2600
    directory, log_text = live_split(tmp_path, "split_duration_s = 1.0\n", [], n, 0.001)
    parts = check_live(directory, log_text, n)
    for p in parts:
        with p.open("rb") as f:
            times = [msg.log_time for _, _, msg in make_reader(f).iter_messages(log_time_order=True)]
        assert times[-1] - times[0] < 1_000_000_000, p
    info = summarize_recording(recording_files(parts))
    assert info["topics"]["/joint_states"]["count"] == n and [Path(x["file"]) for x in info["parts"]] == parts
    assert [x["ended_by"] for x in info["parts"]] == ["duration"] * (len(parts) - 1) + ["end"]
