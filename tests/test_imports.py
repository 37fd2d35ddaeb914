"""The engine's imports form a tree of layers, not a web: no module of
``engine`` imports, at its top or inside a function, a module that imports
it back (the circle engine.campaign.spec -> engine.cli -> engine.campaign
was one), and none imports ``server`` or ``web`` (DESIGN.md: web -> server
-> engine).  The graph is grimp's, read from the source of this checkout."""
from __future__ import annotations

import grimp
import pytest

from conftest import ROOT

LAYERS_ABOVE = ("server", "web")


@pytest.fixture(scope="module")
def graph():
    import engine

    assert engine.__file__.startswith(str(ROOT)), f"engine imported from {engine.__file__}, not this checkout"
    return grimp.build_graph("engine", include_external_packages=True, cache_dir=None)


def cycles(graph) -> list[list[str]]:
    """One shortest circle through each import that closes one, each circle
    once, as the chain of modules (first == last)."""
    internal = sorted(m for m in graph.modules if m == "engine" or m.startswith("engine."))
    found, seen = [], set()
    for importer in internal:
        for imported in sorted(graph.find_modules_directly_imported_by(importer)):
            if imported == importer or not imported.startswith("engine"):
                continue
            back = graph.find_shortest_chain(importer=imported, imported=importer)
            if back and frozenset(back) not in seen:
                seen.add(frozenset(back))
                found.append([importer, *back])
    return found


def where(graph, chain: list[str]) -> str:
    """``a -> b (a.py:12 'from .b import x')`` for each link of a chain."""
    links = []
    for importer, imported in zip(chain, chain[1:]):
        detail = graph.get_import_details(importer=importer, imported=imported)
        first = detail[0] if detail else {"line_number": "?", "line_contents": "?"}
        links.append(f"{importer} -> {imported} (line {first['line_number']}: {first['line_contents']!r})")
    return "\n  ".join(links)


def test_the_engine_has_no_import_circle(graph):
    found = cycles(graph)
    assert not found, "import circles in the engine (lazy imports count: they close the circle at run time):\n  " \
        + "\n\n  ".join(where(graph, chain) for chain in found)


def upward(graph) -> list[tuple[str, str]]:
    """Every import by an engine module of a module of a layer above."""
    return sorted((m, n) for m in graph.modules if m == "engine" or m.startswith("engine.")
                  for n in graph.find_modules_directly_imported_by(m) if n.split(".")[0] in LAYERS_ABOVE)


def test_the_engine_never_imports_the_server_or_the_web_layer(graph):
    bad = upward(graph)
    assert not bad, "the engine imports a layer above it:\n  " + "\n  ".join(where(graph, list(p)) for p in bad)


def test_the_checks_see_a_circle_and_an_upward_import():
    """The two checks above on a graph with a circle and an import of the
    server: they would not pass a broken engine."""
    g = grimp.ImportGraph()
    for m in ("engine", "engine.a", "engine.b", "engine.c", "server"):
        g.add_module(m)
    g.add_import(importer="engine.a", imported="engine.b")
    g.add_import(importer="engine.b", imported="engine.c")
    g.add_import(importer="engine.c", imported="engine.a")
    g.add_import(importer="engine.c", imported="server")
    assert cycles(g) == [["engine.a", "engine.b", "engine.c", "engine.a"]]
    assert upward(g) == [("engine.c", "server")]
