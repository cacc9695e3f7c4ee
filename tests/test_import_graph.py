"""The package's import structure (analysis/import_graph.py): layers respected, no cycles, the LAMMPS
Python module imported only by lammps_triax/lammps/, modules of a readable size."""
import ast
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 600
#: the standalone YADE job script (runs inside YADE's own Python, one file on purpose)
LONG_OK = {"lammps_triax.yade.yade_triax"}


@pytest.fixture(scope="module")
def graph():
    spec = importlib.util.spec_from_file_location("_import_graph", ROOT / "analysis" / "import_graph.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def edges(graph):
    return graph.import_edges()


def test_no_back_edge(graph, edges):
    back = graph.back_edges(edges)
    layers = " < ".join(f"{n} ({', '.join(m)})" for n, m in graph.LAYERS)
    assert not back, (f"{len(back)} import(s) from a lower layer into a higher one (layers {layers}):\n"
                      + "\n".join(f"  {a} -> {b}" for a, b in back))


def test_no_module_cycle(graph, edges):
    comps = graph.cycles(edges)
    assert not comps, f"{len(comps)} import cycle(s) between modules:\n" + "\n".join("  " + " <-> ".join(c)
                                                                                       for c in comps)


def test_no_subpackage_cycle(graph, edges):
    comps = graph.package_cycles(edges)
    assert not comps, f"{len(comps)} import cycle(s) between sub-packages:\n" + "\n".join("  " + " <-> ".join(c)
                                                                                           for c in comps)


def _imports_lammps(node) -> bool:
    if isinstance(node, ast.Import):
        return any(a.name == "lammps" or a.name.startswith("lammps.") for a in node.names)
    if isinstance(node, ast.ImportFrom):
        return node.level == 0 and node.module is not None and (node.module == "lammps"
                                                                 or node.module.startswith("lammps."))
    return False


def test_lammps_imported_only_in_the_lammps_layer(graph):
    offenders = []
    for path in sorted(graph.PACKAGE.rglob("*.py")):
        rel = path.relative_to(graph.PACKAGE.parent)
        if rel.parts[:2] == ("lammps_triax", "lammps"):
            continue
        tree = ast.parse(path.read_text(), str(path))
        offenders += [f"  {rel}:{n.lineno}" for n in ast.walk(tree) if _imports_lammps(n)]
    assert not offenders, ("'import lammps' / 'from lammps import' outside lammps_triax/lammps/ "
                           "(use lammps_triax.lammps.mpi.lammps_module()):\n" + "\n".join(offenders))


def test_the_check_sees_lammps_imports(graph):
    """The check above finds the one real import (lammps/mpi.py), so it is not vacuous."""
    tree = ast.parse((graph.PACKAGE / "lammps" / "mpi.py").read_text())
    assert any(_imports_lammps(n) for n in ast.walk(tree))


def test_no_module_over_600_lines(graph):
    lines = graph.module_lines()
    assert "lammps_triax.yade.yade_triax" in lines and "lammps_triax.cli" in lines
    long = sorted(((m, n) for m, n in lines.items() if n > MAX_LINES and m not in LONG_OK), key=lambda mn: -mn[1])
    assert not long, f"{len(long)} module(s) over {MAX_LINES} lines:\n" + "\n".join(f"  {m}: {n}" for m, n in long)
