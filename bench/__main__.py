"""mason bench (just bench): run every benchmark module in bench/ and write bench/results.json and docs/benchmarks.md.

Each module `bench/<name>.py` has `run(quick: bool) -> list[dict]`; a row is
{"name", "value", "unit", "spread", "baseline", "ratio", "note"}: the value is a median over repeats,
the spread their interquartile range, and a timing's ratio is against a baseline measured in the
same run. `--quick` runs a few seconds of each (CI smoke: nothing is asserted about the numbers).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import subprocess
import sys
import time
import traceback
from importlib import metadata
from pathlib import Path

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent
ORDER = ["messages", "controller", "bus", "loop", "kinematics", "energy", "servo_bus"]
LONG = {"soak", "viewer"}   # minutes long: a full `just bench` leaves them out unless named with --only (`just soak`)


def machine() -> dict[str, str]:
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = {}
    for pkg in ("eclipse-zenoh", "mujoco", "pin", "ruckig", "mcap", "rerun-sdk", "numpy", "scipy"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    return {"cpu": cpu, "cores": str(os.cpu_count()), "python": platform.python_version(),
            "system": f"{platform.system()} {platform.release()}", "git": rev,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "packages": ", ".join(f"{k} {v}" for k, v in versions.items())}


def fmt(v: float | None) -> str:
    if v is None:
        return "—"
    if v == 0 or 0.01 <= abs(v) < 1e5:
        return f"{v:.3g}" if abs(v) < 100 else f"{v:,.0f}"
    return f"{v:.3g}"


def markdown(rows: list[dict], info: dict[str, str], quick: bool) -> str:
    out = ["# Benchmarks", "", f"Measured by `just bench{' --quick' if quick else ''}` on:", ""]
    out += [f"- {k}: {v}" for k, v in info.items()]
    out += ["", "Values are medians over repeats; spread is the interquartile range; ratio is value / baseline,",
            "both measured in the same run.", "",
            "| module | benchmark | value | unit | spread | baseline | ratio | note |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['module']} | {r['name']} | {fmt(r['value'])} | {r['unit']} | {fmt(r.get('spread'))} | "
                   f"{r.get('baseline') or '—'} | {fmt(r.get('ratio'))} | {r.get('note', '')} |")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason bench", description=__doc__)
    p.add_argument("--quick", action="store_true", help="a few seconds per benchmark (CI smoke)")
    p.add_argument("--only", nargs="*", help="module names to run")
    p.add_argument("--out", default=str(BENCH / "results.json"))
    p.add_argument("--doc", default=str(ROOT / "docs" / "benchmarks.md"))
    p.add_argument("--duration", type=float, metavar="S",
                   help="the soak's length in seconds (default 600; e.g. `just soak --duration 3600`)")
    p.add_argument("--merge", action="store_true",
                   help="with --only: replace those modules' rows in the existing --out and keep the others")
    args = p.parse_args(argv)
    if args.merge and not args.only:
        p.error("--merge needs --only: the modules whose rows are measured again")
    if args.duration is not None and (args.duration <= 0 or args.quick):
        p.error("--duration: a number of seconds above 0, without --quick")
    found = sorted(f.stem for f in BENCH.glob("*.py") if not f.stem.startswith("_"))
    every = [n for n in ORDER if n in found] + [n for n in found if n not in ORDER]
    names = every
    if args.only:
        names = [n for n in names if n in args.only]
    elif not args.quick:
        names = [n for n in names if n not in LONG]
    rows: list[dict] = []
    failed = []
    for name in names:
        print(f"bench: {name} ...", flush=True)
        t0 = time.perf_counter()
        try:
            extra = {"duration_s": args.duration} if name == "soak" and args.duration else {}
            got = importlib.import_module(f"bench.{name}").run(args.quick, **extra)
        except Exception:
            traceback.print_exc()
            failed.append(name)
            continue
        for r in got:
            r["module"] = name
            print(f"  {r['name']}: {fmt(r['value'])} {r['unit']}"
                  + (f" (ratio {fmt(r.get('ratio'))} to {r['baseline']})" if r.get("ratio") is not None else ""), flush=True)
        rows += got
        print(f"  ({time.perf_counter() - t0:.1f} s)", flush=True)
    if args.merge and Path(args.out).is_file():
        # the other modules' rows stay as they were measured; the table keeps the modules' order
        kept = [r for r in json.loads(Path(args.out).read_text())["rows"] if r["module"] not in names]
        rows = sorted(kept + rows, key=lambda r: every.index(r["module"]) if r["module"] in every else len(every))
    info = machine()
    Path(args.out).write_text(json.dumps({"machine": info, "quick": args.quick, "rows": rows}, indent=1) + "\n")
    Path(args.doc).parent.mkdir(parents=True, exist_ok=True)
    Path(args.doc).write_text(markdown(rows, info, args.quick))
    print(f"bench: wrote {args.out} and {args.doc}")
    if failed:
        print(f"bench: FAILED modules: {failed}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
