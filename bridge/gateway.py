"""The bridge service: the Zenoh router, the MAVLink -> Zenoh telemetry gateway, the run's recorder.

    plant --MAVLink telemetry (--listen)--> bridge --Zenoh <prefix>/<vehicle>/state--> position stage
    bridge --HEARTBEAT, ATTITUDE_QUATERNION, LOCAL_POSITION_NED--> ground station (--gcs, off by default)

It opens the Zenoh session in router mode (there is no separate ``zenohd``), so the other
services connect to it. It logs every service's events (``.../events/*``) to stderr and
``events.log``; when the plant announces the end of the run it tells the position stage,
collects the stages' statistics (``.../metrics/*``), merges them with the plant's record and
writes the run's metrics (``metrics.json``), trajectory and plot into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

from bridge import mavlink_map as mav
from bridge import service
from bridge.messages import RejectCounter, encode
from bridge.session import add_zenoh_args, keys_from_args

GCS_PERIOD_S = 0.05  #: ground-station telemetry rate (20 Hz)
COLLECT_S = 5.0  #: how long to wait for the stages' statistics after the end of the run


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadcascade bridge",
                                description="Zenoh router + MAVLink telemetry gateway + run recorder.")
    p.add_argument("--mavlink-listen", dest="mavlink", default=service.DEFAULT_BRIDGE_LISTEN,
                   help=f"MAVLink endpoint for the plant's telemetry (default {service.DEFAULT_BRIDGE_LISTEN})")
    p.add_argument("--gcs", nargs="?", const=f"udpout:127.0.0.1:{service.GCS_PORT}",
                   default=os.environ.get("GCS") or None,
                   metavar="ENDPOINT", help=f"forward telemetry to a ground station (default endpoint "
                   f"udpout:127.0.0.1:{service.GCS_PORT} when given without a value)")
    add_zenoh_args(p)
    service.add_run_args(p)
    p.set_defaults(mode="router")
    return p


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    service.zenoh_default(ns, "listen")
    spec = service.run_spec(ns)
    log = service.Logger("bridge")
    stop = service.StopFlag().install()
    keys = keys_from_args(ns)
    counter = RejectCounter()
    rx = mav.MavConnection(ns.mavlink, mav.BRIDGE, counter)
    gcs = mav.MavConnection(ns.gcs, mav.BRIDGE) if ns.gcs else None
    session = service.open_zenoh(ns, spec.peer_timeout, log)
    pub_state = session.declare_publisher(keys.state)
    pub_events = session.declare_publisher(keys.event("bridge"))
    lock = threading.Lock()
    collected: dict[str, dict[str, Any]] = {}
    event_log = (spec.out / "events.log") if spec.out is not None else None
    if event_log is not None:
        event_log.parent.mkdir(parents=True, exist_ok=True)
        event_log.write_text("")

    def record_event(who: str, text: str) -> None:
        line = f"{time.strftime('%H:%M:%S')} [{who}] {text}"
        if event_log is not None:
            with lock, event_log.open("a") as f:
                f.write(line + "\n")

    def on_event(sample: Any) -> None:
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        text = sample.payload.to_bytes().decode(errors="replace")
        if who == "bridge":
            return  # the bridge's own lines are recorded as they are logged
        print(f"[bridge] event from {who}: {text}", flush=True, file=sys.stderr)
        record_event(who, text)

    def on_metrics(sample: Any) -> None:
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        try:
            data = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with lock:
            collected[who] = data

    sub_events = session.declare_subscriber(keys.events_all, on_event)
    sub_metrics = session.declare_subscriber(keys.metrics_all, on_metrics)
    log.sink = lambda text: record_event("bridge", text)
    log(f"Zenoh {ns.mode} on {', '.join(ns.listen or ['default'])}; telemetry on {ns.mavlink} -> {keys.state}"
        + (f"; ground station {ns.gcs}" if ns.gcs else ""))
    status: str | None = None
    dt_us = spec.config.sim.dt_us
    next_gcs = 0.0
    relayed = 0
    last_seen = time.monotonic()
    first = True
    try:
        while not stop and status is None:
            msgs = rx.poll(0.05)
            status = service.status_in(msgs)
            states = mav.states_from_messages(msgs, dt_us, counter)
            for st in states:
                pub_state.put(encode(st))
                relayed += 1
            if states:
                last_seen = time.monotonic()
                if first:
                    log(f"telemetry from the plant: relaying to {keys.state}")
                    first = False
            if gcs is not None and states and time.monotonic() >= next_gcs:
                beats = [m for m in msgs if m.get_type() == "HEARTBEAT"]
                gcs.send(*(beats[-1:] or [mav.heartbeat(mav.PLANT)]), *mav.telemetry(states[-1], dt_us))
                next_gcs = time.monotonic() + GCS_PERIOD_S
            if status is None and time.monotonic() - last_seen > spec.peer_timeout + 5.0 and not first:
                raise service.PeerError(f"no telemetry from the plant for {spec.peer_timeout + 5:g} s")
        if status is not None:
            log(f"the plant reports: {status}")
            for _ in range(3):
                pub_events.put(status.encode())
                time.sleep(0.05)
            deadline = time.monotonic() + COLLECT_S
            while time.monotonic() < deadline:
                with lock:
                    if {"attitude", "position"} <= set(collected):
                        break
                time.sleep(0.05)
            if spec.out is not None:
                from quadcascade import distributed

                with lock:
                    services = dict(collected)
                services["bridge"] = {"relayed": relayed, "rejected": counter.counts()}
                metrics = distributed.finalize(spec, services)
                log(f"metrics written to {Path(spec.out) / 'metrics.json'}: MSE {metrics['mse_cm2']:.2f} cm²")
    finally:
        sub_events.undeclare()
        sub_metrics.undeclare()
        session.close()
        rx.close()
        if gcs is not None:
            gcs.close()
    if status is None:
        log("stopped before the run ended: no metrics")
        return service.EXIT_RUNTIME
    return service.EXIT_RUNTIME if status == service.RUN_FAILED else 0


if __name__ == "__main__":
    raise SystemExit(service.run_service("bridge", main))
