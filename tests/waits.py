"""Waiting on a condition with a deadline, instead of sleeping and hoping it came true meanwhile."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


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
