"""The house as the architecture draws it: no module imports itself round a cycle, and
the real cell's path never reaches the simulator (grimp sees function-level imports)."""

from __future__ import annotations

import sys
from pathlib import Path

import grimp

REPO = Path(__file__).resolve().parents[1]
ROOMS = (
    "common", "controller", "states", "cells", "drivers", "perception", "planning",
    "bench", "report", "offline",
)  # fmt: skip


def _graph() -> grimp.ImportGraph:
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    return grimp.build_graph(*ROOMS, cache_dir=None)


def _cycles(graph: grimp.ImportGraph) -> list[list[str]]:
    """Strongly connected groups of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for root in sorted(graph.modules):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.find_modules_directly_imported_by(root))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.find_modules_directly_imported_by(w)))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                group = []
                while True:
                    u = stack.pop()
                    on_stack.discard(u)
                    group.append(u)
                    if u == v:
                        break
                if len(group) > 1:
                    found.append(sorted(group))
    return found


def test_no_module_imports_itself_round_a_cycle() -> None:
    """Across every room, function-level imports included, the import graph has no cycle."""
    assert _cycles(_graph()) == []


def test_the_cycle_finder_finds_a_cycle() -> None:
    """The check above can fail: a graph with a → b → a is reported."""
    g = grimp.ImportGraph()
    for m in ("x", "x.a", "x.b"):
        g.add_module(m)
    g.add_import(importer="x.a", imported="x.b")
    g.add_import(importer="x.b", imported="x.a")
    assert _cycles(g) == [["x.a", "x.b"]]


def test_the_real_cell_s_wiring_never_reaches_the_simulator() -> None:
    """No chain of imports leads from the real wiring or the runner to ``drivers.sim``."""
    g = _graph()
    for start in ("controller.wiring", "controller.runner", "cells.devices"):
        assert not g.chain_exists(start, "drivers.sim", as_packages=True), start
