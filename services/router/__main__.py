"""router: the Zenoh router of the default topology, for discovery between the services' peers.

Reads and writes no topics. Listens on `bus.router_listen` (tcp/127.0.0.1:7447 by default); the
services connect to it, learn about each other and then exchange data directly, peer to peer.

Secure mode (`bus.tls.enabled`, shared/config/secure.toml): it listens on TLS only with the router's
certificate, admits only clients whose certificate the CA signed, carries every message between
them (the services are clients, with no direct links) and applies the access control of
shared/security.py to each: only the controller's identity may put commands, and so on.
"""

from __future__ import annotations

import logging
import sys

from shared import config as config_mod
from shared import service
from shared.bus import run_router
from shared.config import ConfigError


def main(argv: list[str] | None = None) -> int:
    args = service.parse_args("router", __doc__ or "", (), (), argv)
    log = service.setup_logging("router", args.verbose)
    try:
        cfg = config_mod.load(args.config)
    except ConfigError as exc:
        log.error("%s", exc)
        return service.EXIT_CONFIG
    stop = service.install_stop_handlers()
    try:
        run_router(cfg.bus, stop)
    except ConfigError as exc:   # secure mode: the router's certificate or key is missing
        log.error("%s", exc)
        return service.EXIT_CONFIG
    except Exception as exc:  # zenoh raises its own ZError, e.g. when the port is taken
        log.error("router failed on %s: %s", cfg.bus.router_listen, exc)
        return service.EXIT_ERROR
    logging.getLogger("mason.router").info("stopped")
    return service.EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
