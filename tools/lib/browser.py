"""A headless Chromium driven over the DevTools protocol: open a page, read its console, take screenshots.

Used to look at Rerun's web viewer as a person would (tools/shots.py, tests/test_browser.py): Debian's
`chromium` with software rendering (SwiftShader), no display needed. `find_chromium()` says where it
is, or None; `tools/setup.sh` installs it where apt is available.
"""

from __future__ import annotations

import base64
import contextlib
import itertools
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rerun_cli
from websockets.sync.client import connect

RERUN_BIN = Path(rerun_cli.__file__).parent / "rerun"   # the viewer binary itself, not its Python wrapper
CANDIDATES = ("chromium", "chromium-browser", "google-chrome")
FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu-sandbox", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--no-first-run", "--no-default-browser-check", "--mute-audio",
         "--disable-dev-shm-usage", "--hide-scrollbars")


def find_chromium() -> str | None:
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


def end_group(proc: subprocess.Popen) -> None:
    """End a child started with start_new_session and every process of its group (SIGTERM, then SIGKILL)."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(10)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    with contextlib.suppress(ProcessLookupError):   # the group outlives its leader: a wrapper's child
        os.killpg(proc.pid, signal.SIGKILL)


@dataclass
class Console:
    """What the page said: console messages (level, text) and uncaught exceptions."""

    messages: list[tuple[str, str]] = field(default_factory=list)
    exceptions: list[str] = field(default_factory=list)

    def errors(self) -> list[str]:
        return [t for level, t in self.messages if level == "error"] + self.exceptions


class Browser:
    """One headless Chromium with one page; a context manager that always ends the process."""

    def __init__(self, width: int = 1600, height: int = 1000, start_timeout_s: float = 30.0):
        exe = find_chromium()
        if exe is None:
            raise FileNotFoundError(f"no Chromium found (tried {', '.join(CANDIDATES)}); "
                                    "`apt-get install chromium` (tools/setup.sh does where apt is available)")
        self._profile = tempfile.TemporaryDirectory(prefix="mason-chromium-", ignore_cleanup_errors=True)
        self.proc = subprocess.Popen([exe, *FLAGS, f"--window-size={width},{height}", "--remote-debugging-port=0",
                                      f"--user-data-dir={self._profile.name}", "about:blank"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        self.console = Console()
        self._stack = contextlib.ExitStack()
        self._ids = itertools.count(1)
        try:
            port = self._port(Path(self._profile.name) / "DevToolsActivePort", start_timeout_s)
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
                pages = [t for t in json.load(r) if t.get("type") == "page"]
            # no keep-alive pings: a browser busy rendering in software answers them late, not never
            self.ws = self._stack.enter_context(connect(pages[0]["webSocketDebuggerUrl"], max_size=None,
                                                        open_timeout=10, ping_interval=None))
            for domain in ("Page", "Runtime", "Log"):
                self.call(f"{domain}.enable")
            self.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1,
                      mobile=False)
        except BaseException:
            self.close()
            raise

    def _port(self, path: Path, timeout_s: float) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"chromium exited with code {self.proc.returncode} before it listened")
            if path.exists() and path.read_text().strip():
                return int(path.read_text().split()[0])
            time.sleep(0.1)
        raise TimeoutError(f"chromium did not open its DevTools port within {timeout_s:.0f} s")

    def call(self, method: str, timeout_s: float = 60.0, **params: Any) -> dict[str, Any]:
        """Send one DevTools command and wait for its answer, noting the events that come meanwhile."""
        cid = next(self._ids)
        self.ws.send(json.dumps({"id": cid, "method": method, "params": params}))
        deadline = time.monotonic() + timeout_s
        while True:
            msg = json.loads(self.ws.recv(timeout=max(0.01, deadline - time.monotonic())))
            if msg.get("id") == cid:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return dict(msg.get("result", {}))
            self._event(msg)

    def _event(self, msg: dict[str, Any]) -> None:
        method, p = msg.get("method"), msg.get("params", {})
        if method == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", []))
            self.console.messages.append((p.get("type", "log"), text))
        elif method == "Log.entryAdded":
            e = p.get("entry", {})
            self.console.messages.append((e.get("level", "info"), e.get("text", "")))
        elif method == "Runtime.exceptionThrown":
            d = p.get("exceptionDetails", {})
            self.console.exceptions.append(d.get("exception", {}).get("description") or d.get("text", "?"))

    def pump(self, seconds: float) -> None:
        """Let the page run for `seconds`, noting its console."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                self._event(json.loads(self.ws.recv(timeout=left)))
            except TimeoutError:
                return

    def open(self, url: str) -> None:
        self.call("Page.navigate", url=url)

    def evaluate(self, expression: str, timeout_s: float = 60.0) -> Any:
        """The value of a JavaScript expression (a promise's, once it settles)."""
        return self.call("Runtime.evaluate", timeout_s, expression=expression, returnByValue=True,
                         awaitPromise=True).get("result", {}).get("value")

    def frame_rate(self, seconds: float = 3.0) -> float:
        """Frames the page draws per second now (animation frames counted over `seconds`)."""
        ms = int(seconds * 1000)
        return float(self.evaluate(
            "new Promise(done => { let n = 0; const t0 = performance.now(); const tick = () => { n++; "
            f"if (performance.now() - t0 < {ms}) requestAnimationFrame(tick); "
            "else done(n * 1000 / (performance.now() - t0)); }; requestAnimationFrame(tick); })",
            timeout_s=seconds + 60) or 0.0)

    def screenshot(self, timeout_s: float = 180.0) -> bytes:
        """The page as a PNG; a page busy drawing in software may take long to give a frame."""
        return base64.b64decode(self.call("Page.captureScreenshot", timeout_s, format="png")["data"])

    def close(self) -> None:
        self._stack.close()
        end_group(self.proc)   # chromium's helper processes too: they share its session
        self._profile.cleanup()

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
