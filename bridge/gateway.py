"""The bridge service: the Zenoh router and the MAVLink -> Zenoh telemetry relay.

    plant --MAVLink telemetry (--mavlink-listen)--> bridge --Zenoh <prefix>/<vehicle>/state--> position stage
    bridge --the vehicle's telemetry, as system 1 component 1--> ground station (--gcs, off by default)
    ground station <--UDP--> bridge <--Zenoh .../gcs/up, .../gcs/down--> attitude stage (the vehicle)

With ``--gcs`` it is the vehicle's MAVLink router towards the ground station (docs/gcs.md,
:class:`bridge.relay.GroundStation`): the newest state as the vehicle's telemetry, its own
heartbeat, the attitude stage's messages out (``gcs/down``), the ground station's up (``gcs/up``).
With ``--out`` that stream also goes into ``flight.tlog`` (:mod:`bridge.tlog`), with or without ``--gcs``.

It opens the Zenoh session in router mode (no separate ``zenohd``), and counts the sessions
it refuses from Zenoh's log (:mod:`bridge.sessions_log`: ``bridge.json``'s ``zenoh_sessions``). Routes and timers only
(:mod:`foundation.runtime`); the decisions (acceptance window, end of the run, events,
``bridge.json``, the exit code: 0 if the plant completed the run, 4 if not) are :mod:`bridge.relay`'s.
Merging the record into ``metrics.json`` is the top layer's recorder's (``quadcascade.recorder``).
"""

from __future__ import annotations

import argparse
import os

from bridge import mavlink_mapping as mav
from bridge import security
from bridge.links import MavLink, ZenohLink, listen, open_zenoh, publisher, zenoh_start
from bridge.mavlink_udp import DEFAULT_BRIDGE_LISTEN, GCS_PORT, MavConnection
from bridge.relay import GCS_BEAT_S, GCS_POLL_S, GroundStation, TelemetryRelay
from bridge.session import add_zenoh_args, zenoh_default
from bridge.sessions_log import SessionWatch
from bridge.tlog import TLOG, TelemetryLog
from foundation import runargs, runtime, scenarios
from foundation.rejects import RejectCounter
from foundation.service import run_service
from foundation.ticks import ticks_for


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
    ns, spec, rt = runtime.start("bridge", build_parser(), argv, lambda ns: zenoh_default(ns, "listen"))
    cfg = spec.config
    sg = security.signing(ns, mav.BRIDGE)  # no key, no authentication and ACL: one line, before any socket
    keys, zenoh_security = zenoh_start(ns)
    # the ground-station stream: to the ground station (--gcs) and into flight.tlog (with --out), or neither
    tlog = TelemetryLog(spec.out / TLOG) if spec.out is not None else None
    gcs = GroundStation(ns, cfg.sim.dt_us, scenarios.get(spec.scenario).setpoint, tlog, home=cfg.home,
                        ticks_p=cfg.ticks_p) if ns.gcs or tlog is not None else None
    counter = RejectCounter()
    rx = MavConnection(ns.mavlink, mav.BRIDGE, counter, impairment=spec.impairment("bridge"), signing=sg,
                       senders=security.ids(mav.PLANT))
    sessions = SessionWatch(rt.log).start()  # the sessions the router accepts and refuses (Zenoh's log)
    session = open_zenoh(ns, rt)
    relay = TelemetryRelay(rt, counter, ticks_for(cfg, spec.run_duration), keys.state, publisher(session, keys.state),
                           publisher(session, keys.control), publisher(session, keys.event("bridge")), gcs)
    relay.tlog = tlog
    listen(session, keys.events_all, rt, relay.on_event)
    listen(session, keys.metrics_all, rt, relay.on_metrics)
    rt.route(MavLink(rx), relay.on_telemetry)  # -> Zenoh states, run control
    rt.every(runtime.MAX_WAIT_S, relay.watch_end)
    rt.watch(relay.plant)
    if gcs is not None:
        gcs.put_up = publisher(session, keys.gcs_up)
        rt.route(ZenohLink(session, keys.gcs_down, rt), gcs.on_down)  # the vehicle's -> the ground station
        rt.route(ZenohLink(session, keys.setpoint, rt), gcs.on_setpoint)  # the set points it shows
        if ns.gcs:  # without a ground station nobody sends up: the stream is for the log only
            rt.every(GCS_POLL_S, gcs.poll)  # rate-limited -> the vehicle (gcs/up); never a wake-up
        rt.closing(gcs.close)
        rt.every(GCS_BEAT_S, gcs.beat)
    rt.log.sink = lambda text: relay.record_event("bridge", text)
    rt.log(f"Zenoh {ns.mode} on {', '.join(ns.listen or ['default'])}; telemetry on {ns.mavlink} -> {keys.state}"
           + (f"; ground station {ns.gcs}" if ns.gcs else "") + (f"; telemetry log {tlog.path}" if tlog else ""))
    rt.log(f"{security.describe(sg, (mav.PLANT,))}; {zenoh_security}"
           + ("; " + gcs.describe() if ns.gcs and gcs else ""))
    return rt.serve(lambda end: sessions.finish(spec.out, relay.finish(end)))


if __name__ == "__main__":
    raise SystemExit(run_service("bridge", main))
