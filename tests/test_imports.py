"""The project's import graph: no cycles, and no service imports another service.

The graph is read from the AST of every module under shared/, services/, tools/ and bench/. An import
inside a function counts (it runs when the function does); one under `if TYPE_CHECKING:` does not (it
never runs). Services meet only on the bus (README, Layout): a service package may import shared/ and
itself, nothing else of the project.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("shared", "services", "tools", "bench")


def module_names(root: Path, packages: Iterable[str]) -> dict[str, Path]:
    """Dotted module name -> file, for every .py under the given top-level packages."""
    out: dict[str, Path] = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _runtime_nodes(tree: ast.AST) -> Iterator[ast.AST]:
    """Every node but those under `if TYPE_CHECKING:` (its else branch does run)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
        else:
            stack.extend(ast.iter_child_nodes(node))


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The project modules that module `name` (file `path`) imports at run time."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]

    def known(dotted: str) -> str | None:
        # `import a.b.c` where only a.b is a module of ours still depends on a.b
        while dotted and dotted not in modules:
            dotted = dotted.rpartition(".")[0]
        return dotted or None

    found: set[str] = set()
    for node in _runtime_nodes(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            # `from pkg import mod` imports the module pkg.mod when there is one, else a name of pkg
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        found.update(t for t in map(known, targets) if t is not None and t != name)
    return found


def import_graph(root: Path, packages: Iterable[str] = PACKAGES) -> dict[str, set[str]]:
    modules = module_names(root, packages)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component of more than one module, as [m0, m1, ..., m0],
    the shortest through the component's first module in sorted order."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[list[str]] = []

    def connect(v: str) -> None:        # Tarjan's algorithm; the graph is a few hundred modules deep at most
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            connect(v)

    out = []
    for comp in sorted(components):
        start, members = comp[0], set(comp)
        # breadth-first from start back to start, inside the component
        parent: dict[str, str] = {}
        frontier, end = [start], None
        while frontier and end is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v] & members):
                    if w == start:
                        end = v
                        break
                    if w not in parent:
                        parent[w] = v
                        nxt.append(w)
                if end is not None:
                    break
            frontier = nxt
        assert end is not None, f"component {comp} has no cycle through {start}"
        path = [end]
        while path[-1] != start:
            path.append(parent[path[-1]])
        out.append([start, *reversed(path[:-1]), start])
    return out


def cross_service_imports(graph: dict[str, set[str]]) -> list[str]:
    """'importer -> imported' for every project import of a service module outside its own package
    and shared/."""
    bad = []
    for mod, targets in sorted(graph.items()):
        parts = mod.split(".")
        if parts[0] != "services" or len(parts) < 2:
            continue
        own = f"services.{parts[1]}"
        for t in sorted(targets):
            if not (t == own or t.startswith(own + ".") or t == "shared" or t.startswith("shared.")
                    or t == "services"):
                bad.append(f"{mod} -> {t}")
    return bad


# --- the checker itself, on small trees whose answer is known ---------------------------------------

def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path


def test_the_graph_counts_lazy_and_relative_imports_but_not_type_checking_ones(tmp_path: Path) -> None:
    root = _tree(tmp_path, {
        "shared/__init__.py": "",
        "shared/a.py": "from shared import b\n",
        "shared/b.py": "def f():\n    from .c import x\n    return x\n",
        "shared/c.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import shared.a\nelse:\n"
                       "    import shared.d.e\nimport numpy\n",
        "shared/d/__init__.py": "",
        "shared/d/e.py": "import shared.d.f.attribute\nimport shared.d.e\n",
        "shared/d/f.py": "from .. import a\n",
    })
    g = import_graph(root, ["shared"])
    assert g == {
        "shared": set(),
        "shared.a": {"shared.b"},
        "shared.b": {"shared.c"},
        "shared.c": {"shared.d.e"},
        "shared.d": set(),
        "shared.d.e": {"shared.d.f"},
        "shared.d.f": {"shared.a"},
    }
    assert cycles(g) == [["shared.a", "shared.b", "shared.c", "shared.d.e", "shared.d.f", "shared.a"]]


def test_cycles_are_reported_one_per_tangle_and_shortest_first() -> None:
    g = {"a": {"b"}, "b": {"a", "c"}, "c": {"a"}, "d": {"e"}, "e": {"d"}, "f": {"a"}, "g": set()}
    assert cycles(g) == [["a", "b", "a"], ["d", "e", "d"]]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_a_service_importing_another_service_is_named(tmp_path: Path) -> None:
    root = _tree(tmp_path, {
        "services/__init__.py": "",
        "services/sim/__init__.py": "",
        "services/sim/core.py": "import shared.x\nfrom services.sim import bricks\n",
        "services/sim/bricks.py": "from services.planner.core import plan\n",
        "services/planner/__init__.py": "",
        "services/planner/core.py": "import tools.y\n",
        "shared/__init__.py": "",
        "shared/x.py": "",
        "tools/__init__.py": "",
        "tools/y.py": "import services.sim.core\n",
    })
    g = import_graph(root, ["shared", "services", "tools"])
    assert cross_service_imports(g) == ["services.planner.core -> tools.y",
                                        "services.sim.bricks -> services.planner.core"]


# --- the project ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def project_graph() -> dict[str, set[str]]:
    g = import_graph(ROOT)
    assert len(g) > 50 and "services.sim.core" in g and "shared.messages" in g["services.sim.core"]
    return g


def test_no_import_cycles(project_graph: dict[str, set[str]]) -> None:
    found = cycles(project_graph)
    assert not found, "import cycles:\n" + "\n".join(" -> ".join(c) for c in found)


def test_no_service_imports_another_service(project_graph: dict[str, set[str]]) -> None:
    bad = cross_service_imports(project_graph)
    assert not bad, "services meet only on the bus, but:\n" + "\n".join(bad)
