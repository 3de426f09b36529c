"""The running system live in Foxglove (`mason view --foxglove`): every recorded topic as a channel of
the Foxglove SDK's WebSocket server.

Payloads are forwarded as the CDR they arrive in, never decoded, stamped with the run's clock, and a
slow client never holds up the bus (the SDK drops its oldest). Channels, time, latched topics and
how it is tested: docs/foxglove.md.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from shared import config as config_mod
from shared import messages, nodes, service, topics
from shared.recording.format import channel_topic, stamp_kind
from shared.topics import Topic

log = logging.getLogger("mason.view.foxglove")
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
TIME_PERIOD_S = 0.05           # how often the server's clock is sent to the clients
NOTE_PERIOD_S = 5.0            # how often the count of forwarded messages is logged


@dataclass(frozen=True)
class ChannelSpec:
    """One Foxglove channel: a topic of the table as a recording names and describes it."""
    key: str            # the bus name relative to the namespace, `joint_states`
    topic: str          # the channel's topic, `/joint_states`
    schema_name: str    # `sensor_msgs/msg/JointState`
    schema: str         # its ros2msg text, as the recorder writes it
    latched: bool       # transient local: kept and sent again to a client that subscribes later
    stamp: str          # where the stamp is (shared.recording.format.stamp_kind): "first", "first item" or ""


def channel_specs(table: Iterable[Topic] = nodes.RECORDER.subscribes) -> tuple[ChannelSpec, ...]:
    """The channels of the topics the recorder records, in the table's order."""
    return tuple(ChannelSpec(t.key, channel_topic(t.key), t.type_name, messages.schema_text(t.msgtype),
                             t.qos.durability == "transient_local", stamp_kind(t.msgtype)) for t in table)


class RunClock:
    """The run's time from the messages' stamps: each stamped message moves it to its stamp, and an
    unstamped one (or one stamped zero, "not set") is sent at the latest stamp seen."""

    def __init__(self) -> None:
        self.now_ns = 0

    def log_time_ns(self, spec: ChannelSpec, data: bytes) -> int:
        if spec.stamp:
            stamp = messages.stamp_ns_of(data, spec.stamp == "first item")
            if stamp is not None and stamp > 0:
                self.now_ns = max(self.now_ns, stamp)
                return stamp
        return self.now_ns


class Forwarder:
    """What the shell does with payloads and subscriptions, without the SDK's server or the bus:
    times each payload, keeps the latest one of a latched topic, passes it to `send(key, data,
    log_time_ns)`, and counts the clients of each channel, so the shell listens on the bus only to
    what someone watches (as foxglove_bridge does), besides the latched topics and the clock."""

    def __init__(self, specs: Iterable[ChannelSpec], send: Callable[[str, bytes, int], None]):
        self.specs = {s.key: s for s in specs}
        self.by_topic = {s.topic: s for s in self.specs.values()}
        self.send = send
        self.clock = RunClock()
        self.latched: dict[str, tuple[bytes, int]] = {}
        self.clients: Counter[str] = Counter()   # key -> subscribed clients
        self.forwarded = 0
        self._lock = threading.Lock()   # bus callbacks of several topics run on several threads

    def always(self, key: str) -> bool:
        """Listened to from the start: a latched topic's message must be there for a later client,
        and the clock must run whatever is watched."""
        return self.specs[key].latched or key == topics.CLOCK.key

    def payload(self, key: str, data: bytes) -> None:
        spec = self.specs[key]
        with self._lock:
            t_ns = self.clock.log_time_ns(spec, data)
            if spec.latched:
                self.latched[key] = (data, t_ns)
            self.forwarded += 1
        self.send(key, data, t_ns)

    def subscribed(self, topic: str) -> str | None:
        """A client subscribed to `topic`: a latched topic's kept message goes out again. Returns
        the key to start listening to (its first client), else None."""
        spec = self.by_topic.get(topic)
        if spec is None:
            return None
        with self._lock:
            self.clients[spec.key] += 1
            first = self.clients[spec.key] == 1
            kept = self.latched.get(spec.key)
        if kept is not None:
            self.send(spec.key, *kept)
        return spec.key if first and not self.always(spec.key) else None

    def unsubscribed(self, topic: str) -> str | None:
        """A client unsubscribed from `topic` (or left). Returns the key to stop listening to (its
        last client gone), else None."""
        spec = self.by_topic.get(topic)
        if spec is None:
            return None
        with self._lock:
            if self.clients[spec.key] == 0:
                return None
            self.clients[spec.key] -= 1
            last = self.clients[spec.key] == 0
        return spec.key if last and not self.always(spec.key) else None


def serve(cfg: config_mod.Config, host: str, port: int, stop: threading.Event) -> int:
    """The shell: the SDK's server, one channel per spec, the bus subscriptions, the clock's broadcast."""
    import foxglove
    import zenoh
    from foxglove.websocket import Capability, ServerListener

    from shared.bus import Bus

    if not 0 <= port <= 65535:
        print(f"view: error: --port {port} is not a TCP port (0-65535; 0 takes a free one)", file=sys.stderr)
        return 2
    specs = channel_specs()
    ctx = foxglove.Context()
    channels = {s.key: foxglove.Channel(s.topic, schema=foxglove.Schema(name=s.schema_name, encoding=SCHEMA_ENCODING,
                                                                           data=s.schema.encode()),
                                        message_encoding=MESSAGE_ENCODING, context=ctx) for s in specs}
    fwd = Forwarder(specs, lambda key, data, t_ns: channels[key].log(data, log_time=t_ns))

    bus: Bus | None = None
    subs: dict[str, Any] = {}        # key -> its zenoh subscriber
    subs_lock = threading.Lock()     # the SDK's callbacks and the main thread declare and undeclare

    def on_sample(sample: zenoh.Sample, key: str) -> None:
        fwd.payload(key, sample.payload.to_bytes())

    def listen(key: str) -> None:
        with subs_lock:
            if bus is None or key in subs:
                return
            # the table's type only (its hash is in the key): the bytes must fit the schema
            expr, cb = bus.key(topics.BY_KEY[key]), lambda sample, k=key: on_sample(sample, k)
            if fwd.specs[key].latched:   # with the publisher's cache: what it sent before this view started
                subs[key] = zenoh.ext.declare_advanced_subscriber(
                    bus.session, expr, cb, history=zenoh.ext.HistoryConfig(detect_late_publishers=True))
            else:
                subs[key] = bus.session.declare_subscriber(expr, cb)

    def stop_listening(key: str) -> None:
        with subs_lock:
            sub = subs.pop(key, None)
        if sub is not None:
            sub.undeclare()

    class Listener(ServerListener):
        def on_subscribe(self, client: Any, channel: Any) -> None:
            key = fwd.subscribed(channel.topic)
            if key is not None:
                listen(key)

        def on_unsubscribe(self, client: Any, channel: Any) -> None:
            key = fwd.unsubscribed(channel.topic)
            if key is not None:
                stop_listening(key)

    try:
        server = foxglove.start_server(name=f"mason {cfg.run.name}", host=host, port=port, context=ctx,
                                       server_listener=Listener(), capabilities=[Capability.Time])
    except RuntimeError as exc:   # the port is taken, or the host is not an address of this machine
        print(f"view: error: cannot serve Foxglove on {host}:{port}: {exc}", file=sys.stderr)
        return 2
    try:
        with Bus.for_tool(cfg.bus, "view") as bus:
            for s in specs:
                if fwd.always(s.key) or fwd.clients[s.key]:   # a client may have come before the bus
                    listen(s.key)
            log.info("ready: Foxglove WebSocket server on ws://%s:%d, %d channels; Ctrl-C stops",
                     host, server.port, len(specs))
            sent_ns, next_note = -1, time.monotonic() + NOTE_PERIOD_S
            while not stop.wait(TIME_PERIOD_S):
                if fwd.clock.now_ns != sent_ns:
                    sent_ns = fwd.clock.now_ns
                    server.broadcast_time(sent_ns)
                if time.monotonic() > next_note:
                    log.info("forwarded %d messages", fwd.forwarded)
                    next_note = time.monotonic() + NOTE_PERIOD_S
            server.stop()   # no client's callback after this, while the bus is still open
            for key in list(subs):
                stop_listening(key)
    finally:
        server.stop()
    log.info("stopped after %d messages", fwd.forwarded)
    return 0


def main(config: str, host: str, port: int) -> int:
    """`mason view --foxglove`: load the launch file, serve until SIGINT or SIGTERM."""
    try:
        cfg = config_mod.load(config)
    except config_mod.ConfigError as exc:
        print(f"view: error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    service.stop_on_signals(stop)
    return serve(cfg, host, port, stop)
