"""The import graph of the packages: no cycles, and dependencies pointing one way
(``tools -> plant, firmware_sim -> dbc``; plant and firmware_sim blind to each other).

Every ``import`` counts, at module level and inside functions: a cycle hidden in a function body
is still a cycle. A submodule's import of its own package's ``__init__`` is not an edge.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dbc", "plant", "firmware_sim", "tools")
# what each package may import besides itself
ALLOWED = {
    "dbc": set(),
    "plant": {"dbc"},
    "firmware_sim": {"dbc"},
    "tools": {"dbc", "plant", "firmware_sim"},
}


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            rel = f.relative_to(ROOT).with_suffix("")
            out[".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)] = f
    return out


def import_graph() -> dict[str, set[str]]:
    """Module -> the project's modules it imports."""
    mods = _modules()

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, f in mods.items():
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                subs = [f"{node.module}.{a.name}" for a in node.names]
                targets = [t if t in mods else node.module for t in subs]
            else:
                continue
            for t in targets:
                r = resolve(t)
                if r and r != m and not m.startswith(r + "."):
                    graph[m].add(r)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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


def test_the_checker_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
    graph = import_graph()
    assert len(graph) > 100 and "tools.hil.run" in graph["tools.bench.hil"]
    assert cycles(graph) == []


def test_dependencies_point_one_way():
    wrong = [
        (m, t)
        for m, targets in import_graph().items()
        for t in targets
        if t.split(".")[0] != m.split(".")[0] and t.split(".")[0] not in ALLOWED[m.split(".")[0]]
    ]
    assert wrong == []


def test_commands_import_libraries_only():
    """A command module (``tools/commands/``) imports engines, never another command; no
    engine imports a command. What two commands share lives in the engine package it belongs to."""
    graph = import_graph()
    commands = {m for m in graph if m.startswith("tools.commands.")}
    assert len(commands) >= 20
    between = sorted((m, t) for m in commands for t in graph[m] if t in commands)
    assert between == []
    upward = sorted((m, t) for m in graph if m not in commands for t in graph[m] if t in commands)
    assert upward == []


def test_every_cli_command_is_a_command_module():
    from tools.cli import COMMANDS

    def targets(table):
        for t in table.values():
            yield from targets(t) if isinstance(t, dict) else [t]

    modules = [t.split(":", 1)[0] for t in targets(COMMANDS)]
    assert len(modules) >= 25
    assert [m for m in modules if not m.startswith("tools.commands.")] == []
    graph = import_graph()
    assert all(m in graph for m in modules)
