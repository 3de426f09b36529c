"""Waiting on a condition with a deadline, instead of sleeping and hoping it came true meanwhile."""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Callable
from typing import IO, Any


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


def read_until(stream: IO[str], marker: str) -> str:
    """The lines of `stream` up to and including the first that holds `marker` (all of them if none
    does, once it ends): a service's start-up log, read until it says it is ready."""
    lines = []
    for line in stream:
        lines.append(line)
        if marker in line:
            break
    return "".join(lines)


def stop_cleanly(proc: subprocess.Popen[str], sig: int = signal.SIGINT, timeout_s: float = 20.0) -> str:
    """Stop `proc` with `sig`; what it said on stderr since the last read, once it exited with 0."""
    proc.send_signal(sig)
    assert proc.stderr is not None
    rest = proc.stderr.read()
    assert proc.wait(timeout_s) == 0, rest
    return rest
