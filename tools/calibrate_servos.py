"""mason calibrate: read every servo's Present Position with the arm held at a known pose and work out
each joint's offset (the primary servo's counts at joint value 0), optionally its direction too.

The arm must be limp and still (the servo bridge stopped); the tool only reads, never writes to a
servo. With --write the servo map is written again with the new offsets, every comment kept, and
checked before it is saved. Pure core: `calibrate`, `directions`, `rewrite_servo_map`;
`read_positions` is the bus part. The procedure: docs/hardware.md (Calibrating the offsets).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import sys
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from services.servo_bridge import servo_map as sm
from services.servo_bridge.dxl import DynamixelBus, NoReply
from shared import config as config_mod

MIN_MOVE_COUNTS = 10     # a joint moved less than this between the two readings is not judged
READ_RETRIES = 3         # lost replies tolerated per servo before it counts as not answering
REPLY_TIMEOUT_S = 0.1    # at least this long for each reply: calibration is not a real-time loop


class CalibrationError(ValueError):
    """A reading the servo map cannot be calibrated from; the message names the servo and the limit."""


@dataclass(frozen=True)
class JointCalibration:
    joint: str
    servo_id: int
    old_offset: float
    new_offset: int | None          # None: not calibrated by offset (the prismatic gripper)
    counts: int                     # the primary's reading at the known pose
    known: float                    # the joint value it was held at, rad
    mirror_id: int | None = None
    mirror_error_counts: int = 0    # the mirror's reading minus (mirror_sum - the primary's)
    mirror_ok: bool = True
    range_rad: tuple[float, float] | None = None   # the joint range the servo's min..max give with the new offset


def calibrate(smap: sm.ServoMap, counts: Mapping[int, int], known: Mapping[str, float]) -> list[JointCalibration]:
    """Offsets from Present Position (ID -> counts) read with the arm at `known` (joint -> rad; a
    joint left out is at 0). CalibrationError names a missing reading or an offset outside its
    servo's min..max."""
    unknown = sorted(set(known) - set(smap.joint_names))
    if unknown:
        raise CalibrationError(f"the known pose names joint(s) {unknown}; the servo map has {smap.joint_names}")
    out = []
    for jm in smap.joints:
        p = jm.primary
        if p.id not in counts:
            raise CalibrationError(f"no reading from {smap.label(p.id)}")
        c = int(counts[p.id])
        q = float(known.get(jm.name, 0.0))
        new: int | None = None
        rng = None
        if jm.kind == "revolute":
            new = round(c - jm.direction * q / jm.units_per_count)
            if not p.min_counts <= new <= p.max_counts:
                raise CalibrationError(f"{smap.label(p.id)}: offset {new} (read {c} counts at {q:+.4f} rad) is outside "
                                       f"its min..max {p.min_counts}..{p.max_counts}; check the pose, the horn and "
                                       "the direction")
            a = jm.direction * (p.min_counts - new) * jm.units_per_count
            b = jm.direction * (p.max_counts - new) * jm.units_per_count
            rng = (min(a, b), max(a, b))
        mirror_id, err, ok = None, 0, True
        if jm.mirror is not None:
            mirror_id = jm.mirror.id
            if mirror_id not in counts:
                raise CalibrationError(f"no reading from {smap.label(mirror_id)}")
            err = int(counts[mirror_id]) - (smap.mirror_sum - c)
            ok = abs(err) * jm.servo_rad_per_count <= smap.pair_tolerance_rad
        out.append(JointCalibration(jm.name, p.id, jm.offset_counts, new, c, q, mirror_id, err, ok, rng))
    return out


def directions(smap: sm.ServoMap, before: Mapping[int, int], after: Mapping[int, int]) -> dict[str, int | None]:
    """Each joint's direction (+1: the joint value grows with the primary's counts) from readings
    before and after every joint was moved a little the positive way; None for a joint that moved
    less than MIN_MOVE_COUNTS (not judged)."""
    out: dict[str, int | None] = {}
    for jm in smap.joints:
        d = int(after[jm.primary.id]) - int(before[jm.primary.id])
        out[jm.name] = None if abs(d) < MIN_MOVE_COUNTS else (1 if d > 0 else -1)
    return out


_SERVO_HEADER = re.compile(r"^\s*\[\[servo\]\]\s*(#.*)?$")
_KEY_LINE = re.compile(r"^(\s*)(\w+)(\s*=\s*)([^#\n]*?)(\s*(#.*)?)$")


def rewrite_servo_map(text: str, changes: Mapping[int, Mapping[str, int]]) -> str:
    """The servo map text with `changes` (servo ID -> {"offset": v, "direction": d}) applied to its
    [[servo]] tables, every other line and comment as it was. A key the table lacks is added after
    its id line. CalibrationError for an ID the text has no table for."""
    lines = text.splitlines(keepends=True)
    blocks: list[tuple[int, int]] = []       # (first line, end line) of each [[servo]] table
    start = None
    for i, ln in enumerate(lines):
        if _SERVO_HEADER.match(ln) or ln.lstrip().startswith("["):
            if start is not None:
                blocks.append((start, i))
            start = i if _SERVO_HEADER.match(ln) else None
    if start is not None:
        blocks.append((start, len(lines)))
    done: set[int] = set()
    inserts: list[tuple[int, str]] = []
    for first, end in blocks:
        ident, id_line = None, first
        for i in range(first + 1, end):
            m = _KEY_LINE.match(lines[i].rstrip("\n"))
            if m and m.group(2) == "id":
                ident, id_line = int(m.group(4)), i
        if ident is None or ident not in changes:
            continue
        todo = dict(changes[ident])
        for i in range(first + 1, end):
            m = _KEY_LINE.match(lines[i].rstrip("\n"))
            if m and m.group(2) in todo:
                nl = "\n" if lines[i].endswith("\n") else ""
                lines[i] = f"{m.group(1)}{m.group(2)}{m.group(3)}{todo.pop(m.group(2))}{m.group(5)}{nl}"
        indent = re.match(r"^(\s*)", lines[id_line]).group(1)   # type: ignore[union-attr]
        for key, value in todo.items():
            inserts.append((id_line + 1, f"{indent}{key} = {value}\n"))
        done.add(ident)
    for at, line in sorted(inserts, reverse=True):
        lines.insert(at, line)
    missing = sorted(set(changes) - done)
    if missing:
        raise CalibrationError(f"the servo map has no [[servo]] table for ID(s) {missing}")
    return "".join(lines)


def read_positions(dxl: DynamixelBus, smap: sm.ServoMap, samples: int = 5) -> dict[int, int]:
    """Present Position of every servo of the map, the median of `samples` reads (a limp arm held by
    hand is never quite still). CalibrationError names the servos that do not answer."""
    reg = smap.servo_model.table["PRESENT_POSITION"]
    missing = [smap.label(i) for i in smap.servo_ids if dxl.ping(i) is None]
    if missing:
        raise CalibrationError(f"{', '.join(missing)} did not answer a PING; check the power, the cable and the IDs")
    out = {}
    for i in smap.servo_ids:
        got: list[int] = []
        misses: list[str] = []
        while len(got) < samples:
            try:
                value, _ = dxl.read_register(i, reg)
            except NoReply as exc:
                # not a real-time loop: a lost reply is asked again, a few times
                misses.append(str(exc.reason))
                if len(misses) > READ_RETRIES:
                    raise CalibrationError(f"{smap.label(i)} did not answer a READ of Present Position "
                                           f"{len(misses)} times ({', '.join(misses)})") from None
                continue
            got.append(value)
        out[i] = sorted(got)[len(got) // 2]
    return out


def _parse_pose(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            out[name] = float(value)
        except ValueError:
            raise CalibrationError(f"--pose wants JOINT=RAD, not {item!r}") from None
        if not sep or not math.isfinite(out[name]):
            raise CalibrationError(f"--pose wants JOINT=RAD with a finite value, not {item!r}")
    return out


def report(smap: sm.ServoMap, cal: list[JointCalibration], dirs: Mapping[str, int | None] | None = None) -> str:
    lines = [f"{'joint':<16}{'servo':>6}{'reads':>8}{'at rad':>9}{'offset':>8}{'new':>8}  range with the new offset"]
    for c in cal:
        new = "-" if c.new_offset is None else str(c.new_offset)
        rng = "" if c.range_rad is None else f"{c.range_rad[0]:+.3f} .. {c.range_rad[1]:+.3f} rad"
        lines.append(f"{c.joint:<16}{c.servo_id:>6}{c.counts:>8}{c.known:>+9.3f}{c.old_offset:>8.0f}{new:>8}  {rng}")
        if c.mirror_id is not None:
            verdict = "ok" if c.mirror_ok else (f"OFF by more than {smap.pair_tolerance_rad:.2f} rad: re-seat its horn "
                                                "before the first powered run")
            lines.append(f"{'':<16}{c.mirror_id:>6}  mirror reads {c.mirror_error_counts:+d} counts from "
                         f"{smap.mirror_sum} - {c.counts}: {verdict}")
        if dirs is not None:
            d = dirs.get(c.joint)
            jm = next(j for j in smap.joints if j.name == c.joint)
            said = "not moved: unchecked" if d is None else (
                f"direction {d:+d}" + ("" if d == jm.direction else f" (the map says {jm.direction:+d})"))
            lines.append(f"{'':<16}{'':>6}  {said}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mason calibrate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(config_mod.DEFAULT_CONFIG),
                    help="launch file whose servo_bridge section gives port, baud and servo map (default: %(default)s)")
    ap.add_argument("--port", help="serial port (default: servo_bridge.port)")
    ap.add_argument("--baud", type=int, help="baud rate (default: servo_bridge.baud)")
    ap.add_argument("--servo-map", help="servo map TOML (default: servo_bridge.servo_map)")
    ap.add_argument("--pose", nargs="*", default=[], metavar="JOINT=RAD",
                    help="the known pose the arm is held at; joints left out are at 0")
    ap.add_argument("--directions", action="store_true",
                    help="after the first reading, wait for Enter while every joint is moved a little the "
                         "positive way, read again and check the directions")
    ap.add_argument("--samples", type=int, default=5,
                    help="reads per servo, their median is used (default: %(default)s)")
    ap.add_argument("--write", metavar="OUT.toml",
                    help="write the servo map with the new offsets (and directions) here")
    args = ap.parse_args(argv)
    try:
        cfg = config_mod.load(args.config)
        sb = cfg.servo_bridge
        sb = dataclasses.replace(sb, port=args.port or sb.port, baud=args.baud or sb.baud,
                                 servo_map=args.servo_map or sb.servo_map,
                                 reply_timeout_s=max(sb.reply_timeout_s, REPLY_TIMEOUT_S))
        map_path = sb.servo_map_path
        smap = sm.load(map_path, cfg.robot.urdf_path)
        known = _parse_pose(args.pose)
    except (config_mod.ConfigError, sm.ServoMapError, CalibrationError) as exc:
        print(f"mason calibrate: {exc}", file=sys.stderr)
        return 2
    import serial

    from services.servo_bridge.__main__ import open_port  # pyserial only when there is a port to open

    try:
        port = open_port(sb)
    except serial.SerialException as exc:
        print(f"mason calibrate: cannot open {sb.port}: {exc}", file=sys.stderr)
        return 1
    try:
        dxl = DynamixelBus(port, smap.servo_model.protocol, reply_timeout_s=sb.reply_timeout_s)
        print(f"reading {len(smap.servo_ids)} {smap.model} servos on {sb.port}; the arm must be limp and held at "
              f"{known or 'every joint at 0'}", flush=True)
        before = read_positions(dxl, smap, args.samples)
        cal = calibrate(smap, before, known)
        dirs = None
        if args.directions:
            print("now move every joint a little (at least 0.1 rad) the positive way and press Enter", flush=True)
            sys.stdin.readline()
            dirs = directions(smap, before, read_positions(dxl, smap, args.samples))
    except CalibrationError as exc:
        print(f"mason calibrate: {exc}", file=sys.stderr)
        return 1
    finally:
        port.close()
    print(report(smap, cal, dirs))
    bad = [c for c in cal if not c.mirror_ok]
    if args.write:
        changes: dict[int, dict[str, int]] = {}
        for c in cal:
            ch = {} if c.new_offset is None else {"offset": c.new_offset}
            if dirs and dirs.get(c.joint) is not None:
                ch["direction"] = dirs[c.joint]   # type: ignore[assignment]
            if ch:
                changes[c.servo_id] = ch
        text = rewrite_servo_map(smap.source, changes)
        try:
            sm.build(tomllib.loads(text), sm.urdf_limits(cfg.robot.urdf_path))
        except sm.ServoMapError as exc:
            print(f"mason calibrate: the calibrated map does not pass the servo map's checks: {exc}", file=sys.stderr)
            return 1
        Path(args.write).write_text(text)
        print(f"wrote {args.write}")
    if bad:
        print(f"mirrored pair(s) {', '.join(c.joint for c in bad)} disagree: fix the horns, then calibrate again",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
