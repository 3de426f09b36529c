"""The README's demo end to end (on a private bus), and the launcher's care for its services."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from shared.config import ROOT
from tests.conftest import wait_until
from tools.lib.launcher import Launcher

pytestmark = pytest.mark.processes   # services, the router or tools as processes

RERUN = ROOT / ".venv" / "bin" / "rerun"


def test_demo_runs_end_to_end_and_its_files_pass_rerun_checks(make_config):
    cfg = make_config({"planner": {"sequences": {"demo": ["above_pick", "pick", "grip", "above_place", "place",
                                                          "release", "home"]}}})
    out = subprocess.run([sys.executable, "-m", "tools.demo", "--config", str(cfg), "--quiet"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    text = out.stdout
    assert "motion: succeeded" in text
    factor = float(re.search(r"real-time factor ([\d.]+)", text).group(1))
    assert factor > 0
    for joint in ("shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll", "gripper"):
        m = re.search(rf"^{joint}\s+([\d.]+) m\w+\s+([\d.]+) m\w+$", text, re.M)
        assert m, f"no tracking line for {joint} in:\n{text}"
        assert float(m.group(2)) < 20.0, f"{joint} max error {m.group(2)} above 20 mrad/mm"
    assert re.search(r"energy: positive mechanical work [\d.]+ J", text)
    mcap = Path(re.search(r"^recording: (\S+)$", text, re.M).group(1))
    rrd = Path(re.search(r"^rerun:\s+(\S+)", text, re.M).group(1))
    assert mcap.exists() and rrd.exists()
    env = dict(os.environ, CI="1")   # keeps the rerun CLI from sending analytics
    check = subprocess.run([str(RERUN), "mcap", "check", str(mcap)], capture_output=True, text=True, timeout=120, env=env)
    assert check.returncode == 0, check.stdout + check.stderr
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120, env=env)
    assert verify.returncode == 0, verify.stdout + verify.stderr


def test_launcher_reports_and_restarts_a_killed_service(make_config):
    cfg = make_config({"launch": {"services": ["router", "sim"], "restart": "on-failure"},
                       "bus": {"await_services": []}})
    launcher = Launcher(cfg, echo=False)
    try:
        launcher.start()
        first = launcher.procs["sim"].popen.pid
        os.kill(first, signal.SIGKILL)
        wait_until(lambda: launcher.failures, 10, "the launcher to notice")
        assert launcher.failures[0] == "sim exited with code -9"
        wait_until(lambda: launcher.alive("sim") and launcher.procs["sim"].popen.pid != first
                   and any(" ready: " in ln for ln in launcher.procs["sim"].lines), 30, "a restart")
        assert launcher.procs["sim"].restarts == 1
    finally:
        codes = launcher.stop()
    assert codes == {"sim": 0, "router": 0}


def recorded_messages(path: Path) -> int:
    """Messages a streaming read of a file being written finds so far."""
    from mcap.records import Message

    from shared.recording.recover import Scan, scan_records

    with path.open("rb") as f:
        return sum(isinstance(r, Message) for r in scan_records(f, Scan(path, path.stat().st_size)))


def test_a_restarted_recorder_goes_on_with_the_run_and_the_tools_take_it_as_one(make_config):
    """kill -9 of the recorder while the sim streams in real time: the launcher restarts it into
    the run's next file (same run id, naming the killed one's file and why), recovers the killed
    file at stop, and `mason info` of either file shows one run whose every joint state the sim
    published is in a file or counted in the outage between them."""
    from shared.recording.split import recording_files
    from shared.recording.summary import summarize, summarize_recording
    from tools.mcapinfo import format_summary

    cfg = make_config({"run": {"time_mode": "realtime"},
                       "launch": {"services": ["router", "recorder", "sim"], "restart": "on-failure"},
                       "bus": {"await_services": []}})
    launcher = Launcher(cfg, echo=False)
    try:
        launcher.start()
        first = launcher.recording_path
        # killed once joint states are on disk (the first flush may hold only diagnostics)
        wait_until(lambda: recorded_messages(first) > 50, 20, "joint states flushed")
        victim = launcher.procs["recorder"].popen.pid
        os.kill(victim, signal.SIGKILL)
        wait_until(lambda: len(launcher.recordings) == 2 and launcher.alive("recorder")
                   and launcher.procs["recorder"].popen.pid != victim, 30, "the recorder restarted")
        wait_until(lambda: recorded_messages(launcher.recording_path) > 50, 20,
                   "the restarted recorder's joint states flushed")
    finally:
        codes = launcher.stop()
    assert codes["recorder"] == 0, codes
    second = launcher.recording_path
    assert launcher.recordings == [first, second] and second == first.with_name(first.stem + ".1.mcap")
    recovered = launcher.recovered[first]
    assert recovered == first.with_name(first.stem + ".recovered.mcap") and recovered.is_file()
    a, b = summarize(recovered)["metadata"]["mason"], summarize(second)["metadata"]["mason"]
    assert a["run_id"] == b["run_id"] == launcher.run_id and "follows" not in a
    assert b["follows"] == str(first) and b["follows_reason"] == "killed by SIGKILL"

    for given in (first, second, recovered):
        files = recording_files([given])
        assert files.paths == [recovered, second] and files.run_id == launcher.run_id
    info = summarize_recording(recording_files([second]))
    (outage,) = info["outages"]
    assert outage["reason"] == "killed by SIGKILL" and outage["away_s"] > 0.2, outage
    js = info["topics"]["/joint_states"]
    missed = outage["missed"]["/joint_states"]
    assert missed > 0   # the sim went on while no recorder listened
    # every joint state the sim numbered from the first recorded to the last is in one of the files
    # or counted in the outage (no gap inside either file either)
    assert js["missed"] == 0
    total = summarize(recovered)["topics"]["/joint_states"]["count"] + summarize(second)["topics"]["/joint_states"]["count"]
    assert js["count"] == total
    last = summarize(second)["topics"]["/joint_states"]["last_sequence"]
    firsts = summarize(recovered)["topics"]["/joint_states"]["first_sequence"]
    assert total + missed == last - firsts + 1
    text = format_summary(info)
    assert f"2 files of run {launcher.run_id}" in text and "recorder away (1 time(s)" in text
    assert "killed by SIGKILL; messages missed: " in text and f"/joint_states {missed}" in text


def test_a_service_that_keeps_dying_at_once_is_restarted_ever_later(make_config):
    """A service that dies within seconds of each start (a full disk, a missing device) is not
    restarted in a tight loop: each quick exit in a row doubles the wait, and the launcher says so."""
    cfg = make_config({"launch": {"services": ["router"], "restart": "on-failure"}, "bus": {"await_services": []}})
    launcher = Launcher(cfg, echo=False)
    said: list[str] = []
    launcher._say = lambda name, line: said.append(line)  # type: ignore[method-assign]
    try:
        launcher.start()
        for _ in range(3):
            pid = launcher.procs["router"].popen.pid
            os.kill(pid, signal.SIGKILL)
            wait_until(lambda: launcher.alive("router") and launcher.procs["router"].popen.pid != pid, 30,
                       "the router restarted")
    finally:
        launcher.stop()
    text = "\n".join(said)
    assert text.count("router exited with code -9 (killed by SIGKILL)") == 3, text
    assert [float(d) for d in re.findall(r"restarting it in ([\d.]+) s", text)] == [0.5, 1.0, 2.0], text
    assert launcher.procs["router"].restarts == 3


def test_launcher_stops_when_a_service_fails_to_start(make_config, tmp_path):
    cfg = make_config({"robot": {"urdf": str(tmp_path / "missing.urdf")}, "launch": {"services": ["router", "sim"]},
                       "bus": {"await_services": []}})
    # the config itself is refused before anything starts
    out = subprocess.run([sys.executable, "-m", "tools.launch", "--config", str(cfg)], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "missing.urdf" in out.stderr


def test_up_stops_everything_on_sigint_with_the_recording_finished(make_config):
    cfg = make_config({"launch": {"services": ["router", "recorder", "sim", "controller"]}})
    proc = subprocess.Popen([sys.executable, "-m", "tools.launch", "--config", str(cfg)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    assert proc.stdout is not None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        lines.append(line)
        if "Ctrl-C stops everything" in line:
            break
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=60)
    text = "".join(lines) + rest
    assert proc.returncode == 0, text
    assert re.search(r"\[recorder\s*\].*wrote \d+ messages", text), text
    assert "stopped: {'controller': 0, 'sim': 0, 'recorder': 0, 'router': 0}" in text
