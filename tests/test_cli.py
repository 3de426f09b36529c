"""mason's commands (tools/cli.py), the justfile that runs them, the rule that commands are leaves
(what two share is in tools/lib/), and the generated tables: the README's and docs/architecture.md's."""

from __future__ import annotations

import ast
import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

from shared import nodes, topics
from shared.config import ROOT
from tools import cli, tables

TOOLS = ROOT / "tools"
COMMAND_MODULES = {p.stem for p in TOOLS.glob("*.py") if p.stem != "__init__"}

MOVED_TO_LIB = ("plot", "browser", "viewmodel", "variants", "replay_wall", "summary", "foxglove_live")


def recipes(text: str) -> dict[str, list[str]]:
    """The justfile's recipes: name -> the lines of its body."""
    out: dict[str, list[str]] = {}
    name = None
    for line in text.splitlines():
        head = re.match(r"^(?!set )([A-Za-z_][\w-]*)( [^:]*)?:(?!=)", line)   # not `name := value`
        if head:
            name = head.group(1)
            out[name] = []
        elif name and line.startswith((" ", "\t")) and line.strip():
            out[name].append(line.strip())
        elif not line.strip() or line.startswith("#"):
            continue
        else:
            name = None
    return out


def test_every_justfile_recipe_runs_a_command_of_the_table() -> None:
    text = (ROOT / "justfile").read_text()
    assert re.search(r'^mason := py \+ " -m tools\.cli"$', text, flags=re.MULTILINE)
    found = recipes(text)
    assert {"demo", "up", "wall", "bench", "chaos", "router", "servo_bridge"} <= set(found)
    for name, body in found.items():
        for line in body:
            if line.startswith("@just") or " -m pytest" in line:   # the recipe list; the test runner
                continue
            words = line.split()
            assert words[0] == "{{mason}}", f"recipe {name}: {line!r} does not run `mason <command>`"
            assert words[1] in cli.COMMANDS, f"recipe {name}: no command {words[1]!r} in tools/cli.py"


@pytest.mark.parametrize("name", sorted(cli.COMMANDS))
def test_every_command_imports_and_has_a_main(name: str) -> None:
    module = importlib.import_module(cli.COMMANDS[name].module)
    assert callable(getattr(module, "main", None)), f"{cli.COMMANDS[name].module} has no main"
    assert cli.entry(name) is module.main


def test_every_module_directly_in_tools_is_a_command() -> None:
    commanded = {c.module for c in cli.COMMANDS.values()}
    libraries = {"cli"}   # the table itself
    missing = sorted(m for m in COMMAND_MODULES - libraries if f"tools.{m}" not in commanded)
    assert not missing, f"modules of tools/ that are no command of tools/cli.py: {missing}"
    for n in nodes.NODES:
        assert cli.COMMANDS[n.name].module == f"{n.module}.__main__"


def test_help_lists_every_command_with_its_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for name, command in cli.COMMANDS.items():
        assert re.search(rf"^  {re.escape(name)} +{re.escape(command.summary)}$", out, flags=re.MULTILINE), name
    assert cli.main([]) == 2, "no command is a usage error"


@pytest.mark.processes   # the real entry point, as a user runs it
def test_an_unknown_command_exits_non_zero_with_the_list() -> None:
    done = subprocess.run([sys.executable, "-m", "tools.cli", "nosuch"], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2
    assert "unknown command 'nosuch'" in done.stderr
    assert all(name in done.stderr for name in cli.COMMANDS)


def test_a_command_gets_its_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        cli.main(["tables", "--help"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.startswith("usage: mason tables")


def imported_commands(path: Path) -> set[str]:
    """The command modules (directly in tools/) that a module imports, anywhere in it."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module == "tools":
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("tools."):
            found.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            found |= {a.name.split(".")[1] for a in node.names if a.name.startswith("tools.")}
    return found & COMMAND_MODULES


def test_no_module_of_tools_imports_a_command() -> None:
    offenders = set()
    for path in sorted(TOOLS.glob("*.py")) + sorted((TOOLS / "lib").glob("*.py")):
        name = path.relative_to(TOOLS).with_suffix("").as_posix().replace("/", ".")
        offenders |= {(name, c) for c in imported_commands(path) if c != name}
    assert not offenders, f"(module, command it imports): {sorted(offenders)}; move what they share into tools/lib/"


def test_the_libraries_are_in_tools_lib_and_imported_from_there() -> None:
    for name in MOVED_TO_LIB:
        assert not (TOOLS / f"{name}.py").exists() and (TOOLS / "lib" / f"{name}.py").is_file(), name
    old = re.compile(rf"^\s*(from tools\.({'|'.join(MOVED_TO_LIB)}|launch) import (?!main)|"
                     rf"from tools import .*\b({'|'.join(MOVED_TO_LIB)})\b)", re.MULTILINE)
    for folder in ("tools", "bench", "tests"):
        for path in (ROOT / folder).rglob("*.py"):
            hit = old.search(path.read_text())
            assert hit is None, f"{path.relative_to(ROOT)} imports {hit.group(0).strip()!r} from its old place"


# --- the generated tables --------------------------------------------------------------------------

def every_topic() -> list[topics.Topic]:
    """Every Topic shared/topics.py defines, whether or not it is in one of its tuples."""
    return [v for v in vars(topics).values() if isinstance(v, topics.Topic)]


def marked(text: str, name: str) -> str:
    found = re.search(rf"<!-- table:{name} -->\n(.*?)\n<!-- /table:{name} -->", text, flags=re.DOTALL)
    assert found, f"no {name} markers"
    return found.group(1)


def test_the_readme_topic_table_has_every_topic_of_the_table() -> None:
    rows = marked(tables.README.read_text(), "topics").splitlines()[2:]
    keys = [row.split(" | ")[0].strip("| `") for row in rows]
    assert sorted(keys) == sorted(f"/{t.key}" for t in every_topic())
    estop = next(row for row in rows if row.startswith("| `/estop` |")).split(" | ")
    assert estop[2] == "tools" and estop[3] == "sim, controller, planner, recorder, base"


def test_both_files_carry_the_tables_as_made() -> None:
    for path in tables.FILES:
        text = path.read_text()
        assert tables.fill(text) == text, f"{path.relative_to(ROOT)} is stale: run `mason tables`"
    architecture = tables.ARCHITECTURE.read_text()
    assert all(f"<!-- table:{name} -->" in architecture for name in tables.DIAGRAMS)
    assert "architecture.md" in tables.README.read_text(), "the README links the architecture page"


def test_the_process_diagram_has_one_edge_per_publisher_and_subscriber() -> None:
    diagram = marked(tables.ARCHITECTURE.read_text(), "processes")
    assert diagram.startswith("```mermaid\nflowchart") and diagram.endswith("```")
    drawn = set()
    for pub, label, sub in re.findall(r"^  (\w+) -->\|\"(.*?)\"\| (\w+)$", diagram, flags=re.MULTILINE):
        drawn |= {(pub, key, sub) for key in label.split("<br/>")}
    publishes = {n.name: n.publishes for n in nodes.NODES} | {tables.TOOLS_NODE: nodes.TOOLS_PUBLISH}
    expected = {(p, f"/{t.key}", s.name) for p, ts in publishes.items() for t in ts for s in nodes.NODES
                if t in s.subscribes and s.name != p}
    assert drawn == expected
    assert {key for _, key, _ in drawn} == {f"/{t.key}" for t in every_topic()}, "every topic is drawn"
    actions = set(re.findall(r"^  (\w+) ==>\|\"/(\S+?)<br/>action\"\| (\w+)$", diagram, flags=re.MULTILINE))
    assert actions == {("planner", "controller/follow_joint_trajectory", "controller"),
                       ("tools", "planner/move", "planner"), ("tools", "planner/build_wall", "planner")}


def test_a_table_left_out_of_a_file_is_refilled() -> None:
    text = "before\n<!-- table:topics -->\nstale\n<!-- /table:topics -->\nafter\n"
    filled = tables.fill(text)
    assert "stale" not in filled and "| `/estop` |" in filled and filled.endswith("after\n")
    assert tables.fill("no markers\n") == "no markers\n"
