"""mason goal: send a motion goal to a running planner and wait for its result.

  mason goal --sequence demo                      a named pose sequence from the launch file
  mason goal --joints shoulder_yaw=0.5 elbow_pitch=-0.3   one joint-space waypoint (others stay)
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from shared import config as config_mod
from shared.bus import Bus
from shared.goal_client import STATE_NAMES, send_goal
from shared.messages import JointTrajectoryPoint, MotionStatus, MoveGoal


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason goal", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default=str(config_mod.DEFAULT_CONFIG))
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--sequence", help="named pose sequence")
    g.add_argument("--joints", nargs="+", metavar="NAME=RAD", help="a joint-space waypoint")
    p.add_argument("--profile", default="time")
    p.add_argument("--timeout", type=float, default=300.0, help="seconds to wait for the result")
    args = p.parse_args(argv)
    cfg = config_mod.load_for_tool("mason goal", args.config)
    if cfg is None:
        return 2
    goal = MoveGoal(profile=args.profile)
    if args.sequence:
        goal.named_sequence = args.sequence
    else:
        try:
            pairs = [a.split("=", 1) for a in args.joints]
            goal.joint_names = [n for n, _ in pairs]
            goal.waypoints = [JointTrajectoryPoint(np.array([float(v) for _, v in pairs]))]
        except ValueError:
            print(f"mason goal: --joints takes NAME=RAD pairs, not {args.joints}", file=sys.stderr)
            return 2
    # --timeout bounds the whole wait: for the router, the recorder, the planner and the result
    deadline = time.monotonic() + args.timeout
    cfg.bus.wait_timeout_s = min(cfg.bus.wait_timeout_s, args.timeout)
    cfg.bus.connect_timeout_s = min(cfg.bus.connect_timeout_s, args.timeout)
    with Bus.for_tool(cfg.bus, "goal") as bus:
        try:
            st, wall = send_goal(bus, goal, max(deadline - time.monotonic(), 0.1))
        except TimeoutError as exc:
            print(f"mason goal: {exc}", file=sys.stderr)
            return 1
    if st is None:
        print(f"mason goal: no result within {args.timeout:g} s", file=sys.stderr)
        return 1
    print(f"{st.goal_id}: {STATE_NAMES[st.state]} after {wall:.2f} s: {st.message}")
    return 0 if st.state == MotionStatus.SUCCEEDED else 1


if __name__ == "__main__":
    raise SystemExit(main())
