"""mason stations: where the mobile base stops to build a wall longer than the arm's reach.

Plans the base stations of a wall spec with a `[site]` (services/planner/stations.py) and prints
them: each station's pose, the bricks laid from it, the order of the visits and why, the drive
between stations and its time at the Waffle's limits, and what the feeder costs (riding on the base,
or fixed on the site with a trip per brick). `--png` draws the site from above.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from services.planner.stations import (
    WAFFLE_LENGTH_M,
    WAFFLE_WIDTH_M,
    StationPlan,
    fixed_feeder_cost,
)
from shared import config as config_mod
from shared.wall import Footprint, WallSpecError, load_spec
from tools.lib.plot import COLORS, Figure, Series

LAUNCH = config_mod.ROOT / "shared" / "config" / "mobile_wall.toml"
# a pick-and-place cycle of the default wall in the sim (README: 5.5-6.4 s, mean about 5.8 s)
CYCLE_S = 5.8


def plan_for(wall_path: str) -> StationPlan:
    """The plan of the spec at `wall_path` as the planner makes it, with the arm and base of the
    mobile wall's launch file (the arm kept clear of its own base)."""
    from tools.lib.mobile_wall_run import station_plan_of

    return station_plan_of(config_mod.load(LAUNCH), load_spec(wall_path))


def report(plan: StationPlan) -> str:
    """The plan as text: stations, visits, drive and the feeder's costs."""
    spec, bricks = plan.spec, plan.bricks
    n_bricks = len(bricks)
    length = max(b.along_m + b.placement.size_m[0] / 2 for b in bricks) - min(b.along_m - b.placement.size_m[0] / 2
                                                                               for b in bricks)
    lines = [f"wall: {spec.path}: {spec.wall.courses} courses, {n_bricks} bricks, {length:.3f} m long",
             f"stations: {len(plan.stations)} at a standoff of {plan.standoff_m * 1e3:.0f} mm from the wall's face "
             f"(footprint {plan.footprint_m[0] * 1e3:.0f} x {plan.footprint_m[1] * 1e3:.0f} mm, the Waffle's "
             f"{WAFFLE_LENGTH_M * 1e3:.0f} x {WAFFLE_WIDTH_M * 1e3:.0f} mm"
             f"{' with the feeder' if spec.feeder.placement == 'base' else ''})",
             "reach along the wall from the mount, with the margin: "
             + ", ".join(f"course {c} {lo * 1e3:+.0f} to {hi * 1e3:+.0f} mm" for c, (lo, hi) in plan.reach_m.items()),
             "", "station  along m      x m      y m   theta deg  bricks"]
    per = {k: 0 for k in range(len(plan.stations))}
    for k in plan.assignment.values():
        per[k] += 1
    for s in plan.stations:
        x, y, th = s.pose
        lines.append(f"{s.index:>7}  {s.along_m:7.3f}  {x:7.3f}  {y:7.3f}  {math.degrees(th):10.1f}  {per[s.index]:6d}")
    lines += ["", "visit  station  bricks laid"]
    for i, v in enumerate(plan.visits):
        by_course: dict[int, int] = {}
        for b in v.bricks:
            c = bricks[b].placement.course
            by_course[c] = by_course.get(c, 0) + 1
        lines.append(f"{i:>5}  {v.station:>7}  {len(v.bricks):3d}  ("
                     + ", ".join(f"course {c}: {n}" for c, n in sorted(by_course.items())) + ")")
    lines += ["", f"order: {plan.order}",
              "moves: " + ", ".join(f"{name} {'cannot keep the bond' if m is None else m}"
                                    for name, m in plan.strategies.items()) + f"; this plan {plan.moves}",
              f"drive between stations: {plan.drive_m:.3f} m, {plan.drive_s:.1f} s at 0.26 m/s and 2.5 m/s^2"]
    laying = n_bricks * CYCLE_S
    if spec.feeder.placement == "base":
        first = plan.stations[0].along_m
        mid = plan.stations[len(plan.stations) // 2].along_m
        d0, t0 = fixed_feeder_cost(plan, first)
        d1, t1 = fixed_feeder_cost(plan, mid)
        lines += [f"feeder on the base: {plan.payload_kg:.2f} kg of bricks at the start "
                  f"({n_bricks} + spares x {spec.brick.mass_kg * 1e3:.0f} g), "
                  f"footprint {plan.footprint_m[1] * 1e3:.0f} mm "
                  f"across instead of {WAFFLE_WIDTH_M * 1e3:.0f}",
                  f"a fixed feeder instead, a trip per brick: beside station 0 {d0:.1f} m, {t0:.0f} s; beside the "
                  f"middle station {d1:.1f} m, {t1:.0f} s (laying takes about {laying:.0f} s at {CYCLE_S} s a brick)"]
    else:
        lines.append(f"fixed feeder at {plan.feeder_along_m:.3f} m along the wall: trips {plan.feeder_trips_m:.1f} m, "
                     f"{plan.feeder_trips_s:.0f} s (laying takes about {laying:.0f} s at {CYCLE_S} s a brick)")
    total = plan.drive_s + (plan.feeder_trips_s if spec.feeder.placement == "table" else 0.0)
    lines.append(f"driving in all: {total:.1f} s, {total / (total + laying):.1%} of the build")
    return "\n".join(lines)


def _poly(f: Footprint, label: str, color: tuple[int, int, int]) -> Series:
    c = f.corners()
    c = np.vstack([c, c[:1]])
    return Series(label, c[:, 0], c[:, 1], color)


def draw(plan: StationPlan, path: Path) -> None:
    """The site from above: the wall, obstacles, posts, stations' footprints, reach circles, drive."""
    spec = plan.spec
    assert spec.site is not None
    fig = Figure(1, 1, f"{Path(spec.path).name}: {len(plan.stations)} stations, {plan.moves} moves, "
                       f"{plan.drive_m:.2f} m of driving; visits "
                       + " -> ".join(str(v.station) for v in plan.visits), panel_px=(1500, 720))
    series: list[Series] = []
    for k, b in enumerate(plan.bricks):
        p = b.placement
        if p.course == 0:
            f = Footprint(p.label, b.center_m[:2], p.size_m[:2] / 2, math.radians(spec.site.heading_deg))
            series.append(_poly(f, "wall (course 0)" if k == 0 else "", (120, 60, 30)))
    for i, o in enumerate(spec.site.obstacles):
        f = Footprint(o.name, np.asarray(o.center_m, float), np.array(o.size_m[:2]) / 2, math.radians(o.yaw_deg))
        series.append(_poly(f, "obstacles" if i == 0 else "", (90, 90, 90)))
    if spec.site.posts:
        series.append(Series("fiducial posts", np.array([p.center_m[0] for p in spec.site.posts]),
                             np.array([p.center_m[1] for p in spec.site.posts]), (0, 0, 0), markers=True, line=False))
    a = np.linspace(0.0, 2 * math.pi, 90)
    c_mount = spec.brick.width_m / 2 + plan.standoff_m
    for s in plan.stations:
        color = COLORS[s.index % len(COLORS)]
        series.append(_poly(s.footprint, f"station {s.index}: footprint", color))
        # the reach circle: the horizontal reach at course 0 with the margin, through the interval's ends
        lo, hi = plan.reach_m[min(plan.reach_m)]
        r = math.hypot(max(abs(lo), abs(hi)), c_mount)
        series.append(Series("", s.mount_m[0] + r * np.cos(a), s.mount_m[1] + r * np.sin(a), color))
        series.append(Series("", np.array([s.mount_m[0]]), np.array([s.mount_m[1]]), color, markers=True, line=False))
    # the drive: mount positions in visit order, each pass drawn a little further from the wall
    xs, ys = [], []
    h = math.radians(spec.site.heading_deg)
    along = [plan.stations[v.station].along_m for v in plan.visits]
    pass_no, direction = 0, 0.0
    for i, v in enumerate(plan.visits):
        m = plan.stations[v.station].mount_m
        if i:
            step = float(np.sign(along[i] - along[i - 1]))
            if direction and step != direction:
                pass_no += 1
                # the turn: back at the previous station, one pass further out
                prev = plan.stations[plan.visits[i - 1].station].mount_m
                xs.append(prev[0] - 0.02 * pass_no * math.sin(h))
                ys.append(prev[1] + 0.02 * pass_no * math.cos(h))
            direction = step
        xs.append(m[0] - 0.02 * pass_no * math.sin(h))
        ys.append(m[1] + 0.02 * pass_no * math.cos(h))
    series.append(Series("drive (visit order)", np.array(xs), np.array(ys), (200, 0, 120), markers=True))
    fig.panel(0, 0, "top view of the site (arm mounts dotted, circles: the arm's reach at course 0 with the margin)",
              "x m (site)", "y m", series, equal=True)
    fig.save(path)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mason stations", description=__doc__.splitlines()[0])
    ap.add_argument("--wall", default="shared/config/long_wall.toml", help="a wall spec with a [site]")
    ap.add_argument("--png", type=Path, help="draw the site from above into this PNG")
    args = ap.parse_args(argv)
    try:
        plan = plan_for(args.wall)
    except WallSpecError as exc:
        print(f"mason stations: {exc}", file=sys.stderr)
        return 1
    print(report(plan))
    if args.png:
        args.png.parent.mkdir(parents=True, exist_ok=True)
        draw(plan, args.png)
        print(f"figure: {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
