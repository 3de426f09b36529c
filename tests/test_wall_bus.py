"""A short wall end to end over the bus, as real processes in lockstep: the planner refuses a wall
out of reach, builds a two-brick wall from a wall goal, refuses a second goal while it runs, and a
later goal is cancelled mid-transfer with the arm brought to rest. The metrics come from the
recording (ground truth) and are held to bounds."""

from __future__ import annotations

import math
import threading
import tomllib
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import tomli_w

from shared import nodes, topics
from shared.bus import Bus
from shared.config import ROOT
from shared.goal_client import GoalClient
from shared.kinematics import arm_ik
from shared.messages import BuildWallGoal, MotionStatus, MoveGoal, WallStatus
from shared.robot import RobotModel
from shared.wall import load_spec, parse_spec, plan_wall
from tests.conftest import wait_until
from tools.lib.launcher import Launcher
from tools.lib.replay_wall import log_wall
from tools.lib.variants import write_variant
from tools.lib.wall_run import from_recording, send_wall_goal

pytestmark = pytest.mark.processes   # services, the router or tools as processes

BASE = ROOT / "shared" / "config" / "bricklaying.toml"


def wall_text(courses: int, bricks: int, origin: list[float] | None = None) -> str:
    data = tomllib.loads(load_spec().source)
    data["wall"].update(courses=courses, bricks_per_course=bricks)
    if origin is not None:
        data["wall"]["origin_m"] = origin
    return tomli_w.dumps(data)


@pytest.mark.timeout(240)
def test_a_short_wall_over_the_bus(tmp_path: Path):
    wall = tmp_path / "wall.toml"
    wall.write_text(wall_text(1, 2))
    config = write_variant(tmp_path, {"sim": {"wall": str(wall)}}, "launch.toml", base=BASE)
    launcher = Launcher(config, echo=False)
    spec = parse_spec(wall.read_text(), str(wall))
    later = wall_text(1, 1, origin=[0.2, 0.03])   # the same feeder, one brick beside the wall
    try:
        launcher.start()
        with Bus(launcher.cfg.bus, "test") as bus:
            status = bus.latest(topics.WALL_STATUS)
            states = bus.latest(topics.JOINT_STATES)
            walls, moves = GoalClient(bus, nodes.BUILD_WALL), GoalClient(bus, nodes.MOVE)
            result: dict[str, WallStatus] = {}
            # a wall out of reach is refused with the reason before anything moves
            far, _ = walls.run(BuildWallGoal(spec_toml=wall_text(1, 2, origin=[0.36, 0.0])), 60)
            assert far is not None and far.state == WallStatus.REJECTED, far
            assert "course 0 brick 0 (full): place (approach): the arm cannot take the tool-down pose" in far.message, far.message
            assert states.value is None or float(np.max(np.abs(states.value.velocity))) == 0.0

            def run_goal() -> None:
                st, _ = send_wall_goal(bus, BuildWallGoal(spec_toml=spec.source), 200, echo=False)
                if st is not None:
                    result["a"] = st

            worker = threading.Thread(target=run_goal)
            worker.start()
            wait_until(lambda: status.value is not None and status.value.state == WallStatus.ACTIVE, 60,
                       "wall-a to be under way")
            a_id = status.value.goal_id
            # a second goal of either kind while it runs is refused, not queued or mixed in
            refused, _ = walls.run(BuildWallGoal(spec_toml=spec.source), 20)
            assert refused.state == WallStatus.REJECTED and "another goal is running" in refused.message, refused
            m, _ = moves.run(MoveGoal(named_sequence="demo"), 20)
            assert m.state == MotionStatus.REJECTED and "another goal is running" in m.message, m
            worker.join(200)
            a = result.get("a")
            assert a is not None and a.state == WallStatus.SUCCEEDED, a.message if a else "no result"
            assert a.goal_id == a_id
            end_a_ns = max(b.end.ns for b in a.bricks)

            # a later goal, cancelled while it carries its brick: it ends CANCELED, the arm at rest
            later_result: list[WallStatus | None] = []
            worker = threading.Thread(target=lambda: later_result.append(walls.run(BuildWallGoal(spec_toml=later), 120)[0]))
            worker.start()
            wait_until(lambda: status.value is not None and status.value.goal_id != a_id
                       and status.value.phase == "transfer", 90, "wall-c to carry its brick")
            assert walls.cancel(), "the planner would not cancel the running goal"
            worker.join(60)
            c = later_result[0] if later_result else None
            assert c is not None and c.state == WallStatus.CANCELED, c
            assert "canceled by request during brick 1 of 1 (transfer)" in c.message, c.message
            js = states.value
            said = "\n".join(ln for name in ("planner", "controller") for ln in launcher.procs[name].lines[-15:])
            assert float(np.max(np.abs(js.velocity))) < 0.05, f"arm still moving after the cancel: {js.velocity}\n{said}"
            assert js.position[js.name.index("gripper")] < spec.brick.width_m / 2 + 0.002, "the brick was let go"
    finally:
        codes = launcher.stop()
    assert all(code == 0 for code in codes.values()), codes
    mcap = launcher.recording_path
    assert mcap is not None and mcap.exists()
    model = RobotModel(launcher.cfg.robot.urdf_path, launcher.cfg.robot.tool_frame, launcher.cfg.robot.armature)
    plan = plan_wall(spec, model, arm_ik(model))
    report = from_recording(mcap, plan, a, until_ns=end_a_ns)
    summary = report.table()
    assert report.placed == 2, summary
    assert report.max_error_mm < 2.0, summary
    assert report.max_yaw_error_deg < 1.0, summary
    assert report.collisions == 0 and report.drops == 0, summary
    assert report.regrasps == 0, summary
    for b in report.bricks:
        assert 1.0 < b.cycle_s < 30.0 and b.energy_j > 0.0 and math.isfinite(b.energy_j), (b, summary)
    assert report.energy_j == pytest.approx(sum(b.energy_j for b in report.bricks))
    # the replay draws the wall: the planned bricks and the bricks as they moved
    stream = rr.RecordingStream("test-wall", recording_id="test-wall")
    stream.save(tmp_path / "wall.rrd")
    drawn = log_wall(stream, mcap, "base_link")
    stream.flush()
    assert drawn > 10 * report.time_s, drawn   # 25 Hz of simulated time
