"""The import graph of dembox: no circle among its modules.

Read from the sources (nothing is imported): every `import dembox...` and `from .x import y`
of a module, at its top level (in if / try / with blocks and class bodies too, which run on
import), not inside functions (imported when called).  Importing dembox.a.b runs dembox.a's
__init__ first, so the edge goes to every package on the way that is not the importer's own.
"""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "dembox"


def _modules() -> dict:
    """{dotted name: (path, is a package)} of every module of dembox."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        package = parts[-1] == "__init__"
        if package:
            parts = parts[:-1]
        out[".".join(parts)] = (path, package)
    return out


def _import_statements(body, functions: bool):
    for node in body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)) and not functions:
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.stmt) or isinstance(child, ast.excepthandler):
                yield from _import_statements([child], functions)


def import_graph(functions: bool = False) -> dict:
    """{module: set of dembox modules it imports}; functions=True: imports inside functions too."""
    mods = _modules()
    graph = {}
    for name, (path, package) in mods.items():
        here = name if package else name.rpartition(".")[0]
        targets = set()
        for node in _import_statements(ast.parse(path.read_text(encoding="utf-8")).body, functions):
            if isinstance(node, ast.Import):
                targets.update(a.name for a in node.names)
                continue
            if node.level:
                base = here.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            targets.add(target)
            targets.update(f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in mods)
        edges = set()
        for t in targets:
            parts = t.split(".")
            for k in range(1, len(parts) + 1):
                step = ".".join(parts[:k])
                if step in mods and not (name == step or name.startswith(step + ".")):
                    edges.add(step)
        graph[name] = edges
    return graph


def cycles(graph: dict) -> list:
    """The strongly connected components with more than one module (or a self-import)."""
    index: dict = {}
    low: dict = {}
    stack: list = []
    on_stack: set = set()
    found = []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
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
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_graph_sees_the_imports():
    g = import_graph()
    assert "dembox.scenario.schema" in g["dembox.scenario"]            # from .schema import ...
    assert "dembox.engine.simulation" in g["dembox.run"]                # from .engine.simulation import
    assert "dembox.engine" in g["dembox.run"]                           # (its package first)
    assert "dembox.fill_kernels" not in g["dembox.fills"]               # only inside a function
    assert "dembox.fill_kernels" in import_graph(functions=True)["dembox.fills"]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_circle_at_the_top_level():
    assert cycles(import_graph()) == []


def test_no_import_circle_even_through_imports_inside_functions():
    """Not required by Python (a function's import runs late), but each one was a sign of a
    piece in the wrong module (calibration.block <-> kinematics: compact_toml)."""
    assert cycles(import_graph(functions=True)) == []
