"""The layout of the vehicle's state and control (eq. 3), and the position stage's prediction.

Conventions (docs/conventions.md):

* State ``x = [p (3, m, world NED, z down), v (3, m/s, world NED), q (4, unit quaternion
  body->world, order w, x, y, z), Omega (3, rad/s, body FRD)]`` -- 13 float64 entries.
* Control ``u = (F, tau_roll, tau_pitch, tau_yaw)``: ``F`` the thrust magnitude in N (>= 0,
  along body -z) and ``tau`` in N m about the body FRD axes.
* Every quaternion is ordered (w, x, y, z), scalar first, as in MAVLink.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from typing import Any, SupportsIndex

import numpy as np
import numpy.typing as npt

NX = 13  #: state size
NU = 4  #: control size (F, tau)
ND = 3  #: disturbance size (angular acceleration)
NXA = 7  #: attitude-stage state size (q, Omega)
NMOTORS = 4  #: number of motors

P = slice(0, 3)  #: position rows of x
V = slice(3, 6)  #: velocity rows of x
Q = slice(6, 10)  #: quaternion rows of x (w, x, y, z)
W = slice(10, 13)  #: angular-velocity rows of x
ATT = slice(6, 13)  #: attitude-stage rows of x (q, Omega)

#: names of the 13 state entries, in order
STATE_NAMES = ("px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz")
CONTROL_NAMES = ("F", "tau_x", "tau_y", "tau_z")

ArrayLike = npt.ArrayLike  #: anything np.array() turns into float64 (list, tuple, ndarray)
_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1


def yaw_quaternion(yaw: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation by ``yaw`` rad about world z (down)."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def hover_state(position: tuple[float, float, float] = (0.0, 0.0, 0.0), yaw: float = 0.0) -> np.ndarray:
    """State at rest at ``position`` with heading ``yaw``."""
    x = np.zeros(NX)
    x[P] = position
    x[Q] = yaw_quaternion(yaw)
    return x


def int64(name: str, value: Any) -> int:
    """``value`` as a Python int that fits an int64 (ticks, stamps); TypeError/ValueError otherwise."""
    if type(value) is int and _INT64_MIN <= value <= _INT64_MAX:  # the common case, without the checks below
        return value
    if isinstance(value, bool):
        raise TypeError(f"{name} must be an integer, got a bool")
    try:
        v = operator.index(value)
    except TypeError:
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}") from None
    if not _INT64_MIN <= v <= _INT64_MAX:
        raise ValueError(f"{name} = {v} does not fit in int64")
    return v


def frozen_array(name: str, value: ArrayLike, shape: tuple[int, ...]) -> np.ndarray:
    """A read-only float64 copy of ``value``; ValueError unless it has ``shape``."""
    a = np.array(value, dtype=np.float64, copy=True)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    a.setflags(write=False)
    return a


#: Prediction.flags: the previous solution shifted by whole samples, because this solve failed
PREDICTION_SHIFTED = 1
#: Prediction.flags: the solver did not converge (an iterate, sent only when there is nothing to shift)
PREDICTION_UNCONVERGED = 2
#: Prediction.flags: the solve took longer than h_p (realtime)
PREDICTION_LATE = 4
#: Prediction.flags: a landing: the reference is on the ground from the next node on (a vehicle that is on the
#: ground then is landed: the flight controller idles its motors, docs/conventions.md "The ground")
PREDICTION_LANDING = 8
PREDICTION_FLAGS_ALL = PREDICTION_SHIFTED | PREDICTION_UNCONVERGED | PREDICTION_LATE | PREDICTION_LANDING


@dataclass(frozen=True, eq=False)
class Prediction:
    """A position-stage solution: the predicted trajectory the attitude stage tracks.

    The one type from the OCP, over the wire (``bridge.messages`` encodes it exactly), to the
    attitude stage. ``X[0]`` is the predicted state at ``tick`` (normally equal to ``x0``) and
    ``X[k]`` the prediction ``k * h`` seconds later; ``U[k]`` is held over ``[k h, (k+1) h)``.
    Equality is bitwise on every field.
    """

    tick: int  # tick of the state the solution was computed from, >= 0
    stamp_ns: int  # wall-clock send time, ns since the Unix epoch; 0 in lockstep
    h: float  # sample time h_p of the prediction, s, > 0
    x0: np.ndarray  # (13,) the state it was computed from (layout above)
    X: np.ndarray  # (N+1, 13) predicted states at t = tick*dt + k*h, k = 0..N
    U: np.ndarray  # (N, 4) predicted controls (F N >= 0 along body -z, tau N m body FRD)
    solve_ms: float  # wall-clock solver time for this solution, ms, >= 0
    flags: int  # PREDICTION_* bits: how the stage came by it (0: a converged solve, in time)

    def __init__(self, tick: SupportsIndex, stamp_ns: SupportsIndex, h: float, x0: ArrayLike, X: ArrayLike,
                 U: ArrayLike, solve_ms: float, flags: SupportsIndex = 0) -> None:
        object.__setattr__(self, "tick", int64("tick", tick))
        object.__setattr__(self, "stamp_ns", int64("stamp_ns", stamp_ns))
        object.__setattr__(self, "h", float(h))
        object.__setattr__(self, "x0", frozen_array("x0", x0, (NX,)))
        Ua = np.array(U, dtype=np.float64)
        if Ua.ndim != 2 or Ua.shape[1] != NU or Ua.shape[0] < 1:
            raise ValueError(f"U must have shape (N, {NU}) with N >= 1, got {Ua.shape}")
        n = Ua.shape[0]
        object.__setattr__(self, "X", frozen_array("X", X, (n + 1, NX)))
        object.__setattr__(self, "U", frozen_array("U", Ua, (n, NU)))
        object.__setattr__(self, "solve_ms", float(solve_ms))
        fl = int64("flags", flags)
        if fl & ~PREDICTION_FLAGS_ALL or fl < 0:
            raise ValueError(f"flags = {fl:#x} has bits outside {PREDICTION_FLAGS_ALL:#x}")
        object.__setattr__(self, "flags", fl)

    @property
    def N(self) -> int:
        """Number of prediction steps."""
        return int(self.U.shape[0])

    def restamped(self, stamp_ns: int) -> Prediction:
        """The same prediction with a new send time (stamped just before sending)."""
        return Prediction(self.tick, stamp_ns, self.h, self.x0, self.X, self.U, self.solve_ms, self.flags)

    def flagged(self, flags: int) -> Prediction:
        """The same prediction with the PREDICTION_* bits ``flags`` set as well."""
        return Prediction(self.tick, self.stamp_ns, self.h, self.x0, self.X, self.U, self.solve_ms, self.flags | flags)

    def shifted(self, tick: int, x0: ArrayLike, samples: int, solve_ms: float, flags: int) -> Prediction:
        """This prediction moved ``samples`` samples on, to ``tick`` (the last sample repeated at the
        end): what a stage flies when a new solve failed. ``x0`` is the state of ``tick``."""
        k = min(max(int(samples), 0), self.N)
        X = np.vstack([self.X[k:], np.repeat(self.X[-1:], k, axis=0)])
        U = np.vstack([self.U[k:], np.repeat(self.U[-1:], k, axis=0)])
        return Prediction(tick, 0, self.h, x0, X, U, solve_ms, flags | PREDICTION_SHIFTED)

    def _key(self) -> tuple[Any, ...]:
        return (self.tick, self.stamp_ns, np.float64(self.h).tobytes(), np.float64(self.solve_ms).tobytes(),
                self.x0.tobytes(), self.X.shape, self.X.tobytes(), self.U.tobytes(), self.flags)

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return self._key() == other._key()  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash(self._key())
