"""The long wall from the mobile base (docs/mobile.md, The long wall): shared/config/long_wall.toml,
3 courses x 30 bricks, 1.258 m, built station by station in one process (tools/lib/mobile_wall_run.py:
the sim, controller, base drive and station runner cores stepped together). Simulated time; the
run is deterministic, so one run is the measurement. Quick mode lays the first brick of a one-course,
8-brick wall (its first stop's drive and fix included).

Targets: >= 300 bricks/h with the base's moves and the localisation (SAM100's lower figure), every
brick within 2 mm and 1 deg of its place on the site, zero collisions, zero drops; and per stop the
localisation's error against ground truth, the wall's straightness and the alignment of bricks laid
from adjacent stations.
"""

from __future__ import annotations

import math

from bench._stats import row
from shared import config as config_mod
from shared.config import ROOT
from shared.wall import load_spec, parse_spec
from tools.lib.mobile_wall_run import MobileInProcessRun, build_mobile_in_process

LAUNCH = ROOT / "shared" / "config" / "mobile_wall.toml"
TARGET_BRICKS_H = 300.0
TARGET_ERROR_MM = 2.0
TARGET_YAW_DEG = 1.0


def rows_for(name: str, run: MobileInProcessRun, note: str) -> list[dict]:
    r, w = run.report, run.report.wall
    errors = [s.error_mm for s in r.stops if not math.isnan(s.error_mm)]
    yaw_errors = [abs(s.error_deg) for s in r.stops if not math.isnan(s.error_deg)]
    tail = (f"{w.placed}/{w.total} placed from {len(r.stops)} stops, {w.state}; {note}; "
            f"sim {run.sim_s:.1f} s in {run.wall_s:.1f} s wall")
    return [
        row(f"{name}_bricks_per_hour", r.bricks_per_hour_with_moves, "bricks/h", None,
            f"target {TARGET_BRICKS_H:.0f} (SAM100's lower figure)", r.bricks_per_hour_with_moves / TARGET_BRICKS_H,
            f"with the base's moves and the localisation; {tail}"),
        row(f"{name}_error_max", w.max_error_mm, "mm", None, f"target {TARGET_ERROR_MM:.0f} mm",
            w.max_error_mm / TARGET_ERROR_MM, f"worst brick against its place on the site (mean {w.mean_error_mm:.2f})"),
        row(f"{name}_yaw_error_max", w.max_yaw_error_deg, "deg", None, f"target {TARGET_YAW_DEG:.0f} deg",
            w.max_yaw_error_deg / TARGET_YAW_DEG, "worst brick"),
        row(f"{name}_collisions", w.collisions, "count", None, None, None, "the arm touching anything but its brick"),
        row(f"{name}_drops", w.drops, "count", None, None, None, "bricks out of the wall and out of the feeder"),
        row(f"{name}_localisation_error_max", max(errors, default=math.nan), "mm", None, None, None,
            f"the fix against ground truth, worst stop of {len(errors)} (heading at most "
            f"{max(yaw_errors, default=math.nan):.3f} deg)"),
        row(f"{name}_straightness", r.straightness_mm, "mm", None, None, None,
            "largest deviation of a brick's centre from its course's fitted line"),
        row(f"{name}_joint_across_stops", r.joint_error_mm, "mm", None, None, None,
            f"worst joint error between neighbours laid from different stops ({r.alignment_pairs} pairs; "
            f"their across-wall offsets differ by at most {r.alignment_across_mm:.2f} mm)"),
        row(f"{name}_sim_rate", run.sim_s / run.wall_s if run.wall_s else 0.0, "x real time", None, None, None,
            "in-process, wall clock"),
    ]


def run(quick: bool) -> list[dict]:
    cfg = config_mod.load(LAUNCH)
    spec = load_spec(cfg.sim.wall)
    if quick:
        short = parse_spec(spec.source.replace("courses = 3", "courses = 1")
                           .replace("bricks_per_course = 30", "bricks_per_course = 8")
                           .replace("base_start = [1.69, 0.70, 0.0]", "base_start = [0.62, 0.70, 0.0]"), "short wall")
        return rows_for("mobile_wall_quick", build_mobile_in_process(cfg, short, max_bricks=1),
                        "first brick of a 1 x 8 wall")
    return rows_for("mobile_wall_long", build_mobile_in_process(cfg, spec), "the long wall, 3 x 30 running bond")


if __name__ == "__main__":
    import json
    import sys
    print(json.dumps(run("--quick" in sys.argv), indent=1))
