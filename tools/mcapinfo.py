"""What is in a recording: per topic its type, message count, rate, first/last stamp and gaps;
attachments; metadata.

    mason info recordings/demo-20250101-120000.mcap
    mason info recordings/demo-20250101-120000/          # a split recording, as one
    mason info recordings/demo-…/demo-…_001.mcap recordings/demo-…/demo-…_002.mcap

Two clocks, kept apart: the run's simulated time is the messages' header stamps (a TFMessage's first
transform's), read from the payloads; wall-clock time is the MCAP log time (receipt; publish time is
the send time, on the same clock). `sim_duration_s` is the span of header stamps and
`wall_duration_s` that of receipt times. A topic whose every message is stamped gets its rate per
second of sim time (`rate_clock` "sim"), any other per second of wall clock ("wall").
Gaps are the recorder's `/recorder/gaps` diagnostics: messages a publisher sent (its sequence
numbers say so) that never reached the recorder.
A split recording (shared/recording/split.py), given as its directory or as several of its parts,
is summarised as one run, with a table of its parts; one part alone is summarised like any file.
This is the `mason info` command only: the figures are shared/recording/summary.py's, and a bad
file gives one line naming it and exit code 2 (shared/recording/reader.py).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from shared.recording.reader import EXIT_BAD_INPUT, BadInput
from shared.recording.split import recording_files
from shared.recording.summary import summarize_recording

MAX_GAP_LINES = 20


def _stamp(ns: int | None) -> str:
    return "-" if ns is None else f"{ns * 1e-9:.3f}"


def _span(s: float | None) -> str:
    return "- s (no stamped message)" if s is None else f"{s:.3f} s"


def format_summary(info: dict[str, Any]) -> str:
    lines = [f"file      {info['path']}",
             f"profile   {info['profile'] or '-'} (written by {info['library'] or '?'})",
             f"messages  {info['message_count']} over {_span(info['sim_duration_s'])} of sim time (header stamps "
             f"{_stamp(info['first_stamp_ns'])} to {_stamp(info['last_stamp_ns'])} s), "
             f"{info['wall_duration_s']:.3f} s of wall clock (receipt)", ""]
    if "parts" in info:
        lines[0] = f"recording {info['path']}"
        if "split" in info:
            split = info["split"]
            lines.insert(1, f"split     {split['parts']} part(s) of recording {split['recording_id']} "
                            f"({split['completeness']})")
        else:
            lines.insert(1, f"run       {info['run']['completeness']}")
        t0 = info["first_log_ns"] or 0
        prow: list[tuple[str, ...]] = [("part" if "split" in info else "file", "messages", "bytes", "from s", "to s",
                                        "ended by")]
        for p in info["parts"]:
            prow.append((Path(p["file"]).name, str(p["messages"]), str(p["size_bytes"]),
                         "-" if p["first_log_ns"] is None else f"{(p['first_log_ns'] - t0) * 1e-9:.3f}",
                         "-" if p["last_log_ns"] is None else f"{(p['last_log_ns'] - t0) * 1e-9:.3f}", p["ended_by"]))
        pw = [max(len(r[i]) for r in prow) for i in range(len(prow[0]))]
        for r in prow:
            lines.insert(-1, "  ".join(c.ljust(w) if i in (0, 5) else c.rjust(w)
                                       for i, (c, w) in enumerate(zip(r, pw, strict=False))).rstrip())
        lines.insert(-1, "(from/to: receipt times after the first message)")
    rows: list[tuple[str, ...]] = [("topic", "type", "count", "rate Hz", "per", "first stamp s", "last stamp s",
                                    "missed")]
    for name, t in info["topics"].items():
        rate = "-" if t["rate_hz"] is None else f"{t['rate_hz']:.1f}"
        missed = f"{t['missed']} in {t['gaps']} gap(s)" if t["gaps"] else "-"
        rows.append((name, t["type"] or f"({t['encoding']})", str(t["count"]), rate, t["rate_clock"],
                     _stamp(t["first_stamp_ns"]), _stamp(t["last_stamp_ns"]), missed))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        cells = enumerate(zip(r, widths, strict=False))
        lines.append("  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in cells))
    lines.append("(rate per second of sim time (header stamps) for a topic whose every message is stamped, "
                 "else per second of wall clock (receipt); first/last: header stamps)")
    lines.append("")
    outages = info.get("outages", [])
    if outages:
        t0 = info["first_log_ns"] or 0
        lines.append(f"recorder away ({len(outages)} time(s): nothing was recorded between these receipt times)")
    for o in outages:
        span = "?" if o["away_s"] is None else \
            f"{(o['from_log_ns'] - t0) * 1e-9:.3f} s to {(o['to_log_ns'] - t0) * 1e-9:.3f} s ({o['away_s']:.3f} s)"
        counted = ", ".join(f"{t} {'?' if n is None else n}" for t, n in sorted(o["missed"].items()))
        lines.append(f"  {span}: {o['reason']}; messages missed: {counted or 'not countable'}")
    gaps = info["gaps"]
    lines.append(f"gaps ({sum(g['missed'] for g in gaps)} messages missed)" if gaps else "gaps (none)")
    for g in gaps[:MAX_GAP_LINES]:
        what = f"{g['missed']} missed" if g["missed"] else "out of order"
        lines.append(f"  {g['topic']:<24} {what:<14} sequence {g['expected_sn']} expected, "
                     f"{g['received_sn']} received, "
                     f"at {_stamp(g['stamp_ns'])} s, publisher {g['publisher']}")
    if len(gaps) > MAX_GAP_LINES:
        lines.append(f"  ... and {len(gaps) - MAX_GAP_LINES} more")
    peers = info.get("peers", [])
    t0 = info["first_log_ns"] or 0
    lines.append("peers (services joining and leaving the bus)" if peers else "peers (none recorded)")
    for e in peers[:MAX_GAP_LINES]:
        lines.append(f"  {(e['log_time_ns'] - t0) * 1e-9:9.3f} s  {e['service']:<14} "
                     f"{'joined' if e['alive'] else 'LEFT'}"
                     f"   (stamp {_stamp(e['stamp_ns'])} s)")
    if len(peers) > MAX_GAP_LINES:
        lines.append(f"  ... and {len(peers) - MAX_GAP_LINES} more")
    skipped = info["metadata"].get("mason.skipped", {})
    lines.append("not recorded" if skipped else "not recorded (nothing)")
    for topic, why in sorted(skipped.items()):
        lines.append(f"  {topic:<24} {why}")
    lines.append("attachments" if info["attachments"] else "attachments (none)")
    for a in info["attachments"]:
        lines.append(f"  {a['name']:<24} {a['media_type']:<24} {a['size_bytes']} bytes")
    lines.append("metadata" if info["metadata"] else "metadata (none)")
    for name, kv in info["metadata"].items():
        lines.append(f"  {name}")
        for k, v in kv.items():
            if "\n" in v:   # rosbag2's serialized_metadata: a YAML document, shown by size only
                v = f"({len(v.splitlines())} lines of YAML)"
            lines.append(f"    {k:<26} {v}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason info", description=__doc__.splitlines()[0])
    p.add_argument("file", nargs="+",
                   help="MCAP recording, the directory of a split recording, or several of its parts")
    p.add_argument("--no-png", action="store_true", help="do not write the one-page summary PNG next to the recording")
    args = p.parse_args(argv)
    try:
        files = recording_files(args.file)
        info = summarize_recording(files)
    except BadInput as exc:
        print(f"mcapinfo: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(format_summary(info))
    if not args.no_png:
        from tools.lib.summary import summary_path, wall_report_of, write_summary
        out = summary_path(files)
        try:
            write_summary(args.file, out, wall_report_of(out.with_suffix(".json")))
            print(f"\nsummary   {out}")
        except OSError as exc:
            print(f"mcapinfo: note: no summary PNG ({exc})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
