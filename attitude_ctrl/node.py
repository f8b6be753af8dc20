"""The attitude service: the flight controller. MAVLink to the plant, Zenoh from the position stage.

    plant --ODOMETRY + exact TUNNEL--> attitude (--listen)
    attitude --HIL_ACTUATOR_CONTROLS + exact TUNNEL--> plant (--plant)
    position stage --Zenoh <prefix>/<vehicle>/reference--> attitude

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
from bridge import mavlink_mapping as mav
from bridge import security
from bridge.keys import Keys
from bridge.mavlink_udp import DEFAULT_ATTITUDE_LISTEN, DEFAULT_PLANT_LISTEN, MavConnection, udpout
from bridge.messages import RUN_FAILED, ActuatorMsg, Prediction, RejectCounter, control_fits, try_decode
from bridge.session import (
    add_zenoh_args,
    check_security,
    config_from_args,
    keys_from_args,
    open_retrying,
    zenoh_default,
)
from foundation import runargs, service
from foundation.errors import PeerError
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
    dt_us, omega_max = cfg.sim.dt_us, cfg.airframe.omega_max
    log(f"{spec.controller} attitude stage, {spec.mode}; state on {ns.mav_listen}; commands to {ns.plant}; "
        f"references from Zenoh {keys.reference}")
    log(f"{security.describe(sg, (mav.PLANT,))}; {zenoh_security}")

    def send(cmd: ActuatorMsg | None) -> None:
        if cmd is not None:
            tx.send(*mav.actuator_messages(cmd, omega_max, dt_us, lockstep=lockstep))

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
            msgs = rx.poll(0.0)
            for control in mav.controls_from_messages(msgs, counter):
                why = control_fits(control, planned, handler.newest_state_tick, handler.states.slack_ticks,
                                   handler.states.horizon() if not lockstep else None)
                if why is None:
                    status = control.text
                else:
                    counter.reject("control", why)
            states = mav.states_from_messages(msgs, dt_us, counter)
            if not lockstep:  # only the newest acceptable state on this stage's grid matters
                hi = handler.states.horizon()
                on_grid = [st for st in states if st.tick % cfg.ticks_a == 0]
                newest = max((st for st in on_grid if st.tick <= hi), key=lambda st: st.tick, default=None)
                states = [st for st in on_grid if st.tick > hi or st is newest]  # the others to be counted
            for st in states:
                seen_state = True
                last_state = time.monotonic()
                send(handler.on_state(st, now_ns))
            while reported < len(handler.rec.events):
                log(handler.rec.events[reported])
                reported += 1
            now = time.monotonic()
            if now >= next_beat:
                tx.send(mav.heartbeat(mav.ATTITUDE_CTRL, armed=True))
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
        handler.rec.controls.close()
        service.publish_summary(metrics.put, spec, "attitude", stats(handler, counter, ref_counter))
        reason = status or ("signal" if stop else "error")
        log(f"stopping ({reason}); {len(handler.rec.solve_ms)} RTI "
            f"steps, {handler.rec.references} references, rejected "
            f"{counter.total + ref_counter.total + handler.counter.total}")
        sub.undeclare()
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
