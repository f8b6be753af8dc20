"""The bridge service: the Zenoh router and the MAVLink -> Zenoh telemetry relay.

    plant --MAVLink telemetry (--mavlink-listen)--> bridge --Zenoh <prefix>/<vehicle>/state--> position stage
    bridge --the vehicle's telemetry, as system 1 component 1--> ground station (--gcs, off by default)
    ground station <--UDP--> bridge <--Zenoh .../gcs/up, .../gcs/down--> attitude stage (the vehicle)

With ``--gcs`` it is the vehicle's MAVLink router towards the ground station (docs/gcs.md):
it sends ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED and POSITION_TARGET_LOCAL_NED (the
scenario's set point) of the newest state at :data:`bridge.mavlink_mapping.TELEMETRY_HZ` as
component 1, its own HEARTBEAT (component 191, MAV_AUTOPILOT_INVALID) once a second, and
relays the attitude stage's HEARTBEAT, SYS_STATUS and replies (``gcs/down``) as component 1;
the ground station's accepted messages go to the attitude stage on ``gcs/up`` with their
signed flag. The plant's heartbeat is not forwarded (the simulator is no part of the vehicle).

It opens the Zenoh session in router mode (there is no separate ``zenohd``), so the other
services connect to it. It logs every service's events (``.../events/*``) to stderr and
``events.log``. It relays states within its acceptance window (foundation.window) and drops
others (counted). When the plant announces the end of the run (a run-control message that
fits the run) it relays it to the stages on ``.../control``, waits (at most
:data:`COLLECT_S`) until both have published their statistics, writes its own
``bridge.json`` (what it relayed and rejected, the stages' statistics as heard on Zenoh) and
exits: 0 if the plant completed the run, 4 if it failed or the run was cut short.

Merging the record into ``metrics.json`` is not the relay's job: the top layer's recorder
(``quadcascade.recorder``) does it, run by the launcher and by ``quadcascade bridge``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import queue
import sys
import threading
import time
from typing import Any

from bridge import mavlink_mapping as mav
from bridge import security
from bridge.mavlink_codec import VEHICLE_MOVING, MavCodec
from bridge.mavlink_udp import DEFAULT_BRIDGE_LISTEN, GCS_PORT, MavConnection
from bridge.messages import RUN_FAILED, encode
from bridge.session import (
    add_zenoh_args,
    check_security,
    config_from_args,
    keys_from_args,
    open_retrying,
    zenoh_default,
)
from foundation import runargs, scenarios, service
from foundation.errors import EXIT_OK, EXIT_RUNTIME, PeerError
from foundation.rejects import RejectCounter
from foundation.runend import control_fits
from foundation.ticks import ticks_for
from foundation.window import TickWindow

GCS_PERIOD_S = 1.0 / mav.TELEMETRY_HZ  #: ground-station telemetry period (20 Hz, wall clock)
GCS_BEAT_S = 1.0 / mav.STATUS_HZ  #: the bridge's own heartbeat to the ground station (1 Hz)
COLLECT_S = 5.0  #: how long to wait for the stages' statistics after the end of the run
STAGES = ("attitude", "position")


def _next(due: float, now: float, period: float) -> float:
    """The next time a periodic message is due: on its grid (no drift), unless it fell a period behind."""
    return due + period if now - due < period else now + period


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadcascade bridge", description="Zenoh router + MAVLink telemetry relay.")
    p.add_argument("--mavlink-listen", dest="mavlink", default=DEFAULT_BRIDGE_LISTEN,
                   help=f"MAVLink endpoint for the plant's telemetry (default {DEFAULT_BRIDGE_LISTEN})")
    p.add_argument("--gcs", nargs="?", const=f"udpout:127.0.0.1:{GCS_PORT}", default=os.environ.get("GCS") or None,
                   metavar="ENDPOINT", help=f"forward telemetry to a ground station (default endpoint "
                   f"udpout:127.0.0.1:{GCS_PORT} when given without a value)")
    add_zenoh_args(p)
    runargs.add_run_args(p, service=True, plant=False)
    security.add_security_args(p, gcs=True)
    p.set_defaults(mode="router")
    return p


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    zenoh_default(ns, "listen")
    spec = runargs.run_spec(ns)
    log = service.Logger("bridge")
    stop = service.StopFlag().install()
    keys = keys_from_args(ns)
    counter = RejectCounter()
    sg = security.signing(ns, mav.BRIDGE)  # no key, no authentication and ACL: one line, before any socket
    zenoh_security = check_security(config_from_args(ns), ns.insecure)
    gcs_sg = security.gcs_signing(ns) if ns.gcs else None
    rx = MavConnection(ns.mavlink, mav.BRIDGE, counter, impairment=spec.impairment("bridge"), signing=sg,
                       senders=security.ids(mav.PLANT))
    cfg = spec.config
    # lockstep: the plant cannot pass the next position sample before this relay's state reached the stage
    window = TickWindow(cfg.sim.dt, cfg.sim.accept_window,
                        max_step=cfg.ticks_p if spec.mode == "lockstep" else None)
    planned = ticks_for(cfg, spec.run_duration)
    exact = spec.wire == "exact"  # standard: ODOMETRY only, the end of the run read from it (docs/wire.md)
    run_control = mav.RunControl(exact, planned)
    gcs_counter = RejectCounter()
    # the ground station: signed with its own key if given; never a vehicle-moving command unsigned
    gcs = MavConnection(ns.gcs, mav.BRIDGE, gcs_counter, refuse_unsigned=VEHICLE_MOVING,
                        signing=None if gcs_sg is None else dataclasses.replace(
                            gcs_sg, allow_unsigned=frozenset({mav.mavlink.MAVLINK_MSG_ID_HEARTBEAT}))) \
        if ns.gcs else None
    gcs_heard: dict[str, int] = {}
    # the vehicle's messages towards the ground station: component 1, signed like the bridge's own
    as_vehicle = MavCodec(mav.ATTITUDE_CTRL, signing=gcs.codec.signing) \
        if gcs is not None else None
    down_counter = RejectCounter()  # the attitude stage's gcs/down frames that do not parse
    down_rx = MavCodec(mav.BRIDGE, down_counter, senders=security.ids(mav.ATTITUDE_CTRL))
    downs: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    gcs_relayed = {"up": 0, "down": 0}
    setpoint = scenarios.get(spec.scenario).setpoint
    session = open_retrying(ns, spec.peer_timeout)
    pub_state = session.declare_publisher(keys.state)
    pub_events = session.declare_publisher(keys.event("bridge"))
    pub_control = session.declare_publisher(keys.control)
    lock = threading.Lock()
    heard: dict[str, dict[str, Any]] = {}
    event_log = (spec.out / "events.log") if spec.out is not None else None
    if event_log is not None:
        event_log.parent.mkdir(parents=True, exist_ok=True)
        event_log.write_text("")

    def record_event(who: str, text: str) -> None:
        if event_log is not None:
            with lock, event_log.open("a") as f:
                f.write(f"{time.strftime('%H:%M:%S')} [{who}] {text}\n")

    def on_event(sample: Any) -> None:
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        if who == "bridge":
            return  # the bridge's own lines are recorded as they are logged
        text = sample.payload.to_bytes().decode(errors="replace")
        print(f"[bridge] event from {who}: {text}", flush=True, file=sys.stderr)
        record_event(who, text)

    def on_metrics(sample: Any) -> None:
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        try:
            data = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        if isinstance(data, dict):
            with lock:
                heard[who] = data

    sub_events = session.declare_subscriber(keys.events_all, on_event)
    sub_metrics = session.declare_subscriber(keys.metrics_all, on_metrics)
    pub_gcs_up = session.declare_publisher(keys.gcs_up) if gcs is not None else None
    sub_gcs_down = session.declare_subscriber(keys.gcs_down, lambda s: downs.put(s.payload.to_bytes())) \
        if gcs is not None else None
    log.sink = lambda text: record_event("bridge", text)
    log(f"Zenoh {ns.mode} on {', '.join(ns.listen or ['default'])}; telemetry on {ns.mavlink} -> {keys.state}"
        + (f"; ground station {ns.gcs}" if ns.gcs else ""))
    log(f"{security.describe(sg, (mav.PLANT,))}; {zenoh_security}"
        + ("" if gcs is None else "; ground station " + ("signed" if gcs_sg is not None else
                                                          "UNSIGNED: commands that move the vehicle refused")))
    service.ready()  # router and sockets open: the container's healthcheck passes
    status: str | None = None
    dt_us = spec.config.sim.dt_us
    next_gcs = next_gcs_beat = 0.0
    relayed = 0
    plant = service.PeerWatch(spec.peer_timeout + 5.0, "the plant never sent telemetry",
                              "no telemetry from the plant")
    try:
        while not stop and status is None:
            msgs = rx.poll(0.05)
            states = []
            decoded = mav.states_from_messages(msgs, dt_us, counter, exact=exact)
            for st in decoded:
                if not exact and st.tick == planned and spec.mode == "lockstep":
                    continue  # the end of the run (run_control), not a state the position stage flies from
                decision = window.decide(st.tick)
                if decision in ("future", "stale"):
                    counter.reject(decision, f"state for tick {st.tick}, outside [sim] accept_window of tick "
                                             f"{window.newest}")
                    continue
                window.accept(st.tick)
                states.append(st)
                pub_state.put(encode(st))
                relayed += 1
            for control in run_control.controls(msgs, decoded, counter, newest=window.newest):
                why = control_fits(control, planned, window.newest, window.slack_ticks, window.horizon())
                if why is not None:
                    counter.reject("control", why)
                    continue
                status = control.text
                for _ in range(3):
                    pub_control.put(encode(control))
            if states:
                if not plant.heard:
                    log(f"telemetry from the plant: relaying to {keys.state}")
                plant.seen()
            if gcs is not None and as_vehicle is not None and pub_gcs_up is not None:
                now = time.monotonic()
                if states and now >= next_gcs:
                    gcs.link.send(as_vehicle.pack(*mav.gcs_telemetry(states[-1], dt_us, setpoint)))
                    next_gcs = _next(next_gcs, now, GCS_PERIOD_S)
                if now >= next_gcs_beat:
                    gcs.send(mav.heartbeat(mav.BRIDGE))
                    next_gcs_beat = _next(next_gcs_beat, now, GCS_BEAT_S)
                while not downs.empty():  # the vehicle's heartbeat, status and replies, as component 1
                    down = down_rx.parse(downs.get_nowait())
                    if down:
                        gcs.link.send(as_vehicle.pack(*down))
                        gcs_relayed["down"] += len(down)
                # the bridge acts on no ground-station message: it relays the accepted ones to the vehicle
                # (unsigned vehicle-moving commands are refused and counted by the link)
                for m in gcs.poll(0.0):
                    gcs_heard[m.get_type()] = gcs_heard.get(m.get_type(), 0) + 1
                    if m.get_type() != "HEARTBEAT":
                        pub_gcs_up.put(mav.up_payload(m, gcs_sg is not None and m.get_signed()))
                        gcs_relayed["up"] += 1
            if status is None and plant.heard:
                plant.check()
        if status is not None:
            log(f"the plant reports: {status}")
            for _ in range(3):
                pub_events.put(status.encode())
                time.sleep(0.05)
            deadline = time.monotonic() + COLLECT_S
            while time.monotonic() < deadline:
                with lock:
                    if set(STAGES) <= set(heard):
                        break
                time.sleep(0.05)
    except PeerError:
        status = None
        raise
    finally:
        with lock:
            stages = dict(heard)
        if spec.out is not None:
            service.write_json(spec.out / "bridge.json", {
                "service": "bridge", "relayed": relayed, "status": status,
                "rejected": {"mavlink": counter.counts(), **({"gcs": gcs_counter.counts(),
                                                               "gcs_down": down_counter.counts()} if gcs else {})},
                "gcs_heard": gcs_heard, "gcs_relayed": gcs_relayed,
                "stages_heard": sorted(stages), "stages": stages})
        sub_events.undeclare()
        sub_metrics.undeclare()
        if sub_gcs_down is not None:
            sub_gcs_down.undeclare()
        session.close()
        rx.close()
        if gcs is not None:
            gcs.close()
    if status is None:
        log("stopped before the run ended")
        return EXIT_RUNTIME
    return EXIT_RUNTIME if status == RUN_FAILED else EXIT_OK


if __name__ == "__main__":
    raise SystemExit(service.run_service("bridge", main))
