"""The position stage's side of the wire, without the wire: states in, reference trajectories out.

* **lockstep**: solves for every state whose tick is a multiple of ``ticks_p``; a repeated
  state (a retransmission) gets the cached answer, so the warm start is never disturbed.
* **realtime**: solves from the first state on the h_a grid at or after each position
  sample time; states that arrive while it is due but off the grid are skipped.

**When a solve fails** (the solver reports no convergence) the stage publishes its previous
solution shifted on by whole samples, flagged :data:`~foundation.state.PREDICTION_SHIFTED`,
not the unconverged iterate (only the very first solve, with nothing to shift, sends its
iterate, flagged :data:`~foundation.state.PREDICTION_UNCONVERGED`). Failures and, in
realtime, solves slower than ``h_p`` (overruns, flagged
:data:`~foundation.state.PREDICTION_LATE`) are counted and reported as events.

**Acceptance** (docs/conventions.md): lockstep takes states up to the next tick it must solve
for (the plant cannot pass it without this stage's answer); realtime takes states within
the window of :class:`foundation.window.TickWindow`. Others are rejected and counted by
reason (``future``, ``stale``) in :attr:`PositionHandler.counter`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from bridge.messages import ControlMsg, SetpointMsg, StateMsg
from foundation.config import Config
from foundation.rejects import RejectCounter
from foundation.runargs import RunMode
from foundation.runend import control_fits
from foundation.scenarios import Setpoint
from foundation.setpoints import SetpointPlan, envelope_violation
from foundation.state import PREDICTION_LATE, PREDICTION_UNCONVERGED, Prediction
from foundation.window import TickWindow
from position_ctrl.controller import PositionController

#: events reported one by one; beyond this, one in :data:`EVENT_EVERY`
EVENTS_IN_FULL = 10
EVENT_EVERY = 100


class PositionHandler:
    def __init__(self, cfg: Config, setpoint: Setpoint, mode: RunMode, preview: bool = True, *,
                 counter: RejectCounter | None = None, clock: Callable[[], float] = time.monotonic,
                 ground_z: float | None = None) -> None:
        self.cfg = cfg
        #: the scenario's set points, then the ground station's (foundation.setpoints; without one: the scenario's)
        self.plan = SetpointPlan(setpoint)
        self.controller = PositionController(cfg, self.plan, preview, ground_z)  # ground_z: the track stays above it
        self._setpoints: list[SetpointMsg] = []  #: accepted, waiting for their sample (by tick, then seq)
        self._setpoint_seq = -1  #: the newest seq accepted
        self.setpoints: list[dict[str, float | int | list[float]]] = []  #: those applied: at which tick, what
        self.mode = mode
        self.counter = counter if counter is not None else RejectCounter()
        #: realtime acceptance of states (a restarted stage joins the running flight through it)
        self.window = TickWindow(cfg.sim.dt, cfg.sim.accept_window, clock=clock)
        self._next_due = 0
        self._last: Prediction | None = None
        self._newest = -1
        self.solve_ms: list[float] = []
        self.solver_failures = 0  #: solves whose solver did not report convergence (a shifted fallback sent)
        self.overruns = 0  #: realtime solves slower than h_p
        self.events: list[str] = []
        self.resyncs = 0  #: realtime: the state window re-anchored (foundation.window.TickWindow._resync)

    @property
    def newest_state_tick(self) -> int | None:
        return None if self._newest < 0 else self._newest

    def answerable(self, msgs: list[StateMsg]) -> list[StateMsg]:
        """Of a batch of states, those to hand to :meth:`on_state`. Lockstep: all. Realtime: solve
        from the newest acceptable state: those beyond the window (to be rejected and counted) and
        the newest within it; the older ones within it are superseded."""
        if self.mode == "lockstep":
            return msgs
        hi = self.window.horizon()
        newest = max((m for m in msgs if m.tick <= hi), key=lambda m: m.tick, default=None)
        return [m for m in msgs if m.tick > hi or m is newest]

    def end_fits(self, msg: ControlMsg, planned: int) -> str | None:
        """Why the plant's end-of-run message does not fit the run this stage flies (None: it fits).

        A realtime stage that has taken no state yet (restarted mid-flight, still joining) takes a
        completion at the run's planned end: it cannot check the tick against states it never saw,
        and the word reaches it only over the authenticated Zenoh session, whose access control lets
        the bridge alone put it (docs/security.md). Refusing it would count the late start as a
        rejected input; the run's verdict says that the stage was lost, if it was."""
        if (self.mode == "realtime" and self.newest_state_tick is None and msg.complete
                and msg.planned == planned and msg.tick == planned):
            self.events.append(f"the run ended (tick {msg.tick}) before this stage took a state")
            return None
        return control_fits(msg, planned, self.newest_state_tick, self.window.slack_ticks, self._horizon())

    def _horizon(self) -> int:
        """The newest tick the plant can be at now. Realtime: the window's clock. Lockstep: the next
        tick this stage must solve for (the plant cannot pass it without this stage's answer; the
        bridge forwards only the states around the samples, :func:`foundation.ticks.position_input`)."""
        if self.mode == "realtime":
            return self.window.horizon()
        return self._next_solve()

    def _next_solve(self) -> int:
        last = self._last
        return 0 if last is None else (last.tick // self.cfg.ticks_p + 1) * self.cfg.ticks_p

    def on_state(self, msg: StateMsg, now: float | None = None) -> Prediction | None:
        """A reference when this state is one the stage solves for (or re-asks for), else None."""
        last = self._last
        if last is not None and msg.tick == last.tick:
            return last  # retransmitted state: same answer
        if self.mode == "lockstep":
            next_solve = self._next_solve()
            if msg.tick > next_solve:
                self.counter.reject("future", f"state for tick {msg.tick}, but the plant cannot pass tick "
                                              f"{next_solve} before this stage answers it")
                return None
            if msg.tick < self._newest - self.window.slack_ticks:
                self.counter.reject("stale", f"state for tick {msg.tick}, the newest is tick {self._newest}")
                return None
            self._newest = max(self._newest, msg.tick)
            if msg.tick % self.cfg.ticks_p or msg.tick < next_solve:
                return None
        else:
            decision = self.window.decide(msg.tick, now)
            if decision in ("future", "stale"):
                self.counter.reject(decision, f"state for tick {msg.tick}, outside [sim] accept_window = "
                                              f"{self.cfg.sim.accept_window:g} s of tick {self.window.newest}")
                return None
            if decision == "duplicate":
                return None
            self.window.accept(msg.tick, now)
            self._newest = msg.tick
            if self.window.resyncs > self.resyncs:
                self.resyncs = self.window.resyncs
                self._event(self.resyncs, f"tick {msg.tick}: the state window re-anchored on two agreeing states "
                                          "beyond it (its anchor came late: a stall)")
            if msg.tick < self._next_due or msg.tick % self.cfg.ticks_a:
                return None
        return self._solve(msg)

    def on_setpoint(self, msg: SetpointMsg) -> None:
        """A ground station's set point from the vehicle: kept until the first sample at or after its
        tick, if it is inside the envelope, newer than the last (``seq``) and its tick one the stage
        expects (from the acceptance window behind its newest state to one sample ahead of it); else
        refused and counted (``envelope``, ``stale``, ``future``)."""
        why = envelope_violation(self.cfg.envelope, msg.p, msg.speed)
        if why is not None:
            self.counter.reject("envelope", f"set point {msg.seq} for tick {msg.tick}: {why}")
            return
        if msg.seq <= self._setpoint_seq:
            self.counter.reject("stale", f"set point {msg.seq}, after set point {self._setpoint_seq}")
            return
        newest, slack = self._newest, self.window.slack_ticks
        if newest >= 0 and msg.tick < newest - slack:
            self.counter.reject("stale", f"set point {msg.seq} for tick {msg.tick}, the newest state is tick {newest}")
            return
        if newest >= 0 and msg.tick > newest + slack + self.cfg.ticks_p:
            self.counter.reject("future", f"set point {msg.seq} for tick {msg.tick}, the newest state is tick "
                                          f"{newest}")
            return
        self._setpoint_seq = msg.seq
        self._setpoints.append(msg)
        self._setpoints.sort(key=lambda m: (m.tick, m.seq))

    def _apply_setpoints(self, tick: int) -> None:
        """The set points due at the sample ``tick`` (theirs at or before it), in order: the plan moves on from here."""
        due = self._setpoints
        while due and due[0].tick <= tick:
            sp = due.pop(0)
            t0 = tick * self.cfg.sim.dt
            self.plan.apply(t0, sp.p, sp.yaw, sp.speed)
            self.setpoints.append({"tick": tick, "seq": sp.seq, "t0": t0, "p": sp.p.tolist(), "yaw": sp.yaw,
                                   "speed": sp.speed})
            self._event(len(self.setpoints), f"t = {t0:.3f} s: set point {sp.seq} "
                                             f"({', '.join(f'{v:.2f}' for v in sp.p)}) m from the ground station, "
                                             f"at {sp.speed:g} m/s")

    def _solve(self, msg: StateMsg) -> Prediction:
        if self._setpoints:
            self._apply_setpoints(msg.tick)
        pred = self.controller.step(msg.tick, msg.x)
        self.solve_ms.append(pred.solve_ms)
        info = self.controller.ocp.info
        last = self._last
        t = msg.tick * self.cfg.sim.dt
        flags = pred.flags  # the OCP's (a landing); a late solve's and a failure's added here
        if self.mode == "realtime" and pred.solve_ms > self.cfg.position.h * 1e3:
            self.overruns += 1
            flags |= PREDICTION_LATE
            self._event(self.overruns, f"t = {t:.3f} s: position solve took {pred.solve_ms:.1f} ms, longer than "
                                       f"h_p = {self.cfg.position.h * 1e3:g} ms (overrun {self.overruns})")
        if info is not None and not info.success:
            self.solver_failures += 1
            if last is not None:
                samples = (msg.tick - last.tick) // self.cfg.ticks_p
                pred = last.shifted(last.tick + samples * self.cfg.ticks_p, msg.x, samples, pred.solve_ms, flags)
                what = f"flying the previous solution shifted by {samples} sample(s)"
            else:
                pred = pred.flagged(flags | PREDICTION_UNCONVERGED)
                what = "no previous solution to shift: sending the iterate, flagged unconverged"
            self._event(self.solver_failures, f"t = {t:.3f} s: position solve did not converge ({info.status}, "
                                              f"{info.iterations} iterations): {what} "
                                              f"(failure {self.solver_failures})")
        elif flags != pred.flags:
            pred = pred.flagged(flags)
        self._next_due = (msg.tick // self.cfg.ticks_p + 1) * self.cfg.ticks_p
        self._last = pred
        return pred

    def _event(self, count: int, text: str) -> None:
        if count <= EVENTS_IN_FULL or count % EVENT_EVERY == 0:
            self.events.append(text)
