"""The table of topics: every topic on the bus, its message type, its publisher, rate and QoS.

Names are ROS 2 topic names relative to the configured namespace (`bus.namespace`, default the
root), so with the defaults `joint_states` is the `/joint_states` a ROS 2 graph expects (REP-144,
ros2_control's names). The bus turns a name into rmw_zenoh's data key
(`<domain>/<name>/<dds type>/<type hash>`, shared/rmw.py); two systems share a network under
different domains or namespaces. Which node publishes and subscribes what: shared/nodes.py.
The recorder, the replay tools and the docs all read this table.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from shared import messages as m
from shared import rmw, rosidl


@dataclass(frozen=True)
class Topic:
    key: str            # ROS 2 name relative to the namespace, e.g. "joint_states"
    type: type[Any]     # message dataclass from shared.messages (built by its arguments: not type[Message])
    publisher: str      # the service that publishes it ("any" where several do)
    rate_hz: float      # nominal rate; 0 = on event
    doc: str
    realtime: bool = False  # on the control loop's path: sent at real-time priority, ahead of bulk data
    # what the publishers offer: reliable and keep-all (zenoh's BLOCK congestion control, so nothing
    # is dropped) for streams; transient local for what a late joiner must still get
    qos: rmw.Qos = rmw.STREAM_QOS
    # a service's (or an action part's) ROS 2 type, whose hash is in its key; `type` is then the
    # class of what is sent (the request)
    ros_type: str = ""
    # where the type's definition comes from, when it is not shared/msgs (another version of it)
    library: rosidl.Library | None = None

    @property
    def msgtype(self) -> str:
        name: str = self.type.__msgtype__
        return name

    @property
    def type_name(self) -> str:
        """The ROS 2 type name, `sensor_msgs/msg/JointState`."""
        return self.ros_type or rosidl.full_name(self.msgtype)

    @property
    def type_hash(self) -> str:
        return (self.library or rosidl.LIBRARY).type_hash(self.type_name)


JOINT_STATES = Topic("joint_states", m.JointState, "sim", 1000.0,
                     "measured joint positions, velocities and efforts; the servo bridge publishes the same",
                     realtime=True)
CLOCK = Topic("clock", m.Clock, "sim", 100.0, "simulated time, for ROS 2 nodes with use_sim_time")
COMMAND = Topic("controller/command", m.JointCommand, "controller", 1000.0,
                "effort or position command for every actuated joint, one per joint state", realtime=True)
CONTROLLER_STATE = Topic("controller/state", m.ControllerState, "controller", 100.0,
                         "desired vs actual position, velocity, effort and tracking error")
CONTROLLER_STATUS = Topic("controller/status", m.TrajectoryStatus, "controller", 0.0,
                          "progress of the trajectory being followed")
TRAJECTORY = Topic("planner/trajectory", m.JointTrajectory, "planner", 0.0,
                   "each segment the planner sent as a FollowJointTrajectory goal, for the record; "
                   "the controller runs only goals and counts what comes this way")
GOAL = Topic("planner/goal", m.MotionGoal, "planner", 0.0,
             "each Move goal the planner accepted (planner/move), for the record")
GOAL_STATUS = Topic("planner/status", m.MotionStatus, "planner", 0.0,
                    "every Move goal's feedback and result, and each refused goal with the reason")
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
                     "arm-vs-scene contacts (fingers on the grasped brick aside), on change and with sim/bricks "
                     "at 1 Hz")
WALL_GOAL = Topic("planner/wall_goal", m.WallGoal, "planner", 0.0,
                  "each BuildWall goal the planner accepted (planner/build_wall), for the record")
WALL_STATUS = Topic("planner/wall_status", m.WallStatus, "planner", 0.0,
                    "every BuildWall goal's feedback (brick i of N, phase) and result (every brick's outcome), "
                    "and each refused goal with the reason")
WALL: tuple[Topic, ...] = (BRICKS, ARM_CONTACTS, WALL_GOAL, WALL_STATUS)

# What ROS 2 viewers expect (robot_state_publisher's topics): on the bus while the state publisher runs.
ROBOT_DESCRIPTION = Topic("robot_description", m.String, "state_publisher", 0.0,
                          "the URDF's text, for rviz2's RobotModel and MoveIt", qos=rmw.LATCHED_QOS)
TF = Topic("tf", m.TFMessage, "any", 50.0,
           "each movable joint's transform (parent link -> child link) and the bricks in the world frame "
           "(state_publisher); odom -> base_footprint (base)", qos=rmw.Qos(depth=100))
TF_STATIC = Topic("tf_static", m.TFMessage, "state_publisher", 0.0,
                  "the fixed joints' transforms and world -> the URDF's root", qos=rmw.LATCHED_QOS)
ROS: tuple[Topic, ...] = (ROBOT_DESCRIPTION, TF, TF_STATIC)

# The mobile base (docs/mobile.md, "The base on the bus"): on the bus only when the launch file has a
# [base]; turtlebot3_node's names where it has them (/cmd_vel, /odom, /scan). The base service and the
# sim (the OpenCR board and the XM430s) meet on base/wheel_command and base/wheel_states.
CMD_VEL = Topic("cmd_vel", m.Twist, "any", 0.0,
                "the base's velocity command (linear.x m/s, angular.z rad/s), from a teleop, a planner or nav2")
ODOM = Topic("odom", m.Odometry, "base", 50.0,
             "the base's wheel odometry: odom -> base_footprint pose and twist, with covariance")
WHEEL_COMMAND = Topic("base/wheel_command", m.JointState, "base", 100.0,
                      "wheel speed targets (velocity, rad/s) of wheel_left_joint and wheel_right_joint, "
                      "the XM430s' Goal Velocity", realtime=True)
WHEEL_STATES = Topic("base/wheel_states", m.JointState, "sim", 100.0,
                     "the wheels' encoder angles (rad), speeds (rad/s) and efforts (N m)", realtime=True)
SCAN = Topic("scan", m.LaserScan, "sim", 5.0, "the LDS-01's scan in base_scan: 360 ranges, one a degree")
BASE_TRUTH = Topic("sim/base_pose", m.Odometry, "sim", 50.0,
                   "ground-truth pose and twist of base_footprint in the world frame, for metrics only")
LOCALISATION = Topic("planner/localisation", m.Odometry, "planner", 0.0,
                     "where the planner found the base at each stop: base_footprint in the site frame from "
                     "the scans against the site map, with its covariance (amcl_pose's content; twist unused)")
MOBILE: tuple[Topic, ...] = (CMD_VEL, ODOM, WHEEL_COMMAND, WHEEL_STATES, SCAN, BASE_TRUTH, LOCALISATION)

BY_KEY: dict[str, Topic] = {t.key: t for t in ALL + WALL + ROS + MOBILE}


def lookup(key: str) -> Topic | None:
    """The topic of a name relative to the namespace, or None for names the table does not know."""
    return BY_KEY.get(key)
