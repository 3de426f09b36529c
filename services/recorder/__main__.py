"""recorder: everything on the bus into one MCAP file per run, for replay in Rerun or Foxglove.

Reads  every topic of the domain and namespace matching `recorder.key_filter` (default: all of
       them, see shared/topics.py), whatever its type.
Writes diagnostics (1 Hz: messages written per key, queued, not yet flushed, gaps) and
       `recordings/<run.name>-<YYYYmmdd-HHMMSS>.mcap` (or `--output`); split by size or duration
       (`recorder.split_size_bytes`, `recorder.split_duration_s`, `--split-size`, `--split-duration`)
       a directory `recordings/<run.name>-<YYYYmmdd-HHMMSS>/` of parts `<that name>_000.mcap`, ...
       and rosbag2's `metadata.yaml` (services/recorder/split.py).

At start it logs `recording to PATH` (the launcher reads the path from that line; the directory
when splitting) and stores the URDF (`robot.urdf`), the launch file (`launch.toml`) and a `mason`
metadata record with versions, in every part of a split recording.
The Zenoh callback only stamps the receipt time and queues the bytes: the MCAP writer is not
thread-safe and must not stall the bus thread, so one writer thread owns the file. On SIGINT or
SIGTERM the queue is drained, the summary written, and `wrote N messages on K topics to PATH` logged.

Crash safety: the writer thread ends the open chunk and writes it at least every
`recorder.flush_interval_s` (0.5 s), and a third thread fsyncs it right after, so after a kill -9
(or, give or take the fsync, a power cut) the file holds everything received until one interval
before, readable by streaming readers; `mason recover FILE` then
writes the summary and footer. A split recording's finished parts are complete files; the same
holds for the part being written. Gaps in a publisher's sequence numbers are logged (the first
twenty) and written to the file on `/recorder/gaps`; services joining and leaving the bus (their
liveliness tokens) on `/recorder/peers`, so the file itself says when a peer died and came back.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import platform
import shutil
import socket
import sys
import threading
import time
import tomllib
import uuid
from collections import Counter, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import IO, Any

import zenoh

from services.recorder.core import McapRecorder, TopicChooser, goodbye_of
from services.recorder.split import SplitPolicy, SplitRecorder
from shared import nodes, rmw, rosidl, service, topics
from shared.bus import Bus
from shared.config import ROOT, Config, ConfigError
from shared.messages import DiagnosticArray, DiagnosticStatus, Header, KeyValue, Time
from shared.recording.format import GAPS_KEY, GAPS_TOPIC, PEERS_KEY, Outage, peer_event
from shared.recording.split import BAG_METADATA_FILE, part_name

log = logging.getLogger("mason.recorder")
READS = nodes.RECORDER.subscribes
WRITES = nodes.RECORDER.publishes
DIAGNOSTICS_PERIOD_S = 1.0
FAILURE_CHECK_S = 0.05   # how soon a failed write takes the recorder out of the graph
DISK_CHECK_S = 0.25      # how often it looks at the free space


class DiskLow(OSError):
    """Less free space than recorder.min_free_bytes: the recorder stops while it can finish the file."""


def free_bytes(directory: Path) -> int | None:
    try:
        return shutil.disk_usage(directory).free
    except OSError:
        return None
PACKAGES = ("eclipse-zenoh", "mujoco", "pin", "ruckig", "mcap", "numpy", "scipy")
POLL_S = 0.005      # how often the writer thread looks for new samples
MAX_GAP_LOGS = 20   # log lines for gaps; every gap is in the file regardless
SKIPPED_METADATA = "mason.skipped"


def project_version() -> str:
    try:
        return metadata.version("mason")
    except metadata.PackageNotFoundError:   # run from a checkout that is not installed
        try:
            return str(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"])
        except (OSError, KeyError, tomllib.TOMLDecodeError):
            return "unknown"


def run_metadata(cfg: Config) -> dict[str, str]:
    out = {"project_version": project_version(), "run_name": cfg.run.name, "seed": str(cfg.run.seed),
           "time_mode": cfg.run.time_mode, "config_path": cfg.path, "host": socket.gethostname(),
           "python": platform.python_version(), "ros_domain_id": str(cfg.bus.domain_id),
           "ros_namespace": cfg.bus.namespace or "/"}
    for pkg in PACKAGES:
        try:
            out[f"version.{pkg}"] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[f"version.{pkg}"] = "not installed"
    return out


def output_path(cfg: Config, override: str | None) -> Path:
    if override:
        return Path(override)
    return cfg.recorder.path / f"{cfg.run.name}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"


def split_directory(path: Path) -> Path:
    """The directory of a split recording whose single file would have been `path`:
    `recordings/demo-20250101-120000.mcap` -> `recordings/demo-20250101-120000/`."""
    return path.with_suffix("") if path.suffix == ".mcap" else path


def split_policy(cfg: Config, args: Any) -> SplitPolicy:
    """The configuration's split limits, with `--split-size` / `--split-duration` in their place."""
    rc = cfg.recorder
    size, duration = getattr(args, "split_size", None), getattr(args, "split_duration", None)
    if size is not None or duration is not None:
        rc = dataclasses.replace(rc, split_size_bytes=rc.split_size_bytes if size is None else size,
                                 split_duration_s=rc.split_duration_s if duration is None else duration)
        try:
            rc.check()
        except ConfigError as exc:
            raise ConfigError(f"--split-size/--split-duration: {exc}") from None
    return SplitPolicy(rc.split_size_bytes, rc.split_duration_s)


_GID_HEX: dict[bytes, str] = {}   # a publisher's GID -> its name in the recording, worked out once


def source_of(attachment: bytes | None) -> tuple[str | None, int | None, int | None]:
    """(publisher GID in hex, sequence number, send time ns) of a sample's rmw_zenoh attachment;
    (None, None, None) without one or with one in another format (recorded all the same, without
    gap detection, its receipt time standing in for the send time)."""
    src = rmw.attachment_source(attachment) if attachment is not None else None
    if src is None:
        return None, None, None
    sn, sent_ns, gid = src
    name = _GID_HEX.get(gid)
    if name is None:
        name = _GID_HEX[gid] = gid.hex()
    return name, sn, sent_ns


class Flusher:
    """When to end the open chunk: a message must be on disk within `flush_interval_s` of its
    receipt. The deadline follows the oldest message not yet flushed, less a margin for the write
    itself, so a kill -9 loses only what arrived in the last interval."""

    def __init__(self, flush_interval_s: float):
        self.interval_s = flush_interval_s
        self.margin_s = min(0.05, flush_interval_s / 10)
        self.deadline: float | None = None   # time.monotonic() by which the open chunk must be written
        self._last_flush = -1e9

    def wrote(self, receipt_age_s: float) -> None:
        if self.deadline is None:
            age = min(max(receipt_age_s, 0.0), self.interval_s)
            # A backlog already older than the interval must not make every message its own chunk
            # (a flush and an fsync each: the writer would fall further behind); flushes stay at
            # least a margin apart, so catching up writes whole chunks.
            self.deadline = max(time.monotonic() + self.interval_s - self.margin_s - age,
                                self._last_flush + self.margin_s)

    def timeout_s(self) -> float | None:
        return None if self.deadline is None else max(0.0, self.deadline - time.monotonic())

    def due(self) -> bool:
        return self.deadline is not None and time.monotonic() >= self.deadline

    def flushed(self) -> None:
        self.deadline = None
        self._last_flush = time.monotonic()


class Inbox:
    """Where the bus thread leaves samples for the writer thread. Putting is an uncontended lock and
    a deque append, with no wake-up per message (the writer polls every POLL_S: at 50,000 messages/s
    a wake-up each would cost more than the writing); once closed, nothing more gets in. It holds at
    most `max_bytes` of payload: past that a put waits for the writer to take some (the bus thread
    stops reading, and the publishers block behind it) instead of memory growing without end."""

    GIVE_BACK_BYTES = 1 << 20   # the writer frees room in steps of this, one lock each

    def __init__(self, max_bytes: int = 256 << 20) -> None:
        self._items: deque[tuple[str, bytes, int, Any]] = deque()
        self._lock = threading.Lock()
        self._room = threading.Condition(self._lock)
        self.max_bytes = max_bytes
        self.bytes = 0          # payload bytes queued (given back by the writer in steps)
        self.full_waits = 0     # puts that found the inbox full and waited
        self.closed = False

    def put(self, item: tuple[str, bytes, int, Any]) -> None:
        with self._lock:
            if self.bytes >= self.max_bytes and not self.closed:
                self.full_waits += 1
                while self.bytes >= self.max_bytes and not self.closed:
                    self._room.wait(0.1)
            if not self.closed:
                self._items.append(item)
                self.bytes += len(item[1])

    def close(self) -> None:
        with self._lock:
            self.closed = True
            self._room.notify_all()

    def take(self) -> Iterator[tuple[str, bytes, int, Any]]:
        items = self._items
        taken = 0
        while items:
            item = items.popleft()
            taken += len(item[1])
            if taken >= self.GIVE_BACK_BYTES:
                self._give_back(taken)
                taken = 0
            yield item
        if taken:
            self._give_back(taken)

    def _give_back(self, n: int) -> None:
        with self._lock:
            self.bytes -= n
            self._room.notify_all()

    def __len__(self) -> int:
        return len(self._items)


@dataclass
class ShellStats:
    """Counters of the writer thread, for the diagnostics."""

    flushes: int = 0           # chunks ended on time
    gaps_logged: int = 0
    # key -> wall clock of the batch that last wrote it (taken once a batch): when a burst was
    # really on disk, for throughput figures; the receipt times in the file say when it was heard
    last_write_ns: dict[str, int] = field(default_factory=dict)


class Syncer:
    """fsync off the writer thread: on a busy disk an fsync takes long, and the writer must keep
    writing meanwhile. A kill -9 needs only the write (the page cache survives the process); the
    fsync, asked for after every flush, is what a power cut needs. A split recording moves it to
    each new part (`retarget`), after which the old part may be closed."""

    def __init__(self, fd: int | None = None):
        self._fd = fd
        self._lock = threading.Lock()   # held during an fsync: a retarget waits for it
        self._asked = threading.Event()
        self._done = False
        self.failed: list[OSError] = []
        self._thread = threading.Thread(target=self._run, name="mcap-fsync", daemon=True)
        self._thread.start()

    def request(self) -> None:
        self._asked.set()

    def retarget(self, fd: int) -> None:
        with self._lock:
            self._fd = fd

    def _run(self) -> None:
        while True:
            self._asked.wait()
            self._asked.clear()
            if self._done:
                return
            with self._lock:
                if self._fd is None:
                    continue
                try:
                    os.fsync(self._fd)
                except OSError as exc:
                    self.failed.append(exc)
                    log.error("fsync of the recording failed: %s", exc)

    def close(self) -> None:
        self._done = True
        self._asked.set()
        self._thread.join()


class PartFiles:
    """The files of a split recording (split.PartSink): each part opened only if it is new, moved
    under the fsync thread, and closed only once fsync'ed, so a finished part is on disk whole;
    metadata.yaml replaced atomically."""

    def __init__(self, directory: Path, syncer: Syncer):
        self.directory = directory
        self.syncer = syncer
        self.current: Path | None = None
        self.opened: list[IO[bytes]] = []

    def open(self, name: str) -> IO[bytes]:
        path = self.directory / name
        f = path.open("xb")   # never over a part of another recording
        self.opened.append(f)
        self.syncer.retarget(f.fileno())
        self.current = path
        log.info("part %d: %s", len(self.opened) - 1, path)
        return f

    def close(self, stream: IO[bytes]) -> None:
        stream.flush()
        os.fsync(stream.fileno())
        stream.close()

    def write_index(self, text: str) -> None:
        tmp = self.directory / (BAG_METADATA_FILE + ".part")
        tmp.write_text(text)
        os.replace(tmp, self.directory / BAG_METADATA_FILE)

    def discard(self) -> None:
        """Remove the parts opened so far and the directory if that leaves it empty (a recording
        refused before its first message)."""
        for f in self.opened:
            f.close()
            Path(f.name).unlink(missing_ok=True)
        try:
            self.directory.rmdir()
        except OSError:
            pass   # not empty: something else lives there

    def close_all(self) -> None:
        """After an error: close what is still open (no summary: `mason recover` finishes it)."""
        for f in self.opened:
            if not f.closed:
                f.close()


def writer_loop(rec: McapRecorder | SplitRecorder, inbox: Inbox, failed: list[BaseException], flush_interval_s: float,
                sync: Callable[[], None], stats: ShellStats | None = None, outage: Outage | None = None) -> None:
    """Own the file: write what the bus thread left, flush on time, report gaps; return once the
    inbox is closed and empty (the caller then finishes the file). A restarted recorder's `outage`
    record follows the first message, with its stamp: where the run's time resumes."""
    stats = stats or ShellStats()
    flusher = Flusher(flush_interval_s)

    def flush() -> None:
        try:
            rec.flush()
            sync()
            stats.flushes += 1
        except OSError as exc:
            failed.append(exc)
            log.error("writing the recording failed: %s", exc)
        flusher.flushed()

    while True:
        closed = inbox.closed   # read first: once closed, an empty inbox stays empty
        batch_keys: set[str] = set()
        for key, data, t_ns, info in inbox.take():
            batch_keys.add(key)
            if failed:
                continue   # keep draining so memory does not grow after a write error
            publisher, sn, sent_ns = source_of(info)
            try:
                gap = rec.write(key, data, t_ns, publisher, sn, sent_ns)
                if outage is not None:
                    rec.write(GAPS_KEY, outage.to_message(rec.last_stamp_ns).encode(), t_ns)
                    log.warning("%s", outage.describe())
                    outage = None
            except Exception as exc:  # a full disk must not kill the thread silently
                failed.append(exc)
                log.error("writing the recording failed: %s", exc)
                continue
            flusher.wrote((time.time_ns() - t_ns) * 1e-9)
            if gap is not None and stats.gaps_logged < MAX_GAP_LOGS:
                stats.gaps_logged += 1
                log.warning("%s%s", gap.describe(), " (further gaps are only written to the file)"
                            if stats.gaps_logged == MAX_GAP_LOGS else "")
            if flusher.due():
                flush()
        if batch_keys:
            now_ns = time.time_ns()
            for k in batch_keys:
                stats.last_write_ns[k] = now_ns
        if flusher.due() and not failed:
            flush()
        if closed and not len(inbox):
            return
        if not batch_keys:
            wait = flusher.timeout_s()
            time.sleep(POLL_S if wait is None else min(POLL_S, wait))


def diagnostics(rec: McapRecorder | SplitRecorder, inbox: Inbox, stats: ShellStats, failed: list[BaseException],
                path: Path, free: int | None = None, min_free: int = 0) -> DiagnosticArray:
    """The recorder's health: what it wrote, what it still holds, and the gaps it saw."""
    counts = rec.counts.copy()   # one C-level copy: the writer thread adds keys meanwhile
    values = {"messages_written": sum(counts.values()), "messages_queued": len(inbox),
              "queue_bytes": inbox.bytes, "queue_full_waits": inbox.full_waits,
              "messages_unflushed": rec.buffered_messages, "flushes": stats.flushes,
              "gaps": len(rec.gaps.gaps), "messages_missed": rec.gaps.missed, "file": str(path)}
    values |= {f"written {k}": n for k, n in sorted(counts.items())}
    values |= {f"last write ns {k}": t for k, t in sorted(stats.last_write_ns.copy().items())}
    if free is not None:
        values["free_bytes"] = free
    if failed:
        level, state = DiagnosticStatus.ERROR, (f"stopped: {failed[0]}" if isinstance(failed[0], DiskLow)
                                                else f"writing failed: {failed[0]}")
    elif free is not None and free < 4 * min_free:
        level, state = DiagnosticStatus.WARN, (f"disk nearly full: {free / 1e6:.0f} MB free; the recording stops "
                                               f"at {min_free / 1e6:.0f} MB (recorder.min_free_bytes)")
    elif inbox.bytes >= inbox.max_bytes:
        level, state = DiagnosticStatus.WARN, (f"queue full ({inbox.max_bytes} bytes): the bus waits for the disk")
    elif rec.gaps.gaps:
        level, state = DiagnosticStatus.WARN, f"recording; {rec.gaps.missed} message(s) missed in gaps"
    else:
        level, state = DiagnosticStatus.OK, "recording"
    return DiagnosticArray(Header(Time.from_ns(rec.last_stamp_ns)), [DiagnosticStatus(
        level, "recorder", state, "", [KeyValue(k, str(v)) for k, v in values.items()])])


def _open_output(path: Path, policy: SplitPolicy) -> tuple[Path, IO[bytes] | None]:
    """The recording's path (the directory when splitting) and, for one file, the file; errors
    end the service with a line naming the path."""
    try:
        if not policy.enabled:
            path.parent.mkdir(parents=True, exist_ok=True)
            return path, path.open("wb")
        directory = split_directory(path)
        directory.mkdir(parents=True, exist_ok=True)
        if any(directory.glob("*.mcap")):
            log.error("cannot write %s: it already holds MCAP files; give another --output", directory)
            raise SystemExit(service.EXIT_ERROR)
        return directory, None
    except OSError as exc:
        log.error("cannot write %s: %s", path, exc.strerror or exc)
        raise SystemExit(service.EXIT_ERROR) from None


def run(cfg: Config, bus: Bus, stop: threading.Event) -> None:
    args = getattr(cfg, "args", None)
    policy = split_policy(cfg, args)
    out = output_path(cfg, getattr(args, "output", None))
    free = free_bytes(next((d for d in (out.parent, *out.parents) if d.is_dir()), out.parent))
    if free is not None and free < cfg.recorder.min_free_bytes:   # no file it would have to stop at once
        log.error("cannot record to %s: only %.0f MB free (recorder.min_free_bytes %.0f MB); free some space first",
                  out, free / 1e6, cfg.recorder.min_free_bytes / 1e6)
        raise SystemExit(service.EXIT_ERROR)
    path, single = _open_output(out, policy)
    inbox = Inbox(cfg.recorder.max_queue_bytes)
    failed: list[BaseException] = []
    syncer = Syncer()
    meta = run_metadata(cfg)
    # one id for every file of the run: a restarted recorder's files (the launcher gives it) too
    meta["run_id"] = getattr(args, "run_id", None) or uuid.uuid4().hex
    follows = getattr(args, "follows", None)
    outage = None
    if follows:   # a restarted recorder: the file the run went on from (the time between is unrecorded)
        outage = Outage(follows, getattr(args, "follows_reason", None) or "unknown")
        meta["follows"], meta["follows_reason"] = follows, outage.reason
    custom = {f"mason.{k}": meta[k] for k in ("project_version", "run_name", "seed")}
    parts: PartFiles | None = None
    # the topics of the ROS graph it records: the table's, and others' whose types it has definitions of
    chooser = TopicChooser(rosidl.Library([rosidl.MSG_ROOT, *cfg.recorder.msg_roots]))
    choosing = threading.Lock()
    rec: McapRecorder | SplitRecorder
    try:
        if single is not None:
            syncer.retarget(single.fileno())
            rec = McapRecorder(single, chunk_size_bytes=cfg.recorder.chunk_size_bytes,
                               compression=cfg.recorder.compression, file_name=path.name, custom_metadata=custom,
                               foreign=chooser.foreign)
        else:
            parts = PartFiles(path, syncer)
            try:
                rec = SplitRecorder(parts, stem=path.name, policy=policy, recording_id=uuid.uuid4().hex,
                                    chunk_size_bytes=cfg.recorder.chunk_size_bytes,
                                    compression=cfg.recorder.compression, custom_metadata=custom,
                                    foreign=chooser.foreign)
            except OSError as exc:
                log.error("cannot write %s: %s", path / part_name(path.name, 0), exc.strerror or exc)
                raise SystemExit(service.EXIT_ERROR) from None
        now_ns = time.time_ns()
        urdf = cfg.robot.urdf_path
        rec.attach("robot.urdf", "application/xml", urdf.read_bytes(), now_ns)
        rec.attach("launch.toml", "application/toml", cfg.source.encode(), now_ns)
        rec.add_metadata("mason", meta)
        if isinstance(rec, SplitRecorder) and policy.size_bytes and 2 * rec.head_bytes > policy.size_bytes:
            assert parts is not None
            parts.discard()   # nothing recorded yet: leave no half-written part behind
            raise ConfigError(f"recorder.split_size_bytes {policy.size_bytes} is too small: every part starts with "
                              f"{rec.head_bytes} bytes of attachments and metadata; give at least {4 * rec.head_bytes}")
        if single is not None:
            os.fsync(single.fileno())
        stats = ShellStats()
        writer = threading.Thread(target=writer_loop, name="mcap-writer", daemon=True,
                                  args=(rec, inbox, failed, cfg.recorder.flush_interval_s, syncer.request, stats,
                                        outage))
        writer.start()
        chosen: dict[str, str | None] = {}   # data key -> the topic name it records on, or None
        skipped: Counter[str] = Counter()     # topic name -> messages not recorded
        declared: set[str] = set()            # topics outside the table whose graph token is out

        def choose(name: str, type_name: str, type_hash: str) -> bool:
            """Record this topic with this type? (worked out once per data key and per token)"""
            with choosing:
                ok = chooser.choose(name, type_name, type_hash)
                if not ok and not skipped[name]:
                    log.info("not recorded: /%s, %s", name, chooser.skipped[name])
                if ok and name in chooser.foreign and name not in declared:
                    declared.add(name)   # the ROS graph shows the recorder among its subscribers
                    bus.declare_graph_subscription(name, type_name, type_hash)
                    log.info("recording /%s (%s) too: another node's topic", name, type_name)
            return ok

        no_topic: dict[str, str] = {}   # data key not recorded -> its topic name, for the count
        goodbyes: set[str] = set()      # services that said they stop: their leaving is no crash

        def on_sample(sample: zenoh.Sample) -> None:
            t_ns = time.time_ns()   # receipt time, taken first so queueing does not skew it
            key = str(sample.key_expr)
            if key in chosen:
                name = chosen[key]
            else:
                rel = bus.relative(key)
                if rel is None:
                    log.warning("not recorded: samples on %s, which is not a ROS 2 data key of namespace %r", key,
                                cfg.bus.namespace or "/")
                dk = rmw.parse_data_key(key) if rel is not None else None
                chosen_ok = rel is not None and dk is not None and choose(rel, dk.type_name, dk.type_hash)
                name = chosen[key] = rel if chosen_ok else None
                if name is None and rel is not None:
                    no_topic[key] = rel
            if name is None:
                if key in no_topic:
                    skipped[no_topic[key]] += 1
                return
            att = sample.attachment
            data = sample.payload.to_bytes()
            if name == topics.DIAGNOSTICS.key and (leaving := goodbye_of(data)):
                goodbyes.add(leaving)
            inbox.put((name, data, t_ns, None if att is None else att.to_bytes()))

        def on_endpoint(entity: rmw.Entity, alive: bool) -> None:
            """Another node's publisher: its topic is recorded (or listed as skipped) from the start."""
            head = cfg.bus.namespace + "/"
            if alive and entity.kind == rmw.PUBLISHER and entity.name.startswith(head):
                name = entity.name[len(head):]
                if zenoh.KeyExpr.autocanonize(cfg.recorder.key_filter).intersects(zenoh.KeyExpr(name)):
                    choose(name, entity.type_name, entity.type_hash)

        pub_diag = bus.publisher(topics.DIAGNOSTICS)
        bus.subscribe_raw(cfg.recorder.key_filter, on_sample)
        bus.declare_subscriptions(t for t in READS if zenoh.KeyExpr(t.key).intersects(
            zenoh.KeyExpr.autocanonize(cfg.recorder.key_filter)))

        def on_peer(name: str, alive: bool) -> None:
            # stamped like the latest message recorded, so it sits on the run's own timeline
            if name != "recorder":
                said = not alive and name in goodbyes
                goodbyes.discard(name)   # a service started again says it again
                inbox.put((PEERS_KEY, peer_event(name, alive, rec.last_stamp_ns, said), time.time_ns(), None))

        bus.watch_services(on_peer)
        bus.watch_graph(on_endpoint)
        bus.announce()   # only now: sessions that await the recorder know it is listening
        split_note = f", split every {policy.describe()} into {path / part_name(path.name, 0)}, ..." \
            if policy.enabled else ""
        log.info("recording to %s (flushed every %.2f s%s)", path, cfg.recorder.flush_interval_s, split_note)
        next_diag = next_disk = time.monotonic()
        disk = path if path.is_dir() else path.parent
        min_free, free, warned = cfg.recorder.min_free_bytes, free_bytes(disk), False
        while not stop.wait(FAILURE_CHECK_S):
            current = parts.current if parts is not None and parts.current is not None else path
            if time.monotonic() >= next_disk:
                next_disk += DISK_CHECK_S
                free = free_bytes(disk)
                if free is not None and free < min_free and not failed:
                    failed.append(DiskLow(f"only {free / 1e6:.0f} MB free in {disk} (recorder.min_free_bytes "
                                          f"{min_free / 1e6:.0f} MB); free some space and start the recorder again"))
                elif free is not None and free < 4 * min_free and not warned:
                    warned = True
                    log.warning("disk nearly full: %.0f MB free in %s; the recording stops at %.0f MB", free / 1e6,
                                disk, min_free / 1e6)
            if failed:   # at once: with recorder.required the planner brings the arm to rest
                bus.withdraw()
                pub_diag.put(diagnostics(rec, inbox, stats, failed, current, free, min_free))
                log.error("not recording (%s): left the ROS graph, so nothing moves unrecorded", failed[0])
                break
            if time.monotonic() >= next_diag:
                next_diag += DIAGNOSTICS_PERIOD_S
                pub_diag.put(diagnostics(rec, inbox, stats, failed, current, free, min_free))

        inbox.close()   # what came before this is written; what comes after is not recorded
        writer.join()
        syncer.close()
        failed.extend(syncer.failed)
        try:
            if chooser.skipped:   # what `mason info` lists as not recorded, and why
                rec.add_metadata(SKIPPED_METADATA, {f"/{k}": f"{skipped[k]} messages: {why}"
                                                    for k, why in chooser.skipped.items()})
            rec.finish()
            if single is not None:
                os.fsync(single.fileno())
        except OSError as exc:
            failed.append(exc)
    finally:
        if single is not None:
            single.close()
        if parts is not None:
            parts.close_all()
    topics_n = len(rec.counts)
    if rec.unknown:
        log.info("keys outside the topic table, recorded raw: %s", dict(rec.unknown))
    if rec.gaps.gaps:
        log.warning("%d gap(s) in the sequence numbers, %d message(s) missed: see %s in the file",
                    len(rec.gaps.gaps), rec.gaps.missed, GAPS_TOPIC)
    in_parts = f" ({len(rec.parts)} parts)" if isinstance(rec, SplitRecorder) else ""
    log.info("wrote %d messages on %d topics to %s%s", rec.message_count, topics_n, path, in_parts)
    if failed and isinstance(failed[0], DiskLow) and len(failed) == 1:
        log.error("stopped the recording %s early, finished whole: %s", path, failed[0])
        raise SystemExit(service.EXIT_ERROR)
    if failed:
        log.error("the recording %s is incomplete: %s", path, failed[0])
        raise SystemExit(service.EXIT_ERROR)


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run-id", metavar="ID", default=None,
                   help="the run this recording belongs to (default: a new one); the launcher gives every "
                        "recorder it starts for one run the same id, in the file's mason metadata")
    p.add_argument("--follows", metavar="PATH", default=None,
                   help="the recording of the same run this one goes on from (the launcher gives it to a "
                        "restarted recorder): in the file's mason metadata, and an outage record on /recorder/gaps")
    p.add_argument("--follows-reason", metavar="TEXT", default=None,
                   help="with --follows: why the recorder before this one stopped (e.g. 'killed by SIGKILL')")
    p.add_argument("--output", metavar="PATH", default=None,
                   help="MCAP file to write (default: <recorder.directory>/<run.name>-<YYYYmmdd-HHMMSS>.mcap); "
                        "when splitting, the directory of the parts (PATH without .mcap)")
    p.add_argument("--split-size", metavar="BYTES", type=int, default=None,
                   help="split into parts of at most BYTES before their summary (recorder.split_size_bytes; 0: never)")
    p.add_argument("--split-duration", metavar="S", type=float, default=None,
                   help="split into parts of less than S seconds of receipt times "
                        "(recorder.split_duration_s; 0: never)")


def main(argv: list[str] | None = None) -> int:
    return service.main("recorder", __doc__.splitlines()[0], READS, WRITES, run, argv, add_args)


if __name__ == "__main__":
    sys.exit(main())
