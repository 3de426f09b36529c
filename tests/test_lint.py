"""ruff and mypy over the tree, as pyproject.toml configures them, must find nothing.

Both run as subprocesses of this interpreter, in the project root, so what they check is what
`ruff check` and `mypy` check there. mypy keeps its cache in .mypy_cache (git-ignored): a cold run
on a clean clone takes 10 s on two idle cores (18 s on busy ones), a warm one under a second.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str, timeout_s: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout_s, check=False)


def test_ruff_reads_the_projects_configuration() -> None:
    # without a [tool.ruff] table ruff falls back to a user-level or built-in rule set, which differs
    # from machine to machine
    proc = _run("ruff", "check", "--show-settings", "shared/bus.py", timeout_s=60)
    assert proc.returncode == 0, proc.stderr
    assert f'Settings path: "{ROOT / "pyproject.toml"}"' in proc.stdout, proc.stdout[:500]
    assert "linter.line_length = 120" in proc.stdout


def test_ruff_finds_nothing() -> None:
    proc = _run("ruff", "check", "--output-format", "concise", ".", timeout_s=120)
    assert proc.returncode == 0, f"ruff check found:\n{proc.stdout}{proc.stderr}"


def test_mypy_finds_nothing() -> None:
    proc = _run("mypy", timeout_s=300)
    assert "checked" in proc.stdout or "Success" in proc.stdout, f"mypy did not run:\n{proc.stdout}{proc.stderr}"
    assert proc.returncode == 0, f"mypy found:\n{proc.stdout}{proc.stderr}"
