"""mason estop: engage (or with --reset, release) the emergency stop of a running system.

Engaged, the sim and the servo bridge hold position within the effort limits, the controller drops
its trajectory and the planner aborts its goal; all of them stay so until a reset.
"""

from __future__ import annotations

import argparse
import getpass
import time

from shared import config as config_mod
from shared import nodes, rmw, topics
from shared.bus import Bus
from shared.messages import EStop

DISCOVERY_S = 2.0   # how long the e-stop waits for a subscriber to be reachable
SETTLE_S = 0.3      # and for the graph to stop growing before it says who heard it


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason estop", description=__doc__)
    p.add_argument("--config", default=str(config_mod.DEFAULT_CONFIG))
    p.add_argument("--reset", action="store_true", help="release a latched e-stop")
    p.add_argument("--reason", default="operator", help="recorded with the e-stop")
    args = p.parse_args(argv)
    cfg = config_mod.load_for_tool("mason estop", args.config)
    if cfg is None:
        return 2
    cfg.bus.await_services = []   # an e-stop never waits for the recorder
    with Bus.for_tool(cfg.bus, "estop") as bus:
        pub = bus.publisher(topics.ESTOP)
        msg = EStop(engaged=not args.reset, source=f"mason estop ({getpass.getuser()})", reason=args.reason)
        deadline = time.monotonic() + DISCOVERY_S
        while not pub.matched() and time.monotonic() < deadline:
            time.sleep(0.02)
        for _ in range(5):   # repeated: the latch makes repeats harmless, and one may precede discovery
            pub.put(msg)
        expected = sorted(n.name for n in nodes.NODES if topics.ESTOP in n.subscribes)
        # the graph as this new session learns it, a little at a time: gathered until every running
        # node that should subscribe is seen and nothing new came for a moment, or the time is up
        heard: set[str] = set()
        running: set[str] = set()
        quiet_since, deadline = time.monotonic(), time.monotonic() + DISCOVERY_S
        while time.monotonic() < deadline:
            graph = bus.graph()
            before = (len(heard), len(running))
            running |= {e.node for e in graph if e.kind == rmw.NODE}
            heard |= {e.node_fqn for e in graph if e.kind == rmw.SUBSCRIPTION and e.name == bus.name(topics.ESTOP.key)}
            if (len(heard), len(running)) != before:
                quiet_since = time.monotonic()
            everyone = {f"{cfg.bus.namespace}/{n}" for n in expected if n in running} <= heard
            if everyone and time.monotonic() - quiet_since > SETTLE_S:
                break
            time.sleep(0.05)
        print(("reset" if args.reset else "ENGAGED") + (f" (heard by {', '.join(sorted(heard))})" if heard else
              f" (nothing on the bus subscribes {bus.name(topics.ESTOP.key)}: "
              f"none of {', '.join(expected)} is running)"))
    return 0 if heard else 1


if __name__ == "__main__":
    raise SystemExit(main())
