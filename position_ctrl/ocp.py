"""The position stage: the NMPC of eq. 5-7 over the full model, on the slow grid h_p.

Multiple shooting with RK4 (step h_p) of :func:`model.quadrotor.dynamics`; decision variables
``X (N+1 x 13)`` and ``U (N x 4)``; motor box ``0 <= M^-1 u / omega_max^2 <= 1`` (eq. 5d,
scaled); stage cost eq. 7 with the 10-entry ``Q_p`` read as weights on
``[p - p_ref, q_ref^-1 q (w, x, y, z), Omega - Omega_ref]`` (see
:class:`foundation.config.PositionStage`); terminal cost ``Omega_N' Q_pN Omega_N``.

Three solvers behind the one :class:`PositionOCP` interface, chosen by ``[position] solver``
(docs/solvers.md has the measurements):

* ``ipopt``: IPOPT (MUMPS) as in the paper, warm-started from the previous solution shifted by
  one sample; the reference of Table 2 and of the pinned regression trajectories;
* ``fatrop``: the same NLP to fatrop, whose structure detection needs it laid out stage by
  stage (:func:`_stagewise_layout`); the trajectories agree with IPOPT's to the solver tolerance;
* ``sqp_rti``: the real-time iteration, one Gauss-Newton QP per sample solved by HPIPM, the whole
  step compiled to C (:mod:`position_ctrl.sqp_rti`).

This module imports no transport: :meth:`PositionOCP.step` is a pure function of the state
and the reference (plus the warm start it keeps).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from foundation.config import Airframe, PositionStage
from foundation.errors import RunError
from foundation.state import Prediction
from model import quadrotor
from position_ctrl.sqp_rti import SqpRti


class SolverError(RunError):
    """A stage could not produce a control (non-finite input, solver breakdown)."""


@dataclass(frozen=True)
class SolveInfo:
    """How the last solve went (the solver's own report)."""

    status: str  #: solver return status
    iterations: int
    success: bool


class PositionOCP:
    """Eq. 5-7 solved by ``[position] solver``; ``step(x0, X_ref, U_ref)`` returns the trajectory as a
    :class:`foundation.state.Prediction`; :attr:`info` says how the solver fared."""

    def __init__(self, airframe: Airframe, cfg: PositionStage) -> None:
        self.airframe = airframe
        self.cfg = cfg
        N, nx, nu = cfg.N, quadrotor.NX, quadrotor.NU
        self.N = N
        self.info: SolveInfo | None = None
        #: the real-time iteration, when ``solver = "sqp_rti"`` (then no NLP is built)
        self.rti: SqpRti | None = SqpRti(airframe, cfg) if cfg.solver == "sqp_rti" else None
        if self.rti is not None:
            return
        f = quadrotor.dynamics(airframe)
        fd = quadrotor.rk4(f, cfg.h, 1, name="position_rk4")
        x_sym = ca.SX.sym("x", nx)
        u_sym = ca.SX.sym("u", nu)
        step = ca.Function("f_p", [x_sym, u_sym], [fd(x_sym, u_sym, ca.SX.zeros(quadrotor.ND))])

        X = ca.SX.sym("X", nx, N + 1)
        U = ca.SX.sym("U", nu, N)
        x0 = ca.SX.sym("x0", nx)
        Xr = ca.SX.sym("Xr", nx, N + 1)
        Ur = ca.SX.sym("Ur", nu, N)

        Qw = ca.DM(cfg.Q)
        Rw = ca.DM(cfg.R)
        QN = ca.DM(cfg.Q_N)
        minv = ca.DM(quadrotor.inverse_drive_map(airframe) / airframe.omega_max**2)

        cost: ca.SX = ca.SX(0)
        g = [X[:, 0] - x0]
        for k in range(N):
            xk, xr = X[:, k], Xr[:, k]
            e = ca.vertcat(xk[quadrotor.P] - xr[quadrotor.P], quadrotor.quat_error(xk[quadrotor.Q], xr[quadrotor.Q]),
                           xk[quadrotor.W] - xr[quadrotor.W])
            du = U[:, k] - Ur[:, k]
            cost += ca.sumsqr(ca.sqrt(Qw) * e) + ca.sumsqr(ca.sqrt(Rw) * du)
            g.append(step(xk, U[:, k]) - X[:, k + 1])
        cost += ca.sumsqr(ca.sqrt(QN) * X[quadrotor.W, N])
        g_dyn = ca.vertcat(*g)
        g_motor = ca.vec(ca.mtimes(minv, U))
        n_dyn = g_dyn.numel()
        n_motor = g_motor.numel()
        w = ca.vertcat(ca.vec(X), ca.vec(U))
        g_all = ca.vertcat(g_dyn, g_motor)
        lbg = np.zeros(n_dyn + n_motor)
        ubg = np.concatenate([np.zeros(n_dyn), np.ones(n_motor)])
        opts: dict[str, Any] = {"print_time": False}
        #: solver order of the decision variables as indices into ``[vec(X), vec(U)]`` (None: that order)
        self._perm: np.ndarray | None = None
        if cfg.solver == "ipopt":
            opts.update({
                "ipopt.print_level": 0,
                "ipopt.sb": "yes",
                "ipopt.tol": cfg.tol,
                "ipopt.max_iter": cfg.max_iter,
                "ipopt.linear_solver": "mumps",
                "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": 1e-6,
                "ipopt.warm_start_mult_bound_push": 1e-6,
                "ipopt.mu_init": 1e-3,
                "ipopt.bound_relax_factor": 0.0,
            })
        else:
            self._perm, rows, sign, equality = _stagewise_layout(N, nx, nu)
            w, lbg, ubg = w[self._perm.tolist()], lbg[rows], ubg[rows]
            g_all = g_all[rows.tolist()] * ca.DM(sign)
            opts.update({
                "structure_detection": "auto",
                "equality": equality,
                "fatrop.print_level": 0,
                "fatrop.tol": cfg.tol,
                "fatrop.max_iter": cfg.max_iter,
            })
        nlp = {"x": w, "p": ca.vertcat(x0, ca.vec(Xr), ca.vec(Ur)), "f": cost, "g": g_all}
        self._solver = ca.nlpsol("position_ocp", cfg.solver, nlp, opts)
        self._lbg, self._ubg = lbg, ubg
        self._w0: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the warm start (the next solve starts from the reference)."""
        if self.rti is not None:
            self.rti.reset()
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

    def step(self, x0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, tick: int = 0) -> Prediction:
        """Solve eq. 5 from state ``x0`` (measured at ``tick``) for the reference
        ``(X_ref (N+1, 13), U_ref (N, 4))``."""
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (quadrotor.NX,) or not np.all(np.isfinite(x0)):
            raise SolverError(f"position stage: state {x0!r} is not 13 finite numbers")
        if X_ref.shape != (self.N + 1, quadrotor.NX) or U_ref.shape != (self.N, quadrotor.NU):
            raise SolverError(f"position stage: reference shapes {X_ref.shape}, {U_ref.shape} do not match "
                              f"N = {self.N}")
        if not (np.all(np.isfinite(X_ref)) and np.all(np.isfinite(U_ref))):
            raise SolverError("position stage: reference is not finite")
        if self.rti is not None:
            pred, status, iterations, success = self.rti.step(x0, X_ref, U_ref, tick)
            self.info = SolveInfo(status=status, iterations=iterations, success=success)
            return pred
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
        self.info = SolveInfo(status=str(stats["return_status"]), iterations=int(stats.get("iter_count", -1)),
                              success=bool(stats["success"]))
        return Prediction(tick, 0, self.cfg.h, x0, X, U, solve_ms)


def _stagewise_layout(N: int, nx: int, nu: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[bool]]:
    """The ordering fatrop's ``structure_detection = "auto"`` needs, for the NLP built above.

    Returns ``(cols, rows, sign, equality)``:

    * ``cols``: the decision variables stage by stage, ``x_0, u_0, x_1, u_1, ..., x_N``, as
      indices into ``[vec(X), vec(U)]``;
    * ``rows``: the constraint rows stage by stage, each stage opening with its gap-closing
      rows and followed by its other rows -- ``dyn_0, x_0 - x0, motor_0, dyn_1, motor_1, ...,
      dyn_{N-1}, motor_{N-1}`` -- as indices into ``[x_0 - x0, dyn_0, ..., dyn_{N-1},
      motor_0, ..., motor_{N-1}]``;
    * ``sign``: per reordered row, -1 on the dynamics, which fatrop wants as
      ``x_{k+1} - F(x_k, u_k)`` (the NLP has ``F(x_k, u_k) - x_{k+1}``), +1 elsewhere;
    * ``equality``: per reordered row, true for the dynamics and the initial state, false for
      the motor box.
    """
    n_dyn = nx * (N + 1)
    cols: list[np.ndarray] = []
    rows: list[np.ndarray] = []
    sign: list[float] = []
    equality: list[bool] = []
    for k in range(N):
        cols += [k * nx + np.arange(nx), n_dyn + k * nu + np.arange(nu)]
        rows.append((k + 1) * nx + np.arange(nx))  # dyn_k: gap-closing
        if k == 0:
            rows.append(np.arange(nx))  # the initial state: an equality path constraint of stage 0
        rows.append(n_dyn + k * nu + np.arange(nu))  # motor box of u_k
        n_eq = 2 * nx if k == 0 else nx
        sign += [-1.0] * nx + [1.0] * (n_eq - nx + nu)
        equality += [True] * n_eq + [False] * nu
    cols.append(N * nx + np.arange(nx))
    return np.concatenate(cols), np.concatenate(rows), np.array(sign), equality


def _unpermute(w: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """``w`` in solver order (``w[i]`` is entry ``perm[i]`` of the natural order) -> natural order."""
    out = np.empty_like(w)
    out[perm] = w
    return out
