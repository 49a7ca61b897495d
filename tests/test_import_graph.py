"""Imports among the library's modules run one way: the graph of every ``import`` statement
between fgr2r modules has no cycle. Imports inside functions count (a lazy import hides a
cycle, it does not remove it); imports under ``if TYPE_CHECKING:`` do not (annotations only,
never executed)."""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx

import fgr2r

PACKAGE = Path(fgr2r.__file__).parent


def module_name(path: Path) -> str:
    parts = ("fgr2r",) + path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(tree: ast.AST, known: set[str]) -> set[str]:
    """The fgr2r modules a module's import statements name (``from a.b import c`` names
    ``a.b``, and ``a.b.c`` when c is a module), skipping ``if TYPE_CHECKING:`` blocks."""
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and getattr(node.test, "id", getattr(node.test, "attr", None)) == "TYPE_CHECKING":
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found & known


def import_graph() -> nx.DiGraph:
    files = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = nx.DiGraph()
    graph.add_nodes_from(files)
    for name, path in files.items():
        for target in imported_modules(ast.parse(path.read_text()), set(files)):
            # a package's __init__ re-exporting its own modules is not a cycle with them
            if target != name and not target.startswith(name + "."):
                graph.add_edge(name, target)
    return graph


def test_the_checker_sees_a_lazy_cycle_and_skips_type_checking_imports():
    known = {"fgr2r.a", "fgr2r.b"}
    lazy = ast.parse("def f():\n    from fgr2r.b import g\n")
    typing_only = ast.parse("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from fgr2r.b import g\n")
    assert imported_modules(lazy, known) == {"fgr2r.b"}
    assert imported_modules(typing_only, known) == set()


def test_the_library_has_the_modules_it_is_checked_on():
    graph = import_graph()
    assert {"fgr2r.text.chunker", "fgr2r.text.parsers", "fgr2r.train.trainer", "fgr2r.train.recipes"} <= set(graph)
    assert graph.has_edge("fgr2r.text.chunker", "fgr2r.text.parsers")  # the checker reads real edges


def test_imports_among_library_modules_have_no_cycle():
    cycles = sorted(nx.simple_cycles(import_graph()), key=len)
    assert cycles == [], "import cycles: " + "; ".join(" -> ".join(c + c[:1]) for c in cycles[:5])


def package_of(module: str) -> str:
    """``fgr2r.data.graph`` -> ``fgr2r.data``; a top-level module is its own package."""
    return ".".join(module.split(".")[:2])


def package_cycles(graph: nx.DiGraph) -> set[frozenset[str]]:
    """Pairs of packages that import each other, through any of their modules."""
    edges = {(package_of(a), package_of(b)) for a, b in graph.edges() if package_of(a) != package_of(b)}
    return {frozenset(e) for e in edges if e[::-1] in edges}


def test_the_package_checker_sees_two_packages_that_import_each_other():
    graph = nx.DiGraph([("fgr2r.a.x", "fgr2r.b.y"), ("fgr2r.b.z", "fgr2r.a.w"), ("fgr2r.a.x", "fgr2r.c.v")])
    assert package_cycles(graph) == {frozenset({"fgr2r.a", "fgr2r.b"})}


def test_no_two_packages_import_each_other():
    assert package_cycles(import_graph()) == set()


def test_neither_the_run_layer_nor_evaluation_imports_training():
    above = [(a, b) for a, b in import_graph().edges()
             if package_of(a) in ("fgr2r.run", "fgr2r.eval") and package_of(b) == "fgr2r.train"]
    assert above == []
