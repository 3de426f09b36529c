"""Sending a trajectory to the controller: a FollowJointTrajectory goal, as MoveIt sends one.

What the planner (its goal runner's port on the bus) and the tools use. An accepted trajectory also goes out on
planner/trajectory for the record (the controller runs only what an accepted goal carries); the
controller's own TrajectoryStatus for the goal (on controller/status, with the goal's id) is what
`follow` returns, so the caller sees the controller's error and the stamp it decided on.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from shared import messages as m
from shared import nodes, topics
from shared.actions import ActionClient, StatusBook
from shared.messages import JointTrajectory, TrajectoryStatus

FINAL = (TrajectoryStatus.SUCCEEDED, TrajectoryStatus.ABORTED, TrajectoryStatus.REJECTED, TrajectoryStatus.CANCELED)
SEND_TIMEOUT_S = 5.0      # for the controller to accept or refuse a goal
STATUS_WAIT_S = 2.0       # for its status on controller/status once the result is in


class TrajectoryFollower:
    def __init__(self, bus: Any, *, record: bool = True):
        self.bus = bus
        self.client = ActionClient(bus, nodes.FOLLOW_JOINT_TRAJECTORY)
        self.pub_record = bus.publisher(topics.TRAJECTORY) if record else None
        self.book = StatusBook(bus, topics.CONTROLLER_STATUS, FINAL)   # the controller's final statuses

    def follow(self, traj: JointTrajectory, timeout_s: float, interrupted: Callable[[], bool] | None = None,
               goal: m.FollowJointTrajectoryGoal | None = None) -> TrajectoryStatus | None:
        """Send `traj` and wait for its end: the controller's final status, or None when there was
        no controller to take it, no result within `timeout_s`, or `interrupted()` turned true (the
        goal is then canceled, so the arm stops where it is)."""
        goal = goal or m.FollowJointTrajectoryGoal(trajectory=traj)
        try:
            handle = self.client.send(goal, SEND_TIMEOUT_S)
        except TimeoutError:
            return None
        gid = handle.goal_id.hex
        if self.pub_record is not None and handle.accepted:   # after: the controller knows it for its goal's
            self.pub_record.put(traj)
        if not handle.accepted:
            return self.book.take(gid, STATUS_WAIT_S) or TrajectoryStatus(
                m.Header(handle.stamp), traj.header.stamp, TrajectoryStatus.REJECTED, 0.0,
                "refused by the controller", gid, m.FollowJointTrajectoryResult.INVALID_GOAL)
        try:
            status, result = self.client.result(handle, timeout_s, interrupted)
        except (TimeoutError, InterruptedError):
            try:
                self.client.cancel(handle, SEND_TIMEOUT_S)
            except TimeoutError:
                pass
            return None
        st: TrajectoryStatus | None = self.book.take(gid, STATUS_WAIT_S)
        if st is not None:
            return st
        state = {m.GoalStatus.STATUS_SUCCEEDED: TrajectoryStatus.SUCCEEDED,
                 m.GoalStatus.STATUS_CANCELED: TrajectoryStatus.CANCELED}.get(status, TrajectoryStatus.ABORTED)
        return TrajectoryStatus(m.Header(), traj.header.stamp, state, 0.0, result.error_string, gid, result.error_code)

