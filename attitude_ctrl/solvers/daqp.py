"""``daqp`` (the default): the RTI step with DAQP generated as C, compiled, one ctypes call per step.

DAQP is a dual active-set solver for dense QPs. The step function (:func:`attitude_ctrl.rti.rti_function`)
is generated and compiled once (:mod:`model.codegen`, cached by source hash) and called on buffers
allocated once: no CasADi call and no work-vector allocation per step. It agrees with CasADi
evaluating the same function bit for bit, and with ``qpoases`` to rounding.
"""

from __future__ import annotations

import functools
import math
import time
from pathlib import Path

import casadi as ca
import numpy as np

from attitude_ctrl import rti
from attitude_ctrl.problem import AttitudeProblem, AttitudeSolution
from model import codegen, quadrotor

_sum, _min, _max = np.add.reduce, np.minimum.reduce, np.maximum.reduce

#: above this N_a the compiled RTI condenses stage by stage (:func:`attitude_ctrl.rti._folded_qp_data`):
#: the straight-line condensing's generated code grows as N_a^3 (37 MB of C at N_a = 40), the folded
#: one's as N_a
FOLD_ABOVE = 10


@functools.lru_cache(maxsize=8)
def _compiled_rti(problem: AttitudeProblem) -> tuple[Path | None, ca.Function]:
    """The compiled library of the DAQP RTI step and its function (generated once per process)."""
    fn = rti.rti_function(problem, "daqp", folded=problem.N > FOLD_ABOVE)
    return codegen.compile_functions("qc_attitude_rti", [fn], solvers=["daqp"]), fn


class Solver:
    """The compiled RTI step; :meth:`step` is one ctypes call on buffers allocated once."""

    def __init__(self, problem: AttitudeProblem) -> None:
        self.problem = problem
        N, nx, nu = problem.N, quadrotor.NXA, quadrotor.NU
        self._A_con = problem.motor_box
        so, self.function = _compiled_rti(problem)
        fn = codegen.load(so, [self.function])[self.function.name()]
        self.compiled = fn
        # (7, N+1) column-major is (N+1, 7) row-major: the buffers in the step's layout
        self._b_xa0 = fn.inputs[0]
        self._b_Xh, self._b_Uh = fn.inputs[1].reshape(N + 1, nx), fn.inputs[2].reshape(N, nu)
        self._b_Xr, self._b_Ur = fn.inputs[3].reshape(N + 1, nx), fn.inputs[4].reshape(N, nu)
        self._b_X, self._b_U = fn.outputs[0].reshape(N + 1, nx), fn.outputs[1].reshape(N, nu)
        self._b_Xs, self._b_Us = fn.outputs[2].reshape(N + 1, nx), fn.outputs[3].reshape(N, nu)
        self._b_box = np.empty(N * nu)
        self._warm = False

    def reset(self) -> None:
        self._warm = False

    def iterate(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, X: np.ndarray,
                U: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        warm = self._b_Xh.copy(), self._b_Uh.copy()  # the buffers hold step()'s warm start
        self._b_xa0[:] = xa0
        self._b_Xh[:], self._b_Uh[:] = X, U
        self._b_Xr[:], self._b_Ur[:] = X_ref, U_ref
        failed = self.compiled.run() != 0
        self._b_Xh[:], self._b_Uh[:] = warm
        if failed:
            nan = np.full_like
            return nan(self._b_X, np.nan), nan(self._b_U, np.nan), nan(self._b_Xs, np.nan), nan(self._b_Us, np.nan)
        return self._b_X.copy(), self._b_U.copy(), self._b_Xs.copy(), self._b_Us.copy()

    def step(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray) -> AttitudeSolution:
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
        rc = self.compiled.run()
        X, U = self._b_X, self._b_U
        box = np.dot(self._A_con, self._b_U.reshape(-1), out=self._b_box)
        # a NaN or inf in the box fails one of its bounds (NaN compares false), so only X needs its own check
        # the ufuncs' reductions themselves (what X.sum(), box.min() and box.max() call, without their Python layer)
        ok = (rc == 0 and math.isfinite(_sum(X, axis=None)) and _min(box, axis=None) >= -1e-7
              and _max(box, axis=None) <= 1 + 1e-7)
        if ok:
            self._b_Xh[:], self._b_Uh[:] = self._b_Xs, self._b_Us
            self._warm = True
            sol_X, sol_U = X.copy(), U.copy()
        else:
            self.reset()
            sol_X, sol_U = X.copy(), self.problem.fallback(U_ref)
        solve_ms = (time.perf_counter() - t0) * 1e3
        return AttitudeSolution(u=sol_U[0].copy(), X=sol_X, U=sol_U, solve_ms=solve_ms, ok=ok)
