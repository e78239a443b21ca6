"""The layout shows the architecture: imports run one way between packages, and no package has an import cycle.

Cross-package rules are SPEC section 1. Inside a package, the module import graph (every ``import`` and
``from ... import`` of every ``.py``, at module level, inside functions and under ``TYPE_CHECKING`` alike) must
have no cycle.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "mpc_bridge": {"linear_mpc", "learned_mpc", "studies"},
    "linear_mpc": {"learned_mpc", "studies"},
    "learned_mpc": {"linear_mpc", "studies"},
    "studies": set(),
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_imports_run_one_way(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"{package} has no modules"
    bad = {str(f.relative_to(ROOT)): sorted(_imports(f) & FORBIDDEN[package]) for f in files}
    bad = {k: v for k, v in bad.items() if v}
    assert not bad, f"{package} imports what it must not: {bad}"


def test_forbidden_import_is_detected(tmp_path):
    # The checker itself must be able to fail.
    f = tmp_path / "m.py"
    f.write_text("from linear_mpc import LinearMPC\nimport studies.cli\n")
    assert _imports(f) == {"linear_mpc", "studies"}


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def import_graph(root: Path, package: str) -> dict[str, set[str]]:
    """Module -> the modules of ``package`` it imports (absolute and relative imports, anywhere in the file)."""
    files = sorted((root / package).rglob("*.py"))
    modules = {_module_name(f, root): f for f in files}
    graph: dict[str, set[str]] = {m: set() for m in modules}

    def resolve(name: str) -> str | None:
        while name and name not in modules:  # a name inside a module: the module that defines it
            name = name.rpartition(".")[0]
        return name or None

    for mod, f in modules.items():
        is_pkg = f.name == "__init__.py"
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod if is_pkg else mod.rpartition(".")[0]
                    for _ in range(node.level - 1):
                        base = base.rpartition(".")[0]
                    stem = f"{base}.{node.module}" if node.module else base
                else:
                    stem = node.module or ""
                targets = [f"{stem}.{a.name}" for a in node.names]  # a submodule, or a name in ``stem``
            for t in targets:
                if t.split(".")[0] != package:
                    continue
                target = resolve(t)
                if target is not None and target != mod:
                    graph[mod].add(target)
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each as one cycle path."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    sccs: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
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
                sccs.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [_cycle_path(graph, comp) for comp in sccs]


def _cycle_path(graph: dict[str, set[str]], comp: list[str]) -> list[str]:
    """One cycle through the first module of a component: a -> b -> ... -> a (breadth-first, shortest)."""
    start, members = comp[0], set(comp)
    parents = {start: None}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & members):
                if w == start:
                    path = [v]
                    while parents[path[-1]] is not None:
                        path.append(parents[path[-1]])
                    return [*reversed(path), start]
                if w not in parents:
                    parents[w] = v
                    nxt.append(w)
        frontier = nxt
    return comp  # pragma: no cover - a component always has a cycle


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_import_cycle_inside_a_package(package):
    cycles = find_cycles(import_graph(ROOT, package))
    assert not cycles, f"{package} has import cycle(s): " + "; ".join(" -> ".join(c) for c in cycles)


def test_cycle_checker_finds_cycles(tmp_path):
    # The cycle checker must be able to fail: a function-level import closing a cycle, a relative import,
    # and a TYPE_CHECKING import all count; a chain without a way back does not.
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.b import thing\n")
    (pkg / "b.py").write_text("def f():\n    from . import a\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..d import x\n")
    (pkg / "d.py").write_text("import pkg.sub.c\n")
    (pkg / "e.py").write_text("import pkg.a\nimport os\n")
    graph = import_graph(tmp_path, "pkg")
    assert graph["pkg.a"] == {"pkg.b"} and graph["pkg.b"] == {"pkg.a"} and graph["pkg.e"] == {"pkg.a"}
    cycles = find_cycles(graph)
    assert sorted(map(tuple, cycles)) == [("pkg.a", "pkg.b", "pkg.a"), ("pkg.d", "pkg.sub.c", "pkg.d")]
