"""The attitude stage's optimal control problem, eq. 9-11, declared once; the QP solvers consume it.

The declaration says *what* is solved (the RTI's transcription, :mod:`attitude_ctrl.rti`, and the
QP solvers, :mod:`attitude_ctrl.solvers`, say how):

* the horizon ``N`` and the grid ``h = h_a`` (``[attitude]``);
* the dynamics eq. 10c: RK4 (step h_a) of the rotational rows of eq. 3,
  :func:`model.quadrotor.attitude_dynamics`, on ``x = (q, Omega)`` (:attr:`AttitudeProblem.sim`);
  ``x_0`` is the measured attitude (eq. 10b);
* the cost eq. 11, summed over k = 0..N-1 (no terminal term, as in the paper), as squared weighted
  residuals: ``sqrt(Q_a) * q_ref^-1 q (w, x, y, z)`` (:meth:`AttitudeProblem.attitude_residual`) and
  ``sqrt(R_a) * (u - u_ref)`` (:attr:`AttitudeProblem.control_weights`);
* the motor box eq. 10d, ``0 <= A vec(U) <= 1`` (:meth:`AttitudeProblem.motor_box`), and the
  projection into it that a failed step falls back to (:meth:`AttitudeProblem.saturate`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Protocol

import casadi as ca
import numpy as np

from foundation.config import Airframe, AttitudeStage
from model import quadrotor


@dataclass(frozen=True)
class AttitudeSolution:
    """One RTI step of the attitude stage."""

    u: np.ndarray  #: (4,) control to apply now: F (N), tau (N m)
    X: np.ndarray  #: (N+1, 7) predicted (q, Omega)
    U: np.ndarray  #: (N, 4) predicted controls
    solve_ms: float  #: wall time, ms
    ok: bool  #: the QP returned a finite, feasible step


@dataclass(frozen=True)
class AttitudeProblem:
    """Eq. 9-11 for one airframe and one ``[attitude]`` configuration (hashable: a cache key)."""

    airframe: Airframe
    cfg: AttitudeStage

    @functools.cached_property
    def sim(self) -> ca.Function:
        """``attitude_rk4(x, u) -> x+``: one RK4 step of h_a of the rotational dynamics."""
        return quadrotor.rk4(quadrotor.attitude_dynamics(self.airframe), self.cfg.h, 1, name="attitude_rk4")

    @property
    def N(self) -> int:
        return self.cfg.N

    @functools.cached_property
    def attitude_weights(self) -> ca.DM:
        """``sqrt(Q_a)``."""
        return ca.DM(np.sqrt(self.cfg.Q))

    @functools.cached_property
    def control_weights(self) -> ca.DM:
        """``sqrt(R_a)``: the control residual is linear, ``diag(sqrt(R_a)) (u - u_ref)``."""
        return ca.DM(np.sqrt(self.cfg.R))

    def attitude_residual(self, x: ca.SX, xr: ca.SX) -> ca.SX:
        """Stage k's weighted attitude residual ``sqrt(Q_a) * q_ref^-1 q`` (``x``, ``xr``: at least q)."""
        return self.attitude_weights * quadrotor.quat_error(x[0:4], xr[0:4])

    @functools.cached_property
    def motor_box(self) -> np.ndarray:
        """``A = blockdiag(M^-1 / omega_max^2)`` over the horizon: ``0 <= A vec(U) <= 1`` is eq. 10d."""
        return np.kron(np.eye(self.N), quadrotor.inverse_drive_map(self.airframe) / self.airframe.omega_max**2)

    def feasible(self, U: np.ndarray, tol: float = 1e-7) -> bool:
        """Every control of ``U`` (N, 4) is inside the motor box (tolerance in omega_max^2)."""
        s = self.motor_box @ U.reshape(-1)
        return bool(np.all(np.isfinite(s)) and s.min() >= -tol and s.max() <= 1 + tol)

    def saturate(self, u: np.ndarray) -> np.ndarray:
        """Project ``u = (F, tau)`` into the motor box by saturating each motor's omega^2."""
        minv = quadrotor.inverse_drive_map(self.airframe)
        s = np.clip(minv @ np.asarray(u, dtype=float), 0.0, self.airframe.omega_max**2)
        return quadrotor.drive_map(self.airframe) @ s

    def fallback(self, U_ref: np.ndarray) -> np.ndarray:
        """The controls of a failed step: the reference's first control saturated, over the horizon."""
        return np.tile(self.saturate(U_ref[0]), (self.N, 1))


class AttitudeSolver(Protocol):
    """A strategy that runs the RTI of an :class:`AttitudeProblem`: built as ``Solver(problem)``,
    warm-started from its own previous step."""

    function: ca.Function  #: the RTI step it evaluates (:func:`attitude_ctrl.rti.rti_function`)

    def step(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray) -> AttitudeSolution:
        """One RTI step from the measured attitude ``xa0``."""

    def iterate(self, xa0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, X: np.ndarray, U: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One RTI iteration from ``(X, U)``: ``(X, U, X_shift, U_shift)``; the warm start untouched."""

    def reset(self) -> None:
        """Forget the warm start."""
