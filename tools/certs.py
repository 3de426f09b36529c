"""mason certs: a test certificate authority and one certificate per identity, for the secure mode.

Writes ca.pem, ca.key and <identity>.pem, <identity>.key for every identity of shared/security.py
into a directory (default certs/, git-ignored), with the `openssl` command line tool (Python's ssl
module cannot issue certificates). What rustls and Zenoh insist on in them: README, Secure mode.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shared.security import IDENTITIES
from tools.lib.pki import DEFAULT_DIR, DEFAULT_ROUTER_HOSTS, generate


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason certs", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dir", default=str(DEFAULT_DIR), help="output directory (default: %(default)s)")
    p.add_argument("--router-host", action="append", default=None, metavar="NAME",
                   help="a host name or address the services reach the router by (repeatable; default: "
                        + ", ".join(DEFAULT_ROUTER_HOSTS) + ")")
    p.add_argument("--identity", action="append", default=None, choices=IDENTITIES,
                   help="issue only these identities (repeatable; default: all)")
    p.add_argument("--days", type=int, default=365, help="validity (default: %(default)s)")
    p.add_argument("--new-ca", action="store_true", help="replace the CA too (every certificate must then be re-issued)")
    args = p.parse_args(argv)
    try:
        files = generate(Path(args.dir), tuple(args.identity or IDENTITIES), args.router_host or DEFAULT_ROUTER_HOSTS,
                         args.days, args.new_ca)
    except RuntimeError as exc:
        print(f"mason certs: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {len(files)} files to {args.dir}: " + ", ".join(f.name for f in files))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
