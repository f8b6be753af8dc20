"""The attitude stage as a steppable component: state and latest reference in, control out.

``AttitudeController.set_reference(traj)`` takes a position-stage prediction (resampled
lazily, eq. 8); ``step(tick, x)`` runs one RTI step on the window of the resampled reference
that starts at ``tick`` and returns the control to hold for h_a. If the reference is older
than one position sample (lost or late messages), the window simply slides further along the
old prediction; beyond its end the last predicted state is held. No transport here.
"""

from __future__ import annotations

import numpy as np

from attitude_ctrl.problem import AttitudeSolution
from attitude_ctrl.resample import Resampler
from attitude_ctrl.rti import AttitudeRTI
from foundation.config import Config
from foundation.state import ATT, Prediction


class AttitudeController:
    """Resampling (eq. 8) + RTI (eq. 9-11)."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.rti = AttitudeRTI(cfg.airframe, cfg.attitude)
        self.resampler = Resampler(cfg.airframe, cfg.attitude.h, cfg.ratio, cfg.attitude.N + 1)
        self.ref_tick: int | None = None
        self.last: AttitudeSolution | None = None

    def reset(self) -> None:
        self.reset_warm_start()
        self.ref_tick = None

    def reset_warm_start(self) -> None:
        """Forget the RTI's previous solution (its next step linearises around the reference)."""
        self.rti.reset()
        self.last = None

    def set_reference(self, traj: Prediction) -> None:
        """Use the prediction ``traj`` (computed from the state at ``traj.tick``) from now on."""
        self.resampler.set_trajectory(traj.X, traj.U)
        self.ref_tick = traj.tick

    def reference_window(self, tick: int) -> tuple[np.ndarray, np.ndarray]:
        """Attitude reference ``(X_ref (N+1, 7), U_ref (N, 4))`` for a step at ``tick``."""
        if self.ref_tick is None:
            raise RuntimeError("attitude stage has no reference yet")
        j0, rem = divmod(tick - self.ref_tick, self.cfg.ticks_a)
        if rem or j0 < 0:
            raise ValueError(f"attitude step at tick {tick} is not on the h_a grid of the reference "
                             f"computed at tick {self.ref_tick}")
        N = self.cfg.attitude.N
        xs, us = self.resampler.window(j0, N + 1)
        return xs[:, ATT], us[:N]

    def prepare(self, tick: int) -> None:
        """Resample now what the step at ``tick`` will need (no effect on its result; a tick off
        the reference's grid or before it is ignored)."""
        if self.ref_tick is None:
            return
        j0, rem = divmod(tick - self.ref_tick, self.cfg.ticks_a)
        if not rem:
            self.resampler.prepare(j0, self.cfg.attitude.N + 1)

    def step(self, tick: int, x: np.ndarray) -> AttitudeSolution:
        """One RTI step from the plant state ``x`` (13) at ``tick``."""
        X_ref, U_ref = self.reference_window(tick)
        sol = self.rti.step(np.asarray(x, dtype=float)[ATT], X_ref, U_ref)
        self.last = sol
        return sol
