"""The package's import graph: which lammps_triax module imports which, at module level and inside
functions, and the cycles they make.

    python3 analysis/import_graph.py            # summary: modules, lines, local imports, cycles, back-edges,
                                                #   then every module with its lines, by package
    python3 analysis/import_graph.py --edges    # + every edge (local ones marked)

tests/test_import_graph.py loads this file and asserts on the same functions (no back-edge, no cycle,
``import lammps`` only in lammps_triax/lammps/, no module over 600 lines but the YADE job script).

The redesign issue asks for its numbers before and after: a function-local import of another
lammps_triax module usually hides a cycle that a module-level import would make visible.
"""
from __future__ import annotations

import argparse
import ast
from collections import defaultdict
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "lammps_triax"


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(mod: str, is_pkg: bool, node: ast.ImportFrom | ast.Import) -> list[str]:
    """Absolute lammps_triax module names an import statement refers to."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.startswith("lammps_triax")]
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    if node.level:
        base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    if not target.startswith("lammps_triax"):
        return []
    # `from .x import y` may import the submodule y: count it when such a file exists
    out = []
    for a in node.names:
        sub = f"{target}.{a.name}"
        out.append(sub if _exists(sub) else target)
    return out


def _exists(mod: str) -> bool:
    p = PACKAGE.parent.joinpath(*mod.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def import_edges() -> list[tuple[str, str, bool]]:
    """(importer, imported, local) for every import of a lammps_triax module; ``local``: inside a function."""
    edges = []
    for path in sorted(PACKAGE.rglob("*.py")):
        mod = module_name(path)
        is_pkg = path.name == "__init__.py"
        tree = ast.parse(path.read_text(), str(path))
        local_nodes = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
                       for n in ast.walk(f) if isinstance(n, (ast.Import, ast.ImportFrom))}
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for target in _resolve(mod, is_pkg, node):
                    if target != mod:
                        edges.append((mod, target, id(node) in local_nodes))
    return edges


def cycles(edges) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), package __init__ edges left out
    (a package importing its own submodules for re-export is no cycle of meaning)."""
    graph = defaultdict(set)
    for a, b, _ in edges:
        if not (b.startswith(a + ".") or a.startswith(b + ".")):
            graph[a].add(b)
    index, low, stack, on, out = {}, {}, [], set(), []

    def strong(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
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
                out.append(sorted(comp))

    for v in list(graph):
        if v not in index:
            strong(v)
    return out


#: the layers, lowest first: "what to simulate" (model, lab), "how to run it" (lammps, postprocess,
#: runs, workflows), "what it means" (discrepancy, report, yade), the command line; an import from a
#: lower layer into a higher one is a back-edge; modules of one layer may import each other (no cycle)
LAYERS = (("base", ("io", "_version")),
          ("model", ("model", "lab")),
          ("lammps", ("lammps",)),
          ("postprocess", ("postprocess",)),
          ("runs", ("runs",)),
          ("workflows", ("workflows",)),
          ("meaning", ("discrepancy", "report", "yade")),
          ("interface", ("cli", "__main__")))


def layer(mod: str) -> int:
    top = mod.split(".")[1] if "." in mod else ""
    for i, (_, names) in enumerate(LAYERS):
        if top in names:
            return i
    return len(LAYERS)        # the package's __init__: above everything


def group(mod: str) -> str:
    """A module's top-level sub-package or module (lammps_triax.lammps.plan -> lammps_triax.lammps)."""
    return ".".join(mod.split(".")[:2])


def module_lines() -> dict[str, int]:
    """Every module of the package with its number of lines."""
    return {module_name(p): len(p.read_text().splitlines()) for p in sorted(PACKAGE.rglob("*.py"))}


def back_edges(edges) -> list[tuple[str, str]]:
    """(importer, imported) where a lower layer imports a higher one."""
    return sorted({(a, b) for a, b, _ in edges if layer(a) < layer(b)})


def package_cycles(edges) -> list[list[str]]:
    """Cycles between sub-packages (top-level modules and sub-packages of lammps_triax)."""
    return cycles([(group(a), group(b), loc) for a, b, loc in edges if group(a) != group(b)])


def module_table(lines: dict[str, int]) -> list[str]:
    """One line per module, sorted by package (the package's __init__ first), with its lines and each
    package's total: the table the notes list."""
    by = defaultdict(list)
    for m, n in lines.items():
        by[group(m)].append((m, n))
    out = []
    for g in sorted(by, key=lambda g: (layer(g + ".x") if g != "lammps_triax" else -1, g)):
        rows = sorted(by[g], key=lambda mn: (mn[0] != g, mn[0]))
        out.append(f"{g}  ({len(rows)} modules, {sum(n for _, n in rows)} lines)")
        out += [f"  {n:6d}  {m}" for m, n in rows]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--edges", action="store_true")
    args = ap.parse_args()
    files = sorted(PACKAGE.rglob("*.py"))
    lines = module_lines()
    edges = import_edges()
    local = [e for e in edges if e[2]]
    print(f"{len(files)} modules, {sum(lines.values())} lines; largest:")
    for m, n in sorted(lines.items(), key=lambda kv: -kv[1])[:10]:
        print(f"  {n:6d}  {m}")
    print(f"{len(set((a, b) for a, b, _ in edges))} import edges, {len(local)} function-local imports of package modules")
    comps = cycles(edges)
    print(f"{len(comps)} import cycles (strongly connected components):")
    for c in comps:
        print("  " + " <-> ".join(c))
    gcomps = package_cycles(edges)
    print(f"{len(gcomps)} cycles between sub-packages:")
    for c in gcomps:
        print("  " + " <-> ".join(c))
    back = back_edges(edges)
    print(f"{len(back)} back-edges (a lower layer importing a higher one; layers: "
          + " < ".join(n for n, _ in LAYERS) + "):")
    for a, b in back:
        print(f"  {a} -> {b}")
    print("modules by package (layers lowest first), lines:")
    for row in module_table(lines):
        print("  " + row)
    if args.edges:
        for a, b, loc in sorted(set(edges)):
            print(f"{a} -> {b}{'   (local)' if loc else ''}")


if __name__ == "__main__":
    main()
