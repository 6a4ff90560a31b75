"""The repository's import graph: every module's imports of its own code, its cycles, a drawing.

``tests/test_layering.py`` asserts on the same graph (no cycle among a package's modules, imports
only point down the layering of DESIGN.md); this script draws it so the shape can be seen:

    .venv/bin/python scripts/import_graph.py            # writes docs/imports.png, prints the cycles

Each box is a subpackage (``hardware.sim``, ``skills.pvedp``, ...) or a package's own top-level
modules; an arrow is "some module here imports a module there", labelled with how many module
pairs do. A package's facade (``__init__``, ``__main__``: lazy re-exports and the entry point) is
left out of the boxes, since re-exporting is not depending. Cycles are found among modules (an
import inside a function or under ``TYPE_CHECKING`` counts) and drawn in red if there are any.
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hardware", "skills", "planners", "robomatch_bt")  # DESIGN.md's layers, bottom first


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(*package_dirs: Path) -> dict[str, set[str]]:
    """Module -> the modules of the given packages it imports, by any import statement: at the
    top, inside a function (a lazy import is still a dependency) or under ``TYPE_CHECKING``. The
    packages must sit side by side in one directory."""
    root = package_dirs[0].parent
    files = {module_name(p, root): p for d in package_dirs for p in d.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, path in files.items():
        here = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(here[: len(here) - node.level + 1] + ([node.module] if node.module else []))
                # ``from pkg import sub`` imports the submodule ``pkg.sub`` when there is one
                names = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]
            else:
                continue
            for name in names:
                while name and name not in files:
                    name = name.rpartition(".")[0]
                if name and name != mod:
                    graph[mod].add(name)
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every set of modules that import each other, directly or round a loop (Tarjan's SCCs)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def repo_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """The import graph of every module of the four packages, across packages too."""
    return import_graph(*(root / pkg for pkg in PACKAGES))


def _is_facade(module: str, root: Path) -> bool:
    path = root / Path(*module.split("."))
    return path.is_dir() or module.endswith(".__main__")


def group_of(module: str, root: Path = ROOT) -> str:
    """The box a module is drawn in: its subpackage, or its package for top-level modules."""
    parts = module.split(".")
    if len(parts) >= 3 and (root / parts[0] / parts[1]).is_dir():
        return ".".join(parts[:2])
    return parts[0]


def grouped(graph: dict[str, set[str]], root: Path = ROOT) -> dict[tuple[str, str], int]:
    """(box, box) -> how many module pairs import across them, facades left out."""
    edges: dict[tuple[str, str], int] = {}
    for mod, deps in graph.items():
        if _is_facade(mod, root):
            continue
        for dep in deps:
            if _is_facade(dep, root):
                continue
            a, b = group_of(mod, root), group_of(dep, root)
            if a != b:
                edges[(a, b)] = edges.get((a, b), 0) + 1
    return edges


def draw(graph: dict[str, set[str]], out: Path, root: Path = ROOT) -> None:
    """Boxes in columns by layer (hardware left, robomatch_bt right), arrows from importer to imported."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    edges = grouped(graph, root)
    cycles = import_cycles(graph)
    in_cycle = {m for c in cycles for m in c}
    red = {(group_of(a, root), group_of(b, root)) for a in in_cycle for b in graph[a] if b in in_cycle}
    counts: dict[str, int] = {}
    for mod in graph:
        if not _is_facade(mod, root):
            counts[group_of(mod, root)] = counts.get(group_of(mod, root), 0) + 1
    columns = {pkg: sorted(g for g in counts if g.split(".")[0] == pkg) for pkg in PACKAGES}
    pos: dict[str, tuple[float, float]] = {}
    for x, pkg in enumerate(PACKAGES):
        col = columns[pkg]
        for i, g in enumerate(col):
            pos[g] = (x * 4.0, (len(col) - 1) / 2 * 1.5 - i * 1.5)
    w = 1.1  # half a box's width
    fig, ax = plt.subplots(figsize=(14, 7))
    for g, (x, y) in pos.items():
        ax.add_patch(FancyBboxPatch((x - w, y - 0.3), 2 * w, 0.6, boxstyle="round,pad=0.05", fc="#eef3fb", ec="#335"))
        ax.text(x, y + 0.06, g, ha="center", va="center", fontsize=9, weight="bold")
        ax.text(x, y - 0.17, f"{counts[g]} modules", ha="center", va="center", fontsize=7, color="#555")
    for (a, b), n in sorted(edges.items()):
        (xa, ya), (xb, yb) = pos[a], pos[b]
        if abs(xa - xb) < 1e-6:  # within a package: round the boxes' left side
            start, end, rad = (xa - w, ya), (xb - w, yb), (0.5 if ya > yb else -0.5)
        else:  # imports point down the layering, right to left
            start, end, rad = (xa - w, ya), (xb + w, yb), 0.08
        colour = "#c00" if (a, b) in red else "#567"
        arrow = FancyArrowPatch(
            start,
            end,
            connectionstyle=f"arc3,rad={rad}",
            arrowstyle="-|>",
            mutation_scale=9,
            lw=0.5 + 0.25 * min(n, 16) ** 0.5,
            color=colour,
            alpha=0.75,
            shrinkA=2,
            shrinkB=2,
        )
        ax.add_patch(arrow)
        lx = (start[0] + end[0]) / 2 - (0.35 if abs(xa - xb) < 1e-6 else 0.0)
        ax.text(
            lx,
            (start[1] + end[1]) / 2,
            str(n),
            fontsize=6,
            color=colour,
            ha="center",
            bbox={"fc": "white", "ec": "none", "pad": 0.3},
        )

    for x, pkg in enumerate(PACKAGES):
        ax.text(x * 4.0, max(p[1] for p in pos.values()) + 0.8, pkg, ha="center", fontsize=11, color="#223")
    verdict = "no import cycle among modules" if not cycles else f"{len(cycles)} import cycle(s), in red"
    ax.set_title(f"RoboMatch-BT imports: {len(graph)} modules, arrows importer -> imported; {verdict}", fontsize=10)
    ax.set_xlim(-2.0, 4.0 * (len(PACKAGES) - 1) + 1.5)
    ys = [p[1] for p in pos.values()]
    ax.set_ylim(min(ys) - 0.9, max(ys) + 1.2)
    ax.axis("off")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "imports.png", help="PNG to write")
    args = ap.parse_args(argv)
    graph = repo_graph()
    cycles = import_cycles(graph)
    draw(graph, args.out)
    print(f"{len(graph)} modules, {sum(len(d) for d in graph.values())} imports, {len(cycles)} cycles -> {args.out}")
    for c in cycles:
        print("  cycle: " + " <-> ".join(c))
    return 1 if cycles else 0


if __name__ == "__main__":
    sys.exit(main())
