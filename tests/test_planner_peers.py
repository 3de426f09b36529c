"""What the planner does when a peer it needs leaves the bus, for both kinds of goal, on a fake bus
(the planner shell takes its bus through its constructor): a motion goal pauses, says which peer it
waits for and for how long, and resumes from the measured position when the peer is back; a wall
goal is aborted at once with the brick, the phase and the peer named, and the planner takes the
next goal."""

from __future__ import annotations

import threading
import tomllib
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import tomli_w

from services.planner.__main__ import PlannerShell
from shared import config as config_mod
from shared import nodes, topics
from shared.messages import (
    UUID,
    BrickOutcome,
    BuildWallGoal,
    Header,
    JointState,
    JointTrajectory,
    JointTrajectoryPoint,
    MotionStatus,
    MoveGoal,
    Time,
    TrajectoryStatus,
    WallStatus,
)
from shared.wall import load_spec
from tests.conftest import wait_until
from tests.fakes import FakeBus

WAIT_S = 30.0


class FakeFollower:
    """The controller's action as the planner sees it through shared.follow: the trajectory goes out
    (kept on planner/trajectory) and the answer is the controller/status delivered for its stamp."""

    def __init__(self, bus: FakeBus):
        self.bus = bus
        self.record = bus.publisher(topics.TRAJECTORY)
        self.answers: dict[int, TrajectoryStatus] = {}
        self.cond = threading.Condition()
        bus.subscribe(topics.CONTROLLER_STATUS, self.on_status)

    def on_status(self, st: TrajectoryStatus) -> None:
        with self.cond:
            self.answers[st.trajectory_stamp.ns] = st
            self.cond.notify_all()

    def follow(self, traj: JointTrajectory, timeout_s: float,
               interrupted: Callable[[], bool]) -> TrajectoryStatus | None:
        self.record.put(traj)
        stamp = traj.header.stamp.ns
        with self.cond:
            while stamp not in self.answers:
                if interrupted():
                    return None
                self.cond.wait(0.02)
            return self.answers.pop(stamp)


@pytest.fixture
def planner():
    cfg = config_mod.load()
    cfg.planner.peer_wait_s = 20.0
    bus, stop = FakeBus(cfg), threading.Event()
    shell = PlannerShell(cfg, bus, stop, FakeFollower(bus))   # type: ignore[arg-type]
    names = shell.model.joint_names
    bus.state = lambda q, t_ns: bus.deliver(topics.JOINT_STATES, JointState(  # type: ignore[attr-defined]
        Header(Time.from_ns(t_ns)), list(names), np.asarray(q, float), np.zeros(len(names)), np.zeros(len(names))))
    q0 = np.array([cfg.robot.initial_position.get(n, 0.0) for n in names])
    bus.state(q0, 1_000_000)
    for peer in ("controller", "sim", "recorder"):
        bus.peer(peer, True)
    worker = threading.Thread(target=shell.run, daemon=True)
    worker.start()
    try:
        yield shell, bus, q0
    finally:
        stop.set()
        worker.join(10)


def statuses(bus: FakeBus, topic: topics.Topic, goal_id: str) -> list[Any]:
    return [s for s in bus.published(topic) if s.goal_id == goal_id]


def answer(bus: FakeBus, traj: JointTrajectory, state: int, message: str) -> None:
    stamp = traj.header.stamp
    bus.deliver(topics.CONTROLLER_STATUS, TrajectoryStatus(Header(stamp), stamp, state, 0.0, message))


def yaw_to(q_rad: float) -> MoveGoal:
    """A Move goal of one waypoint: shoulder_yaw to `q_rad`, the other joints where they are."""
    return MoveGoal(joint_names=["shoulder_yaw"], waypoints=[JointTrajectoryPoint(np.array([q_rad]))])


def test_a_motion_goal_pauses_for_a_lost_controller_and_resumes_where_the_arm_is(planner):
    _, bus, q0 = planner
    m1 = bus.send_goal(nodes.MOVE, yaw_to(0.6), "m1")
    first = wait_until(lambda: bus.published(topics.TRAJECTORY), WAIT_S, "the first trajectory")[0]
    bus.peer("controller", False)
    paused = wait_until(lambda: [s for s in statuses(bus, topics.GOAL_STATUS, m1) if "paused" in s.message],
                        WAIT_S, "the pause to be published")[0]
    assert paused.state == MotionStatus.ACTIVE, paused
    assert paused.message == ("paused at segment 0: controller left the bus; waiting up to 20 s for it to "
                              "return"), paused.message
    assert len(bus.published(topics.TRAJECTORY)) == 1, "nothing is sent while the controller is away"
    # back, with the arm measured part of the way there: the segment is planned again from there
    q_mid = q0.copy()
    q_mid[0] = 0.25
    bus.peer("controller", True)
    stamps = iter(range(2_000_000, 10**12, 1_000_000))

    def sim_runs_on() -> list[JointTrajectory]:
        bus.state(q_mid, next(stamps))   # the planner resumes on a state newer than the peer's return
        return bus.published(topics.TRAJECTORY)[1:]

    trajs = wait_until(sim_runs_on, WAIT_S, "the re-planned segment")
    again = trajs[-1]
    assert again.header.stamp.ns > first.header.stamp.ns
    np.testing.assert_allclose(again.points[0].positions, q_mid, atol=1e-9)
    np.testing.assert_allclose(again.points[-1].positions[0], 0.6, atol=1e-9)
    answer(bus, again, TrajectoryStatus.SUCCEEDED, "reached the last point")
    done = wait_until(lambda: [s for s in statuses(bus, topics.GOAL_STATUS, m1) if s.state == MotionStatus.SUCCEEDED],
                      WAIT_S, "the goal to succeed")[0]
    assert done.message == "1 segment(s) done", done.message
    assert not [s for s in statuses(bus, topics.GOAL_STATUS, m1) if s.state == MotionStatus.ABORTED]


def one_brick_wall() -> str:
    data = tomllib.loads(load_spec().source)
    data["wall"].update(courses=1, bricks_per_course=1)
    return tomli_w.dumps(data)


@pytest.mark.timeout(120)
def test_a_wall_goal_is_aborted_at_once_with_the_peer_named_and_the_next_goal_is_taken(planner):
    shell, bus, _ = planner
    w1 = bus.send_goal(nodes.BUILD_WALL, BuildWallGoal(spec_toml=one_brick_wall()), "w1")
    wait_until(lambda: bus.published(topics.TRAJECTORY), 60, "the wall's first move")
    bus.peer("sim", False)
    result = wait_until(lambda: [s for s in statuses(bus, topics.WALL_STATUS, w1) if s.state != WallStatus.ACTIVE
                                 and s.state != WallStatus.ACCEPTED], WAIT_S, "the wall goal's result")[0]
    assert result.state == WallStatus.ABORTED, result
    assert result.message.startswith("brick 1 of 1 (approach): sim left the bus; a wall goal does not wait for a lost "
                                     "peer"), result.message
    assert (result.brick, result.brick_count, result.phase) == (0, 1, "approach")
    assert [b.outcome for b in result.bricks] == [BrickOutcome.PENDING]
    assert not [s for s in statuses(bus, topics.WALL_STATUS, w1) if "paused" in s.message]
    # the peer is back: the planner is free and takes a goal without a restart
    bus.peer("sim", True)
    wait_until(lambda: not shell.busy.is_set(), WAIT_S, "the planner to be free")
    n = len(bus.published(topics.TRAJECTORY))
    m2 = bus.send_goal(nodes.MOVE, MoveGoal(named_sequence="demo"), "m2")
    wait_until(lambda: [s for s in statuses(bus, topics.GOAL_STATUS, m2) if s.state == MotionStatus.ACTIVE],
               WAIT_S, "the next goal to run")
    wait_until(lambda: len(bus.published(topics.TRAJECTORY)) > n, WAIT_S, "its first trajectory")


def test_a_goal_sent_the_moment_the_last_one_ends_is_taken(planner):
    """A sender that answers a result with its next goal at once (on the thread that delivered the
    result, before the planner has done anything else) finds the planner free."""
    shell, bus, _ = planner
    assert (WallStatus.SUCCEEDED, WallStatus.ABORTED, WallStatus.REJECTED, WallStatus.CANCELED) == \
        (MotionStatus.SUCCEEDED, MotionStatus.ABORTED, MotionStatus.REJECTED, MotionStatus.CANCELED)

    ids = {"m1": "", "m2": ""}

    def next_goal_on_result(topic: topics.Topic, msg: Any) -> None:
        if topic.key == topics.GOAL_STATUS.key and msg.goal_id == ids["m1"] and msg.state == MotionStatus.SUCCEEDED:
            ids["m2"] = bus.send_goal(nodes.MOVE, yaw_to(0.0), "m2")

    bus.on_put = next_goal_on_result
    ids["m1"] = bus.send_goal(nodes.MOVE, yaw_to(0.3), "m1")
    first = wait_until(lambda: bus.published(topics.TRAJECTORY), WAIT_S, "m1's trajectory")[0]
    answer(bus, first, TrajectoryStatus.SUCCEEDED, "reached the last point")
    active = wait_until(lambda: [s for s in statuses(bus, topics.GOAL_STATUS, ids["m2"])
                                 if s.state == MotionStatus.ACTIVE],
                        WAIT_S, "m2 to run")
    assert not [s for s in statuses(bus, topics.GOAL_STATUS, ids["m2"]) if s.state == MotionStatus.REJECTED], active
    second = wait_until(lambda: bus.published(topics.TRAJECTORY)[1:], WAIT_S, "m2's trajectory")[0]
    assert shell.busy.is_set(), "m2 runs: the planner is busy with it"
    answer(bus, second, TrajectoryStatus.SUCCEEDED, "reached the last point")
    wait_until(lambda: not shell.busy.is_set(), WAIT_S, "the planner to be free after m2")


def call(bus: FakeBus, service: topics.Topic, request: Any) -> list[Any]:
    """Call one of the planner's services; the replies it sent (a get_result may answer later)."""
    replies: list[Any] = []
    bus.servers[service.key](request, replies.append)
    return replies


def test_goals_are_refused_with_the_reason_on_the_record_topic(planner):
    _, bus, _ = planner

    def refused(goal: MoveGoal, name: str) -> str:
        uuid = UUID(np.frombuffer(name.encode().ljust(16, b"\0"), np.uint8).copy())
        (reply,) = call(bus, nodes.MOVE.send_goal, nodes.MOVE.type.send_goal_request(uuid, goal))
        assert not reply.accepted, name
        (st,) = statuses(bus, topics.GOAL_STATUS, uuid.hex)
        assert st.state == MotionStatus.REJECTED
        return st.message

    assert refused(MoveGoal(profile="bogus", named_sequence="demo"), "p") == \
        "unknown profile 'bogus'; known: ('time', 'minjerk', 'energy')"
    assert "unknown sequence 'nope'" in refused(MoveGoal(named_sequence="nope"), "s")
    assert "elbow_pitch" in refused(MoveGoal(joint_names=["elbow_pitch"],
                                             waypoints=[JointTrajectoryPoint(np.array([3.0]))]),
                                    "far")
    assert "wall goal" in refused_wall(bus, "not = 'a wall'", "w"), "the spec's fault, named"
    bus.send_goal(nodes.MOVE, MoveGoal(named_sequence="demo"), "runs")
    busy = "another goal is running; cancel it or wait for its result"
    assert refused(MoveGoal(named_sequence="nope"), "second") == busy   # the first reason, whatever it asks
    assert refused_wall(bus, one_brick_wall(), "w2") == busy


def refused_wall(bus: FakeBus, spec: str, name: str) -> str:
    uuid = UUID(np.frombuffer(name.encode().ljust(16, b"\0"), np.uint8).copy())
    (reply,) = call(bus, nodes.BUILD_WALL.send_goal,
                    nodes.BUILD_WALL.type.send_goal_request(uuid, BuildWallGoal(spec_toml=spec)))
    assert not reply.accepted
    (st,) = statuses(bus, topics.WALL_STATUS, uuid.hex)
    assert st.state == WallStatus.REJECTED
    return st.message


def test_a_canceled_move_goal_brakes_to_rest_and_ends_canceled(planner):
    from shared.messages import CancelGoalRequest, GoalInfo, GoalStatus

    shell, bus, q0 = planner
    m1 = bus.send_goal(nodes.MOVE, yaw_to(0.8), "m1")
    uuid = UUID(np.frombuffer(bytes.fromhex(m1), np.uint8).copy())
    owed = call(bus, nodes.MOVE.get_result, nodes.MOVE.type.get_result_request(uuid))
    assert owed == [], "no result while it runs"
    wait_until(lambda: bus.published(topics.TRAJECTORY), WAIT_S, "the first trajectory")
    (resp,) = call(bus, nodes.MOVE.cancel_goal, CancelGoalRequest(GoalInfo(uuid)))
    assert resp.return_code == resp.ERROR_NONE and [g.goal_id.hex for g in resp.goals_canceling] == [m1]
    brake = wait_until(lambda: bus.published(topics.TRAJECTORY)[1:], WAIT_S, "a stop trajectory")[0]
    np.testing.assert_allclose(brake.points[0].positions, q0, atol=1e-9)   # from where the arm is measured
    np.testing.assert_allclose(brake.points[-1].velocities, 0.0, atol=1e-9)
    answer(bus, brake, TrajectoryStatus.SUCCEEDED, "at rest")
    done = wait_until(lambda: [s for s in statuses(bus, topics.GOAL_STATUS, m1) if s.state == MotionStatus.CANCELED],
                      WAIT_S, "the goal to end canceled")[0]
    assert done.message == "canceled by request during segment 0 to waypoint 0; the arm is at rest", done.message
    (result,) = owed   # the reply owed since the goal ran is sent when it ends
    assert result == call(bus, nodes.MOVE.get_result, nodes.MOVE.type.get_result_request(uuid))[0]
    assert result.status == GoalStatus.STATUS_CANCELED and result.result.status.state == MotionStatus.CANCELED
    # the action's status topic went accepted -> executing -> canceling -> canceled
    states = [a.status_list[0].status for a in bus.published(nodes.MOVE.status) if a.status_list]
    assert states[0] == GoalStatus.STATUS_ACCEPTED and states[-1] == GoalStatus.STATUS_CANCELED
    assert GoalStatus.STATUS_CANCELING in states and GoalStatus.STATUS_EXECUTING in states
    wait_until(lambda: not shell.busy.is_set(), WAIT_S, "the planner to be free")


def test_a_move_goal_brakes_and_pauses_while_the_recorder_is_gone_and_goes_on_when_it_is_back(planner):
    """recorder.required (every shipped launch file): no motion goes unrecorded."""
    shell, bus, q0 = planner
    assert shell.cfg.recorder.required
    m1 = bus.send_goal(nodes.MOVE, yaw_to(0.6), "m1")
    first = wait_until(lambda: bus.published(topics.TRAJECTORY), WAIT_S, "the first trajectory")[0]
    bus.peer("recorder", False)   # killed, or it could not write and withdrew its node token
    brake = wait_until(lambda: bus.published(topics.TRAJECTORY)[1:], WAIT_S, "a stop trajectory")[0]
    np.testing.assert_allclose(brake.points[-1].velocities, 0.0, atol=1e-9)   # to rest, not a halt
    assert brake.header.stamp.ns > first.header.stamp.ns
    answer(bus, brake, TrajectoryStatus.SUCCEEDED, "at rest")
    paused = wait_until(lambda: [s for s in statuses(bus, topics.GOAL_STATUS, m1) if "paused" in s.message],
                        WAIT_S, "the pause to be published")[0]
    assert paused.state == MotionStatus.ACTIVE and paused.message.startswith(
        "paused at segment 0: the recorder is not recording (recorder.required: nothing moves unrecorded)"), paused
    # a new goal meanwhile is refused, naming the cause
    uuid = UUID(np.frombuffer(b"m2".ljust(16, b"\0"), np.uint8).copy())
    (reply,) = call(bus, nodes.MOVE.send_goal, nodes.MOVE.type.send_goal_request(uuid, MoveGoal(named_sequence="demo")))
    assert not reply.accepted
    assert len(bus.published(topics.TRAJECTORY)) == 2, "nothing is sent while the recorder is away"
    bus.peer("recorder", True)
    stamps = iter(range(2_000_000, 10**12, 1_000_000))
    resumed = wait_until(lambda: (bus.state(q0, next(stamps)), bus.published(topics.TRAJECTORY)[2:])[1], WAIT_S,
                         "the re-planned segment")[0]
    np.testing.assert_allclose(resumed.points[-1].positions[0], 0.6, atol=1e-9)
    answer(bus, resumed, TrajectoryStatus.SUCCEEDED, "reached the last point")
    wait_until(lambda: [s for s in statuses(bus, topics.GOAL_STATUS, m1) if s.state == MotionStatus.SUCCEEDED],
               WAIT_S, "the goal to succeed")


def test_no_goal_is_taken_while_the_recorder_is_gone(planner):
    _, bus, _ = planner
    bus.peer("recorder", False)
    uuid = UUID(np.frombuffer(b"early".ljust(16, b"\0"), np.uint8).copy())
    (reply,) = call(bus, nodes.MOVE.send_goal, nodes.MOVE.type.send_goal_request(uuid, MoveGoal(named_sequence="demo")))
    assert not reply.accepted
    (st,) = statuses(bus, topics.GOAL_STATUS, uuid.hex)
    assert st.message == "refused: the recorder is not recording (recorder.required: nothing moves unrecorded)"
    assert not bus.published(topics.TRAJECTORY)
