"""Each service as a real process on a real Zenoh bus: it publishes what its row of the topic table
says, and SIGINT stops it cleanly within a bound."""

from __future__ import annotations

import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from shared import config as config_mod
from shared import nodes, topics
from shared.actions import ActionServer
from shared.bus import Bus
from shared.config import ROOT
from shared.goal_client import GoalClient
from shared.messages import (
    FollowJointTrajectoryResult,
    GoalStatus,
    Header,
    JointState,
    JointTrajectoryPoint,
    MotionStatus,
    MoveGoal,
    Time,
)
from tests.conftest import Service, wait_until

pytestmark = pytest.mark.processes   # services, the router or tools as processes

EXIT_BOUND_S = 5.0


class Collector:
    def __init__(self, bus: Bus, *tops: topics.Topic):
        self.got: dict[str, list] = {t.key: [] for t in tops}
        self.lock = threading.Lock()
        for t in tops:
            bus.subscribe(t, lambda m, k=t.key: self._add(k, m))

    def _add(self, key: str, msg: object) -> None:
        with self.lock:
            self.got[key].append(msg)

    def __getitem__(self, key: str) -> list:
        with self.lock:
            return list(self.got[key])


@contextmanager
def collecting(services: Callable[..., Service], cfg_path: Path, *tops: topics.Topic
               ) -> Iterator[tuple[Bus, Collector]]:
    """A router started on `cfg_path`, and a bus session on it collecting `tops` from the start."""
    cfg = config_mod.load(cfg_path)
    services("router", cfg_path).wait_output("router listening")
    with Bus(cfg.bus, "test") as bus:
        yield bus, Collector(bus, *tops)


def assert_stops_cleanly(service: Service) -> None:
    """SIGINT stops `service` with exit code 0 within EXIT_BOUND_S."""
    code, took = service.interrupt()
    assert code == 0 and took < EXIT_BOUND_S, service.output


def joint_state(names: list[str], q: np.ndarray, stamp_ns: int) -> JointState:
    return JointState(Header(Time.from_ns(stamp_ns)), names, q, np.zeros(len(q)), np.zeros(len(q)))


@pytest.fixture
def realtime_config(make_config):
    # services alone, without a recorder (the planner's interlock on it is tested in test_planner_peers)
    return make_config({"run": {"time_mode": "realtime"}, "bus": {"await_services": []},
                        "recorder": {"required": False}})


def test_router_starts_and_stops(make_config, services):
    cfg_path = make_config()
    router = services("router", cfg_path)
    router.wait_output("router listening")
    assert_stops_cleanly(router)


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_sim_publishes_states_and_clock(make_config, services, mode):
    cfg_path = make_config({"run": {"time_mode": mode}, "bus": {"await_services": []}})
    with collecting(services, cfg_path, topics.JOINT_STATES, topics.CLOCK, topics.DIAGNOSTICS) as (_, c):
        sim = services("sim", cfg_path)
        wait_until(lambda: len(c[topics.JOINT_STATES.key]) >= 5 and c[topics.CLOCK.key], 30, "joint states and clock")
        js = c[topics.JOINT_STATES.key][-1]
        assert js.name == ["shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll", "gripper"]
        assert len(js.position) == len(js.velocity) == len(js.effort) == 6
        stamps = [m.header.stamp.ns for m in c[topics.JOINT_STATES.key]]
        assert stamps == sorted(stamps)
        if mode == "lockstep":
            # no controller: time stands still at t = 0 while the state is repeated
            assert set(stamps) == {0}
        else:
            wait_until(lambda: c[topics.JOINT_STATES.key][-1].header.stamp.ns > 200_000_000, 10, "time to advance")
            wait_until(lambda: c[topics.DIAGNOSTICS.key], 5, "diagnostics")
            assert c[topics.DIAGNOSTICS.key][-1].status[0].name == "sim"
        assert_stops_cleanly(sim)


def test_controller_answers_each_state_with_a_command(realtime_config, services):
    with collecting(services, realtime_config, topics.COMMAND, topics.CONTROLLER_STATE) as (bus, c):
        ctl = services("controller", realtime_config)
        ctl.wait_output("ready:")
        pub = bus.publisher(topics.JOINT_STATES)
        names = ["shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll", "gripper"]
        q = np.array([0.1, 0.2, -0.1, 0.3, 0.0, 0.01])
        k = 0

        def send() -> bool:
            nonlocal k
            k += 1
            pub.put(joint_state(names, q, k * 1_000_000))
            return len(c[topics.COMMAND.key]) >= 20

        wait_until(send, 30, "commands")
        cmd = c[topics.COMMAND.key][-1]
        assert cmd.mode == cmd.MODE_EFFORT and cmd.name == names
        assert np.all(np.isfinite(cmd.effort)) and len(cmd.effort) == 6
        # holding where it first was: the command is the gravity torque at q, not zero
        assert abs(cmd.effort[1]) > 0.1
        # each command answers a state: its stamp is one that was sent
        assert 0 < cmd.header.stamp.ns <= k * 1_000_000
        assert c[topics.CONTROLLER_STATE.key], "controller/state is published"
        assert_stops_cleanly(ctl)


def test_planner_publishes_a_trajectory_for_a_goal(realtime_config, services):
    with collecting(services, realtime_config, topics.TRAJECTORY, topics.GOAL_STATUS) as (bus, c):
        accepted: list[tuple[Any, Any]] = []
        server = ActionServer(bus, nodes.FOLLOW_JOINT_TRAJECTORY, lambda gid, g: None,
                              lambda gid, g: accepted.append((gid, g)), lambda gid: None, Time)
        planner = services("planner", realtime_config)
        planner.wait_output("ready")
        names = ["shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll", "gripper"]
        bus.publisher(topics.JOINT_STATES).put(joint_state(names, np.zeros(6), 5_000_000))
        goal = MoveGoal(profile="time", joint_names=["shoulder_yaw"], waypoints=[JointTrajectoryPoint(np.array([0.5]))])
        client = GoalClient(bus, nodes.MOVE)
        results: list[Any] = []
        sender = threading.Thread(target=lambda: results.append(client.run(goal, 30)[0]))
        sender.start()
        traj = wait_until(lambda: c[topics.TRAJECTORY.key], 20, "a trajectory")[0]
        assert traj.joint_names == names
        assert traj.header.stamp.ns >= 5_000_000
        np.testing.assert_allclose(traj.points[-1].positions, [0.5, 0, 0, 0, 0, 0], atol=1e-9)
        states = [s.state for s in c[topics.GOAL_STATUS.key]]
        assert states[:2] == [MotionStatus.ACCEPTED, MotionStatus.ACTIVE]
        # the trajectory came as a goal of the controller's action: reporting success finishes the goal
        (goal_id, sent) = wait_until(lambda: accepted, 10, "the goal at the controller's action")[0]
        np.testing.assert_allclose(sent.trajectory.points[-1].positions, traj.points[-1].positions)
        server.finish(goal_id, GoalStatus.STATUS_SUCCEEDED, FollowJointTrajectoryResult(0, "done"))
        sender.join(15)
        assert results and results[0].state == MotionStatus.SUCCEEDED, results   # the action's result
        assert c[topics.GOAL_STATUS.key][-1] == results[0]                       # and its record
        # a goal outside the limits is refused, with the joint named
        bad = MoveGoal(joint_names=["elbow_pitch"], waypoints=[JointTrajectoryPoint(np.array([3.0]))])
        rej, _ = client.run(bad, 10)
        assert rej.state == MotionStatus.REJECTED and "elbow_pitch" in rej.message, rej
        assert_stops_cleanly(planner)


def test_recorder_writes_what_it_hears(make_config, services, tmp_path):
    cfg_path = make_config()
    cfg = config_mod.load(cfg_path)
    services("router", cfg_path).wait_output("router listening")
    out = tmp_path / "smoke.mcap"
    rec = services("recorder", cfg_path, "--output", str(out))
    rec.wait_output("recording to")
    with Bus(cfg.bus, "test") as bus:
        pub = bus.publisher(topics.JOINT_STATES)
        names = ["a", "b"]
        wait_until(lambda: "recorder" in bus.alive_services(), 10, "the recorder's liveliness token")
        for k in range(200):
            pub.put(joint_state(names, np.array([k, -k], float), k * 1_000_000))
    assert_stops_cleanly(rec)
    from shared.recording.reader import iter_messages
    got = [m for key, m, _, _ in iter_messages(out) if key == topics.JOINT_STATES.key]
    assert len(got) == 200
    assert [m.position[0] for m in got] == list(range(200))


@pytest.mark.parametrize("name", ["router"] + [n.name for n in nodes.NODES])
def test_help_lists_topics(name):
    out = subprocess.run([sys.executable, "-m", f"services.{name}", "--help"], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0
    assert "--config" in out.stdout
    if name != "router":
        assert "reads:" in out.stdout and "writes:" in out.stdout


def test_bad_config_is_refused_with_its_reason(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[run]\ntime_mode = "sometimes"\n')
    out = subprocess.run([sys.executable, "-m", "services.sim", "--config", str(bad)], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "time_mode" in out.stderr and "sometimes" in out.stderr


def test_a_stop_signal_while_the_main_thread_holds_the_events_lock_does_not_hang():
    """A signal handler runs on the main thread, maybe inside `stop.wait()` with the event's lock
    held: setting the event right there would wait for itself forever (`mason view` hung so on
    SIGINT). The handler sets it from a thread of its own."""
    import signal

    from shared import service
    stop = threading.Event()
    old = signal.getsignal(signal.SIGUSR1)
    service.stop_on_signals(stop, (signal.SIGUSR1,))
    try:
        handler = signal.getsignal(signal.SIGUSR1)
        with stop._cond:   # type: ignore[attr-defined]  # as inside stop.wait(): the lock is this thread's
            handler(signal.SIGUSR1, None)
            assert not stop.is_set()
        assert stop.wait(2.0), "the event was never set"
    finally:
        signal.signal(signal.SIGUSR1, old)
