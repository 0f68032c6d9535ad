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


def test_every_module_is_in_a_layer() -> None:
    """A new top-level module must be placed in a layer of the contract (else it is unchecked)."""
    import sys
    from pathlib import Path

    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib

    repo = Path(__file__).resolve().parents[1]
    contract = tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"][0]
    placed = {name.strip() for layer in contract["layers"] for name in layer.split(":")}
    package = repo / "flex2anim"
    modules = {f"flex2anim.{p.stem}" for p in package.glob("*.py") if p.stem != "__init__"}
    modules |= {f"flex2anim.{p.parent.name}" for p in package.glob("*/__init__.py")}
    assert sorted(modules - placed) == []


def test_every_module_has_its_line_in_the_architecture_doc() -> None:
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    doc = (repo / "docs" / "architecture.md").read_text()
    files = sorted(p.relative_to(repo).as_posix() for folder in ("flex2anim", "exporters") for p in (repo / folder).rglob("*.py"))
    assert [f for f in files if f"| `{f}` |" not in doc] == []
