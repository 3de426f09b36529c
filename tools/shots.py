"""Screenshots of a run in Rerun's web viewer, in a real (headless) browser, and what they show.

    mason shots RECORDING.mcap [--at 5 20 40] [--out DIR]

For each sim time, the replay of the run up to then (a viewer opens a recording at its end) is
served with Rerun's own web viewer on loopback and opened in headless Chromium (software
rendering); the page is written as `<name>_t<seconds>.png` next to the recording. Each shot is
checked as a person would look at it: the viewer loaded with no error, and the 3-D view, the plots
and the log each show something. Exit code 1 names what is missing.
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from shared.recording.reader import BadInput
from tools.lib import browser
from tools.lib.viewmodel import SIM_TIME
from tools.lib.webviewer import WebViewer

WIDTH, HEIGHT = 1600, 1000
LOAD_TIMEOUT_S = 120.0  # the viewer's wasm and the recording, in software rendering on 2 busy cores
POLL_S = 2.5
# the viewer's notes that come from being offline or from the browser, not from the data
OFFLINE = ("ERR_NAME_NOT_RESOLVED", "ERR_INTERNET_DISCONNECTED", "Failed to fetch", "ERR_CONNECTION_REFUSED")

# where the blueprint (tools/lib/viewmodel.py) puts each panel, as fractions of the page:
# the 3-D view over the logs on the left 3/5, the plots on the right 2/5, a top bar and a time bar
# (the log's region starts below its column headers, which show even when it holds nothing)
REGIONS = {"3-D view": (0.02, 0.08, 0.58, 0.62), "log": (0.02, 0.82, 0.58, 0.95), "plots": (0.62, 0.08, 0.98, 0.95)}


@dataclass
class Shot:
    path: Path
    at_s: float
    content: dict[str, float]   # region -> share of pixels that differ from its background
    coloured: dict[str, float]  # region -> share of strongly coloured pixels (lines, meshes, bricks)
    errors: list[str] = field(default_factory=list)   # what the viewer reported while it loaded


def busy_share(rgb: np.ndarray) -> float:
    """Share of pixels that are not the region's dominant (background) colour."""
    flat = (rgb[..., 0].astype(np.int32) << 16) | (rgb[..., 1].astype(np.int32) << 8) | rgb[..., 2]
    _, counts = np.unique(flat, return_counts=True)
    return float(1.0 - counts.max() / flat.size) if flat.size else 0.0


def coloured_share(rgb: np.ndarray) -> float:
    """Share of saturated pixels: the grey of the viewer's chrome and text is not content."""
    c = rgb.astype(np.int32)
    return float(((c.max(axis=2) - c.min(axis=2)) > 60).mean()) if c.size else 0.0


def pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def crop(img: np.ndarray, region: tuple[float, float, float, float]) -> np.ndarray:
    h, w, _ = img.shape
    x0, y0, x1, y1 = region
    return img[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)]


def measure(png: bytes) -> tuple[dict[str, float], dict[str, float]]:
    img = pixels(png)
    parts = {name: crop(img, region) for name, region in REGIONS.items()}
    return ({n: busy_share(p) for n, p in parts.items()}, {n: coloured_share(p) for n, p in parts.items()})


def same_panels(a: bytes, b: bytes) -> bool:
    """The panels unchanged between two screenshots: the viewer has taken in all it was sent."""
    ia, ib = pixels(a), pixels(b)
    return ia.shape == ib.shape and all(np.array_equal(crop(ia, r), crop(ib, r)) for r in REGIONS.values())


def problems(shot: Shot, min_content: float = 0.02, min_coloured: float = 0.002) -> list[str]:
    """What a person would call missing in one shot."""
    out = [f"{shot.path.name}: the viewer says: {e}" for e in shot.errors]
    for name in REGIONS:
        if shot.content[name] < min_content:
            out.append(f"{shot.path.name}: the {name} is empty ({shot.content[name]:.1%} of it drawn)")
    for name in ("3-D view", "plots"):
        if shot.coloured[name] < min_coloured:
            out.append(f"{shot.path.name}: the {name} shows nothing in colour ({shot.coloured[name]:.2%})")
    return out


def viewer_errors(console: browser.Console) -> list[str]:
    return [e.splitlines()[0][:200] for e in console.errors() if not any(k in e for k in OFFLINE)]


# --- the viewer's own state ----------------------------------------------------------------------
# The web viewer's handle (`window._handle`, set by the page `rerun --serve-web` hosts) reports its
# state as protobuf bytes. Only one thing is read from them: the time cursor of the active
# recording, field 3 (the active recording) > 2 (its timeline: 1 > 1 the name, 3 > 2 the time, ns).
# tests/test_browser.py checks this reading against a recording cut at a known time.

def _varint(b: bytes, i: int) -> tuple[int, int]:
    x = shift = 0
    while True:
        c = b[i]
        i += 1
        x |= (c & 0x7F) << shift
        shift += 7
        if c < 0x80:
            return x, i


def protobuf_fields(b: bytes) -> dict[int, list[int | bytes]]:
    """One protobuf message's fields: varints as ints, length-delimited ones as bytes."""
    out: dict[int, list[int | bytes]] = {}
    i = 0
    while i < len(b):
        key, i = _varint(b, i)
        number, wire = key >> 3, key & 7
        value: int | bytes
        if wire == 0:
            value, i = _varint(b, i)
        elif wire == 2:
            n, i = _varint(b, i)
            value, i = b[i:i + n], i + n
        elif wire in (1, 5):
            n = 8 if wire == 1 else 4
            value, i = b[i:i + n], i + n
        else:
            raise ValueError(f"protobuf wire type {wire} at byte {i}")
        out.setdefault(number, []).append(value)
    return out


def _field(b: bytes, *path: int) -> int | bytes | None:
    node: int | bytes = b
    for number in path:
        values = protobuf_fields(node).get(number) if isinstance(node, bytes) else None
        if not values:
            return None
        node = values[0]
    return node


def viewer_time_s(page: browser.Browser, timeline: str = SIM_TIME) -> float | None:
    """Where the viewer's time cursor is on `timeline` (s), or None when it shows no recording on it."""
    state = page.evaluate("window._handle ? Array.from(window._handle.viewer_state()) : null")
    if not state:
        return None
    try:
        active = _field(bytes(state), 3, 2)
        if not isinstance(active, bytes) or _field(active, 1, 1) != timeline.encode():
            return None
        t = _field(active, 3, 2)
    except (ValueError, IndexError):
        return None
    return t * 1e-9 if isinstance(t, int) else None


def shoot(page: browser.Browser, url: str, path: Path, timeout_s: float = LOAD_TIMEOUT_S, settle: bool = True) -> Shot:
    """Open `url` and wait until every panel shows something and, with `settle`, stops changing (a
    recording taken in whole; a live view never settles), or the time is up; the last screenshot."""
    page.open("about:blank")   # the page before says goodbye (a closed stream is an error) ...
    page.pump(1.0)
    page.console = browser.Console()   # ... and is not counted against this one
    page.open(url)
    deadline = time.monotonic() + timeout_s
    before = b""
    while True:
        page.pump(POLL_S)
        png = page.screenshot()
        content, coloured = measure(png)
        shot = Shot(path, 0.0, content, coloured)
        if (not problems(shot) and (not settle or (before and same_panels(before, png)))) \
                or time.monotonic() > deadline:
            path.write_bytes(png)
            shot.errors = viewer_errors(page.console)
            return shot
        before = png


def take(mcap: Path, times_s: Sequence[float], out: Path) -> list[Shot]:
    """Screenshots of the run in `mcap` at each sim time, each with what is wrong with it."""
    from tools.lib.rerun_log import convert
    out.mkdir(parents=True, exist_ok=True)
    shots = []
    with browser.Browser(WIDTH, HEIGHT) as page, tempfile.TemporaryDirectory(prefix="mason-shots-") as tmp:
        for t in times_s:
            rrd = Path(tmp) / f"{mcap.stem}_t{t:g}.rrd"
            convert(mcap, rrd, until_s=t)
            with WebViewer(rrd) as viewer:
                shot = shoot(page, viewer.url, out / f"{mcap.stem}_t{t:g}.png")
                page.open("about:blank")   # leave before the server goes, or the page reports the cut
            shot.at_s = t
            shots.append(shot)
        return shots


def montage(shots: Sequence[Shot], out: Path, labels: Sequence[str] | None = None, cols: int = 2) -> Path:
    """The 3-D views of several shots side by side, each labelled (its sim time by default)."""
    from PIL import ImageDraw, ImageFont
    views = [Image.fromarray(crop(pixels(s.path.read_bytes()), REGIONS["3-D view"])) for s in shots]
    w, h = views[0].size
    rows = (len(views) + cols - 1) // cols
    page = Image.new("RGB", (cols * w, rows * (h + 28)), "white")
    draw, font = ImageDraw.Draw(page), ImageFont.load_default(size=18)
    for k, (view, shot) in enumerate(zip(views, shots)):
        x, y = (k % cols) * w, (k // cols) * (h + 28)
        page.paste(view, (x, y + 28))
        text = labels[k] if labels else f"t = {shot.at_s:g} s"
        draw.text((x + 8, y + 4), text, fill="black", font=font)
    page.save(out)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason shots", description=__doc__.splitlines()[0])
    p.add_argument("mcap", type=Path, help="a recording (MCAP) of a run")
    p.add_argument("--at", type=float, nargs="+", default=[5.0, 20.0, 40.0], help="sim times, s")
    p.add_argument("--out", type=Path, default=None, help="directory of the PNGs (default: next to the recording)")
    p.add_argument("--montage", type=Path, default=None, metavar="PNG",
                   help="also the shots' 3-D views side by side in one image")
    p.add_argument("--labels", nargs="+", default=None, help="with --montage: a caption per time")
    args = p.parse_args(argv)
    if args.labels and len(args.labels) != len(args.at):
        print(f"shots: error: {len(args.labels)} labels for {len(args.at)} times (--at)", file=sys.stderr)
        return 2
    if not args.mcap.is_file():
        print(f"shots: error: no such file {args.mcap}", file=sys.stderr)
        return 2
    if browser.find_chromium() is None:
        print("shots: error: no Chromium (apt-get install chromium; tools/setup.sh does where apt is available)",
              file=sys.stderr)
        return 2
    try:
        shots = take(args.mcap, args.at, args.out or args.mcap.parent)
    except BadInput as exc:
        print(f"shots: error: {exc}", file=sys.stderr)
        return 2
    bad = [msg for s in shots for msg in problems(s)]
    if args.montage:
        print(f"montage: {montage(shots, args.montage, args.labels)}")
    for s in shots:
        print(f"{s.path}: " + ", ".join(f"{k} {v:.0%} drawn" for k, v in s.content.items()))
    for msg in bad:
        print(f"shots: {msg}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
