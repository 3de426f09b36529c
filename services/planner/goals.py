"""What the planner's two kinds of goal share on the bus: the job the worker runs, the host that
admits goals, and the channel a goal's statuses go out on (its action's feedback and result, and
the record topics)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from services.planner.runner import RECORDER_GONE, Port
from shared.actions import Action, ActionServer
from shared.goal_client import FINAL as FINAL_STATES  # the statuses' names and final states, as clients read them
from shared.goal_client import STATE_NAMES
from shared.messages import UUID, GoalStatus, Header, MotionStatus, Time
from shared.topics import Topic

__all__ = ["FINAL_STATES", "RECORDER_GONE", "RECORDER_NEWS_S", "STATE_NAMES", "GoalChannel", "GoalHost", "Job"]
RECORDER_NEWS_S = 1.0   # what a goal gives news of the recorder before it is refused (GoalHost.unavailable)
ACTION_STATUS = {MotionStatus.SUCCEEDED: GoalStatus.STATUS_SUCCEEDED, MotionStatus.ABORTED: GoalStatus.STATUS_ABORTED,
                 MotionStatus.CANCELED: GoalStatus.STATUS_CANCELED}


@dataclass
class Job:
    """An accepted goal of either kind, on its way to the worker."""
    uuid: UUID
    goal: Any
    channel: GoalChannel
    run: Callable[[Job, Port], None]   # on the worker, with the port the goal meets the world through
    prepared: Any = None   # what the checks before accepting it worked out

    @property
    def id(self) -> str:
        return self.uuid.hex


class GoalHost(Protocol):
    """What a goal channel and a kind of goal need of the planner's shell: its bus and clock, the
    action server's callbacks, and the one rule of admission for goals of every kind."""
    bus: Any

    def now(self) -> Time: ...
    def accepted(self, uuid: UUID, goal: Any) -> None: ...
    def on_cancel(self, uuid: UUID) -> None: ...
    def finishing(self, goal_id: str, state: int) -> None: ...
    def unavailable(self, wait_s: float = 0.0) -> str | None: ...
    def reserve(self, job: Job) -> str | None: ...


class GoalChannel:
    """One of the planner's actions and its record topics: a status goes out as the action's
    feedback or result and on the status topic; a refusal, which the action protocol gives no
    reason for, on the status topic only."""

    def __init__(self, shell: GoalHost, action: Action, record_goal: Topic, record_status: Topic,
                 on_goal: Callable[[UUID, Any], str | None]):
        self.shell, self.action = shell, action
        self.pub_goal = shell.bus.publisher(record_goal)
        self.pub_status = shell.bus.publisher(record_status)
        self.status_type = record_status.type
        self.result, self.feedback = action.type.result, action.type.feedback
        self.server = ActionServer(shell.bus, action, self._checked(on_goal), shell.accepted, shell.on_cancel,
                                   shell.now)

    def _checked(self, on_goal: Callable[[UUID, Any], str | None]) -> Callable[[UUID, Any], str | None]:
        def check(uuid: UUID, goal: Any) -> str | None:
            reason = on_goal(uuid, goal)
            if reason is not None:
                self.publish(uuid, self.record(uuid.hex, MotionStatus.REJECTED, reason))
            return reason
        return check

    def record(self, goal_id: str, state: int, message: str, **fields: Any) -> Any:
        """A status message of this action's kind, stamped with the arm's time."""
        return self.status_type(header=Header(self.shell.now()), goal_id=goal_id, state=state, message=message,
                                **fields)

    def publish(self, uuid: UUID, status: Any) -> None:
        self.shell.finishing(uuid.hex, status.state)
        self.pub_status.put(status)
        if status.state in ACTION_STATUS:
            self.server.finish(uuid, ACTION_STATUS[status.state], self.result(status))
        elif status.state != MotionStatus.REJECTED:
            if status.state == MotionStatus.ACTIVE:
                self.server.executing(uuid)
            self.server.feedback(uuid, self.feedback(status))
