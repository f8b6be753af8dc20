"""The attitude handler on the wires: what the attitude service's routes and timers call.

:class:`AttitudeRelay` decodes the plant's MAVLink batches and the position stage's references,
hands them to :class:`attitude_ctrl.handler.AttitudeHandler` (which decides), encodes and sends
its commands (timing each hop, :mod:`foundation.hops`), relays the ground station's messages to
the :class:`~attitude_ctrl.vehicle.Vehicle`, beats once a second, watches for the lockstep
reference it waits for, and at the end writes and publishes the record (``attitude.json``,
``attitude.npz``, ``attitude.hops.npz``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from attitude_ctrl.handler import AttitudeHandler
from attitude_ctrl.vehicle import Vehicle, VehicleQueue
from bridge import mavlink_mapping as mav
from bridge.mavlink_udp import MavConnection
from bridge.messages import RUN_FAILED, ActuatorMsg, Prediction, StateMsg, try_decode
from foundation import hops, service
from foundation.errors import PeerError
from foundation.hops import HopLog
from foundation.rejects import RejectCounter
from foundation.runargs import RunSpec
from foundation.runtime import Outcome, Runtime
from foundation.stats import summary


def stats(h: AttitudeHandler, counter: RejectCounter, ref_counter: RejectCounter) -> dict[str, Any]:
    rec = h.rec
    dt = h.cfg.sim.dt
    return {"service": "attitude", "controller": h.controller, "mode": h.mode,
            "solve_ms": summary(rec.solve_ms),
            "position_solve_ms": summary(rec.position_solve_ms.values()),
            "latency_ms": {"reference": summary(rec.reference_latency_ms)},
            "qp_failures": rec.qp_failures, "references": rec.references, "events": rec.events,
            "commands": rec.commands, "motor_limit_violations": rec.motor_limit_violations,
            "fallback_references": rec.fallback_references, "hold_s": rec.hold_s,
            "max_reference_age_s": rec.max_reference_age_s, "landed_commands": rec.landed_ticks,
            "reference_lost": None if rec.silent_since_tick is None else {
                "tick": rec.silent_since_tick, "t": rec.silent_since_tick * dt},
            "last_state_tick": h.newest_state_tick,
            "rejected": {"mavlink": counter.counts(), "reference": ref_counter.counts(),
                         "window": h.counter.counts()}}


def save_controls(path: Path, h: AttitudeHandler) -> None:
    """The commands this stage computed: ``ticks`` (k,) and ``U`` (k, 4) (F, tau) before saturation."""
    tmp = path.with_name(path.stem + ".tmp.npz")
    rows = h.rec.controls.array()
    np.savez_compressed(tmp, ticks=rows[:, 0].astype(np.int64), U=rows[:, 1:])
    tmp.replace(path)


class ReferenceWait:
    """Lockstep's watchdog on the position stage: a state waiting for its reference too long."""

    def __init__(self, h: AttitudeHandler, timeout: float) -> None:
        self.h, self.timeout = h, timeout
        self.tick: int | None = None
        self.since = 0.0

    def check(self, now: float) -> None:
        waiting = self.h.waiting_tick
        if waiting != self.tick:
            self.tick, self.since = waiting, now
        if waiting is not None and now - self.since > self.timeout:
            raise PeerError(f"no reference for tick {waiting} from the position stage within "
                            f"{self.timeout:g} s (is it running and connected to Zenoh?)")


class AttitudeRelay:
    """Between the links and the handler (see the module docstring). ``put_*``: Zenoh publishers."""

    def __init__(self, rt: Runtime, h: AttitudeHandler, rx: MavConnection, tx: MavConnection, vehicle: Vehicle,
                 planned: int, put_gcs: Callable[[bytes], Any], put_metrics: Callable[[bytes], Any],
                 listen: str) -> None:
        spec: RunSpec = rt.spec
        self.rt, self.h, self.rx, self.tx, self.vehicle, self.planned = rt, h, rx, tx, vehicle, planned
        self.put_gcs, self.put_metrics = put_gcs, put_metrics
        self.gcs = VehicleQueue(vehicle, put_gcs)  # the ground station's bounded share of the loop
        self.counter, self.ref_counter = rx.counter, RejectCounter()
        self.lockstep, self.exact = spec.mode == "lockstep", spec.wire == "exact"
        self.run_control = mav.RunControl(self.exact, planned)
        self.dt_us, self.omega_max = h.cfg.sim.dt_us, h.cfg.airframe.omega_max
        self.hop_log = HopLog(hops.ATTITUDE, None if spec.out is None else spec.out / ".attitude.hops.f64")
        self.plant = service.PeerWatch(spec.peer_timeout, "the plant never sent a state", "no state from the plant",
                                       f"is it running and sending to {listen}?")
        self.watches: list[Any] = [self.plant, *([ReferenceWait(h, spec.peer_timeout)] if self.lockstep else [])]

    def encode(self, cmd: ActuatorMsg) -> bytes:
        v = self.vehicle
        return self.tx.codec.pack(*mav.actuator_messages(v.output(cmd), self.omega_max, self.dt_us,
                                                         lockstep=self.lockstep, exact=self.exact, armed=v.armed))

    def on_references(self, batch: Sequence[bytes]) -> None:
        now_ns, h, send = service.now_ns(), self.h, self.tx.link.send
        for data in batch:
            msg = try_decode(data, self.ref_counter, Prediction)
            if msg is not None:
                cmd = h.on_reference(msg, now_ns)
                if cmd is not None:
                    send(self.encode(cmd))

    def on_gcs(self, batch: Sequence[bytes]) -> None:
        """The ground station's messages, relayed by the bridge: queued (bounded), the vehicle answers
        a few per pass (:class:`attitude_ctrl.vehicle.VehicleQueue`)."""
        self.gcs.push(batch)
        self.gcs.serve(self.rt.clock(), self.h.newest_state_tick)

    def serve_gcs(self, now: float) -> None:
        """The rest of the ground station's queue and the paced parameter lists, a share per pass."""
        if self.gcs.inbox or self.vehicle.listing:
            self.gcs.serve(now, self.h.newest_state_tick)

    def steer(self, now: float) -> None:
        """The navigator's timer: modes that complete, the mission's next item (docs/gcs.md)."""
        out = self.vehicle.progress(now)
        if out is not None:
            self.put_gcs(out)

    def on_states(self, msgs: Sequence[Any]) -> None:
        perf_ns, now_ns, h = time.perf_counter_ns, service.now_ns(), self.h
        p0, rx_ns = perf_ns(), self.rx.rx_ns  # foundation.hops: the datagram was in hand at rx_ns
        states = mav.states_from_messages(msgs, self.dt_us, self.counter, exact=self.exact)
        self._end_of_run(msgs, states)
        if not self.exact:  # the state of the last tick ends the run (run_control): the plant takes no answer
            states = [st for st in states if st.tick != self.planned]
        send, hop_add, seen, clock = self.tx.link.send, self.hop_log.add, self.plant.seen, self.rt.clock
        observe = self.vehicle.steering.observe
        for st in h.answerable(states):
            seen(clock())
            observe(st.tick, st.x)
            p_c = perf_ns()
            cmd = h.take(st, now_ns)
            if cmd is not None:
                p_e = perf_ns()
                data = self.encode(cmd)
                p_s = perf_ns()
                send(data)
                if st.stamp_ns:
                    hop_add(st.tick, (rx_ns - st.stamp_ns) / 1e3, (now_ns - rx_ns + p_c - p0) / 1e3,
                            (p_e - p_c) / 1e3, (p_s - p_e) / 1e3, (perf_ns() - p_s) / 1e3)
                h.prepare_next()  # the next step's resampling, while the plant steps

    def _end_of_run(self, msgs: Sequence[Any], states: Sequence[StateMsg]) -> None:
        h = self.h
        for control in self.run_control.controls(msgs, states, self.counter, newest=h.newest_state_tick):
            why = h.end_fits(control, self.planned)
            if why is None:
                self.rt.end(control.text)
            else:
                self.counter.reject("control", why)

    def watch_end(self, now: float) -> None:
        """The standard wire's end of the run: a POWEROFF heartbeat and then silence (RunControl's grace)."""
        self._end_of_run((), ())

    def beat(self, now: float) -> None:
        """The vehicle's heartbeat to the plant and its status to the ground station (once a second)."""
        stale = self.plant.heard and now - self.plant.last > self.h.cfg.sim.command_timeout
        beat, status = self.vehicle.beat(now, solve_ms=self.h.rec.solve_ms, errors=self.counter.total,
                                         reference_lost=self.h.rec.lost_since_tick is not None, stale=stale)
        self.tx.send(beat)
        self.put_gcs(status)

    def finish(self, end: Outcome) -> int:
        h, out = self.h, self.rt.spec.out
        h.finish(h.newest_state_tick or 0)
        if out is not None:  # before the summary: the recorder reads it once the summary is out
            save_controls(out / "attitude.npz", h)
            if self.hop_log.rows:
                self.hop_log.save(out / "attitude.hops.npz")
        self.hop_log.close()
        h.rec.controls.close()
        record = {**stats(h, self.counter, self.ref_counter),
                  "vehicle": {**self.vehicle.record(), "gcs_queue": self.gcs.record()},
                  "host": self.rt.host_record()}
        record["rejected"]["gcs"] = self.vehicle.counter.counts()
        service.publish_summary(self.put_metrics, self.rt.spec, "attitude", record)
        self.rt.log(f"stopping ({end.reason}); {len(h.rec.solve_ms)} RTI steps, {h.rec.references} references, "
                    f"rejected {self.counter.total + self.ref_counter.total + h.counter.total}")
        if end.status == RUN_FAILED and end.failure is None:  # the failure is the plant's, not this stage's
            self.rt.log("the plant reports the run failed")
        return 0
