"""The strategies that solve the position problem, one module each, found by name.

A module ``position_ctrl/solvers/<name>.py`` that defines ``Solver(problem)`` (a
:class:`position_ctrl.problem.PositionSolver`) is the solver ``[position] solver = "<name>"``:
:func:`create` imports it when it is chosen, :func:`names` lists the modules there are. A new
solver is one new module here (and its name among the config's choices,
:class:`foundation.config.PositionStage`, which a test keeps equal to :func:`names`).
"""

from __future__ import annotations

import importlib
import pkgutil

from position_ctrl.problem import PositionProblem, PositionSolver


def names() -> tuple[str, ...]:
    """The solvers there are (the modules of this package), sorted."""
    return tuple(sorted(m.name for m in pkgutil.iter_modules(__path__)))


def create(name: str, problem: PositionProblem) -> PositionSolver:
    """The strategy ``name`` built for ``problem``."""
    if name not in names():
        raise ValueError(f"position solver {name!r}: there are {', '.join(names())}")
    solver: PositionSolver = importlib.import_module(f"{__name__}.{name}").Solver(problem)
    return solver
