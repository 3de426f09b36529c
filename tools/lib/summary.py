"""A one-page PNG of a run, next to its recording: what a person looks at first.

Tracking error per arm joint over sim time (from /controller/state); for a wall run (its report,
`<recording>.json`, which `mason wall` writes) the placement error, yaw error, cycle time and energy
of every brick. `mason wall` and `mason info` write it as `<recording>.png`.
"""

from __future__ import annotations

import itertools
import json
import math
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from shared.recording.split import RecordingFiles, recording_files
from tools.lib import rerun_log as replay
from tools.lib.plot import COLORS, Figure, Series
from tools.lib.rerun_read import Recording
from tools.lib.viewmodel import joint_kinds

MAX_POINTS = 4000        # per line: a page of ~500 px wide needs no more


def _thin(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """At most MAX_POINTS, keeping each bin's largest |value| so no spike is lost."""
    if len(t) <= MAX_POINTS:
        return t, v
    edges = np.linspace(0, len(t), MAX_POINTS + 1).astype(int)
    idx = np.array([a + int(np.argmax(np.abs(v[a:b]))) for a, b in itertools.pairwise(edges) if b > a])
    return t[idx], v[idx]


def summary_path(files: RecordingFiles) -> Path:
    """Next to the recording, as its .rrd: `run.mcap` -> `run.png`."""
    return replay.default_rrd(files).with_suffix(".png")


def wall_report_of(path: Path) -> dict[str, Any] | None:
    """The wall report `mason wall` wrote (`<recording>.json`), if there is one."""
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) and isinstance(data.get("bricks"), list) else None


def tracking_errors(rec: Recording, angular: set[str] | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per arm joint: (t s, desired - measured mrad) from the controller's state."""
    series = replay.per_joint(rec.rows.get("error/position/{}", []))
    return {j: tv for j, tv in series.items() if angular is None or j in angular}


def write_summary(recording: str | Path | Sequence[str | Path] | RecordingFiles, out: str | Path,
                  report: dict[str, Any] | None = None, rec: Recording | None = None, title: str = "") -> Path:
    """Draw the page; `rec` is the recording already read (else it is read here)."""
    files = recording if isinstance(recording, RecordingFiles) else \
        recording_files([recording] if isinstance(recording, (str, Path)) else recording)
    rec = rec if rec is not None else replay.read_recording(files)
    angular = _angular_joints(rec)
    errors = tracking_errors(rec, angular)
    bricks = [b for b in (report or {}).get("bricks", []) if isinstance(b, dict)]
    rows = 1 + (2 if bricks else 0)
    fig = Figure(2, rows, title or f"{files.name}: the run at a glance")
    lines = [Series(j, *_thin(t, v), COLORS[i % len(COLORS)]) for i, (j, (t, v)) in enumerate(errors.items())]
    if lines:
        fig.panel(0, 0, "tracking error per arm joint (desired - measured)", "sim time (s)", "mrad", lines)
        worst = [Series(j, np.array([i]), np.array([float(np.max(np.abs(s.y)))]), s.color, markers=True, line=False)
                 for i, (j, s) in enumerate(zip(errors, lines, strict=False))]
        fig.panel(1, 0, "largest |tracking error| per joint", "joint (in the legend's order)", "mrad", worst)
    else:
        fig.panel(0, 0, "no controller state in this recording: no tracking error", "", "", [])
    if bricks:
        idx = np.array([b.get("index", k) for k, b in enumerate(bricks)], float)
        ends = np.array([idx.min(), idx.max()])

        def col(key: str) -> np.ndarray:
            return np.array([_num(b.get(key)) for b in bricks])

        fig.panel(0, 1, "placement error per brick (centre vs spec)", "brick", "mm", [
            Series("position error", idx, col("error_mm"), COLORS[3], markers=True),
            Series("target 2 mm", ends, np.array([2.0, 2.0]), (170, 170, 170))])
        fig.panel(1, 1, "yaw error per brick", "brick", "deg", [
            Series("|yaw error|", idx, np.abs(col("yaw_error_deg")), COLORS[4], markers=True),
            Series("target 1 deg", ends, np.array([1.0, 1.0]), (170, 170, 170))])
        fig.panel(0, 2, "cycle time per brick", "brick", "s",
                  [Series("", idx, col("cycle_s"), COLORS[0], markers=True)])
        fig.panel(1, 2, "energy per brick (positive mechanical work)", "brick", "J",
                  [Series("", idx, col("energy_j"), COLORS[2], markers=True)])
    out = Path(out)
    fig.save(out)
    return out


def _num(x: Any) -> float:
    return float(x) if isinstance(x, (int, float)) and math.isfinite(x) else math.nan


def _angular_joints(rec: Recording) -> set[str] | None:
    """Revolute joints of the recording's own URDF (a gripper's mm are not an arm's mrad)."""
    urdf = rec.attachments.get("robot.urdf")
    if not urdf:
        return None
    with tempfile.NamedTemporaryFile(suffix=".urdf") as f:
        f.write(urdf)
        f.flush()
        try:
            return {j for j, kind in joint_kinds(Path(f.name)).items() if kind != "prismatic"}
        except (ET.ParseError, OSError):   # an unusable attachment: every joint is drawn
            return None
