"""``sqp_rti``: eq. 5-7 by the real-time iteration, one Gauss-Newton SQP step per sample (HPIPM).

The problem of :class:`position_ctrl.problem.PositionProblem` (RK4 of :func:`model.quadrotor.dynamics`
at h_p, the residuals of eq. 7's cost, motor box eq. 5d), transcribed by multiple shooting as the NLP
strategies' (:mod:`position_ctrl.shooting`), solved by the real-time iteration (Diehl et al. 2005; Gros et
al. 2016): around the previous solution shifted by one sample the dynamics are linearised, the
cost's residuals give the Gauss-Newton Hessian ``J' J`` and the gradient ``J' r``, and the QP is
solved by HPIPM, whose Riccati-based interior point method exploits the stage structure (its cost
grows linearly with N). Iterated on a fixed problem, these steps converge to the NLP's solution
(Gauss-Newton SQP with full steps: its fixed points are the NLP's KKT points).

QP variables, stage by stage as HPIPM wants them: ``ds_0, dx_1, ds_1, ..., ds_{N-1}, dx_N``.
``dx_0 = x0 - x_hat_0`` is fixed and eliminated (eq. 5b). Instead of ``du_k`` the QP has the
increments of the scaled squared motor speeds ``s_k = M^-1 u_k / omega_max^2`` (``u = T s``,
``T = omega_max^2 M``, a linear change of variables per stage), so the motor box of eq. 5d is the
simple bound ``0 <= s_hat_k + ds_k <= 1`` and the QP has no general constraints and no state
bounds (:func:`model.codegen.generate`'s ``hpipm_bounds``). Each iteration first solves the QP
without the box (``step_free``: one Riccati recursion); where that solution keeps every motor in
the box it is the boxed QP's solution as well (a convex QP), otherwise the boxed QP is solved.

Everything of one SQP iteration -- RK4 and its Jacobians at every node, the QP's assembly, HPIPM,
the expansion, the shift to the next sample and the checks -- is one generated C function (two:
with and without the box)
(:mod:`model.codegen`: CasADi code generation, gcc, cached by source hash) called through ctypes.
Its outputs besides the iterate: the largest dynamics defect ``|f(x_k, u_k) - x_{k+1}|`` of the
new iterate, the largest residual of the QP solution's linearised dynamics, the largest step,
the motor-box excess, the QP's cost and multiplier sizes.

Checks (issue 9's rule: publish a flagged shifted solution, never an unchecked iterate): an
iteration is accepted if the C function reports success (HPIPM converged), everything is finite,
the QP's linearised dynamics hold to :data:`QP_RESIDUAL_TOL` and the controls stay inside the motor
box to :data:`BOX_TOL`. A warm sample whose iterate is too far off the dynamics to publish (a
quaternion of its states off unit length by more than :data:`QUAT_DRIFT_TOL`, what the prediction's
receivers accept: one Gauss-Newton step from a linearisation point far from a strongly disturbed
state) iterates on, up to ``[position] max_iter`` times, and is refused if it still is. If the first
iteration of a sample is refused, the stage publishes the previous solution shifted by one sample
(before the first solution: the reference) with ``info.success = False`` and uses it as the next
linearisation point. ``[position] sqp_iter`` > 1
runs further SQP iterations on the same sample, stopping early when the largest step is below
``[position] tol``; a refused later iteration keeps the last accepted one. A cold start (the
first sample, or after :meth:`Solver.reset`) iterates up to ``[position] max_iter`` times to that
tolerance, as IPOPT's first solve converges: its prediction is consistent with the dynamics.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from foundation.state import Prediction, Q
from model import codegen, quadrotor
from position_ctrl.problem import PositionProblem, SolveInfo

#: largest residual of the QP solution's linearised dynamics accepted
QP_RESIDUAL_TOL = 1e-6
#: largest excess over the motor box accepted, in units of omega_max^2
BOX_TOL = 1e-6
#: HPIPM's settings (CasADi's names). Its exit tolerances are tighter than the RTI needs, so that
#: iterating converges to the NLP's solution; mu0 suits the scaled QP (fewer IPM iterations).
HPIPM_OPTIONS: dict[str, Any] = {"mode": "speed", "iter_max": 50, "mu0": 1e-2, "res_g_max": 1e-8,
                                  "res_b_max": 1e-10, "res_d_max": 1e-10, "res_m_max": 1e-10,
                                  "itref_corr_max": 0, "warm_start": 0}
#: HPIPM option fields CasADi does not expose: the classical Riccati recursion (the Hessian blocks
#: are positive semi-definite and R positive definite), a little cheaper than the square-root one
HPIPM_FIELDS = {"square_root_alg": "0"}
#: largest ``abs(|q| - 1)`` of a published prediction's states: what its receivers accept
#: (``bridge.messages.PREDICTION_QUAT_NORM_TOL``; tests/test_sqp_rti.py keeps the two equal)
QUAT_DRIFT_TOL = 0.05
#: the solver's inf (CasADi clips infinite bounds to it); only the motor box is bounded here
INF = 1e8
#: with a ground, HPIPM bounds every state of the QP (its interface declares all or none): the steps of the
#: states besides z are bounded by +-this, far beyond any step (m, m/s, 1, rad/s). Infinite bounds (clipped
#: to :data:`INF`) kept HPIPM from meeting its exit test in every sample, and so did 1e3 in a cold start
#: with the ground 3 m up (tests/position_ctrl/test_position_ground.py); 1e2 converges in both
STATE_BOX = 1e2
#: indices of the ``info`` output of the step function
DEFECT, QP_RESIDUAL, STEP, BOX_EXCESS, QP_COST, LAM_A, LAM_X = range(7)


@dataclass(frozen=True)
class SqpFunctions:
    """The CasADi functions of one SQP-RTI (see :func:`build_functions`)."""

    step: ca.Function  #: (x0, Xh, Uh, Xr, Ur) -> (X, U, Xs, Us, info): the QP with the motor box
    step_free: ca.Function  #: the same without the motor box (the equality-constrained QP)
    shift: ca.Function  #: (X, U) -> (Xs, Us)


def build_functions(problem: PositionProblem) -> SqpFunctions:
    """One SQP iteration of eq. 5-7 and the shift by one sample, as CasADi functions.

    ``step(x0, Xh, Uh, Xr, Ur) -> (X, U, Xs, Us, info)``: from the linearisation point
    ``Xh (13, N+1)``, ``Uh (4, N)`` and the reference ``Xr, Ur``, the new iterate ``X, U``, the
    same shifted by one sample ``Xs, Us`` (the last node simulated one more sample from ``X_N``
    with ``U_{N-1}``) and ``info`` (indices :data:`DEFECT` ... :data:`LAM_X`).
    ``step_free``: the same step with the QP's motor box left out; where its solution lies inside
    the box it is the boxed QP's solution too (a convex QP), at the cost of one Riccati recursion.
    ``shift(X, U) -> (Xs, Us)``: the shift alone.
    """
    step, shift = _step_function(problem, bounded=True)
    step_free, _ = _step_function(problem, bounded=False)
    return SqpFunctions(step, step_free, shift)


def _step_function(problem: PositionProblem, bounded: bool) -> tuple[ca.Function, ca.Function]:
    """The SQP step (boxed or not) and the shift. Per-stage work is mapped over the stages and the QP's
    matrices are filled from stacked nonzeros in one operation each, so the generated code stays the
    same size whatever N (the sparsity patterns aside)."""
    N, nx, nu = problem.N, quadrotor.NX, quadrotor.NU
    xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    xr, ur = ca.SX.sym("xr", nx), ca.SX.sym("ur", nu)
    sim = problem.sim
    x_next = sim(xs, us)
    T = ca.DM(problem.drive)  # u = T s
    Tinv = ca.DM(problem.motor_map)  # s = Tinv u
    # one stage k: the linearised dynamics (B w.r.t. s) and the Gauss-Newton blocks of eq. 7's cost
    e = problem.state_residual(xs, xr)
    Je = ca.jacobian(e, xs)
    Rs = ca.DM(np.diag(problem.control_weights)) @ T  # the control residual's Jacobian in s
    stage = ca.Function("position_stage", [xs, us, xr, ur],
                        [x_next, ca.densify(ca.jacobian(x_next, xs)), ca.densify(ca.mtimes(ca.jacobian(x_next, us), T)),
                         ca.densify(ca.mtimes(Je.T, Je)), ca.mtimes(Je.T, e),
                         ca.mtimes(Rs.T, problem.control_residual(us, ur))])
    eN = problem.terminal_residual(xs)
    JN = ca.jacobian(eN, xs)
    terminal = ca.Function("position_terminal", [xs], [ca.densify(ca.mtimes(JN.T, JN)), ca.mtimes(JN.T, eN)])

    x0 = ca.MX.sym("x0", nx)
    Xh, Uh = ca.MX.sym("Xh", nx, N + 1), ca.MX.sym("Uh", nu, N)
    Xr, Ur = ca.MX.sym("Xr", nx, N + 1), ca.MX.sym("Ur", nu, N)
    F, A, B, Q, q, r = stage.map(N)(Xh[:, :N], Uh, Xr[:, :N], Ur)
    QN, qN = terminal(Xh[:, N])
    Sh = ca.mtimes(Tinv, Uh)
    dx0 = x0 - Xh[:, 0]
    gaps = F - Xh[:, 1:]

    # QP variables w = [ds_0, dx_1, ds_1, ..., dx_{N-1}, ds_{N-1}, dx_N]; dx_0 is eliminated.
    # Hessian blockdiag(R_s, Q_1, R_s, ..., Q_{N-1}, R_s, Q_N): its nonzeros block after block
    Hs = np.asarray(Rs.T @ Rs)
    Qv = ca.reshape(Q, nx * nx, N)
    H_sp = ca.diagcat(*([ca.DM.ones(nu, nu)] + [ca.DM.ones(nx, nx), ca.DM.ones(nu, nu)] * (N - 1)
                        + [ca.DM.ones(nx, nx)])).sparsity()
    interior = ca.vertcat(Qv[:, 1:N], ca.repmat(ca.DM(Hs.reshape(-1, order="F")), 1, N - 1))
    H = ca.MX(H_sp, ca.vertcat(ca.DM(Hs.reshape(-1, order="F")), ca.vec(interior), ca.vec(QN)))
    g = ca.vertcat(r[:, 0], ca.vec(ca.vertcat(q[:, 1:N], r[:, 1:N])), qN)
    # linearised dynamics A_k dx_k + B_k ds_k - dx_{k+1} = -gap_k (A_0 dx_0 moved to the right); by
    # columns: ds_k holds B_k, dx_{k+1} holds -1 at gap_k's row and A_{k+1} below it
    sizes = [nu] + [nx, nu] * (N - 1) + [nx]
    rows: list[list[ca.DM]] = []
    for k in range(N):
        blocks = {2 * k: ca.DM.ones(nx, nu), 2 * k + 1: -ca.DM.eye(nx)}
        if k > 0:
            blocks[2 * k - 1] = ca.DM.ones(nx, nx)
        rows.append([blocks.get(j, ca.DM(nx, size)) for j, size in enumerate(sizes)])
    A_sp = ca.blockcat(rows).sparsity()
    Bv = ca.reshape(B, nx * nu, N)
    Av = ca.reshape(ca.vertcat(-ca.MX.ones(1, nx * N), A), (nx + 1) * nx, N)
    Aqp = ca.MX(A_sp, ca.vertcat(ca.vec(ca.vertcat(Bv[:, :N - 1], Av[:, 1:N])), Bv[:, N - 1], -ca.MX.ones(nx)))
    bqp = -ca.vec(gaps) - ca.vertcat(ca.mtimes(A[:, :nx], dx0), ca.MX(nx * (N - 1), 1))
    inf = ca.inf * ca.MX.ones(nx, N)
    gz = problem.ground_z
    if bounded:
        if gz is None:
            lbw, ubw = ca.vec(ca.vertcat(-Sh, -inf)), ca.vec(ca.vertcat(1 - Sh, inf))
        else:  # the ground's rows; HPIPM then bounds every state: the others at +-STATE_BOX, never reached
            far = STATE_BOX * ca.MX.ones(nx, N)
            ubx = ca.vertcat(far[:2, :], gz - Xh[2:3, 1:], far[3:, :])
            lbw, ubw = ca.vec(ca.vertcat(-Sh, -far)), ca.vec(ca.vertcat(1 - Sh, ubx))
    else:
        lbw, ubw = -ca.inf * ca.MX.ones(A_sp.size2()), ca.inf * ca.MX.ones(A_sp.size2())

    qp = ca.conic("position_qp", "hpipm", {"h": H_sp, "a": A_sp},
                  {"N": N, "nx": [0] + [nx] * N, "nu": [nu] * N + [0], "ng": [0] * (N + 1),
                   "hpipm": HPIPM_OPTIONS, "inf": INF, "error_on_fail": False})
    sol = qp(h=H, g=g, a=Aqp, lba=bqp, uba=bqp, lbx=lbw, ubx=ubw)
    dw = sol["x"]
    inner = ca.reshape(dw[nu:nu + (nx + nu) * (N - 1)], nx + nu, N - 1)  # [dx_k; ds_k], k = 1..N-1
    dS = ca.horzcat(dw[:nu], inner[nx:, :])
    dX = ca.horzcat(dx0, inner[:nx, :], dw[nu + (nx + nu) * (N - 1):])
    Xn = Xh + dX
    Sn = Sh + dS
    Un = ca.mtimes(T, Sn)
    defect = ca.mmax(ca.fabs(sim.map(N)(Xn[:, :N], Un) - Xn[:, 1:]))
    qp_res = ca.mmax(ca.fabs(ca.mtimes(Aqp, dw) - bqp))
    step = ca.mmax(ca.fabs(ca.vertcat(ca.vec(dX), ca.vec(dS))))
    box = ca.fmax(0, ca.fmax(-ca.mmin(Sn), ca.mmax(Sn) - 1))
    if gz is not None:  # and how far the track goes below the ground (m): the free QP's solution may
        box = ca.fmax(box, ca.mmax(Xn[2, 1:]) - gz)
    # every output of the QP is used: CasADi 3.8's HPIPM code writes its multipliers unconditionally
    info = ca.vertcat(defect, qp_res, step, box, sol["cost"], ca.mmax(ca.fabs(sol["lam_a"])),
                      ca.mmax(ca.fabs(sol["lam_x"])))
    Xs = ca.horzcat(Xn[:, 1:], sim(Xn[:, N], Un[:, N - 1]))
    Us = ca.horzcat(Un[:, 1:], Un[:, N - 1])
    step_fn = ca.Function("qc_position_sqp" if bounded else "qc_position_sqp_free", [x0, Xh, Uh, Xr, Ur],
                          [Xn, Un, Xs, Us, info], ["x0", "Xh", "Uh", "Xr", "Ur"], ["X", "U", "Xs", "Us", "info"])
    Xi, Ui = ca.MX.sym("X", nx, N + 1), ca.MX.sym("U", nu, N)
    shift = ca.Function("qc_position_shift", [Xi, Ui],
                        [ca.horzcat(Xi[:, 1:], sim(Xi[:, N], Ui[:, N - 1])), ca.horzcat(Ui[:, 1:], Ui[:, N - 1])],
                        ["X", "U"], ["Xs", "Us"])
    return step_fn, shift


@functools.lru_cache(maxsize=8)
def _libraries(problem: PositionProblem) -> tuple[Path | None, Path | None, SqpFunctions]:
    fns = build_functions(problem)
    so = codegen.compile_functions("qc_position_sqp", [fns.step, fns.shift], solvers=["hpipm"],
                                   hpipm_bounds="controls" if problem.ground_z is None else "all",
                                   hpipm_fields=HPIPM_FIELDS)
    so_free = codegen.compile_functions("qc_position_sqp_free", [fns.step_free], solvers=["hpipm"],
                                        hpipm_bounds="none", hpipm_fields=HPIPM_FIELDS)
    return so, so_free, fns


@dataclass
class CompiledSqp:
    """The compiled functions of :func:`build_functions`, each with buffers of its own."""

    step: codegen.GeneratedFunction
    step_free: codegen.GeneratedFunction
    shift: codegen.GeneratedFunction


def compile_functions(problem: PositionProblem) -> CompiledSqp:
    """:func:`build_functions` compiled (by gcc at first use, cached on disk; generated once per process and
    configuration). In the generated HPIPM calls only the bounds that exist are declared: the motor
    box in ``step``, none in ``step_free`` (:func:`model.codegen.generate`)."""
    so, so_free, fns = _libraries(problem)
    lib = codegen.load(so, [fns.step, fns.shift])
    free = codegen.load(so_free, [fns.step_free])
    return CompiledSqp(lib[fns.step.name()], free[fns.step_free.name()], lib[fns.shift.name()])


@dataclass(frozen=True)
class IterationReport:
    """What the checks saw of one SQP iteration."""

    accepted: bool
    reason: str  #: "" if accepted
    qp: str  #: "free" (the QP without the motor box sufficed) or "box"
    defect: float
    qp_residual: float
    step: float
    box_excess: float


class Solver:
    """Eq. 5-7 by the real-time iteration (a :class:`position_ctrl.problem.PositionSolver`).

    Each SQP iteration first solves the QP without the motor box (one Riccati recursion); if that
    solution keeps every motor inside the box it is the boxed QP's solution, otherwise the boxed QP
    is solved. Warm start: the last accepted iterate shifted by one sample. :attr:`last_report`
    tells how the checks judged the last iteration.
    """

    def __init__(self, problem: PositionProblem) -> None:
        self.problem = problem
        self.cfg = cfg = problem.cfg
        self.N = cfg.N
        self._c = compile_functions(problem)
        self._c.step_free.share_inputs(self._c.step)
        N, nx, nu = cfg.N, quadrotor.NX, quadrotor.NU
        ins = self._c.step.inputs
        # (13, N+1) column-major is (N+1, 13) row-major: the buffers seen in the Prediction's layout
        self._x0 = ins[0]
        self._Xh, self._Uh = ins[1].reshape(N + 1, nx), ins[2].reshape(N, nu)
        self._Xr, self._Ur = ins[3].reshape(N + 1, nx), ins[4].reshape(N, nu)
        self._warm = False
        self.last_report: IterationReport | None = None

    def reset(self) -> None:
        """Forget the warm start (the next sample linearises around the reference)."""
        self._warm = False

    def _run(self) -> tuple[IterationReport, list[np.ndarray]]:
        """One SQP iteration on the current buffers: the report and the outputs (X, U, Xs, Us, info)."""
        free = self._c.step_free
        report = _check(free.run(), free.outputs, "free")
        if report.accepted and report.box_excess <= BOX_TOL:
            return report, free.outputs
        boxed = self._c.step
        return _check(boxed.run(), boxed.outputs, "box"), boxed.outputs

    def iterate(self, x0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, X: np.ndarray,
                U: np.ndarray) -> tuple[np.ndarray, np.ndarray, IterationReport]:
        """One SQP iteration from the linearisation point ``(X, U)``, no shift (for studies and tests);
        :meth:`step`'s warm start is kept."""
        warm = self._Xh.copy(), self._Uh.copy()
        self._x0[:] = x0
        self._Xh[:], self._Uh[:] = X, U
        self._Xr[:], self._Ur[:] = X_ref, U_ref
        report, out = self._run()
        self._Xh[:], self._Uh[:] = warm
        return _states(out[0], self.N), _controls(out[1], self.N), report

    def solve(self, x0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, tick: int
              ) -> tuple[Prediction, SolveInfo]:
        """The prediction from the checked ``x0`` and how the iterations went."""
        t0 = time.perf_counter()
        N = self.N
        self._x0[:] = x0
        self._Xr[:], self._Ur[:] = X_ref, U_ref
        if not self._warm:  # the linearisation point: the reference from x0
            self._Xh[:] = X_ref
            self._Xh[0] = x0
            self._Uh[:] = U_ref
        accepted = 0
        status = "ok"
        kept: tuple[np.ndarray, ...] = ()
        # a cold start iterates to convergence (as IPOPT's first solve does): the prediction it publishes
        # is then consistent with the dynamics; warm samples run sqp_iter iterations (1: the RTI), and on, up to
        # max_iter, while the iterate's states are too far off the dynamics to publish (quaternion_drift)
        start = self._Xh.copy(), self._Uh.copy()  # the linearisation point, to fall back on
        most = max(self.cfg.sqp_iter, self.cfg.max_iter)
        limit = self.cfg.sqp_iter if self._warm else most
        for _ in range(most):
            report, out = self._run()
            self.last_report = report
            if not report.accepted:
                status = report.reason
                break
            accepted += 1
            kept = (_states(out[0], N), _controls(out[1], N), _states(out[2], N), _controls(out[3], N))
            if report.step <= self.cfg.tol:
                break
            if accepted >= limit and (accepted == most or quaternion_drift(kept[0]) <= QUAT_DRIFT_TOL):
                if not self._warm:
                    status = f"cold start not converged in {limit} iterations (largest step {report.step:.3g})"
                break
            self._Xh[:], self._Uh[:] = kept[0], kept[1]
        if kept and quaternion_drift(kept[0]) > QUAT_DRIFT_TOL:
            status = (f"the iterate's quaternions are off unit length by {quaternion_drift(kept[0]):.3g} after "
                      f"{accepted} iteration(s), more than its receivers accept")
            kept = ()
            self._Xh[:], self._Uh[:] = start
        if kept:
            X, U, Xs, Us = kept
            self._Xh[:], self._Uh[:] = Xs, Us  # the next sample's linearisation point
            if status != "ok":
                status = f"ok after {accepted} iteration(s), then refused: {status}"
        else:
            # refused: publish the previous solution shifted by one sample (or the reference), flagged
            X, U = self._Xh.copy(), self._Uh.copy()
            shift = self._c.shift
            shift(X.reshape(-1), U.reshape(-1))
            self._Xh[:], self._Uh[:] = _states(shift.outputs[0], N), _controls(shift.outputs[1], N)
            status = f"fallback to the shifted previous solution: {status}"
        self._warm = True
        solve_ms = (time.perf_counter() - t0) * 1e3
        return Prediction(tick, 0, self.cfg.h, x0, X, U, solve_ms), SolveInfo(status, accepted, bool(kept))


def quaternion_drift(X: np.ndarray) -> float:
    """The largest ``abs(|q| - 1)`` over the states ``X (N+1, 13)``."""
    return float(np.max(np.abs(np.linalg.norm(X[:, Q], axis=1) - 1.0)))


def _states(buf: np.ndarray, N: int) -> np.ndarray:
    return buf.reshape(N + 1, quadrotor.NX).copy()


def _controls(buf: np.ndarray, N: int) -> np.ndarray:
    return buf.reshape(N, quadrotor.NU).copy()


def _check(rc: int, out: list[np.ndarray], qp: str) -> IterationReport:
    """The checks of one iteration from the C function's return code and outputs."""
    info = out[4]
    values = (float(info[DEFECT]), float(info[QP_RESIDUAL]), float(info[STEP]), float(info[BOX_EXCESS]))
    if rc != 0:
        reason = "QP solver did not converge"
    elif not (all(math.isfinite(v) for v in values) and np.isfinite(out[0]).all() and np.isfinite(out[1]).all()):
        reason = "non-finite iterate"
    elif values[1] > QP_RESIDUAL_TOL:
        reason = f"QP solution violates the linearised dynamics by {values[1]:.3g}"
    elif qp == "box" and values[3] > BOX_TOL:
        reason = f"controls outside the motor box (or the track below the ground) by {values[3]:.3g}"
    else:
        reason = ""
    return IterationReport(not reason, reason, qp, *values)
