"""Play a recording back onto the bus, like `ros2 bag play`: run a new controller against recorded inputs.

    mason play recordings/demo-….mcap --topics joint_states [--rate 2] [--loop] [--config FILE]
    mason play recordings/long-…/            # a split recording: its parts in order, as one run

Messages go out in the order the recorder received them, paced by one clock divided by `--rate`
(`--rate 0` sends as fast as the bus takes them: the player's publishers block rather than drop,
like every publisher on the bus, so that is as fast as possible without loss):
  --clock stamp    (default) the header stamps, the run's own time (simulated time for a lockstep
                   run, which may have run faster or slower than the wall clock); a message without
                   one (a type without a header, an empty TFMessage) is placed by its receipt time
                   after the latest stamped message received before it
  --clock publish  the send times (MCAP publish time: the publisher's clock as it sent)
  --clock log      the receipt times (MCAP log time), as `ros2 bag play` paces
Before the first
message it checks every chunk of every file (a damaged file fails before anything is sent), then
waits (at most `bus.wait_timeout_s`) until every selected topic has a subscriber (any: a running
recorder counts), so nothing is played into the void. The bus is the one of `--config` (default: the demo's); the
recorder's own `/recorder/gaps` and `/recorder/peers` are never played.
A missing, foreign, truncated or corrupt file gives one error line naming it and exit code 2.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from shared import config as config_mod
from shared import service, topics
from shared.recording.format import RECORDER_TOPICS, bus_key, channel_topic, message_stamp_ns, schema_stamp_kind
from shared.recording.reader import EXIT_BAD_INPUT, BadInput, open_mcap, verify
from shared.recording.split import RecordingFiles, recording_files

log = logging.getLogger("mason.play")
CLOCKS = ("stamp", "publish", "log")


class Pacer:
    """When each message goes out, in seconds after the first: its recorded time since the first
    message, divided by the rate. Times are taken as a running maximum, so a message whose time is
    earlier than one already sent (another clock, a reordering) goes out at once, never back in time."""

    def __init__(self, rate: float):
        if rate < 0:
            raise ValueError(f"--rate must be >= 0 (0: as fast as possible), not {rate}")
        self.rate = rate
        self._first_ns: int | None = None
        self._latest_ns = 0

    def offset_s(self, t_ns: int) -> float:
        if self._first_ns is None:
            self._first_ns = self._latest_ns = t_ns
        self._latest_ns = max(self._latest_ns, t_ns)
        return 0.0 if self.rate == 0 else (self._latest_ns - self._first_ns) * 1e-9 / self.rate


@dataclass
class Played:
    counts: Counter[str] = field(default_factory=Counter)   # relative key -> messages sent
    loops: int = 0
    wall_s: float = 0.0
    interrupted: bool = False

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())


Source = str | Path | RecordingFiles


def _paths(source: Source) -> list[Path]:
    return source.paths if isinstance(source, RecordingFiles) else [Path(source)]


def recorded_keys(source: Source) -> list[str]:
    """Relative keys of the channels in a recording (every part of a split one), except the
    recorder's own (gaps, peers)."""
    keys: set[str] = set()
    for path in _paths(source):
        with open_mcap(path) as reader:
            summary = reader.get_summary()
            assert summary is not None
            keys |= {bus_key(c.topic) for c in summary.channels.values() if c.topic not in RECORDER_TOPICS}
    return sorted(keys)


class StampClock:
    """The run's time of each message in receipt order, in ns after the first message: a stamped
    message's header stamp since the first stamp; a message without one (a type without a header,
    an empty TFMessage) its receipt time after the latest stamped message before it (before any,
    after the first message), so a headerless topic never jumps to another clock."""

    def __init__(self) -> None:
        self._first_log_ns: int | None = None
        self._origin_ns: int | None = None          # stamp that is time 0
        self._last: tuple[int, int] | None = None   # (time, receipt) of the latest stamped message

    def time_ns(self, stamp_ns: int | None, log_ns: int) -> int:
        if self._first_log_ns is None:
            self._first_log_ns = log_ns
        if stamp_ns is not None:
            if self._origin_ns is None:   # the first stamp comes as long after the start as it was received
                self._origin_ns = stamp_ns - (log_ns - self._first_log_ns)
            self._last = (stamp_ns - self._origin_ns, log_ns)
            return self._last[0]
        if self._last is None:
            return log_ns - self._first_log_ns
        return self._last[0] + max(0, log_ns - self._last[1])


def frames(source: Source, keys: list[str], clock: str) -> Iterator[tuple[str, bytes, int]]:
    """(key, payload, time ns on `clock`) in receipt order, for the selected keys; the parts of a
    split recording one after the other (each part holds the messages received after the last one's)."""
    run = StampClock()
    for path in _paths(source):
        kinds: dict[int, str] = {}   # channel id -> where its type's stamp is
        with open_mcap(path) as reader:
            for schema, channel, msg in reader.iter_messages(topics=[channel_topic(k) for k in keys],
                                                             log_time_order=True):
                if clock == "publish":
                    t_ns = msg.publish_time
                elif clock == "log":
                    t_ns = msg.log_time
                else:
                    kind = kinds.get(channel.id)
                    if kind is None:
                        kind = kinds[channel.id] = schema_stamp_kind(schema.name, schema.encoding, schema.data) \
                            if schema else ""
                    t_ns = run.time_ns(message_stamp_ns(kind, msg.data), msg.log_time)
                yield bus_key(channel.topic), msg.data, t_ns


def play(path: Source, keys: list[str], send: Callable[[str, bytes], None], *, rate: float = 1.0,
         loops: int | None = 1, clock: str = "stamp", stop: threading.Event | None = None,
         sleep: Callable[[float], None] = time.sleep, now: Callable[[], float] = time.perf_counter) -> Played:
    """Send the selected messages of `path` through `send(key, payload)`, `loops` times (None: until
    `stop`). The clock functions are parameters so the pacing is tested without waiting."""
    if clock not in CLOCKS:
        raise ValueError(f"--clock must be one of {CLOCKS}, not {clock!r}")
    stop = stop or threading.Event()
    out = Played()
    t_start = now()
    while loops is None or out.loops < loops:
        pacer = Pacer(rate)
        t0 = now()
        sent_this_loop = 0
        for key, data, t_ns in frames(path, keys, clock):
            due = t0 + pacer.offset_s(t_ns)
            while not stop.is_set() and (wait := due - now()) > 0:
                sleep(min(wait, 0.1))   # short naps: Ctrl-C is heard within 0.1 s
            if stop.is_set():
                out.interrupted = True
                out.wall_s = now() - t_start
                return out
            send(key, data)
            out.counts[key] += 1
            sent_this_loop += 1
        out.loops += 1
        if sent_this_loop == 0:
            break   # nothing selected: looping would spin
    out.wall_s = now() - t_start
    return out


def _select(available: list[str], wanted: list[str] | None) -> list[str]:
    if not wanted:
        return available
    keys = [bus_key(w) for w in wanted]
    missing = [k for k in keys if k not in available]
    if missing:
        raise BadInput(f"topic(s) {missing} are not in the recording; it has {available}")
    return keys


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason play", description=__doc__.splitlines()[0])
    p.add_argument("file", nargs="+", help="MCAP recording: a file, the directory of a split recording, or its parts")
    p.add_argument("--topics", nargs="+", metavar="KEY", help="keys to play, e.g. joint_states (default: all)")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor; 0 = as fast as possible (default: 1)")
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    p.add_argument("--clock", choices=CLOCKS, default="stamp",
                   help="pace by the header stamps (the run's own time, default), the publish times (sent) "
                        "or the log times (received)")
    p.add_argument("--config", default=str(config_mod.DEFAULT_CONFIG), help="launch file whose bus to play on")
    p.add_argument("--no-wait", action="store_true", help="do not wait for subscribers before playing")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="play: %(message)s", stream=sys.stderr)
    if args.rate < 0:
        print(f"play: error: --rate must be >= 0 (0: as fast as possible), not {args.rate}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        files = recording_files(args.file)
        keys = _select(recorded_keys(files), args.topics)
        for path in files.paths:
            verify(path)   # a damaged file fails now, before the bus, not halfway through playing
        if files.split and not files.whole:
            log.warning("%s is %s", files.label, files.completeness())
        if files.run_id is not None:   # paced by the stamps, the time the recorder was away plays as silence
            log.warning("%s: %s; nothing was recorded between its files", files.label, files.completeness())
        cfg = config_mod.load(args.config)
    except BadInput as exc:
        print(f"play: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except config_mod.ConfigError as exc:
        print(f"play: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    from shared.bus import Bus  # only now: a bad file must not wait for the bus

    stop = threading.Event()
    service.stop_on_signals(stop)
    with Bus.for_tool(cfg.bus, "play") as bus:
        pubs = {}
        for k in keys:
            topic = topics.lookup(k) or topics.Topic(k, bytes, "play", 0.0, "raw payload from a recording")
            pubs[k] = bus.publisher(topic)
        if not args.no_wait:
            deadline = time.monotonic() + cfg.bus.wait_timeout_s
            while not stop.is_set() and time.monotonic() < deadline:
                lonely = [k for k, pub in pubs.items() if not pub.matched()]
                if not lonely:
                    break
                time.sleep(0.02)
            else:
                lonely = [k for k, pub in pubs.items() if not pub.matched()]
                if lonely and not stop.is_set():
                    log.warning("no subscriber on %s after %.0f s: playing anyway", lonely, cfg.bus.wait_timeout_s)
        log.info("playing %s from %s at rate %s%s", ", ".join(keys), files.label, args.rate or "max",
                 ", looping" if args.loop else "")
        try:
            result = play(files, keys, lambda k, d: pubs[k].put_bytes(d), rate=args.rate,
                          loops=None if args.loop else 1, clock=args.clock, stop=stop)
        except BadInput as exc:
            print(f"play: error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
    rate = result.message_count / result.wall_s if result.wall_s > 0 else 0.0
    print(f"played {result.message_count} messages on {len(result.counts)} topics in {result.wall_s:.3f} s "
          f"({rate:.0f} msg/s, {result.loops} loop(s){', interrupted' if result.interrupted else ''})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
