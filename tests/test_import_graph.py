"""The package's import graph (issue 25 item 6): no cycles between its top units (modules
and subpackages), counting imports inside functions too, and ``synth`` imported only by the
``synth`` command."""

from __future__ import annotations

import ast
from pathlib import Path

import dsph_post

ROOT = Path(dsph_post.__file__).parent


def _unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _edges() -> dict[tuple[str, str], list[str]]:
    """(importer unit, imported unit) -> the files that import it (TYPE_CHECKING aside)."""
    edges: dict[tuple[str, str], list[str]] = {}
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT.parent).with_suffix("")
        module = ".".join(rel.parts)
        package = module[: -len(".__init__")] if module.endswith(".__init__") else module
        if not module.endswith(".__init__"):
            package = module.rsplit(".", 1)[0]
        tree = ast.parse(path.read_text())
        typing_only = {
            id(x)
            for n in tree.body
            if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test)
            for x in ast.walk(n)
        }
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                targets = [target] if node.module else [f"{target}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            for t in targets:
                a, b = _unit(module), _unit(t)
                if t.startswith("dsph_post") and a != b and b != "__init__":
                    edges.setdefault((a, b), []).append(str(rel))
    return edges


def test_the_graph_has_edges():  # the parse sees the package (a control for the next tests)
    edges = _edges()
    assert ("stages", "sph") in edges and ("batch", "stages") in edges and len(edges) > 40


def test_no_import_cycle_between_the_package_units():
    edges = _edges()
    graph: dict[str, set[str]] = {}
    for a, b in edges:
        graph.setdefault(a, set()).add(b)

    def reaches(start: str, goal: str) -> bool:
        seen, todo = set(), [start]
        while todo:
            v = todo.pop()
            if v == goal:
                return True
            if v not in seen:
                seen.add(v)
                todo.extend(graph.get(v, ()))
        return False

    cycles = sorted((a, b, edges[a, b][0]) for a, b in edges if reaches(b, a))
    assert not cycles, f"import cycles (importer, imported, file): {cycles}"


def test_synth_is_imported_only_by_its_command():
    users = {a for (a, b) in _edges() if b == "synth"}
    assert users <= {"cli"}, users
