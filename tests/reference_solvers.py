"""Reference solutions the tests cross-check the attitude stage's RTI against (imported as
``reference_solvers``; pytest puts tests/ on the path). Not used by any service.

* :class:`AttitudeReference` solves eq. 10 to convergence with IPOPT, built here from
  :mod:`model.quadrotor` alone (the same model, none of the RTI's condensing or QP).
* :func:`rti_iterations` runs the RTI's own Gauss-Newton SQP iteration repeatedly on one
  problem, without the shift between samples, so that it should converge to that solution.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from attitude_ctrl.problem import AttitudeSolution
from attitude_ctrl.rti import AttitudeRTI, evaluate
from foundation.config import Airframe, AttitudeStage
from model import quadrotor


class AttitudeReference:
    """Eq. 10-11 (RK4 multiple shooting, motor box, x_0 fixed) solved by IPOPT to tol 1e-12."""

    def __init__(self, airframe: Airframe, cfg: AttitudeStage) -> None:
        N, nx, nu = cfg.N, quadrotor.NXA, quadrotor.NU
        self.N = N
        fa = quadrotor.rk4(quadrotor.attitude_dynamics(airframe), cfg.h, 1, name="attitude_rk4")
        minv = quadrotor.inverse_drive_map(airframe) / airframe.omega_max**2
        X = ca.SX.sym("X", nx, N + 1)
        U = ca.SX.sym("U", nu, N)
        x0 = ca.SX.sym("x0", nx)
        Xr = ca.SX.sym("Xr", nx, N + 1)
        Ur = ca.SX.sym("Ur", nu, N)
        cost: ca.SX = ca.SX(0)
        g = [X[:, 0] - x0]
        for k in range(N):
            cost += ca.sumsqr(ca.DM(np.sqrt(cfg.Q)) * quadrotor.quat_error(X[0:4, k], Xr[0:4, k]))
            cost += ca.sumsqr(ca.DM(np.sqrt(cfg.R)) * (U[:, k] - Ur[:, k]))
            g.append(fa(X[:, k], U[:, k]) - X[:, k + 1])
        g.append(ca.mtimes(ca.DM(np.kron(np.eye(N), minv)), ca.vec(U)))
        nlp = {"x": ca.vertcat(ca.vec(X), ca.vec(U)), "p": ca.vertcat(x0, ca.vec(Xr), ca.vec(Ur)),
               "f": cost, "g": ca.vertcat(*g)}
        self._solver = ca.nlpsol("attitude_reference", "ipopt", nlp,
                                 {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                                  "ipopt.tol": 1e-12})
        self._n_dyn = nx * (N + 1)
        self._lbg = np.zeros(self._n_dyn + nu * N)
        self._ubg = np.concatenate([np.zeros(self._n_dyn), np.ones(nu * N)])

    def solve(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray) -> AttitudeSolution:
        """Eq. 10 from ``xa0 = (q, Omega)`` for ``X_ref (N+1, 7)``, ``U_ref (N, 4)``, started from
        the reference; ``ok`` is IPOPT's success flag."""
        Xg = X_ref.copy()
        Xg[0] = xa0
        w0 = np.concatenate([Xg.reshape(-1), U_ref.reshape(-1)])
        p = np.concatenate([xa0, X_ref.reshape(-1), U_ref.reshape(-1)])
        t0 = time.perf_counter()
        sol = self._solver(x0=w0, p=p, lbg=self._lbg, ubg=self._ubg)
        solve_ms = (time.perf_counter() - t0) * 1e3
        w = np.asarray(sol["x"]).reshape(-1)
        X = w[:self._n_dyn].reshape(self.N + 1, quadrotor.NXA)
        U = w[self._n_dyn:].reshape(self.N, quadrotor.NU)
        return AttitudeSolution(u=U[0].copy(), X=X, U=U, solve_ms=solve_ms,
                                ok=bool(self._solver.stats()["success"]))


def rti_iterations(rti: AttitudeRTI, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray,
                   n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` of the RTI's Gauss-Newton SQP iterations on one problem, from the reference with
    ``X_0 = xa0``, each linearised at the previous iterate (not shifted): ``(X (N+1, 7), U (N, 4))``."""
    X, U = X_ref.copy(), U_ref.copy()
    X[0] = xa0
    for _ in range(n):
        X, U, _, _ = evaluate(rti.solver.function, xa0, X_ref, U_ref, X, U)
    return X, U
