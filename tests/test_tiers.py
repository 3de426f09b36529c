"""The fast tier's guard (tests/tiers.py): which -m expressions leave the `processes` tests out, and
that there a test starting a process fails, named, while every other run is untouched.

The inner pytest sessions run in this process (pytester), starting none."""

from __future__ import annotations

import os
import subprocess

import pytest

from tests import tiers

pytest_plugins = ["pytester"]

INI = """[pytest]
markers =
    processes: starts processes
"""

INNER = """
import os
import subprocess

import pytest

from tests import tiers


def test_unmarked_spawn():
    subprocess.run(["true"])


def test_unmarked_fork_caught(request):
    assert tiers.guard_of(request.config) is not None, "no guard: this must not really fork"
    try:
        os.fork()
    except Exception:
        pass   # caught and ignored: the guard still fails the test


@pytest.mark.processes
def test_marked(request):
    assert tiers.guard_of(request.config) is None


def test_plain():
    assert 1 + 1 == 2
"""


@pytest.mark.parametrize("expr, out", [
    ("not processes", True), ("not processes and not slow", True), ("not (processes or slow)", True),
    ("slow and not processes", True),
    ("", False), ("processes", False), ("slow", False), ("not slow", False), ("processes or not processes", False),
    ("not processes or slow", False),   # a test marked both is selected
])
def test_which_expressions_leave_the_process_tests_out(expr: str, out: bool) -> None:
    assert tiers.excludes_processes(expr) is out


def test_the_guard_names_the_test_and_the_command_and_restores_what_it_replaced() -> None:
    before = (subprocess.Popen._execute_child, os.fork, os.system)  # type: ignore[attr-defined]
    guard = tiers.ProcessGuard()
    guard.current = "tests/test_x.py::test_y"
    guard.install()
    try:
        with pytest.raises(tiers.UnmarkedProcessError, match=r"tests/test_x.py::test_y started a process "
                                                             r"\(subprocess echo hi\).*mark it `processes`"):
            subprocess.run(["echo", "hi"])
        with pytest.raises(tiers.UnmarkedProcessError, match=r"\(os.system true\)"):
            os.system("true")
        assert os.fork is not before[1], "os.fork not replaced: calling it would fork this test run"
        with pytest.raises(tiers.UnmarkedProcessError, match=r"\(os.fork\(\)\)"):
            os.fork()
    finally:
        guard.uninstall()
    assert (subprocess.Popen._execute_child, os.fork, os.system) == before  # type: ignore[attr-defined]
    assert guard.started == {"tests/test_x.py::test_y": ["subprocess echo hi", "os.system true", "os.fork()"]}


def test_the_fast_tier_fails_an_unmarked_process_test_by_name(pytester: pytest.Pytester) -> None:
    pytester.makeini(INI)
    pytester.makepyfile(test_inner=INNER)
    result = pytester.runpytest_inprocess("-p", "tests.tiers", "-m", "not processes")
    result.assert_outcomes(passed=1, failed=2, deselected=1)
    text = result.stdout.str()
    assert "test_inner.py::test_unmarked_spawn started a process (subprocess true)" in text
    assert "test_inner.py::test_unmarked_fork_caught started a process (os.fork())" in text
    assert "mark it `processes`" in text


def test_the_full_run_keeps_the_marked_tests_and_no_guard(pytester: pytest.Pytester) -> None:
    """Without -m nothing is deselected and nothing refused (the marked test checks the guard is off);
    the unmarked spawning tests are left out here only because they would really start a process."""
    pytester.makeini(INI)
    pytester.makepyfile(test_inner=INNER)
    result = pytester.runpytest_inprocess("-p", "tests.tiers", "-k", "not unmarked")
    result.assert_outcomes(passed=2, deselected=2)
