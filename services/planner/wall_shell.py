"""The planner's shell for wall goals: the planner/build_wall action in, trajectories out.

Part of the planner process (services/planner/__main__.py creates it and runs its goals on the same
worker as Move goals, by the same rules: one goal of either kind at a time, a goal sent while
another runs is refused). The goal itself is run by the goal runner (services/planner/runner.py);
this module checks and admits it.

Serves  planner/build_wall (a BuildWall goal: a wall spec as TOML text and a profile). A goal is
        refused with the reason (on planner/wall_status) when the spec cannot be built, checked
        before anything moves: shared/wall.py and the straight lines' clearance. Feedback: ACCEPTED,
        ACTIVE on every phase (brick i of N, phase); result: SUCCEEDED, ABORTED or CANCELED with
        every brick's outcome.
Writes  planner/wall_goal and planner/wall_status for the record, planner/trajectory (every motion
        of every brick).

Cancel: the running trajectory is replaced by a stop from the measured state (as fast as the
limits allow); the arm ends at rest where it stopped and the gripper keeps its state, so a brick
in hand is not dropped. An e-stop aborts the goal (the sim and the controller already hold). A lost
controller or sim (or servo bridge) aborts it at once, with the brick, the phase and the peer named
("brick 2 of 9 (descend): controller left the bus; ...") and every brick's outcome. Unlike a Move
goal it does not pause for the peer's return: its plan depends on a world the planner cannot
measure (which bricks lie where, whether one is in the gripper), and a restarted sim starts from a
fresh scene, so resuming mid-brick could place a brick on nothing or drop one. Once the peer is
back the planner accepts a new wall goal.
"""

from __future__ import annotations

from collections.abc import Callable

from services.planner.bricklaying import PlanningScene, seed_planner
from services.planner.core import PROFILES
from services.planner.goals import RECORDER_NEWS_S, GoalChannel, GoalHost, Job
from services.planner.limits import PlanningError
from services.planner.mobile_wall import BasePort
from services.planner.runner import ABORTED, GoalRunner, Port, prepare_wall
from shared import nodes, topics
from shared.config import Config
from shared.kinematics import ArmIK, KinematicsError, arm_ik
from shared.messages import UUID, BuildWallGoal, Header, WallGoal
from shared.robot import RobotModel
from shared.wall import WallPlan, WallSpec, WallSpecError, parse_spec


class WallShell:
    """The planner/build_wall action: a goal is checked here, admitted by `host` (the planner's shell,
    which runs it on its worker) and run by `runner`."""

    def __init__(self, host: GoalHost, cfg: Config, model: RobotModel, runner: GoalRunner,
                 base_port: Callable[[], BasePort] | None = None):
        # `base_port`: the mobile base's port, for walls with a [site] (none: the arm has no base)
        self.host, self.cfg, self.model, self.runner = host, cfg, model, runner
        self.base_port = base_port
        self.channel = GoalChannel(host, nodes.BUILD_WALL, topics.WALL_GOAL, topics.WALL_STATUS, self.on_goal)
        self.ik: ArmIK | None = None   # built on the first wall goal: an arm without one still serves moves
        seed_planner(cfg.run.seed)

    def on_goal(self, uuid: UUID, goal: BuildWallGoal) -> str | None:
        """Everything that can be checked before the arm moves; None to accept."""
        reason = self.host.unavailable(RECORDER_NEWS_S)
        if reason is not None:
            return reason
        try:
            if goal.profile and goal.profile not in PROFILES:
                raise WallSpecError(f"unknown profile {goal.profile!r}; known: {PROFILES}")
            spec = parse_spec(goal.spec_toml, f"wall goal {uuid.hex}")
            self.ik = self.ik or arm_ik(self.model)
            if spec.site is not None:   # from a mobile base: the stations are planned once it runs
                if self.base_port is None or not self.cfg.base.enabled:
                    raise WallSpecError("a wall with a [site] is built from a mobile base, and this planner's "
                                        "launch file has no [base]")
                return self.host.reserve(Job(uuid, goal, self.channel, self.execute_mobile, spec))
            prepared = prepare_wall(spec, self.model, self.ik, self.cfg.robot.urdf_path)
        except (WallSpecError, PlanningError, KinematicsError) as exc:
            return str(exc)
        return self.host.reserve(Job(uuid, goal, self.channel, self.execute, prepared))

    def execute(self, job: Job, port: Port) -> None:
        goal: BuildWallGoal = job.goal
        plan: WallPlan
        scene: PlanningScene
        plan, scene = job.prepared
        self.channel.pub_goal.put(WallGoal(Header(self.host.now()), job.id, goal.profile, goal.spec_toml))
        assert self.ik is not None   # on_goal built it before admitting the goal
        self.runner.run_wall(port, plan, scene, self.ik, goal.profile, job.id)

    def execute_mobile(self, job: Job, port: Port) -> None:
        """A wall with a [site]: stations planned (refused with the station planner's reason), then
        driven, localised and laid by the station runner."""
        from services.planner.mobile_wall import start_pose, station_runner
        from services.planner.stations import StationError

        goal: BuildWallGoal = job.goal
        spec: WallSpec = job.prepared
        self.channel.pub_goal.put(WallGoal(Header(self.host.now()), job.id, goal.profile, goal.spec_toml))
        assert self.ik is not None and self.base_port is not None   # on_goal checked both
        try:
            runner = station_runner(spec, self.cfg, self.model, self.ik, self.runner)
        except (StationError, WallSpecError) as exc:
            port.publish(ABORTED, f"no stations build this wall: {exc}")
            return
        runner.start = start_pose(spec, runner.plan)
        runner.run(self.base_port(), port, goal.profile, job.id)
