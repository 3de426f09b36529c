"""The bus: Zenoh sessions, typed publishers and subscribers, waiting for peers.

Default topology (see README): one small router process listens on tcp/127.0.0.1:7447; every
service is a Zenoh peer that connects to it, learns the other peers from it by gossip and then
talks to them directly, so the router is only on the path for discovery. Services may start in any
order: each waits, bounded by `bus.wait_timeout_s`, for the topics it needs.

Secure mode (`bus.tls.enabled`, README: Secure mode): the services are clients of the router over
TLS with mutual authentication, each presenting its own certificate, and the router applies the
access control of shared/security.py to every message, since every message passes it.
"""

from __future__ import annotations

import itertools
import json
import logging
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any, Callable, Generic, TypeVar

import zenoh

from shared import security
from shared.config import BusConfig, ConfigError
from shared.topics import Topic

log = logging.getLogger("mason.bus")
T = TypeVar("T")


def zenoh_config(cfg: BusConfig, *, router: bool = False, identity: str = "") -> zenoh.Config:
    """The session's Zenoh configuration. In secure mode (`bus.tls.enabled`) it presents the
    certificate of `identity` (default: the router's, or the tools' for a client); see shared/security.py."""
    zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps("router" if router else cfg.mode))
    if router:
        zc.insert_json5("listen/endpoints", json.dumps(cfg.router_listen))
    else:
        zc.insert_json5("connect/endpoints", json.dumps(cfg.connect))
        if cfg.mode == "peer":
            zc.insert_json5("listen/endpoints", json.dumps(cfg.listen))
    zc.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    zc.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close",
                    json.dumps(int(cfg.block_timeout_s * 1e6)))
    if cfg.tls.enabled:
        identity = identity or ("router" if router else security.TOOLS)
        for key, value in security.zenoh_settings(tls_files(cfg, identity), router=router, prefix=cfg.prefix,
                                                  access_control=cfg.tls.acl,
                                                  connect_timeout_ms=int(cfg.wait_timeout_s * 1000)).items():
            zc.insert_json5(key, json.dumps(value))
    return zc


def tls_files(cfg: BusConfig, identity: str) -> security.TlsFiles:
    """The CA, certificate and key of `identity`; ConfigError naming the file that is missing."""
    cert, key = security.cert_paths(cfg.tls.certs_path, identity)
    for what, p in (("CA certificate (bus.tls.ca)", cfg.tls.ca_path), (f"certificate of identity {identity!r}", cert),
                    (f"private key of identity {identity!r}", key)):
        if not p.is_file():
            raise ConfigError(f"bus.tls: the {what} {p} does not exist; generate test certificates with `just certs`")
    return security.TlsFiles(cfg.tls.ca_path, cert, key)


@dataclass
class Latest(Generic[T]):
    """Latest value wins: a slot the bus thread fills and a worker waits on."""

    value: T | None = None
    sender: str = ""
    count: int = 0
    received_s: float = 0.0   # time.perf_counter() when the value arrived
    _cond: threading.Condition = field(default_factory=threading.Condition)

    def put(self, value: T, sender: str = "") -> None:
        t = time.perf_counter()
        with self._cond:
            self.value, self.sender, self.received_s = value, sender, t
            self.count += 1
            self._cond.notify_all()

    def wait_newer(self, seen: int, timeout_s: float) -> tuple[T | None, int]:
        """Block until a value newer than count `seen` arrives: (value, count), or (None, seen) when
        none came in time, so an old value is never mistaken for news."""
        with self._cond:
            if not self._cond.wait_for(lambda: self.count > seen, timeout_s):
                return None, seen
            return self.value, self.count


def fault_kind(exc: Exception) -> str:
    """A short, stable name for what was wrong with a message (offsets and values left out)."""
    text = str(exc)
    for needle, kind in (("truncated", "truncated"), ("not little-endian", "bad encapsulation"),
                         ("sequence length", "bad length"), ("NUL", "bad string"), ("UTF-8", "bad string"),
                         ("trailing", "trailing bytes"), ("not finite", "not finite"), ("outside", "out of limits"),
                         ("joint", "wrong joints"), ("values for", "wrong lengths")):
        if needle in text:
            return kind
    return type(exc).__name__


class Publisher:
    def __init__(self, session: zenoh.Session, key: str, topic: Topic):
        self.topic = topic
        self.key = key
        self._pub = session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,  # never drop a command or a record
            priority=zenoh.Priority.REAL_TIME if topic.realtime else zenoh.Priority.DATA,
            # Not express: an express put writes the socket on the caller's thread, which measured
            # 2x the CPU per round trip of a queued put on 2 cores and no lower latency (bench/bus.py
            # runs both); the transmit task sends a queued sample at once when the link is idle.
            express=False,
            reliability=zenoh.Reliability.RELIABLE,
        )
        # Every sample carries (this publisher's id, its sequence number) as zenoh source info, so the
        # recorder can tell a lost message from a quiet publisher (zenoh sets none unless asked).
        self._id = self._pub.id
        self._sn = itertools.count()   # next() is atomic under the GIL: safe from several threads

    def put(self, msg: Any) -> None:
        self.put_bytes(msg.encode())

    def put_bytes(self, data: bytes) -> None:
        self._send(data, next(self._sn) & 0xFFFFFFFF)

    def _send(self, data: bytes, sn: int) -> None:
        self._pub.put(data, source_info=zenoh.SourceInfo(self._id, sn))

    def matched(self) -> bool:
        """True once a subscriber somewhere on the bus matches this key (a player waits for it)."""
        return bool(self._pub.matching_status.matching)


class LoopSender:
    """What lets a real-time loop (the sim's, the servo bridge's) publish without ever waiting on the
    bus. A blocked put (a cut link, a stopped subscriber: BLOCK waits up to bus.block_timeout_s)
    would stop the loop, and with it the physics or the servo bridge's watchdog; so the loop only
    queues the encoded bytes and this sender's thread does the waiting, in the loop's order. The
    queue holds `max_queue` messages; when the bus has taken none for that long the oldest go,
    counted per topic in `dropped`. Sequence numbers are taken when queued, so a dropped message is
    a gap the recorder sees and writes down."""

    def __init__(self, max_queue: int):
        self.max_queue = max_queue
        self.dropped: Counter[str] = Counter()
        self.failed_puts = 0
        self._queue: deque[tuple[Publisher, bytes, int]] = deque()
        self._cond = threading.Condition()
        self._closing = False
        self._thread = threading.Thread(target=self._run, name="loop-sender", daemon=True)
        self._thread.start()

    def put(self, pub: Publisher, data: bytes, sn: int) -> None:
        with self._cond:
            if len(self._queue) >= self.max_queue:
                old = self._queue.popleft()[0].topic.key
                self.dropped[old] += 1
                if sum(self.dropped.values()) == 1:
                    log.warning("the bus took nothing for %d messages; dropping the oldest so the loop keeps its "
                                "period (counted per topic; the recording shows the gap)", self.max_queue)
            self._queue.append((pub, data, sn))
            self._cond.notify()

    def queued(self) -> int:
        return len(self._queue)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._queue or self._closing)
                if not self._queue:
                    return
                pub, data, sn = self._queue.popleft()
            try:
                pub._send(data, sn)
            except zenoh.ZError as exc:   # one refused put must not end the sending of every later one
                with self._cond:
                    self.dropped[pub.topic.key] += 1
                    self.failed_puts += 1
                if self.failed_puts == 1 and not self._closing:
                    log.error("%s: a put failed (%s); counted as dropped, sending on (further ones are only "
                              "counted)", pub.topic.key, exc)

    def close(self, timeout_s: float) -> None:
        """Send what is queued, waiting at most `timeout_s`, then stop."""
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join(timeout_s)
        if self._queue:
            log.warning("%d queued messages were not sent: the bus took none for %.0f s at close",
                        len(self._queue), timeout_s)


class LoopPublisher(Publisher):
    """A publisher whose put only queues for the bus's LoopSender and returns."""

    def __init__(self, session: zenoh.Session, key: str, topic: Topic, sender: LoopSender):
        super().__init__(session, key, topic)
        self._sender = sender

    def put_bytes(self, data: bytes) -> None:
        self._sender.put(self, data, next(self._sn) & 0xFFFFFFFF)


class Bus:
    """One service's Zenoh session: typed pub/sub on the topic table, liveliness, drop counters."""

    def __init__(self, cfg: BusConfig, service: str, *, announce: bool = True, identity: str | None = None):
        self.cfg = cfg
        self.service = service
        # secure mode: the certificate this session presents (a service's own, else the tools')
        self.identity = identity or security.identity_for(service)
        self.session = zenoh.open(zenoh_config(cfg, identity=self.identity))
        self.dropped: Counter[str] = Counter()   # "topic: reason" -> count of rejected messages
        self._subs: list[Any] = []
        self._sender: LoopSender | None = None   # made by the first loop_publisher
        self._token: Any = None
        self.closed = False
        if announce:
            self.announce()
        awaited = [s for s in cfg.await_services if s != service]
        if awaited:
            missing = self.wait_alive(awaited, cfg.wait_timeout_s)
            if missing:
                log.warning("going on without %s after %.0f s (bus.await_services)", sorted(missing), cfg.wait_timeout_s)

    def announce(self) -> None:
        """Declare this service's liveliness token. A service that must be listening before others
        talk (the recorder) announces only once its subscribers are declared."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.key(f"alive/{self.service}"))

    def wait_alive(self, services: list[str], timeout_s: float) -> set[str]:
        """Wait until every named service's token is visible; returns those still missing."""
        deadline = time.monotonic() + timeout_s
        missing = set(services)
        next_note = time.monotonic() + 2.0
        while missing and time.monotonic() < deadline:
            missing -= self.alive_services()
            if missing and time.monotonic() > next_note:
                log.info("waiting for %s to be on the bus", sorted(missing))
                next_note = time.monotonic() + 5.0
            if missing:
                time.sleep(0.02)
        return missing

    def key(self, relative: str) -> str:
        return f"{self.cfg.prefix}/{relative}"

    def relative(self, key: str) -> str:
        return key[len(self.cfg.prefix) + 1:] if key.startswith(self.cfg.prefix + "/") else key

    def publisher(self, topic: Topic) -> Publisher:
        return Publisher(self.session, self.key(topic.key), topic)

    def loop_publisher(self, topic: Topic) -> LoopPublisher:
        """A publisher whose put never blocks the calling loop (see LoopSender)."""
        if self._sender is None:
            self._sender = LoopSender(self.cfg.loop_queue_messages)
        return LoopPublisher(self.session, self.key(topic.key), topic, self._sender)

    def unsent(self) -> Counter[str]:
        """Messages of the loop publishers dropped because the bus took none for a whole queue, by topic."""
        return self._sender.dropped if self._sender is not None else Counter()

    def drop(self, topic: Topic, exc: Exception) -> None:
        """Count a refused message by topic and kind of fault; say so once per kind, not per message
        (a flood of garbage must not become a flood of log lines)."""
        key = f"{topic.key}: {fault_kind(exc)}"
        self.dropped[key] += 1
        if self.dropped[key] == 1:
            log.warning("dropped a message on %s: %s (further ones of this kind are only counted)", topic.key, exc)

    def subscribe(self, topic: Topic, callback: Callable[[Any], None]) -> None:
        """Call `callback(msg)` on the bus thread for every message that decodes. A payload that does
        not decode, or that the callback refuses with a ValueError, is dropped and counted."""

        def on_sample(sample: zenoh.Sample) -> None:
            if self.closed:
                return
            try:
                callback(topic.type.decode(sample.payload.to_bytes()))
            except ValueError as exc:   # DecodeError and the cores' validation errors
                self.drop(topic, exc)
            except zenoh.ZError:
                if not self.closed:      # a reply published as the session closes is moot
                    raise

        self._subs.append(self.session.declare_subscriber(self.key(topic.key), on_sample))

    def subscribe_raw(self, key_expr: str, callback: Callable[[zenoh.Sample], None]) -> None:
        self._subs.append(self.session.declare_subscriber(self.key(key_expr), callback))

    def latest(self, topic: Topic) -> Latest[Any]:
        slot: Latest[Any] = Latest()
        self.subscribe(topic, slot.put)
        return slot

    def wait_for(self, slot: Latest[Any], what: str, timeout_s: float | None = None,
                 stop: threading.Event | None = None) -> Any:
        """The first value in `slot`, waiting at most bus.wait_timeout_s with a clear message."""
        timeout_s = self.cfg.wait_timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout_s
        next_note = time.monotonic() + 2.0
        while slot.count == 0:
            if stop is not None and stop.is_set():
                raise InterruptedError(f"{self.service}: stopped while waiting for {what}")
            now = time.monotonic()
            if now > deadline:
                raise TimeoutError(f"{self.service}: no {what} after {timeout_s:.0f} s; "
                                   f"is it running and on the same bus (prefix {self.cfg.prefix!r}, connect {self.cfg.connect})?")
            if now > next_note:
                log.info("waiting for %s", what)
                next_note = now + 5.0
            slot.wait_newer(0, 0.1)
        return slot.value

    def watch_services(self, on_change: Callable[[str, bool], None]) -> None:
        """Call `on_change(service, alive)` whenever a service's liveliness token appears or goes
        (a crashed process loses its token when its session times out or its link drops)."""

        def on_token(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            on_change(name, sample.kind == zenoh.SampleKind.PUT)

        self._subs.append(self.session.liveliness().declare_subscriber(self.key("alive/*"), on_token, history=True))

    def alive_services(self) -> set[str]:
        replies = self.session.liveliness().get(self.key("alive/*"), timeout=1.0)
        return {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok is not None}

    def close(self) -> None:
        if self._sender is not None:   # what the loop queued still goes out, unless the bus is stuck
            self._sender.close(timeout_s=2.0)
        self.closed = True
        for s in self._subs:
            s.undeclare()
        self._subs.clear()
        if self._token is not None:
            self._token.undeclare()
        self.session.close()

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_router(cfg: BusConfig, stop: threading.Event) -> None:
    """The discovery router of the default topology (in secure mode also the carrier of every message
    and the place the access control is applied); runs until `stop` is set."""
    with zenoh.open(zenoh_config(cfg, router=True)):
        secure = (" (TLS, mutual authentication, access control " + ("on" if cfg.tls.acl else "OFF") + ")"
                  if cfg.tls.enabled else "")
        log.info("router listening on %s%s", ", ".join(cfg.router_listen), secure)
        stop.wait()
