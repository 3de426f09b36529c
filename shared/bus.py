"""The bus: Zenoh sessions, typed publishers and subscribers, waiting for peers, all in rmw_zenoh's
wire format, so every service is a ROS 2 node on the wire (shared/rmw.py, README: With ROS 2).

Each session is one ROS 2 node with its graph tokens; every sample carries rmw_zenoh's attachment,
from which the recorder tells a lost message from a quiet publisher. Topology (a router for
discovery, peers talking directly; in secure mode TLS clients through the router): README, Bus and
Secure mode. Services start in any order and wait, bounded by `bus.wait_timeout_s`, for what they need.
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import zenoh
import zenoh.ext

from shared import nodes, rmw, security
from shared.config import BusConfig, ConfigError
from shared.messages import Message
from shared.topics import DIAGNOSTICS, Topic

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
        for key, value in security.zenoh_settings(tls_files(cfg, identity), router=router, bus=cfg,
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


class Sampled(Generic[T]):
    """The newest message of a topic, taken when read: Zenoh keeps only the newest sample (a ring
    of one) and no Python runs per message. For a reader that wants where things are now, not every
    step, of a fast topic (the planner of /joint_states at 1 kHz): each message delivered to a
    callback costs a thread's wake-up and a decode, CPU the loop's processes share.

    Reads as a Latest does, except that `count` counts the messages taken, each newer than the last
    one read, not every one that came. A payload that does not decode is dropped and counted."""

    POLL_S = 0.002   # how often wait_newer looks again (zenoh's ring has no timed receive)

    def __init__(self, take: Callable[[], zenoh.Sample | None], decode: Callable[[bytes], T],
                 on_error: Callable[[Exception], None]):
        self._try_recv, self._decode, self._on_error = take, decode, on_error
        self._value: T | None = None
        self._count = 0
        self._lock = threading.Lock()

    def _take(self) -> None:
        with self._lock:
            try:
                sample = self._try_recv()
            except zenoh.ZError:   # the session closed under a late reader: the last value stands
                return
            if sample is None:
                return
            try:
                self._value = self._decode(sample.payload.to_bytes())
            except ValueError as exc:
                self._on_error(exc)
                return
            self._count += 1

    @property
    def value(self) -> T | None:
        self._take()
        return self._value

    @property
    def count(self) -> int:
        self._take()
        return self._count

    def wait_newer(self, seen: int, timeout_s: float) -> tuple[T | None, int]:
        """Block until a value newer than count `seen` is there: (value, count), or (None, seen)
        when none came in time."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._take()
            if self._count > seen:
                return self._value, self._count
            left = deadline - time.monotonic()
            if left <= 0:
                return None, seen
            time.sleep(min(self.POLL_S, left))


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
    def __init__(self, session: zenoh.Session, key: str, topic: Topic, gid: bytes | None = None):
        self.topic = topic
        self.key = key
        self._pub = self._declare(session, key, topic)
        # rmw_zenoh's publisher GID: 16 bytes that name this publisher in every attachment (the bus
        # derives it from the publisher's graph token, as rmw_zenoh does)
        self.gid = gid or os.urandom(rmw.GID_BYTES)
        self._sn = itertools.count(1)
        # numbered and sent as one step, so a publisher shared by several threads (the state
        # publisher's /tf) still sends its numbers in order: a subscriber sees no false gap
        self._order = threading.Lock()

    @staticmethod
    def _declare(session: zenoh.Session, key: str, topic: Topic) -> Any:
        return session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,  # never drop a command or a record
            priority=zenoh.Priority.REAL_TIME if topic.realtime else zenoh.Priority.DATA,
            # Not express: an express put writes the socket on the caller's thread, which measured
            # 2x the CPU per round trip of a queued put on 2 cores and no lower latency (bench/bus.py
            # runs both); the transmit task sends a queued sample at once when the link is idle.
            express=False,
            reliability=zenoh.Reliability.RELIABLE,
        )

    def put(self, msg: Any) -> None:
        self.put_bytes(msg.encode())

    def put_bytes(self, data: bytes) -> None:
        with self._order:
            self._send(data, next(self._sn), time.time_ns())

    def _send(self, data: bytes, sn: int, stamp_ns: int) -> None:
        self._pub.put(data, attachment=rmw.attachment(sn, stamp_ns, self.gid))

    def matched(self) -> bool:
        """True once a subscriber somewhere on the bus matches this key (a player waits for it)."""
        return bool(self._pub.matching_status.matching)


class LatchedPublisher(Publisher):
    """A transient-local publisher (/robot_description, an action's status): zenoh's advanced
    publisher keeps the last `depth` samples for a subscriber that joins later, as rmw_zenoh's does
    (publisher detection, a cache, sporadic heartbeats for miss detection)."""

    @staticmethod
    def _declare(session: zenoh.Session, key: str, topic: Topic) -> Any:
        return zenoh.ext.declare_advanced_publisher(
            session, key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE,
            cache=zenoh.ext.CacheConfig(max(1, topic.qos.depth)), publisher_detection=True,
            sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=0.5))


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
        self._queue: deque[tuple[Publisher, bytes, int, int]] = deque()
        self._cond = threading.Condition()
        self._closing = False
        self._thread = threading.Thread(target=self._run, name="loop-sender", daemon=True)
        self._thread.start()

    def put(self, pub: Publisher, data: bytes, sn: int, stamp_ns: int) -> None:
        with self._cond:
            if len(self._queue) >= self.max_queue:
                old = self._queue.popleft()[0].topic.key
                self.dropped[old] += 1
                if sum(self.dropped.values()) == 1:
                    log.warning("the bus took nothing for %d messages; dropping the oldest so the loop keeps its "
                                "period (counted per topic; the recording shows the gap)", self.max_queue)
            self._queue.append((pub, data, sn, stamp_ns))
            self._cond.notify()

    def queued(self) -> int:
        return len(self._queue)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._queue or self._closing)
                if not self._queue:
                    return
                pub, data, sn, stamp_ns = self._queue.popleft()
            try:
                pub._send(data, sn, stamp_ns)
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

    def __init__(self, session: zenoh.Session, key: str, topic: Topic, sender: LoopSender, gid: bytes | None = None):
        super().__init__(session, key, topic, gid)
        self._sender = sender

    def put_bytes(self, data: bytes) -> None:
        self._sender.put(self, data, next(self._sn), time.time_ns())


class ServiceClient:
    """Calls a ROS 2 service (a get with target ALL_COMPLETE, as rmw_zenoh's clients do)."""

    def __init__(self, bus: Bus, service: Topic, gid: bytes):
        self.bus, self.service, self.gid = bus, service, gid
        self.key = bus.key(service)
        self._sn = itertools.count(1)
        # only to know whether a server is reachable yet: a query sent before the route to the
        # server exists gets no reply at all (a session that has just opened, a server starting)
        self._route = bus.session.declare_querier(self.key, target=zenoh.QueryTarget.ALL_COMPLETE)
        bus._subs.append(self._route)

    def wait_for_server(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        # zenoh's stub types matching_status as a bool; it is a MatchingStatus
        while not self._route.matching_status.matching:  # type: ignore[attr-defined]
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def call(self, request: Any, response_type: type[Message], timeout_s: float,
             interrupted: Callable[[], bool] | None = None, server_wait_s: float | None = None) -> Any:
        """The decoded response; TimeoutError when no server is reachable within `server_wait_s`
        (default `timeout_s`) or no reply came within `timeout_s` (or `interrupted()` turned true
        meanwhile: InterruptedError)."""
        if not self.wait_for_server(timeout_s if server_wait_s is None else server_wait_s):
            raise TimeoutError(f"no server of {self.bus.name(self.service.key)} reachable within {timeout_s:.0f} s; "
                               f"is it running?")
        replies = self.bus.session.get(self.key, payload=request.encode(), target=zenoh.QueryTarget.ALL_COMPLETE,
                                       consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s,
                                       attachment=rmw.attachment(next(self._sn), time.time_ns(), self.gid))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline + 0.5:
            if interrupted is not None and interrupted():
                raise InterruptedError(f"{self.service.key}: interrupted while waiting for the reply")
            try:
                reply = replies.recv() if interrupted is None else replies.try_recv()
            except zenoh.ZError:   # the query is over: every reply is in
                break
            if reply is None:
                time.sleep(0.005)
                continue
            if reply.ok is not None:
                return response_type.decode(reply.ok.payload.to_bytes())
            error = reply.err.payload.to_string() if reply.err is not None else ""
            if error == "Timeout":   # zenoh's own answer to a query nobody answered in time
                break
            raise ValueError(f"{self.service.key}: the server replied with an error: {error}")
        raise TimeoutError(f"no reply from {self.bus.name(self.service.key)} within {timeout_s:.0f} s; "
                           f"is its server running?")


class BusUnreachable(ConnectionError):
    """No router (nor any peer) answered at the configured endpoints."""


GOODBYE_S = 0.05   # for the goodbye to reach the others before the node's token goes


class Bus:
    """One service's Zenoh session as one ROS 2 node: typed pub/sub on the topic table, graph
    tokens, waiting for other nodes, drop counters."""

    def __init__(self, cfg: BusConfig, service: str, *, announce: bool = True, identity: str | None = None,
                 reach_router: bool = False):
        self.cfg = cfg
        self.service = service
        # secure mode: the certificate this session presents (a service's own, else the tools')
        self.identity = identity or security.identity_for(service)
        self.session = zenoh.open(zenoh_config(cfg, identity=self.identity))
        if reach_router:
            self._reach_router()
        self.zid = str(self.session.info.zid())
        self.dropped: Counter[str] = Counter()   # "topic: reason" -> count of rejected messages
        self._subs: list[Any] = []
        self._tokens: list[Any] = []             # graph tokens of this node's publishers and subscriptions
        self._sender: LoopSender | None = None   # made by the first loop_publisher
        self._ids = itertools.count()            # rmw_zenoh numbers a context's nodes and entities from 0
        self.node_id = next(self._ids)
        self._token: Any = None
        self.closed = False
        if announce:
            self.announce()
        awaited = [s for s in cfg.await_services if s != service]
        if awaited:
            missing = self.wait_alive(awaited, cfg.wait_timeout_s)
            if missing:
                log.warning("going on without %s after %.0f s (bus.await_services)", sorted(missing),
                            cfg.wait_timeout_s)

    @classmethod
    def for_tool(cls, cfg: BusConfig, name: str) -> Bus:
        """A tool's session: one line and exit code 1 within bus.connect_timeout_s when the router
        cannot be reached (a service instead keeps trying: its router may be starting)."""
        try:
            return cls(cfg, name, reach_router=True)
        except BusUnreachable as exc:
            raise SystemExit(f"mason {name}: {exc}") from None

    def _reach_router(self) -> None:
        if not self.cfg.connect:
            return
        deadline = time.monotonic() + self.cfg.connect_timeout_s
        while not (list(self.session.info.routers_zid()) or list(self.session.info.peers_zid())):
            if time.monotonic() > deadline:
                self.session.close()
                raise BusUnreachable(f"cannot reach the router at {', '.join(self.cfg.connect)} within "
                                     f"{self.cfg.connect_timeout_s:g} s (bus.connect_timeout_s); is it running "
                                     f"(`just up`, or `mason router`)?")
            time.sleep(0.02)

    def _entity(self, kind: str, topic: Topic | None = None, **endpoint: Any) -> rmw.Entity:
        """This node, or one of its endpoints: a topic of the table, or a name, type and hash given."""
        eid = self.node_id if kind == rmw.NODE else next(self._ids)
        if topic is not None:
            endpoint = dict(name=topic.key, type_name=topic.type_name, type_hash=topic.type_hash, qos=topic.qos)
        if endpoint:
            endpoint["name"] = self.name(endpoint["name"])
        return rmw.Entity(self.cfg.domain_id, self.zid, self.node_id, eid, kind, self.cfg.namespace, self.service,
                          **endpoint)

    def announce(self) -> None:
        """Declare this node's token: the node is in the ROS graph, and ready. A service that must be
        listening before others talk (the recorder) announces only once its subscribers are declared."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self._entity(rmw.NODE).token())

    def withdraw(self) -> None:
        """Take this node's token back: to the others it is gone (the recorder, once it cannot write)."""
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    def _declare_endpoint(self, kind: str, topic: Topic) -> rmw.Entity:
        entity = self._entity(kind, topic)
        self._tokens.append(self.session.liveliness().declare_token(entity.token()))
        return entity

    def wait_alive(self, services: list[str], timeout_s: float) -> set[str]:
        """Wait until every named node is in the graph; returns those still missing."""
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

    def name(self, relative: str) -> str:
        """The fully qualified ROS name of a topic name relative to the namespace."""
        return rmw.resolve(self.cfg.namespace, relative)

    def key(self, topic: Topic) -> str:
        """The data key of a topic's samples."""
        return rmw.data_key(self.cfg.domain_id, self.name(topic.key), topic.type_name, topic.type_hash)

    def relative(self, key: str) -> str | None:
        """The topic name, relative to the namespace, of a data key; None for another namespace or
        a key not in rmw_zenoh's format."""
        return rmw.relative_name(self.cfg.namespace, key)

    def publisher(self, topic: Topic) -> Publisher:
        return Publisher(self.session, self.key(topic), topic, self._declare_endpoint(rmw.PUBLISHER, topic).gid)

    def loop_publisher(self, topic: Topic) -> LoopPublisher:
        """A publisher whose put never blocks the calling loop (see LoopSender)."""
        if self._sender is None:
            self._sender = LoopSender(self.cfg.loop_queue_messages)
        return LoopPublisher(self.session, self.key(topic), topic, self._sender,
                             self._declare_endpoint(rmw.PUBLISHER, topic).gid)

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

        self._subs.append(self.session.declare_subscriber(self.key(topic), on_sample))
        self._declare_endpoint(rmw.SUBSCRIPTION, topic)

    def subscribe_raw(self, name_expr: str, callback: Callable[[zenoh.Sample], None]) -> None:
        """Every sample whose topic name, relative to the namespace, matches `name_expr` (a key
        expression such as `**` or `sim/bricks`), of any type."""
        head = self.cfg.namespace.lstrip("/")
        expr = "/".join(p for p in (str(self.cfg.domain_id), head, name_expr) if p)
        if not name_expr.endswith("**"):
            expr += "/*/*"   # the type and hash chunks

        def on_sample(sample: zenoh.Sample) -> None:
            if self.closed:   # samples still in flight as the session closes: their answers are moot
                return
            try:
                callback(sample)
            except zenoh.ZError:
                if not self.closed:
                    raise

        self._subs.append(self.session.declare_subscriber(expr, on_sample))

    def latched_publisher(self, topic: Topic) -> LatchedPublisher:
        """A publisher whose last `topic.qos.depth` samples a late subscriber still gets."""
        return LatchedPublisher(self.session, self.key(topic), topic, self._declare_endpoint(rmw.PUBLISHER, topic).gid)

    def serve(self, service: Topic, handler: Callable[[Any, Callable[[Any], None]], None]) -> None:
        """A ROS 2 service server (rmw_zenoh: a complete queryable on the service's key): for each
        request that decodes, `handler(request, reply)`; `reply(response)` may be called later, from
        any thread (an action's get_result answers when the goal ends). `service.type` is the
        request's class, `service.type_name` the service type (`pkg/srv/S`)."""
        key = self.key(service)
        pending: dict[int, zenoh.Query] = {}   # queries kept open until they are answered
        ids = itertools.count()
        lock = threading.Lock()

        def on_query(query: zenoh.Query) -> None:
            if self.closed:
                return
            try:
                att = rmw.parse_attachment(query.attachment.to_bytes() if query.attachment is not None else b"")
                request = service.type.decode(query.payload.to_bytes() if query.payload is not None else b"")
            except ValueError as exc:   # rmw_zenoh's servers too refuse a request without its attachment
                self.drop(service, exc)
                return
            qid = next(ids)
            with lock:
                pending[qid] = query

            def reply(response: Any) -> None:
                with lock:
                    q = pending.pop(qid, None)
                if q is None or self.closed:
                    return
                # the request's sequence number and the client's GID, so the client matches it up
                q.reply(key, response.encode(), attachment=rmw.attachment(att.sequence_number, time.time_ns(), att.gid))
                q.drop()

            handler(request, reply)

        self._subs.append(self.session.declare_queryable(key, on_query, complete=True))
        self._declare_endpoint(rmw.SERVICE, service)

    def client(self, service: Topic) -> ServiceClient:
        return ServiceClient(self, service, self._declare_endpoint(rmw.CLIENT, service).gid)

    def declare_graph_subscription(self, name: str, type_name: str, type_hash: str) -> None:
        """A subscription's graph token for a topic outside the table (the recorder's of another
        node's topic), with the type and hash its publisher announced."""
        e = self._entity(rmw.SUBSCRIPTION, name=name, type_name=type_name, type_hash=type_hash, qos=rmw.STREAM_QOS)
        self._tokens.append(self.session.liveliness().declare_token(e.token()))

    def watch_graph(self, on_change: Callable[[rmw.Entity, bool], None]) -> None:
        """Call `on_change(entity, alive)` for every graph token of the domain that comes or goes,
        those there already first."""

        def on_token(sample: zenoh.Sample) -> None:
            try:
                entity = rmw.parse_token(str(sample.key_expr))
            except rmw.WireError:
                return
            on_change(entity, sample.kind == zenoh.SampleKind.PUT)

        self._subs.append(self.session.liveliness().declare_subscriber(
            f"{rmw.LIVELINESS_ROOT}/{self.cfg.domain_id}/**", on_token, history=True))

    def declare_subscriptions(self, topics: Iterable[Topic]) -> None:
        """Graph tokens for topics this node takes through subscribe_raw (the recorder), so the ROS
        graph shows it among their subscribers."""
        for topic in topics:
            self._declare_endpoint(rmw.SUBSCRIPTION, topic)

    def latest(self, topic: Topic) -> Latest[Any]:
        slot: Latest[Any] = Latest()
        self.subscribe(topic, slot.put)
        return slot

    def newest(self, topic: Topic) -> Sampled[Any]:
        """The newest message of `topic` when read, nothing run per message (see Sampled)."""
        sub = self.session.declare_subscriber(self.key(topic), zenoh.handlers.RingChannel(1))
        self._subs.append(sub)
        self._declare_endpoint(rmw.SUBSCRIPTION, topic)
        return Sampled(sub.try_recv, topic.type.decode, lambda exc: self.drop(topic, exc))

    def wait_for(self, slot: Latest[Any] | Sampled[Any], what: str, timeout_s: float | None = None,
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
                raise TimeoutError(f"{self.service}: no {what} after {timeout_s:.0f} s; is it running and on the "
                                   f"same bus (domain {self.cfg.domain_id}, namespace {self.cfg.namespace or '/'!r}, "
                                   f"connect {self.cfg.connect})?")
            if now > next_note:
                log.info("waiting for %s", what)
                next_note = now + 5.0
            slot.wait_newer(0, 0.1)
        return slot.value

    def _nodes_key(self) -> str:
        return rmw.graph_key(self.cfg.domain_id, self.cfg.namespace, kind=rmw.NODE)

    def watch_services(self, on_change: Callable[[str, bool], None]) -> None:
        """Call `on_change(node, alive)` whenever a node of this namespace joins or leaves the graph
        (a crashed process loses its token when its session times out or its link drops)."""

        def on_token(sample: zenoh.Sample) -> None:
            try:
                entity = rmw.parse_token(str(sample.key_expr))
            except rmw.WireError:
                return
            on_change(entity.node, sample.kind == zenoh.SampleKind.PUT)

        self._subs.append(self.session.liveliness().declare_subscriber(self._nodes_key(), on_token, history=True))

    def alive_services(self) -> set[str]:
        """The names of the nodes in this namespace's graph now."""
        out = set()
        for r in self.session.liveliness().get(self._nodes_key(), timeout=1.0):
            if r.ok is not None:
                try:
                    out.add(rmw.parse_token(str(r.ok.key_expr)).node)
                except rmw.WireError:
                    pass
        return out

    def graph(self, timeout_s: float = 1.0) -> list[rmw.Entity]:
        """Every node and endpoint of this domain in the ROS graph now, mason's and any other ROS 2 node's."""
        out = []
        for r in self.session.liveliness().get(f"{rmw.LIVELINESS_ROOT}/{self.cfg.domain_id}/**", timeout=timeout_s):
            if r.ok is not None:
                try:
                    out.append(rmw.parse_token(str(r.ok.key_expr)))
                except rmw.WireError:
                    pass
        return out

    def goodbye(self) -> None:
        """Say on /diagnostics that this node leaves on purpose (shared/nodes.py `goodbye`)."""
        try:
            self.publisher(DIAGNOSTICS).put(nodes.goodbye(self.service))
            time.sleep(GOODBYE_S)
        except zenoh.ZError:
            pass   # the session is gone already: nobody to tell

    def close(self, goodbye: bool = True) -> None:
        """Leave the bus; `goodbye` (an orderly close of a node in the graph) says so first."""
        if self._sender is not None:   # what the loop queued still goes out, unless the bus is stuck
            self._sender.close(timeout_s=2.0)
        if goodbye and self._token is not None and not self.closed:
            self.goodbye()
        self.closed = True
        for s in self._subs:
            s.undeclare()
        self._subs.clear()
        for tok in self._tokens:
            tok.undeclare()
        self._tokens.clear()
        if self._token is not None:
            self._token.undeclare()
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        # an exception is no orderly leave, but the InterruptedError of a wait cut short by a stop is
        self.close(goodbye=exc_type is None or issubclass(exc_type, InterruptedError))


def run_router(cfg: BusConfig, stop: threading.Event) -> None:
    """The discovery router of the default topology (in secure mode also the carrier of every message
    and the place the access control is applied); runs until `stop` is set."""
    with zenoh.open(zenoh_config(cfg, router=True)):
        secure = (" (TLS, mutual authentication, access control " + ("on" if cfg.tls.acl else "OFF") + ")"
                  if cfg.tls.enabled else "")
        log.info("router listening on %s%s", ", ".join(cfg.router_listen), secure)
        stop.wait()
