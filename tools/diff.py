"""Compare two recordings topic by topic, or re-simulate one and compare the result with it.

    mason diff A.mcap B.mcap [--topics KEY ...]
    mason diff --resim A.mcap [--topics KEY ...]     # default topic: joint_states

A or B may be the directory of a split recording (shared/recording/split.py): its parts are
compared as one run; so are the files of a run a restarted recorder went on writing (any one of
them names the run), the time the recorder was away counted as lost like a recorded gap. Two parts
of one split recording are refused (that compares a run with itself piece by piece): pass the
directory and another recording.

Messages are matched by their header stamp (simulated time in lockstep; the MCAP times are wall
clock, receipt and send, and differ from run to run): lockstep repeats a message while it waits, so
identical repeats of one stamp count once, and different messages sharing a stamp are matched in
order (a stamped type's message without a stamp, an empty TFMessage, goes with its topic's previous
stamp). A topic whose type has no header stamp is compared in receipt order, message k with message
k, its divergences named by the message's index (`#k`). A stamp one file lacks where its recorder
logged a gap in that publisher's sequence numbers (/recorder/gaps) is counted as lost by that
recorder, not as a difference. For every topic the table gives how many stamps were compared, how
many only one file has, the first divergence (stamp), and per field the largest absolute difference (numbers and
number arrays) or the count of differing values (strings, names, flags), with the stamp where that
field first differs. Exit code 0 when every compared topic is identical, 1 when not, 2 on bad input.

`--resim` re-runs a recorded lockstep session: the launch file and URDF attached to A on a fresh
private bus (tools.lib.variants), every service of the demo (tools.lib.launcher), and A's planner goals sent
again one after the other, each after the previous one's result (shared.goal_client). Lockstep
makes the simulated run independent of wall-clock timing, so with the same code the joint-state
streams are bit-identical; the new recording is kept next to A as `<A>.resim.mcap`.
"""

from __future__ import annotations

import argparse
import bisect
import dataclasses
import math
import shutil
import sys
import tempfile
import tomllib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shared import messages
from shared.recording.format import (
    GAPS_TOPIC,
    RECORDER_TOPICS,
    Gap,
    bus_key,
    channel_topic,
    message_stamp_ns,
    msgtype_of_schema,
    schema_stamp_kind,
)
from shared.recording.reader import EXIT_BAD_INPUT, BadInput, open_mcap
from shared.recording.split import RecordingFiles, recording_files, split_part

EXIT_DIFFERENT = 1
MAX_TRACE = 20_000     # differences kept per field for the plot: 20 s of a 1 kHz stream
PLOT_FIELDS = 6        # the fields with the largest differences get a panel each
RESIM_TOPICS = ["joint_states"]
RESIM_SERVICES = ["router", "recorder", "sim", "controller", "planner"]
PAYLOAD = "(payload)"   # the field name of raw channels, compared as bytes


@dataclass
class FieldDiff:
    name: str
    max_abs: float = 0.0          # numbers; inf when the lengths differ
    mismatches: int = 0           # messages where this field differs at all
    first_stamp_ns: int | None = None
    trace: list[tuple[int, float]] = field(default_factory=list)   # (stamp, |A - B|), the first MAX_TRACE, for the plot


@dataclass
class TopicDiff:
    topic: str
    compared: int = 0
    only_a: int = 0               # stamps A has and B lacks, not explained by B's recording gaps
    only_b: int = 0
    lost_a: int = 0               # stamps B has that A's recorder lost (its /recorder/gaps says so)
    lost_b: int = 0
    first_divergence_ns: int | None = None
    fields: dict[str, FieldDiff] = field(default_factory=dict)
    missing_in: str = ""          # "A" or "B" when the topic is in one file only
    in_order: bool = False        # no header stamps: matched by index, and "stamps" are message indices

    @property
    def identical(self) -> bool:
        """Equal wherever both files hold a message; a message one recorder is known to have lost
        (a gap in the publisher's sequence numbers) is not a difference of the runs."""
        return not (self.only_a or self.only_b or self.fields or self.missing_in)

    def diverged(self, stamp_ns: int) -> None:
        if self.first_divergence_ns is None or stamp_ns < self.first_divergence_ns:
            self.first_divergence_ns = stamp_ns


Stream = dict[int, list[bytes]]   # header stamp ns (or index, in order) -> distinct payloads in receipt order


@dataclass
class Streams:
    by_topic: dict[str, Stream]
    types: dict[str, str | None]          # shared.messages type per topic (None: raw)
    gap_ends: dict[str, set[int]]         # per topic: stamps of the messages right after a recorded gap
    in_order: set[str] = field(default_factory=set)   # topics without header stamps: keyed by index


def _files(recording: str | Path | RecordingFiles) -> RecordingFiles:
    return recording if isinstance(recording, RecordingFiles) else recording_files([recording])


def read_streams(recording: str | Path | RecordingFiles, keys: set[str] | None) -> Streams:
    """Per channel topic: its messages grouped by stamp, its type, and where its recorder saw gaps;
    over every part of a split recording."""
    out = Streams({}, {}, {})
    cursor: dict[str, int] = {}   # per topic: the last stamp, or for one in order the next index
    files = _files(recording)
    for i, path in enumerate(files.paths):
        # each later file of a run begins after the recorder was away: what it missed is lost, as in a gap
        _read_part_streams(path, keys, out, cursor, after_outage=files.run_id is not None and i > 0)
    return out


def _read_part_streams(path: Path, keys: set[str] | None, out: Streams, cursor: dict[str, int],
                       after_outage: bool = False) -> None:
    streams, types, gap_ends = out.by_topic, out.types, out.gap_ends
    with open_mcap(path) as reader:
        summary = reader.get_summary()
        assert summary is not None
        kinds: dict[str, str] = {}
        for ch in summary.channels.values():
            if ch.topic in RECORDER_TOPICS or (keys is not None and bus_key(ch.topic) not in keys):
                continue
            schema = summary.schemas.get(ch.schema_id)
            # only ROS 2 messages in CDR are decoded
            known = schema if schema is not None and schema.encoding == "ros2msg" and ch.message_encoding == "cdr" else None
            name = msgtype_of_schema(known.name) if known is not None else None
            types.setdefault(ch.topic, name if name is not None and _registered(name) else None)
            streams.setdefault(ch.topic, {})
            kinds[ch.topic] = schema_stamp_kind(known.name, known.encoding, known.data) if known is not None else ""
            if not kinds[ch.topic]:
                out.in_order.add(ch.topic)
        here = {ch.topic for ch in summary.channels.values()} & set(streams)
        wanted = [*here, GAPS_TOPIC] if here else []
        resumed: set[str] = set()
        for _schema, channel, msg in reader.iter_messages(topics=wanted, log_time_order=True):
            if channel.topic == GAPS_TOPIC:
                try:
                    for g in Gap.from_message(messages.DiagnosticArray.decode(msg.data), msg.log_time):
                        if g.missed:
                            gap_ends.setdefault(g.topic, set()).add(g.stamp_ns)
                except messages.DecodeError:
                    pass
                continue
            topic = channel.topic
            if topic in out.in_order:
                key = cursor[topic] = cursor.get(topic, -1) + 1
                streams[topic][key] = [bytes(msg.data)]
                continue
            stamp = message_stamp_ns(kinds[topic], msg.data)
            key = cursor[topic] = stamp if stamp is not None else cursor.get(topic, 0)
            if after_outage and topic not in resumed:
                resumed.add(topic)
                gap_ends.setdefault(topic, set()).add(key)
            same = streams[topic].setdefault(key, [])
            if msg.data not in same:
                same.append(bytes(msg.data))


def _lost(stamp: int, stamps: list[int], gap_ends: set[int]) -> bool:
    """Whether a message stamped `stamp`, absent from a recording with these sorted stamps, falls in
    one of its recorded gaps: the next stamp the recording does hold came right after a gap."""
    i = bisect.bisect_right(stamps, stamp)
    return i < len(stamps) and stamps[i] in gap_ends


def _registered(msgtype: str) -> bool:
    try:
        messages.message_type(msgtype)
        return True
    except KeyError:
        return False


def flatten(obj: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(dotted field path, leaf value) of a decoded message; lists of messages get [i] indices."""
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            yield from flatten(getattr(obj, f.name), f"{prefix}{f.name}" if not prefix else f"{prefix}.{f.name}")
    elif isinstance(obj, list) and obj and dataclasses.is_dataclass(obj[0]):
        for i, item in enumerate(obj):
            yield from flatten(item, f"{prefix}[{i}]")
    else:
        yield prefix, obj


def field_difference(a: Any, b: Any) -> float | None:
    """Largest absolute difference of two leaf values: 0 when equal, inf for different lengths,
    None for non-numeric values that differ. NaN equals NaN (the same "no value" both times)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        x, y = np.asarray(a), np.asarray(b)
        if x.shape != y.shape:
            return math.inf
        if x.dtype.kind in "fiub" and y.dtype.kind in "fiub":
            x64, y64 = x.astype(np.float64), y.astype(np.float64)
            both_nan = np.isnan(x64) & np.isnan(y64)
            d = np.where(both_nan, 0.0, np.abs(x64 - y64))
            d = np.where(np.isnan(d), math.inf, d)   # NaN against a number
            return float(d.max()) if d.size else 0.0
        return 0.0 if np.array_equal(x, y) else None
    if isinstance(a, bool) or isinstance(b, bool) or not isinstance(a, (int, float)) or not isinstance(b, (int, float)):
        if isinstance(a, list) and isinstance(b, list) and len(a) != len(b):
            return math.inf if all(isinstance(v, (int, float)) for v in a + b) else None
        return 0.0 if a == b else None
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return 0.0
    gap = abs(float(a) - float(b))
    return math.inf if math.isnan(gap) else gap


def compare_payloads(td: TopicDiff, msgtype: str | None, stamp_ns: int, a: bytes, b: bytes) -> None:
    td.compared += 1
    if a == b:
        return
    td.diverged(stamp_ns)
    fields_a: dict[str, Any] | None = None
    if msgtype is not None:
        cls = messages.message_type(msgtype)
        try:
            fields_a, fields_b = dict(flatten(cls.decode(a))), dict(flatten(cls.decode(b)))
        except messages.DecodeError:
            fields_a = None
    if fields_a is None:
        _note(td, PAYLOAD, stamp_ns, None)
        return
    for name in sorted(set(fields_a) | set(fields_b)):
        if name not in fields_a or name not in fields_b:
            _note(td, name, stamp_ns, None)   # a list element one message has and the other lacks
            continue
        d = field_difference(fields_a[name], fields_b[name])
        if d != 0.0:
            _note(td, name, stamp_ns, d)


def _note(td: TopicDiff, name: str, stamp_ns: int, d: float | None) -> None:
    fd = td.fields.setdefault(name, FieldDiff(name))
    fd.mismatches += 1
    if d is not None:
        fd.max_abs = max(fd.max_abs, d)
        if len(fd.trace) < MAX_TRACE:
            fd.trace.append((stamp_ns, d))
    if fd.first_stamp_ns is None or stamp_ns < fd.first_stamp_ns:
        fd.first_stamp_ns = stamp_ns


def diff(path_a: str | Path | RecordingFiles, path_b: str | Path | RecordingFiles,
         keys: list[str] | None = None) -> list[TopicDiff]:
    wanted = {bus_key(k) for k in keys} if keys else None
    fa, fb = _files(path_a), _files(path_b)
    ra, rb = read_streams(fa, wanted), read_streams(fb, wanted)
    sa, sb, types_a, types_b = ra.by_topic, rb.by_topic, ra.types, rb.types
    if wanted is not None:
        absent = sorted(k for k in wanted if channel_topic(k) not in sa and channel_topic(k) not in sb)
        if absent:
            raise BadInput(f"topic(s) {absent} are in neither {fa.label} nor {fb.label}")
    out = []
    for topic in sorted(set(sa) | set(sb)):
        td = TopicDiff(topic, in_order=topic in ra.in_order or topic in rb.in_order)
        out.append(td)
        if topic not in sb or topic not in sa:
            td.missing_in = "B" if topic not in sb else "A"
            continue
        a, b = sa[topic], sb[topic]
        msgtype = types_a.get(topic) if types_a.get(topic) == types_b.get(topic) else None
        stamps_a, stamps_b = sorted(a), sorted(b)
        ends_a, ends_b = ra.gap_ends.get(topic, set()), rb.gap_ends.get(topic, set())
        for stamp in sorted(set(a) | set(b)):
            la, lb = a.get(stamp, []), b.get(stamp, [])
            for pa, pb in zip(la, lb, strict=False):
                compare_payloads(td, msgtype, stamp, pa, pb)
            if not lb and _lost(stamp, stamps_b, ends_b):
                td.lost_b += len(la)
            elif not la and _lost(stamp, stamps_a, ends_a):
                td.lost_a += len(lb)
            elif len(la) != len(lb):
                td.only_a += max(0, len(la) - len(lb))
                td.only_b += max(0, len(lb) - len(la))
                td.diverged(stamp)
    return out


def _s(ns: int | None, in_order: bool = False) -> str:
    """A header stamp in seconds, or for a topic compared in order the message's index."""
    return "-" if ns is None else f"#{ns}" if in_order else f"{ns * 1e-9:.6f} s"


def format_diff(result: list[TopicDiff], name_a: str, name_b: str) -> str:
    lines = [f"A = {name_a}", f"B = {name_b}", ""]
    rows = [("topic", "compared", "only A", "only B", "first divergence", "verdict")]
    for td in result:
        verdict = (f"only in {'A' if td.missing_in == 'B' else 'B'}" if td.missing_in
                   else "identical" if td.identical else f"{len(td.fields)} field(s) differ" if td.fields
                   else "different message counts" if td.in_order else "different stamps")
        if td.lost_a or td.lost_b:
            verdict += f" (lost by the recorder in gaps or while it was away: {td.lost_a} in A, {td.lost_b} in B)"
        rows.append((td.topic, str(td.compared), str(td.only_a), str(td.only_b),
                     _s(td.first_divergence_ns, td.in_order), verdict))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        lines.append("  ".join(c.ljust(w) if i in (0, 5) else c.rjust(w)
                               for i, (c, w) in enumerate(zip(r, widths, strict=False))).rstrip())
    detail = [td for td in result if td.fields]
    if detail:
        lines += ["", "fields that differ (max |A - B|, or the count of differing values):"]
        for td in detail:
            for fd in sorted(td.fields.values(), key=lambda f: (f.first_stamp_ns or 0, f.name)):
                size = f"{fd.max_abs:.6g}" if fd.max_abs else f"{fd.mismatches} differ"
                first_at = _s(fd.first_stamp_ns, td.in_order)
                lines.append(f"  {td.topic:<24} {fd.name:<30} {size:>14}   first at {first_at}, "
                             f"in {fd.mismatches} message(s)")
    identical = all(td.identical for td in result)
    lines += ["", "identical" if identical else "different"]
    return "\n".join(lines)


def plot_diff(result: list[TopicDiff], out: str | Path, title: str) -> Path | None:
    """|A - B| over stamps for the numeric fields that differ most; None when nothing numeric differs."""
    from tools.lib.plot import COLORS, Figure, Series
    fields = sorted(((td, fd) for td in result for fd in td.fields.values() if fd.trace and math.isfinite(fd.max_abs)),
                    key=lambda tf: -tf[1].max_abs)[:PLOT_FIELDS]
    if not fields:
        return None
    fig = Figure(2, (len(fields) + 1) // 2, title)
    for k, (td, fd) in enumerate(fields):
        t = np.array([s for s, _ in fd.trace], float) * (1.0 if td.in_order else 1e-9)
        d = np.array([v for _, v in fd.trace])
        fig.panel(k % 2, k // 2, f"{td.topic} {fd.name}: |A - B| (max {fd.max_abs:.3g})",
                  "message index" if td.in_order else "stamp (s)", "|A - B|",
                  [Series("", t, d, COLORS[k % len(COLORS)], markers=len(t) < 50),
                   Series("", t[:1], np.zeros(1), COLORS[0], line=False)])   # the axis from 0
    out = Path(out)
    fig.save(out)
    return out


# --- re-simulation ----------------------------------------------------------------------------------

@dataclass
class RecordedSession:
    launch_toml: str
    urdf: bytes | None
    goals: list[messages.MotionGoal]
    results: dict[str, int]       # goal id -> final MotionStatus state in the recording
    time_mode: str


def recorded_session(path: str | Path | RecordingFiles) -> RecordedSession:
    final = (messages.MotionStatus.SUCCEEDED, messages.MotionStatus.ABORTED, messages.MotionStatus.REJECTED,
             messages.MotionStatus.CANCELED)
    files = _files(path)
    att: dict[str, bytes] = {}
    meta: dict[str, dict[str, str]] = {}
    goals: dict[str, messages.MotionGoal] = {}
    results: dict[str, int] = {}
    for i, part in enumerate(files.paths):
        with open_mcap(part) as reader:
            if i == 0:   # every part carries the run's attachments and metadata
                att = {a.name: bytes(a.data) for a in reader.iter_attachments()}
                meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            for _schema, channel, msg in reader.iter_messages(topics=["/planner/goal", "/planner/status"],
                                                              log_time_order=True):
                try:
                    if channel.topic == "/planner/goal":
                        g = messages.MotionGoal.decode(msg.data)
                        goals.setdefault(g.goal_id, g)   # senders repeat a goal until it is heard
                    else:
                        st = messages.MotionStatus.decode(msg.data)
                        if st.state in final:
                            results.setdefault(st.goal_id, st.state)
                except messages.DecodeError:
                    continue
    if "launch.toml" not in att:
        raise BadInput(f"{path}: no launch.toml attachment: cannot re-simulate it")
    text = att["launch.toml"].decode(errors="replace")
    try:
        mode = meta.get("mason", {}).get("time_mode") or tomllib.loads(text).get("run", {}).get("time_mode", "lockstep")
    except tomllib.TOMLDecodeError as exc:
        raise BadInput(f"{path}: its launch.toml attachment is not TOML: {exc}") from None
    if not goals:
        raise BadInput(f"{path}: no planner/goal messages: nothing to re-simulate")
    return RecordedSession(text, att.get("robot.urdf"), list(goals.values()), results, mode)


def resim(path: str | Path, out: str | Path | None = None, *, echo: bool = False,
          goal_timeout_s: float = 300.0) -> tuple[Path, dict[str, int | None]]:
    """Run the recorded session again; returns the new recording and each goal's final state."""
    from shared import config as config_mod
    from shared.bus import Bus
    from shared.goal_client import send_goal
    from tools.lib.launcher import Launcher
    from tools.lib.variants import write_variant

    src = Path(path)
    session = recorded_session(src)
    if session.time_mode != "lockstep":
        raise BadInput(f"{src}: recorded in {session.time_mode!r} time mode; only lockstep runs re-simulate exactly")
    # next to A; for a split recording's directory, beside the directory
    dst = Path(out) if out else src.with_name((src.name if src.is_dir() else src.stem) + ".resim.mcap")
    finals: dict[str, int | None] = {}
    with tempfile.TemporaryDirectory(prefix="mason-resim-") as tmp_s:
        tmp = Path(tmp_s)
        base = tmp / "recorded.toml"
        base.write_text(session.launch_toml)
        # one file, even if A was split: the comparison reads it whole
        over: dict[str, Any] = {"launch": {"services": RESIM_SERVICES}, "run": {"name": "resim"},
                                "recorder": {"split_size_bytes": 0, "split_duration_s": 0.0}}
        if session.urdf is not None:
            urdf = tmp / "robot.urdf"
            urdf.write_bytes(session.urdf)
            over["robot"] = {"urdf": str(urdf)}
        try:
            cfg_path = write_variant(tmp, over, "resim.toml", base=base)
            launcher = Launcher(cfg_path, echo=echo)
        except (config_mod.ConfigError, tomllib.TOMLDecodeError) as exc:
            raise BadInput(f"{src}: its launch.toml cannot be used with this code: {exc}") from None
        try:
            launcher.start()
            with Bus(launcher.cfg.bus, "resim") as bus:
                for goal in session.goals:   # each as the Move goal it was
                    st, _ = send_goal(bus, messages.MoveGoal(goal.profile, goal.joint_names, goal.waypoints,
                                                             goal.named_sequence), timeout_s=goal_timeout_s)
                    finals[goal.goal_id] = None if st is None else st.state
        finally:
            codes = launcher.stop()
        if launcher.recording_path is None or not launcher.recording_path.exists():
            raise RuntimeError(f"the re-simulation wrote no recording (exit codes {codes})")
        if any(c not in (0, None) for c in codes.values()):
            raise RuntimeError(f"a service of the re-simulation failed: exit codes {codes}")
        shutil.move(str(launcher.recording_path), dst)
    return dst, finals


def _state_name(state: int | None) -> str:
    names = {v: k for k, v in vars(messages.MotionStatus).items() if k.isupper() and isinstance(v, int)}
    return "no result" if state is None else names.get(state, str(state))


def _refuse_parts_of_one(a: str, b: str | None) -> None:
    """Two parts of one split recording are not two runs; one part alone is compared, with a note."""
    pa = split_part(Path(a)) if not Path(a).is_dir() else None
    pb = split_part(Path(b)) if b is not None and not Path(b).is_dir() else None
    if pa is not None and pb is not None and pa.recording_id == pb.recording_id:
        raise BadInput(f"{a} and {b} are parts {pa.index} and {pb.index} of one split recording: to compare that "
                       f"run with another, pass its directory {Path(a).parent} and the other recording")
    for name, part in (("A", pa), ("B", pb)):
        if part is not None:
            print(f"diff: note: {name} is part {part.index} of a split recording; pass its directory "
                  f"{part.path.parent} to compare the whole run", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason diff", description=__doc__.splitlines()[0])
    p.add_argument("a", help="recording A (a file, or the directory of a split recording)")
    p.add_argument("b", nargs="?", help="recording B (not with --resim)")
    p.add_argument("--topics", nargs="+", metavar="KEY", help="keys to compare (default: all; with --resim: "
                   + " ".join(RESIM_TOPICS) + ")")
    p.add_argument("--resim", action="store_true", help="re-run A's lockstep session and compare with it")
    p.add_argument("-o", "--output", metavar="MCAP", help="with --resim: where the new recording goes")
    p.add_argument("--verbose", action="store_true", help="with --resim: echo the services' logs")
    p.add_argument("--png", metavar="FILE", help="where the plot of the differences goes (default: <A>.diff.png)")
    p.add_argument("--no-png", action="store_true", help="no plot of the differences")
    args = p.parse_args(argv)
    if args.resim == (args.b is not None):
        p.error("give two recordings, or one with --resim")
    try:
        _refuse_parts_of_one(args.a, args.b)
        if args.resim:
            b, finals = resim(args.a, args.output, echo=args.verbose)
            recorded = recorded_session(args.a).results
            for gid, state in finals.items():
                print(f"goal {gid}: {_state_name(state)} (recorded: {_state_name(recorded.get(gid))})")
            result = diff(args.a, b, args.topics or RESIM_TOPICS)
            print(format_diff(result, args.a, str(b)))
            other = str(b)
        else:
            result = diff(args.a, args.b, args.topics)
            print(format_diff(result, args.a, args.b))
            other = args.b
        if not args.no_png:
            out = Path(args.png) if args.png else Path(args.a).with_suffix(".diff.png")
            png = plot_diff(result, out, f"A = {Path(args.a).name}, B = {Path(other).name}: where they differ")
            if png is not None:
                print(f"plot: {png}")
    except BadInput as exc:
        print(f"diff: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (RuntimeError, TimeoutError) as exc:
        print(f"diff: error: {exc}", file=sys.stderr)
        return EXIT_DIFFERENT
    return 0 if all(td.identical for td in result) else EXIT_DIFFERENT


if __name__ == "__main__":
    sys.exit(main())
