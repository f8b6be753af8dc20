"""The plant's side of the wire, without the wire: actuator messages in, state messages out.

:class:`PlantHandler` is what the plant service runs between its sockets and what the
in-process runner runs between in-memory queues, so both give the same trajectory.

The plant integrates on ``dt`` but publishes its state every ``h_a`` (the attitude stage's
sample time; the stages use no other states), as a simulator that runs faster than its
sensor output.

* **lockstep**: the plant is the clock master. It publishes the state of tick k and steps
  only when the actuator command stamped k arrives: :meth:`on_actuator` then holds it for
  ``ticks_a`` plant steps and returns the state of tick k + ticks_a. Commands for other
  ticks are duplicates or strays and are ignored.
* **realtime**: :meth:`on_actuator` stores a command; the service calls :meth:`advance`
  every ``dt`` of wall-clock time, which steps with the command it holds. A command that
  arrives after the plant has passed ``tick + ticks_a`` is a deadline miss. **Failsafe**: the
  plant holds the last command at most ``[sim] command_timeout``; then it cuts the motors
  (zero speed, as PX4's simulators do when the flight controller goes silent), logs the
  event with its tick, and keeps integrating and recording until the end of the run; the
  cut is latched (a flight controller that comes back does not restart the motors).
* **Disarmed**: a command whose HIL_ACTUATOR_CONTROLS says the flight controller is disarmed
  (``MAV_MODE_FLAG_SAFETY_ARMED`` clear; ``armed=False`` to :meth:`on_actuator`) idles the
  motors (zero speed, whatever the command says) until an armed command comes; the plant
  records the ticks flown disarmed (from above the ground: a vehicle parked disarmed on the ground,
  before a take-off or after a landing, is no fault) and each change as an event (docs/gcs.md).

**The ground** (docs/conventions.md, "The ground"): the scenario says where the ground is and how the
run starts (:meth:`foundation.scenarios.Scenario.initial_state`: hovering at the origin, or landed at
home with the motors idle); the plant resets to it. Every step that brings the vehicle from above the
ground onto it is a **touchdown**, recorded with its tick and its speed
(:func:`model.ground.touchdown_speed`); the verdict weighs them against ``[verdict]
max_touchdown_speed`` (``hard_landing``, docs/verdicts.md).

**Acceptance** (docs/conventions.md): the plant is the clock, so a command is acceptable only
if it answers a state it has published: lockstep exactly the tick it waits for (older ticks
are retransmissions, ignored), realtime a tick no later than its own and no older than
``[sim] accept_window``. Commands from the future and stale commands are rejected and
counted by reason (``future``, ``stale``).
"""

from __future__ import annotations

import array
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bridge.messages import ActuatorMsg, StateMsg
from foundation.config import Config
from foundation.record import TrajectoryLog
from foundation.rejects import RejectCounter
from foundation.runargs import RunMode
from foundation.scenarios import SCENARIOS, Scenario
from foundation.state import NMOTORS, NX
from model import ground, quadrotor
from plant.simulator import Plant


@dataclass
class PlantRecord:
    """What the plant saw during a run (counters, and the latencies as a compact array)."""

    control_latency_ms: array.array[float] = field(default_factory=lambda: array.array("f"))  #: state -> command
    deadline_misses: int = 0
    stale_commands: int = 0  #: duplicates / retransmissions of commands already taken
    commands: int = 0
    held_ticks: int = 0  #: realtime ticks stepped with no command newer than the previous tick's
    max_command_gap_ms: float = 0.0  #: realtime: the longest the plant went without a new command
    failsafe_tick: int | None = None  #: realtime: the tick the motors were cut at
    failsafe_reason: str = ""
    events: list[str] = field(default_factory=list)
    #: plant steps from above the ground with the motors idled because the flight controller was disarmed
    disarmed_ticks: int = 0
    disarms: list[int] = field(default_factory=list)  #: the ticks the flight controller disarmed at
    arms: list[int] = field(default_factory=list)  #: the ticks it armed again at
    touchdowns: list[tuple[int, float]] = field(default_factory=list)  #: (tick, vertical speed m/s) of each touchdown


class PlantHandler:
    """Steps a plant on actuator messages; keeps the record the metrics are computed from.

    ``record_dir``: spill the trajectory to raw files there (services; bounded memory);
    ``counter``: where rejected commands are counted (the service's link counter); ``scenario``: where
    the ground is and how the run starts (default: hovering at the origin, the ground in free air).
    """

    def __init__(self, cfg: Config, plant: Plant, mode: RunMode, n_ticks: int, seed: int, *,
                 record_dir: Path | None = None, counter: RejectCounter | None = None,
                 scenario: Scenario | None = None) -> None:
        self.cfg = cfg
        self.plant = plant
        self.mode = mode
        self.n_ticks = n_ticks
        self.rec = PlantRecord()
        self.log = TrajectoryLog(NX, NMOTORS, record_dir)
        self.counter = counter if counter is not None else RejectCounter()
        sc = scenario if scenario is not None else SCENARIOS["hover"]
        x0 = plant.reset(sc.initial_state(), seed, sc.ground_z)
        self.log.append_state(x0)
        self._x = x0
        self._omega = np.zeros(NMOTORS) if sc.landed else quadrotor.hover_speeds(cfg.airframe)
        self._cmd_tick = -1
        self._cmd_at = 0  #: realtime: the plant tick when the newest command was taken
        self._timeout_ticks = max(1, round(cfg.sim.command_timeout / cfg.sim.dt))
        self._window_ticks = max(cfg.ticks_a, round(cfg.sim.accept_window / cfg.sim.dt))
        self.clock_start: float | None = None  #: perf_counter() when the run's clock started (services)
        self.armed = True  #: the flight controller's armed flag of the newest command taken
        # the stamps of the states published in the accept window, by tick: the control latency of a
        # command that does not echo its state's stamp (the standard wire: HIL_ACTUATOR_CONTROLS)
        self._stamps: list[tuple[int, int]] = [(-1, 0)] * (self._window_ticks // cfg.ticks_a + 2)

    @property
    def tick(self) -> int:
        return self.plant.tick

    @property
    def done(self) -> bool:
        return self.plant.tick >= self.n_ticks

    @property
    def failsafe(self) -> bool:
        return self.rec.failsafe_tick is not None

    def state_msg(self, stamp_ns: int = 0) -> StateMsg:
        """The current state as a message (``stamp_ns``: wall-clock send time, 0 in lockstep)."""
        tick = self.plant.tick
        if stamp_ns:
            self._stamps[self._slot(tick)] = (tick, stamp_ns)
        return StateMsg(tick, stamp_ns, self.plant.state)

    def _step(self, omega: np.ndarray) -> None:
        if not self.armed and not ground.on_ground(self._x, self.plant.ground_z):  # parked disarmed is no fault
            self.rec.disarmed_ticks += 1
        x = self.plant.step(omega)
        self.log.append_step(omega, x)
        speed = ground.touchdown_speed(self._x, x, self.plant.ground_z)
        if speed is not None:
            self.rec.touchdowns.append((self.plant.tick, speed))
        self._x = x

    def _reject(self, msg: ActuatorMsg, reason: str, detail: str) -> None:
        self.counter.reject(reason, f"command for tick {msg.tick} {detail} (plant at tick {self.plant.tick})")

    def _arming(self, armed: bool, tick: int) -> None:
        """The armed flag of a command taken at plant tick ``tick``: record a change."""
        if armed == self.armed:
            return
        self.armed = armed
        (self.rec.arms if armed else self.rec.disarms).append(tick)
        at = f"tick {tick} (t = {tick * self.cfg.sim.dt:.3f} s)"
        self.rec.events.append(f"{at}: the flight controller armed again: motors follow its commands" if armed else
                               f"{at}: the flight controller is disarmed: motors idle")

    def on_actuator(self, msg: ActuatorMsg, now_ns: int = 0, armed: bool = True) -> StateMsg | None:
        """Take a command. Lockstep: if it is the one awaited, step and return the next state.

        ``armed``: the flight controller's SAFETY_ARMED flag sent with it; False idles the motors."""
        tick = self.plant.tick
        if msg.tick > tick:
            self._reject(msg, "future", "answers a state not yet published")
            return None
        if self.mode == "lockstep":
            if msg.tick < tick - self._window_ticks:
                self._reject(msg, "stale", "is older than any retransmission")
                return None
            if msg.tick != tick or self.done:
                self.rec.stale_commands += 1
                return None
            self._latency(msg, now_ns)
            self.rec.commands += 1
            self._arming(armed, tick)
            self._omega = msg.omega if armed else np.zeros(NMOTORS)
            for _ in range(min(self.cfg.ticks_a, self.n_ticks - tick)):
                self._step(self._omega)
            return None if self.done else self.state_msg()
        # realtime: take it unless it is older than the window or a duplicate
        if msg.tick < tick - self._window_ticks:
            self._reject(msg, "stale", f"is older than [sim] accept_window = {self.cfg.sim.accept_window:g} s")
            return None
        if msg.tick <= self._cmd_tick:
            self.rec.stale_commands += 1
            return None
        self._latency(msg, now_ns)
        self.rec.commands += 1
        if tick > msg.tick + self.cfg.ticks_a:
            self.rec.deadline_misses += 1
        if self.rec.commands > 1:  # the first one starts the clock
            gap = (tick - self._cmd_at) * self.cfg.sim.dt * 1e3
            self.rec.max_command_gap_ms = max(self.rec.max_command_gap_ms, gap)
        self._cmd_tick, self._cmd_at = msg.tick, tick
        self._arming(armed, tick)
        if not self.failsafe:
            self._omega = msg.omega if armed else np.zeros(NMOTORS)
        return None

    def _slot(self, tick: int) -> int:
        """Where the stamp of the state of ``tick`` is kept (a ring over the accept window)."""
        return (tick // self.cfg.ticks_a) % len(self._stamps)

    def sent_ns(self, msg: ActuatorMsg) -> int:
        """When the state ``msg`` answers was stamped: the stamp the command echoes (the exact
        wire), else the plant's own record of it (0 if it is not in the accept window)."""
        if msg.state_stamp_ns:
            return msg.state_stamp_ns
        tick, stamp = self._stamps[self._slot(msg.tick)]
        return stamp if tick == msg.tick else 0

    def _latency(self, msg: ActuatorMsg, now_ns: int) -> None:
        if now_ns and msg.tick > 0:  # tick 0 waits for both stages' cold start
            sent = self.sent_ns(msg)
            if sent:
                self.rec.control_latency_ms.append((now_ns - sent) / 1e6)

    def advance(self, stamp_ns: int) -> StateMsg | None:
        """Realtime: one plant step with the command held now; the new state when it is published."""
        tick = self.plant.tick
        if self._cmd_tick < tick - self.cfg.ticks_a:
            self.rec.held_ticks += 1
        if not self.failsafe and tick - self._cmd_at > self._timeout_ticks:
            self._cut(tick, f"no valid motor command for {(tick - self._cmd_at) * self.cfg.sim.dt * 1e3:.0f} ms "
                            f"(the newest answers tick {self._cmd_tick}), above [sim] command_timeout = "
                            f"{self.cfg.sim.command_timeout:g} s")
        self._step(self._omega)
        return self.state_msg(stamp_ns) if self.plant.tick % self.cfg.ticks_a == 0 else None

    def _cut(self, tick: int, reason: str) -> None:
        self.rec.failsafe_tick = tick
        self.rec.failsafe_reason = reason
        self._omega = np.zeros(NMOTORS)
        self.rec.events.append(f"tick {tick} (t = {tick * self.cfg.sim.dt:.3f} s): failsafe, motors off: {reason}")

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """``(X (n+1, 13), omega (n, 4))`` so far."""
        return self.log.arrays()
