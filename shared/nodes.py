"""The table of services: every mason process on the bus as the ROS 2 node it is.

For each: its node name (also its certificate identity in secure mode), the module that runs it,
the topics it publishes and subscribes, the actions it serves, and how it says it is ready. The
graph tokens the bus declares, the launcher's readiness checks, `--help`, `mason <service>`, the
tools' waits, secure mode's access control (shared/security.py), the README's topic table and
docs/architecture.md's diagram all come from here.

Ready: every node declares its node token (`@ros2_lv/.../NN/...`, shared/rmw.py) once it can do
its work (the recorder only once it records), so "the node is in the ROS graph" means "ready"; the
router is no node and is ready when its port accepts connections.
"""

from __future__ import annotations

from dataclasses import dataclass

from shared import messages as m
from shared import topics as t
from shared.actions import Action
from shared.topics import Topic

# what joint_trajectory_controller serves, so MoveIt 2's simple controller manager drives the arm
# (and the feedback of control_msgs 6.3 and later too, for Kilted's and Rolling's clients)
FOLLOW_JOINT_TRAJECTORY = Action("controller/follow_joint_trajectory", m.FOLLOW_JOINT_TRAJECTORY, "controller",
                                 "a joint trajectory to follow, with path and goal tolerances",
                                 (m.FollowJointTrajectoryFeedbackMessage6, m.CONTROL_MSGS_6))
# the planner's goals: one runs at a time, so a goal sent while another runs is refused
MOVE = Action("planner/move", m.MOVE, "planner", "go through joint waypoints or a named pose sequence")
BUILD_WALL = Action("planner/build_wall", m.BUILD_WALL, "planner", "build the wall a specification describes")


@dataclass(frozen=True)
class Node:
    name: str                         # ROS node name and secure-mode identity
    module: str                       # `python -m <module>`
    publishes: tuple[Topic, ...]
    subscribes: tuple[Topic, ...]
    doc: str
    on_loop: bool = False             # on the control loop's path (real-time scheduling)
    actions: tuple[Action, ...] = ()  # served
    action_clients: tuple[Action, ...] = ()


SIM = Node("sim", "services.sim", (t.JOINT_STATES, t.CLOCK, t.DIAGNOSTICS, t.BRICKS, t.ARM_CONTACTS,
                                   t.WHEEL_STATES, t.SCAN, t.BASE_TRUTH),
           (t.COMMAND, t.ESTOP, t.WHEEL_COMMAND), "MuJoCo physics of the arm and its scene", on_loop=True)
SERVO_BRIDGE = Node("servo_bridge", "services.servo_bridge", (t.JOINT_STATES, t.DIAGNOSTICS), (t.COMMAND,),
                    "the Dynamixel servo chain in the sim's place", on_loop=True)
# planner/trajectory: the controller runs only what an accepted goal brings; a trajectory on the
# topic (a stray publisher, a replayed recording) is refused and counted
CONTROLLER = Node("controller", "services.controller",
                  (t.COMMAND, t.CONTROLLER_STATE, t.CONTROLLER_STATUS, t.DIAGNOSTICS),
                  (t.JOINT_STATES, t.TRAJECTORY, t.ESTOP), "computed torque (and the other laws) at 1 kHz",
                  on_loop=True, actions=(FOLLOW_JOINT_TRAJECTORY,))
# on a mobile base it also drives the base between stations and localises it at each (docs/mobile.md)
PLANNER = Node("planner", "services.planner",
               (t.TRAJECTORY, t.GOAL, t.GOAL_STATUS, t.WALL_GOAL, t.WALL_STATUS, t.CMD_VEL, t.LOCALISATION),
               (t.JOINT_STATES, t.CONTROLLER_STATUS, t.ESTOP, t.ODOM, t.SCAN), "motion and wall goals into trajectories",
               actions=(MOVE, BUILD_WALL), action_clients=(FOLLOW_JOINT_TRAJECTORY,))
RECORDER = Node("recorder", "services.recorder", (t.DIAGNOSTICS,), t.ALL + t.WALL + t.ROS + t.MOBILE,
                "every topic into MCAP")
STATE_PUBLISHER = Node("state_publisher", "services.state_publisher",
                       (t.ROBOT_DESCRIPTION, t.TF, t.TF_STATIC, t.DIAGNOSTICS), (t.JOINT_STATES, t.BRICKS),
                       "the arm's transforms and URDF for ROS 2 viewers, as robot_state_publisher")
# the real robot's turtlebot3_node: /cmd_vel in, /odom and odom -> base_footprint out
BASE = Node("base", "services.base", (t.ODOM, t.TF, t.WHEEL_COMMAND, t.DIAGNOSTICS),
            (t.CMD_VEL, t.ESTOP, t.WHEEL_STATES), "the mobile base's drive: /cmd_vel into wheel speeds, odometry")

NODES: tuple[Node, ...] = (SIM, SERVO_BRIDGE, CONTROLLER, PLANNER, RECORDER, STATE_PUBLISHER, BASE)
BY_NAME: dict[str, Node] = {n.name: n for n in NODES}

# The operator's tools (goal, estop, wall, view, play, ...): the planner's actions and the e-stop, and
# nothing on the arm's control path, so a laptop with the tools' certificate cannot move the arm but
# through the planner's checks; /cmd_vel too (a teleop), which the base clamps and watches.
TOOLS_PUBLISH: tuple[Topic, ...] = (t.ESTOP, t.CMD_VEL)
TOOLS_CALL: tuple[Action, ...] = (MOVE, BUILD_WALL)


def node(name: str) -> Node:
    try:
        return BY_NAME[name]
    except KeyError:
        raise KeyError(f"no service named {name!r}; known: {sorted(BY_NAME)}") from None


# --- leaving on purpose -------------------------------------------------------------------------
# A node that closes its session in order says so first on /diagnostics (shared/bus.py Bus.close),
# so the recorder and the viewers tell its leaving the graph from a crash. It is a status of its
# own, `<node>/lifecycle`, so the node's own status keeps its last figures; unstamped, as the bus
# knows no run clock.
GOODBYE_KEY = "stopping"


def goodbye(node: str) -> m.DiagnosticArray:
    return m.DiagnosticArray(status=[m.DiagnosticStatus(m.DiagnosticStatus.OK, f"{node}/lifecycle", "stopping", node,
                                                        [m.KeyValue(GOODBYE_KEY, "true")])])


def goodbye_of(status: m.DiagnosticStatus) -> str | None:
    """The node a diagnostic status says goodbye for, or None."""
    if any(kv.key == GOODBYE_KEY and kv.value == "true" for kv in status.values):
        return status.hardware_id or status.name.split("/")[0]
    return None
