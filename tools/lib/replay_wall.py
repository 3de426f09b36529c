"""The wall in a Rerun replay: planned bricks, the bricks as they moved, coloured by placement error.

Called by tools/replay.py for a recording that has sim/bricks (a wall run). Entities, on the same
`sim_time` timeline as the rest of the replay:
  /wall/planned       where the wall goal's specification puts every brick (grey outlines, static)
  /wall/bricks        every brick in play as the sim saw it (sim/bricks, ground truth): brick-red
                      until it is placed (from then on it stays where it ends), then coloured by its
                      placement error, green at 0 mm to red at ERROR_RED_MM and beyond; labels give it
The end-effector path is the replay's /tool/path.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import rerun as rr

from shared import topics
from shared.messages import DecodeError, TFMessage, WallGoal
from shared.wall import WallSpecError, brick_size, layout, parse_spec, site_layout

log = logging.getLogger("mason.replay")
SIM_TIME = "sim_time"
ERROR_RED_MM = 2.0           # the placement target: at and beyond it a brick is drawn red
MATCH_M = 0.01               # a brick within this of a place is that place's brick
RESTING_M = 0.001            # placed: from then on within this of where the brick ends
PERIOD_S = 0.04              # brick poses drawn at up to 25 Hz
IDLE_RGB = (184, 77, 46)
DEFAULT_SIZE_M = np.array([0.04, 0.02, 0.015])   # a recording without its wall goal


def _read(mcap_path: Path) -> tuple[list[TFMessage], WallGoal | None]:
    from mcap.reader import make_reader

    frames: list[TFMessage] = []
    goal: WallGoal | None = None
    with open(mcap_path, "rb") as f:
        wanted = ["/" + topics.BRICKS.key, "/" + topics.WALL_GOAL.key]
        for _, channel, msg in make_reader(f).iter_messages(topics=wanted):
            try:
                if channel.topic == "/" + topics.BRICKS.key:
                    frames.append(TFMessage.decode(msg.data))
                else:
                    goal = WallGoal.decode(msg.data)   # the last wall goal is the one drawn
            except DecodeError:
                continue
    return frames, goal


def _stamp(tf: TFMessage) -> int:
    return max((t.header.stamp.ns for t in tf.transforms), default=-1)


def error_colors(errors_mm: np.ndarray) -> np.ndarray:
    """Green (0 mm) to red (ERROR_RED_MM or more), NaN: the idle brick colour."""
    out = np.tile(np.array(IDLE_RGB, np.uint8), (len(errors_mm), 1))
    ok = ~np.isnan(errors_mm)
    s = np.clip(errors_mm[ok] / ERROR_RED_MM, 0.0, 1.0)
    out[ok] = np.stack([255 * s, 200 * (1 - s) + 40, 40 + 0 * s], axis=1).astype(np.uint8)
    return out


def placement_times(frames: list[TFMessage], names: set[str]) -> dict[str, float]:
    """Per brick of `names`: the stamp (s) from which it stays within RESTING_M of where it ends."""
    track: dict[str, list[tuple[float, np.ndarray]]] = {n: [] for n in names}
    for tf in frames:
        t = _stamp(tf) * 1e-9
        for tr in tf.transforms:
            if tr.child_frame_id in track:
                p = tr.transform.translation
                track[tr.child_frame_id].append((t, np.array([p.x, p.y, p.z])))
    out = {}
    for name, points in track.items():
        if not points:
            continue
        final = points[-1][1]
        since = points[-1][0]
        for t, pos in reversed(points):
            if np.linalg.norm(pos - final) > RESTING_M:
                break
            since = t
        out[name] = since
    return out


class WallDrawer:
    """Draws a wall goal's planned bricks and the sim's bricks: the replay's and the live view's."""

    def __init__(self, stream: rr.RecordingStream, base_frame: str | None = None):
        self.stream = stream
        self.extra = [rr.CoordinateFrame(base_frame)] if base_frame else []
        self.targets: list = []
        self.sizes = {kind: DEFAULT_SIZE_M * (1.0 if kind == "full" else np.array([0.5, 1.0, 1.0]))
                      for kind in ("full", "half")}
        if self.extra:
            stream.log("wall/bricks", *self.extra, static=True)

    def goal(self, goal: WallGoal) -> None:
        try:
            spec = parse_spec(goal.spec_toml, f"wall goal {goal.goal_id}")
            self.targets = site_layout(spec) if spec.site is not None else layout(spec)   # in the frame drawn
            self.sizes = {kind: brick_size(spec, kind) for kind in ("full", "half")}
        except WallSpecError as exc:
            log.warning("the wall goal has an unusable spec (%s): no planned wall", exc)
            return
        ts = self.targets
        quats = [rr.Quaternion(xyzw=[0, 0, np.sin(p.yaw_rad / 2), np.cos(p.yaw_rad / 2)]) for p in ts]
        self.stream.log("wall/planned", rr.Boxes3D(
            centers=[p.center_m for p in ts], half_sizes=[p.size_m / 2 for p in ts], quaternions=quats,
            colors=[(150, 150, 150)], fill_mode="majorwireframe", labels=[p.label for p in ts], show_labels=False),
            *self.extra, static=True)

    def errors_mm(self, tf: TFMessage) -> dict[str, float]:
        """Each planned place's nearest brick of its kind within MATCH_M in `tf`: its distance, mm."""
        where = {t.child_frame_id: np.array([t.transform.translation.x, t.transform.translation.y,
                                             t.transform.translation.z]) for t in tf.transforms}
        out: dict[str, float] = {}
        for p in self.targets:
            near = [(float(np.linalg.norm(pos - p.center_m)), name) for name, pos in where.items()
                    if name not in out and f"_{p.kind}_" in name]
            if near:
                d, name = min(near)
                if d <= MATCH_M:
                    out[name] = d * 1e3
        return out

    def bricks(self, tf: TFMessage, err_mm: dict[str, float]) -> None:
        """The bricks of one sim/bricks message at its stamp; those in `err_mm` coloured by it."""
        names = [tr.child_frame_id for tr in tf.transforms]
        centers = [[tr.transform.translation.x, tr.transform.translation.y, tr.transform.translation.z]
                   for tr in tf.transforms]
        quats = [rr.Quaternion(xyzw=[tr.transform.rotation.x, tr.transform.rotation.y, tr.transform.rotation.z,
                                     tr.transform.rotation.w]) for tr in tf.transforms]
        half_sizes = [self.sizes["half" if "_half_" in n else "full"] / 2 for n in names]
        errs = np.array([err_mm.get(n, np.nan) for n in names])
        labels = [f"{e:.2f} mm" if not np.isnan(e) else n for n, e in zip(names, errs, strict=False)]
        self.stream.set_time(SIM_TIME, duration=_stamp(tf) * 1e-9)
        self.stream.log("wall/bricks", rr.Boxes3D(centers=centers, half_sizes=half_sizes, quaternions=quats,
                                                  colors=error_colors(errs), labels=labels, show_labels=False,
                                                  fill_mode="solid"))


def log_wall(stream: rr.RecordingStream, mcap_path: str | Path, base_frame: str | None = None,
             until_s: float | None = None) -> int:
    """Log the wall of a recording (up to `until_s` of sim time); returns how many brick frames were drawn."""
    frames, goal = _read(Path(mcap_path))
    if until_s is not None:
        frames = [tf for tf in frames if _stamp(tf) * 1e-9 <= until_s]
    if not frames:
        return 0
    frames.sort(key=_stamp)
    wall = WallDrawer(stream, base_frame)
    if goal is not None:
        wall.goal(goal)
    final = wall.errors_mm(frames[-1])
    placed_at = placement_times(frames, set(final))
    drawn = 0
    next_t = -1.0
    for tf in frames:
        t = _stamp(tf) * 1e-9
        if t < next_t and tf is not frames[-1]:
            continue
        next_t = t + PERIOD_S
        wall.bricks(tf, {n: e for n, e in final.items() if t >= placed_at[n]})
        drawn += 1
    return drawn
