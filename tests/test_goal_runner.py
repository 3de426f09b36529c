"""The goal runner (services/planner/runner.py) without processes and without a bus, through a fake
port: the arm moves to each trajectory's last point in simulated time, the controller's answers are
scripted per trajectory, the clock only runs when the runner waits. Asserted on the statuses and the
trajectories the port received."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pytest
import tomli_w

from services.planner.bricklaying import PlanningScene
from services.planner.limits import Limits
from services.planner.runner import (
    PEER_LOSS_GRACE_S,
    RECORDER_GONE,
    ArmState,
    GoalRunner,
    Signals,
    lost_peer,
    peers_back,
    prepare_wall,
)
from shared import config as config_mod
from shared.kinematics import ArmIK, arm_ik
from shared.messages import (
    BrickOutcome,
    Header,
    JointTrajectory,
    JointTrajectoryPoint,
    MotionStatus,
    MoveGoal,
    Time,
    TrajectoryStatus,
)
from shared.robot import RobotModel
from shared.wall import GRIPPER_JOINT, WallPlan, WallSpecError, load_spec, parse_spec

CFG = config_mod.load()
WALL_CFG = config_mod.load(config_mod.ROOT / "shared" / "config" / "bricklaying.toml")
PHASES = ["approach", "descend", "grasp", "lift", "transfer", "place", "release", "retreat"]
Answer = Callable[["FakePort", JointTrajectory], "TrajectoryStatus | None"]
WallCase = tuple[WallPlan, PlanningScene, ArmIK]


@dataclass
class Published:
    state: int
    message: str
    fields: dict[str, Any]


@dataclass
class FakePort:
    """The world of one goal: an arm that ends each trajectory at its last point (a closing gripper
    stops on the brick at `jaw_m`), a controller whose answers are `answers` in turn (then success),
    `at` events on the clock, which only advances when the runner sleeps or waits for a state."""
    model: RobotModel
    q: np.ndarray
    jaw_m: float | None = None
    answers: list[Answer] = field(default_factory=list)
    at: list[tuple[float, Callable[[FakePort], None]]] = field(default_factory=list)
    signals: Signals = field(default_factory=Signals)
    here: bool = True                     # the peers a goal needs
    t_s: float = 0.0                      # the wall clock of the waits
    t_ns: int = 1_000_000                 # the arm's clock
    v: np.ndarray | None = None
    seen: int = 1
    sent: list[JointTrajectory] = field(default_factory=list)
    published: list[Published] = field(default_factory=list)
    interrupted: list[Callable[[], bool]] = field(default_factory=list)

    def clock_s(self) -> float:
        return self.t_s

    def sleep(self, dt_s: float) -> None:
        self.t_s += dt_s
        for event in [e for e in self.at if e[0] <= self.t_s]:
            self.at.remove(event)
            event[1](self)

    def stopping(self) -> bool:
        return False

    def arm_time_ns(self) -> int:
        return self.t_ns

    def latest(self) -> ArmState:
        v = self.v if self.v is not None else np.zeros_like(self.q)
        return ArmState(self.q.copy(), v.copy(), self.t_ns)

    def measure(self) -> ArmState:
        return self.latest()

    def states_seen(self) -> int:
        return self.seen

    def wait_state(self, seen: int, timeout_s: float) -> bool:
        self.sleep(0.01)   # the arm publishes on
        self.t_ns += 10_000_000
        self.seen += 1
        return self.seen > seen

    def state_after(self, stamp_ns: int, timeout_s: float) -> ArmState:
        return self.latest()

    def follow(self, traj: JointTrajectory, timeout_s: float,
               interrupted: Callable[[], bool]) -> TrajectoryStatus | None:
        self.sent.append(traj)
        self.interrupted.append(interrupted)
        answer = self.answers.pop(0) if self.answers else succeed
        return answer(self, traj)

    def peers_back(self) -> bool:
        return self.here

    def publish(self, state: int, message: str, **fields: Any) -> None:
        self.published.append(Published(state, message, fields))

    # --- for the answers ---
    def reach(self, traj: JointTrajectory, fraction: float = 1.0) -> None:
        """The arm follows `traj` for `fraction` of its duration."""
        duration_s = traj.points[-1].time_from_start.s
        k = min(round(fraction * (len(traj.points) - 1)), len(traj.points) - 1)
        self.q = np.array(traj.points[k].positions, float)
        gi = self.model.index[GRIPPER_JOINT]
        if self.jaw_m is not None and self.q[gi] < self.jaw_m:
            self.q[gi] = self.jaw_m   # the fingers stop on the brick
        self.t_ns += int(fraction * duration_s * 1e9) + 1_000_000
        self.seen += 1

    def status(self, traj: JointTrajectory, state: int, message: str) -> TrajectoryStatus:
        return TrajectoryStatus(Header(Time.from_ns(self.t_ns)), traj.header.stamp, state, 0.0, message)


def succeed(port: FakePort, traj: JointTrajectory) -> TrajectoryStatus:
    port.reach(traj)
    return port.status(traj, TrajectoryStatus.SUCCEEDED, "reached the last point")


def stall(fraction: float, message: str = "stalled: tracking error over the limit") -> Answer:
    def answer(port: FakePort, traj: JointTrajectory) -> TrajectoryStatus:
        port.reach(traj, fraction)
        return port.status(traj, TrajectoryStatus.ABORTED, message)
    return answer


def interrupt(fraction: float, signal: str, value: str, here: bool = True) -> Answer:
    """Part of the way, then a signal (a peer lost, an e-stop, a cancel): the follower returns None."""
    def answer(port: FakePort, traj: JointTrajectory) -> None:
        port.reach(traj, fraction)
        setattr(port.signals, signal, value)
        port.here = here
        return None
    return answer


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel(CFG.robot.urdf_path, CFG.robot.tool_frame, CFG.robot.armature)


def runner_for(model: RobotModel, cfg: config_mod.Config = CFG, **planner: Any) -> GoalRunner:
    p = replace(cfg.planner, **planner)
    return GoalRunner(model, Limits.for_model(model, p.max_velocity, p.max_acceleration, p.max_jerk), p,
                      cfg.bus.wait_timeout_s)


def start(model: RobotModel, cfg: config_mod.Config = CFG) -> np.ndarray:
    return np.array([cfg.robot.initial_position.get(n, 0.0) for n in model.joint_names])


def yaw_to(q_rad: float) -> MoveGoal:
    return MoveGoal(joint_names=["shoulder_yaw"], waypoints=[JointTrajectoryPoint(np.array([q_rad]))])


def summary(port: FakePort) -> list[tuple[int, str]]:
    return [(p.state, p.message) for p in port.published]


def duration_s(traj: JointTrajectory) -> float:
    return traj.points[-1].time_from_start.s


# --- Move goals ----------------------------------------------------------------------------------------

def test_a_move_goal_runs_its_segments_from_where_each_ended_and_succeeds(model: RobotModel) -> None:
    q0 = start(model)
    port = FakePort(model, q0.copy())
    seq = CFG.planner.sequences["demo"]
    final = runner_for(model).run_move(port, MoveGoal(named_sequence="demo"), "m1")
    assert final == MotionStatus.SUCCEEDED
    n = len(seq)
    assert len(port.sent) == n
    assert port.published[0] == Published(MotionStatus.ACCEPTED, f"{n} segment(s), profile time",
                                          {"segment": 0, "segment_count": n})
    assert port.published[-1] == Published(MotionStatus.SUCCEEDED, f"{n} segment(s) done",
                                           {"segment": n, "segment_count": n})
    active = [p for p in port.published if p.state == MotionStatus.ACTIVE]
    assert [p.fields["segment"] for p in active] == list(range(n))
    for k, (p, traj) in enumerate(zip(active, port.sent, strict=True)):
        assert p.message == f"to {seq[k]} in {duration_s(traj):.2f} s"
        target = [CFG.planner.poses[seq[k]].get(j) for j in model.joint_names]
        for j, want in enumerate(target):
            if want is not None:
                assert traj.points[-1].positions[j] == pytest.approx(want, abs=1e-9)
    np.testing.assert_allclose(port.sent[0].points[0].positions, q0, atol=1e-9)
    for a, b in zip(port.sent, port.sent[1:], strict=False):   # each starts where the last ended
        np.testing.assert_allclose(b.points[0].positions, a.points[-1].positions, atol=1e-9)
        assert b.header.stamp.ns > a.header.stamp.ns


def test_an_aborted_segment_is_replanned_from_the_measured_position(model: RobotModel) -> None:
    q0 = start(model)
    port = FakePort(model, q0.copy(), answers=[stall(0.4)])
    assert runner_for(model, segment_retries=2).run_move(port, yaw_to(0.6)) == MotionStatus.SUCCEEDED
    first, again = port.sent
    q_mid = first.points[round(0.4 * (len(first.points) - 1))].positions
    assert 0.1 < q_mid[0] < 0.5
    np.testing.assert_allclose(again.points[0].positions, q_mid, atol=1e-9)   # from where the arm stopped
    assert again.points[-1].positions[0] == pytest.approx(0.6, abs=1e-9)
    assert duration_s(again) < duration_s(first)   # the rest of the way
    assert summary(port)[-1] == (MotionStatus.SUCCEEDED, "1 segment(s) done")


def test_a_segment_that_keeps_failing_is_aborted_after_its_retries(model: RobotModel) -> None:
    port = FakePort(model, start(model), answers=[stall(0.2)] * 4)
    assert runner_for(model, segment_retries=2).run_move(port, yaw_to(0.6)) == MotionStatus.ABORTED
    assert len(port.sent) == 3   # the segment and two retries
    assert summary(port)[-1] == (MotionStatus.ABORTED,
                                 "segment 0 to waypoint 0: stalled: tracking error over the limit")


def test_a_refused_goal_and_an_unknown_sequence_abort_with_the_reason(model: RobotModel) -> None:
    port = FakePort(model, start(model))
    assert runner_for(model).run_move(port, MoveGoal(named_sequence="nope")) == MotionStatus.ABORTED
    assert not port.sent
    assert port.published[0].message.startswith("unknown sequence 'nope'")


def test_a_lost_controller_pauses_the_goal_which_resumes_from_where_the_arm_is(model: RobotModel) -> None:
    q0 = start(model)
    port = FakePort(model, q0.copy(), answers=[interrupt(0.5, "peer_lost", "controller left the bus", here=False)],
                    at=[(5.0, lambda p: setattr(p, "here", True))])
    runner = runner_for(model, peer_wait_s=20.0)
    assert runner.run_move(port, yaw_to(0.6)) == MotionStatus.SUCCEEDED
    assert summary(port)[2] == (MotionStatus.ACTIVE, "paused at segment 0: controller left the bus; waiting up "
                                                     "to 20 s for it to return")
    first, again = port.sent
    assert port.t_s == pytest.approx(5.01, abs=0.06)   # sent once the controller was back and the arm heard
    q_mid = first.points[round(0.5 * (len(first.points) - 1))].positions
    np.testing.assert_allclose(again.points[0].positions, q_mid, atol=1e-9)
    assert again.points[-1].positions[0] == pytest.approx(0.6, abs=1e-9)
    assert again.header.stamp.ns == port.t_ns - int(duration_s(again) * 1e9) - 1_000_000   # the arm's clock again
    assert port.signals.peer_lost == ""
    assert summary(port)[-1] == (MotionStatus.SUCCEEDED, "1 segment(s) done")


def test_a_peer_not_back_in_time_aborts_the_goal_with_the_reason(model: RobotModel) -> None:
    port = FakePort(model, start(model), answers=[interrupt(0.3, "peer_lost", "sim left the bus", here=False)])
    assert runner_for(model, peer_wait_s=20.0).run_move(port, yaw_to(0.6)) == MotionStatus.ABORTED
    assert len(port.sent) == 1, "nothing is sent while the peer is away"
    assert 20.0 < port.t_s < 20.1
    assert summary(port)[-1] == (MotionStatus.ABORTED,
                                 "segment 0 to waypoint 0: sim left the bus, and it did not return within 20 s")


def test_no_result_without_a_reason_gives_the_peer_loss_its_grace_then_aborts(model: RobotModel) -> None:
    port = FakePort(model, start(model), answers=[lambda p, t: None])
    assert runner_for(model).run_move(port, yaw_to(0.6)) == MotionStatus.ABORTED
    assert port.t_s == pytest.approx(PEER_LOSS_GRACE_S, abs=0.03)
    assert summary(port)[-1] == (MotionStatus.ABORTED, "segment 0 to waypoint 0: no result from the controller")


def test_an_estop_aborts_the_goal_at_once(model: RobotModel) -> None:
    port = FakePort(model, start(model), answers=[interrupt(0.5, "abort", "e-stop engaged by pendant: button")])
    assert runner_for(model).run_move(port, yaw_to(0.6)) == MotionStatus.ABORTED
    assert len(port.sent) == 1 and port.t_s == 0.0, "no brake, no wait"
    assert summary(port)[-1] == (MotionStatus.ABORTED, "segment 0 to waypoint 0: e-stop engaged by pendant: button")


def test_a_cancel_brakes_to_rest_from_the_measured_state_and_ends_canceled(model: RobotModel) -> None:
    def cancel_while_moving(port: FakePort, traj: JointTrajectory) -> None:
        interrupt(0.3, "cancel", "canceled by request")(port, traj)
        port.v = np.array(traj.points[round(0.3 * (len(traj.points) - 1))].velocities, float)
        return None

    port = FakePort(model, start(model), answers=[cancel_while_moving])
    assert runner_for(model).run_move(port, yaw_to(0.8)) == MotionStatus.CANCELED
    first, brake = port.sent
    assert port.v is not None and port.v[0] > 0.3   # moving when canceled
    np.testing.assert_allclose(brake.points[0].positions, first.points[round(0.3 * (len(first.points) - 1))].positions,
                               atol=1e-9)
    np.testing.assert_allclose(brake.points[0].velocities, port.v, atol=1e-9)   # no jump in the reference
    np.testing.assert_allclose(brake.points[-1].velocities, 0.0, atol=1e-9)
    assert brake.points[-1].positions[0] > brake.points[0].positions[0]   # it stops ahead, not back
    assert not port.interrupted[1](), "the cancel it brakes for does not stop the brake"
    assert summary(port)[-1] == (MotionStatus.CANCELED,
                                 "canceled by request during segment 0 to waypoint 0; the arm is at rest")


def test_the_recorder_gone_brakes_then_pauses_and_the_goal_goes_on_when_it_is_back(model: RobotModel) -> None:
    port = FakePort(model, start(model), answers=[interrupt(0.5, "peer_lost", RECORDER_GONE, here=False)],
                    at=[(3.0, lambda p: setattr(p, "here", True))])
    assert runner_for(model, peer_wait_s=20.0).run_move(port, yaw_to(0.6)) == MotionStatus.SUCCEEDED
    first, brake, again = port.sent
    np.testing.assert_allclose(brake.points[-1].velocities, 0.0, atol=1e-9)
    assert brake.header.stamp.ns > first.header.stamp.ns
    assert summary(port)[2][1].startswith(f"paused at segment 0: {RECORDER_GONE}; waiting up to 20 s")
    assert again.points[-1].positions[0] == pytest.approx(0.6, abs=1e-9)


def test_peers_a_goal_needs() -> None:
    assert peers_back({"controller", "sim", "recorder"}, True)
    assert peers_back({"controller", "servo_bridge"}, False)
    assert not peers_back({"controller", "servo_bridge"}, True)
    assert not peers_back({"sim", "recorder"}, True)
    assert lost_peer("controller", True) == "controller left the bus"
    assert lost_peer("recorder", True) == RECORDER_GONE
    assert lost_peer("recorder", False) == "" and lost_peer("state_publisher", True) == ""


# --- wall goals ----------------------------------------------------------------------------------------

def wall(courses: int, bricks: int, **wall_changes: Any) -> str:
    data = tomllib.loads(load_spec().source)
    data["wall"].update(courses=courses, bricks_per_course=bricks, **wall_changes)
    return tomli_w.dumps(data)


def in_phase(phase: str, answer: Answer) -> Answer:
    """`answer` for the first move of `phase` (the phase the runner last published), success before."""
    def respond(port: FakePort, traj: JointTrajectory) -> TrajectoryStatus | None:
        if port.published[-1].fields.get("phase") != phase:
            port.answers.insert(0, respond)
            return succeed(port, traj)
        return answer(port, traj)
    return respond


@pytest.fixture(scope="module")
def two_bricks(model: RobotModel) -> WallCase:
    spec = parse_spec(wall(1, 2), "test")
    ik = arm_ik(model)
    plan, scene = prepare_wall(spec, model, ik, WALL_CFG.robot.urdf_path)
    return plan, scene, ik


def wall_port(model: RobotModel, plan: WallPlan, **kw: Any) -> FakePort:
    return FakePort(model, start(model, WALL_CFG), jaw_m=plan.spec.brick.width_m / 2, **kw)


def test_a_wall_goal_lays_its_bricks_in_order(model: RobotModel, two_bricks: WallCase) -> None:
    plan, scene, ik = two_bricks
    port = wall_port(model, plan)
    run = runner_for(model, WALL_CFG).run_wall(port, plan, scene, ik, "", "w1")
    assert run.state == MotionStatus.SUCCEEDED and run.message == "2 bricks placed", run.message
    first = port.published[0]
    assert (first.state, first.fields["brick_count"]) == (MotionStatus.ACCEPTED, 2)
    assert first.message == f"2 bricks, 1 courses, payload limit {plan.payload_limit_kg:.2f} kg, profile time"
    phases = [(p.fields["brick"], p.fields["phase"]) for p in port.published if p.state == MotionStatus.ACTIVE]
    assert phases == [(0, ph) for ph in PHASES] + [(1, ph) for ph in PHASES] + [(1, "return")]
    assert [p.message for p in port.published[1:3]] == ["brick 1 of 2: approach", "brick 1 of 2: descend"]
    done = port.published[-1]
    assert (done.fields["brick"], done.fields["brick_count"], done.fields["phase"]) == (1, 2, "")
    bricks = done.fields["bricks"]
    assert [b.outcome for b in bricks] == [BrickOutcome.PLACED, BrickOutcome.PLACED]
    assert [b.attempts for b in bricks] == [1, 1]
    assert bricks[0].start.ns < bricks[0].end.ns <= bricks[1].start.ns < bricks[1].end.ns
    assert len(port.sent) >= len(phases)   # a phase may take more than one move
    stamps = [t.header.stamp.ns for t in port.sent]
    assert stamps == sorted(set(stamps))
    for a, b in zip(port.sent, port.sent[1:], strict=False):   # each move starts where the last was commanded
        np.testing.assert_allclose(b.points[0].positions, a.points[-1].positions, atol=2e-3)


def test_a_failed_wall_segment_aborts_with_the_brick_and_the_reason(model: RobotModel, two_bricks: WallCase) -> None:
    plan, scene, ik = two_bricks
    port = wall_port(model, plan)
    failed_at: list[int] = []

    def stall_and_note(p: FakePort, traj: JointTrajectory) -> TrajectoryStatus | None:
        failed_at.append(len(p.sent))
        return stall(0.5, "stalled at the dispenser")(p, traj)

    port.answers = [in_phase("descend", stall_and_note)]
    run = runner_for(model, WALL_CFG).run_wall(port, plan, scene, ik)
    assert run.state == MotionStatus.ABORTED
    want = "brick 0 (course 0 brick 0 (full)): descend: the controller reported stalled at the dispenser"
    assert run.message == want and port.published[-1].message == want
    assert [b.outcome for b in port.published[-1].fields["bricks"]] == [BrickOutcome.FAILED, BrickOutcome.PENDING]
    assert [p.fields["phase"] for p in port.published if p.state == MotionStatus.ACTIVE] == ["approach", "descend"]
    assert failed_at == [len(port.sent)], "nothing moves after the failure"


def test_a_wall_goal_is_aborted_at_once_when_a_peer_leaves(model: RobotModel, two_bricks: WallCase) -> None:
    plan, scene, ik = two_bricks
    port = wall_port(model, plan, answers=[interrupt(0.5, "peer_lost", "controller left the bus", here=False)],
                     at=[(1.0, lambda p: setattr(p, "here", True))])
    run = runner_for(model, WALL_CFG).run_wall(port, plan, scene, ik)
    assert run.state == MotionStatus.ABORTED and len(port.sent) == 1 and port.t_s == 0.0, "no pause"
    assert run.message == ("brick 1 of 2 (approach): controller left the bus; a wall goal does not wait for a lost "
                           "peer (the scene may have changed)")
    assert (port.published[-1].fields["brick"], port.published[-1].fields["phase"]) == (0, "approach")


def test_a_canceled_wall_goal_brakes_and_ends_at_rest(model: RobotModel, two_bricks: WallCase) -> None:
    plan, scene, ik = two_bricks
    port = wall_port(model, plan, answers=[in_phase("descend", interrupt(0.5, "cancel", "canceled by request"))])
    run = runner_for(model, WALL_CFG).run_wall(port, plan, scene, ik)
    assert run.state == MotionStatus.CANCELED
    assert run.message == "canceled by request during brick 1 of 2 (descend); the arm is at rest"
    descent, brake = port.sent[-2:]
    np.testing.assert_allclose(brake.points[0].positions, descent.points[round(0.5 * (len(descent.points) - 1))]
                               .positions, atol=1e-9)
    np.testing.assert_allclose(brake.points[-1].velocities, 0.0, atol=1e-9)
    assert port.published[-1].fields["phase"] == "descend"


def test_a_wall_out_of_reach_is_refused_before_anything_moves(model: RobotModel) -> None:
    spec = parse_spec(wall(1, 2, origin_m=[0.33, -0.085]), "test")
    with pytest.raises(WallSpecError, match="cannot take the tool-down pose"):
        prepare_wall(spec, model, arm_ik(model), WALL_CFG.robot.urdf_path)
