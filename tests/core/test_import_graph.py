"""The package has no import cycles and no upward import, counting imports inside functions.

The graph is read from the source with ``ast`` (nothing is imported): every ``import`` and
``from ... import`` of a ``focus_drake`` module anywhere in a file - at module level, inside a
function, a method or an ``if`` - is an edge from that module to the imported one, and so is a
call ``import_module("focus_drake.x")`` / ``importlib.import_module(...)`` / ``__import__(...)``
whose module name is a string literal. Importing ``focus_drake.a.b`` also runs
``focus_drake/a/__init__.py``, so it is an edge to the package ``focus_drake.a`` as well (unless
the importer lives inside that package). A cycle is printed as ``a:LINE -> b:LINE -> ... -> a``
with the line of each import.

The layers, lowest first (``LAYERS``; a module imports only its own layer and those below)::

    cores     the generic layers: errors, paths, checks, data, domains (the Domain base and the
              domain table, the scenario registry), learning, planning, systems, voxels, viz
              and the replays' drawing
    domains   one package per domain: rope, water
    runs      the experiment machinery: collect, validation, online, sweeps, stats
    commands  the command line: cli, commands (the verbs and the checks of their arguments)

(The domain table names the domains' pieces as ``"module:attribute"`` strings imported on first
use, not literals of an import: a core reaches a domain only through it.)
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


def _literal_import(node: ast.Call) -> bool:
    """``import_module("focus_drake...")``, ``importlib.import_module(...)`` or ``__import__(...)``
    with a string literal naming a focus_drake module."""
    func = node.func
    name = func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else None
    return (name in ("import_module", "__import__") and bool(node.args)
            and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
            and node.args[0].value.split(".")[0] == "focus_drake")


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
            if isinstance(node, ast.Call) and _literal_import(node):
                targets = [_resolve(node.args[0].value, modules)]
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


def test_the_graph_sees_literal_import_module_calls(tmp_path):
    pkg = tmp_path / "focus_drake"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("import importlib\ndef f():\n    return importlib.import_module('focus_drake.b')\n")
    (pkg / "b.py").write_text("def g():\n    from importlib import import_module\n"
                              "    import_module('focus_drake.c')\n    __import__('focus_drake.a')\n"
                              "    import_module(name)  # not a literal: not an edge\n")
    (pkg / "c.py").write_text("")
    graph = import_graph(pkg)
    assert graph["focus_drake.a"] == {"focus_drake.b": 3}
    assert graph["focus_drake.b"] == {"focus_drake.c": 3, "focus_drake.a": 4}
    assert [set(c) for c in find_cycles(graph)] == [{"focus_drake.a", "focus_drake.b"}]


# The layers, lowest first: (layer, the module prefixes in it). The longest matching prefix
# places a module; every module of the package must be placed.
LAYERS = [
    ("cores", ["focus_drake", "focus_drake.errors", "focus_drake.paths", "focus_drake.yaml_config",
               "focus_drake.threads", "focus_drake.interrupts", "focus_drake.locks",
               "focus_drake.numba_compile", "focus_drake.checks", "focus_drake.data",
               "focus_drake.env", "focus_drake.domains",
               "focus_drake.learning", "focus_drake.planning", "focus_drake.systems",
               "focus_drake.voxels", "focus_drake.voxel_kernels", "focus_drake.scene_geometry",
               "focus_drake.viz", "focus_drake.replay_style"]),
    ("domains", ["focus_drake.rope", "focus_drake.water"]),
    ("runs", ["focus_drake.runs"]),
    ("commands", ["focus_drake.commands", "focus_drake.cli", "focus_drake.__main__"]),
]


def layer_of(module: str) -> int | None:
    best, found = -1, None
    for rank, (_name, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best:
                if p == "focus_drake" and module != p:
                    continue  # the root package itself only, not everything under it
                best, found = len(p), rank
    return found


def upward_imports(graph) -> list[str]:
    """``importer:LINE (layer) -> imported (higher layer)`` for every import of a higher layer."""
    out = []
    for mod, targets in sorted(graph.items()):
        for target, line in sorted(targets.items()):
            if layer_of(target) > layer_of(mod):
                out.append(f"{mod}:{line} ({LAYERS[layer_of(mod)][0]}) -> {target} "
                           f"({LAYERS[layer_of(target)][0]})")
    return out


def test_every_module_has_a_layer():
    unplaced = [m for m in import_graph() if layer_of(m) is None]
    assert not unplaced, f"modules in no layer of LAYERS: {unplaced}"


def test_no_upward_imports():
    """cores < domains < runs < commands: a lower layer never imports a higher one."""
    graph = import_graph()
    upward = upward_imports(graph)
    assert not upward, "upward imports (module:line):\n" + "\n".join(upward)


def test_no_import_cycles():
    graph = import_graph()
    assert len(graph) > 50  # the whole package was read
    cycles = find_cycles(graph)
    assert not cycles, "import cycles (module:line of the import):\n" + "\n".join(
        describe(c, graph) for c in cycles)
