"""The README's demo end to end (on a private bus), and the launcher's care for its services."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from shared.config import ROOT
from tests.conftest import wait_until
from tools.launch import Launcher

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

    from tools.recover import Scan, scan_records

    with path.open("rb") as f:
        return sum(isinstance(r, Message) for r in scan_records(f, Scan(path, path.stat().st_size)))


def test_a_restarted_recorders_file_names_the_one_it_follows(make_config):
    """kill -9 of the recorder: the launcher restarts it into a new file whose metadata names the
    killed one's, and keeps both as the run's recordings."""
    from tools.mcapinfo import summarize
    from tools.recover import recover

    cfg = make_config({"launch": {"services": ["router", "recorder", "sim"], "restart": "on-failure"},
                       "bus": {"await_services": []}})
    launcher = Launcher(cfg, echo=False)
    try:
        launcher.start()
        first = launcher.recording_path
        # killed once something is on disk: a file killed before its first flush holds nothing to recover
        wait_until(lambda: recorded_messages(first) > 0, 20, "a first flushed chunk")
        victim = launcher.procs["recorder"].popen.pid
        os.kill(victim, signal.SIGKILL)
        wait_until(lambda: len(launcher.recordings) == 2 and launcher.alive("recorder")
                   and launcher.procs["recorder"].popen.pid != victim, 30, "the recorder restarted")
        time.sleep(1.0)
    finally:
        codes = launcher.stop()
    assert codes["recorder"] == 0, codes
    second = launcher.recording_path
    assert launcher.recordings == [first, second] and first != second
    assert summarize(second)["metadata"]["mason"]["follows"] == str(first)
    assert "follows" not in summarize(recover(first).output)["metadata"]["mason"]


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
