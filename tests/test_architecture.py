"""The house's layers: every import of the package points down, and there is no cycle.

Read with ``ast`` from the source (function-level imports included), so that an upward
import hidden inside a function fails here as well. ``docs/architecture.md`` draws it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "wdn_control"

# floor of each room, bottom up; a module may import its own room and floors below
FLOORS = {
    "__init__": 0, "errors": 0,
    "epanet": 1, "fileio": 1,
    "model": 2,
    "formats": 3,
    "simulation": 4,
    "scenarios": 5, "optimize": 5,
    "onboard": 6,
    "records": 7,
    "export": 8,
    "report": 9,
    "ops": 10,
    "cli": 11,
    "__main__": 12,
}
# the core never imports the presentation and scheduling libraries
PRESENTATION = {"typer", "rich", "apscheduler"}
PRESENTATION_ALLOWED = {"cli", "ops"}  # ops/service schedules with APScheduler


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        rel = p.relative_to(PKG.parent).with_suffix("")
        name = ".".join(rel.parts)
        out[name.removesuffix(".__init__")] = p
    return out


def _imports(path: Path, module: str) -> list[tuple[str, int]]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    pkg = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            found.append((base, node.lineno))
            # "from wdn_control import epanet" names a module
            found += [(f"{base}.{a.name}", node.lineno) for a in node.names]
    return found


MODULES = _modules()


def _internal(name: str) -> str | None:
    """The package module an import names, or None if it is not ours."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def test_every_room_has_a_floor():
    rooms = {_room(m) for m in MODULES if m != "wdn_control"}
    assert rooms <= set(FLOORS), rooms - set(FLOORS)


def test_imports_point_down():
    bad = []
    for mod, path in MODULES.items():
        here = _room(mod) if mod != "wdn_control" else "__init__"
        for name, line in _imports(path, mod):
            target = _internal(name)
            if target is None or target == "wdn_control" and not name.startswith("wdn_control."):
                if name.split(".")[0] in PRESENTATION and here not in PRESENTATION_ALLOWED:
                    bad.append(f"{path.relative_to(PKG.parent)}:{line}: {here} imports {name}")
                continue
            there = _room(target) if target != "wdn_control" else "__init__"
            if there == here:
                continue
            if FLOORS[there] >= FLOORS[here]:
                bad.append(f"{path.relative_to(PKG.parent)}:{line}: {here} (floor {FLOORS[here]}) "
                           f"imports {target} ({there}, floor {FLOORS[there]})")
    assert not bad, "imports that do not point down:\n" + "\n".join(bad)


def test_no_cycle_between_modules():
    graph = {m: {t for n, _ in _imports(p, m) if (t := _internal(n)) and t != m and t != "wdn_control"}
             for m, p in MODULES.items()}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                pytest.fail("import cycle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_the_product_cites_no_file_outside_the_repository():
    hits = [f"{p.relative_to(PKG.parent)}" for p in PKG.rglob("*.py")
            if "DESIGN §" in p.read_text(encoding="utf-8")]
    assert not hits, hits
