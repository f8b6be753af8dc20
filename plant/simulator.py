"""The simulated quadrotor: eq. 3 integrated on the fine plant grid, with eq. 13-14's disturbance.

The plant takes **motor speeds** (rad/s), as a real vehicle's ESCs do; the controllers' mixer
(:func:`model.quadrotor.motor_speeds`) turns their ``(F, tau)`` into those. Commands outside
``[0, omega_max]`` are saturated and counted.

The ground (docs/conventions.md, "The ground"): every step is eq. 3's RK4 step followed by the
contact of :mod:`model.ground` with the plane ``z = ground_z`` (:attr:`BuiltinPlant.ground_z`, set by
:meth:`BuiltinPlant.reset`; default :data:`foundation.scenarios.FREE_AIR_GROUND_Z`, 10 m below the
paper's origin, which their runs never reach).

Disturbance reading (docs/conventions.md): ``sigma`` is the **standard deviation in rad/s^2**
of the angular-acceleration disturbance ``v`` of eq. 13-14; a fresh sample ``v ~ N(0, sigma^2 I)``
is drawn every plant step from a generator seeded by ``seed`` and held over that step.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import casadi as ca
import numpy as np

from foundation.config import Airframe, Sim
from foundation.errors import RunError
from foundation.scenarios import FREE_AIR_GROUND_Z
from foundation.state import STATE_NAMES, hover_state
from model import codegen, ground, quadrotor


class PlantError(RunError):
    """The plant was given something it cannot integrate (NaN input, diverged state...)."""


@dataclass
class PlantStats:
    """What the plant counted during a run."""

    saturated_commands: int = 0  #: motor commands outside [0, omega_max] (saturated)
    steps: int = 0


class Plant(Protocol):
    """What the co-simulation needs of a plant: integer-tick stepping on motor speeds."""

    tick: int
    dt: float
    stats: PlantStats
    ground_z: float  #: the ground plane's z (world NED, m) since the last reset

    @property
    def state(self) -> np.ndarray: ...

    def reset(self, x0: np.ndarray, seed: int, ground_z: float = FREE_AIR_GROUND_Z) -> np.ndarray: ...

    def step(self, omega: np.ndarray) -> np.ndarray: ...


def check_state(x: np.ndarray, what: str = "state") -> np.ndarray:
    """Return ``x`` as a float array of 13, or raise a one-line error naming the bad entry."""
    arr = np.asarray(x, dtype=float).reshape(-1)
    if arr.shape != (quadrotor.NX,):
        raise PlantError(f"{what} has {arr.size} entries, expected {quadrotor.NX} (p, v, q, Omega)")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise PlantError(f"{what} entry {STATE_NAMES[bad[0]]} is {arr[bad[0]]} (not finite)")
    return arr


def check_ground(ground_z: float) -> float:
    """``ground_z`` (m, world NED) as a float, or a one-line error if it is not a finite number."""
    if isinstance(ground_z, bool) or not isinstance(ground_z, (int, float)) or not math.isfinite(ground_z):
        raise PlantError(f"ground height ground_z = {ground_z!r} m must be a finite number (world NED z)")
    return float(ground_z)


class Disturbance:
    """Eq. 13: ``v ~ N(0, sigma^2 I)`` in rad/s^2, a fresh seeded sample every plant step.

    Every plant (built-in or FMU) draws from this one class, so the same seed gives the same
    disturbance sequence whatever integrates the model.
    """

    def __init__(self, sigma: float = 0.0, seed: int = 0) -> None:
        if not np.isfinite(sigma) or sigma < 0:
            raise PlantError(f"disturbance sigma = {sigma!r} rad/s^2 must be finite and >= 0")
        self.sigma = float(sigma)
        self.reset(seed)

    def reset(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)

    def sample(self) -> np.ndarray:
        """This step's angular-acceleration disturbance (rad/s^2, body frame)."""
        if self.sigma == 0.0:
            return np.zeros(quadrotor.ND)
        return self._rng.normal(0.0, self.sigma, quadrotor.ND)


def check_motor_command(omega: np.ndarray, omega_max: float, stats: PlantStats) -> np.ndarray:
    """Validate 4 motor speeds (rad/s); saturate to [0, omega_max] and count if outside."""
    w = np.asarray(omega, dtype=float).reshape(-1)
    if w.shape != (4,):
        raise PlantError(f"motor command {w!r} is not 4 finite motor speeds")
    vals = w.tolist()  # 4 numbers: Python's min and max are cheaper than numpy's reductions
    if not all(map(math.isfinite, vals)):
        raise PlantError(f"motor command {w!r} is not 4 finite motor speeds")
    lo, hi = min(vals), max(vals)
    if lo < 0.0 or hi > omega_max:
        stats.saturated_commands += 1
        w = np.clip(w, 0.0, omega_max)
    return w


@functools.lru_cache(maxsize=8)
def _compiled_step(airframe: Airframe, sim: Sim) -> Path | None:
    """The compiled library of the plant step for ``airframe`` and ``sim`` (generated once per process)."""
    return codegen.compile_functions("qc_plant_step", [_step_function(airframe, sim)])


def free_step(airframe: Airframe, sim: Sim) -> ca.Function:
    """``plant_free_step(x, omega, d) -> x_next``: RK4 of eq. 3 on the motor speeds' wrench, no ground."""
    x, omega, d = ca.SX.sym("x", quadrotor.NX), ca.SX.sym("omega", 4), ca.SX.sym("d", quadrotor.ND)
    step = quadrotor.rk4(quadrotor.dynamics(airframe), sim.dt, sim.substeps, name="plant_step")
    u = ca.mtimes(ca.DM(quadrotor.drive_map(airframe)), omega * omega)
    return ca.Function("plant_free_step", [x, omega, d], [step(x, u, d)], ["x", "omega", "d"], ["x_next"])


def _step_function(airframe: Airframe, sim: Sim) -> ca.Function:
    """``plant_motor_step(x, omega, d, ground_z) -> x_next``: :func:`free_step`, then the ground's contact
    (:func:`model.ground.with_ground`)."""
    return ground.with_ground(free_step(airframe, sim), "plant_motor_step")


class BuiltinPlant:
    """Eq. 3 integrated by RK4 on ``sim.dt`` (``sim.substeps`` sub-steps), the ground's contact
    (:mod:`model.ground`, the plane ``z = ground_z``), |q| renormalised.

    ``compiled`` (default): the step function generated as C and compiled (:mod:`model.codegen`,
    cached), called through ctypes on buffers allocated once; it does the same floating-point
    operations as CasADi evaluating :attr:`_step_fn` (``compiled=False``) and gives the same
    trajectories bit for bit (tested), about ten times faster.
    """

    def __init__(self, airframe: Airframe, sim: Sim, sigma: float = 0.0, compiled: bool = True) -> None:
        self.airframe = airframe
        self.dt = sim.dt
        self.disturbance = Disturbance(sigma)
        self._step_fn = _step_function(airframe, sim)
        self._compiled: codegen.GeneratedFunction | None = None
        if compiled:
            so = _compiled_step(airframe, sim)
            self._compiled = codegen.load(so, [self._step_fn])[self._step_fn.name()]
        self._omega_max = airframe.omega_max
        self.tick = 0
        self._x = hover_state()
        self.ground_z = FREE_AIR_GROUND_Z
        self.stats = PlantStats()

    @property
    def state(self) -> np.ndarray:
        return self._x.copy()

    def reset(self, x0: np.ndarray, seed: int, ground_z: float = FREE_AIR_GROUND_Z) -> np.ndarray:
        """Back to tick 0 at state ``x0`` with a fresh disturbance generator, the ground at ``ground_z``."""
        self.ground_z = check_ground(ground_z)
        self._x = check_state(x0, "initial state").copy()
        self._x[quadrotor.Q] /= np.linalg.norm(self._x[quadrotor.Q])
        self.disturbance.reset(seed)
        self.tick = 0
        self.stats = PlantStats()
        return self.state

    def step(self, omega: np.ndarray) -> np.ndarray:
        """Hold motor speeds ``omega`` (rad/s) for one tick; return the new state."""
        w = check_motor_command(omega, self._omega_max, self.stats)
        d = self.disturbance.sample()
        fn = self._compiled
        if fn is None:
            x = np.asarray(self._step_fn(self._x, w, d, self.ground_z)).reshape(-1)
        else:
            fn.inputs[0][:], fn.inputs[1][:], fn.inputs[2][:] = self._x, w, d
            fn.inputs[3][0] = self.ground_z
            fn.run()
            x = fn.outputs[0].copy()
        q = x[quadrotor.Q]
        q /= math.sqrt(q.dot(q))  # np.linalg.norm's own sum, without its dispatch
        if not math.isfinite(sum(x.tolist())):  # the fast test (NaN or inf anywhere); check_state names the culprit
            check_state(x, f"plant state at tick {self.tick + 1}")
        self._x = x
        self.tick += 1
        self.stats.steps += 1
        return self.state
