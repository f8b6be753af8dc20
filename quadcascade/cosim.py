"""The deterministic in-process co-simulation: plant, attitude and position stages on integer ticks.

One tick is one plant step (``sim.dt``). At tick k, with ``x_k`` the plant state:

* if ``k % ticks_p == 0`` the position stage solves from ``x_k`` (no computation delay in
  this runner);
* cascade: if ``k % ticks_a == 0`` the attitude stage takes the newest prediction and runs
  one RTI step from ``x_k``; its control is held for h_a;
* monolithic: the position stage's first control is held for h_p;
* the mixer turns the control into motor speeds (saturated to the motor box) and the plant
  steps once.

Time is ``t_k = k * dt``, computed from the integer tick, never accumulated.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from attitude_ctrl.stage import AttitudeController
from plant import model
from plant.simulator import BuiltinPlant, Plant
from position_ctrl.stage import MonolithicController, PositionStage
from quadcascade.config import Config
from quadcascade.scenarios import Scenario

ControllerName = Literal["cascade", "monolithic"]

#: a command counts as outside the motor limits above this excess (in units of omega_max^2)
MOTOR_LIMIT_TOL = 1e-6


@dataclass
class RunResult:
    """Everything a run produced, sampled at every tick."""

    scenario: str
    controller: str
    config: Config
    seed: int
    sigma: float
    preview: bool
    ticks: np.ndarray  #: (n+1,) tick numbers 0..n
    t: np.ndarray  #: (n+1,) s, = ticks * dt
    X: np.ndarray  #: (n+1, 13) plant state at each tick
    P_ref: np.ndarray  #: (n+1, 3) position set point at each tick, m
    U: np.ndarray  #: (n, 4) control computed by the controller (before the mixer's saturation)
    omega: np.ndarray  #: (n, 4) motor speeds sent to the plant, rad/s
    solve_ms: dict[str, list[float]] = field(default_factory=dict)
    qp_failures: int = 0
    position_failures: int = 0
    wall_s: float = 0.0
    plant_name: str = "builtin"


def make_plant(cfg: Config, sigma: float) -> Plant:
    return BuiltinPlant(cfg.airframe, cfg.sim, sigma)


def run(cfg: Config, scenario: Scenario, controller: ControllerName = "cascade", *,
        duration: float | None = None, sigma: float = 0.0, seed: int = 0, preview: bool = True,
        plant: Plant | None = None, plant_name: str = "builtin",
        progress: Callable[[float], None] | None = None) -> RunResult:
    """Fly ``scenario`` with ``controller`` from hover at the origin; return the full record."""
    if controller not in ("cascade", "monolithic"):
        raise ValueError(f"unknown controller {controller!r}; use cascade or monolithic")
    duration = scenario.duration if duration is None else duration
    n = round(duration / cfg.sim.dt)
    if n < 1:
        raise ValueError(f"duration {duration} s is shorter than one plant step")
    plant = make_plant(cfg, sigma) if plant is None else plant
    x0 = model.hover_state()
    plant.reset(x0, seed)
    pos = PositionStage(cfg, scenario.setpoint, preview)
    att = AttitudeController(cfg) if controller == "cascade" else None
    mono = MonolithicController(pos) if controller == "monolithic" else None
    ticks_a, ticks_p = cfg.ticks_a, cfg.ticks_p

    X = np.empty((n + 1, model.NX))
    U = np.empty((n, model.NU))
    omega = np.empty((n, 4))
    solve: dict[str, list[float]] = {"position": []}
    if att is not None:
        solve["attitude"] = []
    result_qp_failures = 0
    x = plant.state
    X[0] = x
    u = model.hover_control(cfg.airframe)
    wall0 = time.perf_counter()
    next_report = wall0 + 1.0
    for k in range(n):
        if k % ticks_p == 0:
            traj = pos.step(k, x)
            solve["position"].append(traj.solve_ms)
            if att is not None:
                att.set_reference(traj)
            if mono is not None:
                u = mono.control(traj)
        if att is not None and k % ticks_a == 0:
            sol = att.step(k, x)
            solve["attitude"].append(sol.solve_ms)
            result_qp_failures += 0 if sol.ok else 1
            u = sol.u
        U[k] = u
        omega[k] = model.motor_speeds(cfg.airframe, u)
        x = plant.step(omega[k])
        X[k + 1] = x
        if progress is not None and time.perf_counter() >= next_report:
            progress((k + 1) / n)
            next_report += 1.0
    wall = time.perf_counter() - wall0
    ticks = np.arange(n + 1)
    t = ticks * cfg.sim.dt
    p_ref, _ = scenario.setpoint(t)
    return RunResult(scenario=scenario.name, controller=controller, config=cfg, seed=seed, sigma=sigma,
                     preview=preview, ticks=ticks, t=t, X=X, P_ref=p_ref, U=U, omega=omega, solve_ms=solve,
                     qp_failures=result_qp_failures, wall_s=wall, plant_name=plant_name)


def stderr_progress(label: str) -> Callable[[float], None]:
    """A progress callback printing ``label: NN %`` on stderr."""
    def report(frac: float) -> None:
        print(f"{label}: {frac * 100:5.1f} %", file=sys.stderr, flush=True)
    return report
