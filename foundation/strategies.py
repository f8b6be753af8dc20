"""Strategies found by name: a package whose modules are interchangeable implementations of one role.

A stage keeps its solvers in a package (``position_ctrl/solvers/``, ``attitude_ctrl/solvers/``),
one module per solver, the module's name being the solver's name in the config; each module
defines ``Solver``. :func:`names` lists the modules of such a package, :func:`solver` imports
the chosen one. A new solver is one new module; no registry to edit.
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import Any


def names(package: str) -> tuple[str, ...]:
    """The strategies of ``package`` (its public modules), sorted."""
    path = importlib.import_module(package).__path__
    return tuple(sorted(m.name for m in pkgutil.iter_modules(path) if not m.name.startswith("_")))


def solver(package: str, name: str) -> Any:
    """The class ``Solver`` of the strategy ``name`` of ``package``; ValueError if there is none."""
    if name not in names(package):
        raise ValueError(f"{package}: no solver {name!r}; there are {', '.join(names(package))}")
    return importlib.import_module(f"{package}.{name}").Solver
