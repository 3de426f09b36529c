"""The replay and the live view as a person sees them: Rerun's web viewer in headless Chromium.

Each page is checked by tools/shots.py's measure: no viewer error in the console, and the 3-D
view, the plots and the log each show something; the 3-D view shows the arm where it was (it
moves between two moments), and an empty page fails the same check. Chromium comes from
tools/setup.sh (apt); where it cannot be installed these tests are skipped with that reason.
"""

from __future__ import annotations

import io
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageDraw

from tests.test_replay import recording  # noqa: F401  (the synthetic recording fixture)
from tools import shots
from tools.lib import browser

pytestmark = [pytest.mark.processes,   # Chromium, the web viewer, services
              pytest.mark.skipif(browser.find_chromium() is None,
                                 reason="no Chromium: tools/setup.sh installs it with apt-get; the browser "
                                        "checks of the replay and the live view did NOT run")]
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def page():
    with browser.Browser(shots.WIDTH, shots.HEIGHT) as b:
        yield b


def test_the_replay_shows_arm_plots_and_log(page: browser.Browser, recording: Path, tmp_path: Path) -> None:  # noqa: F811
    from tools.lib.rerun_log import convert
    taken = []
    for t in (0.1, 0.3):
        rrd = tmp_path / f"t{t}.rrd"
        convert(recording, rrd, until_s=t)
        with shots.WebViewer(rrd) as viewer:
            taken.append(shots.shoot(page, viewer.url, tmp_path / f"t{t}.png"))
            # the viewer opens a recording at its end: its own time cursor says where that is
            assert shots.viewer_time_s(page) == pytest.approx(t, abs=2e-3)
            page.open("about:blank")
    for shot in taken:
        assert shots.problems(shot) == [], shots.problems(shot)
    a, b = (shots.crop(shots.pixels(s.path.read_bytes()), shots.REGIONS["3-D view"]) for s in taken)
    moved = float((np.abs(a.astype(int) - b.astype(int)).sum(axis=2) > 30).mean())
    assert moved > 0.001, f"the 3-D view is the same at 0.1 s and 0.3 s ({moved:.3%} changed): no arm moving"


def test_an_empty_page_fails_the_check(tmp_path: Path) -> None:
    """What the check calls empty: a blank page, and grey chrome with no coloured drawing in it."""
    blank = Image.new("RGB", (shots.WIDTH, shots.HEIGHT), (250, 250, 250))
    chrome = blank.copy()
    ImageDraw.Draw(chrome).rectangle([0, 0, shots.WIDTH, 40], fill=(40, 40, 40))
    for x in range(100, 900, 40):   # grey text-like marks in the 3-D view: drawn, but nothing in colour
        ImageDraw.Draw(chrome).line([(x, 120), (x + 20, 500)], fill=(90, 90, 90), width=3)
    for name, img in (("blank", blank), ("chrome", chrome)):
        buf = io.BytesIO()
        img.save(buf, "PNG")
        content, coloured = shots.measure(buf.getvalue())
        found = shots.problems(shots.Shot(tmp_path / f"{name}.png", 0.0, content, coloured))
        assert any("3-D view" in p for p in found) and any("plots" in p for p in found), (name, found)


def test_the_live_view_serves_the_running_arm(page: browser.Browser, make_config, services, tmp_path: Path) -> None:
    """`mason view --serve` on a running sim: the address it prints opens the web viewer on the
    live data (not Rerun's welcome screen), bound to loopback only."""
    cfg_path = make_config({"run": {"time_mode": "realtime"}, "bus": {"await_services": []}})
    services("router", cfg_path).wait_output("router listening")
    services("sim", cfg_path).wait_output("ready:")
    view = subprocess.Popen([sys.executable, "-m", "tools.view", "--config", str(cfg_path), "--serve",
                             "--web-port", "0"], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        assert view.stderr is not None
        url = None
        for line in view.stderr:
            if (found := re.search(r"open (http://\S+)", line)):
                url = found.group(1)
                break
        assert url is not None and url.startswith("http://127.0.0.1:") and "url=rerun%2Bhttp" in url, url
        shot = shots.shoot(page, url, tmp_path / "live.png", settle=False)
        assert shots.problems(shot) == [], shots.problems(shot)
        page.open("about:blank")
    finally:
        view.send_signal(signal.SIGINT)
        try:
            view.wait(30)
        except subprocess.TimeoutExpired:
            view.kill()
            raise
