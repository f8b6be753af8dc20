"""``qpoases``: the RTI step with qpOASES, evaluated by CasADi, as in the paper."""

from __future__ import annotations

import contextlib
import io
import time
from typing import Any, ClassVar

import numpy as np

from attitude_ctrl import rti
from attitude_ctrl.problem import AttitudeProblem, AttitudeSolution
from model import quadrotor


class Solver:
    """The RTI step of :func:`attitude_ctrl.rti.rti_function` with the ``conic`` plugin :attr:`PLUGIN`
    (qpOASES, dense), one CasADi call per step. Another QP solver that CasADi evaluates is a subclass
    with another :attr:`PLUGIN` and :attr:`OPTIONS`."""

    PLUGIN = "qpoases"
    OPTIONS: ClassVar[dict[str, Any]] = {"printLevel": "none", "sparse": False}

    def __init__(self, problem: AttitudeProblem) -> None:
        self.problem = problem
        N, nx, nu = problem.N, quadrotor.NXA, quadrotor.NU
        self.function = rti.rti_function(problem, self.PLUGIN, options=self.OPTIONS)
        with contextlib.redirect_stdout(io.StringIO()):  # qpOASES' banner again when its memory is made
            self.function(np.r_[1.0, np.zeros(nx - 1)], np.zeros((nx, N + 1)), np.zeros((nu, N)),
                          np.zeros((nx, N + 1)), np.zeros((nu, N)))
        self._Xh: np.ndarray | None = None
        self._Uh: np.ndarray | None = None

    def reset(self) -> None:
        self._Xh = self._Uh = None

    def _guess(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._Xh is None or self._Uh is None:
            X = X_ref.copy()
            X[0] = xa0
            return X, U_ref.copy()
        return self._Xh, self._Uh

    def iterate(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, X: np.ndarray,
                U: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return rti.evaluate(self.function, xa0, X_ref, U_ref, X, U)

    def step(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray) -> AttitudeSolution:
        xa0 = np.asarray(xa0, dtype=float).reshape(-1)
        if xa0.shape != (quadrotor.NXA,) or not np.all(np.isfinite(xa0)):
            raise ValueError(f"attitude stage: state {xa0!r} is not 7 finite numbers (q, Omega)")
        t0 = time.perf_counter()
        Xg, Ug = self._guess(xa0, X_ref, U_ref)
        X, U, X_next, U_next = self.iterate(xa0, X_ref, U_ref, Xg, Ug)
        ok = bool(np.all(np.isfinite(X))) and self.problem.feasible(U)
        if ok:
            self._Xh, self._Uh = X_next, U_next
        else:
            self.reset()
            U = self.problem.fallback(U_ref)
        solve_ms = (time.perf_counter() - t0) * 1e3
        return AttitudeSolution(u=U[0].copy(), X=X, U=U, solve_ms=solve_ms, ok=ok)
