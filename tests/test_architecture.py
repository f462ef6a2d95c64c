"""The import rules of docs/architecture.md, checked on the source."""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RULES = {"planner": {"gcs", "sim"}, "sim": {"gcs"}, "gcs": {"sim"}}


def imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(RULES))
def test_forbidden_imports(package):
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        hits = imported_packages(path) & RULES[package]
        if hits:
            bad.append(f"{path.relative_to(ROOT)} imports {sorted(hits)}")
    assert not bad, bad


def test_planner_has_no_io():
    for path in sorted((ROOT / "planner").rglob("*.py")):
        names = imported_packages(path)
        assert not names & {"socket", "asyncio", "pymavlink", "zenoh", "rerun"}, path


def _module_imports(package: str) -> dict[str, set[str]]:
    """Module -> the modules of ``package`` it imports, lazy (in-function) imports included."""
    graph = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        name = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        here = name if rel.name == "__init__" else name.rsplit(".", 1)[0]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here.rsplit(".", node.level - 1)[0] if node.level > 1 else here
                    mod = f"{base}.{node.module}" if node.module else base
                else:
                    mod = node.module or ""
                targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            deps |= {t for t in targets if t.split(".")[0] == package and t != name}
        graph[name] = deps
    return {m: {d for d in deps if d in graph} for m, deps in graph.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


@pytest.mark.parametrize("package", ["planner", "sim", "gcs"])
def test_no_import_cycles(package):
    """No two modules import each other, directly or round a loop, lazy imports included
    (a package's ``__init__`` re-exporting its modules is not a cycle)."""
    graph = _module_imports(package)
    graph = {m: {d for d in deps if d != package} for m, deps in graph.items()}
    assert _cycles(graph) == []


ROOMS = {
    # room: the other rooms of gcs it may import (docs/architecture.md, "Who may import whom")
    "gcs.mavlink": {"gcs.errors"},
    "gcs.record": {"gcs.errors"},
    "gcs.control": {"gcs.errors", "gcs.mavlink", "gcs.record"},
    "gcs.bus": {"gcs.errors", "gcs.mavlink", "gcs.record"},
    "gcs.flight": {"gcs.errors", "gcs.mavlink", "gcs.record", "gcs.control", "gcs.bus"},
    "gcs.measure": {"gcs.errors", "gcs.mavlink", "gcs.record", "gcs.control", "gcs.bus",
                    "gcs.flight"},
}
"""gcs's rooms, bottom up. Its top-level modules (``cli``, ``planner_entry``, ``errors``)
are the doors: only ``errors`` may be imported from a room."""


def _room(module: str) -> str:
    parts = module.split(".")
    return ".".join(parts[:2])


def test_gcs_is_in_rooms():
    """Every module of gcs is in a room, but the entry points and the exception base."""
    top = {p.stem for p in (ROOT / "gcs").glob("*.py")}
    assert top == {"__init__", "__main__", "cli", "planner_entry", "errors"}, sorted(top)
    rooms = {p.name for p in (ROOT / "gcs").iterdir() if (p / "__init__.py").exists()}
    assert rooms == {r.split(".")[1] for r in ROOMS}, sorted(rooms)


def test_gcs_rooms_import_downwards():
    bad = []
    for module, deps in _module_imports("gcs").items():
        room = _room(module)
        if room not in ROOMS:
            continue
        for dep in deps:
            other = _room(dep)
            if other not in (room, "gcs") and other not in ROOMS[room]:
                bad.append(f"{module} imports {dep}")
    assert not bad, bad


def test_room_rules_catch_an_upward_import():
    """The check itself: an import from the MAVLink side up into the control loop is one it
    names (so a rule that matches nothing cannot pass unnoticed)."""
    assert _room("gcs.control.loop") == "gcs.control"
    assert "gcs.control" not in ROOMS["gcs.mavlink"]
    assert "gcs.flight" not in ROOMS["gcs.control"] and "gcs.flight" not in ROOMS["gcs.bus"]


_ISSUE = re.compile(r"\bissues? #?\d+|\(#\d+\)", re.IGNORECASE)


def issue_numbers(text: str) -> list[str]:
    """The lines of ``text`` that name one of the project's issues by number."""
    return [line.strip() for line in text.splitlines() if _ISSUE.search(line)]


def test_issue_number_check_finds_them() -> None:
    assert issue_numbers("a\n# fixed in issue 17, item 3\nb") == ["# fixed in issue 17, item 3"]
    assert issue_numbers("see Issues 15 and 17") and issue_numbers("(#12)")
    assert issue_numbers("an issue with 3 vehicles; the issue's fix") == []


def test_no_issue_numbers_in_code_or_docs() -> None:
    """A reader of the repository has no issue tracker to look an issue number up in: code,
    help texts, docstrings and docs say the reason itself."""
    files = [*ROOT.glob("gcs/**/*.py"), *ROOT.glob("sim/**/*.py"), *ROOT.glob("planner/**/*.py"),
             *ROOT.glob("tests/*.py"), *ROOT.glob("docs/*.md"), ROOT / "README.md"]
    bad = [f"{p.relative_to(ROOT)}: {line}" for p in sorted(files) if p.name != Path(__file__).name
           for line in issue_numbers(p.read_text(encoding="utf-8"))]
    assert not bad, bad
