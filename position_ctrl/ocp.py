"""The position stage's OCP: the problem of eq. 5-7 and the solver chosen by ``[position] solver``.

:class:`PositionOCP` puts together the one declaration of the problem
(:class:`position_ctrl.problem.PositionProblem`: costs, dynamics from the one model, the motor box,
horizon and grid) and the strategy that solves it (:mod:`position_ctrl.solvers`, by name;
docs/solvers.md has the measurements):

* ``sqp_rti``: the real-time iteration, one Gauss-Newton QP per sample solved by HPIPM, the whole
  step compiled to C (:mod:`position_ctrl.solvers.sqp_rti`);
* ``ipopt``: IPOPT (MUMPS) as in the paper, warm-started from the previous solution shifted by
  one sample; the reference of Table 2 and of the pinned regression trajectories;
* ``fatrop``: the same NLP to fatrop, laid out stage by stage; the trajectories agree with IPOPT's
  to the solver tolerance.

A landed vehicle (on the ground, its reference too: :meth:`PositionProblem.at_rest`) is not solved for:
the prediction is the rest, motors idle, whatever the strategy.

This module imports no transport: :meth:`PositionOCP.step` is a pure function of the state
and the reference (plus the warm start its solver keeps).
"""

from __future__ import annotations

import numpy as np

from foundation import strategies
from foundation.config import Airframe, PositionStage
from foundation.state import PREDICTION_LANDING, Prediction
from position_ctrl.problem import PositionProblem, PositionSolver, SolveInfo

#: how a landed sample "went": not solved, the rest predicted (PositionProblem.at_rest)
LANDED = SolveInfo(status="landed: at rest on the ground, motors idle", iterations=0, success=True)
#: the package of the strategies, one module each (:mod:`position_ctrl.solvers`)
SOLVERS = "position_ctrl.solvers"


class PositionOCP:
    """Eq. 5-7 solved by ``[position] solver`` (``ground_z``: the ground the track stays above, None: none);
    ``step(x0, X_ref, U_ref)`` returns the trajectory as a
    :class:`foundation.state.Prediction`; :attr:`info` says how the solver fared."""

    def __init__(self, airframe: Airframe, cfg: PositionStage, ground_z: float | None = None) -> None:
        self.problem = PositionProblem(airframe, cfg, ground_z)
        self.N = cfg.N
        #: the strategy (:class:`position_ctrl.problem.PositionSolver`)
        self.solver: PositionSolver = strategies.solver(SOLVERS, cfg.solver)(self.problem)
        self.info: SolveInfo | None = None

    def reset(self) -> None:
        """Forget the warm start (the next solve starts from the reference)."""
        self.solver.reset()

    def step(self, x0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, tick: int = 0) -> Prediction:
        """Solve eq. 5 from state ``x0`` (measured at ``tick``) for the reference
        ``(X_ref (N+1, 13), U_ref (N, 4))``; :class:`position_ctrl.problem.SolverError` if they are not
        admissible or the solver breaks down."""
        x0 = self.problem.checked(x0, X_ref, U_ref)
        if self.problem.at_rest(x0, X_ref):  # landed: the rest, motors idle; the next solve starts afresh
            self.solver.reset()
            self.info = LANDED
            return self.problem.rest(x0, tick)
        pred, self.info = self.solver.solve(x0, X_ref, U_ref, tick)
        return pred.flagged(PREDICTION_LANDING) if self.problem.landing(X_ref) else pred
