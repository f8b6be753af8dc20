"""The position stage as a steppable component: state in, predicted trajectory out.

``PositionStage.step(tick, x)`` builds the reference over the horizon from the scenario's set
points at ``t = tick * dt`` and solves eq. 5. The same object serves the cascade (its whole
prediction goes to the attitude stage) and the monolithic baseline (its first control is
passed through and held for h_p, see ``attitude_ctrl/handler.py``). No transport here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from position_ctrl.ocp import PositionOCP, PositionSolution
from position_ctrl.reference import Setpoint, reference_trajectory
from quadcascade.config import Config


@dataclass(frozen=True)
class Trajectory:
    """A position-stage prediction as handed to the attitude stage."""

    tick: int  #: tick of the state it was computed from
    h: float  #: sample time of X and U, s
    x0: np.ndarray  #: (13,) the state it was computed from
    X: np.ndarray  #: (N+1, 13) predicted states
    U: np.ndarray  #: (N, 4) predicted controls (F, tau)
    solve_ms: float


class PositionStage:
    """Eq. 5-7 on the h_p grid, fed by a scenario's set points."""

    def __init__(self, cfg: Config, setpoint: Setpoint, preview: bool = True) -> None:
        self.cfg = cfg
        self.ocp = PositionOCP(cfg.airframe, cfg.position)
        self.setpoint = setpoint
        self.preview = preview
        self.last: PositionSolution | None = None

    def reset(self) -> None:
        self.ocp.reset()
        self.last = None

    def step(self, tick: int, x: np.ndarray) -> Trajectory:
        """Solve from state ``x`` measured at ``tick``."""
        t = tick * self.cfg.sim.dt
        X_ref, U_ref = reference_trajectory(self.setpoint, t, self.cfg.position.N, self.cfg.position.h,
                                            self.cfg.airframe, self.preview)
        sol = self.ocp.step(x, X_ref, U_ref)
        self.last = sol
        return Trajectory(tick=tick, h=sol.h, x0=np.array(x, dtype=float), X=sol.X, U=sol.U,
                          solve_ms=sol.solve_ms)
