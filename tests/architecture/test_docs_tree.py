"""The README's "What is where" table against the tree: every package is in it, everything it names exists."""

from __future__ import annotations

import re

from helpers import ROOT

README = (ROOT / "README.md").read_text()


def _table() -> list[tuple[str, list[str], str]]:
    """The rows of the table under '## What is where': (layer, folder cell's names, what)."""
    section = README.split("## What is where", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 3 or cells[1] in ("folder", "") or set(cells[1]) <= set("-: "):
            continue
        rows.append((cells[0], re.findall(r"`([^`]+)`", cells[1]), cells[2]))
    return rows


def _packages() -> set[str]:
    return {p.parent.name + "/" for p in ROOT.glob("*/__init__.py")}


def test_the_table_has_a_row_per_package_and_no_row_for_a_missing_folder() -> None:
    rows = _table()
    named = {name for _, names, _ in rows for name in names}
    assert rows, "no 'What is where' table found in README.md"
    assert _packages() <= named, f"packages missing from README's table: {sorted(_packages() - named)}"
    missing = sorted(n for n in named if not (ROOT / n.rstrip("/")).exists())
    assert not missing, f"README's table names what is not in the tree: {missing}"


def test_every_module_a_row_names_exists_in_its_folder() -> None:
    wrong = []
    for _, names, what in _table():
        folders = [n for n in names if n.endswith("/")]
        for module in re.findall(r"`([\w/]+\.py)`", what):
            if not any((ROOT / f / module).exists() or (ROOT / module).exists() for f in folders):
                wrong.append(f"{module} (row {names})")
    assert not wrong, f"README's table names modules that do not exist: {wrong}"


def test_the_layers_in_the_table_are_the_import_contracts_layers() -> None:
    import tomllib

    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    layers = next(c["layers"] for c in contracts if c["type"] == "layers")
    in_contract = {p.strip() + "/" for layer in layers for p in layer.split("|")}
    in_table = {n for _, names, _ in _table() for n in names if n.endswith("/") and (ROOT / n / "__init__.py").exists()}
    assert in_table == in_contract, f"table {sorted(in_table)} vs layers {sorted(in_contract)}"
