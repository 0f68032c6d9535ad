"""The import graph has no cycles (the layers themselves are checked by `lint-imports`, see docs/architecture.md)."""

from __future__ import annotations

import pytest

grimp = pytest.importorskip("grimp", reason="grimp comes with the dev extra (import-linter)")


def test_no_import_cycles() -> None:
    graph = grimp.build_graph("flex2anim", "exporters")
    cycles = sorted(
        (module, imported)
        for module in graph.modules
        for imported in graph.find_modules_directly_imported_by(module)
        if graph.find_shortest_chain(importer=imported, imported=module)
    )
    assert cycles == []
