"""What every service process shares: command line, logging, signals, the bus session, exit codes.

A service is `main(NAME, DOC, READS, WRITES, run)`: `run(cfg, bus, stop)` is its shell and returns
when `stop` is set (SIGINT or SIGTERM) or when its work is done. `--help` lists its topics. The shell
calls `ready(bus, ...)` once it can do its work: that logs it and puts the node into the ROS graph
(its node token), which is what the launcher and the other services wait for (shared/nodes.py).
"""

from __future__ import annotations

import argparse
import gc
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence

import zenoh

from shared import config as config_mod
from shared.bus import Bus
from shared.config import Config, ConfigError
from shared.topics import Topic

EXIT_OK, EXIT_ERROR, EXIT_CONFIG = 0, 1, 2

RunFn = Callable[[Config, Bus, threading.Event], None]


def _topic_lines(title: str, topics: Sequence[Topic]) -> str:
    rows = [f"  <namespace>/{t.key:<22} {t.msgtype:<34} {t.doc}" for t in topics]
    return f"{title}:\n" + ("\n".join(rows) if rows else "  (none)")


def setup_logging(name: str, verbose: bool = False) -> logging.Logger:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format=f"%(asctime)s.%(msecs)03d {name:<10} %(levelname)-7s %(message)s", datefmt="%H:%M:%S",
                        stream=sys.stderr)
    # zenoh's own errors (a link closed, a peer refused) go to stderr too; RUST_LOG=zenoh=warn shows more
    zenoh.init_log_from_env_or("error")
    return logging.getLogger(f"mason.{name}")


def parse_args(name: str, doc: str, reads: Sequence[Topic], writes: Sequence[Topic],
               argv: Sequence[str] | None, extra: Callable[[argparse.ArgumentParser], None] | None = None
               ) -> argparse.Namespace:
    epilog = _topic_lines("reads", reads) + "\n" + _topic_lines("writes", writes)
    p = argparse.ArgumentParser(prog=f"mason {name}", description=doc,
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=epilog)
    p.add_argument("--config", default=str(config_mod.DEFAULT_CONFIG),
                   help="launch file (TOML) whose sections configure this service (default: %(default)s)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    if extra:
        extra(p)
    return p.parse_args(argv)


def stop_on_signals(stop: threading.Event, signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM)) -> None:
    """Set `stop` on these signals. From a thread of its own: a handler runs on the main thread
    between two bytecodes, maybe while that thread holds the event's lock inside `stop.wait()`, and
    setting it there would wait for itself forever (a shutdown that hung)."""

    def on_signal(signum: int, _frame: object) -> None:
        threading.Thread(target=stop.set, name="stop-signal", daemon=True).start()

    for sig in signals:
        signal.signal(sig, on_signal)


def install_stop_handlers() -> threading.Event:
    stop = threading.Event()
    stop_on_signals(stop)
    return stop


def settle_heap() -> None:
    """Move every object alive now (modules, models, the shell) out of the garbage collector's
    sight. A full collection of a service's heap takes about 30 ms, a stall in the middle of a
    control loop; after this, collections only look at what the loop itself allocates."""
    gc.collect()
    gc.freeze()


def realtime_scheduling(priority: int, log: logging.Logger) -> bool:
    """SCHED_FIFO at `priority` for this process and every thread it starts later (Zenoh's among
    them, hence before the session opens). Without the privilege the service runs on, and says so."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, AttributeError, OSError) as exc:
        log.warning("real-time scheduling (SCHED_FIFO %d) refused: %s; ticks may be late under load "
                    "(grant CAP_SYS_NICE or set run.realtime_priority = 0)", priority, exc)
        return False
    # A thread woken for its tick may wait for the GIL as long as the switch interval (5 ms by
    # default) while a bus callback holds it; 0.5 ms keeps that wait inside half a period.
    sys.setswitchinterval(0.0005)
    log.info("real-time scheduling: SCHED_FIFO priority %d", priority)
    return True


def ready(bus: Bus, log: logging.Logger, fmt: str, *args: object) -> None:
    """The service can do its work: say so, and join the ROS graph (idempotent)."""
    log.info("ready: " + fmt, *args)
    bus.announce()


def main(name: str, doc: str, reads: Sequence[Topic], writes: Sequence[Topic], run: RunFn,
         argv: Sequence[str] | None = None,
         extra: Callable[[argparse.ArgumentParser], None] | None = None, *, on_loop: bool = False) -> int:
    """`on_loop`: the service is on the control loop's path, scheduled real-time in realtime mode."""
    args = parse_args(name, doc, reads, writes, argv, extra)
    log = setup_logging(name, args.verbose)
    try:
        cfg = config_mod.load(args.config)
    except ConfigError as exc:
        log.error("%s", exc)
        return EXIT_CONFIG
    cfg.args = args  # type: ignore[attr-defined]  # service-specific flags ride along
    stop = install_stop_handlers()
    if on_loop and cfg.run.time_mode == "realtime" and cfg.run.realtime_priority:
        realtime_scheduling(cfg.run.realtime_priority, log)
    try:
        with Bus(cfg.bus, name, announce=False) as bus:   # its node token once it is ready
            log.info("started (ROS 2 node %s/%s, domain %d, time mode %s)", cfg.bus.namespace, name,
                     cfg.bus.domain_id, cfg.run.time_mode)
            settle_heap()
            run(cfg, bus, stop)
    except (TimeoutError, InterruptedError) as exc:
        if stop.is_set():
            log.info("stopped")
            return EXIT_OK
        log.error("%s", exc)
        return EXIT_ERROR
    except (ConfigError, ValueError) as exc:
        log.error("%s", exc)
        return EXIT_CONFIG
    log.info("stopped")
    return EXIT_OK
