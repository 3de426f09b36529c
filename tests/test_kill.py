"""kill -9 each service in turn during a live, recorded, real-time run: the others notice within
100 ms and go safe, the launcher restarts the killed one, and the motion completes."""

from __future__ import annotations

import os
import signal
import threading
import time
from datetime import datetime

import numpy as np
import pytest

from shared import config as config_mod
from shared import topics
from shared.bus import Bus
from shared.goal_client import send_goal
from shared.messages import MotionStatus, MoveGoal
from shared.recording.reader import iter_messages
from shared.recording.summary import summarize
from tests.conftest import wait_until
from tools.lib.launcher import Launcher

pytestmark = pytest.mark.processes   # services, the router or tools as processes

# how each victim's death is noticed: (who notices, what it logs)
NOTICED_BY = {"controller": ("sim", "controller left the bus"),
              "sim": ("controller", "sim left the bus")}


def line_time(line: str) -> float:
    hms = line.split("] ", 1)[-1].split()[0] if "] " in line else line.split()[0]
    return datetime.strptime(f"{datetime.now():%Y-%m-%d} {hms}", "%Y-%m-%d %H:%M:%S.%f").timestamp()


@pytest.mark.timeout(600)
def test_each_service_killed_in_turn_and_the_run_completes(make_config):
    cfg_path = make_config({
        "run": {"time_mode": "realtime"},
        "launch": {"restart": "on-failure"},
        "planner": {"max_velocity": 1.0, "sequences": {"long": ["above_pick", "above_place"] * 6 + ["home"]}},
        "controller": {"settle_tolerance_rad": 0.06, "settle_timeout_s": 2.0}})
    cfg = config_mod.load(cfg_path)
    launcher = Launcher(cfg_path, echo=False)
    results: list = []
    detections: dict[str, float] = {}
    try:
        launcher.start()
        with Bus(cfg.bus, "operator") as bus:
            states = bus.latest(topics.JOINT_STATES)
            runner = threading.Thread(target=lambda: results.append(
                send_goal(bus, MoveGoal(named_sequence="long"), 400)))
            runner.start()
            for victim in ("controller", "sim", "planner"):
                said = lambda: "\n".join(ln for name in ("planner", "controller") for ln in launcher.procs[name].lines[-12:])  # noqa: E731
                wait_until(lambda: states.value is not None and np.max(np.abs(states.value.velocity[:5])) > 0.2,
                           60, f"the arm moving before {victim} is killed", lambda: f"; result {results}; the planner and "
                           f"the controller said:\n{said()}")
                proc = launcher.procs[victim]
                t_kill = time.time()
                os.kill(proc.popen.pid, signal.SIGKILL)
                if victim in NOTICED_BY:
                    watcher, text = NOTICED_BY[victim]
                    w = launcher.procs[watcher]
                    line = wait_until(lambda: next((ln for ln in w.lines if text in ln and line_time(ln) >= t_kill - 0.01),
                                                   None), 10, f"{watcher} to notice {victim}")
                    detections[victim] = line_time(line) - t_kill
                wait_until(lambda: launcher.procs[victim] is not proc and
                           any(" ready: " in ln for ln in launcher.procs[victim].lines), 60, f"{victim} restarted",
                           lambda: "; it said:\n" + "\n".join(launcher.procs[victim].lines[-20:]))
            runner.join(400)
    finally:
        codes = launcher.stop()
    assert results and results[0][0] is not None, "no result for the goal"
    status = results[0][0]
    assert status.state == MotionStatus.SUCCEEDED, status.message
    assert [f.split(" exited")[0] for f in launcher.failures] == ["controller", "sim", "planner"]
    for victim, dt in detections.items():
        assert dt < 0.1, f"{victim}'s death noticed after {dt * 1e3:.0f} ms"
    assert all(c == 0 for c in codes.values()), codes
    # the recording shows the gaps: no commands while the controller was dead
    heard = np.array([t for _, _, t, _ in iter_messages(launcher.recording_path, {topics.COMMAND.key})]) * 1e-9
    assert np.diff(heard).max() > 0.3
    # and says itself who died and came back, in the order it happened
    events = [(e["service"], e["alive"]) for e in summarize(launcher.recording_path)["peers"]]
    assert [s for s, alive in events if not alive][:3] == ["controller", "sim", "planner"], events
    for victim in ("controller", "sim", "planner"):
        assert (victim, True) in events[events.index((victim, False)) + 1:], f"{victim} never back: {events}"
    print("noticed after: " + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in detections.items())
          + f"; longest gap in recorded commands {np.diff(heard).max():.2f} s")
