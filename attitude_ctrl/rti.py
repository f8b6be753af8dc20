"""The attitude stage's real-time iteration (RTI): eq. 9-11 transcribed into one QP per sample.

One RTI step (Diehl et al. 2005, Gros et al. 2016) is a single Gauss-Newton SQP iteration of the
multiple-shooting problem declared in :class:`attitude_ctrl.problem.AttitudeProblem`, linearised
around the previous solution shifted by one sample. The QP is condensed (the states, gaps included,
are eliminated: x_0 is fixed) to the ``4 N`` control increments. The whole step -- linearisation,
condensing, the QP, the expansion and the shift to the next sample -- is one function
(:func:`rti_function`), built here once for every QP solver; the strategies of
:mod:`attitude_ctrl.solvers` run it (``[attitude] solver``):

* ``daqp`` (default): the function with DAQP (a dual active-set solver for dense QPs) generated as
  C, compiled and cached (:mod:`model.codegen`), called once per step through ctypes on buffers
  allocated once: no CasADi call and no work-vector allocation per step;
* ``qpoases``: the function with qpOASES, evaluated by CasADi, as in the paper.

Both solve the same QP exactly (active-set methods): the two agree to rounding (tested to 1e-12),
and the compiled function agrees with CasADi evaluating the same DAQP function bit for bit.

:class:`AttitudeRTI` puts the problem and the chosen strategy together. This module imports no
transport. The IPOPT solution of eq. 10 to convergence, which the tests cross-check the RTI
against, lives with the tests (``tests/reference_solvers.py``).
"""

from __future__ import annotations

import contextlib
import io
from typing import Any

import casadi as ca
import numpy as np

from attitude_ctrl.problem import AttitudeProblem, AttitudeSolution, AttitudeSolver
from foundation import strategies
from foundation.config import Airframe, AttitudeStage
from model import quadrotor

#: the package of the strategies, one module per QP solver (:mod:`attitude_ctrl.solvers`)
SOLVERS = "attitude_ctrl.solvers"


def rti_function(problem: AttitudeProblem, qp_solver: str, folded: bool = False,
                 options: dict[str, Any] | None = None) -> ca.Function:
    """One RTI step of ``problem`` as a CasADi function with the QP solved by the ``conic`` plugin
    ``qp_solver`` (``qpoases``, ``daqp``) with ``options``:
    ``rti_step(xa0, Xh, Uh, Xr, Ur) -> (X, U, X_shift, U_shift)`` with states ``(7, N+1)`` and
    controls ``(4, N)`` column by column: the new iterate and the next sample's linearisation point.
    ``folded``: condense the QP stage by stage in a loop (:func:`_folded_qp_data`) instead of in one
    straight-line expression; the same QP up to rounding."""
    N, nx, nu = problem.N, quadrotor.NXA, quadrotor.NU
    fa = problem.sim
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    A_fn = ca.Function("AB", [x, u], [fa(x, u), ca.jacobian(fa(x, u), x), ca.jacobian(fa(x, u), u)])
    A_con = problem.motor_box
    nU = nu * N
    qp_data = _folded_qp_data(problem, A_fn) if folded else _qp_data(problem, A_fn)

    # qpOASES prints its licence banner (through CasADi's output stream) when created
    with contextlib.redirect_stdout(io.StringIO()):
        qp = ca.conic("rti_qp", qp_solver, {"h": ca.Sparsity.dense(nU, nU), "a": ca.Sparsity.dense(N * nu, nU)},
                      {"error_on_fail": False, **(options or {})})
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


def _qp_data(problem: AttitudeProblem, A_fn: ca.Function) -> ca.Function:
    """The condensed QP ``(xa0, Xh, Uh, Xr, Ur) -> (H, g, lba, uba, [S_0..S_N], [s_0..s_N])``, one
    straight-line SX expression (the paper's RTI, what the regression trajectories were recorded with)."""
    N, nx, nu = problem.N, quadrotor.NXA, quadrotor.NU
    xa0 = ca.SX.sym("xa0", nx)
    Xh = ca.SX.sym("Xh", nx, N + 1)
    Uh = ca.SX.sym("Uh", nu, N)
    Xr = ca.SX.sym("Xr", nx, N + 1)
    Ur = ca.SX.sym("Ur", nu, N)
    sr = problem.control_weights

    # Affine state increments dX_k = S_k dU + s_k, starting from the fixed initial state.
    nU = nu * N
    S = ca.SX.zeros(nx, nU)
    s = xa0 - Xh[:, 0]
    S_list, s_list = [S], [s]
    res0 = []  # residuals at the linearisation point
    jac = []  # their Jacobians w.r.t. dU (condensed)
    for k in range(N):
        xk, uk = Xh[:, k], Uh[:, k]
        rq = problem.attitude_residual(xk, Xr[:, k])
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
    su = ca.mtimes(ca.DM(problem.motor_box), ca.vec(Uh))
    return ca.Function("rti_qp_data", [xa0, Xh, Uh, Xr, Ur],
                       [ca.densify(H), g, -su, 1 - su, ca.horzcat(*S_list), ca.horzcat(*s_list)])


def _folded_qp_data(problem: AttitudeProblem, A_fn: ca.Function) -> ca.Function:
    """:func:`_qp_data` condensed stage by stage: one SX stage function carries ``(S_k, s_k)`` through a
    ``mapaccum`` loop and returns each stage's condensed residual Jacobian; ``H = J' J`` and
    ``g = J' r`` are two matrix products after the loop. The same QP, the operations in another order."""
    N, nx, nu = problem.N, quadrotor.NXA, quadrotor.NU
    nU = nu * N
    R = np.asarray(problem.cfg.R)  # sqrt(R_a)' sqrt(R_a), as the Hessian's control block
    S, s = ca.SX.sym("S", nx, nU), ca.SX.sym("s", nx)
    xk, uk, xk1, xrk = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("x1", nx), ca.SX.sym("xr", nx)
    ek = ca.SX.sym("e", 1, N)  # the stage as a one-hot row: places B_k at its columns
    rq = problem.attitude_residual(xk, xrk)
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
    su = ca.mtimes(ca.DM(problem.motor_box), ca.vec(Uh))
    return ca.Function("rti_qp_data", [xa0, Xh, Uh, Xr, Ur],
                       [ca.densify(H), g, -su, 1 - su, ca.horzcat(ca.MX.zeros(nx, nU), S_all),
                        ca.horzcat(s0, s_all)])


def evaluate(function: ca.Function, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, X: np.ndarray,
             U: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The RTI step ``function`` evaluated by CasADi from the linearisation point ``(X (N+1, 7), U (N, 4))``:
    the new iterate and, shifted by one sample, the next linearisation point (one call)."""
    out = function(xa0, X.T, U.T, X_ref.T, U_ref.T)
    return tuple(np.asarray(o).T.copy() for o in out)  # type: ignore[return-value]


class AttitudeRTI:
    """Real-time iteration for eq. 10 by ``[attitude] solver``; ``step(xa0, X_ref, U_ref)`` gives the
    control to apply."""

    def __init__(self, airframe: Airframe, cfg: AttitudeStage) -> None:
        self.problem = AttitudeProblem(airframe, cfg)
        self.N = cfg.N
        #: the strategy (:class:`attitude_ctrl.problem.AttitudeSolver`)
        self.solver: AttitudeSolver = strategies.solver(SOLVERS, cfg.solver)(self.problem)

    def step(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray) -> AttitudeSolution:
        """One RTI step from the measured attitude ``xa0 = (q, Omega)``.

        ``X_ref (N+1, 7)`` and ``U_ref (N, 4)`` are the resampled position-stage trajectory.
        If the QP fails (non-finite or infeasible step) the reference control, saturated to
        the motor box, is returned with ``ok=False`` and the warm start is dropped.
        """
        return self.solver.step(xa0, X_ref, U_ref)

    def iterate(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, X: np.ndarray,
                U: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One RTI iteration from the linearisation point ``(X (N+1, 7), U (N, 4))``, by this RTI's
        own path (compiled or CasADi): ``(X, U, X_shift, U_shift)``; the warm start is not touched."""
        return self.solver.iterate(xa0, X_ref, U_ref, X, U)

    def reset(self) -> None:
        """Forget the previous solution (the next step linearises around the reference)."""
        self.solver.reset()

    def feasible(self, U: np.ndarray, tol: float = 1e-7) -> bool:
        """Every control of ``U`` (N, 4) is inside the motor box (tolerance in omega_max^2)."""
        return self.problem.feasible(U, tol)
