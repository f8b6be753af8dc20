"""Each package's docstring lists what is there: every module and subpackage, and nothing that is not.

The docstrings are read from the source (``ast``), nothing is imported. The stages' solver folders
are strategies found by name (:mod:`foundation.strategies`): their modules are the config's choices
(``tests/architecture/test_strategies.py``), and a new solver stays one new file, not also a docstring line.
"""

from __future__ import annotations

import ast
import re
import tomllib
from pathlib import Path

import pytest
from helpers import ROOT

TOP = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["root_packages"]
STRATEGIES = {"position_ctrl.solvers", "attitude_ctrl.solvers"}
PACKAGES = sorted(p.parent for top in TOP for p in (ROOT / top).rglob("__init__.py"))


def dotted(package: Path) -> str:
    return ".".join(package.relative_to(ROOT).parts)


def members(package: Path) -> set[str]:
    """The modules (``__main__`` included) and subpackages of ``package``."""
    return ({p.stem for p in package.glob("*.py") if p.name != "__init__.py"}
            | {p.parent.name for p in package.glob("*/__init__.py")})


def docstring(package: Path) -> str:
    return ast.get_docstring(ast.parse((package / "__init__.py").read_text())) or ""


def named(doc: str, pkg: str, name: str) -> bool:
    """Does ``doc`` name ``pkg.name`` (in full, or as ``.name`` relative to the package)?"""
    return re.search(rf"(?<![\w.]){re.escape(pkg)}\.{name}\b|`\.{name}`", doc) is not None


def test_the_packages_are_found() -> None:
    assert {"foundation", "bridge", "quadcascade.paper", "plant.fmu", *STRATEGIES} <= {dotted(p) for p in PACKAGES}


@pytest.mark.parametrize("package", PACKAGES, ids=dotted)
def test_the_package_docstring_names_every_module_and_no_other(package: Path) -> None:
    pkg, doc, there = dotted(package), docstring(package), members(package)
    missing = sorted(m for m in there if not named(doc, pkg, m) and pkg not in STRATEGIES)
    assert not missing, f"{pkg}/__init__.py's docstring does not name {missing}"
    refs = {r[1:] if r.startswith(".") else r[len(pkg) + 1:].split(".")[0]
            for r in re.findall(r":mod:`([\w.]+)`", doc) if r.startswith((".", pkg + "."))}
    assert refs <= there, f"{pkg}/__init__.py's docstring names {sorted(refs - there)}, which are not there"
