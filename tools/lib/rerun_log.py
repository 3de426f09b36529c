"""A recording drawn in Rerun: an MCAP file from the recorder converted to a Rerun `.rrd` file.

`convert` is what `mason replay` (tools/replay.py), the demos, the summary page and the screenshots
call; the live view (tools/view.py) draws with the same pieces (`take_series`,
`log_series_and_logs`, ...). What goes where (entities, units, colours, log levels) is
tools/lib/viewmodel.py's; everything time-varying is on the `sim_time` timeline (the header stamps).
The stamped 1 kHz series are cut out of the decompressed chunks (shared/recording/chunks.py) and
decoded as columns (tools/lib/rerun_read.py), then sent with Rerun's columnar API, so a
recording converts at many times real time.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import tempfile
import tomllib
import uuid
import xml.etree.ElementTree as ET
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
from mcap.exceptions import McapError
from mcap.records import ChunkIndex
from numpy.lib.stride_tricks import sliding_window_view
from rerun.urdf import UrdfTree
from tqdm import tqdm

from shared import topics
from shared.messages import DecodeError, message_type
from shared.recording.chunks import chunk_read_length, decode_chunk, index_offsets, walk_offsets
from shared.recording.format import bus_key, msgtype_of_schema
from shared.recording.layout import (
    MESSAGE,
    MESSAGE_FIXED_SIZE,
    MESSAGE_HEADER_SIZE,
    MESSAGE_PUBLISH_TIME_AT,
    OP_MESSAGE,
    RECORD,
)
from shared.recording.reader import open_mcap
from shared.recording.split import RecordingFiles, recording_files
from tools.lib import viewmodel as vm
from tools.lib.rerun_geometry import joint_chain, joint_transforms, link_positions
from tools.lib.rerun_read import Block, Payloads, Recording, decode_columns, get_field

log = logging.getLogger("mason.replay")
SIM_TIME = vm.SIM_TIME
MAX_PATH_POINTS = 2000          # the tool path polyline: enough to look smooth, cheap to draw
PATH_PERIOD_S = 0.01            # tool positions at <= 100 Hz of sim time: one forward kinematics each
TRANSFORM_PERIOD_S = 0.01       # joint transforms at <= 100 Hz: the viewer plays at 60 fps anyway




SERIES = vm.SERIES
_STAMP = ("header.stamp.sec", "header.stamp.nanosec")


def _add(rec: Recording, row: vm.Row, t_s: np.ndarray, names: tuple[str, ...], values: np.ndarray) -> None:
    pattern = row.pattern
    if row.scale != 1.0:
        values = values * row.scale
    if values.ndim == 2 and values.shape[1] == len(names) and len(names) and len(t_s):
        rec.rows[pattern].append((t_s, names, values))   # empty arrays mean "not reported"


def take_series(rec: Recording, key: str, msgtype: str, payloads: Payloads, topic: str) -> None:
    names_field, series = SERIES[key]
    decoded = decode_columns(msgtype, payloads.blocks(), [*_STAMP, *(row.field for row in series)])
    if decoded.undecodable:
        rec.undecodable[topic] += decoded.undecodable
    for first, cols in decoded.groups:
        t_s = (cols[_STAMP[0]][:, 0].astype(np.int64) * 1_000_000_000 + cols[_STAMP[1]][:, 0]) * 1e-9
        names = tuple(get_field(first, names_field))
        for row in series:
            _add(rec, row, t_s, names, cols[row.field])
    for msg in decoded.singles:
        t_s = np.array([msg.header.stamp.ns * 1e-9])
        names = tuple(get_field(msg, names_field))
        for row in series:
            _add(rec, row, t_s, names, np.asarray(get_field(msg, row.field), float).reshape(1, -1))


def take_event(rec: Recording, key: str, msg: Any) -> None:
    for path, t_s, text, level in vm.log_entries(key, msg):
        rec.logs[path].append((t_s, text, level))


def _chunk_payloads(path: Path, chunk_indexes: Sequence[ChunkIndex], wanted: dict[int, Payloads],
                    progress: Any) -> None:
    """Add the wanted channels' messages to their Payloads, chunk by chunk in file order. The
    message index after each chunk gives every message's offset, so headers and payloads are cut
    out with numpy (a sliding-window view indexed by the offsets: one C copy per block, no Python
    object per message); a chunk without message indexes is walked record by record. (Reading
    ahead in threads while zstd and zlib release the GIL measured slower on 2 busy cores: the
    threads' GIL hand-overs cost more than the overlap gained.)"""
    with path.open("rb") as f:
        for ci in sorted(chunk_indexes, key=lambda c: c.chunk_start_offset):
            progress.update(ci.chunk_length)
            if ci.message_index_offsets and not (wanted.keys() & ci.message_index_offsets.keys()):
                continue   # no message of a drawn channel in this chunk
            f.seek(ci.chunk_start_offset)
            data, index = decode_chunk(f.read(chunk_read_length(ci, True)), ci, True)
            _cut_chunk(ci, data, index, wanted)


def _cut_chunk(ci: ChunkIndex, data: bytes, index: bytes, wanted: dict[int, Payloads]) -> None:
    arr = np.frombuffer(data, np.uint8)
    offsets = index_offsets(index, wanted.keys()) if ci.message_index_length else walk_offsets(data, wanted.keys())
    where = f"chunk at offset {ci.chunk_start_offset}"
    for cid, at in offsets.items():
        if not len(at):
            continue
        if len(at) <= FEW_MESSAGES:   # an event topic: numpy's per-call cost would outweigh the work
            _cut_few(where, data, at.tolist(), wanted[cid])
            continue
        if at.min() < 0 or at.max() + MESSAGE_HEADER_SIZE > len(arr):
            raise McapError(f"{where}: a message index points outside its messages")
        heads = sliding_window_view(arr, MESSAGE_HEADER_SIZE)[at]   # opcode, length, channel, sequence, times
        if not (heads[:, 0] == OP_MESSAGE).all():
            raise McapError(f"{where}: a message index points outside its messages")
        sizes = np.ascontiguousarray(heads[:, 1:9]).view("<u8").ravel().astype(np.int64) - MESSAGE_FIXED_SIZE
        publish = np.ascontiguousarray(heads[:, MESSAGE_PUBLISH_TIME_AT:MESSAGE_HEADER_SIZE]).view("<u8")
        publish = publish.ravel()
        if (sizes < 0).any() or (at + MESSAGE_HEADER_SIZE + sizes).max() > len(arr):
            raise McapError(f"{where}: a message runs past the chunk")
        starts = at + MESSAGE_HEADER_SIZE
        one_size = (sizes == sizes[0]).all()
        for size in [int(sizes[0])] if one_size else np.unique(sizes).tolist():
            sel = slice(None) if one_size else sizes == size
            rows = starts[sel]
            block = sliding_window_view(arr, size)[rows] if size else np.zeros((len(rows), 0), np.uint8)
            wanted[cid].add_block(size, block, publish[sel])


FEW_MESSAGES = 16   # per channel and chunk: up to this many are cut out one by one


def _cut_few(where: str, data: bytes, starts: list[int], out: Payloads) -> None:
    for a in starts:
        if a < 0 or a + MESSAGE_HEADER_SIZE > len(data):
            raise McapError(f"{where}: a message index points outside its messages")
        op, length, _cid, _seq, _log, publish = MESSAGE.unpack_from(data, a)
        if op != OP_MESSAGE:
            raise McapError(f"{where}: a message index points outside its messages")
        if length < MESSAGE_FIXED_SIZE or a + RECORD.size + length > len(data):
            raise McapError(f"{where}: a message runs past the chunk")
        out.add_bytes(data[a + MESSAGE_HEADER_SIZE:a + RECORD.size + length], publish)


EVENTS = vm.EVENTS
# gathered but left as bytes, for tools/lib/replay_base.py to decode (the mobile base's poses and scans)
RAW = {topics.BASE_TRUTH.key, topics.ODOM.key, topics.SCAN.key, topics.WALL_GOAL.key}


def read_recording(recording: str | Path | Sequence[str | Path] | RecordingFiles) -> Recording:
    """Count every message and decode those the replay draws, from one file or every part of a split
    recording (as one run: the parts' messages are gathered per topic, then decoded together);
    BadInput for files that are not usable MCAP."""
    files = recording if isinstance(recording, RecordingFiles) else \
        recording_files([recording] if isinstance(recording, (str, Path)) else recording)
    rec = Recording()
    payloads: dict[tuple[str, str, str], Payloads] = defaultdict(Payloads)   # (topic, key, type) -> messages
    for i, path in enumerate(files.paths):
        _read_part(path, rec, payloads, first=i == 0)
    if files.split:
        rec.parts = [p.name for p in files.paths]
    for (topic, key, msgtype), items in payloads.items():
        try:
            cls: Any = message_type(msgtype)
        except KeyError:
            rec.undecodable[topic] += items.count
            continue
        if key in SERIES:
            take_series(rec, key, msgtype, items, topic)
            continue
        if key in RAW:
            rec.raw[key].append((msgtype, items))
            continue
        for data in items.messages():
            try:
                take_event(rec, key, cls.decode(data))
            except DecodeError:
                rec.undecodable[topic] += 1
    # the span of the drawn messages' header stamps, as decoded: the run's sim time
    times = [t for blocks in rec.rows.values() for t, _, _ in blocks if len(t)]
    times += [np.array([e[0] for e in entries]) for entries in rec.logs.values() if entries]
    if times:
        rec.stamp(round(min(float(t.min()) for t in times) * 1e9))
        rec.stamp(round(max(float(t.max()) for t in times) * 1e9))
    return rec


def _read_part(path: Path, rec: Recording, payloads: dict[tuple[str, str, str], Payloads], first: bool) -> None:
    """Count one file's messages into `rec` and gather the drawn ones into `payloads`; the first
    part gives the attachments and metadata (every part carries the same)."""
    with open_mcap(path) as reader:
        summary = reader.get_summary()
        assert summary is not None
        if first:
            rec.attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
            rec.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        drawn: dict[int, Payloads] = {}   # channel id -> where its messages go
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            key = bus_key(ch.topic)
            if (key in SERIES or key in EVENTS or key in RAW) and schema is not None and schema.encoding == "ros2msg" \
                    and ch.message_encoding == "cdr":
                drawn[cid] = payloads[(ch.topic, key, msgtype_of_schema(schema.name))]
        if summary.chunk_indexes:
            stats = summary.statistics
            for cid, n in (stats.channel_message_counts.items() if stats else ()):
                if cid in summary.channels:
                    rec.counts[summary.channels[cid].topic] += n
            total = sum(c.chunk_length for c in summary.chunk_indexes)
            with tqdm(total=total, unit="B", unit_scale=True, desc=path.name, disable=None, leave=False) as bar:
                _chunk_payloads(path, summary.chunk_indexes, drawn, bar)
        else:   # an unchunked file: the general reader
            for _schema, channel, msg in reader.iter_messages(log_time_order=False):
                rec.counts[channel.topic] += 1
                if channel.id in drawn:
                    drawn[channel.id].add_bytes(msg.data, msg.publish_time)


def per_joint(rows: list[Block]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Blocks of (t, names, values) as one time-sorted (t_s, value) pair of arrays per joint name.
    When every block names the same joints (the usual case) they share one time array, the same
    object, so a caller builds one time column (and one decimation) for all of them."""
    names_seen = {names for _, names, _ in rows}
    if len(names_seen) == 1:
        (names,) = names_seen
        if len(set(names)) == len(names):
            t = rows[0][0] if len(rows) == 1 else np.concatenate([r[0] for r in rows])
            v = rows[0][2] if len(rows) == 1 else np.vstack([r[2] for r in rows])
            if len(t) > 1 and not (t[1:] >= t[:-1]).all():   # stamps arrive in order unless reordered
                order = np.argsort(t, kind="stable")
                t, v = t[order], v[order]
            by_joint = np.ascontiguousarray(v.T)   # one contiguous row per joint
            return {name: (t, by_joint[i]) for i, name in enumerate(names)}
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
    for t_arr, names, v_arr in rows:
        for i, name in enumerate(names):
            parts[name].append((t_arr, v_arr[:, i]))
    out = {}
    for name, chunks in parts.items():
        t = np.concatenate([c[0] for c in chunks])
        v = np.concatenate([c[1] for c in chunks])
        order = np.argsort(t, kind="stable")
        out[name] = (t[order], v[order])
    return out


def decimate(t_s: np.ndarray, period_s: float) -> np.ndarray:
    """Indices of the first sample in each `period_s` bin of sorted times."""
    if len(t_s) == 0:
        return np.zeros(0, dtype=int)
    bins = np.floor((t_s - t_s[0]) / period_s).astype(np.int64)
    return np.flatnonzero(np.r_[True, bins[1:] != bins[:-1]])


def time_columns(t_s: np.ndarray) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(SIM_TIME, duration=t_s)]


class _PerTimes:
    """What is computed once per time array (a time column, a decimation) however many series share
    it; keyed by identity, holding each array so its id stays its own."""

    def __init__(self) -> None:
        self._cache: dict[tuple[int, str], tuple[np.ndarray, Any]] = {}

    def get(self, t_s: np.ndarray, what: str, make: Any) -> Any:
        hit = self._cache.get((id(t_s), what))
        if hit is None or hit[0] is not t_s:
            hit = self._cache[(id(t_s), what)] = (t_s, make(t_s))
        return hit[1]


def _repeated_utf8(text: str, n: int) -> pa.Array:
    """n copies of one string as an Arrow utf8 array, built from two buffers, not n Python strings."""
    b = text.encode()
    offsets = np.arange(n + 1, dtype=np.int32) * len(b)
    return pa.StringArray.from_buffers(n, pa.py_buffer(offsets), pa.py_buffer(b * n))


def log_robot(stream: rr.RecordingStream, urdf: Path, positions: dict[str, tuple[np.ndarray, np.ndarray]]) -> UrdfTree:
    stream.log_file_from_path(urdf, static=True)
    tree = UrdfTree.from_file_path(urdf)
    log_joint_transforms(stream, tree, positions)
    return tree


def log_joint_transforms(stream: rr.RecordingStream, tree: UrdfTree,
                         positions: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """One Transform3D column per moving joint, from (t_s, q) per joint name; mimics follow their leader."""
    per_t = _PerTimes()
    for joint in tree.joints():
        if joint.joint_type == "fixed":
            continue
        if joint.name in positions:
            t, q = positions[joint.name]
        elif joint.mimic is not None and joint.mimic.joint in positions:
            t, lead = positions[joint.mimic.joint]
            q = joint.mimic.multiplier * lead + joint.mimic.offset
        else:
            continue
        keep, t_cols = per_t.get(t, "transforms", lambda t_s: (k := decimate(t_s, TRANSFORM_PERIOD_S),
                                                                 time_columns(t_s[k])))
        # no clamping: the replay shows what was measured, even past a limit
        translation, quaternion = joint_transforms(joint, q[keep])
        n = len(keep)
        stream.send_columns(f"transforms/{joint.name}", t_cols, rr.Transform3D.columns(
            translation=translation, quaternion=quaternion,
            parent_frame=_repeated_utf8(joint.parent_link, n), child_frame=_repeated_utf8(joint.child_link, n)))


_SCALARS = rr.Scalars.descriptor_scalars()


def scalars_column(v: np.ndarray, offsets: np.ndarray | None = None) -> rr.ComponentColumn:
    """What `rr.Scalars.columns(scalars=v)` gives for a 1-D float array (a test checks it), built
    straight from one Arrow array: rerun's generic path costs more than the sending for 60 series.
    `offsets`: np.arange(len(v) + 1, dtype=np.int32), shared by series of one length."""
    values = pa.array(np.asarray(v, np.float64), pa.float64())
    if offsets is None:
        offsets = np.arange(len(values) + 1, dtype=np.int32)
    return rr.ComponentColumn(_SCALARS, rr.components.ScalarBatch(values), offsets=offsets)


def log_series_and_logs(stream: rr.RecordingStream, series: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]],
                        logs: dict[str, list[tuple[float, str, str]]]) -> None:
    """The plots (one Scalars column per row pattern and joint) and the text logs."""
    per_t = _PerTimes()
    for pattern, by_joint in series.items():
        for name, (t, v) in by_joint.items():
            offsets = per_t.get(t, "offsets", lambda t_s: np.arange(len(t_s) + 1, dtype=np.int32))
            stream.send_columns(pattern.format(name), per_t.get(t, "all", time_columns), [scalars_column(v, offsets)])
    for path, entries in logs.items():
        if not entries:
            continue
        entries.sort(key=lambda e: e[0])
        stream.send_columns(path, time_columns(np.array([e[0] for e in entries])),
                            rr.TextLog.columns(text=[e[1] for e in entries], level=[e[2] for e in entries]))




def log_tool(stream: rr.RecordingStream, urdf: Path, tool_frame: str, base_frame: str, rows: list[Block]) -> None:
    try:
        chain = joint_chain(UrdfTree.from_file_path(urdf), tool_frame)
    except ValueError as exc:
        log.warning("no tool path: %s", exc)
        return
    # every measured sample as one joint vector (names mapped once per block), in stamp order
    t_all = np.concatenate([r[0] for r in rows])
    names = sorted({n for _, block_names, _ in rows for n in block_names})
    q_all = np.zeros((len(names), len(t_all)))
    col = {n: i for i, n in enumerate(names)}
    at = 0
    for t_arr, block_names, values in rows:
        for i, n in enumerate(block_names):
            q_all[col[n], at:at + len(t_arr)] = values[:, i]
        at += len(t_arr)
    order = np.argsort(t_all, kind="stable")
    t_all = t_all[order]
    keep = decimate(t_all, PATH_PERIOD_S)
    if len(keep) > MAX_PATH_POINTS:
        keep = keep[np.unique(np.linspace(0, len(keep) - 1, MAX_PATH_POINTS).round().astype(int))]
    t_s = t_all[keep]
    picked = order[keep]
    xyz = link_positions(chain, {n: q_all[i, picked] for n, i in col.items()}, len(keep))
    frame = rr.CoordinateFrame(base_frame)   # positions in the URDF's root link frame
    stream.log("tool/path", rr.LineStrips3D([xyz], radii=0.002, colors=[[255, 200, 0]]), frame, static=True)
    stream.log("tool/position", frame, static=True)
    stream.send_columns("tool/position", time_columns(t_s),
                        rr.Points3D.columns(positions=xyz, radii=[0.006] * len(xyz)))


def _tool_frame(launch_toml: bytes | None) -> str:
    if launch_toml:
        try:
            return str(tomllib.loads(launch_toml.decode()).get("robot", {}).get("tool_frame", "tool_link"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError):
            pass
    return "tool_link"


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def default_rrd(files: RecordingFiles) -> Path:
    """Next to the recording: `run.mcap` -> `run.rrd`; a split recording's directory `run/` ->
    `run/run.rrd`; some of its parts only -> `run/run_001-002.rrd` (first and last part)."""
    if not files.split and files.directory is None:
        return files.paths[0].with_suffix(".rrd")
    where = files.directory if files.directory is not None else files.paths[0].parent
    if files.whole or files.parts is None:
        return where / f"{files.name}.rrd"
    return where / f"{files.name}_{files.parts[0].index:03d}-{files.parts[-1].index:03d}.rrd"


def _wall_source(files: RecordingFiles, tmp: Path) -> Path:
    """One file with the wall's messages for tools.lib.replay_wall, which reads one file: the recording
    itself, or the bricks and wall goals of every part copied into a scratch file."""
    if len(files.paths) == 1:
        return files.paths[0]
    from mcap.reader import make_reader

    from services.recorder.core import McapRecorder
    out = tmp / "wall.mcap"
    keep = ["/" + topics.BRICKS.key, "/" + topics.WALL_GOAL.key]
    with out.open("wb") as f:
        rec = McapRecorder(f, compression="none")
        for path in files.paths:
            with path.open("rb") as src:
                for _schema, channel, msg in make_reader(src).iter_messages(topics=keep, log_time_order=True):
                    rec.write(bus_key(channel.topic), msg.data, msg.log_time)
        rec.finish()
    return out


def until(rec: Recording, until_s: float) -> None:
    """Keep what happened up to `until_s` of sim time: a viewer then opens the run at that moment."""
    rec.rows = defaultdict(list, {p: [(t[t <= until_s], n, v[t <= until_s]) for t, n, v in blocks]
                                  for p, blocks in rec.rows.items()})
    rec.logs = defaultdict(list, {p: [e for e in entries if e[0] <= until_s] for p, entries in rec.logs.items()})


def convert(mcap_path: str | Path | Sequence[str | Path] | RecordingFiles, rrd_path: str | Path | None = None, *,
            spawn: bool = False, until_s: float | None = None) -> dict[str, Any]:
    """Write the .rrd for a recording (a file, a split recording's directory, or several of its
    parts, drawn as one run); returns messages per topic, duration and what was drawn."""
    files = mcap_path if isinstance(mcap_path, RecordingFiles) else \
        recording_files([mcap_path] if isinstance(mcap_path, (str, Path)) else mcap_path)
    rrd = Path(rrd_path) if rrd_path else default_rrd(files)
    rec = read_recording(files)
    if until_s is not None:
        until(rec, until_s)
    mobile = bool({"/" + topics.BASE_TRUTH.key, "/" + topics.ODOM.key} & rec.counts.keys())   # the arm on a base

    series = {pattern: per_joint(rows) for pattern, rows in rec.rows.items()}
    measured = series.get("position/{}/measured", {})
    joints = sorted({name for by_joint in series.values() for name in by_joint})
    urdf_bytes = rec.attachments.get("robot.urdf")

    stream = rr.RecordingStream("mason", recording_id=uuid.uuid4())
    with tempfile.TemporaryDirectory(prefix="mason-replay-") as tmp:
        robot, joint_order = None, {}
        urdf = Path(tmp) / "robot.urdf"
        if urdf_bytes:
            urdf.write_bytes(urdf_bytes)
            try:
                robot = UrdfTree.from_file_path(urdf).name
                joint_order = vm.joint_kinds(urdf)
            except (ValueError, RuntimeError, ET.ParseError) as exc:
                log.warning("%s: unusable robot.urdf attachment (%s): no 3D robot and no tool path", files.label, exc)
                urdf_bytes = None
        else:
            log.warning("%s has no robot.urdf attachment: no 3D robot and no tool path", files.label)
        joints = [j for j in joint_order if j in joints] + [j for j in joints if j not in joint_order]
        kinds = {j: joint_order.get(j, "revolute") for j in joints}
        rrd.parent.mkdir(parents=True, exist_ok=True)
        stream.set_log_time_enabled(False)   # one timeline: sim_time (a log_time would be the conversion's)
        stream.save(rrd, default_blueprint=vm.blueprint(robot, kinds, base=mobile))
        stream.send_recording_name(files.name)
        vm.series_styles(stream, joints)

        if urdf_bytes:
            tree = log_robot(stream, urdf, measured)
            js_rows = rec.rows.get("position/{}/measured", [])
            if js_rows:
                log_tool(stream, urdf, _tool_frame(rec.attachments.get("launch.toml")), tree.root_link().name, js_rows)
        log_series_and_logs(stream, series, rec.logs)
        if "launch.toml" in rec.attachments:
            stream.log("run/launch.toml", rr.TextDocument(rec.attachments["launch.toml"].decode(errors="replace")),
                       static=True)
        if rec.metadata or rec.parts:
            text = "\n".join(f"[{name}]\n" + "\n".join(f"{k} = {v}" for k, v in kv.items())
                             for name, kv in rec.metadata.items())
            if rec.parts:   # the metadata above is the first part's
                text += "\n[parts]\n" + "\n".join(f"{i} = {name}" for i, name in enumerate(rec.parts))
            stream.log("run/metadata", rr.TextDocument(text), static=True)
        if mobile:   # the arm on its base: the base, its paths, the scans and the site
            from tools.lib.replay_base import SITE_FRAME, log_base, read_mobile
            base_drawn = log_base(stream, read_mobile(rec, until_s), tree.root_link().name if urdf_bytes else None,
                                  rec.attachments.get("launch.toml"))
        if "/" + topics.BRICKS.key in rec.counts:   # a wall run: its bricks, planned and placed
            from tools.lib.replay_wall import log_wall
            # a mobile run's bricks are in the site frame; a fixed arm's world is its root link's
            log_wall(stream, _wall_source(files, Path(tmp)),
                     SITE_FRAME if mobile else tree.root_link().name if urdf_bytes else None, until_s=until_s)
        stream.flush()
        stream.disconnect()

    duration_s = (rec.last_ns - rec.first_ns) * 1e-9 if rec.first_ns is not None and rec.last_ns is not None else 0.0
    result = {"mcap": files.label, "rrd": str(rrd), "messages": dict(rec.counts),
              "undecodable": dict(rec.undecodable), "duration_s": duration_s, "joints": joints,
              "robot": robot, "spawned": False, "parts": [str(p) for p in files.paths]}
    if mobile:
        result["base"] = base_drawn
    if spawn:
        if has_display():
            # detached, so the viewer outlives this command
            subprocess.Popen([sys.executable, "-m", "rerun_cli", str(rrd)], start_new_session=True,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            result["spawned"] = True
        else:
            log.warning("no display (DISPLAY and WAYLAND_DISPLAY unset): saved %s, not opening a viewer", rrd)
    return result
