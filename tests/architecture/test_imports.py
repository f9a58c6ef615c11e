"""The import graph the architecture promises (docs/architecture.md), read from the source: every
``import`` statement that runs, at the top of a module or inside a function, counts. Imports under
``if TYPE_CHECKING:`` name a type for annotations only and never run; they are not counted."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("clikit", "formation_mc", "gcs", "geoframes", "mavwire", "vehicle_sim")
LEAVES = ("clikit", "geoframes", "mavwire")
"""Shared by both programs; they import no other package of the project."""


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str] | None = None) -> set[str]:
    """Every project module ``path`` imports. ``from a.b import c`` is module ``a.b.c`` when that is
    one of ``modules`` (a submodule), else ``a.b`` (a name defined there)."""
    tree = ast.parse(path.read_text("utf-8"), str(path))
    annotation_only = {
        id(n)
        for block in ast.walk(tree)
        if isinstance(block, ast.If) and _is_type_checking(block.test)
        for stmt in block.body
        for n in ast.walk(stmt)
    }
    out = set()
    for node in ast.walk(tree):
        if id(node) in annotation_only:
            continue
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                out.add(sub if modules is not None and sub in modules else node.module)
    return {m for m in out if m.split(".")[0] in PACKAGES}


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    return {name: {m for m in _imports(path, set(modules)) if m in modules} - {name} for name, path in modules.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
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
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _package_of(module: str) -> str:
    return module.split(".")[0]


def test_no_module_imports_itself_back_through_others():
    assert _cycles(_graph()) == []


def test_gcs_and_vehicle_sim_never_import_each_other_and_nothing_imports_the_monte_carlo_engine():
    bad = []
    for module, deps in _graph().items():
        for dep in deps:
            a, b = _package_of(module), _package_of(dep)
            if {a, b} == {"gcs", "vehicle_sim"} or (b == "formation_mc" and a != "formation_mc"):
                bad.append(f"{module} -> {dep}")
    assert bad == []


def test_the_shared_leaves_import_no_other_package():
    bad = [
        f"{m} -> {d}"
        for m, deps in _graph().items()
        for d in deps
        if _package_of(m) in LEAVES and _package_of(d) not in LEAVES
    ]
    assert bad == []


def test_the_reader_sees_imports_inside_functions_too(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from gcs.flight import FlightRunner\n    import vehicle_sim.node\n")
    assert _imports(probe, {"gcs.flight", "vehicle_sim.node"}) == {"gcs.flight", "vehicle_sim.node"}


def test_the_reader_leaves_out_imports_for_annotations_only(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(
        "from typing import TYPE_CHECKING\nimport typing\nif TYPE_CHECKING:\n    from gcs.flight import X\n"
        "if typing.TYPE_CHECKING:\n    import vehicle_sim.node\nelse:\n    import gcs.session\n"
    )
    assert _imports(probe, {"gcs.flight", "vehicle_sim.node", "gcs.session"}) == {"gcs.session"}
