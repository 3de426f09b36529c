"""mason wall: build a wall in simulation and measure it brick by brick (tools/lib/wall_run.py).

    mason wall                                  launch everything (shared/config/bricklaying.toml), send the
                                                wall of shared/config/wall.toml, record, convert for Rerun,
                                                print the report and write it as JSON next to the recording
    mason wall --wall my_wall.toml --profile minjerk
    mason wall --in-process                     the same cores (sim, controller, planner) in this process,
                                                no bus: a quick check of a spec, and what bench/wall.py runs
    mason wall --wall shared/config/long_wall.toml
                                                a wall with a [site], built from the mobile base station by
                                                station (docs/mobile.md); the launch file defaults to
                                                shared/config/mobile_wall.toml
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from shared import config as config_mod
from shared.config import ROOT, Config
from shared.messages import BuildWallGoal, WallStatus
from shared.wall import WallSpec, WallSpecError, load_spec
from tools.lib.wall_run import build_in_process, from_recording, send_wall_goal

DEFAULT_LAUNCH = ROOT / "shared" / "config" / "bricklaying.toml"
MOBILE_LAUNCH = ROOT / "shared" / "config" / "mobile_wall.toml"   # the default for a wall with a [site]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason wall", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default=None, help=f"launch file (default: {DEFAULT_LAUNCH.relative_to(ROOT)}, or "
                                                  f"{MOBILE_LAUNCH.relative_to(ROOT)} for a wall with a [site])")
    p.add_argument("--wall", default=None, help="wall spec (default: the launch file's sim.wall)")
    p.add_argument("--profile", default="time", help="planner profile of the free-space moves: time, minjerk or energy")
    p.add_argument("--in-process", action="store_true", help="run the cores in this process, without the bus")
    p.add_argument("--no-rrd", action="store_true", help="skip the Rerun conversion")
    p.add_argument("--json", default=None, help="where to write the report (default: next to the recording)")
    p.add_argument("--quiet", action="store_true", help="do not echo the services' logs")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds to wait for the result")
    args = p.parse_args(argv)
    try:
        if args.config is None:
            args.config = str(MOBILE_LAUNCH if args.wall and load_spec(args.wall).site is not None else DEFAULT_LAUNCH)
        cfg = config_mod.load(args.config)
        wall_path = args.wall or cfg.sim.wall
        if not wall_path:
            raise config_mod.ConfigError(f"{args.config}: sim.wall is empty and no --wall was given")
        spec = load_spec(wall_path)
        if spec.site is not None and not cfg.base.enabled:
            raise config_mod.ConfigError(f"{wall_path} has a [site]: it is built from a mobile base, and "
                                         f"{args.config} has no [base] (try {MOBILE_LAUNCH.relative_to(ROOT)})")
    except (config_mod.ConfigError, WallSpecError) as exc:
        print(f"mason wall: {exc}", file=sys.stderr)
        return 2
    if spec.site is not None:
        return _mobile(args, cfg, spec, wall_path)
    if args.in_process:
        try:
            run = build_in_process(cfg, spec, args.profile)
        except WallSpecError as exc:
            print(f"mason wall: the wall cannot be built: {exc}", file=sys.stderr)
            return 2
        print(run.report.table())
        print(f"simulated {run.sim_s:.2f} s in {run.wall_s:.2f} s of wall time (in-process)")
        if args.json:
            Path(args.json).write_text(json.dumps(run.report.to_json(), indent=2, allow_nan=True))
        return 0 if run.report.state == "succeeded" else 1
    return _over_the_bus(args, cfg, spec, wall_path)


def _over_the_bus(args: argparse.Namespace, cfg: Config, spec: WallSpec, wall_path: str) -> int:
    from shared.kinematics import KinematicsError, arm_ik
    from shared.robot import RobotModel
    from shared.wall import plan_wall

    if args.wall and Path(args.wall).resolve() != (ROOT / cfg.sim.wall).resolve():
        print(f"mason wall: note: the sim's scene holds the feeder of {cfg.sim.wall}; the goal describes {args.wall}",
              file=sys.stderr)
    try:   # refuse a wall the arm cannot build before starting anything (the planner checks again)
        robot = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
        plan = plan_wall(spec, robot, arm_ik(robot))
    except (WallSpecError, KinematicsError) as exc:
        print(f"mason wall: the wall cannot be built: {exc}", file=sys.stderr)
        return 2
    sent = _send(args, spec)
    if isinstance(sent, int):
        return sent
    result, mcap, wall_s = sent
    report = from_recording(mcap, plan, result)
    report.extra = _run_facts(cfg, mcap, wall_s)
    from tools.lib.summary import write_summary
    png = write_summary(mcap, Path(mcap).with_suffix(".png"), report.to_json(), title=f"{Path(mcap).stem}: "
                        f"{report.placed}/{report.total} bricks, {report.bricks_per_hour:.0f} bricks/h")
    _finish(args, mcap, report.to_json(), report.table(),
            f"simulated {report.time_s:.2f} s of bricklaying; the run took {wall_s:.1f} s of wall time "
            f"({cfg.run.time_mode})", png)
    ok = result.state == WallStatus.SUCCEEDED and report.collisions == 0 and report.drops == 0
    return 0 if ok else 1


def _run_facts(cfg: Config, mcap: Path, wall_s: float) -> dict:
    """How a run over the bus went, for its report's `extra`."""
    return {"wall_clock_s": round(wall_s, 3), "time_mode": cfg.run.time_mode, "recording": str(mcap)}


def _finish(args: argparse.Namespace, mcap: Path, report_json: dict, table: str, timing: str,
            png: Path | None = None) -> None:
    """Write the report next to the recording (or to --json), convert the recording for Rerun
    unless --no-rrd, and print the report and where everything is."""
    out = Path(args.json) if args.json else Path(mcap).with_suffix(".json")
    out.write_text(json.dumps(report_json, indent=2, allow_nan=True))
    rrd = None
    if not args.no_rrd:
        from tools.lib.rerun_log import convert
        rrd = Path(mcap).with_suffix(".rrd")
        convert(mcap, rrd)
    print()
    print(table)
    print(timing)
    print(f"report:    {out}")
    if png is not None:
        print(f"summary:   {png}")
    print(f"recording: {mcap}")
    if rrd:
        print(f"rerun:     {rrd}   (open with: rerun {rrd})")


def _send(args: argparse.Namespace, spec: WallSpec) -> tuple[WallStatus, Path, float] | int:
    """Launch the services, send the wall goal and wait for its result: (result, recording, wall
    seconds), or the exit code when it did not run or the planner refused it."""
    from tools.lib.launcher import Launcher, run_goal

    launcher = Launcher(args.config, echo=not args.quiet)
    goal = BuildWallGoal(profile=args.profile, spec_toml=spec.source)
    run = run_goal(launcher, "wall", lambda bus: send_wall_goal(bus, goal, args.timeout))
    if run.failed():
        print(f"mason wall: {run.failed()}")
        return 1
    (result, mcap), wall_s = run.outcome(), run.wall_s
    if result.state == WallStatus.REJECTED:
        print(f"mason wall: the planner refused the wall: {result.message}")
        return 1
    return result, Path(mcap), wall_s


def _mobile(args: argparse.Namespace, cfg: Config, spec: WallSpec, wall_path: str) -> int:
    """A wall with a [site], from the mobile base: in this process, or over the bus."""
    from services.planner.stations import StationError

    if args.in_process:
        from tools.lib.mobile_wall_run import build_mobile_in_process

        try:
            built = build_mobile_in_process(cfg, spec, args.profile)
        except (StationError, WallSpecError) as exc:
            print(f"mason wall: the wall cannot be built: {exc}", file=sys.stderr)
            return 2
        print(built.report.table())
        print(f"simulated {built.sim_s:.2f} s in {built.wall_s:.2f} s of wall time (in-process)")
        if args.json:
            Path(args.json).write_text(json.dumps(built.report.to_json(), indent=2, allow_nan=True))
        return 0 if built.report.ok else 1
    from tools.lib.mobile_wall_run import mobile_from_recording, station_plan_of

    if Path(wall_path).resolve() != (ROOT / cfg.sim.wall).resolve():
        print(f"mason wall: the sim's scene holds the site of {cfg.sim.wall}; the goal describes {wall_path}",
              file=sys.stderr)
    try:   # refuse a wall no stations build before starting anything (the planner plans them again)
        plan = station_plan_of(cfg, spec)
    except (StationError, WallSpecError) as exc:
        print(f"mason wall: the wall cannot be built: {exc}", file=sys.stderr)
        return 2
    sent = _send(args, spec)
    if isinstance(sent, int):
        return sent
    result, mcap, wall_s = sent
    report = mobile_from_recording(mcap, plan, cfg, result)
    report.wall.extra = _run_facts(cfg, mcap, wall_s)
    _finish(args, mcap, report.to_json(), report.table(), f"the run took {wall_s:.1f} s of wall time ({cfg.run.time_mode})")
    return 0 if result.state == WallStatus.SUCCEEDED and report.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
