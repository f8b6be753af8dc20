"""The plant handler on the wires: its MAVLink links and its two clocks, what the plant
service's routes and timers call.

* :class:`PlantLinks`: the three MAVLink sockets, the state datagram (every one to the attitude
  stage; to the bridge only the ticks it needs), the end-of-run messages.
* :class:`Lockstep`: the plant is the clock master (as PX4 SITL's simulator): it sends the state
  of tick k and steps only when the command stamped k arrives, re-sending the state while it
  waits (:class:`Retransmit`: a timeout that adapts to the measured round trip and backs off).
* :class:`Realtime`: it re-sends the initial state until the first command answers it, then
  steps every ``dt`` of wall-clock time with the command it holds (timing each hop,
  :mod:`foundation.hops`, and how late each step ran against its deadline,
  :class:`foundation.host.Lateness`: the host verdict's figures).

Either clock's :meth:`finish` writes the record (``plant.npz``, ``plant.json``) and tells the
peers the run is over.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bridge import mavlink_mapping as mav
from bridge import security
from bridge.mavlink_mapping import armed_by_tick
from bridge.mavlink_udp import MavConnection
from bridge.messages import CONTROL_COMPLETE, CONTROL_FAILED, ControlMsg, StateMsg
from foundation import hops, service
from foundation.errors import PeerError
from foundation.hops import HopLog
from foundation.host import Lateness
from foundation.rejects import RejectCounter
from foundation.runtime import Outcome, Runtime, Timer
from foundation.stats import summary
from foundation.ticks import position_input
from plant.handler import PlantHandler


class Retransmit:
    """Lockstep's re-send timeout: RFC 6298's estimator of the round trip, doubled per re-send.

    ``timeout`` is ``srtt + 4 rttvar``, kept within [:data:`RTO_MIN`, :data:`RTO_MAX`]; each
    re-send of the same state doubles it (back-off) until an answer arrives.
    """

    RTO_MIN = 0.002  #: s
    RTO_MAX = 0.2  #: s
    RTO_START = 0.05  #: s, before the first measurement (the stages' cold start is longer)

    def __init__(self) -> None:
        self.srtt: float | None = None
        self.rttvar = 0.0
        self.backoff = 1
        self.resends = 0

    @property
    def timeout(self) -> float:
        base = self.RTO_START if self.srtt is None else self.srtt + 2 * self.rttvar
        return min(self.RTO_MAX, max(self.RTO_MIN, base) * self.backoff)

    def answered(self, rtt: float, first_try: bool) -> None:
        """An answer came ``rtt`` s after the state was (last) sent; Karn's rule: only first tries
        measure the round trip."""
        self.backoff = 1
        if not first_try:
            return
        if self.srtt is None:
            self.srtt, self.rttvar = rtt, rtt / 2
        else:
            self.rttvar = 0.75 * self.rttvar + 0.25 * abs(self.srtt - rtt)
            self.srtt = 0.875 * self.srtt + 0.125 * rtt

    def resent(self) -> None:
        self.resends += 1
        self.backoff = min(self.backoff * 2, 1024)


class PlantLinks:
    """The plant's three MAVLink sockets (``rx``: the attitude stage's commands come in there)."""

    def __init__(self, ns: argparse.Namespace, rt: Runtime, counter: RejectCounter) -> None:
        spec = rt.spec
        sg = security.signing(ns, mav.PLANT)  # a missing key fails here, before any socket
        self.security = security.describe(sg, (mav.ATTITUDE_CTRL,))
        self.rx = MavConnection(ns.mav_listen, mav.PLANT, counter, impairment=spec.impairment("plant"), signing=sg,
                                senders=security.ids(mav.ATTITUDE_CTRL))
        self.out = [MavConnection(ns.attitude, mav.PLANT, signing=sg)]
        if ns.telemetry not in ("", "none"):
            self.out.append(MavConnection(ns.telemetry, mav.PLANT))
        for link in self.out:
            rt.closing(link.close)
        self.telemetry = self.out[1:]  #: the bridge's link (states only at the ticks it needs)
        cfg = spec.config
        self.ticks_p, self.ticks_a = cfg.ticks_p, cfg.ticks_a
        self.ticks_gcs = cfg.ticks_a * max(1, round(0.5 / mav.TELEMETRY_HZ / cfg.attitude.h))
        self.dt_us = spec.config.sim.dt_us
        self.omega_max = spec.config.airframe.omega_max
        self.exact = spec.wire == "exact"  #: False: ODOMETRY / HIL_ACTUATOR_CONTROLS only (docs/wire.md)
        #: standard wire: the mode a command's LOCKSTEP flag must announce (None: not checked)
        self.lockstep = None if self.exact else spec.mode == "lockstep"
        self._armed: dict[int, bool] = {}  #: the SAFETY_ARMED flag of the newest batch's commands, by tick
        self._armed_last = True

    def send_state(self, state: StateMsg) -> None:
        self.send_state_bytes(self.pack_state(state), state.tick)

    def pack_state(self, state: StateMsg) -> bytes:
        """The one datagram that carries ``state`` to the attitude stage and the bridge."""
        return self.out[0].codec.pack(*mav.state_messages(state, self.dt_us, exact=self.exact))

    def send_state_bytes(self, data: bytes, tick: int) -> None:
        """A state's datagram to the attitude stage, and to the bridge if it needs that tick
        (the position stage's, :func:`foundation.ticks.position_input`, and every ``ticks_gcs``, twice
        the ground station's rate: the bridge relays the newest state to it at its own rate)."""
        self.out[0].link.send(data)
        if self.telemetry and (tick % self.ticks_gcs == 0 or position_input(tick, self.ticks_p, self.ticks_a)):
            for link in self.telemetry:
                link.link.send(data)

    def send_bytes(self, data: bytes) -> None:
        for link in self.out:
            link.link.send(data)

    def end_messages(self, h: PlantHandler) -> list[Any]:
        """What tells the peers the run is over: the exact wire's run-control TUNNEL; on a standard
        wire the state of the last tick (if the run got there) and a POWEROFF heartbeat."""
        if self.exact:
            control = ControlMsg(h.tick, CONTROL_COMPLETE if h.done else CONTROL_FAILED, h.n_ticks)
            return [mav.heartbeat(mav.PLANT), *mav.control_messages(control)]
        final = mav.state_messages(h.state_msg(), self.dt_us, exact=False) if h.done else []
        return [*final, mav.run_end_heartbeat(mav.PLANT)]

    def send(self, *msgs: Any) -> None:
        self.send_bytes(self.out[0].codec.pack(*msgs))

    def commands(self, msgs: Sequence[Any]) -> list[Any]:
        """The commands among a batch of received messages (oldest first)."""
        self._armed = armed_by_tick(msgs, self.dt_us)
        return mav.actuators_from_messages(msgs, self.omega_max, self.dt_us, self.rx.counter,
                                           exact=self.exact, lockstep=self.lockstep)

    def armed(self, tick: int) -> bool:
        """The flight controller's armed flag sent with the command of ``tick`` (the HIL_ACTUATOR_CONTROLS
        beside it; the last one known if none came)."""
        self._armed_last = self._armed.get(tick, self._armed_last)
        return self._armed_last


class _Clock:
    """What both clocks share: the handler, the links, the heartbeat and the end of the run."""

    counts_resends = False  #: whether the last line counts the re-sends
    realtime = False  #: whether the clock is the wall clock's (foundation.realtime.tune)

    def __init__(self, rt: Runtime, h: PlantHandler, links: PlantLinks, name: str) -> None:
        self.rt, self.h, self.links, self.name = rt, h, links, name
        self.wall0 = time.perf_counter()
        self.timer: Timer | None = None  #: the runtime's timer of :meth:`on_due` (the clock moves it)
        self.resend = {"sample": Retransmit(), "solve": Retransmit()}  # position-sample ticks wait for a solve too
        self.events: list[str] = []  #: the events logged as they happen (lockstep: none; they are in the record)
        self.watches: list[Any] = []  #: the clock's peer watchdogs
        self.lateness: Lateness | None = None  #: realtime: how late each step ran (foundation.host)

    def beat(self, now: float) -> None:
        self.links.send(mav.heartbeat(mav.PLANT))

    def note(self) -> str:
        """What the start-up line says about this clock."""
        return ""

    def save(self, out: Path) -> None:
        """The clock's own records (realtime: the hops)."""

    def resends(self) -> dict[str, int]:
        return {k: r.resends for k, r in self.resend.items()}

    def finish(self, end: Outcome) -> int:
        h, links, out = self.h, self.links, self.rt.spec.out
        if out is not None:
            self.save(out)
        wall = time.perf_counter() - (h.clock_start or self.wall0)
        if out is not None:
            host = {**self.rt.host_record(), "lateness": None if self.lateness is None else self.lateness.figures()}
            write_record(out, h, links.rx.counter, self.name, wall, end, self.resends(), host)
        h.log.close()
        msgs = links.end_messages(h)
        for _ in range(3):
            links.send(*msgs)
            time.sleep(0.05)
        self.rt.log(f"{'done' if h.done else 'stopped'} at tick {h.tick}/{h.n_ticks} after {wall:.2f} s on the "
                    f"clock (real-time factor {h.tick * h.cfg.sim.dt / max(wall, 1e-9):.2f}); rejected messages: "
                    f"{links.rx.counter.total} {links.rx.counter.counts() or ''}"
                    + (f"; {sum(self.resends().values())} re-sends" if self.counts_resends else ""))
        return 0

    def _refused(self) -> int:
        return self.links.rx.counter.counts().get("lockstep", 0)


class Lockstep(_Clock):
    """The clock master: each state waits for its command, re-sent on :class:`Retransmit`'s timeout."""

    counts_resends = True

    def __init__(self, rt: Runtime, h: PlantHandler, links: PlantLinks, name: str) -> None:
        super().__init__(rt, h, links, name)
        self.watches = [self]
        self._current = self.resend["solve"]
        self.state: StateMsg | None = None  #: the state waiting for its command (None: none sent yet)
        self.last_send = self.last_progress = rt.clock()
        self.first_try = True

    def _waiting(self, state: StateMsg) -> Retransmit:
        return self.resend["solve" if state.tick % self.h.cfg.ticks_p == 0 else "sample"]

    def on_commands(self, msgs: Sequence[Any]) -> None:
        h, links, resend = self.h, self.links, self._current
        now = self.rt.clock()
        for cmd in links.commands(msgs):
            nxt = h.on_actuator(cmd, service.now_ns(), links.armed(cmd.tick))
            if nxt is not None or h.done:
                resend.answered(now - self.last_send, self.first_try)
                self.first_try = True
                self.last_progress = now
                if nxt is not None:
                    self.state = h.state_msg(service.now_ns())
                    links.send_state(self.state)
                    self.last_send = now
        if h.done:
            self.rt.end("done")
        elif self.state is not None:
            self._current = self._waiting(self.state)
            assert self.timer is not None
            self.timer.due = self.last_send + self._current.timeout

    def on_due(self, now: float) -> float:
        """The first state (stamps only measure latency; they never enter a computation), then its re-sends."""
        if self.state is None:
            self.state = self.h.state_msg(service.now_ns())
            self.h.clock_start = time.perf_counter()
            self.last_progress = now
        else:
            self.first_try = False
            self._current.resent()
        self.links.send_state(self.state)
        self.last_send = now
        return now + self._current.timeout

    def check(self, now: float) -> None:
        timeout = self.rt.spec.peer_timeout
        if now - self.last_progress > timeout:
            refused = self._refused()
            raise PeerError(f"no actuator command for tick {self.h.tick} from the attitude stage within "
                            f"{timeout:g} s (is it running and sending to this plant?"
                            + (f" {refused} commands came without the LOCKSTEP flag: is it in --mode lockstep?"
                               if refused else "") + ")")


class Realtime(_Clock):
    """Wall-clock steps every ``dt`` once the first command answered the initial state."""

    RESEND_S = 0.05  #: the initial state's re-send period while waiting for the first command
    realtime = True

    def __init__(self, rt: Runtime, h: PlantHandler, links: PlantLinks, name: str) -> None:
        super().__init__(rt, h, links, name)
        self.events = h.rec.events
        self.state0 = h.state_msg(service.now_ns())
        self.since = rt.clock()
        self.t0: float | None = None  #: the loop's time the clock started (None: waiting for the first command)
        self.dt = h.cfg.sim.dt
        self.lateness = Lateness(h.cfg.verdict.late_step_s)
        out = rt.spec.out
        self.hops_out = HopLog(hops.PLANT_OUT, None if out is None else out / ".plant.hops.f64")
        self.hops_in = HopLog(hops.PLANT_IN, None if out is None else out / ".plant.in.hops.f64")
        rt.closing(self.hops_out.close)
        rt.closing(self.hops_in.close)

    def on_commands(self, msgs: Sequence[Any]) -> None:
        h, links = self.h, self.links
        now_ns = time.time_ns()
        rx_ns = links.rx.rx_ns
        started = self.t0 is not None
        for cmd in links.commands(msgs):
            h.on_actuator(cmd, now_ns, links.armed(cmd.tick))
            if started and cmd.state_stamp_ns:
                self.hops_in.add(cmd.tick, (rx_ns - cmd.state_stamp_ns) / 1e3, (now_ns - rx_ns) / 1e3)
        if not started and h.rec.commands > 0:
            self.rt.log("first command received: clock started")
            self.t0 = self.rt.clock()
            h.clock_start = time.perf_counter()
            assert self.timer is not None
            self.timer.due = self.t0 + self.dt

    def on_due(self, now: float) -> float:
        """A step of the clock (before it started: the initial state again)."""
        if self.t0 is None:
            return self._wait_first(now)
        assert self.timer is not None and self.lateness is not None
        self.lateness.add(now - self.timer.due)  # the deadline of this step (the clock catches up after a stall)
        perf_ns = time.perf_counter_ns
        p0 = perf_ns()
        h = self.h
        state = h.advance(time.time_ns())
        if state is not None:
            p1 = perf_ns()
            data = self.links.pack_state(state)
            p2 = perf_ns()
            self.links.send_state_bytes(data, state.tick)
            self.hops_out.add(state.tick, (p1 - p0) / 1e3, (p2 - p1) / 1e3, (perf_ns() - p2) / 1e3)
        if h.done:
            self.rt.end("done")
        return self.t0 + (h.tick + 1) * self.dt

    def _wait_first(self, now: float) -> float:
        timeout = self.rt.spec.peer_timeout
        if now - self.since > timeout:
            refused = self._refused()
            raise PeerError(f"no actuator command from the attitude stage within {timeout:g} s "
                            "of start-up (is it running and sending to this plant?"
                            + (f" {refused} commands came with the LOCKSTEP flag: is it in --mode realtime?"
                               if refused else "") + ")")
        self.links.send_state(self.state0)
        return now + self.RESEND_S

    def beat(self, now: float) -> None:
        if self.t0 is not None:  # the clock runs
            super().beat(now)

    def note(self) -> str:
        return f"; failsafe after {self.h.cfg.sim.command_timeout * 1e3:g} ms without a command"

    def save(self, out: Path) -> None:
        out.mkdir(parents=True, exist_ok=True)
        self.hops_out.save(out / "plant.hops.npz")
        self.hops_in.save(out / "plant.in.hops.npz")


#: the plant's clock for each run mode
CLOCKS: dict[str, type[Lockstep] | type[Realtime]] = {"lockstep": Lockstep, "realtime": Realtime}


def write_record(out: Path, h: PlantHandler, counter: RejectCounter, plant_name: str, wall: float,
                 end: Outcome, resends: dict[str, int], host: dict[str, Any] | None = None) -> None:
    """``plant.npz`` and ``plant.json``; ``host``: what the plant measured of its host (foundation.host:
    its CPU starvation and, realtime, its steps' lateness)."""
    out.mkdir(parents=True, exist_ok=True)
    h.log.write_npz(out / "plant.npz", h.cfg.sim.dt)
    rec = h.rec
    service.write_json(out / "plant.json", {
        "plant": plant_name, "mode": h.mode, "ticks": h.tick, "ticks_planned": h.n_ticks, "complete": h.done,
        "failure": end.failure, "interrupted": end.signal, "wall_s": wall,
        "realtime_factor": h.tick * h.cfg.sim.dt / max(wall, 1e-9),
        "latency_ms": {"control": summary(rec.control_latency_ms)},
        "deadline_misses": rec.deadline_misses, "stale_commands": rec.stale_commands,
        "held_ticks": rec.held_ticks, "commands": rec.commands, "max_command_gap_ms": rec.max_command_gap_ms,
        "failsafe": None if rec.failsafe_tick is None else {
            "tick": rec.failsafe_tick, "t": rec.failsafe_tick * h.cfg.sim.dt, "reason": rec.failsafe_reason},
        "events": rec.events, "resends": resends,
        "saturated_commands": h.plant.stats.saturated_commands,
        "disarmed": {"ticks": rec.disarmed_ticks, "s": rec.disarmed_ticks * h.cfg.sim.dt,
                     "disarmed_at": [t * h.cfg.sim.dt for t in rec.disarms],
                     "armed_at": [t * h.cfg.sim.dt for t in rec.arms]},
        "touchdowns": [{"tick": k, "t": k * h.cfg.sim.dt, "speed_m_s": v} for k, v in rec.touchdowns],
        "rejected": counter.counts(), "host": host,
    })
