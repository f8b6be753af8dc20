"""The attitude service: the flight controller. MAVLink to the plant, Zenoh from the position stage.

    plant --ODOMETRY + exact TUNNEL--> attitude (--listen)
    attitude --HIL_ACTUATOR_CONTROLS + exact TUNNEL--> plant (--plant)
    position stage --Zenoh <prefix>/<vehicle>/reference--> attitude

With ``--wire standard`` (docs/wire.md) it reads ODOMETRY alone (TUNNEL copies refused and
counted), sends HIL_ACTUATOR_CONTROLS alone, and reads the end of the run from the state of
the last tick or the plant's POWEROFF heartbeat (:class:`bridge.mavlink_mapping.RunControl`).

All decisions are :class:`attitude_ctrl.handler.AttitudeHandler`'s; this module only moves
bytes, watches its peers and reports. At the end (the plant's run-control message, checked
against the run it flies, or SIGINT/SIGTERM) it publishes its statistics on
``<prefix>/<vehicle>/metrics/attitude`` and writes ``attitude.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import queue
import select
import time
from pathlib import Path
from typing import Any

import numpy as np

from attitude_ctrl.handler import AttitudeHandler
from attitude_ctrl.vehicle import Vehicle
from bridge import mavlink_mapping as mav
from bridge import security
from bridge.keys import Keys
from bridge.mavlink_udp import DEFAULT_ATTITUDE_LISTEN, DEFAULT_PLANT_LISTEN, MavConnection, udpout
from bridge.messages import RUN_FAILED, ActuatorMsg, Prediction, try_decode
from bridge.session import (
    add_zenoh_args,
    check_security,
    config_from_args,
    keys_from_args,
    open_retrying,
    zenoh_default,
)
from foundation import hops, realtime, runargs, service
from foundation.errors import PeerError
from foundation.hops import HopLog
from foundation.rejects import RejectCounter
from foundation.runend import control_fits
from foundation.stats import summary
from foundation.ticks import ticks_for


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadcascade attitude",
                                description="The attitude stage (RTI NMPC) as a flight controller.")
    p.add_argument("--mavlink-listen", dest="mav_listen", default=DEFAULT_ATTITUDE_LISTEN,
                   help=f"MAVLink endpoint for the plant's state (default {DEFAULT_ATTITUDE_LISTEN})")
    p.add_argument("--mavlink-plant", dest="plant", default=udpout(DEFAULT_PLANT_LISTEN),
                   help="MAVLink endpoint of the plant (actuator commands go there)")
    add_zenoh_args(p)
    runargs.add_run_args(p, service=True, plant=False)
    security.add_security_args(p)
    p.set_defaults(mode="client")
    realtime.add_args(p)
    return p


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
            "max_reference_age_s": rec.max_reference_age_s,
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


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    zenoh_default(ns, "connect")
    spec = runargs.run_spec(ns)
    cfg = spec.config
    log = service.Logger("attitude")
    stop = service.StopFlag().install()
    handler = AttitudeHandler(cfg, spec.controller, spec.mode, record_dir=spec.out)
    planned = ticks_for(cfg, spec.run_duration)
    keys: Keys = keys_from_args(ns)
    counter, ref_counter = RejectCounter(), RejectCounter()
    sg = security.signing(ns, mav.ATTITUDE_CTRL)  # no key, no Zenoh credentials: one line, before any socket
    zenoh_security = check_security(config_from_args(ns), ns.insecure)
    rx = MavConnection(ns.mav_listen, mav.ATTITUDE_CTRL, counter, impairment=spec.impairment("attitude"), signing=sg,
                       senders=security.ids(mav.PLANT))
    ref_line = spec.impairment("attitude.reference")
    tx = MavConnection(ns.plant, mav.ATTITUDE_CTRL, signing=sg)
    session = open_retrying(ns, spec.peer_timeout)
    refs: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    waker = service.Waker()

    def on_reference(sample: Any) -> None:
        refs.put(sample.payload.to_bytes())
        waker.wake()

    sub = session.declare_subscriber(keys.reference, on_reference)
    events = session.declare_publisher(keys.event("attitude"))
    metrics = session.declare_publisher(keys.metric("attitude"))
    log.sink = lambda text: events.put(text.encode())
    lockstep = spec.mode == "lockstep"
    exact = spec.wire == "exact"
    run_control = mav.RunControl(exact, planned)
    dt_us, omega_max = cfg.sim.dt_us, cfg.airframe.omega_max
    log(f"{spec.controller} attitude stage, {spec.mode}, {spec.wire} wire; state on {ns.mav_listen}; commands to "
        f"{ns.plant}; references from Zenoh {keys.reference}")
    log(f"{security.describe(sg, (mav.PLANT,))}; {zenoh_security}")
    log(realtime.tune(ns, not lockstep))
    service.ready()  # sockets and session open: the container's healthcheck passes
    vehicle = Vehicle(cfg, log=log)  # the MAVLink vehicle the ground station sees (docs/gcs.md); starts armed
    gcs_in: queue.SimpleQueue[bytes] = queue.SimpleQueue()

    def on_gcs(sample: Any) -> None:
        gcs_in.put(sample.payload.to_bytes())
        waker.wake()

    sub_gcs = session.declare_subscriber(keys.gcs_up, on_gcs)
    gcs_out = session.declare_publisher(keys.gcs_down)

    def encode(cmd: ActuatorMsg) -> bytes:
        return tx.codec.pack(*mav.actuator_messages(vehicle.output(cmd), omega_max, dt_us, lockstep=lockstep,
                                                    exact=exact, armed=vehicle.armed))

    def send(cmd: ActuatorMsg | None) -> None:
        if cmd is not None:
            tx.link.send(encode(cmd))

    hop_log = HopLog(hops.ATTITUDE, None if spec.out is None else spec.out / ".attitude.hops.f64")
    perf_ns, wall_ns = time.perf_counter_ns, time.time_ns

    status: str | None = None
    started = last_state = time.monotonic()
    seen_state = False
    next_beat = started
    reported = len(handler.rec.events)
    last_waiting: int | None = None
    wait_since = started
    try:
        while not stop and status is None:
            dues = [d for d in (rx.next_due_in(), ref_line.next_due_in()) if d is not None]
            select.select([rx.link.fileno(), waker.r], [], [], min([0.05, *dues]))
            waker.drain()
            now_ns = service.now_ns()
            while True:
                try:
                    data = refs.get_nowait()
                except queue.Empty:
                    break
                ref_line.push(data)
            for data in ref_line.due():
                msg = try_decode(data, ref_counter, Prediction)
                if msg is not None:
                    send(handler.on_reference(msg, now_ns))
            while not gcs_in.empty():  # the ground station's messages, relayed by the bridge
                for reply in vehicle.receive(gcs_in.get_nowait(), handler.newest_state_tick):
                    gcs_out.put(reply)
            poll_ns, p_poll = wall_ns(), perf_ns()  # foundation.hops: the datagram is read from here on
            msgs = rx.poll(0.0)
            states = mav.states_from_messages(msgs, dt_us, counter, exact=exact)
            for control in run_control.controls(msgs, states, counter, newest=handler.newest_state_tick):
                why = control_fits(control, planned, handler.newest_state_tick, handler.states.slack_ticks,
                                   handler.states.horizon() if not lockstep else None)
                if why is None:
                    status = control.text
                else:
                    counter.reject("control", why)
            if not exact:  # the state of the last tick ends the run (run_control): the plant takes no answer
                states = [st for st in states if st.tick != planned]
            if not lockstep:  # only the newest acceptable state on this stage's grid matters
                hi = handler.states.horizon()
                on_grid = [st for st in states if st.tick % cfg.ticks_a == 0]
                newest = max((st for st in on_grid if st.tick <= hi), key=lambda st: st.tick, default=None)
                states = [st for st in on_grid if st.tick > hi or st is newest]  # the others to be counted
            for st in states:
                seen_state = True
                last_state = time.monotonic()
                p_c = perf_ns()
                cmd = handler.on_state(st, now_ns)
                if cmd is not None:
                    p_e = perf_ns()
                    data = encode(cmd)
                    p_s = perf_ns()
                    tx.link.send(data)
                    if st.stamp_ns:
                        hop_log.add(st.tick, (poll_ns - st.stamp_ns) / 1e3, (p_c - p_poll) / 1e3, (p_e - p_c) / 1e3,
                                    (p_s - p_e) / 1e3, (perf_ns() - p_s) / 1e3)
                    handler.prepare_next()  # the next step's resampling, while the plant steps
            while reported < len(handler.rec.events):
                log(handler.rec.events[reported])
                reported += 1
            now = time.monotonic()
            if now >= next_beat:
                beat, status_msgs = vehicle.beat(now, solve_ms=handler.rec.solve_ms, errors=counter.total,
                                                 reference_lost=handler.rec.lost_since_tick is not None,
                                                 stale=seen_state and now - last_state > cfg.sim.command_timeout)
                tx.send(beat)
                gcs_out.put(status_msgs)
                next_beat = now + 1.0
            waiting = handler.waiting_tick
            if waiting != last_waiting:
                last_waiting, wait_since = waiting, now
            if lockstep and waiting is not None and now - wait_since > spec.peer_timeout:
                raise PeerError(f"no reference for tick {waiting} from the position stage within "
                                        f"{spec.peer_timeout:g} s (is it running and connected to Zenoh?)")
            if now - last_state > spec.peer_timeout:
                what = "no state from the plant" if seen_state else "the plant never sent a state"
                raise PeerError(f"{what} for {spec.peer_timeout:g} s (is it running and sending to "
                                        f"{ns.mav_listen}?)")
    finally:
        handler.finish(handler.newest_state_tick or 0)
        if spec.out is not None:  # before the summary: the recorder reads it once the summary is out
            save_controls(spec.out / "attitude.npz", handler)
            if hop_log.rows:
                hop_log.save(spec.out / "attitude.hops.npz")
        hop_log.close()
        handler.rec.controls.close()
        record = {**stats(handler, counter, ref_counter), "vehicle": vehicle.record()}
        record["rejected"]["gcs"] = vehicle.counter.counts()
        service.publish_summary(metrics.put, spec, "attitude", record)
        reason = status or ("signal" if stop else "error")
        log(f"stopping ({reason}); {len(handler.rec.solve_ms)} RTI "
            f"steps, {handler.rec.references} references, rejected "
            f"{counter.total + ref_counter.total + handler.counter.total}")
        sub.undeclare()
        sub_gcs.undeclare()
        session.close()
        rx.close()
        tx.close()
        waker.close()
    if status == RUN_FAILED:  # stopped on the plant's word: the failure is the plant's, not this stage's
        log("the plant reports the run failed")
    service.linger(spec, stop, log)
    return 0


if __name__ == "__main__":
    raise SystemExit(service.run_service("attitude", main))
