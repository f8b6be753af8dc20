"""The attitude stage: eq. 9-11 solved by the real-time iteration (RTI) on the fast grid h_a.

Model: the rotational rows of eq. 3 (:func:`model.quadrotor.attitude_dynamics`), RK4 with step
h_a. Decision variables ``(q, Omega)_0..N`` and ``(F, tau)_0..N-1``; ``x_0`` is fixed to the
measured attitude (eq. 10b); the motor box of eq. 10d; cost eq. 11 with ``Q_a`` on
``q_ref^-1 q (w, x, y, z)`` and ``R_a`` on ``u - u_ref``, summed over k = 0..N-1 (no terminal
term, as in the paper).

One RTI step (Diehl et al. 2005, Gros et al. 2016) is a single Gauss-Newton SQP iteration of
the multiple-shooting problem, linearised around the previous solution shifted by one
sample. The QP is condensed (the states, gaps included, are eliminated: x_0 is fixed) to the
``4 N`` control increments. The whole step -- linearisation, condensing, the QP, the expansion
and the shift to the next sample -- is one function (:func:`rti_function`), run one of two ways
(``[attitude] solver``):

* ``daqp`` (default): the function with DAQP (a dual active-set solver for dense QPs) generated as
  C, compiled and cached (:mod:`model.codegen`), called once per step through ctypes on buffers
  allocated once: no CasADi call and no work-vector allocation per step;
* ``qpoases``: the function with qpOASES, evaluated by CasADi, as in the paper.

Both solve the same QP exactly (active-set methods): the two agree to rounding (tested to 1e-12),
and the compiled function agrees with CasADi evaluating the same DAQP function bit for bit.

This module imports no transport. The IPOPT solution of eq. 10 to convergence, which the
tests cross-check the RTI against, lives with the tests (``tests/reference_solvers.py``).
"""

from __future__ import annotations

import contextlib
import functools
import io
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from foundation.config import Airframe, AttitudeStage
from model import codegen, quadrotor


@dataclass(frozen=True)
class AttitudeSolution:
    """One RTI step of the attitude stage."""

    u: np.ndarray  #: (4,) control to apply now: F (N), tau (N m)
    X: np.ndarray  #: (N+1, 7) predicted (q, Omega)
    U: np.ndarray  #: (N, 4) predicted controls
    solve_ms: float  #: wall time, ms
    ok: bool  #: the QP returned a finite, feasible step


#: above this N_a the compiled RTI condenses stage by stage (:func:`_folded_qp_data`): the straight-line
#: condensing's generated code grows as N_a^3 (37 MB of C at N_a = 40), the folded one's as N_a
FOLD_ABOVE = 10


def rti_function(airframe: Airframe, cfg: AttitudeStage, qp_solver: str = "qpoases",
                 folded: bool = False) -> ca.Function:
    """One RTI step as a CasADi function with the QP solved by ``qp_solver`` (``qpoases``, ``daqp``):
    ``rti_step(xa0, Xh, Uh, Xr, Ur) -> (X, U, X_shift, U_shift)`` with states ``(7, N+1)`` and
    controls ``(4, N)`` column by column: the new iterate and the next sample's linearisation point.
    ``folded``: condense the QP stage by stage in a loop (:func:`_folded_qp_data`) instead of in one
    straight-line expression; the same QP up to rounding."""
    N, nx, nu = cfg.N, quadrotor.NXA, quadrotor.NU
    fa = quadrotor.rk4(quadrotor.attitude_dynamics(airframe), cfg.h, 1, name="attitude_rk4")
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    A_fn = ca.Function("AB", [x, u], [fa(x, u), ca.jacobian(fa(x, u), x), ca.jacobian(fa(x, u), u)])
    A_con = motor_box_matrix(airframe, N)
    nU = nu * N
    qp_data = _folded_qp_data(airframe, cfg, A_fn) if folded else _qp_data(airframe, cfg, A_fn)

    opts: dict[str, Any] = {"error_on_fail": False}
    if qp_solver == "qpoases":
        opts.update({"printLevel": "none", "sparse": False})
    # qpOASES prints its licence banner (through CasADi's output stream) when created
    with contextlib.redirect_stdout(io.StringIO()):
        qp = ca.conic("rti_qp", qp_solver, {"h": ca.Sparsity.dense(nU, nU), "a": ca.Sparsity.dense(N * nu, nU)},
                      opts)
    # One MX function: QP data -> the QP solver -> new iterate.
    m_xa0, m_Xh, m_Uh = ca.MX.sym("xa0", nx), ca.MX.sym("Xh", nx, N + 1), ca.MX.sym("Uh", nu, N)
    m_Xr, m_Ur = ca.MX.sym("Xr", nx, N + 1), ca.MX.sym("Ur", nu, N)
    mH, mg, mlba, muba, mS, ms = qp_data(m_xa0, m_Xh, m_Uh, m_Xr, m_Ur)
    sol = qp(h=mH, g=mg, a=ca.DM(A_con), lba=mlba, uba=muba)
    dU = sol["x"]
    dX = [ms[:, k] + ca.mtimes(mS[:, k * nU:(k + 1) * nU], dU) for k in range(N + 1)]
    Xnew = ca.horzcat(*dX) + m_Xh
    Unew = m_Uh + ca.reshape(dU, nu, N)
    # ... and the next sample's linearisation point: the new iterate shifted by one sample
    Xshift = ca.horzcat(Xnew[:, 1:], fa(Xnew[:, N], Unew[:, N - 1]))
    Ushift = ca.horzcat(Unew[:, 1:], Unew[:, N - 1])
    return ca.Function(f"qc_attitude_rti_{qp_solver}", [m_xa0, m_Xh, m_Uh, m_Xr, m_Ur],
                       [Xnew, Unew, Xshift, Ushift], ["xa0", "Xh", "Uh", "Xr", "Ur"], ["X", "U", "Xs", "Us"])


def _qp_data(airframe: Airframe, cfg: AttitudeStage, A_fn: ca.Function) -> ca.Function:
    """The condensed QP ``(xa0, Xh, Uh, Xr, Ur) -> (H, g, lba, uba, [S_0..S_N], [s_0..s_N])``, one
    straight-line SX expression (the paper's RTI, what the regression trajectories were recorded with)."""
    N, nx, nu = cfg.N, quadrotor.NXA, quadrotor.NU
    xa0 = ca.SX.sym("xa0", nx)
    Xh = ca.SX.sym("Xh", nx, N + 1)
    Uh = ca.SX.sym("Uh", nu, N)
    Xr = ca.SX.sym("Xr", nx, N + 1)
    Ur = ca.SX.sym("Ur", nu, N)
    sq = ca.DM(np.sqrt(cfg.Q))
    sr = ca.DM(np.sqrt(cfg.R))

    # Affine state increments dX_k = S_k dU + s_k, starting from the fixed initial state.
    nU = nu * N
    S = ca.SX.zeros(nx, nU)
    s = xa0 - Xh[:, 0]
    S_list, s_list = [S], [s]
    res0 = []  # residuals at the linearisation point
    jac = []  # their Jacobians w.r.t. dU (condensed)
    for k in range(N):
        xk, uk = Xh[:, k], Uh[:, k]
        rq = sq * quadrotor.quat_error(xk[0:4], Xr[0:4, k])
        Jq = ca.jacobian(rq, xk)
        ru = sr * (uk - Ur[:, k])
        Eu = ca.SX.zeros(nu, nU)
        Eu[:, k * nu:(k + 1) * nu] = ca.diag(sr)
        res0 += [rq + ca.mtimes(Jq, s), ru]
        jac += [ca.mtimes(Jq, S), Eu]
        xn, Ak, Bk = A_fn(xk, uk)
        gap = xn - Xh[:, k + 1]
        Bfull = ca.SX.zeros(nx, nU)
        Bfull[:, k * nu:(k + 1) * nu] = Bk
        S = ca.mtimes(Ak, S) + Bfull
        s = ca.mtimes(Ak, s) + gap
        S_list.append(S)
        s_list.append(s)
    r0 = ca.vertcat(*res0)
    J = ca.vertcat(*jac)
    H = ca.mtimes(J.T, J)
    g = ca.mtimes(J.T, r0)
    A_con = motor_box_matrix(airframe, N)
    su = ca.mtimes(ca.DM(A_con), ca.vec(Uh))
    return ca.Function("rti_qp_data", [xa0, Xh, Uh, Xr, Ur],
                       [ca.densify(H), g, -su, 1 - su, ca.horzcat(*S_list), ca.horzcat(*s_list)])


def _folded_qp_data(airframe: Airframe, cfg: AttitudeStage, A_fn: ca.Function) -> ca.Function:
    """:func:`_qp_data` condensed stage by stage: one SX stage function carries ``(S_k, s_k)`` through a
    ``mapaccum`` loop and returns each stage's condensed residual Jacobian; ``H = J' J`` and
    ``g = J' r`` are two matrix products after the loop. The same QP, the operations in another order."""
    N, nx, nu = cfg.N, quadrotor.NXA, quadrotor.NU
    nU = nu * N
    sq = ca.DM(np.sqrt(cfg.Q))
    R = np.asarray(cfg.R)
    S, s = ca.SX.sym("S", nx, nU), ca.SX.sym("s", nx)
    xk, uk, xk1, xrk = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("x1", nx), ca.SX.sym("xr", nx)
    ek = ca.SX.sym("e", 1, N)  # the stage as a one-hot row: places B_k at its columns
    rq = sq * quadrotor.quat_error(xk[0:4], xrk[0:4])
    Jq = ca.jacobian(rq, xk)
    xn, Ak, Bk = A_fn(xk, uk)
    stage = ca.Function("rti_stage", [S, s, xk, uk, xk1, xrk, ek],
                        [ca.mtimes(Ak, S) + ca.kron(ek, Bk), ca.mtimes(Ak, s) + xn - xk1,
                         ca.mtimes(Jq, S).T, rq + ca.mtimes(Jq, s)])
    fold = stage.mapaccum("rti_fold", N, 2)
    xa0 = ca.MX.sym("xa0", nx)
    Xh, Uh = ca.MX.sym("Xh", nx, N + 1), ca.MX.sym("Uh", nu, N)
    Xr, Ur = ca.MX.sym("Xr", nx, N + 1), ca.MX.sym("Ur", nu, N)
    s0 = xa0 - Xh[:, 0]
    S_all, s_all, JT, r = fold(ca.MX.zeros(nx, nU), s0, Xh[:, :N], Uh, Xh[:, 1:], Xr[:, :N],
                              ca.reshape(ca.DM.eye(N), 1, N * N))
    Rd = ca.DM(np.tile(R, N))
    H = ca.mtimes(JT, JT.T) + ca.diag(Rd)
    g = ca.mtimes(JT, ca.vec(r)) + Rd * ca.vec(Uh - Ur)
    su = ca.mtimes(ca.DM(motor_box_matrix(airframe, N)), ca.vec(Uh))
    return ca.Function("rti_qp_data", [xa0, Xh, Uh, Xr, Ur],
                       [ca.densify(H), g, -su, 1 - su, ca.horzcat(ca.MX.zeros(nx, nU), S_all),
                        ca.horzcat(s0, s_all)])


@functools.lru_cache(maxsize=8)
def _compiled_rti(airframe: Airframe, cfg: AttitudeStage) -> tuple[Path | None, ca.Function]:
    """The compiled library of the DAQP RTI step and its function (generated once per process)."""
    fn = rti_function(airframe, cfg, "daqp", folded=cfg.N > FOLD_ABOVE)
    return codegen.compile_functions("qc_attitude_rti", [fn], solvers=["daqp"]), fn


def motor_box_matrix(airframe: Airframe, N: int) -> np.ndarray:
    """``blockdiag(M^-1 / omega_max^2)`` over the horizon: ``0 <= A vec(U) <= 1`` is eq. 10d."""
    return np.kron(np.eye(N), quadrotor.inverse_drive_map(airframe) / airframe.omega_max**2)


class AttitudeRTI:
    """Real-time iteration for eq. 10; ``step(xa0, X_ref, U_ref)`` gives the control to apply."""

    def __init__(self, airframe: Airframe, cfg: AttitudeStage) -> None:
        self.airframe = airframe
        self.cfg = cfg
        N, nx, nu = cfg.N, quadrotor.NXA, quadrotor.NU
        self.N = N
        self._A_con = motor_box_matrix(airframe, N)
        self.solver = cfg.solver
        self._compiled: codegen.GeneratedFunction | None = None
        if cfg.solver == "daqp":
            so, self.function = _compiled_rti(airframe, cfg)
            fn = codegen.load(so, [self.function])[self.function.name()]
            self._compiled = fn
            # (7, N+1) column-major is (N+1, 7) row-major: the buffers in the step's layout
            self._b_xa0 = fn.inputs[0]
            self._b_Xh, self._b_Uh = fn.inputs[1].reshape(N + 1, nx), fn.inputs[2].reshape(N, nu)
            self._b_Xr, self._b_Ur = fn.inputs[3].reshape(N + 1, nx), fn.inputs[4].reshape(N, nu)
            self._b_X, self._b_U = fn.outputs[0].reshape(N + 1, nx), fn.outputs[1].reshape(N, nu)
            self._b_Xs, self._b_Us = fn.outputs[2].reshape(N + 1, nx), fn.outputs[3].reshape(N, nu)
            self._b_box = np.empty(N * nu)
        else:
            self.function = rti_function(airframe, cfg, cfg.solver)
            with contextlib.redirect_stdout(io.StringIO()):  # qpOASES' banner again when its memory is made
                self.function(np.r_[1.0, np.zeros(nx - 1)], np.zeros((nx, N + 1)), np.zeros((nu, N)),
                              np.zeros((nx, N + 1)), np.zeros((nu, N)))
        self._warm = False
        self._Xh: np.ndarray | None = None
        self._Uh: np.ndarray | None = None

    # -- warm start ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous solution (the next step linearises around the reference)."""
        self._warm = False
        self._Xh = self._Uh = None

    def _guess(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._Xh is None or self._Uh is None:
            X = X_ref.copy()
            X[0] = xa0
            return X, U_ref.copy()
        return self._Xh, self._Uh

    def feasible(self, U: np.ndarray, tol: float = 1e-7) -> bool:
        """Every control of ``U`` (N, 4) is inside the motor box (tolerance in omega_max^2)."""
        s = self._A_con @ U.reshape(-1)
        return bool(np.all(np.isfinite(s)) and s.min() >= -tol and s.max() <= 1 + tol)

    # -- the RTI ------------------------------------------------------------------------------------
    def _iterate(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, X: np.ndarray,
                 U: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The new iterate and, shifted by one sample, the next linearisation point (one call)."""
        out = self.function(xa0, X.T, U.T, X_ref.T, U_ref.T)
        return tuple(np.asarray(o).T.copy() for o in out)  # type: ignore[return-value]

    def iterate(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, X: np.ndarray,
                U: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One RTI iteration from the linearisation point ``(X (N+1, 7), U (N, 4))``, by this RTI's
        own path (compiled or CasADi): ``(X, U, X_shift, U_shift)``; the warm start is not touched."""
        fn = self._compiled
        if fn is None:
            return self._iterate(xa0, X_ref, U_ref, X, U)
        warm = self._b_Xh.copy(), self._b_Uh.copy()  # the buffers hold step()'s warm start
        self._b_xa0[:] = xa0
        self._b_Xh[:], self._b_Uh[:] = X, U
        self._b_Xr[:], self._b_Ur[:] = X_ref, U_ref
        failed = fn.run() != 0
        self._b_Xh[:], self._b_Uh[:] = warm
        if failed:
            nan = np.full_like
            return nan(self._b_X, np.nan), nan(self._b_U, np.nan), nan(self._b_Xs, np.nan), nan(self._b_Us, np.nan)
        return self._b_X.copy(), self._b_U.copy(), self._b_Xs.copy(), self._b_Us.copy()

    def step(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray) -> AttitudeSolution:
        """One RTI step from the measured attitude ``xa0 = (q, Omega)``.

        ``X_ref (N+1, 7)`` and ``U_ref (N, 4)`` are the resampled position-stage trajectory.
        If the QP fails (non-finite or infeasible step) the reference control, saturated to
        the motor box, is returned with ``ok=False`` and the warm start is dropped.
        """
        if self._compiled is not None:
            return self._step_compiled(xa0, X_ref, U_ref)
        xa0 = np.asarray(xa0, dtype=float).reshape(-1)
        if xa0.shape != (quadrotor.NXA,) or not np.all(np.isfinite(xa0)):
            raise ValueError(f"attitude stage: state {xa0!r} is not 7 finite numbers (q, Omega)")
        t0 = time.perf_counter()
        Xg, Ug = self._guess(xa0, X_ref, U_ref)
        X, U, X_next, U_next = self._iterate(xa0, X_ref, U_ref, Xg, Ug)
        ok = bool(np.all(np.isfinite(X))) and self.feasible(U)
        if ok:
            self._Xh, self._Uh = X_next, U_next
        else:
            self.reset()
            U = np.tile(saturate(self.airframe, U_ref[0]), (self.N, 1))
        solve_ms = (time.perf_counter() - t0) * 1e3
        return AttitudeSolution(u=U[0].copy(), X=X, U=U, solve_ms=solve_ms, ok=ok)

    def _step_compiled(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray) -> AttitudeSolution:
        """:meth:`step` on the compiled function: one ctypes call on buffers allocated once."""
        t0 = time.perf_counter()
        b = self._b_xa0
        b[:] = xa0  # any 7-vector shape; a wrong size raises here
        if not all(map(math.isfinite, b.tolist())):
            raise ValueError(f"attitude stage: state {xa0!r} is not 7 finite numbers (q, Omega)")
        self._b_Xr[:] = X_ref
        self._b_Ur[:] = U_ref
        if not self._warm:
            self._b_Xh[:] = X_ref
            self._b_Xh[0] = b
            self._b_Uh[:] = U_ref
        rc = self._compiled.run()  # type: ignore[union-attr]
        X, U = self._b_X, self._b_U
        box = np.dot(self._A_con, self._b_U.reshape(-1), out=self._b_box)
        # a NaN or inf in the box fails one of its bounds (NaN compares false), so only X needs its own check
        ok = rc == 0 and math.isfinite(float(X.sum())) and box.min() >= -1e-7 and box.max() <= 1 + 1e-7
        if ok:
            self._b_Xh[:], self._b_Uh[:] = self._b_Xs, self._b_Us
            self._warm = True
            sol_X, sol_U = X.copy(), U.copy()
        else:
            self.reset()
            sol_X, sol_U = X.copy(), np.tile(saturate(self.airframe, U_ref[0]), (self.N, 1))
        solve_ms = (time.perf_counter() - t0) * 1e3
        return AttitudeSolution(u=sol_U[0].copy(), X=sol_X, U=sol_U, solve_ms=solve_ms, ok=ok)


def saturate(airframe: Airframe, u: np.ndarray) -> np.ndarray:
    """Project ``u = (F, tau)`` into the motor box by saturating each motor's omega^2."""
    minv = quadrotor.inverse_drive_map(airframe)
    s = np.clip(minv @ np.asarray(u, dtype=float), 0.0, airframe.omega_max**2)
    return quadrotor.drive_map(airframe) @ s
