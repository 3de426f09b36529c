"""The live view in a browser: how far Rerun's web viewer falls behind a running arm.

A real-time sim (router + sim, holding the arm: 1 kHz joint states) is watched by `mason view
--serve`; headless Chromium (software rendering, as tests/test_browser.py) opens the address it
prints. Every 5 s the viewer's own time cursor (tools/shots.py viewer_time_s: the web viewer's
state) is read against the newest sim time the view has sent, and the page's frame rate is
counted. Reported: the lag (median, last), the rate at which the viewer's time advances per second
of wall time (1.0 keeps up), and the frames per second. Needs chromium; minutes long, so it is not
part of `just bench` (bench/__main__.py: LONG): `just bench --only viewer`.
"""

from __future__ import annotations

import itertools
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench._stats import row
from tools import shots
from tools.lib import browser
from tools.lib.variants import write_variant

ROOT = Path(__file__).resolve().parent.parent


def run(quick: bool, duration_s: float = 90.0) -> list[dict]:
    if browser.find_chromium() is None:
        return [row("viewer: skipped", 0, "", note="no chromium (tools/setup.sh installs it with apt)")]
    duration_s = 20.0 if quick else duration_s
    procs: list[subprocess.Popen] = []
    with tempfile.TemporaryDirectory(prefix="mason-bench-viewer-") as tmp:
        cfg = write_variant(Path(tmp), {"run": {"time_mode": "realtime"}, "bus": {"await_services": []}})
        log = Path(tmp) / "view.log"
        try:
            for module in ("services.router", "services.sim"):
                procs.append(subprocess.Popen([sys.executable, "-m", module, "--config", str(cfg)], cwd=ROOT,
                                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                              start_new_session=True))
                time.sleep(3.0)
            with log.open("w") as out:
                procs.append(subprocess.Popen([sys.executable, "-m", "tools.view", "--config", str(cfg), "--serve",
                                               "--web-port", "0"], cwd=ROOT, stderr=out, start_new_session=True))
            url = _wait_for(log, r"open (http://\S+)", 60.0)
            lags, rates, fps, samples = [], [], [], []
            with browser.Browser(shots.WIDTH, shots.HEIGHT) as page:
                page.open(url)
                t0 = time.monotonic()
                while time.monotonic() - t0 < duration_s:
                    page.pump(5.0)
                    shown, sent = shots.viewer_time_s(page), _sent(log)
                    if shown is not None and sent is not None:
                        samples.append((time.monotonic(), shown, sent))
                        lags.append(sent - shown)
                fps.append(page.frame_rate())
            for (ta, a, _), (tb, b, _) in itertools.pairwise(samples):
                rates.append((b - a) / (tb - ta))
        finally:
            for p in reversed(procs):
                browser.end_group(p)
    if not lags:
        return [row("viewer: no data shown", 0, "", note=f"the viewer showed no sim time within {duration_s:.0f} s")]
    note = (f"{len(lags)} readings over {duration_s:.0f} s; headless chromium, software rendering, "
            f"{shots.WIDTH}x{shots.HEIGHT}")
    return [
        row("live viewer lag behind the sim (median)", statistics.median(lags), "s", note=note),
        row("live viewer lag at the end", lags[-1], "s", note=note),
        row("live viewer time advance per wall second", statistics.median(rates) if rates else 0.0, "s/s",
            note="1.0 keeps up with a real-time run"),
        row("live viewer frame rate", fps[-1] if fps else 0.0, "fps", note="animation frames the page draws"),
    ]


def _sent(log: Path) -> float | None:
    found = re.findall(r"sim time ([\d.]+) s", log.read_text())
    return float(found[-1]) if found else None


def _wait_for(log: Path, pattern: str, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = re.search(pattern, log.read_text())
        if found:
            return found.group(1)
        time.sleep(0.2)
    raise TimeoutError(f"mason view printed no address within {timeout_s:.0f} s: {log.read_text()[-500:]}")
