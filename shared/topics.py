"""The table of topics: every key expression on the bus, its message type, its publisher and rate.

Keys are relative; the bus puts the configured prefix (default `mason`) in front, so two systems can
share a network. The recorder, the replay tools and the docs all read this table.
"""

from __future__ import annotations

from dataclasses import dataclass

from shared import messages as m


@dataclass(frozen=True)
class Topic:
    key: str            # relative key expression, e.g. "sim/joint_states"
    type: type          # message dataclass from shared.messages
    publisher: str      # the service that publishes it ("any" where several do)
    rate_hz: float      # nominal rate; 0 = on event
    doc: str
    realtime: bool = False  # on the control loop's path: sent at real-time priority, ahead of bulk data

    @property
    def msgtype(self) -> str:
        return self.type.__msgtype__


JOINT_STATES = Topic("sim/joint_states", m.JointState, "sim", 1000.0,
                     "measured joint positions, velocities and efforts; the servo bridge publishes the same",
                     realtime=True)
CLOCK = Topic("sim/clock", m.Clock, "sim", 100.0, "simulated time, ROS /clock style")
COMMAND = Topic("controller/command", m.JointCommand, "controller", 1000.0,
                "effort or position command for every actuated joint, one per joint state", realtime=True)
CONTROLLER_STATE = Topic("controller/state", m.ControllerState, "controller", 100.0,
                         "desired vs actual position, velocity, effort and tracking error")
CONTROLLER_STATUS = Topic("controller/status", m.TrajectoryStatus, "controller", 0.0,
                          "progress of the trajectory being followed")
TRAJECTORY = Topic("planner/trajectory", m.JointTrajectory, "planner", 0.0,
                   "time-parameterised joint trajectory for the controller")
GOAL = Topic("planner/goal", m.MotionGoal, "any", 0.0, "motion goal for the planner")
GOAL_STATUS = Topic("planner/status", m.MotionStatus, "planner", 0.0, "feedback and result of planner goals")
ESTOP = Topic("estop", m.EStop, "any", 0.0,
              "emergency stop: engaged latches every service in its safe state until reset", realtime=True)
DIAGNOSTICS = Topic("diagnostics", m.DiagnosticArray, "any", 1.0, "health of every service")

ALL: tuple[Topic, ...] = (JOINT_STATES, CLOCK, COMMAND, CONTROLLER_STATE, CONTROLLER_STATUS,
                          TRAJECTORY, GOAL, GOAL_STATUS, ESTOP, DIAGNOSTICS)

# Bricklaying: on the bus only while a wall scene runs, so they are kept out of ALL (the topics every
# run carries, which tests expect in every recording) but are in the table for the recorder and tools.
BRICKS = Topic("sim/bricks", m.TFMessage, "sim", 50.0,
               "ground-truth brick poses in the world frame, for metrics and visualisation only")
ARM_CONTACTS = Topic("sim/arm_contacts", m.ArmContacts, "sim", 0.0,
                     "arm-vs-scene contacts (fingers on the grasped brick aside), on change and with sim/bricks at 1 Hz")
WALL_GOAL = Topic("planner/wall_goal", m.WallGoal, "any", 0.0, "build the wall a specification describes")
WALL_CANCEL = Topic("planner/wall_cancel", m.GoalCancel, "any", 0.0, "cancel the running wall goal; the arm stops at rest")
WALL_STATUS = Topic("planner/wall_status", m.WallStatus, "planner", 0.0,
                    "wall goal feedback (brick i of N, phase) and result (every brick's outcome)")
WALL: tuple[Topic, ...] = (BRICKS, ARM_CONTACTS, WALL_GOAL, WALL_CANCEL, WALL_STATUS)

BY_KEY: dict[str, Topic] = {t.key: t for t in ALL + WALL}


def lookup(key: str) -> Topic | None:
    """The topic for a relative key, or None for keys the table does not know."""
    return BY_KEY.get(key)
