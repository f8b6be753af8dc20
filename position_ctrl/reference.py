"""The position stage's reference generator: set points over the horizon -> (X_ref, U_ref).

A scenario gives position and yaw set points as a function of time. For a solve at time
``t`` the reference states are ``x_ref,k = (p_sp(t + k h_p), v = 0, q = yaw(t + k h_p),
Omega = 0)`` for k = 0..N_p and the reference controls are hover thrust with no torque.
Without preview every ``x_ref,k`` is the set point at ``t``.
"""

from __future__ import annotations

import numpy as np

from foundation.config import Airframe
from foundation.scenarios import Setpoint
from model import quadrotor


def reference_trajectory(setpoint: Setpoint, t: float, N: int, h: float, airframe: Airframe,
                         preview: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(X_ref (N+1, 13), U_ref (N, 4))`` for a position solve at time ``t`` (s)."""
    times = t + h * np.arange(N + 1) if preview else np.full(N + 1, t)
    p, yaw = setpoint(times)
    X = np.zeros((N + 1, quadrotor.NX))
    X[:, quadrotor.P] = p
    X[:, quadrotor.Q] = np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], 1)
    U = np.tile(quadrotor.hover_control(airframe), (N, 1))
    return X, U
