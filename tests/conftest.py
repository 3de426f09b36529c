"""Fixtures shared by the tests that start real processes on a real Zenoh bus.

Every such test gets its own router port and ROS namespace, so tests never hear each other (or a demo
running on the same machine).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import pytest

from shared.config import ROOT
from tools.lib.variants import free_port, write_variant  # noqa: F401  (free_port: for tests)


def write_config(tmp_path: Path, overrides: dict[str, Any] | None = None, name: str = "test.toml") -> Path:
    """demo.toml on a private bus with its own recording folder, plus overrides."""
    return write_variant(tmp_path, overrides, name)


@pytest.fixture
def make_config(tmp_path: Path) -> Callable[..., Path]:
    return lambda overrides=None, name="test.toml": write_config(tmp_path, overrides, name)


class Service:
    """A service started as `python -m services.NAME --config FILE`, its output kept in a file."""

    def __init__(self, name: str, config: Path, log_dir: Path, *extra: str):
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", f"services.{name}", "--config", str(config), *extra],
                                     cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT,
                                     env=dict(os.environ, PYTHONUNBUFFERED="1"))

    @property
    def output(self) -> str:
        return self.log_path.read_text()

    def wait_output(self, text: str, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while text not in self.output:
            if self.proc.poll() is not None:
                raise AssertionError(f"{self.name} exited ({self.proc.returncode}) before printing {text!r}:\n{self.output}")
            if time.monotonic() > deadline:
                raise AssertionError(f"{self.name} did not print {text!r} within {timeout_s} s:\n{self.output}")
            time.sleep(0.02)

    def interrupt(self, timeout_s: float = 10.0) -> tuple[int, float]:
        """SIGINT; returns (exit code, seconds to exit)."""
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGINT)
        try:
            code = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"{self.name} did not exit within {timeout_s} s of SIGINT:\n{self.output}")
        return code, time.monotonic() - t0

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._log.close()


@pytest.fixture
def services(tmp_path: Path) -> Iterator[Callable[..., Service]]:
    started: list[Service] = []

    def start(name: str, config: Path, *extra: str) -> Service:
        s = Service(name, config, tmp_path, *extra)
        started.append(s)
        return s

    yield start
    for s in reversed(started):
        s.kill()


def wait_until(pred: Callable[[], Any], timeout_s: float, what: str, context: Callable[[], str] | None = None) -> Any:
    """pred()'s first truthy value; on timeout an AssertionError naming `what` (and `context()`: what
    the processes said, for instance)."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}" + (context() if context else ""))
        time.sleep(0.01)
