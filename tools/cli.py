"""mason: one command for the runtime's tools and services, `mason <command> [ARGS]`.

COMMANDS is the one table of every entry point: the justfile runs them through it and `mason --help`
lists it; each command's own `--help` gives its options.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from shared import nodes


@dataclass(frozen=True)
class Command:
    module: str      # imported on use; its `main(argv)` runs the command
    summary: str     # the line `mason --help` shows


_TOOLS: dict[str, Command] = {
    "up": Command("tools.launch", "start the services of a launch file (Ctrl-C stops them, recording finished)"),
    "demo": Command("tools.demo", "launch, run the demo motion, record, convert for Rerun, print the summary"),
    "wall": Command("tools.wall", "launch, build a wall brick by brick, record, convert for Rerun, print the report"),
    "goal": Command("tools.goal", "send a motion goal to a running planner and wait for its result"),
    "estop": Command("tools.estop", "engage the emergency stop of a running system (--reset releases it)"),
    "replay": Command("tools.replay", "a recording into a Rerun .rrd (the viewer opened where there is a display)"),
    "info": Command("tools.mcapinfo", "topics, types, counts, rates, gaps and attachments of a recording"),
    "recover": Command("tools.recover", "an unfinished recording (recorder killed, power cut) rewritten complete"),
    "play": Command("tools.play", "re-publish a recording's topics on the bus at a speed factor, like ros2 bag play"),
    "diff": Command("tools.diff", "compare two recordings per topic and field (--resim: re-run one and compare)"),
    "shots": Command("tools.shots", "screenshots of a recording in Rerun's web viewer at chosen sim times, checked"),
    "view": Command("tools.view", "the running system live in Rerun (spawn, connect, serve or save) or Foxglove"),
    "calibrate": Command("tools.calibrate_servos", "the servo map's offsets from the servos read at a known pose"),
    "virtual-servos": Command("tools.virtual_servos", "a virtual AX-12A / MX-64 servo chain on a pseudo-terminal"),
    "certs": Command("tools.certs", "a test CA and one certificate and key per identity, for secure mode"),
    "tables": Command("tools.tables", "write the README's tables and docs/architecture.md from the tables"),
    "bench": Command("bench.__main__", "run the benchmarks; write bench/results.json and docs/benchmarks.md"),
    "profile-loop": Command("tools.profile_loop",
                            "py-spy on the sim, controller and recorder at once in lockstep: flame graphs, buckets"),
    "energy-sweep": Command("tools.energy_sweep", "the thesis's Table 6: energy-optimal moves for tf = 1 ... 5 s"),
    "compare-controllers": Command(
        "tools.compare_controllers",
        "the thesis's chapter 6: every control law and gain preset, with and without a payload"),
    "robustness": Command("tools.robustness", "the control laws and the wall when the sim's arm is not the model"),
    "chaos": Command("tools.chaos", "the demo and a wall under a seeded schedule of kills, stops and link cuts"),
    "stations": Command("tools.stations", "the base stations, brick order and drive for a wall longer than the reach"),
    "localise-study": Command("tools.localise_study", "the LDS-01 localiser's accuracy at seeded stations near a wall"),
}
_SERVICES: dict[str, Command] = {
    "router": Command("services.router.__main__", "the Zenoh router the services find each other through"),
} | {n.name: Command(f"{n.module}.__main__", n.doc) for n in nodes.NODES}   # every service of the table

COMMANDS: dict[str, Command] = _TOOLS | _SERVICES


def usage() -> str:
    """`mason --help`: every command with its line, tools first, then the services."""
    width = max(map(len, COMMANDS)) + 2
    lines = ["usage: mason <command> [ARGS]   (mason <command> --help: its options)", "", "tools:"]
    lines += [f"  {name:<{width}}{c.summary}" for name, c in _TOOLS.items()]
    lines += ["", "services (one in this terminal; start the router first):"]
    lines += [f"  {name:<{width}}{c.summary}" for name, c in _SERVICES.items()]
    return "\n".join(lines)


def entry(name: str) -> Callable[[list[str]], int | None]:
    """The `main` of a command; KeyError naming the known ones for any other name."""
    if name not in COMMANDS:
        raise KeyError(f"unknown command {name!r}; commands: {', '.join(COMMANDS)}")
    main: Callable[[list[str]], int | None] = importlib.import_module(COMMANDS[name].module).main
    return main


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(usage())
        return 0 if args else 2
    try:
        run = entry(args[0])
    except KeyError as exc:
        print(f"mason: {exc.args[0]}", file=sys.stderr)
        return 2
    return int(run(args[1:]) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
