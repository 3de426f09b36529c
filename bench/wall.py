"""Bricklaying: the default wall built in simulation, measured brick by brick (tools/lib/wall_run.py).

The sim, controller and planner cores run in lockstep in one process (`build_in_process`), as the
bus would run them in lockstep: the figures are in simulated time and the same as over the bus
(the run is deterministic, so one run is the measurement; `spread` is None). Rows: bricks/hour,
mean and max placement error, max yaw error, collisions, drops, energy; then (full mode) the same
for a 3 courses x 6 bricks wall built by the same code, and the default wall with the planner's
velocity limit raised to the servos' 6.18 rad/s no-load speed, and the default wall as `just demo`
builds it over the bus (every service a process, lockstep, recorded), timed on the wall clock.
Quick mode lays one brick.

Targets: >= 400 bricks/h (SAM100's figure), every brick within 2 mm and 1 deg, zero
collisions, zero drops; the demo over the bus at >= 2x real time.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import tomli_w

from bench._stats import median_iqr, row
from shared import config as config_mod
from shared.config import ROOT
from shared.wall import WallSpec, load_spec, parse_spec
from tools.lib.variants import write_variant
from tools.lib.wall_run import build_in_process

LAUNCH = ROOT / "shared" / "config" / "bricklaying.toml"
TARGET_BRICKS_H = 400.0
TARGET_ERROR_MM = 2.0
TARGET_YAW_DEG = 1.0
TARGET_BUS_FACTOR = 2.0   # the demo over the bus, simulated time / wall time
DEMO_RUNS = 3


def wall_3x6() -> WallSpec:
    data = tomllib.loads(load_spec().source)
    data["wall"].update(courses=3, bricks_per_course=6, origin_m=[0.19, -0.126])
    return parse_spec(tomli_w.dumps(data), "3 x 6 wall")


def rows_for(name: str, run, note: str) -> list[dict]:
    r = run.report
    rate = run.sim_s / run.wall_s if run.wall_s else 0.0
    tail = f"{r.placed}/{r.total} placed, {r.state}; {note}; sim {run.sim_s:.1f} s in {run.wall_s:.1f} s wall"
    return [
        row(f"{name}_bricks_per_hour", r.bricks_per_hour, "bricks/h", None, f"target {TARGET_BRICKS_H:.0f} (SAM100)",
            r.bricks_per_hour / TARGET_BRICKS_H, tail),
        row(f"{name}_error_mean", r.mean_error_mm, "mm", None, f"target max {TARGET_ERROR_MM:.0f} mm",
            r.mean_error_mm / TARGET_ERROR_MM, "brick centre against the spec, 3-D"),
        row(f"{name}_error_max", r.max_error_mm, "mm", None, f"target {TARGET_ERROR_MM:.0f} mm",
            r.max_error_mm / TARGET_ERROR_MM, "worst brick"),
        row(f"{name}_yaw_error_max", r.max_yaw_error_deg, "deg", None, f"target {TARGET_YAW_DEG:.0f} deg",
            r.max_yaw_error_deg / TARGET_YAW_DEG, "worst brick"),
        row(f"{name}_collisions", r.collisions, "count", None, None, None,
            "arm touching table, feeder or bricks other than the one in its jaw"),
        row(f"{name}_drops", r.drops, "count", None, None, None, "bricks out of the wall and out of the feeder"),
        row(f"{name}_regrasps", r.regrasps, "count", None, None, None, "bricks picked more than once"),
        row(f"{name}_energy", r.energy_j, "J", None, None, None, "positive mechanical work over the bricks' cycles"),
        row(f"{name}_sim_rate", rate, "x real time", None, None, None, "in-process lockstep, wall clock"),
    ]


def demo_over_the_bus() -> dict:
    """`mason wall` as `just demo` runs it, on a private bus: the report of the run (its JSON)."""
    with tempfile.TemporaryDirectory(prefix="mason-bench-demo-") as tmp:
        cfg_path = write_variant(Path(tmp), {"run": {"name": "bench-demo"}}, base=LAUNCH)
        out = Path(tmp) / "report.json"
        subprocess.run([sys.executable, "-c", "import sys; from tools.cli import main; sys.exit(main())", "wall",
                        "--config", str(cfg_path), "--no-rrd", "--quiet", "--json", str(out)],
                       cwd=ROOT, check=True, timeout=900, stdout=subprocess.DEVNULL)
        report: dict = json.loads(out.read_text())
        return report


def bus_rows(reports: list[dict]) -> list[dict]:
    factors = [r["time_s"] / r["extra"]["wall_clock_s"] for r in reports]
    med, spread = median_iqr(factors)
    placed = ", ".join(f"{r['placed']}/{r['total']}" for r in reports)
    walls = ", ".join(f"{r['extra']['wall_clock_s']:.1f}" for r in reports)
    return [row("wall_demo_bus_real_time_factor", med, "x real time", spread, f"target {TARGET_BUS_FACTOR:g}x",
                med / TARGET_BUS_FACTOR, f"`just demo`: router, recorder, sim, controller, planner and state "
                f"publisher as processes, lockstep; {len(reports)} runs, {reports[0]['time_s']:.1f} s simulated "
                f"in {walls} s of wall time; placed {placed}; each run {', '.join(f'{f:.2f}x' for f in factors)}")]


def run(quick: bool) -> list[dict]:
    cfg = config_mod.load(LAUNCH)
    spec = load_spec(cfg.sim.wall)
    if quick:
        return rows_for("wall_quick", build_in_process(cfg, spec, max_bricks=1), "first brick of the default wall")
    out = rows_for("wall_default", build_in_process(cfg, spec), "default wall, 2 x 4 running bond, planner 2.26 rad/s")
    out += rows_for("wall_3x6", build_in_process(cfg, wall_3x6()),
                    "3 courses x 6 bricks, running bond with half bricks")
    fast = config_mod.load(LAUNCH)
    fast.planner.max_velocity = 6.178465545   # the URDF's limit: the AX-12A no-load speed
    out += rows_for("wall_servo_speed", build_in_process(fast, spec), "default wall, planner at the servos' 6.18 rad/s")
    return out + bus_rows([demo_over_the_bus() for _ in range(DEMO_RUNS)])


if __name__ == "__main__":
    import json
    import sys
    print(json.dumps(run("--quick" in sys.argv), indent=1))
