"""Crash safety: a recorder killed with -9 leaves a file streaming readers read up to its last flushed
chunk, and `mason recover` turns it into a complete file that keeps everything published until one
flush interval before the kill; plus recovery from seeded cuts and corruptions of a file."""

from __future__ import annotations

import io
import os
import re
import signal
import struct
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from services.recorder.core import McapRecorder
from shared import config as config_mod
from shared import messages as m
from shared import topics
from shared.bus import Bus, Publisher
from shared.recording import recover as recovery
from shared.recording.layout import MAGIC
from shared.recording.reader import BadInput, check_mcap
from shared.recording.summary import summarize
from shared.recording.writer import McapWriter
from tests.conftest import wait_until
from tools import mcapinfo, recover

RERUN = Path(__file__).resolve().parent.parent / ".venv" / "bin" / "rerun"
RERUN_ENV = {**os.environ, "CI": "1"}   # rerun's analytics stay off under CI


def joint_state(k: int) -> m.JointState:
    return m.JointState(m.Header(m.Time.from_ns(k * 1_000_000)), ["a", "b"], np.array([k, -k], float),
                        np.zeros(2), np.zeros(2))


def stream_messages(path: Path) -> tuple[list[m.JointState], str]:
    """What mcap's non-seeking reader gets from a file, and how its reading ended."""
    got: list[m.JointState] = []
    channels: dict[int, str] = {}
    try:
        with path.open("rb") as f:
            for r in StreamReader(f, validate_crcs=True).records:
                if isinstance(r, Channel):
                    channels[r.id] = r.topic
                elif isinstance(r, Message) and channels[r.channel_id] == "/joint_states":
                    got.append(m.JointState.decode(r.data))
    except (McapError, struct.error, zstandard.ZstdError) as exc:
        return got, f"{type(exc).__name__}: {exc}"
    return got, "footer"


@pytest.mark.processes
def test_kill_9_then_recover(make_config, services, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    flush_s = 0.5   # the default recorder.flush_interval_s
    cfg_path = make_config({"bus": {"await_services": []}})
    cfg = config_mod.load(cfg_path)
    assert cfg.recorder.flush_interval_s == flush_s
    services("router", cfg_path).wait_output("router listening")
    out = tmp_path / "killed.mcap"
    rec = services("recorder", cfg_path, "--output", str(out))
    rec.wait_output("recording to")
    sent_at: list[float] = []
    with Bus(cfg.bus, "test") as bus:
        wait_until(lambda: "recorder" in bus.alive_services(), 10, "the recorder's liveliness token")
        # blocking, unlike the sim's own joint-state publisher (which drops when congested): this
        # test is about what the recorder keeps of what it received, not about the bus
        pub = Publisher(bus.session, bus.key(topics.JOINT_STATES), topics.JOINT_STATES)
        wait_until(pub.matched, 10, "the recorder's subscription")
        t_end = time.monotonic() + 1.6
        k = 0
        while time.monotonic() < t_end:   # ~1 kHz, the sim's rate
            pub.put(joint_state(k))
            sent_at.append(time.monotonic())
            k += 1
            time.sleep(0.001)
        kill_t = time.monotonic()
        rec.proc.send_signal(signal.SIGKILL)
        rec.proc.wait()
    assert rec.proc.returncode == -signal.SIGKILL

    # the unfinished file: no footer, and the streaming reader reads it up to its last chunk
    data = out.read_bytes()
    assert data[:8] == MAGIC and data[-8:] != MAGIC
    streamed, ending = stream_messages(out)
    assert ending != "footer" and len(streamed) > 0, ending
    assert [int(js.position[0]) for js in streamed] == list(range(len(streamed)))
    assert mcapinfo.main([str(out)]) == 2
    assert "mason recover" in capsys.readouterr().err

    result = recovery.recover(out)
    assert result.output == out.with_name("killed.recovered.mcap") and not result.complete
    kept = result.messages["/joint_states"]
    assert kept == len(streamed), "recover keeps exactly what a streaming reader reads"
    due = sum(1 for t in sent_at if t <= kill_t - flush_s)   # published at least one interval before the kill
    assert kept >= due, f"kept {kept} of {k} published; {due} were published more than {flush_s} s before the kill"
    info = summarize(result.output)
    assert info["topics"]["/joint_states"]["count"] == kept and info["gaps"] == []
    assert {a["name"] for a in info["attachments"]} == {"robot.urdf", "launch.toml"}
    assert {"mason", "rosbag2", "mason.recovery"} <= set(info["metadata"])
    assert info["metadata"]["mason.recovery"]["kept_messages"] == str(sum(result.messages.values()))
    with result.output.open("rb") as f:
        got = [m.JointState.decode(msg.data) for _, c, msg in make_reader(f).iter_messages()
               if c.topic == "/joint_states"]
    assert [int(js.position[0]) for js in got] == list(range(kept))
    check = subprocess.run([str(RERUN), "mcap", "check", str(result.output)], capture_output=True, text=True,
                           env=RERUN_ENV, timeout=60)
    assert check.returncode == 0, check.stdout + check.stderr

    assert recover.main([str(out), "-o", str(tmp_path / "again.mcap")]) == (1 if result.dropped_bytes else 0)
    text = capsys.readouterr().out
    assert f"recovered {sum(result.messages.values())} messages" in text and "/joint_states" in text
    assert f"{kept}" in text


@pytest.fixture(scope="module")
def flushed_file() -> tuple[bytes, list[int]]:
    """A recording flushed every 37 messages (no footer yet), and for each chunk the offset where it
    ends (its message index follows: one channel, 16 bytes a message) and the messages up to it."""
    buf = io.BytesIO()
    rec = McapRecorder(buf, chunk_size_bytes=1 << 20)
    rec.attach("robot.urdf", "application/xml", b"<robot/>", 1)
    boundaries = []
    done = 0
    for k in range(400):
        rec.write(topics.JOINT_STATES.key, joint_state(k).encode(), 10**18 + k)
        if k % 37 == 36 or k == 399:
            rec.flush()
            in_chunk, done = k + 1 - done, k + 1
            boundaries.append((len(buf.getvalue()) - (9 + 2 + 4 + 16 * in_chunk), done))
    return buf.getvalue(), boundaries


def _kept_at(boundaries: list[tuple[int, int]], cut: int) -> int:
    return max((n for end, n in boundaries if end <= cut), default=0)


def test_recover_keeps_every_whole_chunk_before_a_cut(flushed_file, tmp_path: Path) -> None:
    data, boundaries = flushed_file
    rng = np.random.default_rng(3)
    first_chunk_end = boundaries[0][0]
    for cut in sorted(rng.integers(first_chunk_end, len(data) + 1, 25).tolist()):
        src = tmp_path / f"cut{cut}.mcap"
        src.write_bytes(data[:cut])
        result = recovery.recover(src)
        kept = result.messages["/joint_states"]
        assert kept == _kept_at(boundaries, cut), f"cut at byte {cut}: {result.problem}"
        with result.output.open("rb") as f:
            got = [int(m.JointState.decode(x.data).position[0]) for _, _, x in make_reader(f).iter_messages()]
        assert got == list(range(kept)), f"cut at byte {cut}"


def _chunk_starts(boundaries: list[tuple[int, int]]) -> list[int]:
    """Where each chunk record starts: after the magic, the header and the attachment for the first,
    after the previous chunk's message index for the others (one channel, 16 bytes a message)."""
    starts, prev_n = [], 0
    for k in range(1, len(boundaries)):
        starts.append(boundaries[k - 1][0] + 9 + 2 + 4 + 16 * (boundaries[k - 1][1] - prev_n))
        prev_n = boundaries[k - 1][1]
    return starts   # of the second chunk on


@pytest.mark.parametrize("which", ["first", "middle", "last"])
def test_recover_skips_a_corrupt_chunk_and_keeps_every_good_one(which: str, flushed_file, tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    data, boundaries = flushed_file
    sizes = [n - (boundaries[k - 1][1] if k else 0) for k, (_, n) in enumerate(boundaries)]
    starts = [None] + _chunk_starts(boundaries)
    k = {"first": 1, "middle": len(boundaries) // 2, "last": len(boundaries) - 1}[which]   # not the header's chunk
    bad = bytearray(data)
    bad[starts[k] + 200] ^= 0xFF                # inside its compressed records
    src = tmp_path / "corrupt.mcap"
    src.write_bytes(bytes(bad))
    result = recovery.recover(src)
    lost = set(range(boundaries[k - 1][1], boundaries[k][1]))
    assert result.messages["/joint_states"] == 400 - sizes[k], result.problem
    (chunk,) = result.lost
    assert chunk.offset == starts[k] and f"corrupt chunk record at offset {starts[k]}" in chunk.reason
    assert chunk.messages == sizes[k] and (chunk.start_ns, chunk.end_ns) == (10**18 + min(lost), 10**18 + max(lost))
    with result.output.open("rb") as f:
        got = [int(m.JointState.decode(x.data).position[0]) for _, _, x in make_reader(f).iter_messages()]
    assert got == [i for i in range(400) if i not in lost], "every message of every good chunk, in order"
    assert recover.main([str(src), "-o", str(tmp_path / "again.mcap")]) == recover.EXIT_LOST   # something was lost
    text = capsys.readouterr().out
    assert f"lost a chunk (log time {(10**18 + min(lost)) * 1e-9:.3f}-{(10**18 + max(lost)) * 1e-9:.3f} s; " \
           f"{sizes[k]} on /joint_states)" in text, text
    assert f"lost {sizes[k]} messages in 1 corrupt chunk(s)" in text


def test_recover_keeps_the_good_chunks_of_a_complete_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A finished recording with one corrupt chunk in the middle: everything but that chunk is kept
    (it used to stop there and drop the rest, with exit code 0)."""
    buf = io.BytesIO()
    rec = McapRecorder(buf, chunk_size_bytes=1 << 20)
    for k in range(300):
        rec.write(topics.JOINT_STATES.key, joint_state(k).encode(), 10**18 + k)
        if k % 50 == 49:
            rec.flush()
    rec.finish()
    data = bytearray(buf.getvalue())
    with io.BytesIO(bytes(data)) as f:
        chunks = [c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes]
    data[chunks[3] + 300] ^= 0x55
    src = tmp_path / "finished.mcap"
    src.write_bytes(bytes(data))
    assert recover.main([str(src)]) == recover.EXIT_LOST
    assert "lost 50 messages in 1 corrupt chunk(s)" in capsys.readouterr().out
    with src.with_name("finished.recovered.mcap").open("rb") as f:
        got = [int(m.JointState.decode(x.data).position[0]) for _, _, x in make_reader(f).iter_messages()]
    assert got == list(range(150)) + list(range(200, 300))


def test_recover_on_a_full_disk_leaves_nothing_behind(flushed_file, tmp_path: Path, monkeypatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    data, _ = flushed_file
    src = tmp_path / "cut.mcap"
    src.write_bytes(data[: len(data) - 100])
    real = McapWriter.add_message
    written = [0]

    def fill_up(self, *args, **kwargs):   # the disk fills after a few messages
        written[0] += 1
        if written[0] > 50:
            raise OSError(28, "No space left on device")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(McapWriter, "add_message", fill_up)
    assert recover.main([str(src)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"recover: error: cannot write {tmp_path / 'cut.recovered.mcap'}: No space left on device")
    assert "MB free in" in err and len(err.splitlines()) == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap"], "no partial output left behind"


def test_recover_a_complete_file_says_so(flushed_file, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    buf = io.BytesIO()
    rec = McapRecorder(buf)
    rec.write(topics.CLOCK.key, m.Clock(m.Time(1, 0)).encode(), 5)
    rec.finish()
    src = tmp_path / "whole.mcap"
    src.write_bytes(buf.getvalue())
    assert recover.main([str(src)]) == 0
    assert "is complete" in capsys.readouterr().out and not src.with_name("whole.recovered.mcap").exists()
    assert recover.main([str(src), "--force"]) == 0
    assert "recovered 1 messages" in capsys.readouterr().out


@pytest.mark.parametrize("kind", ["missing", "text", "empty", "header only", "same output"])
def test_recover_bad_input(kind: str, flushed_file, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data, boundaries = flushed_file
    path = tmp_path / "bad.mcap"
    argv = [str(path)]
    if kind == "text":
        path.write_text("not a recording\n")
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "header only":
        path.write_bytes(data[:boundaries[0][0] - 10])   # the first chunk cut: no whole message
    elif kind == "same output":
        path.write_bytes(data)
        argv += ["-o", str(path)]
    assert recover.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert str(path) in err and len(err.splitlines()) == 1 and "Traceback" not in err, err


@pytest.mark.parametrize("read", [check_mcap, recovery.recover], ids=["check_mcap", "recover"])
def test_a_missing_file_or_a_directory_is_refused_by_name(tmp_path: Path, read: Any) -> None:
    missing = tmp_path / "gone.mcap"
    with pytest.raises(BadInput, match=f"^{re.escape(str(missing))}: no such file$"):
        read(missing)
    with pytest.raises(BadInput, match=f"^{re.escape(str(tmp_path))}: is a directory, not an MCAP file; pass one of"):
        read(tmp_path)
