"""The house: usdbtf's modules depend on one another in one direction."""

from __future__ import annotations

import ast
from pathlib import Path

import usdbtf

PACKAGE = Path(usdbtf.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """module -> the usdbtf modules it imports, at any depth of its code (imports inside functions
    count: they still tie the modules together). `from . import x` of a submodule x is an edge to x,
    not to the package."""
    paths = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {name: set() for name in paths}
    for name, path in paths.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                graph[name] |= {a.name for a in node.names if a.name in paths}
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[:len(package.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                submodules = {f"{target}.{a.name}" for a in node.names} & set(paths)
                names = [a for a in node.names if f"{target}.{a.name}" not in paths]
                graph[name] |= submodules | ({target} if names and target in paths else set())
        graph[name].discard(name)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_module_imports_one_that_imports_it_back():
    """Orchestration has one direction of dependency: the package's API imports the pipeline, the
    scene form the tile bake, the USD boundary the records; never the way back."""
    assert cycles(import_graph()) == []


def test_no_module_imports_the_package_root():
    """usdbtf/__init__.py is the public API and imports most of the package: a module that took
    anything from it (its version, say) would close a circle through it."""
    graph = import_graph()
    assert [m for m, deps in graph.items() if "usdbtf" in deps] == []


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
