"""A run the recorder was restarted in: its files (`demo-X.mcap`, `demo-X.1.mcap`, ...) are one run
to `mason info`, `replay`, `diff` and `play`, and the time the recorder was away is shown and
counted, never mistaken for a difference or silently joined over.

The files are written with the recorder's own writer; the launcher's restart of a killed recorder
on a live bus is tests/test_demo_and_launch.py's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.recorder.core import McapRecorder
from shared import messages as m
from shared import topics
from shared.config import ROOT
from shared.recording.format import GAPS_KEY, Outage
from shared.recording.reader import BadInput
from shared.recording.split import recording_files, segment_path
from shared.recording.summary import summarize_recording
from tools import diff, mcapinfo, play
from tools.lib import rerun_log

NAMES = ["shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll", "gripper"]
WALL0_NS = 1_700_000_000 * 10**9
URDF = ROOT / "shared" / "robots" / "phantomx_reactor.urdf"


def joint_state(k: int) -> bytes:
    q = 0.2 * np.sin(np.arange(1, 7) * k / 500)
    q[-1] = 0.015
    return m.JointState(m.Header(m.Time.from_ns(k * 1_000_000)), NAMES, q, q, q).encode()


def write(path: Path, run_id: str, ks: range, follows: Outage | None = None) -> Path:
    """Joint states numbered k (one publisher, 1 ms apart) and a clock every 10th without numbers."""
    with path.open("wb") as f:
        rec = McapRecorder(f, chunk_size_bytes=16 * 1024)
        rec.attach("robot.urdf", "application/xml", URDF.read_bytes(), WALL0_NS)
        meta = {"run_id": run_id, "run_name": "demo"}
        if follows is not None:
            meta |= {"follows": follows.follows, "follows_reason": follows.reason}
        rec.add_metadata("mason", meta)
        for i, k in enumerate(ks):
            t_ns = WALL0_NS + k * 1_000_000
            rec.write(topics.JOINT_STATES.key, joint_state(k), t_ns, "zid/1", k)
            if i == 0 and follows is not None:   # as the recorder does: after the first message, its stamp
                rec.write(GAPS_KEY, follows.to_message(rec.last_stamp_ns).encode(), t_ns)
            if k % 10 == 0:
                rec.write(topics.CLOCK.key, m.Clock(m.Time.from_ns(k * 1_000_000)).encode(), t_ns + 1)
        rec.finish()
    return path


@pytest.fixture
def run(tmp_path: Path) -> list[Path]:
    """A run whose recorder was killed after joint state 999 and back from 1500 to 2999."""
    first = tmp_path / "demo-20261221-120000.mcap"
    write(first, "r1", range(0, 1000))
    second = write(segment_path(first, 1), "r1", range(1500, 3000), Outage(str(first), "killed by SIGKILL"))
    return [first, second]


def test_any_file_of_a_run_names_the_whole_run_in_order(run: list[Path], tmp_path: Path) -> None:
    for given in run:
        files = recording_files([given])
        assert files.paths == run and files.run_id == "r1" and files.name == "demo-20261221-120000"
    # a recovered copy stands in for the killed file it was made from
    recovered = run[0].with_name("demo-20261221-120000.recovered.mcap")
    recovered.write_bytes(run[0].read_bytes())
    assert recording_files([run[1]]).paths == [recovered, run[1]]
    # a file of another run under the next name is not part of this one, and a lone file is just itself
    other = write(segment_path(run[0], 2), "r2", range(0, 10))
    assert recording_files([run[0]]).paths == [recovered, run[1]]
    assert recording_files([other]).paths == [other]
    lone = write(tmp_path / "alone.mcap", "r3", range(0, 10))
    files = recording_files([lone])
    assert files.paths == [lone] and files.run_id is None


def test_an_unreadable_file_of_the_run_is_named(run: list[Path]) -> None:
    data = run[0].read_bytes()
    run[0].write_bytes(data[: len(data) // 2])   # killed, not yet recovered
    with pytest.raises(BadInput, match=r"one of 2 files of a run, and one cannot be read: .*"
                                                r"demo-20261221-120000.mcap: truncated .*mason recover"):
        recording_files([run[1]])


def test_info_shows_the_outage_and_counts_what_it_missed(run: list[Path]) -> None:
    info = summarize_recording(recording_files([run[1]]))
    (outage,) = info["outages"]
    assert outage["reason"] == "killed by SIGKILL"
    assert outage["away_s"] == pytest.approx(0.501, abs=1e-6)   # receipt times 999 ms -> 1500 ms
    # joint states 1000..1499 are in neither file; the clock has no publisher's numbers to count by
    assert outage["missed"] == {"/joint_states": 500, "/clock": None}
    js = info["topics"]["/joint_states"]
    assert js["count"] == 2500 and js["rate_hz"] == pytest.approx(1000.0, rel=1e-3)   # the outage is no time of it
    assert [p["ended_by"] for p in info["parts"]] == ["killed by SIGKILL", "the end of the run"]
    text = mcapinfo.format_summary(info)
    assert "run       2 files of run r1: the recorder was restarted 1 time(s)" in text
    assert "0.999 s to 1.500 s (0.501 s): killed by SIGKILL; messages missed: /clock ?, /joint_states 500" in text


def test_diff_counts_the_outage_as_lost_not_as_a_difference(run: list[Path], tmp_path: Path) -> None:
    whole = write(tmp_path / "whole.mcap", "w", range(0, 3000))
    (js,) = diff.diff(run[1], whole, ["joint_states"])
    assert js.identical and js.compared == 2500 and js.lost_a == 500 and js.only_b == 0
    # a difference outside the outage is still one
    other = write(tmp_path / "short.mcap", "s", range(0, 2900))
    (js,) = diff.diff(run[1], other, ["joint_states"])
    assert not js.identical and js.only_a == 100


def test_replay_draws_the_run_and_logs_the_outage(run: list[Path]) -> None:
    rec = rerun_log.read_recording(run[0])
    assert rec.counts["/joint_states"] == 2500
    ((t_s, text, level),) = rec.logs["logs/recorder"]
    assert t_s == pytest.approx(1.5) and level == "WARN"
    assert text == f"the recorder was away (killed by SIGKILL): this file goes on from {run[0]}"


def test_play_sends_the_run_and_waits_out_the_outage(run: list[Path]) -> None:
    sent: list[str] = []
    clock = [0.0]

    def sleep(dt: float) -> None:
        clock[0] += dt

    result = play.play(recording_files([run[1]]), ["joint_states"], lambda k, d: sent.append(k),
                       sleep=sleep, now=lambda: clock[0])
    assert result.counts["joint_states"] == 2500 == len(sent)
    assert clock[0] == pytest.approx(2.999, abs=0.01)   # paced by the stamps: the outage plays as silence
