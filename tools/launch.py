"""mason up: start the services of a launch file as OS processes, look after them, and on Ctrl-C stop
them in reverse order so the recording is finished (the launcher itself: tools/lib/launcher.py)."""

from __future__ import annotations

import sys
import threading

from shared import config as config_mod
from shared import service
from shared.config import ROOT
from tools.lib.launcher import SECURE_CONFIG, Launcher, ensure_certificates


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="mason up",
                                description="Start the services of a launch file; Ctrl-C stops them all.")
    p.add_argument("config_file", nargs="?", metavar="CONFIG", help="launch file (the same as --config)")
    p.add_argument("--config", default=None,
                   help=f"launch file (default: {config_mod.DEFAULT_CONFIG.relative_to(ROOT)}, "
                        f"with --secure {SECURE_CONFIG.relative_to(ROOT)})")
    p.add_argument("--secure", action="store_true",
                   help="secure mode: TLS, a certificate per service, the router's access control (README: Safety); "
                        "the certificates are made on first use")
    p.add_argument("--only", nargs="*", help="start only these services")
    args = p.parse_args(argv)
    config = args.config or args.config_file or (SECURE_CONFIG if args.secure else config_mod.DEFAULT_CONFIG)
    try:
        if args.secure:
            made = ensure_certificates(config)
            if made:
                print(f"[launch    ] secure mode: made {len(made)} certificate and key files in "
                      f"{made[-1].parent} (first use)", flush=True)
        launcher = Launcher(config, services=args.only)
    except (config_mod.ConfigError, RuntimeError) as exc:
        print(f"mason up: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    service.stop_on_signals(stop)
    try:
        launcher.start()
        print(f"[launch    ] up: {', '.join(launcher.services)}; Ctrl-C stops everything", flush=True)
        while not stop.wait(0.2):
            if not launcher.procs:
                print("[launch    ] every service has exited", flush=True)
                break
    except RuntimeError as exc:
        print(f"[launch    ] {exc}", flush=True)
        launcher.stop()
        return 1
    codes = launcher.stop()
    print(f"[launch    ] stopped: {codes}", flush=True)
    if len(launcher.recordings) > 1:
        files = [str(launcher.recovered.get(p, p)) for p in launcher.recordings]
        print(f"[launch    ] recordings of this run (the recorder was restarted; the tools read them as one "
              f"run): {', '.join(files)}", flush=True)
    elif launcher.recording_path:
        print(f"[launch    ] recording: {launcher.recording_path}", flush=True)
    return 0 if all(c in (0, None) for c in codes.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
