"""What is in a recording: per topic its type, message count, rate, first/last stamp and gaps;
attachments; metadata; and for a split recording or a restarted recorder's run, its files.

Two clocks, kept apart: the run's simulated time is the messages' header stamps (a TFMessage's first
transform's), read from the payloads; wall-clock time is the MCAP log time (receipt). A topic whose
every message is stamped gets its rate per second of sim time (`rate_clock` "sim"), any other per
second of wall clock ("wall"). Gaps are the recorder's `/recorder/gaps` diagnostics. `mason info`
(tools/mcapinfo.py) formats this; the soak, chaos and tests read the numbers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from shared.messages import DecodeError, DiagnosticArray
from shared.recording.format import (
    GAPS_TOPIC,
    PEERS_TOPIC,
    RECORDER_TOPICS,
    SN_MOD,
    Gap,
    Outage,
    message_stamp_ns,
    peer_events,
    schema_stamp_kind,
)
from shared.recording.reader import open_mcap
from shared.recording.rosbag2 import ROSBAG2_METADATA
from shared.recording.split import SPLIT_END_METADATA, SPLIT_METADATA, RecordingFiles

ONE_STREAM_RATIO = 100   # a topic whose numbers go back at most once per this many messages has one publisher at a time


def summarize(path: str | Path) -> dict[str, Any]:
    """Topics, counts, rates, stamps, duration, attachments and metadata of an MCAP file."""
    with open_mcap(path) as reader:
        header = reader.get_header()
        summary = reader.get_summary()
        assert summary is not None   # open_mcap refuses files without one
        # count, first and last header stamp, stamped messages, first and last receipt
        per: dict[int, list[int]] = {cid: [0, -1, -1, 0, -1, -1] for cid in summary.channels}
        kinds = {cid: schema_stamp_kind(s.name, s.encoding, s.data) if (s := summary.schemas.get(ch.schema_id)) else ""
                 for cid, ch in summary.channels.items()}
        # first and last MCAP sequence, and how often it went back: one publisher's numbers (went
        # back only when it restarted) let a restarted recorder's run count what it missed on them
        seq: dict[int, list[int]] = {}
        log_first, log_last = -1, -1
        gaps: list[Gap] = []
        outages: list[Outage] = []
        peers: list[dict[str, Any]] = []
        for _schema, channel, msg in reader.iter_messages(log_time_order=False):
            if channel.topic == GAPS_TOPIC:
                try:
                    array = DiagnosticArray.decode(msg.data)
                    gaps.extend(Gap.from_message(array, msg.log_time))
                    outages.extend(Outage.from_message(array, msg.log_time))
                except DecodeError:
                    pass   # counted below like any message; not a gap record we can read
            elif channel.topic == PEERS_TOPIC:
                try:
                    peers += [{"service": name, "alive": alive, "log_time_ns": msg.log_time,
                               "stamp_ns": message_stamp_ns("first", msg.data)}
                              for name, alive in peer_events(msg.data)]
                except DecodeError:
                    pass
            sq = seq.get(channel.id)
            if sq is None:
                seq[channel.id] = [msg.sequence, msg.sequence, 0]
            else:
                sq[2] += msg.sequence <= sq[1]
                sq[1] = msg.sequence
            row = per.setdefault(channel.id, [0, -1, -1, 0, -1, -1])
            row[0] += 1
            t = message_stamp_ns(kinds.get(channel.id, ""), msg.data)
            if t is not None:
                row[1] = t if row[1] < 0 else min(row[1], t)
                row[2] = max(row[2], t)
                row[3] += 1
            row[4] = msg.log_time if row[4] < 0 else min(row[4], msg.log_time)
            row[5] = max(row[5], msg.log_time)
            log_first = msg.log_time if log_first < 0 else min(log_first, msg.log_time)
            log_last = max(log_last, msg.log_time)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = [{"name": a.name, "media_type": a.media_type, "size_bytes": a.data_size}
                       for a in summary.attachment_indexes]

    gaps_by_topic: dict[str, list[Gap]] = {}
    for g in gaps:
        gaps_by_topic.setdefault(g.topic, []).append(g)
    topics: dict[str, dict[str, Any]] = {}
    for cid, (count, first, last, stamped, log_a, log_b) in sorted(per.items(),
                                                                  key=lambda kv: summary.channels[kv[0]].topic):
        ch = summary.channels[cid]
        schema = summary.schemas.get(ch.schema_id)
        clock, span_s = ("sim", (last - first) * 1e-9) if count and stamped == count \
            else ("wall", (log_b - log_a) * 1e-9)
        topics[ch.topic] = {
            "type": schema.name if schema else "",
            "encoding": ch.message_encoding,
            "count": count,
            "stamped": stamped,                 # messages with a header stamp
            "rate_hz": (count - 1) / span_s if count > 1 and span_s > 0 else None,
            "rate_clock": clock,                # what rate_hz counts per second of: "sim" or "wall"
            "first_stamp_ns": first if stamped else None,
            "last_stamp_ns": last if stamped else None,
            "first_log_ns": log_a if count else None,
            "last_log_ns": log_b if count else None,
            "gaps": len(gaps_by_topic.get(ch.topic, [])),
            "missed": sum(g.missed for g in gaps_by_topic.get(ch.topic, [])),
            "first_sequence": seq[cid][0] if cid in seq else None,
            "last_sequence": seq[cid][1] if cid in seq else None,
            # one publisher at a time (several interleaved go back about every other message)
            "one_stream": cid in seq and seq[cid][2] * ONE_STREAM_RATIO < count,
        }
    return {
        "path": str(path),
        "profile": header.profile,
        "library": header.library,
        "message_count": sum(t["count"] for t in topics.values()),
        **_sim_span(topics),
        "wall_duration_s": (log_last - log_first) * 1e-9 if log_first >= 0 else 0.0,
        "first_log_ns": log_first if log_first >= 0 else None,
        "last_log_ns": log_last if log_last >= 0 else None,
        "size_bytes": Path(path).stat().st_size,
        "topics": topics,
        "attachments": attachments,
        "metadata": metadata,
        "gaps": [{"topic": g.topic, "publisher": g.publisher, "expected_sn": g.expected_sn,
                  "received_sn": g.received_sn, "missed": g.missed, "log_time_ns": g.log_time_ns,
                  "stamp_ns": g.stamp_ns} for g in gaps],
        "peers": sorted(peers, key=lambda e: e["log_time_ns"]),
        "outages": [{"follows": o.follows, "reason": o.reason, "log_time_ns": o.log_time_ns} for o in outages],
    }


def _sim_span(topics: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The span of the topics' header stamps: the run's simulated time (None without any stamp)."""
    firsts = [t["first_stamp_ns"] for t in topics.values() if t["first_stamp_ns"] is not None]
    lasts = [t["last_stamp_ns"] for t in topics.values() if t["last_stamp_ns"] is not None]
    first, last = min(firsts, default=None), max(lasts, default=None)
    return {"sim_duration_s": (last - first) * 1e-9 if first is not None and last is not None else None,
            "first_stamp_ns": first, "last_stamp_ns": last}


_PER_PART = (SPLIT_METADATA, SPLIT_END_METADATA, ROSBAG2_METADATA)   # records that differ from part to part


def summarize_recording(files: RecordingFiles) -> dict[str, Any]:
    """`summarize` of one file, or of the parts of a split recording merged into one run (counts
    added, stamps and rates over the whole, gaps of every part), with a `parts` table."""
    if not files.split and files.run_id is None:
        return summarize(files.paths[0])
    infos = [summarize(p) for p in files.paths]
    topics: dict[str, dict[str, Any]] = {}
    for info in infos:
        for name, t in info["topics"].items():
            m = topics.setdefault(name, {**t, "count": 0, "stamped": 0, "first_stamp_ns": None, "last_stamp_ns": None,
                                         "first_log_ns": None, "last_log_ns": None, "gaps": 0, "missed": 0})
            for k in ("count", "stamped", "gaps", "missed"):
                m[k] += t[k]
            for k, pick in (("first_stamp_ns", min), ("last_stamp_ns", max), ("first_log_ns", min),
                            ("last_log_ns", max)):
                if t[k] is not None:
                    m[k] = t[k] if m[k] is None else pick(m[k], t[k])
    for name, m in topics.items():
        # over the time each file covers: the time between files (an outage) is no time of the topic's
        m["rate_clock"] = "sim" if m["count"] and m["stamped"] == m["count"] else "wall"
        first, last = ("first_stamp_ns", "last_stamp_ns") if m["rate_clock"] == "sim" \
            else ("first_log_ns", "last_log_ns")
        spans = [((t["count"] - 1), (t[last] - t[first]) * 1e-9)
                 for t in (i["topics"].get(name) for i in infos) if t and t["count"] > 1 and t[first] is not None]
        span_s = sum(sp for _, sp in spans)
        m["rate_hz"] = sum(n for n, _ in spans) / span_s if span_s > 0 else None
    topics = dict(sorted(topics.items()))
    logs = [(i["first_log_ns"], i["last_log_ns"]) for i in infos if i["first_log_ns"] is not None]
    head = infos[0]
    outages = run_outages(files.paths, infos) if files.run_id is not None else []
    parts = []
    for i, (path, info) in enumerate(zip(files.paths, infos, strict=False)):
        ended = info["metadata"].get(SPLIT_END_METADATA, {})
        if files.run_id is not None:   # what ended a file of a run: the recorder leaving, or the run's end
            ended = {"reason": outages[i]["reason"], "last": "false"} if i < len(outages) else \
                {"reason": "the end of the run", "last": "true"}
        parts.append({"file": str(path), "messages": info["message_count"], "size_bytes": info["size_bytes"],
                      "first_log_ns": info["first_log_ns"], "last_log_ns": info["last_log_ns"],
                      "ended_by": ended.get("reason", "-") if ended else "(no end record: recovered?)",
                      "last": ended.get("last") == "true"})
    whole = {"complete": files.whole, "completeness": files.completeness()}
    return {
        "path": files.label,
        "profile": head["profile"],
        "library": head["library"],
        "message_count": sum(t["count"] for t in topics.values()),
        **_sim_span(topics),
        "wall_duration_s": (max(b for _, b in logs) - min(a for a, _ in logs)) * 1e-9 if logs else 0.0,
        "first_log_ns": min((a for a, _ in logs), default=None),
        "last_log_ns": max((b for _, b in logs), default=None),
        "size_bytes": sum(i["size_bytes"] for i in infos),
        "topics": topics,
        "attachments": head["attachments"],   # every part carries the run's attachments
        "metadata": {k: v for k, v in head["metadata"].items() if k not in _PER_PART},
        "gaps": [g for i in infos for g in i["gaps"]],
        "peers": [e for i in infos for e in i["peers"]],
        **({"split": {"recording_id": files.parts[0].recording_id, "parts": len(parts), **whole}}
           if files.parts is not None else {"run": {"run_id": files.run_id, "files": len(parts), **whole}}),
        "parts": parts,
        "outages": outages,
    }


def run_outages(paths: list[Path], infos: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """What went unrecorded between each two files of a run: the receipt times from the last
    message of one to the first of the next, why (the later file's outage record), and, on each
    topic whose numbers are one publisher's in both files, how many messages (None where they went
    back: its publisher restarted too, and what it sent meanwhile cannot be counted)."""
    out = []
    for (pa, a), (pb, b) in zip(zip(paths, infos, strict=False), zip(paths[1:], infos[1:], strict=False), strict=False):
        reason = b["outages"][0]["reason"] if b["outages"] else \
            b["metadata"].get("mason", {}).get("follows_reason", "unknown")
        missed: dict[str, int | None] = {}
        for topic, tb in b["topics"].items():
            ta = a["topics"].get(topic)
            if ta is None or topic in RECORDER_TOPICS or not (ta["one_stream"] and tb["one_stream"]):
                continue
            d = (tb["first_sequence"] - ta["last_sequence"] - 1) % SN_MOD
            missed[topic] = d if d < SN_MOD // 2 else None
        t_a, t_b = a["last_log_ns"], b["first_log_ns"]
        out.append({"before": str(pa), "after": str(pb), "reason": reason, "from_log_ns": t_a, "to_log_ns": t_b,
                    "away_s": (t_b - t_a) * 1e-9 if t_a is not None and t_b is not None else None,
                    "missed": missed})
    return out
