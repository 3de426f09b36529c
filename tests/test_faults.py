"""Faults on a live system (real processes, real bus, real time): e-stop, a killed controller."""

from __future__ import annotations

import signal
import threading
import time
from typing import Any

import numpy as np
import pytest

from shared import config as config_mod
from shared import topics
from shared.bus import Bus
from shared.goal_client import send_goal
from shared.messages import EStop, JointTrajectoryPoint, MotionStatus, MoveGoal
from tests.conftest import wait_until
from tools.lib.launcher import Launcher

pytestmark = pytest.mark.processes   # services, the router or tools as processes

# a long, slow move: still running when the fault is injected
FAR = {"shoulder_yaw": 2.0, "shoulder_pitch": 0.6, "elbow_pitch": -0.5}


class Watch:
    def __init__(self, bus: Bus):
        self.lock = threading.Lock()
        self.states: list = []
        self.diag: list = []
        bus.subscribe(topics.JOINT_STATES, lambda m: self._add(self.states, (time.monotonic(), m)))
        bus.subscribe(topics.DIAGNOSTICS, lambda m: self._add(self.diag, m))

    def _add(self, where: list, item: object) -> None:
        with self.lock:
            where.append(item)

    def speed(self) -> float:
        with self.lock:
            return float(np.max(np.abs(self.states[-1][1].velocity[:5]))) if self.states else 0.0

    def sim_diag(self) -> dict[str, str]:
        with self.lock:
            for d in reversed(self.diag):
                for s in d.status:
                    if s.name == "sim":
                        return {"message": s.message} | {kv.key: kv.value for kv in s.values}
        return {}


def goal() -> MoveGoal:
    return MoveGoal(profile="minjerk", joint_names=list(FAR), waypoints=[JointTrajectoryPoint(np.array(list(FAR.values())))])


@pytest.fixture
def realtime_system(make_config):
    cfg_path = make_config({"run": {"time_mode": "realtime"}, "bus": {"await_services": []},
                            "planner": {"max_velocity": 0.8, "peer_wait_s": 1.0},
                            "launch": {"services": ["router", "sim", "controller", "planner"]},
                            "recorder": {"required": False}})   # what is tested here needs no recording
    launcher = Launcher(cfg_path, echo=False)
    launcher.start()
    try:
        with Bus(config_mod.load(cfg_path).bus, "test") as bus:
            yield launcher, bus, Watch(bus)
    finally:
        launcher.stop()


def send(bus: Bus, g: MoveGoal, timeout_s: float = 120.0) -> dict[str, Any]:
    """Send a goal over the Move action without waiting; `result` gets its final status."""
    out: dict[str, Any] = {}

    def run() -> None:
        try:
            out["result"] = send_goal(bus, g, timeout_s)[0]
        except Exception as exc:   # the test ended and closed the bus under a goal still running
            out["error"] = exc

    threading.Thread(target=run, daemon=True).start()
    return out


def test_estop_stops_the_arm_latches_and_resets(realtime_system):
    _, bus, w = realtime_system
    wait_until(lambda: w.states, 20, "joint states")
    g1 = send(bus, goal())
    wait_until(lambda: w.speed() > 0.2, 20, "the arm to move")
    estop = bus.publisher(topics.ESTOP)
    t0 = time.monotonic()
    estop.put(EStop(engaged=True, source="test", reason="hand in the cell"))
    aborted = wait_until(lambda: g1.get("result"), 10, "the goal to end")
    assert aborted.state == MotionStatus.ABORTED, aborted
    assert "e-stop" in aborted.message and "hand in the cell" in aborted.message
    wait_until(lambda: w.speed() < 0.05, 3.0, "the arm to stop")
    stop_s = time.monotonic() - t0
    wait_until(lambda: w.sim_diag().get("estop") == "engaged", 5, "sim diagnostics to report the e-stop")
    assert "e-stop" in w.sim_diag()["message"]
    # latched: the arm stays put and a new goal is refused
    with w.lock:
        q_held = w.states[-1][1].position.copy()
    g2 = send(bus, goal())
    rej = wait_until(lambda: g2.get("result"), 10, "an answer to the second goal")
    assert rej.state == MotionStatus.REJECTED and "e-stop" in rej.message
    time.sleep(0.3)   # a stretch of holding, to measure drift over
    with w.lock:
        drift = np.max(np.abs(w.states[-1][1].position[:5] - q_held[:5]))
    assert drift < 0.05, f"the arm drifted {drift:.3f} rad while e-stopped"
    # reset: the system works again without a restart
    estop.put(EStop(engaged=False, source="test", reason="clear"))
    wait_until(lambda: w.sim_diag().get("estop") == "off", 5, "the reset to reach the sim")
    g3 = send(bus, goal())
    done = wait_until(lambda: g3.get("result"), 60, "g3 result")
    assert done.state == MotionStatus.SUCCEEDED, done.message
    assert stop_s < 3.0
    print(f"e-stop: goal aborted and arm below 0.05 rad/s {stop_s * 1e3:.0f} ms after the e-stop; "
          f"drift while latched {drift * 1e3:.1f} mrad")


def test_killed_controller_makes_the_sim_hold_and_the_planner_abort(realtime_system):
    launcher, bus, w = realtime_system
    wait_until(lambda: w.states, 20, "joint states")
    k1 = send(bus, goal())
    wait_until(lambda: w.speed() > 0.2, 20, "the arm to move")
    t_kill = time.monotonic()
    launcher.procs["controller"].popen.send_signal(signal.SIGKILL)
    aborted = wait_until(lambda: k1.get("result"), 10, "the goal to end")
    detect_s = time.monotonic() - t_kill
    assert aborted.state == MotionStatus.ABORTED and "controller left the bus" in aborted.message, aborted
    wait_until(lambda: w.sim_diag().get("controller") == "absent", 5, "the sim to notice")
    wait_until(lambda: w.speed() < 0.05, 3.0, "the arm to hold")
    assert detect_s < 5.0, detect_s
    print(f"controller killed: planner aborted the goal {detect_s * 1e3:.0f} ms later")


def test_a_stopped_controller_blames_itself_and_the_sim_brakes_to_rest(realtime_system):
    """SIGSTOP of the controller at speed: the sim's commands go stale and it brakes the arm to rest
    and holds it there (no swing, no ringing); on SIGCONT the controller says it was itself the one
    not running, not that the sim's states stopped."""
    launcher, bus, w = realtime_system
    wait_until(lambda: w.states, 20, "joint states")
    send(bus, goal())
    wait_until(lambda: w.speed() > 0.4, 20, "the arm to move fast")
    ctl = launcher.procs["controller"]
    t_stop = time.monotonic()
    ctl.popen.send_signal(signal.SIGSTOP)
    try:
        time.sleep(1.5)   # deliberately: the controller stays stopped this long, the stretch the hold is judged over
    finally:
        ctl.popen.send_signal(signal.SIGCONT)
    with w.lock:
        during = [(t - t_stop, js) for t, js in w.states if t_stop <= t <= t_stop + 1.5]
    speeds = np.array([np.max(np.abs(js.velocity[:5])) for _, js in during])
    times = np.array([t for t, _ in during])
    moving = times[speeds > 0.05]
    rest_s = float(moving[-1]) if len(moving) else 0.0
    late = np.array([js.position[:5] for t, js in during if t > 1.0])
    drift_mrad = 1e3 * float(np.max(np.ptp(late, axis=0))) if len(late) else 0.0
    assert rest_s < 0.8, f"still moving {rest_s:.2f} s after the controller stopped (the hold begins after 50 ms)"
    assert drift_mrad < 5.0, f"the held arm moved {drift_mrad:.1f} mrad in its last half second"
    said = wait_until(lambda: [ln for ln in ctl.lines if "did not run for" in ln], 10, "the controller's account")
    assert "the controller itself did not run for" in said[0] and "joint states stopped" not in "\n".join(ctl.lines), said
    print(f"controller stopped 1.5 s at {speeds[0]:.2f} rad/s: at rest after {rest_s:.2f} s, drift {drift_mrad:.1f} mrad "
          f"while held; it said: {said[0].split('] ')[-1]}")
