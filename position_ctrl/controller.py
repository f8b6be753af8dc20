"""The position stage as a steppable component: state in, predicted trajectory out.

``PositionController.step(tick, x)`` builds the reference over the horizon from the scenario's
set points at ``t = tick * dt`` and solves eq. 5. The same object serves the cascade (its
whole prediction goes to the attitude stage) and the monolithic baseline (its first control
is passed through and held for h_p, see ``attitude_ctrl/handler.py``). No transport here.
"""

from __future__ import annotations

import numpy as np

from foundation.config import Config
from foundation.scenarios import Setpoint
from foundation.state import Prediction
from position_ctrl.ocp import PositionOCP
from position_ctrl.reference import reference_trajectory


class PositionController:
    """Eq. 5-7 on the h_p grid, fed by a scenario's set points; ``ground_z``: the ground its predicted track
    stays above (the scenario's, where it has the ground near: ``Scenario.ground_constraint``), None: none."""

    def __init__(self, cfg: Config, setpoint: Setpoint, preview: bool = True, ground_z: float | None = None) -> None:
        self.cfg = cfg
        self.ocp = PositionOCP(cfg.airframe, cfg.position, ground_z)
        self.setpoint = setpoint
        self.preview = preview

    def reset(self) -> None:
        self.ocp.reset()

    def step(self, tick: int, x: np.ndarray) -> Prediction:
        """Solve from state ``x`` measured at ``tick``."""
        t = tick * self.cfg.sim.dt
        X_ref, U_ref = reference_trajectory(self.setpoint, t, self.cfg.position.N, self.cfg.position.h,
                                            self.cfg.airframe, self.preview)
        return self.ocp.step(x, X_ref, U_ref, tick)
