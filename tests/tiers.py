"""The fast tier's guard (a pytest plugin; tests/conftest.py loads it).

Tests that start processes (services, the router, Rerun, Chromium, `python -m ...`) are marked
`processes`; `-m "not processes"` (`just test-fast`) runs the rest. When the mark expression leaves
every `processes` test out, starting a process is refused -- subprocess, fork, posix_spawn,
os.system, multiprocessing -- and the test that tried fails, named, with the mark it lacks, even if
it caught the error. Any other run (the full suite, `-m processes`) is untouched.
"""

from __future__ import annotations

import itertools
import multiprocessing.util
import os
import re
import subprocess
from collections.abc import Callable, Generator
from typing import Any, NoReturn

import pytest

MARK = "processes"
OUTSIDE = "(no test: collection or session set-up)"
_KEYWORDS = {"and", "or", "not"}


class UnmarkedProcessError(RuntimeError):
    """A test of the fast tier started a process."""


def excludes_processes(markexpr: str) -> bool:
    """Whether the -m expression `markexpr` deselects every test marked `processes`, whatever other
    marks the test has ("not processes", "not processes and not slow"; not "slow", "" or "processes")."""
    if not markexpr.strip():
        return False
    from _pytest.mark.expression import Expression

    expr = Expression.compile(markexpr)
    others = sorted({w for w in re.findall(r"[A-Za-z_][\w.]*", markexpr) if w not in _KEYWORDS} - {MARK})
    for k in range(len(others) + 1):
        for extra in itertools.combinations(others, k):
            marks = frozenset({MARK, *extra})
            if expr.evaluate(lambda name, /, marks=marks, **_kw: name in marks):
                return False
    return True


def describe(args: Any) -> str:
    """A command line, short enough for a failure message."""
    text = " ".join(map(str, args)) if isinstance(args, (list, tuple)) else str(args)
    return text if len(text) <= 120 else text[:117] + "..."


def refusal(nodeid: str, what: str) -> str:
    return (f"{nodeid} started a process ({what}) in the fast tier: mark it `{MARK}` "
            f"(`pytestmark = pytest.mark.{MARK}` at the top of its module, or @pytest.mark.{MARK} on the test) "
            f"so that -m \"not {MARK}\" leaves it out")


class ProcessGuard:
    """While installed, every way of starting a process raises UnmarkedProcessError and is recorded
    against the running test. Installs stack: each restores what it replaced."""

    def __init__(self) -> None:
        self.current = OUTSIDE
        self.started: dict[str, list[str]] = {}
        self.reported: set[str] = set()
        self._saved: list[tuple[object, str, object]] = []

    def refuse(self, what: str) -> NoReturn:
        self.started.setdefault(self.current, []).append(what)
        raise UnmarkedProcessError(refusal(self.current, what))

    def _replace(self, owner: object, name: str, fn: Callable[..., Any]) -> None:
        if hasattr(owner, name):
            self._saved.append((owner, name, getattr(owner, name)))
            setattr(owner, name, fn)

    def install(self) -> None:
        refuse = self.refuse
        # every subprocess (run, check_output, asyncio's) goes through Popen._execute_child
        self._replace(subprocess.Popen, "_execute_child",
                      lambda _self, args, *_a, **_k: refuse(f"subprocess {describe(args)}"))
        self._replace(os, "fork", lambda: refuse("os.fork()"))
        self._replace(os, "forkpty", lambda: refuse("os.forkpty()"))
        self._replace(os, "posix_spawn", lambda path, argv, *_a, **_k: refuse(f"os.posix_spawn {describe(argv)}"))
        self._replace(os, "posix_spawnp", lambda path, argv, *_a, **_k: refuse(f"os.posix_spawnp {describe(argv)}"))
        self._replace(os, "system", lambda command: refuse(f"os.system {describe(command)}"))
        self._replace(multiprocessing.util, "spawnv_passfds",
                      lambda path, args, *_a: refuse(f"multiprocessing {describe(args)}"))

    def uninstall(self) -> None:
        while self._saved:
            owner, name, original = self._saved.pop()
            setattr(owner, name, original)


_GUARD = pytest.StashKey[ProcessGuard]()


def guard_of(config: pytest.Config) -> ProcessGuard | None:
    """The session's guard; None where this session starts processes freely."""
    return config.stash.get(_GUARD, None)


def name_the_glfw_library() -> None:
    """Importing mujoco imports pyGLFW, which finds its library by starting a Python process per
    candidate to ask its version, unless PYGLFW_LIBRARY names it (pyGLFW's README): name the one it
    would pick, the build bundled in its package for the display variant, so the import starts none."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.find_spec("glfw")
    if os.environ.get("PYGLFW_LIBRARY") or spec is None or not spec.submodule_search_locations:
        return
    variant = os.environ.get("PYGLFW_LIBRARY_VARIANT", "").lower()
    if variant not in ("wayland", "x11"):
        variant = "wayland" if os.environ.get("XDG_SESSION_TYPE") == "wayland" else "x11"
    bundled = Path(next(iter(spec.submodule_search_locations))) / variant / "libglfw.so"
    if bundled.is_file():
        os.environ["PYGLFW_LIBRARY"] = str(bundled)


def pytest_configure(config: pytest.Config) -> None:
    if excludes_processes(str(config.getoption("markexpr", "") or "")):
        name_the_glfw_library()
        guard = ProcessGuard()
        guard.install()
        config.stash[_GUARD] = guard


def pytest_unconfigure(config: pytest.Config) -> None:
    guard = guard_of(config)
    if guard is not None:
        guard.uninstall()
        del config.stash[_GUARD]


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Generator[None, object, object]:
    guard = guard_of(item.config)
    if guard is not None:
        guard.current = item.nodeid
    try:
        return (yield)
    finally:
        if guard is not None:
            guard.current = OUTSIDE


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Generator[None, pytest.TestReport,
                                                                                            pytest.TestReport]:
    report = yield
    guard = guard_of(item.config)
    tried = guard.started.get(item.nodeid) if guard is not None else None
    if guard is not None and tried and item.nodeid not in guard.reported:
        guard.reported.add(item.nodeid)
        if report.passed:   # it caught the refusal and went on: still a test in the wrong tier
            report.outcome = "failed"
            report.longrepr = refusal(item.nodeid, "; ".join(tried))
    return report
