"""ROS 2 actions on the bus, as rmw_zenoh carries them: three services and two topics per action.

An action `<name>` is the services `<name>/_action/send_goal`, `get_result` and `cancel_goal` and the
topics `<name>/_action/feedback` and `<name>/_action/status` (transient local, so a client that
joins late still learns every goal's state), with the types rosidl makes for it
(`pkg/action/A_SendGoal`, `A_GetResult`, `A_FeedbackMessage`, action_msgs' CancelGoal and
GoalStatusArray). A ROS 2 action client (rclpy, rclcpp, MoveIt's controller manager) talks to an
ActionServer here, and an ActionClient here to a ROS 2 action server.

`GoalTable` is the protocol's bookkeeping, pure: goal states, results kept for late get_result
calls, cancel requests by id and by time as rcl_action defines them. ActionServer and ActionClient
are its bus shells.
"""

from __future__ import annotations

import builtins
import functools
import logging
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shared import messages as m
from shared import rmw
from shared.topics import Topic

log = logging.getLogger("mason.actions")

S = m.GoalStatus
ACTIVE = (S.STATUS_ACCEPTED, S.STATUS_EXECUTING, S.STATUS_CANCELING)
TERMINAL = (S.STATUS_SUCCEEDED, S.STATUS_CANCELED, S.STATUS_ABORTED)
STATUS_NAMES = {S.STATUS_UNKNOWN: "unknown", S.STATUS_ACCEPTED: "accepted", S.STATUS_EXECUTING: "executing",
                S.STATUS_CANCELING: "canceling", S.STATUS_SUCCEEDED: "succeeded", S.STATUS_CANCELED: "canceled",
                S.STATUS_ABORTED: "aborted"}
# rcl_action's default QoS: services keep-last 10; feedback the default; status transient local, depth 1
SERVICE_QOS = rmw.Qos(depth=10)
FEEDBACK_QOS = rmw.Qos(depth=10)


@dataclass(frozen=True)
class Action:
    key: str           # ROS name relative to the namespace, e.g. "controller/follow_joint_trajectory"
    type: m.ActionMessages
    server: str        # the node that serves it
    doc: str
    # the feedback message of another version of the type, published beside this one's:
    # (its class, where its definition comes from)
    other_feedback: tuple[builtins.type, Any] | None = None   # builtins: the field `type` hides the name

    def _part(self, entity: str, cls: builtins.type, ros_type: str = "", qos: rmw.Qos = SERVICE_QOS,
              library: Any = None) -> Topic:
        return Topic(f"{self.key}/_action/{entity}", cls, self.server, 0.0, f"{self.doc}: {entity}", qos=qos,
                     ros_type=ros_type, library=library)

    @functools.cached_property
    def send_goal(self) -> Topic:
        return self._part("send_goal", self.type.send_goal_request, f"{self.type.name}_SendGoal")

    @functools.cached_property
    def get_result(self) -> Topic:
        return self._part("get_result", self.type.get_result_request, f"{self.type.name}_GetResult")

    @functools.cached_property
    def cancel_goal(self) -> Topic:
        return self._part("cancel_goal", m.CancelGoalRequest, "action_msgs/srv/CancelGoal")

    @functools.cached_property
    def feedback(self) -> Topic:
        return self._part("feedback", self.type.feedback_message, qos=FEEDBACK_QOS)

    @functools.cached_property
    def feedbacks(self) -> tuple[Topic, ...]:
        """The feedback topic, and the other version's beside it (same name, another type hash)."""
        if self.other_feedback is None:
            return (self.feedback,)
        cls, library = self.other_feedback
        return self.feedback, self._part("feedback", cls, qos=FEEDBACK_QOS, library=library)

    @functools.cached_property
    def status(self) -> Topic:
        return self._part("status", m.GoalStatusArray, qos=rmw.LATCHED_QOS)

    @property
    def services(self) -> tuple[Topic, Topic, Topic]:
        return self.send_goal, self.get_result, self.cancel_goal

    @property
    def published(self) -> tuple[Topic, ...]:
        """What its server puts on: the feedback (each version's) and the status."""
        return (*self.feedbacks, self.status)


# --- the protocol, pure ------------------------------------------------------------------------------

@dataclass
class Goal:
    info: m.GoalInfo
    status: int = S.STATUS_ACCEPTED
    result: Any = None
    waiting: list[Callable[[Any], None]] = field(default_factory=list)   # get_result replies owed


def goal_key(info_or_uuid: Any) -> bytes:
    uuid = info_or_uuid.goal_id if isinstance(info_or_uuid, m.GoalInfo) else info_or_uuid
    return bytes(bytearray(uuid.uuid))


class GoalTable:
    """The goals of one action server. Terminal goals are kept (the newest `keep`) so a client
    that asks for a result after the goal ended still gets it."""

    def __init__(self, result_type: type, keep: int = 64):
        self.result_type, self.keep = result_type, keep
        self.goals: dict[bytes, Goal] = {}

    def accept(self, uuid: m.UUID, stamp: m.Time) -> Goal:
        g = self.goals[goal_key(uuid)] = Goal(m.GoalInfo(uuid, stamp))
        return g

    def get(self, uuid: Any) -> Goal | None:
        return self.goals.get(goal_key(uuid))

    def set_status(self, uuid: Any, status: int) -> bool:
        g = self.get(uuid)
        if g is None or g.status in TERMINAL:
            return False
        g.status = status
        return True

    def finish(self, uuid: Any, status: int, result: Any) -> list[Callable[[Any], None]]:
        """End a goal; returns the get_result replies now owed (call each with `response`)."""
        g = self.get(uuid)
        if g is None or g.status in TERMINAL:
            return []
        g.status, g.result = status, result
        owed, g.waiting = g.waiting, []
        terminal = [k for k, v in self.goals.items() if v.status in TERMINAL]
        for k in terminal[:-self.keep]:
            del self.goals[k]
        return owed

    def result_request(self, uuid: Any, reply: Callable[[Any], None]) -> tuple[int, Any] | None:
        """(status, result) to answer at once, or None: the reply waits for the goal to end."""
        g = self.get(uuid)
        if g is None:
            return S.STATUS_UNKNOWN, self.result_type()
        if g.status in TERMINAL:
            return g.status, g.result
        g.waiting.append(reply)
        return None

    def cancel_request(self, info: m.GoalInfo) -> tuple[int, list[Goal]]:
        """(return code, goals to cancel) of a cancel request, by rcl_action's rules: a zero id and
        zero stamp cancels every goal; a stamp, every goal accepted at or before it; an id, that goal."""
        key, stamp_ns = goal_key(info), info.stamp.ns
        chosen = [g for k, g in self.goals.items()
                  if (not any(key) and not stamp_ns) or k == key or (stamp_ns and g.info.stamp.ns <= stamp_ns)]
        active = [g for g in chosen if g.status in (S.STATUS_ACCEPTED, S.STATUS_EXECUTING)]
        if active:
            return m.CancelGoalResponse.ERROR_NONE, active
        if any(key) and key not in self.goals:
            return m.CancelGoalResponse.ERROR_UNKNOWN_GOAL_ID, []
        if any(key) and self.goals[key].status in TERMINAL:
            return m.CancelGoalResponse.ERROR_GOAL_TERMINATED, []
        return m.CancelGoalResponse.ERROR_REJECTED, []

    def status_array(self) -> m.GoalStatusArray:
        return m.GoalStatusArray([m.GoalStatus(g.info, g.status) for g in self.goals.values()])


# --- the bus shells ------------------------------------------------------------------------------------

class ActionServer:
    """Serves one action. `on_goal(goal_id, goal)` returns None to accept or the reason to refuse
    (quickly: it runs on the bus thread); `on_accepted(goal_id, goal)` then starts it, and the
    owner reports its progress with `executing`, `feedback` and `finish`. `on_cancel(goal_id)` is
    asked to stop a goal; it ends it later with `finish(.., STATUS_CANCELED, ..)`."""

    def __init__(self, bus: Any, action: Action, on_goal: Callable[[m.UUID, Any], str | None],
                 on_accepted: Callable[[m.UUID, Any], None], on_cancel: Callable[[m.UUID], None],
                 now: Callable[[], m.Time]):
        self.bus, self.action = bus, action
        self.on_goal, self.on_accepted, self.on_cancel, self.now = on_goal, on_accepted, on_cancel, now
        self.table = GoalTable(action.type.result)
        self.refused = 0
        self.lock = threading.Lock()
        self.pub_status = bus.latched_publisher(action.status)
        self.pub_feedback = bus.publisher(action.feedback)
        self.pub_other_feedback = bus.publisher(action.feedbacks[1]) if len(action.feedbacks) > 1 else None
        bus.serve(action.send_goal, self._send_goal)
        bus.serve(action.get_result, self._get_result)
        bus.serve(action.cancel_goal, self._cancel_goal)

    def _publish_status(self) -> None:
        with self.lock:
            array = self.table.status_array()
        self.pub_status.put(array)

    def _send_goal(self, request: Any, reply: Callable[[Any], None]) -> None:
        reason = self.on_goal(request.goal_id, request.goal)
        stamp = self.now()
        if reason is not None:
            self.refused += 1
            log.warning("%s: goal %s refused: %s", self.action.key, request.goal_id.hex[:8], reason)
            reply(self.action.type.send_goal_response(False, stamp))
            return
        with self.lock:
            self.table.accept(request.goal_id, stamp)
        reply(self.action.type.send_goal_response(True, stamp))
        self._publish_status()
        self.on_accepted(request.goal_id, request.goal)

    def _get_result(self, request: Any, reply: Callable[[Any], None]) -> None:
        rt = self.action.type.get_result_response

        def send(r: tuple[int, Any]) -> None:
            reply(rt(r[0], r[1]))

        with self.lock:
            now = self.table.result_request(request.goal_id, send)
        if now is not None:
            send(now)

    def _cancel_goal(self, request: m.CancelGoalRequest, reply: Callable[[Any], None]) -> None:
        with self.lock:
            code, goals = self.table.cancel_request(request.goal_info)
            for g in goals:
                g.status = S.STATUS_CANCELING
        reply(m.CancelGoalResponse(code, [g.info for g in goals]))
        if goals:
            self._publish_status()
        for g in goals:
            self.on_cancel(g.info.goal_id)

    def executing(self, goal_id: m.UUID) -> None:
        with self.lock:
            changed = self.table.set_status(goal_id, S.STATUS_EXECUTING)
        if changed:
            self._publish_status()

    def feedback(self, goal_id: m.UUID, feedback: Any, other: Any = None) -> None:
        """Publish a goal's feedback; `other` is the same in the other version's type, if it has one."""
        self.pub_feedback.put(self.action.type.feedback_message(goal_id, feedback))
        if self.pub_other_feedback is not None and other is not None:
            self.pub_other_feedback.put(self.pub_other_feedback.topic.type(goal_id, other))

    def finish(self, goal_id: m.UUID, status: int, result: Any) -> None:
        with self.lock:
            owed = self.table.finish(goal_id, status, result)
            known = self.table.get(goal_id) is not None
        for reply in owed:
            reply((status, result))
        if known:
            self._publish_status()

    def status_of(self, goal_id: m.UUID) -> int:
        with self.lock:
            g = self.table.get(goal_id)
            return S.STATUS_UNKNOWN if g is None else g.status


class StatusBook:
    """The final statuses a server publishes on a record topic, by goal id, for its clients: where
    a refused goal's reason is (the action protocol's reply says only accepted or not) and the
    server's own account of how a goal ended."""

    def __init__(self, bus: Any, topic: Topic, final: tuple[int, ...], keep: int = 256):
        self.final, self.keep = final, keep
        self._book: dict[str, Any] = {}
        self._cond = threading.Condition()
        bus.subscribe(topic, self._on_status)

    def _on_status(self, st: Any) -> None:
        if st.goal_id and st.state in self.final:
            with self._cond:
                self._book[st.goal_id] = st
                if len(self._book) > self.keep:
                    self._book.pop(next(iter(self._book)))
                self._cond.notify_all()

    def take(self, goal_id: str, timeout_s: float) -> Any:
        """The final status of `goal_id`, waiting up to `timeout_s` for it; None if none came."""
        with self._cond:
            self._cond.wait_for(lambda: goal_id in self._book, timeout_s)
            return self._book.pop(goal_id, None)


@dataclass
class GoalHandle:
    goal_id: m.UUID
    accepted: bool
    stamp: m.Time


class ActionClient:
    """Sends goals to one action's server and waits for their results."""

    def __init__(self, bus: Any, action: Action, on_feedback: Callable[[m.UUID, Any], None] | None = None):
        self.bus, self.action = bus, action
        self.send_goal_client = bus.client(action.send_goal)
        self.result_client = bus.client(action.get_result)
        self.cancel_client = bus.client(action.cancel_goal)
        self.on_feedback = on_feedback
        if on_feedback is not None:
            bus.subscribe(action.feedback, lambda fb: on_feedback(fb.goal_id, fb.feedback))

    def send(self, goal: Any, timeout_s: float, server_wait_s: float | None = None) -> GoalHandle:
        """Send a goal: the server's answer within `timeout_s` (a server answers at once), after
        waiting up to `server_wait_s` (default `timeout_s`) for a server to be there."""
        uuid = m.UUID(np.frombuffer(os.urandom(16), dtype=np.uint8).copy())
        resp = self.send_goal_client.call(self.action.type.send_goal_request(uuid, goal),
                                          self.action.type.send_goal_response, timeout_s, server_wait_s=server_wait_s)
        return GoalHandle(uuid, resp.accepted, resp.stamp)

    def result(self, handle: GoalHandle, timeout_s: float,
               interrupted: Callable[[], bool] | None = None) -> tuple[int, Any]:
        resp = self.result_client.call(self.action.type.get_result_request(handle.goal_id),
                                       self.action.type.get_result_response, timeout_s, interrupted)
        return resp.status, resp.result

    def cancel(self, handle: GoalHandle, timeout_s: float) -> m.CancelGoalResponse:
        """Cancel a goal; TimeoutError at once when its server is gone (it runs nothing then)."""
        resp: m.CancelGoalResponse = self.cancel_client.call(m.CancelGoalRequest(m.GoalInfo(handle.goal_id)),
                                                             m.CancelGoalResponse, timeout_s, server_wait_s=0.0)
        return resp
