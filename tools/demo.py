"""The demo: launch every service, run the pick-and-place sequence, record it, convert it for Rerun.

Prints the duration, the lockstep real-time factor, RMS and max tracking error per joint and the
energy, with the paths of the .mcap and .rrd files. Exit code 0 only when the motion succeeded and
the recording was written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shared import config as config_mod
from shared.goal_client import send_goal
from shared.messages import MotionStatus, MoveGoal
from shared.recording.analysis import summarize_run
from tools.lib.launcher import Launcher, run_goal


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason demo", description=__doc__)
    p.add_argument("--config", default=str(config_mod.DEFAULT_CONFIG))
    p.add_argument("--sequence", default="demo", help="named pose sequence from the launch file")
    p.add_argument("--profile", default="time", help="planner profile: time or minjerk")
    p.add_argument("--no-rrd", action="store_true", help="skip the Rerun conversion")
    p.add_argument("--quiet", action="store_true", help="do not echo the services' logs")
    args = p.parse_args(argv)
    try:
        launcher = Launcher(args.config, echo=not args.quiet)
    except config_mod.ConfigError as exc:
        print(f"mason demo: {exc}", file=sys.stderr)
        return 2
    goal = MoveGoal(profile=args.profile, named_sequence=args.sequence)
    run = run_goal(launcher, "demo", lambda bus: send_goal(bus, goal, timeout_s=300.0))
    if run.failed():
        print(f"mason demo: {run.failed()}")
        return 1
    (result, mcap), wall_s = run.outcome(), run.wall_s
    summary = summarize_run(mcap)
    rrd = None
    if not args.no_rrd:
        from tools.lib.rerun_log import convert
        rrd = Path(mcap).with_suffix(".rrd")
        convert(mcap, rrd)
    ok = result.state == MotionStatus.SUCCEEDED
    print()
    print(f"motion: {'succeeded' if ok else 'FAILED'} ({result.message})")
    print(f"simulated {summary.duration_s:.3f} s in {wall_s:.3f} s of wall time: "
          f"real-time factor {summary.duration_s / wall_s if wall_s else 0:.2f} ({launcher.cfg.run.time_mode})")
    print(summary.table())
    print(f"energy: positive mechanical work {summary.positive_work_j:.3f} J, net {summary.net_work_j:.3f} J")
    print(f"recording: {mcap}")
    if rrd:
        print(f"rerun:     {rrd}   (open with: rerun {rrd})")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
