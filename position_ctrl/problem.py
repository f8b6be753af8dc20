"""The position stage's optimal control problem, eq. 5-7, declared once; the solvers consume it.

The declaration says *what* is solved, never *how* (as acados separates model, OCP and solver, or
rockit problem, transcription and solver):

* the horizon ``N`` and the grid ``h = h_p`` (``[position]``);
* the dynamics eq. 5b-c: RK4 (step h_p) of :func:`model.quadrotor.dynamics`, no disturbance
  (:attr:`PositionProblem.sim`);
* the cost eq. 7 as a sum of squared weighted residuals (the form a Gauss-Newton method uses as it
  is): per stage ``sqrt(Q_p) * [p - p_ref, q_ref^-1 q (w, x, y, z), Omega - Omega_ref]`` and
  ``sqrt(R_p) * (u - u_ref)``, at the end ``sqrt(Q_pN) * Omega_N`` (:meth:`state_residual`,
  :meth:`control_residual`, :meth:`terminal_residual`; the 10-entry ``Q_p`` is explained in
  :class:`foundation.config.PositionStage`);
* the motor box eq. 5d, scaled: ``0 <= s <= 1`` with ``s = M^-1 u / omega_max^2``
  (:attr:`motor_map`; :attr:`drive` is its inverse, ``u = T s``);
* the ground (:attr:`PositionProblem.ground_z`, only in scenarios with the ground near, those that start
  on it: :attr:`foundation.scenarios.Scenario.ground_constraint`): the predicted track stays above it,
  ``z_k <= ground_z`` for ``k = 1 .. N`` (world NED, z down; touching is landing, so no margin), a
  state constraint of every strategy (:meth:`PositionProblem.ground_rows`). Without a ground the
  problem has no such rows at all: an inactive inequality still moves IPOPT's barrier iterates and
  HPIPM's, so the paper's runs keep their trajectories bit for bit;
* landed (:meth:`PositionProblem.at_rest`): with a ground, a vehicle whose reference stays on the ground
  over the whole horizon and that would touch down at most :data:`LAND_SPEED` fast with its motors
  idle (on the ground, or just above it and slow) is landed; then there is nothing to solve, the
  prediction is the rest (its state held, zero thrust: the motors idle, :meth:`PositionProblem.rest`),
  as a flight controller's land detector idles the motors. The OCP's model has no ground (eq. 3): solving
  on the ground asks for hover thrust, and a touchdown between two samples of h_p with the braking
  thrust still applied bounces the vehicle off the ground, higher at each bounce (measured in the
  ``hop`` scenario before this rule: up to 0.9 m and touchdowns at 1.9 m/s);
* what an admissible input is (:meth:`checked`).

A solver is a strategy (:class:`PositionSolver`) built from this declaration by name
(:mod:`position_ctrl.solvers`); :class:`position_ctrl.ocp.PositionOCP` puts the two together.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Protocol

import casadi as ca
import numpy as np

from foundation.config import Airframe, PositionStage
from foundation.errors import RunError
from foundation.state import PREDICTION_LANDING, Prediction
from model import ground, quadrotor

#: m/s: a vehicle that would touch down at most this fast with its motors idle, its reference on the ground,
#: is landed (ArduCopter's final landing descent, LAND_SPEED, is 0.5 m/s)
LAND_SPEED = 0.5


class SolverError(RunError):
    """A stage could not produce a control (non-finite input, solver breakdown)."""


@dataclass(frozen=True)
class SolveInfo:
    """How the last solve went (the solver's own report)."""

    status: str  #: solver return status
    iterations: int
    success: bool


@dataclass(frozen=True)
class PositionProblem:
    """Eq. 5-7 for one airframe and one ``[position]`` configuration (hashable: a cache key)."""

    airframe: Airframe
    cfg: PositionStage
    ground_z: float | None = None  #: the ground plane's z (world NED, m) the track stays above; None: no ground

    @property
    def N(self) -> int:
        return self.cfg.N

    @property
    def h(self) -> float:
        return self.cfg.h

    @functools.cached_property
    def sim(self) -> ca.Function:
        """``position_sim(x, u) -> x+``: one RK4 step of h_p of the full model, no disturbance."""
        fd = quadrotor.rk4(quadrotor.dynamics(self.airframe), self.cfg.h, 1, name="position_rk4")
        x, u = ca.SX.sym("x", quadrotor.NX), ca.SX.sym("u", quadrotor.NU)
        return ca.Function("position_sim", [x, u], [fd(x, u, ca.SX.zeros(quadrotor.ND))])

    @functools.cached_property
    def drive(self) -> np.ndarray:
        """``T = omega_max^2 M``: the controls ``u = T s`` of the scaled squared motor speeds ``s``."""
        return np.asarray(quadrotor.drive_map(self.airframe)) * self.airframe.omega_max**2

    @functools.cached_property
    def motor_map(self) -> np.ndarray:
        """``T^-1 = M^-1 / omega_max^2``: the motor box eq. 5d is ``0 <= T^-1 u <= 1``."""
        return np.asarray(quadrotor.inverse_drive_map(self.airframe)) / self.airframe.omega_max**2

    def state_residual(self, x: ca.SX, xr: ca.SX) -> ca.SX:
        """Stage k's weighted state residual: eq. 7's state term is its squared norm."""
        return ca.DM(np.sqrt(self.cfg.Q)) * ca.vertcat(x[quadrotor.P] - xr[quadrotor.P],
                                                       quadrotor.quat_error(x[quadrotor.Q], xr[quadrotor.Q]),
                                                       x[quadrotor.W] - xr[quadrotor.W])

    @functools.cached_property
    def control_weights(self) -> np.ndarray:
        """``sqrt(R_p)``: the control residual is linear, ``diag(sqrt(R_p)) (u - u_ref)``."""
        return np.sqrt(np.asarray(self.cfg.R))

    def control_residual(self, u: ca.SX, ur: ca.SX) -> ca.SX:
        """Stage k's weighted control residual ``sqrt(R_p) * (u - u_ref)``."""
        return ca.DM(self.control_weights) * (u - ur)

    def terminal_residual(self, x: ca.SX) -> ca.SX:
        """The terminal residual ``sqrt(Q_pN) * Omega_N``."""
        return ca.DM(np.sqrt(self.cfg.Q_N)) * x[quadrotor.W]

    def ground_rows(self, X: ca.SX) -> ca.SX:
        """The ground's constraint rows on the states ``X (13, N+1)``: ``z_k`` for ``k = 1 .. N``, each bounded
        above by :attr:`ground_z` (empty without a ground)."""
        if self.ground_z is None:
            return ca.SX(0, 1)
        return ca.vec(X[2, 1:])

    def at_rest(self, x0: np.ndarray, X_ref: np.ndarray) -> bool:
        """Landed: there is a ground, every reference state of the horizon is on it, and ``x0`` would touch
        down at most :data:`LAND_SPEED` fast with the motors idle (free fall: ``sqrt(vz^2 + 2 g h)``
        from the height ``h`` above the ground; on the ground, :func:`model.ground.on_ground`, it is 0)."""
        gz = self.ground_z
        return (gz is not None and self.landing(X_ref) and bool(X_ref[0, ground.Z] >= gz)
                and ground.idle_touchdown_speed(x0, gz, self.airframe.g) <= LAND_SPEED)

    def landing(self, X_ref: np.ndarray) -> bool:
        """A landing: there is a ground and the reference is on it from the next node on (``X_ref (N+1, 13)``,
        nodes 1 .. N): flagged :data:`~foundation.state.PREDICTION_LANDING`, the flight controller idles the
        motors once the vehicle is on the ground (a touchdown between two nodes)."""
        gz = self.ground_z
        return gz is not None and bool(np.all(X_ref[1:, ground.Z] >= gz))

    def rest(self, x0: np.ndarray, tick: int) -> Prediction:
        """The prediction of a landed vehicle: ``x0`` held at every node, zero controls (motors idle), a landing."""
        return Prediction(tick, 0, self.h, x0, np.tile(x0, (self.N + 1, 1)), np.zeros((self.N, quadrotor.NU)), 0.0,
                          PREDICTION_LANDING)

    def checked(self, x0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray) -> np.ndarray:
        """``x0`` as 13 floats, or :class:`SolverError` if it or the reference ``(X_ref (N+1, 13),
        U_ref (N, 4))`` is not finite or not of the horizon's shape."""
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (quadrotor.NX,) or not np.all(np.isfinite(x0)):
            raise SolverError(f"position stage: state {x0!r} is not 13 finite numbers")
        if X_ref.shape != (self.N + 1, quadrotor.NX) or U_ref.shape != (self.N, quadrotor.NU):
            raise SolverError(f"position stage: reference shapes {X_ref.shape}, {U_ref.shape} do not match "
                              f"N = {self.N}")
        if not (np.all(np.isfinite(X_ref)) and np.all(np.isfinite(U_ref))):
            raise SolverError("position stage: reference is not finite")
        return x0


class PositionSolver(Protocol):
    """A strategy that solves a :class:`PositionProblem`: built as ``Solver(problem)``, warm-started
    from its own previous solution."""

    def solve(self, x0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, tick: int
              ) -> tuple[Prediction, SolveInfo]:
        """The prediction from the checked state ``x0`` (measured at ``tick``) for the reference."""

    def reset(self) -> None:
        """Forget the warm start."""
