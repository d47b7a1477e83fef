"""The import graph of dynarm/ and tools/ (installed as dynarm.tools), read from the source with
``ast``: every import, at module level or inside a function, is an edge. No module imports one
that imports it back, directly or through others; the core (dynarm/ outside tools) never
imports dynarm.tools; nothing imports the tools folder as a top-level ``tools`` package.

A module's import of its own parent package (``from dynarm.task import obs_dim`` in
dynarm/task/env.py) is not an edge: Python imports a package before any of its modules, so that
import never runs the package anew, and a package offering its modules' functions
(``dynarm.task.make_env``) is how a package is made.
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx  # (a dependency of torch)

ROOT = Path(__file__).resolve().parents[1]
# (folder, the package it installs as)
PACKAGES = ((ROOT / "dynarm", "dynarm"), (ROOT / "tools", "dynarm.tools"))


def modules(packages=PACKAGES) -> dict[str, Path]:
    """Module name -> source file of every module under the packages' folders."""
    out = {}
    for folder, package in packages:
        for path in sorted(folder.rglob("*.py")):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([package, *parts])] = path
    return out


def imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The modules of ``known`` (and any other name, as written) that module ``name`` imports."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from .x import y, from . import y
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module
            for a in node.names:  # a submodule, or a name the module defines
                found.add(f"{base}.{a.name}" if f"{base}.{a.name}" in known else base)
    return found


def graph(packages=PACKAGES) -> nx.DiGraph:
    mods = modules(packages)
    g = nx.DiGraph()
    g.add_nodes_from(mods)
    for name, path in mods.items():
        g.add_edges_from((name, m) for m in imports(name, path, set(mods))
                         if m in mods and m != name and not name.startswith(m + "."))
    return g


def cycles(g: nx.DiGraph) -> list[set[str]]:
    """The groups of modules that import each other (strongly connected components of two or more)."""
    return sorted((c for c in nx.strongly_connected_components(g) if len(c) > 1), key=sorted)


def test_the_graph_sees_every_kind_of_import(tmp_path):
    """Module-level, function-level, relative and ``from pkg import module`` imports are all edges,
    so a cycle through any of them is found."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg import b\n")
    (pkg / "b.py").write_text("def f():\n    from .sub import c\n")
    (pkg / "sub" / "c.py").write_text("from ..a import x\n")
    (pkg / "d.py").write_text("import pkg.sub.c\n")
    (pkg / "sub" / "e.py").write_text("from pkg.sub import c\nfrom pkg import sub\n")  # its own package: no edge
    g = graph(((pkg, "pkg"),))
    assert set(g.edges) == {("pkg.a", "pkg.b"), ("pkg.b", "pkg.sub.c"), ("pkg.sub.c", "pkg.a"), ("pkg.d", "pkg.sub.c"),
                            ("pkg.sub.e", "pkg.sub.c")}
    assert cycles(g) == [{"pkg.a", "pkg.b", "pkg.sub.c"}]


def test_every_module_is_seen():
    mods = modules()
    assert {"dynarm.evaluate", "dynarm.cli", "dynarm.task.env", "dynarm.tools.load", "dynarm.tools.suite_table"} <= set(mods)


def test_no_import_cycles():
    assert cycles(graph()) == []


def test_the_core_never_imports_the_tools():
    mods = modules()
    bad = [(name, m) for name, path in mods.items() if not name.startswith("dynarm.tools")
           for m in imports(name, path, set(mods)) if m == "dynarm.tools" or m.startswith("dynarm.tools.")]
    assert bad == []


def test_the_tools_are_imported_one_way():
    """As installed, ``dynarm.tools``: never as the repository folder's top-level ``tools``."""
    mods = modules()
    bad = [(name, m) for name, path in mods.items() for m in imports(name, path, set(mods))
           if m == "tools" or m.startswith("tools.")]
    assert bad == []
