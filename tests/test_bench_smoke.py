"""Every benchmark module runs in its quick form and returns well-formed rows (the numbers
themselves are not asserted: timing goals live in `just bench`, not in tests)."""

from __future__ import annotations

import importlib
import math
from pathlib import Path

import pytest

pytestmark = pytest.mark.processes   # most benchmarks start services or the router

MODULES = sorted(p.stem for p in (Path(__file__).resolve().parent.parent / "bench").glob("*.py")
                 if not p.stem.startswith("_"))


def test_there_are_benchmarks():
    assert {"messages", "bus", "loop"} <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_benchmark_runs_quick(name):
    rows = importlib.import_module(f"bench.{name}").run(True)
    assert rows, f"bench.{name} returned no rows"
    for r in rows:
        assert {"name", "value", "unit", "spread", "baseline", "ratio", "note"} <= set(r), r
        assert isinstance(r["name"], str) and r["name"] and isinstance(r["unit"], str)
        assert math.isfinite(r["value"]), r
        if r["ratio"] is not None:
            assert r["baseline"], r


def test_merge_replaces_only_the_modules_run(tmp_path, monkeypatch):
    """`just bench --only kinematics --merge`: the kinematics rows are measured again, the other
    modules' rows stay as they were, in the suite's order."""
    import json

    from bench import __main__ as bench_main
    out, doc = tmp_path / "results.json", tmp_path / "benchmarks.md"
    old = {"name": "old", "value": 1.0, "unit": "x", "spread": None, "baseline": None, "ratio": None, "note": ""}
    out.write_text(json.dumps({"machine": {}, "quick": False, "rows": [
        {**old, "module": "servo_bus", "name": "kept after"}, {**old, "module": "kinematics"},
        {**old, "module": "messages", "name": "kept before"}]}))
    assert bench_main.main(["--only", "kinematics", "--quick", "--merge", "--out", str(out), "--doc", str(doc)]) == 0
    rows = json.loads(out.read_text())["rows"]
    modules = [r["module"] for r in rows]
    assert rows[0]["name"] == "kept before" and rows[-1]["name"] == "kept after"
    assert modules[1:-1] == ["kinematics"] * (len(rows) - 2) and "old" not in [r["name"] for r in rows[1:-1]]
    assert "kept before" in doc.read_text() and "kept after" in doc.read_text()
    with pytest.raises(SystemExit):
        bench_main.main(["--merge", "--out", str(out)])
