"""The attitude stage's side of the wire, without the wire: states and references in, commands out.

Used unchanged by the attitude service (MAVLink to the plant, Zenoh from the position stage)
and by the in-process runner (in-memory queues), so the two give the same trajectory.

* **lockstep**: answers every tick k once it has the state of k and, at position sample
  ticks, the reference computed from that same state. The RTI runs at ticks on the h_a grid;
  in between the last control is repeated (the plant waits for a command every tick). A
  repeated state (a retransmission) gets the cached answer.
* **realtime**: answers only states on the h_a grid, with the newest reference it has
  (resampled from the tick it was computed for); it answers the plant's first state only
  once the first reference is there (and a re-sent state with the same answer again). When
  references stop, it keeps flying the last prediction, and beyond its horizon holds the
  last predicted state; the loss and the recovery are reported as events, and how long it
  held is in the record (a loss that lasts to the end of the run is a lost stage).

**Acceptance** (docs/conventions.md): lockstep takes exactly the state it expects next (the
tick of its last answer plus ``ticks_a``; an older one is a retransmission and gets the
cached answer) and only references for ticks it has reached; realtime takes states within
the window of :class:`foundation.window.TickWindow` and references no later than the newest
state the plant can have published. Inputs from the future and stale ones are rejected and
counted by reason (``future``, ``stale``) in :attr:`AttitudeHandler.counter`.

**Touchdown** (docs/conventions.md, "The ground"): with a ground (``ground_z``, the scenarios that
start on it), a state that has touched down (it would touch the ground at most :data:`TOUCHED_DOWN`
fast with idle motors: on it, or just off it) while the active prediction is a landing (flagged
:data:`~foundation.state.PREDICTION_LANDING`: its reference is on the ground from its next node on)
idles the motors at once, without a step, as a flight controller's land detector does; the
position stage's next sample then sees the vehicle landed and predicts the rest. Without it the
plan's braking thrust, h_p long, lifted the vehicle off the ground it touched between two nodes,
higher at each bounce (up to 0.9 m, touchdowns at 1.7 m/s).

``controller="monolithic"`` is the baseline over the same wires: the first control of each
reference is passed through and held until the next reference (no RTI).
"""

from __future__ import annotations

import array
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from attitude_ctrl.controller import AttitudeController
from bridge.messages import ActuatorMsg, ControlMsg, StateMsg
from foundation.config import Config
from foundation.record import Column
from foundation.rejects import RejectCounter
from foundation.runargs import CONTROLLERS, Controller, RunMode
from foundation.runend import control_fits
from foundation.state import PREDICTION_LANDING, PREDICTION_SHIFTED, Prediction
from foundation.window import TickWindow
from model import ground, quadrotor

#: a control counts as outside the motor limits above this excess (in units of omega_max^2)
MOTOR_LIMIT_TOL = 1e-6
#: the position stage is lost when no new reference arrived in the last this many position samples
#: (a slow stage whose solves overrun h_p still delivers: it is an overrun, not a lost stage)
SILENT_SAMPLES = 4
#: m/s: on a landing, a vehicle that would touch down at most this fast with its motors idle has touched
#: down (on the ground, or off it by micrometres since a touchdown between two of this stage's states:
#: the plant steps every 1 ms, this stage sees every h_a); the descents themselves (0.25 m/s) are faster
TOUCHED_DOWN = 0.1
#: the control of idle motors (no thrust, no torque): read-only, shared by every landed command
IDLE = np.zeros(quadrotor.NU)
IDLE.setflags(write=False)


@dataclass
class AttitudeRecord:
    """What the stage did, in compact arrays (a long realtime run must not grow the process)."""

    solve_ms: array.array[float] = field(default_factory=lambda: array.array("d"))  #: RTI steps, ms
    position_solve_ms: dict[int, float] = field(default_factory=dict)  #: tick -> solve time of its reference
    reference_latency_ms: array.array[float] = field(default_factory=lambda: array.array("f"))  #: publish -> receipt
    qp_failures: int = 0
    references: int = 0
    events: list[str] = field(default_factory=list)
    #: each command sent: its tick and its (F, tau) as computed, before the mixer saturates
    controls: Column = field(default_factory=lambda: Column(1 + quadrotor.NU))
    motor_limit_violations: int = 0  #: commands whose (F, tau) lies outside eq. 5d's motor box
    fallback_references: int = 0  #: references the position stage flagged as a shifted fallback
    hold_s: float = 0.0  #: total time flown on a prediction older than 2 h_p (the reference lost)
    max_reference_age_s: float = 0.0  #: the oldest the active prediction ever got, s
    lost_since_tick: int | None = None  #: flying a prediction older than 2 h_p since this tick (None: not)
    last_reference_at: int = -1  #: the newest state tick when the newest reference arrived
    silent_since_tick: int | None = None  #: at the end: no new reference since this tick (a lost stage)
    landed_ticks: int = 0  #: commands that idled the motors on the ground (touched down on a landing; attitude.json)

    @property
    def commands(self) -> int:
        return self.controls.rows

    @property
    def command_ticks(self) -> np.ndarray:
        """(k,) the tick of each command sent."""
        return self.controls.array()[:, 0].astype(np.int64)

    @property
    def U(self) -> np.ndarray:
        """(k, 4) the (F, tau) of each command, as computed."""
        return self.controls.array()[:, 1:]


class AttitudeHandler:
    def __init__(self, cfg: Config, controller: Controller, mode: RunMode, *,
                 counter: RejectCounter | None = None, clock: Callable[[], float] = time.monotonic,
                 record_dir: Path | None = None, ground_z: float | None = None) -> None:
        if controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {controller!r}; use cascade or monolithic")
        self.cfg = cfg
        self.counter = counter if counter is not None else RejectCounter()
        #: realtime acceptance of states, on ``clock`` (the wall clock; the in-process runner gives its sim clock)
        self.states = TickWindow(cfg.sim.dt, cfg.sim.accept_window, clock=clock)
        self.resyncs = 0  #: the state window re-anchored (foundation.window.TickWindow._resync)
        self._window_ticks = self.states.slack_ticks
        self.controller = controller
        self.mode = mode
        self.ctrl = AttitudeController(cfg) if controller == "cascade" else None
        self.ground_z = ground_z  #: the ground the vehicle can land on (None: none near, free air)
        self._active: Prediction | None = None  #: the prediction flown (None before the first)
        self._landed = False
        self.rec = AttitudeRecord()
        if record_dir is not None:  # a service: spill the commands to the results folder as it flies
            record_dir.mkdir(parents=True, exist_ok=True)
            self.rec.controls = Column(1 + quadrotor.NU, record_dir / ".attitude.U.f64")
        self._pending: StateMsg | None = None
        self._newest_ref: Prediction | None = None
        self._u = quadrotor.hover_control(cfg.airframe)
        self._last_cmd: ActuatorMsg | None = None
        self._lost = False

    @property
    def newest_state_tick(self) -> int | None:
        """The newest state tick taken (lockstep: answered), None before the first."""
        if self.mode == "lockstep":
            return None if self._last_cmd is None else self._last_cmd.tick
        return self.states.newest

    @property
    def _active_tick(self) -> int:
        """The tick of the prediction flown, -1 before the first."""
        return -1 if self._active is None else self._active.tick

    @property
    def waiting_tick(self) -> int | None:
        """The tick of a state received but not yet answered (lockstep: waiting for its reference)."""
        return None if self._pending is None else self._pending.tick

    # -- inputs -------------------------------------------------------------------------------
    def _expected_state(self) -> int:
        """Lockstep: the tick of the next state (0 before the first answer)."""
        return 0 if self._last_cmd is None else self._last_cmd.tick + self.cfg.ticks_a

    def on_reference(self, msg: Prediction, now_ns: int = 0, now: float | None = None) -> ActuatorMsg | None:
        if self.mode == "lockstep":
            hi = self._expected_state()
        else:
            hi = self.states.horizon(now)
        if msg.tick > hi:
            self.counter.reject("future", f"reference for tick {msg.tick}, but no state after tick {hi} can "
                                          "have been published yet")
            return None
        if msg.stamp_ns and now_ns:
            self.rec.reference_latency_ms.append((now_ns - msg.stamp_ns) / 1e6)
        if self._newest_ref is None or msg.tick > self._newest_ref.tick:
            self._newest_ref = msg
            self.rec.references += 1
            self.rec.last_reference_at = max(self.newest_state_tick or 0, msg.tick)
            self.rec.fallback_references += 1 if msg.flags & PREDICTION_SHIFTED else 0
            self.rec.position_solve_ms[msg.tick] = msg.solve_ms
        return self._try(now_ns)

    def answerable(self, states: list[StateMsg]) -> list[StateMsg]:
        """Of a batch of states, those to hand to :meth:`take`. Lockstep: all. Realtime: only the
        newest acceptable state on this stage's grid matters: those on the grid beyond the
        window (to be rejected and counted) and the newest within it; the older ones within it
        are superseded, and those off the grid are dropped (the one grid check)."""
        if self.mode == "lockstep":
            return states
        ta = self.cfg.ticks_a
        hi = self.states.horizon()
        on_grid = [st for st in states if st.tick % ta == 0]
        newest = max((st for st in on_grid if st.tick <= hi), key=lambda st: st.tick, default=None)
        return [st for st in on_grid if st.tick > hi or st is newest]

    def end_fits(self, control: ControlMsg, planned: int) -> str | None:
        """Why the plant's end-of-run message does not fit the run this stage flies (None: it fits)."""
        horizon = None if self.mode == "lockstep" else self.states.horizon()
        return control_fits(control, planned, self.newest_state_tick, self.states.slack_ticks, horizon)

    def on_state(self, msg: StateMsg, now_ns: int = 0, now: float | None = None) -> ActuatorMsg | None:
        """A state as it comes (the in-process runner): realtime answers only states on the grid."""
        if self.mode != "lockstep" and msg.tick % self.cfg.ticks_a:
            return None  # off this stage's grid (the plant publishes on it)
        return self.take(msg, now_ns, now)

    def take(self, msg: StateMsg, now_ns: int = 0, now: float | None = None) -> ActuatorMsg | None:
        """A state on this stage's grid (:meth:`answerable`): the command that answers it, if any."""
        last = self._last_cmd
        if self.mode == "lockstep":
            expected = self._expected_state()
            if msg.tick > expected:
                self.counter.reject("future", f"state for tick {msg.tick}, expected tick {expected}")
                return None
            if msg.tick < expected - self._window_ticks:
                self.counter.reject("stale", f"state for tick {msg.tick}, expected tick {expected}")
                return None
            if last is not None and msg.tick <= last.tick:
                return last if msg.tick == last.tick else None  # a retransmission: the same answer
        else:
            decision = self.states.decide(msg.tick, now)
            if decision in ("future", "stale"):
                self.counter.reject(decision, f"state for tick {msg.tick}, outside [sim] accept_window = "
                                              f"{self.cfg.sim.accept_window:g} s of tick {self.states.newest}")
                return None
            if decision == "duplicate":  # the plant re-sends a state it got no answer to: answer again
                return last if last is not None and msg.tick == last.tick else None
            self.states.accept(msg.tick, now)
            if self.states.resyncs > self.resyncs:
                self.resyncs = self.states.resyncs
                self.rec.events.append(f"tick {msg.tick}: the state window re-anchored on two agreeing states "
                                       "beyond it (its anchor came late: a stall)")
        self._pending = msg
        return self._try(now_ns)

    # -- the decision -------------------------------------------------------------------------
    def _ready(self, tick: int) -> bool:
        ref = self._newest_ref
        if self.mode == "lockstep" and tick % self.cfg.ticks_p == 0:
            return ref is not None and ref.tick == tick
        return True

    def _activate(self, tick: int) -> bool:
        """Switch to the newest reference if it is newer than the active one; True if switched."""
        ref = self._newest_ref
        if ref is None or ref.tick <= self._active_tick or ref.tick > tick:
            return False
        if (tick - ref.tick) % self.cfg.ticks_a:
            return False  # not on this stage's grid (cannot happen with our position stage)
        if self.ctrl is not None:
            self.ctrl.set_reference(ref)
        self._active = ref
        return True

    def _try(self, now_ns: int) -> ActuatorMsg | None:
        st = self._pending
        if st is None or not self._ready(st.tick):
            return None
        if self.mode == "realtime" and self._newest_ref is None:
            return None  # the plant waits for the first command: start only with a reference
        self._pending = None
        tick = st.tick
        switched = self._activate(tick)
        if self._active_tick >= 0:
            self._watch_age(tick)
            if self._touched_down(tick, st.x):
                self._u = IDLE
            elif self.ctrl is not None and tick % self.cfg.ticks_a == 0:
                sol = self.ctrl.step(tick, st.x)
                self.rec.solve_ms.append(sol.solve_ms)
                self.rec.qp_failures += 0 if sol.ok else 1
                self._u = sol.u
            elif self.ctrl is None and switched and self._newest_ref is not None:
                self._u = self._newest_ref.U[0].copy()
        af = self.cfg.airframe
        omega, excess = quadrotor.mix(af, self._u)  # one M^-1 u for the command and the motor-box check
        cmd = ActuatorMsg(tick, now_ns, st.stamp_ns, omega)
        self.rec.controls.append_tagged(float(tick), self._u)
        if excess > MOTOR_LIMIT_TOL:
            self.rec.motor_limit_violations += 1
        self._last_cmd = cmd
        return cmd

    def _touched_down(self, tick: int, x: np.ndarray) -> bool:
        """On the ground on a landing plan (see the module's "Touchdown"): idle; the RTI's warm start
        is dropped once, at the touchdown (a take-off linearises around its reference)."""
        gz, pred = self.ground_z, self._active
        landed = (gz is not None and pred is not None and bool(pred.flags & PREDICTION_LANDING)
                  and ground.idle_touchdown_speed(x, gz, self.cfg.airframe.g) <= TOUCHED_DOWN)
        if landed and not self._landed:
            self.rec.events.append(f"tick {tick} (t = {tick * self.cfg.sim.dt:.3f} s): landed (on the ground on a "
                                   "landing): motors idle")
            if self.ctrl is not None:
                self.ctrl.reset_warm_start()
        self._landed = landed
        self.rec.landed_ticks += landed
        return landed

    def prepare_next(self) -> None:
        """After a command has gone out: resample what the next RTI step will need, so that it
        is not done between the next state's arrival and its command (same result either way)."""
        if self.ctrl is not None and self._last_cmd is not None and self._active_tick >= 0:
            self.ctrl.prepare(self._last_cmd.tick + self.cfg.ticks_a)

    def _watch_age(self, tick: int) -> None:
        age = tick - self._active_tick
        dt = self.cfg.sim.dt
        self.rec.max_reference_age_s = max(self.rec.max_reference_age_s, age * dt)
        limit = 2 * self.cfg.ticks_p
        if age > limit and not self._lost:
            self._lost = True
            self.rec.lost_since_tick = self._active_tick + limit
            self.rec.events.append(f"tick {tick}: no reference for {age * dt:.2f} s: "
                                   f"flying the last prediction (computed at tick {self._active_tick})")
        elif age <= limit and self._lost:
            self._lost = False
            since = self.rec.lost_since_tick or tick
            self.rec.hold_s += (tick - since) * dt
            self.rec.lost_since_tick = None
            self.rec.events.append(f"tick {tick}: reference back after holding {(tick - since) * dt:.2f} s "
                                   f"(computed at tick {self._active_tick})")

    def finish(self, tick: int) -> None:
        """At the end of the run (the last tick): count a hold that is still going on, and whether
        the position stage is silent (no new reference for more than :data:`SILENT_SAMPLES` h_p)."""
        if self._lost and self.rec.lost_since_tick is not None:
            self.rec.hold_s += max(0, tick - self.rec.lost_since_tick) * self.cfg.sim.dt
        if self.rec.references and tick - self.rec.last_reference_at > SILENT_SAMPLES * self.cfg.ticks_p:
            self.rec.silent_since_tick = self.rec.last_reference_at
