"""Replay a recording in Rerun: an MCAP file from the recorder becomes a Rerun `.rrd` file.

    mason replay recordings/demo-20250101-120000.mcap [--out demo.rrd] [--spawn]
    mason replay recordings/demo-20250101-120000/        # a split recording: one .rrd of it all

The conversion is tools/lib/rerun_log.py's; the wall is tools/lib/replay_wall.py's; docs/viewing.md
lists what goes where. A missing, foreign, truncated or corrupt file gives one error line naming
it and exit code 2.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from shared.recording.reader import EXIT_BAD_INPUT, BadInput
from tools.lib.rerun_log import convert


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason replay", description=__doc__.splitlines()[0])
    p.add_argument("file", nargs="+", help="MCAP recording from the recorder, the directory of a split recording, "
                   "or several of its parts (drawn as one run)")
    p.add_argument("--out", metavar="RRD", default=None,
                   help="output .rrd (default: next to the MCAP file; in a split recording's directory)")
    p.add_argument("--spawn", action="store_true", help="open the Rerun viewer on the result if a display exists")
    p.add_argument("--until", type=float, default=None, metavar="S",
                   help="only what happened up to S seconds of sim time (a viewer opens at the end)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="replay: %(message)s", stream=sys.stderr)
    try:
        result = convert(args.file, args.out, spawn=args.spawn, until_s=args.until)
    except BadInput as exc:
        print(f"replay: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    n = sum(result["messages"].values())
    print(f"wrote {result['rrd']}: {n} messages on {len(result['messages'])} topics, "
          f"{result['duration_s']:.3f} s of sim time")
    if result["undecodable"]:
        print(f"skipped undecodable messages: {result['undecodable']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
