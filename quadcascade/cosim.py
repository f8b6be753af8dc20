"""The deterministic in-process co-simulation: plant, attitude and position stages on integer ticks.

It runs the very handlers the services run (``plant/handler.py``, ``attitude_ctrl/handler.py``,
``position_ctrl/handler.py``) in lockstep, passing the encoded messages through memory. One
tick is one plant step (``sim.dt``). At tick k, with ``x_k`` the plant state:

* the plant publishes ``x_k`` every h_a (``k % ticks_a == 0``);
* if ``k % ticks_p == 0`` the position stage solves from ``x_k`` (no computation delay in
  this runner) and the attitude stage waits for that prediction;
* cascade: the attitude stage runs one RTI step from ``x_k`` on the newest prediction;
  monolithic: it passes the position stage's first control through, held for h_p;
* the mixer turns the control into motor speeds (saturated to the motor box) and the plant
  holds them for h_a (``ticks_a`` plant steps).

Time is ``t_k = k * dt``, computed from the integer tick, never accumulated.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from attitude_ctrl.handler import AttitudeHandler
from bridge.messages import ActuatorMsg, M, StateMsg, decode, encode, try_decode
from foundation.config import Config
from foundation.rejects import RejectCounter
from foundation.runargs import CONTROLLERS, Controller
from foundation.scenarios import Scenario
from foundation.state import Prediction
from foundation.ticks import ticks_for
from model import quadrotor
from plant.handler import PlantHandler
from plant.simulator import BuiltinPlant, Plant
from position_ctrl.handler import PositionHandler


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


def run(cfg: Config, scenario: Scenario, controller: Controller = "cascade", *,
        duration: float | None = None, sigma: float = 0.0, seed: int = 0, preview: bool = True,
        plant: Plant | None = None, plant_name: str = "builtin", ref_delay: float = 0.0, ref_loss: float = 0.0,
        progress: Callable[[float], None] | None = None) -> RunResult:
    """Fly ``scenario`` with ``controller`` from hover at the origin, in one process.

    The three handlers are the ones the services run; here they exchange the same encoded
    messages through memory instead of MAVLink and Zenoh (:class:`MemoryWire`). Without
    impairments the run is lockstep (as ``quadcascade run --mode lockstep``). ``ref_delay``
    (s) and ``ref_loss`` (probability) impair the position -> attitude link deterministically
    (:class:`ReferenceLink`); the attitude stage then works as in a realtime run, with the
    newest reference it has (and, before the first one, hover thrust).
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; use cascade or monolithic")
    n = ticks_for(cfg, scenario.duration if duration is None else duration)
    impaired = ref_delay != 0.0 or ref_loss != 0.0
    link = ReferenceLink(cfg, ref_delay, ref_loss, seed) if impaired else None
    plant = BuiltinPlant(cfg.airframe, cfg.sim, sigma) if plant is None else plant
    plant_h = PlantHandler(cfg, plant, "lockstep", n, seed)
    pos_h = PositionHandler(cfg, scenario.setpoint, "lockstep", preview)
    att_h = AttitudeHandler(cfg, controller, "realtime" if impaired else "lockstep",
                            clock=lambda: plant_h.tick * cfg.sim.dt)  # the runner's own clock: sim time
    wire = MemoryWire()
    wall0 = time.perf_counter()
    next_report = wall0 + 1.0
    state: StateMsg | None = plant_h.state_msg()
    while state is not None:
        state = wire.carry(state)  # one encoding: the bridge's Zenoh copy and MAVLink's exact TUNNEL are the same bytes
        ref = pos_h.on_state(state)  # plant -> bridge -> Zenoh -> position stage
        cmd: ActuatorMsg | None = None
        arrived = [ref] if link is None and ref is not None else []
        if link is not None:
            if ref is not None:
                link.send(ref, state.tick)
            arrived = link.deliver(state.tick)
        for r in arrived:
            received = wire.carry_reference(r)
            if received is not None:
                cmd = att_h.on_reference(received) or cmd
        cmd = att_h.on_state(state) or cmd  # plant -> MAVLink -> attitude stage
        if cmd is None:
            if link is None:
                raise RuntimeError(f"attitude stage gave no command for tick {state.tick}")
            cmd = hover_command(cfg, state.tick)  # no reference has arrived yet
        state = plant_h.on_actuator(wire.carry(cmd))
        if progress is not None and time.perf_counter() >= next_report:
            progress(plant_h.tick / n)
            next_report += 1.0
    result = assemble(cfg, scenario, controller, seed, sigma, preview, plant_h, pos_h.solve_ms, att_h,
                      time.perf_counter() - wall0, plant_name)
    if link is not None:
        result.ref_delay, result.ref_loss, result.refs_lost = ref_delay, ref_loss, link.lost
    result.refs_rejected = wire.rejected.total
    result.position_solver_failures = pos_h.solver_failures
    return result


class ReferenceLink:
    """A deterministic impaired position -> attitude link: fixed delay, seeded random loss.

    A reference sent at tick k arrives at the first attitude sample at or after
    ``k + round(delay / dt)``; each one is lost with probability ``loss``, drawn from a
    generator of its own (seeded by ``seed``, independent of the plant's disturbance).
    """

    def __init__(self, cfg: Config, delay: float, loss: float, seed: int) -> None:
        if not (np.isfinite(delay) and delay >= 0):
            raise ValueError(f"reference delay {delay!r} s must be a finite number >= 0")
        if not (np.isfinite(loss) and 0 <= loss < 1):
            raise ValueError(f"reference loss {loss!r} must be a probability in [0, 1)")
        self.delay_ticks = round(delay / cfg.sim.dt)
        self.loss = loss
        self._rng = np.random.default_rng([seed, 0x5EED])
        self._queue: deque[tuple[int, Prediction]] = deque()
        self.lost = 0

    def send(self, ref: Prediction, tick: int) -> None:
        if self.loss and self._rng.random() < self.loss:
            self.lost += 1
            return
        self._queue.append((tick + self.delay_ticks, ref))

    def deliver(self, tick: int) -> list[Prediction]:
        out = []
        while self._queue and self._queue[0][0] <= tick:
            out.append(self._queue.popleft()[1])
        return out


def hover_command(cfg: Config, tick: int) -> ActuatorMsg:
    return ActuatorMsg(tick, 0, 0, quadrotor.hover_speeds(cfg.airframe))


class MemoryWire:
    """The in-memory transport: every message is encoded and decoded as on the real wires.

    A reference the receiver rejects (e.g. the prediction of a solver that broke down while
    the vehicle crashes) is dropped and counted, as the attitude service does; states and
    commands come from this process's own plant and stages and must always be valid.
    """

    def __init__(self) -> None:
        self.rejected = RejectCounter()

    def carry(self, msg: M) -> M:
        return decode(encode(msg), type(msg))

    def carry_reference(self, msg: Prediction) -> Prediction | None:
        return try_decode(encode(msg), self.rejected, Prediction)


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


def assemble(cfg: Config, scenario: Scenario, controller: Controller, seed: int, sigma: float, preview: bool,
             plant_h: PlantHandler, position_ms: list[float], att_h: AttitudeHandler, wall_s: float,
             plant_name: str) -> RunResult:
    """A :class:`RunResult` from the handlers' records."""
    X, omega = plant_h.trajectory()
    ticks = np.arange(len(X))
    t = ticks * cfg.sim.dt
    p_ref, _ = scenario.setpoint(t)
    solve: dict[str, list[float]] = {"position": list(position_ms)}
    rec = att_h.rec
    if controller == "cascade":
        solve["attitude"] = list(rec.solve_ms)
    U = controls_per_tick(cfg, len(omega), rec.command_ticks, rec.U)
    return RunResult(scenario=scenario.name, controller=controller, config=cfg, seed=seed, sigma=sigma,
                     preview=preview, ticks=ticks, t=t, X=X, P_ref=p_ref, U=U, omega=omega, solve_ms=solve,
                     qp_failures=rec.qp_failures if controller == "cascade" else 0,
                     motor_limit_violations=rec.motor_limit_violations, wall_s=wall_s, plant_name=plant_name)


def stderr_progress(label: str) -> Callable[[float], None]:
    """A progress callback printing ``label: NN %`` on stderr."""
    def report(frac: float) -> None:
        print(f"{label}: {frac * 100:5.1f} %", file=sys.stderr, flush=True)
    return report
