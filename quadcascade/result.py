"""The record of a run: what the whole top layer shares (CLI, launcher, recorder, metrics, reports, paper).

:class:`RunResult` is everything a run produced, sampled at every tick, whichever way it was
flown: the in-process runner (:mod:`quadcascade.cosim`) builds it from the handlers' records,
the recorder (:mod:`quadcascade.recorder`) from a distributed run's results folder.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from foundation.config import Config
from model import quadrotor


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
    U: np.ndarray  #: (n, 4) control computed by the controller (before the mixer's saturation), held per tick
    omega: np.ndarray  #: (n, 4) motor speeds sent to the plant, rad/s
    solve_ms: dict[str, list[float]] = field(default_factory=dict)
    qp_failures: int = 0
    motor_limit_violations: int = 0  #: commands outside eq. 5d's motor box (counted by the attitude stage)
    wall_s: float = 0.0
    plant_name: str = "builtin"
    ref_delay: float = 0.0  #: s, in-process impairment of the position -> attitude link
    ref_loss: float = 0.0  #: probability
    refs_lost: int = 0
    refs_rejected: int = 0  #: references the attitude stage refused (non-finite, |q| far from 1)
    position_solver_failures: int = 0  #: position solves whose solver did not report success (flown anyway)
    missed_commands: int = 0  #: states (every h_a) the in-process attitude stage gave no command for
    failsafe: str = ""  #: why the motors were cut in process ("" if they were not; :class:`quadcascade.cosim.Failsafe`)
    touchdowns: list[tuple[float, float]] = field(default_factory=list)  #: (t s, vertical speed m/s) per touchdown


def controls_per_tick(cfg: Config, n: int, ticks: np.ndarray, U: np.ndarray) -> np.ndarray:
    """(n, 4): each command's (F, tau) held from its tick to the next command's (hover before the first)."""
    out = np.tile(quadrotor.hover_control(cfg.airframe), (n, 1))
    ticks = np.asarray(ticks, dtype=np.int64)
    for i, k in enumerate(ticks):
        if k >= n:
            break
        end = int(ticks[i + 1]) if i + 1 < len(ticks) else n
        out[k:min(end, n)] = U[i]
    return out
