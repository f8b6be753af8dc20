"""The position problem transcribed by multiple shooting into one NLP, and its warm-started solve.

:func:`transcribe` turns a :class:`position_ctrl.problem.PositionProblem` into the NLP of the
strategies that solve it to convergence (``ipopt``, ``fatrop`` in :mod:`position_ctrl.solvers`):
decision variables ``w = [vec(X (13 x N+1)), vec(U (4 x N))]``, parameters
``p = [x0, vec(X_ref), vec(U_ref)]``, the cost the sum of the problem's squared residuals, and the
constraints ``[x_0 - x0, f(x_k, u_k) - x_{k+1} (k < N), T^-1 u_k (k < N)]`` with bounds 0 (the
dynamics) and ``[0, 1]`` (the motor box), and with a ground the rows ``z_k <= ground_z``
(``1 <= k <= N``) after them (:meth:`position_ctrl.problem.PositionProblem.ground_rows`).
:class:`NlpStrategy` solves it with a CasADi ``nlpsol`` plugin, warm-started from the previous solution
shifted by one sample (and its multipliers); a strategy that needs the variables and constraints in another
order gives the permutation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from foundation.state import Prediction
from model import quadrotor
from position_ctrl.problem import PositionProblem, SolveInfo, SolverError


@dataclass(frozen=True)
class Nlp:
    """The NLP in CasADi's terms (``x``, ``p``, ``f``, ``g``) with the bounds of ``g``."""

    w: ca.SX
    p: ca.SX
    f: ca.SX
    g: ca.SX
    lbg: np.ndarray
    ubg: np.ndarray

    def reordered(self, cols: np.ndarray, rows: np.ndarray, sign: np.ndarray) -> Nlp:
        """The same NLP with the variables ``w[cols]`` and the constraints ``sign * g[rows]``."""
        return replace(self, w=self.w[cols.tolist()], g=self.g[rows.tolist()] * ca.DM(sign), lbg=self.lbg[rows],
                       ubg=self.ubg[rows])


def transcribe(problem: PositionProblem) -> Nlp:
    """The multiple-shooting NLP of ``problem`` (the order of the module docstring)."""
    N, nx, nu = problem.N, quadrotor.NX, quadrotor.NU
    X, U = ca.SX.sym("X", nx, N + 1), ca.SX.sym("U", nu, N)  # the decision variables
    x0, Xr, Ur = ca.SX.sym("x0", nx), ca.SX.sym("Xr", nx, N + 1), ca.SX.sym("Ur", nu, N)  # the parameters
    cost: ca.SX = ca.SX(0)
    g = [X[:, 0] - x0]
    for k in range(N):
        cost += (ca.sumsqr(problem.state_residual(X[:, k], Xr[:, k]))
                 + ca.sumsqr(problem.control_residual(U[:, k], Ur[:, k])))
        g.append(problem.sim(X[:, k], U[:, k]) - X[:, k + 1])
    cost += ca.sumsqr(problem.terminal_residual(X[:, N]))
    g_dyn = ca.vertcat(*g)
    g_motor = ca.vec(ca.mtimes(ca.DM(problem.motor_map), U))
    n_dyn, n_motor = g_dyn.numel(), g_motor.numel()
    w, p = ca.vertcat(ca.vec(X), ca.vec(U)), ca.vertcat(x0, ca.vec(Xr), ca.vec(Ur))
    if problem.ground_z is None:  # the NLP exactly as before the ground (the paper's runs)
        return Nlp(w, p, cost, ca.vertcat(g_dyn, g_motor), np.zeros(n_dyn + n_motor),
                   np.concatenate([np.zeros(n_dyn), np.ones(n_motor)]))
    g_ground = problem.ground_rows(X)
    return Nlp(w, p, cost, ca.vertcat(g_dyn, g_motor, g_ground),
               np.concatenate([np.zeros(n_dyn + n_motor), np.full(N, -np.inf)]),
               np.concatenate([np.zeros(n_dyn), np.ones(n_motor), np.full(N, problem.ground_z)]))


class NlpStrategy:
    """The NLP solved by the ``nlpsol`` plugin ``plugin`` with ``options``; ``perm``: the solver's order
    of the variables as indices into ``w`` (None: ``w``'s order)."""

    def __init__(self, problem: PositionProblem, plugin: str, nlp: Nlp, options: dict[str, Any],
                 perm: np.ndarray | None = None) -> None:
        self.problem = problem
        self.N = problem.N
        self._perm = perm
        self._solver = ca.nlpsol("position_ocp", plugin, {"x": nlp.w, "p": nlp.p, "f": nlp.f, "g": nlp.g},
                                 {"print_time": False, **options})
        self._lbg, self._ubg = nlp.lbg, nlp.ubg
        self._w0: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the warm start (the next solve starts from the reference)."""
        self._w0 = self._lam_g = self._lam_x = None

    def _split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nx, nu, N = quadrotor.NX, quadrotor.NU, self.N
        X = w[: nx * (N + 1)].reshape(N + 1, nx)
        U = w[nx * (N + 1):].reshape(N, nu)
        return X, U

    def _shifted_guess(self, x0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray) -> np.ndarray:
        if self._w0 is None:
            X = X_ref.copy()
            X[0] = x0
            return np.concatenate([X.reshape(-1), U_ref.reshape(-1)])
        X, U = self._split(self._w0)
        Xs = np.vstack([X[1:], X[-1:]])
        Us = np.vstack([U[1:], U[-1:]])
        Xs[0] = x0
        return np.concatenate([Xs.reshape(-1), Us.reshape(-1)])

    def solve(self, x0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, tick: int
              ) -> tuple[Prediction, SolveInfo]:
        """Solve from the checked ``x0``, warm-started; :class:`SolverError` on a non-finite solution."""
        w0 = self._shifted_guess(x0, X_ref, U_ref)
        p = np.concatenate([x0, X_ref.reshape(-1), U_ref.reshape(-1)])
        if self._perm is not None:
            w0 = w0[self._perm]
        args: dict[str, np.ndarray] = {"x0": w0, "p": p, "lbg": self._lbg, "ubg": self._ubg}
        if self._lam_g is not None and self._lam_x is not None:
            args["lam_g0"] = self._lam_g
            args["lam_x0"] = self._lam_x
        t0 = time.perf_counter()
        sol = self._solver(**args)
        solve_ms = (time.perf_counter() - t0) * 1e3
        stats = self._solver.stats()
        w = np.asarray(sol["x"]).reshape(-1)
        if not np.all(np.isfinite(w)):
            self.reset()
            raise SolverError(f"position stage: solver returned non-finite values ({stats['return_status']})")
        if self._perm is not None:
            w = _unpermute(w, self._perm)
        self._w0 = w
        self._lam_g = np.asarray(sol["lam_g"]).reshape(-1)
        self._lam_x = np.asarray(sol["lam_x"]).reshape(-1)
        X, U = self._split(w)
        info = SolveInfo(status=str(stats["return_status"]), iterations=int(stats.get("iter_count", -1)),
                         success=bool(stats["success"]))
        return Prediction(tick, 0, self.problem.h, x0, X, U, solve_ms), info


def _unpermute(w: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """``w`` in solver order (``w[i]`` is entry ``perm[i]`` of the natural order) -> natural order."""
    out = np.empty_like(w)
    out[perm] = w
    return out
