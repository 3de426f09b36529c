"""mason: one command for the runtime's tools and services.

  mason up       start the services of a launch file (Ctrl-C stops them, recording finished)
  mason demo     launch, run the demo motion, record, convert for Rerun, print the summary
  mason wall     launch, build a wall brick by brick, record, convert for Rerun, print the report
  mason goal     send a motion goal to a running planner and wait for its result
  mason replay   turn a recording into a Rerun .rrd (and open the viewer where there is a display)
  mason info     topics, types, counts, rates, gaps and attachments of a recording
  mason recover  rewrite an unfinished recording (recorder killed, power cut) into a complete one
  mason play     re-publish a recording's topics on the bus at a speed factor, like ros2 bag play
  mason diff     compare two recordings per topic and field (--resim: re-run one and compare)
  mason shots    screenshots of a recording in Rerun's web viewer at chosen sim times, checked
  mason view     stream the running system live to a Rerun viewer (spawn, connect, serve or save) or Foxglove
  mason estop    engage the emergency stop (--reset releases it)
  mason calibrate  read the servos at a known pose and work out the servo map's offsets
  mason <service>  run one service in this terminal: router or a node of shared/nodes.py ({nodes})
"""

from __future__ import annotations

import importlib
import sys

from shared import nodes

COMMANDS = {
    "up": "tools.launch", "demo": "tools.demo", "goal": "tools.goal", "replay": "tools.replay",
    "info": "tools.mcapinfo", "estop": "tools.estop", "wall": "tools.wall",
    "recover": "tools.recover", "play": "tools.play", "diff": "tools.diff", "view": "tools.view", "shots": "tools.shots",
    "calibrate": "tools.calibrate_servos", "router": "services.router.__main__",
} | {n.name: f"{n.module}.__main__" for n in nodes.NODES}   # every service of the table


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print((__doc__ or "").format(nodes=", ".join(n.name for n in nodes.NODES)))
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"mason: unknown command {name!r}; commands: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    return int(importlib.import_module(COMMANDS[name]).main(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
