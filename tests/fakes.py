"""Stand-ins for what the services' shells use of shared.bus.Bus, in memory, for tests without
Zenoh: the planner's shell (tests/test_planner_peers.py) and the recorder's (tests/test_recorder.py)."""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import numpy as np

from shared import config as config_mod
from shared import rmw, topics
from shared.actions import Action
from shared.bus import Bus, Latest
from shared.messages import UUID


class FakePublisher:
    """A publisher that keeps what it is given (`sent`) and tells the bus's `on_put`."""

    def __init__(self, bus: FakeBus, topic: topics.Topic):
        self.bus, self.topic = bus, topic
        self.sent: list[Any] = []

    def put(self, msg: Any) -> None:
        with self.bus.lock:
            self.sent.append(msg)
        if self.bus.on_put is not None:
            self.bus.on_put(self.topic, msg)


class FakeBus:
    """What the shells use of shared.bus.Bus: what they publish is kept per topic (one publisher per
    topic, `publishers`); `deliver` plays a message to its subscribers, `peer` a liveliness change,
    `send_goal` a goal to an action server; the raw subscriptions, graph declarations and the
    node token's announce and withdraw are noted for the recorder's tests."""

    wait_for = Bus.wait_for   # the real bounded wait, on this bus's slots

    def __init__(self, cfg: config_mod.Config | None = None, service: str = "planner"):
        self.cfg = (cfg or config_mod.Config()).bus
        self.service = service
        self.lock = threading.Lock()
        self.publishers: dict[str, FakePublisher] = {}
        self.subs: dict[str, list[Callable[[Any], None]]] = defaultdict(list)
        self.watchers: list[Callable[[str, bool], None]] = []
        self.servers: dict[str, Callable[[Any, Callable[[Any], None]], None]] = {}
        self.on_put: Callable[[topics.Topic, Any], None] | None = None   # a peer reacting to what is sent
        # the recorder's raw side
        self.callbacks: list[Callable[[Any], None]] = []
        self.subscribed: list[str] = []
        self.declared: list[topics.Topic] = []
        self.graph_watchers: list[Callable[..., None]] = []
        self.graph_subscriptions: list[tuple[str, str]] = []
        self.announced_after: list[str] | None = None   # the raw subscriptions when the node announced itself
        self.withdrawn_at: float | None = None          # time.monotonic() when it took its token back

    # --- publishing and subscribing ---
    def publisher(self, topic: topics.Topic) -> FakePublisher:
        with self.lock:
            return self.publishers.setdefault(topic.key, FakePublisher(self, topic))

    latched_publisher = publisher

    def published(self, topic: topics.Topic) -> list[Any]:
        with self.lock:
            pub = self.publishers.get(topic.key)
            return list(pub.sent) if pub is not None else []

    def subscribe(self, topic: topics.Topic, callback: Callable[[Any], None]) -> None:
        self.subs[topic.key].append(callback)

    def latest(self, topic: topics.Topic) -> Latest[Any]:
        slot: Latest[Any] = Latest()
        self.subscribe(topic, slot.put)
        return slot

    def newest(self, topic: topics.Topic) -> Latest[Any]:
        """Bus.newest reads as a Latest does; here every delivered message counts."""
        return self.latest(topic)

    def deliver(self, topic: topics.Topic, msg: Any) -> None:
        for cb in self.subs[topic.key]:
            cb(msg)

    # --- services and actions ---
    def serve(self, service: topics.Topic, handler: Callable[[Any, Callable[[Any], None]], None]) -> None:
        self.servers[service.key] = handler

    def send_goal(self, action: Action, goal: Any, name: str) -> str:
        """Send a goal as an action client would; returns its id (from `name`). The server must accept it."""
        uuid = UUID(np.frombuffer(name.encode().ljust(16, b"\0"), np.uint8).copy())
        replies: list[Any] = []
        self.servers[action.send_goal.key](action.type.send_goal_request(uuid, goal), replies.append)
        assert replies and replies[0].accepted, f"goal {name} refused"
        return uuid.hex

    # --- the graph ---
    def watch_services(self, on_change: Callable[[str, bool], None]) -> None:
        self.watchers.append(on_change)

    def peer(self, name: str, alive: bool) -> None:
        for w in self.watchers:
            w(name, alive)

    def watch_graph(self, on_change: Callable[..., None]) -> None:
        self.graph_watchers.append(on_change)

    def relative(self, key: str) -> str | None:
        return rmw.relative_name("", key)

    def subscribe_raw(self, key_expr: str, callback: Callable[[Any], None]) -> None:
        self.subscribed.append(key_expr)
        self.callbacks.append(callback)

    def declare_subscriptions(self, declared: Any) -> None:
        self.declared = list(declared)

    def declare_graph_subscription(self, name: str, type_name: str, type_hash: str) -> None:
        self.graph_subscriptions.append((name, type_name))

    def announce(self) -> None:
        self.announced_after = list(self.subscribed)
        self.withdrawn_at = None

    def withdraw(self) -> None:
        self.withdrawn_at = time.monotonic()
