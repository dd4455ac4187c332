"""The rooms of the house and who may import whom, checked on every import the code has:
at module level, inside functions and under ``TYPE_CHECKING`` alike.

| room | may import |
| --- | --- |
| ``shared/`` | nothing of the project above it |
| ``agents/`` | ``shared`` |
| ``sim/`` | ``shared``, ``agents`` |
| ``services/`` | ``shared`` |
| ``evaluation/`` | all of the above |
| ``swarmvlm/`` | all of the above (the one place that wires everything) |

And no two files import each other, directly or round a longer loop.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ("shared", "agents", "sim", "services", "evaluation", "swarmvlm")
MAY_IMPORT: dict[str, set[str]] = {
    "shared": {"shared"},
    "agents": {"shared", "agents"},
    "sim": {"shared", "agents", "sim"},
    "services": {"shared", "services"},
    "evaluation": {"shared", "agents", "sim", "services", "evaluation"},
    "swarmvlm": set(ROOMS),
}


def _module_of(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _files() -> Iterator[Path]:
    for room in ROOMS:
        yield from sorted((ROOT / room).rglob("*.py"))


def _is_module(name: str) -> bool:
    base = ROOT.joinpath(*name.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def imported_modules(path: Path) -> set[str]:
    """Every project module ``path`` imports: ``from a.b import c`` is ``a.b.c`` when that is
    a module of its own, else ``a.b``; relative imports are resolved."""
    tree = ast.parse(path.read_text())
    here = _module_of(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] in ROOMS}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                module = ".".join([*base, *([node.module] if node.module else [])])
            else:
                module = node.module or ""
            if module.split(".")[0] not in ROOMS:
                continue
            for alias in node.names:
                sub = f"{module}.{alias.name}"
                found.add(sub if _is_module(sub) else module)
    return found


GRAPH: dict[str, set[str]] = {_module_of(p): imported_modules(p) for p in _files()}


@pytest.mark.parametrize("room", ROOMS)
def test_each_room_imports_only_the_rooms_below_it(room: str) -> None:
    bad = {
        module: sorted(m for m in used if m.split(".")[0] not in MAY_IMPORT[room])
        for module, used in GRAPH.items()
        if module.split(".")[0] == room
    }
    bad = {m: used for m, used in bad.items() if used}
    assert not bad, bad


def test_the_simulator_and_the_service_know_nothing_of_each_other() -> None:
    for module, used in GRAPH.items():
        room = module.split(".")[0]
        other = {"sim": "services", "services": "sim"}.get(room)
        if other:
            assert not {m for m in used if m.split(".")[0] == other}, (module, used)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), and self-loops."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0

    def visit(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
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
            if len(comp) > 1 or v in graph.get(v, ()):
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_file_import_cycles() -> None:
    assert _cycles(GRAPH) == []


def test_the_cycle_check_finds_a_cycle() -> None:
    """The check itself: a loop of three and a pair are found, a chain is not."""
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"e"}, "e": {"d"}, "f": {"a"}}
    assert sorted(_cycles(graph)) == [["a", "b", "c"], ["d", "e"]]


def test_the_import_parser_sees_imports_inside_functions() -> None:
    """An import hidden in a function counts like one at the top of the file."""
    used = imported_modules(ROOT / "swarmvlm" / "cli" / "runs.py")
    assert "sim.runner" in used and "sim.nodes.launcher" in used
