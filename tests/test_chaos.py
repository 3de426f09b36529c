"""The chaos run (tools/chaos.py): its seeded schedule, its checks on a recording, and a short run
of it on the real services (`just chaos` runs it for as long as asked)."""

from __future__ import annotations

import subprocess
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from services.recorder.core import McapRecorder
from shared import messages as m
from shared import topics
from shared.recording.format import GAPS_KEY, Outage
from shared.recording.split import recording_files, segment_path
from shared.recording.summary import summarize_recording
from tests.test_runs import NAMES, URDF, WALL0_NS
from tools import chaos


def test_the_schedule_is_the_seeds_alone_and_bounded() -> None:
    faults = chaos.plan(7, 300.0, netns=True)
    assert faults == chaos.plan(7, 300.0, netns=True) and faults != chaos.plan(8, 300.0, netns=True)
    assert {f.kind for f in faults} == {"kill", "stop", "cut"} and len(faults) >= 15
    assert faults[0].at_s == chaos.START_S
    for a, b in pairwise(faults):   # one at a time, at least GAP_S apart
        assert b.at_s >= a.at_s + a.duration_s + chaos.GAP_S[0] - 0.01
    last = faults[-1]
    assert last.at_s + last.duration_s <= 300.0 - chaos.SETTLE_S
    assert all(f.target == "sim" for f in faults if f.kind == "cut")
    assert all(chaos.STOP_S[0] <= f.duration_s <= chaos.STOP_S[1] for f in faults if f.kind == "stop")
    assert all(f.target in chaos.TARGETS and f.duration_s == 0 for f in faults if f.kind == "kill")
    assert "cut" not in {f.kind for f in chaos.plan(7, 300.0, netns=False)}


def _state(k: int, over_rad: float = 0.0) -> bytes:
    q = np.zeros(6)
    q[1] = np.pi / 2 + over_rad   # shoulder_pitch at (or beyond) its upper limit
    q[5] = 0.015
    return m.JointState(m.Header(m.Time.from_ns(k * 1_000_000)), NAMES, q, q, q).encode()


def _write(path: Path, numbers: list[tuple[int, str | None]], *, chaos_at: int | None = None,
           follows: Outage | None = None, over_at: int | None = None) -> None:
    """Joint states with these (sequence, publisher): a publisher's jumps are marked gaps, a jump
    without one is not; a chaos announcement received at joint state `chaos_at`."""
    with path.open("wb") as f:
        rec = McapRecorder(f)
        rec.add_metadata("mason", {"run_id": "r", **({"follows": follows.follows} if follows else {})})
        for i, (sn, publisher) in enumerate(numbers):
            t_ns = WALL0_NS + i * 1_000_000
            rec.write(topics.JOINT_STATES.key, _state(i, 0.010 if i == over_at else 0.0), t_ns, publisher, sn)
            if i == 0 and follows is not None:
                rec.write(GAPS_KEY, follows.to_message(rec.last_stamp_ns).encode(), t_ns)
            if i == chaos_at:
                st = m.DiagnosticStatus(m.DiagnosticStatus.WARN, "chaos", "SIGSTOP recorder for 1.0 s", "chaos",
                                        [m.KeyValue("duration_s", "1.0")])
                rec.write(topics.DIAGNOSTICS.key, m.DiagnosticArray(m.Header(), [st]).encode(), t_ns)
        rec.finish()


def test_coverage_counts_every_numbered_message_and_says_what_the_recording_cannot_explain(tmp_path: Path) -> None:
    first = tmp_path / "chaos-1.mcap"
    # 0..299, a marked gap of 100 just after a recorded fault, 400..599, then a new sim from 1 (a
    # restart: nothing lost), and an unmarked jump of 5 no fault explains
    numbers = [(k, "zid/1") for k in range(300)] + [(k, "zid/1") for k in range(400, 600)]
    numbers += [(k, "zid/2") for k in range(1, 101)] + [(k, None) for k in range(106, 150)]
    _write(first, numbers, chaos_at=290, over_at=350)
    second = segment_path(first, 1)
    _write(second, [(k, "zid/3") for k in range(170, 200)], follows=Outage(str(first), "killed by SIGKILL"))
    files = recording_files([second])
    assert files.paths == [first, second]
    info = summarize_recording(files)
    cov = chaos.coverage(files, info)
    assert cov.recorded == 300 + 200 + 100 + 44 + 30
    assert cov.in_marked_gaps == 100 and dict(cov.causes) == {"SIGSTOP recorder": 100}
    assert cov.sim_restarts == 1
    assert cov.while_away == 170 - 149 - 1   # from the last number before the outage to the first after
    assert cov.unexplained == 5 and cov.problems == [
        f"/joint_states: 5 message(s) before sequence 106 in {first.name} (not marked)"]
    assert cov.numbered == cov.recorded + 100 + 20 + 5
    worst, where = chaos.worst_limit_excursion(files, URDF)
    assert worst == pytest.approx(0.010, abs=1e-9) and where.startswith("shoulder_pitch 1.5808")


@pytest.mark.processes
@pytest.mark.timeout(600)
def test_a_short_chaos_run_holds(tmp_path: Path) -> None:
    """75 s of faults on the real services in real time: every check holds."""
    try:
        subprocess.run(["ip", "netns", "add", "masonprobe"], check=True, capture_output=True)
        subprocess.run(["ip", "netns", "del", "masonprobe"], capture_output=True)
        netns = True
    except (OSError, subprocess.CalledProcessError):
        netns = False   # no network namespaces here: the run goes on without link cuts
    # seed 8: kill -9 of the sim and of the recorder twice, a cut of the sim's link, a SIGSTOP of the controller
    report = chaos.run(1.25, 8, netns, out_dir=tmp_path)
    made = [f for f in report.faults if f["done"] == "made"]
    assert len(made) >= 5 and {"kill", "stop"} <= {f["kind"] for f in made}, report.faults
    assert report.passed, chaos.format_report(report)
    assert report.valid["rosbags_messages"] > 50_000 and len(report.recorder_away) == sum(
        f["kind"] == "kill" and f["target"] == "recorder" for f in made)
    assert report.coverage["recorded"] > 50_000 and report.coverage["unexplained"] == 0
    assert sum(n for k, n in report.goals.items() if k.endswith("succeeded")) >= 1, report.goals
    assert Path(report.json_path).is_file() and '"failures": []' in Path(report.json_path).read_text()
