"""The package layout stays readable: no import circles between costar_data modules, and
``rl/`` keeps its parts in subpackages (issue 13)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "costar_data"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_graph() -> dict[str, set[str]]:
    """Module → the costar_data modules it imports anywhere in its body (function level too).

    ``from pkg import name`` counts as importing ``pkg.name`` when that is a module and as
    importing ``pkg`` (its ``__init__``) otherwise.
    """
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {name: set() for name in files}
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                submodules = [f"{base}.{alias.name}" for alias in node.names]
                targets = [m for m in submodules if m in files]
                if len(targets) < len(submodules):
                    targets.append(base)
            else:
                continue
            graph[name].update(t for t in targets if t in files and t != name)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for other in graph[node]:
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while (top := stack.pop()) != node:
                component.append(top)
            component.append(node)
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_no_import_circles_between_modules() -> None:
    graph = _import_graph()
    # the graph sees function-level imports: collect() imports the Ray backend when asked for it
    assert "costar_data.collect.ray_backend" in graph["costar_data.collect.collector"]
    assert "costar_data.collect.worker" in graph["costar_data.collect.ray_backend"]
    assert _cycles(graph) == []


def test_cycle_finder_finds_a_circle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]


def test_rl_keeps_its_parts_in_subpackages() -> None:
    rl = PACKAGE / "rl"
    modules = sorted(p.name for p in rl.glob("*.py"))
    assert len(modules) <= 12, modules
    for package in ("algos", "rollout", "run", "evaluation"):
        init = rl / package / "__init__.py"
        assert ast.get_docstring(ast.parse(init.read_text())), f"{init} says what it is for"
