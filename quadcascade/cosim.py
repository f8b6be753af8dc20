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
  holds them for h_a (``ticks_a`` plant steps);
* a tick the attitude stage gives no command for (it waits for a reference the wire rejected)
  is counted and flown as the realtime plant's failsafe flies it (:class:`Failsafe`): the run
  goes on to its end and its verdict says why, it never ends in a traceback.

Time is ``t_k = k * dt``, computed from the integer tick, never accumulated.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import numpy as np

from attitude_ctrl.handler import AttitudeHandler
from bridge.messages import ActuatorMsg, M, StateMsg, decode, encode, try_decode
from foundation.config import Config
from foundation.impairment import Impairment
from foundation.rejects import RejectCounter
from foundation.runargs import CONTROLLERS, Controller
from foundation.scenarios import Scenario
from foundation.state import Prediction
from foundation.ticks import ticks_for
from model import quadrotor
from plant.handler import PlantHandler
from plant.simulator import BuiltinPlant, Plant
from position_ctrl.handler import PositionHandler
from quadcascade.result import RunResult, controls_per_tick


def run(cfg: Config, scenario: Scenario, controller: Controller = "cascade", *,
        duration: float | None = None, sigma: float = 0.0, seed: int = 0, preview: bool = True,
        plant: Plant | None = None, plant_name: str = "builtin", ref_delay: float = 0.0, ref_loss: float = 0.0,
        progress: Callable[[float], None] | None = None, observe: Observer | None = None) -> RunResult:
    """Fly ``scenario`` with ``controller`` from its start (hovering at the origin, or landed), in one process.

    The three handlers are the ones the services run; here they exchange the same encoded
    messages through memory instead of MAVLink and Zenoh (:class:`MemoryWire`). Without
    impairments the run is lockstep (as ``quadcascade run --mode lockstep``). ``ref_delay``
    (s) and ``ref_loss`` (probability) impair the position -> attitude link deterministically
    (:func:`reference_link`); the attitude stage then works as in a realtime run, with the
    newest reference it has (and, before the first one, hover thrust). ``observe`` (the live
    view's :class:`quadcascade.view.SimFeed`) is called after every tick with what it computed; it
    only reads (the run flies the same with or without it).
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; use cascade or monolithic")
    n = ticks_for(cfg, scenario.duration if duration is None else duration)
    impaired = ref_delay != 0.0 or ref_loss != 0.0
    plant = BuiltinPlant(cfg.airframe, cfg.sim, sigma) if plant is None else plant
    plant_h = PlantHandler(cfg, plant, "lockstep", n, seed, scenario=scenario)
    link = reference_link(cfg, ref_delay, ref_loss, seed, lambda: plant_h.tick) if impaired else None
    pos_h = PositionHandler(cfg, scenario.setpoint, "lockstep", preview,
                            ground_z=scenario.near_ground_z)
    att_h = AttitudeHandler(cfg, controller, "realtime" if impaired else "lockstep",
                            clock=lambda: plant_h.tick * cfg.sim.dt,  # the runner's own clock: sim time
                            ground_z=scenario.near_ground_z)
    wire = MemoryWire()
    failsafe = Failsafe(cfg)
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
                link.push(ref)
            arrived = link.due()
        for r in arrived:
            received = wire.carry_reference(r)
            if received is not None:
                cmd = att_h.on_reference(received) or cmd
        cmd = att_h.on_state(state) or cmd  # plant -> MAVLink -> attitude stage
        if cmd is None and link is not None:
            cmd = hover_command(cfg, state.tick, scenario.landed)  # no reference has arrived yet
        flown = failsafe.fly(state.tick, cmd)
        if observe is not None:
            observe(state.tick, state.x, ref, flown.omega, att_h)
        state = plant_h.on_actuator(wire.carry(flown))
        if progress is not None and time.perf_counter() >= next_report:
            progress(plant_h.tick / n)
            next_report += 1.0
    result = assemble(cfg, scenario, controller, seed, sigma, preview, plant_h, pos_h.solve_ms, att_h,
                      time.perf_counter() - wall0, plant_name)
    if link is not None:
        result.ref_delay, result.ref_loss, result.refs_lost = ref_delay, ref_loss, link.dropped
    result.refs_rejected = wire.rejected.total
    result.position_solver_failures = pos_h.solver_failures
    result.missed_commands, result.failsafe = failsafe.missed, failsafe.reason
    result.touchdowns = [(tick * cfg.sim.dt, speed) for tick, speed in plant_h.rec.touchdowns]
    return result


class Failsafe:
    """Ticks the attitude stage gave no command for (lockstep: it waits for a reference the wire
    rejected), flown as the realtime plant flies them (docs/conventions.md, Failsafe): the last
    command held for at most ``[sim] command_timeout``, then the motors cut, latched. Each such
    tick is counted; the cut is the run's ``failsafe`` (its verdict's reason)."""

    def __init__(self, cfg: Config) -> None:
        self.dt = cfg.sim.dt
        self.timeout_ticks = max(1, round(cfg.sim.command_timeout / cfg.sim.dt))
        self.omega = quadrotor.hover_speeds(cfg.airframe)
        self.since: int | None = None  #: the first tick of the current gap without a command
        self.missed = 0  #: states the attitude stage gave no command for
        self.reason = ""  #: why the motors were cut ("" if they were not)

    def fly(self, tick: int, cmd: ActuatorMsg | None) -> ActuatorMsg:
        """The command the plant takes at ``tick``: ``cmd`` if there is one (and the motors are not cut)."""
        if cmd is not None and not self.reason:
            self.omega, self.since = cmd.omega, None
            return cmd
        if cmd is None:
            self.missed += 1
            self.since = tick if self.since is None else self.since
        if not self.reason and self.since is not None and tick - self.since >= self.timeout_ticks:
            self.reason = (f"no motor command from the attitude stage since t = {self.since * self.dt:.3f} s, "
                           f"motors cut at t = {tick * self.dt:.3f} s ([sim] command_timeout = "
                           f"{self.timeout_ticks * self.dt:g} s)")
            self.omega = np.zeros_like(self.omega)
        return ActuatorMsg(tick, 0, 0, self.omega)


#: ``observe(tick, x, new prediction or None, motor speeds flown, the attitude handler)``
Observer = Callable[[int, np.ndarray, "Prediction | None", np.ndarray, AttitudeHandler], None]

REFERENCE_LINK = 0x5EED  #: the key of the reference link's loss generator (after the run's seed)


def reference_link(cfg: Config, delay: float, loss: float, seed: int,
                   tick: Callable[[], int]) -> Impairment[Prediction]:
    """The impaired position -> attitude link, on the plant's ``tick``: fixed delay, seeded loss.

    A reference sent at tick k arrives at the first attitude sample at or after
    ``k + round(delay / dt)``; each one is lost with probability ``loss``, drawn from a
    generator of its own (seeded by ``seed`` and :data:`REFERENCE_LINK`, independent of the
    plant's disturbance).
    """
    return Impairment(loss, delay, seed, REFERENCE_LINK, tick, dt=cfg.sim.dt)


def hover_command(cfg: Config, tick: int, landed: bool = False) -> ActuatorMsg:
    """The command before the first reference: hover speeds, or idle motors on the ground (``landed``)."""
    return ActuatorMsg(tick, 0, 0, np.zeros(4) if landed else quadrotor.hover_speeds(cfg.airframe))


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
