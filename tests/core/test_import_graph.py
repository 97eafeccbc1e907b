"""The package has no import cycles, counting imports inside functions.

The graph is read from the source with ``ast`` (nothing is imported): every ``import`` and
``from ... import`` of a ``focus_drake`` module anywhere in a file - at module level, inside a
function, a method or an ``if`` - is an edge from that module to the imported one. Importing
``focus_drake.a.b`` also runs ``focus_drake/a/__init__.py``, so it is an edge to the package
``focus_drake.a`` as well (unless the importer lives inside that package). A cycle is printed as
``a:LINE -> b:LINE -> ... -> a`` with the line of each import.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parents[2] / "focus_drake"


def module_files(root: Path = PACKAGE_ROOT) -> dict[str, Path]:
    """``{"focus_drake.x.y": path}`` for every .py file of the package (packages by __init__)."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _resolve(name: str, modules) -> str | None:
    """The module that ``import name`` loads last: the longest prefix that is a module."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def _packages_of(module: str, modules) -> list[str]:
    parts = module.split(".")
    return [p for p in (".".join(parts[:i]) for i in range(1, len(parts))) if p in modules]


def import_graph(root: Path = PACKAGE_ROOT) -> dict[str, dict[str, int]]:
    """``{importer: {imported: first line}}`` over all focus_drake modules."""
    modules = module_files(root)
    graph: dict[str, dict[str, int]] = {m: {} for m in modules}
    for mod, path in modules.items():
        is_package = path.name == "__init__.py"
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            targets = []
            if isinstance(node, ast.Import):
                targets = [_resolve(a.name, modules) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".") if is_package else mod.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                for a in node.names:  # "from pkg import submodule" imports the submodule
                    full = f"{source}.{a.name}"
                    targets.append(full if full in modules else _resolve(source, modules))
            for target in targets:
                if target is None or target == mod:
                    continue
                own = set(_packages_of(mod, modules)) | ({mod} if is_package else set())
                for t in [*_packages_of(target, modules), target]:
                    if t != mod and t not in own:
                        graph[mod].setdefault(t, node.lineno)
    return graph


def find_cycles(graph) -> list[list[str]]:
    """One cycle (a list of modules, first == last) per strongly connected component."""
    index, low, stack, on_stack, components = {}, {}, [], set(), []
    counter = [0]

    def visit(v):  # Tarjan; the graph is small enough for recursion
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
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
            if len(comp) > 1:
                components.append(set(comp))

    for v in graph:
        if v not in index:
            visit(v)
    cycles = []
    for comp in components:  # a shortest path back to the start inside the component
        start = min(comp)
        parents, frontier = {start: None}, [start]
        found = None
        while frontier and found is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v]):
                    if w == start:
                        found = v
                        break
                    if w in comp and w not in parents:
                        parents[w] = v
                        nxt.append(w)
                if found is not None:
                    break
            frontier = nxt
        path = [start]
        v = found
        while v is not None and v != start:
            path.append(v)
            v = parents[v]
        cycles.append([start, *reversed(path[1:]), start])
    return cycles


def describe(cycle, graph) -> str:
    return " -> ".join(f"{a}:{graph[a][b]}" for a, b in zip(cycle, cycle[1:])) + f" -> {cycle[-1]}"


def test_the_graph_sees_function_level_and_relative_imports(tmp_path):
    pkg = tmp_path / "focus_drake"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from focus_drake.sub import b\n")
    (pkg / "sub" / "b.py").write_text("import numpy\nif True:\n    from .. import a\n")
    graph = import_graph(pkg)
    assert graph["focus_drake.a"] == {"focus_drake.sub": 2, "focus_drake.sub.b": 2}
    assert graph["focus_drake.sub.b"] == {"focus_drake.a": 3}
    cycles = find_cycles(graph)
    assert len(cycles) == 1 and set(cycles[0]) == {"focus_drake.a", "focus_drake.sub.b"}
    assert "focus_drake.a:2 -> focus_drake.sub.b:3 -> focus_drake.a" == describe(cycles[0], graph)


def test_no_import_cycles():
    graph = import_graph()
    assert len(graph) > 50  # the whole package was read
    cycles = find_cycles(graph)
    assert not cycles, "import cycles (module:line of the import):\n" + "\n".join(
        describe(c, graph) for c in cycles)
