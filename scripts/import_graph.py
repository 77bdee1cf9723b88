"""Draw the import graph between capfloor's packages and check that it has no cycle.

    .venv/bin/python scripts/import_graph.py [OUT.png]   # default: import_graph.png

The imports are grimp's (what lint-imports reads, type-only and function-level ones included); a
cycle is printed and exits 1. A package is drawn as high as its longest chain of imports.
"""

from __future__ import annotations

import graphlib
import sys

import grimp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def package_graph() -> dict[str, set[str]]:
    """``{package: packages it imports}`` for capfloor's direct children, plus ``minerva_models``."""
    graph = grimp.build_graph("capfloor", "minerva_models", cache_dir=None)
    nodes = sorted(graph.find_children("capfloor")) + ["minerva_models"]

    def imports(a: str, b: str) -> bool:
        return a != b and graph.direct_import_exists(importer=a, imported=b, as_packages=True)

    return {a: {b for b in nodes if imports(a, b)} for a in nodes}


def draw(edges: dict[str, set[str]], order: list[str], out: str) -> None:
    level: dict[str, int] = {}
    for node in order:  # each after all it imports
        level[node] = 1 + max((level[n] for n in edges[node]), default=-1)
    rows: dict[int, list[str]] = {}
    for node in sorted(edges):
        rows.setdefault(level[node], []).append(node)
    pos = {n: (i - (len(row) - 1) / 2, lvl) for lvl, row in rows.items() for i, n in enumerate(row)}
    width = max(len(row) for row in rows.values())
    fig, ax = plt.subplots(figsize=(2.2 * width, 1.1 * len(rows)))
    ax.set(xlim=(-width / 2, width / 2), ylim=(-0.5, len(rows) - 0.5))
    for a, targets in edges.items():
        for b in targets:
            arrow = {"arrowstyle": "->", "color": "0.6", "lw": 0.8, "shrinkA": 9, "shrinkB": 9}
            ax.annotate("", xy=pos[b], xytext=pos[a], arrowprops=arrow)
    for n, (x, y) in pos.items():
        box = {"fc": "white", "ec": "0.3"}
        ax.text(x, y, n.removeprefix("capfloor."), ha="center", va="center", bbox=box)
    ax.set_axis_off()
    ax.set_title("capfloor: package imports (arrows point at what is imported)")
    fig.savefig(out, dpi=120, bbox_inches="tight")


def main() -> int:
    edges = package_graph()
    try:
        order = list(graphlib.TopologicalSorter(edges).static_order())
    except graphlib.CycleError as err:
        print("cycle: " + " -> ".join(err.args[1]))
        return 1
    out = sys.argv[1] if len(sys.argv) > 1 else "import_graph.png"
    draw(edges, order, out)
    print(f"{len(edges)} packages, {sum(map(len, edges.values()))} imports, no cycle: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
