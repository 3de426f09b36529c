"""The files of one recording: a split recording's parts, and the files of a run a restarted
recorder went on writing; resolved from what a user names.

A split recording is a directory `<stem>/` of `<stem>_000.mcap`, `<stem>_001.mcap`, ... and
rosbag2's `metadata.yaml`; each part says who it is in a `mason.split` metadata record at its
start and how it ended in `mason.split.end` (the recorder's services/recorder/split.py writes
them). `recording_files` turns a file, a directory or several parts into one `RecordingFiles`,
checked (one recording, no part missing), so every tool reads a run the same way.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

from shared.recording.reader import BadInput, mason_metadata, open_mcap

SPLIT_METADATA = "mason.split"            # written first in every part
SPLIT_END_METADATA = "mason.split.end"    # written last in every part
BAG_METADATA_FILE = "metadata.yaml"       # rosbag2's index of a bag directory
RECOVERED_SUFFIX = ".recovered.mcap"      # mason recover's copy of an unfinished file, read in its place
_SEGMENT = re.compile(r"(?P<root>.+?)(?:\.(?P<n>[1-9]\d*))?(?:\.recovered)?\.mcap")


def segment_path(first: Path, n: int) -> Path:
    """Where the recorder restarted for the `n`-th time in a run writes: beside the run's first
    file (or split directory) `demo-X.mcap`, `demo-X.1.mcap`, `demo-X.2.mcap`, ..."""
    root = first.name.removesuffix(".mcap")
    return first.with_name(f"{root}.mcap" if n == 0 else f"{root}.{n}.mcap")


def segment_of(path: Path) -> tuple[str, int] | None:
    """(root name, n) of a file named as `segment_path` names them, a recovered copy's too."""
    m = _SEGMENT.fullmatch(path.name)
    return (m["root"], int(m["n"] or 0)) if m else None


def part_name(stem: str, index: int) -> str:
    """`demo-20250101-120000`, 2 -> `demo-20250101-120000_002.mcap`."""
    return f"{stem}_{index:03d}.mcap"


@dataclass(frozen=True)
class Part:
    """What a part of a split recording says about itself (its `mason.split` record)."""

    path: Path
    recording_id: str
    index: int
    stem: str
    last: bool = False    # its mason.split.end says it is the last part
    closed: bool = True   # it has a mason.split.end (a part recovered after a crash has none)


@dataclass(frozen=True)
class RecordingFiles:
    """The files of one recording, in order: one file, or parts of one split recording."""

    paths: list[Path]
    name: str                        # stem for outputs: the file's, or the split recording's
    parts: list[Part] | None = None  # None: a file not read as a split recording
    directory: Path | None = None    # the directory given, if one was
    run_id: str | None = None        # the files of one run a restarted recorder went on writing

    @property
    def split(self) -> bool:
        return self.parts is not None

    @property
    def whole(self) -> bool:
        """A single file, or every part of a split recording from the first to the last (or to
        the one being written when the recorder stopped without closing it)."""
        return self.parts is None or (self.parts[0].index == 0 and (self.parts[-1].last or not self.parts[-1].closed))

    def completeness(self) -> str:
        """What of the split recording these parts are, in words."""
        if self.run_id is not None:
            restarts = len(self.paths) - 1
            return f"{len(self.paths)} files of run {self.run_id}: the recorder was restarted {restarts} time(s)"
        if self.parts is None:
            return "one file"
        if self.parts[0].index != 0:
            return f"NOT all of it: it starts at part {self.parts[0].index}"
        if not self.parts[-1].closed:
            return (f"up to where the recorder stopped: part {self.parts[-1].index} was never closed "
                    f"(recovered after a crash?)")
        if not self.parts[-1].last:
            return f"NOT all of it: more parts follow part {self.parts[-1].index}"
        return "all of it"

    @property
    def label(self) -> str:
        """How tools name it: the file, the directory, or the first part's path and the count."""
        if self.directory is not None:
            return str(self.directory)
        if len(self.paths) == 1:
            return str(self.paths[0])
        more = "file(s) of its run" if self.run_id is not None else "part(s)"
        return f"{self.paths[0]} and {len(self.paths) - 1} more {more}"


def split_part(path: Path) -> Part | None:
    """The `mason.split` record of a complete MCAP file, None for a file that is not a part."""
    with open_mcap(path) as reader:
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    split = records.get(SPLIT_METADATA)
    if split is None:
        return None
    try:
        end = records.get(SPLIT_END_METADATA)
        return Part(path, split["recording_id"], int(split["part"]), split.get("stem", ""),
                    end is not None and end.get("last") == "true", end is not None)
    except (KeyError, ValueError):
        raise BadInput(f"{path}: its {SPLIT_METADATA} metadata record has no valid recording_id and part") from None


def _directory_files(d: Path) -> list[Path]:
    """The .mcap files of a directory; a `<name>.recovered.mcap` (`mason recover`) replaces `<name>.mcap`."""
    files = {f.name: f for f in sorted(d.glob("*.mcap")) if not f.name.endswith(".recovered.mcap")}
    for f in sorted(d.glob("*.recovered.mcap")):
        files[f.name.removesuffix(".recovered.mcap") + ".mcap"] = f
    return [files[k] for k in sorted(files)]


def recording_files(args: Sequence[str | Path]) -> RecordingFiles:
    """Resolve what a user named: one file (read as it is, whatever it holds), a directory (the
    parts of one split recording, or its only file), or several files (parts of one split
    recording, in any order, none missing between the first and the last). BadInput otherwise,
    saying what to pass instead."""
    paths = [Path(a) for a in args]
    if not paths:
        raise BadInput("no recording given")
    if len(paths) == 1 and not paths[0].is_dir():
        return run_files(paths[0]) or RecordingFiles(paths, paths[0].stem)
    if len(paths) == 1:
        d = paths[0]
        files = _directory_files(d)
        if not files:
            raise BadInput(f"{d}: no .mcap files in this directory; pass a recording file, or the directory "
                           f"of a split recording")
        found = [(f, split_part(f)) for f in files]
        if len(found) == 1 and found[0][1] is None:
            return RecordingFiles(files, files[0].stem, directory=d)
        for f, part in found:
            if part is None:
                raise BadInput(f"{d}: {f.name} is not a part of a split recording, and a directory must hold the "
                               f"parts of one split recording; pass {f} by itself")
        return _one_split([part for _, part in found if part is not None], d, whole=True)
    for p in paths:
        if p.is_dir():
            raise BadInput(f"{p}: is a directory; pass either one directory or several part files, not both")
    parts = []
    for p in paths:
        part = split_part(p)
        if part is None:
            raise BadInput(f"{p}: not a part of a split recording; several files must be parts of one split "
                           f"recording: pass one recording at a time")
        parts.append(part)
    return _one_split(parts, None, whole=False)


def run_files(path: Path) -> RecordingFiles | None:
    """The files of the run `path` belongs to, when a restarted recorder went on writing it
    (segment_path: `demo-X.mcap`, `demo-X.1.mcap`, ...; a recovered copy
    in a killed one's place), in order and of one run id; None for a file that is the whole run."""
    seg = segment_of(path)
    if seg is None:
        return None
    root, _ = seg
    candidates: list[tuple[Path, Path]] = []   # (the file to read, the name the recorder wrote)
    for n in range(1 << 16):
        p = segment_path(path.with_name(f"{root}.mcap"), n)
        recovered = p.with_name(p.name.removesuffix(".mcap") + RECOVERED_SUFFIX)
        if recovered.is_file() or p.is_file():
            candidates.append((recovered if recovered.is_file() else p, p))
        else:
            break
    me = path.resolve()
    mine = [i for i, (f, p) in enumerate(candidates) if me in (f.resolve(), p.resolve())]
    if len(candidates) < 2 or not mine:
        return None
    try:
        ids = [mason_metadata(f).get("run_id") for f, _ in candidates]
    except BadInput as exc:
        raise BadInput(f"{path} is one of {len(candidates)} files of a run, and one cannot be read: {exc}") from None
    run_id = ids[mine[0]]
    files = [f for (f, _), i in zip(candidates, ids, strict=True) if i == run_id and i is not None]
    return RecordingFiles(files, root, run_id=run_id) if len(files) > 1 else None


def _one_split(parts: list[Part], directory: Path | None, whole: bool) -> RecordingFiles:
    where = str(directory if directory is not None else parts[0].path.parent)
    ids = sorted({p.recording_id for p in parts})
    if len(ids) > 1:
        raise BadInput(f"{where}: parts of {len(ids)} different split recordings; pass the parts of one recording "
                       f"(each split recording is a directory of its own)")
    parts = sorted(parts, key=lambda p: p.index)
    for a, b in pairwise(parts):
        if a.index == b.index:
            raise BadInput(f"{where}: part {a.index} twice: {a.path} and {b.path}")
    first = 0 if whole else parts[0].index
    missing = sorted(set(range(first, parts[-1].index + 1)) - {p.index for p in parts})
    if missing:
        raise BadInput(f"{where}: part(s) {missing} of split recording {ids[0]} are missing (have "
                       f"{[p.index for p in parts]})")
    name = parts[0].stem or parts[0].path.stem.rpartition("_")[0] or parts[0].path.stem
    return RecordingFiles([p.path for p in parts], name, parts, directory)
