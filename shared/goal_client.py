"""Sending the planner a goal and waiting for its end, as a ROS 2 action client does: a Move goal
on planner/move, a BuildWall goal on planner/build_wall. What `mason goal`, `mason wall`, the demo,
the benchmarks and the tests use.

A refused goal's reason is read from the planner's record topic (planner/status or
planner/wall_status), where the planner puts it under the goal's id. A Move goal whose planner dies
under it is sent again, as a new goal, once a planner is back: a restarted planner knows nothing of
it, and a Move goal starts from wherever the arm is, so sending it again is safe. A wall goal is not
sent again (its scene may have changed: services/planner/wall_shell.py).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from shared import nodes, topics
from shared.actions import Action, ActionClient, GoalHandle, StatusBook
from shared.messages import MotionStatus

log = logging.getLogger("mason.goal")
# the same numbers in MotionStatus and WallStatus
FINAL = (MotionStatus.SUCCEEDED, MotionStatus.ABORTED, MotionStatus.REJECTED, MotionStatus.CANCELED)
STATE_NAMES = ("accepted", "active", "succeeded", "aborted", "rejected", "canceled")
RECORD = {nodes.MOVE.key: topics.GOAL_STATUS, nodes.BUILD_WALL.key: topics.WALL_STATUS}
STATUS_WAIT_S = 2.0   # for a refusal's reason on the record topic
SERVER_LOSS_GRACE_S = 2.0
ANSWER_S = 10.0       # for the planner to take or refuse a goal, once it is there (it answers at once)


class GoalClient:
    """Goals of one of the planner's actions, one at a time. `on_feedback(status)` hears the running
    goal's MotionStatus or WallStatus feedback."""

    def __init__(self, bus: Any, action: Action, on_feedback: Callable[[Any], None] | None = None):
        self.bus, self.action, self.on_feedback = bus, action, on_feedback
        self.record = RECORD[action.key]
        self.book = StatusBook(bus, self.record, FINAL)
        self.client = ActionClient(bus, action, self._feedback)
        self.handle: GoalHandle | None = None    # of the goal running now
        self.answered_at = 0.0                    # time.monotonic() when the planner last took or refused a goal
        self.server_lost = threading.Event()
        self.server_here = threading.Event()      # the planner's node is in the graph
        bus.watch_services(self._on_node)

    def _on_node(self, name: str, alive: bool) -> None:
        if name == self.action.server:
            (self.server_here.set if alive else self.server_here.clear)()
            if not alive:
                self.server_lost.set()

    def _feedback(self, goal_id: Any, feedback: Any) -> None:
        h = self.handle
        if self.on_feedback is not None and h is not None and goal_id.hex == h.goal_id.hex:
            self.on_feedback(feedback.status)

    def run(self, goal: Any, timeout_s: float) -> tuple[Any | None, float]:
        """Send `goal` and wait for its end: (the final MotionStatus or WallStatus, wall seconds).
        REJECTED with the planner's reason when it refused the goal; ABORTED, saying so, when the
        planner died under a wall goal; None when no result came within `timeout_s` (the goal is
        then canceled). TimeoutError when no planner is there to send it to."""
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        wait_s = min(self.bus.cfg.wait_timeout_s, timeout_s)
        resending = False
        while True:
            self.server_lost.clear()
            try:
                if resending and not self.server_here.wait(max(deadline - time.monotonic(), 0.0)):
                    return None, time.monotonic() - t0   # no planner came back in time
                handle = self.client.send(goal, min(ANSWER_S, wait_s), server_wait_s=wait_s)
            except TimeoutError:
                if resending and time.monotonic() < deadline:
                    continue   # the route still led to the planner that died: ask the new one again
                raise TimeoutError(f"no planner answered on {self.bus.name(self.action.key)} within {wait_s:.0f} s; "
                                   f"start it (just planner) or check bus.connect") from None
            gid = handle.goal_id.hex
            self.answered_at = time.monotonic()
            if not handle.accepted:
                refusal = self.book.take(gid, STATUS_WAIT_S) or self.record.type(
                    goal_id=gid, state=MotionStatus.REJECTED, message="refused by the planner")
                return refusal, time.monotonic() - t0
            self.handle = handle
            try:
                _, result = self.client.result(handle, max(deadline - time.monotonic(), 0.1), self.server_lost.is_set)
                return result.status, time.monotonic() - t0
            except (InterruptedError, TimeoutError):
                # a planner killed mid-goal ends the result's query before its graph token goes
                self.server_lost.wait(SERVER_LOSS_GRACE_S if time.monotonic() < deadline else 0.0)
                if not self.server_lost.is_set():   # no result in time: the goal must not run on
                    self.cancel()
                    return None, time.monotonic() - t0
            finally:
                self.handle = None
            if self.action is not nodes.MOVE:   # never sent again: it ends here, saying why
                return self.record.type(goal_id=gid, state=MotionStatus.ABORTED, message=(
                    "the planner left during the goal; a wall goal is not sent again (its scene may have "
                    "changed): send it anew")), time.monotonic() - t0
            if time.monotonic() > deadline:
                return None, time.monotonic() - t0
            log.warning("the planner left during goal %s; sending it again once a planner is back", gid)
            resending = True

    def cancel(self, timeout_s: float = 5.0) -> bool:
        """Ask the planner to cancel the running goal (the arm stops at rest); True if it will."""
        h = self.handle
        if h is None:
            return False
        try:
            return bool(self.client.cancel(h, timeout_s).goals_canceling)
        except TimeoutError:
            return False


def send_goal(bus: Any, goal: Any, timeout_s: float, on_feedback: Callable[[Any], None] | None = None
              ) -> tuple[Any | None, float]:
    """Send a MoveGoal or a BuildWallGoal (GoalClient.run, with a client made for it)."""
    action = nodes.BUILD_WALL if isinstance(goal, nodes.BUILD_WALL.type.goal) else nodes.MOVE
    return GoalClient(bus, action, on_feedback).run(goal, timeout_s)
