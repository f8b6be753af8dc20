"""The attitude service: the flight controller. MAVLink to the plant, Zenoh from the position stage.

    plant --ODOMETRY + exact TUNNEL--> attitude (--listen)
    attitude --HIL_ACTUATOR_CONTROLS + exact TUNNEL--> plant (--plant)
    position stage --Zenoh <prefix>/<vehicle>/reference--> attitude

With ``--wire standard`` (docs/wire.md) it reads ODOMETRY alone (TUNNEL copies refused and
counted), sends HIL_ACTUATOR_CONTROLS alone, and reads the end of the run from the state of
the last tick or the plant's POWEROFF heartbeat (:class:`bridge.mavlink_mapping.RunControl`).

Routes and timers only (:mod:`foundation.runtime`): the decisions are :class:`attitude_ctrl.handler.AttitudeHandler`'s,
the wire work and the record (``attitude.json``, ``.../metrics/attitude``) :class:`attitude_ctrl.relay.AttitudeRelay`'s.
"""

from __future__ import annotations

import argparse

from attitude_ctrl.handler import AttitudeHandler
from attitude_ctrl.relay import AttitudeRelay
from attitude_ctrl.vehicle import GCS_PACE_S, STEER_S, Vehicle
from bridge import mavlink_mapping as mav
from bridge import security
from bridge.links import MavLink, ZenohLink, open_zenoh, publisher, zenoh_start
from bridge.mavlink_udp import DEFAULT_ATTITUDE_LISTEN, DEFAULT_PLANT_LISTEN, MavConnection, udpout
from bridge.messages import encode
from bridge.session import add_zenoh_args, zenoh_default
from foundation import realtime, runargs, runtime, scenarios
from foundation.service import run_service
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


def main(argv: list[str] | None = None) -> int:
    ns, spec, rt = runtime.start("attitude", build_parser(), argv, lambda ns: zenoh_default(ns, "connect"))
    cfg = spec.config
    sc = scenarios.get(spec.scenario)
    h = AttitudeHandler(cfg, spec.controller, spec.mode, record_dir=spec.out,
                        ground_z=sc.near_ground_z)
    sg = security.signing(ns, mav.ATTITUDE_CTRL)  # no key, no Zenoh credentials: one line, before any socket
    keys, zenoh_security = zenoh_start(ns)
    rx = MavConnection(ns.mav_listen, mav.ATTITUDE_CTRL, impairment=spec.impairment("attitude"), signing=sg,
                       senders=security.ids(mav.PLANT))
    tx = MavConnection(ns.plant, mav.ATTITUDE_CTRL, signing=sg)
    rt.closing(tx.close)
    session = open_zenoh(ns, rt)
    put_event = publisher(session, keys.event("attitude"))
    rt.log.sink = lambda text: put_event(text.encode())
    put_setpoint = publisher(session, keys.setpoint)  # the ground station's set points -> the position stage
    # the MAVLink vehicle the ground station sees (docs/gcs.md): armed, flying its scenario (MISSION), or,
    # in a scenario flown from a ground station (`gcs`), disarmed on the plant's ground, holding, waiting
    vehicle = Vehicle(cfg, log=rt.log, publish=lambda sp: put_setpoint(encode(sp)), armed=not sc.steered,
                      mode="HOLD" if sc.steered else "MISSION", ground=sc.landed)
    relay = AttitudeRelay(rt, h, rx, tx, vehicle, ticks_for(cfg, spec.run_duration),
                          publisher(session, keys.gcs_down), publisher(session, keys.metric("attitude")), ns.mav_listen)
    rt.route(ZenohLink(session, keys.reference, rt, spec.impairment("attitude.reference")), relay.on_references)
    rt.route(MavLink(rx), relay.on_states)  # -> the plant: commands
    # the ground station's, relayed by the bridge: after the pass's states are answered, a bounded share
    rt.route(ZenohLink(session, keys.gcs_up, rt), relay.on_gcs)
    rt.every(1.0, relay.beat)
    rt.every(GCS_PACE_S, relay.serve_gcs)  # the ground station's queue and paced parameter lists
    rt.every(STEER_S, relay.steer)  # flight modes that complete, the mission's progress
    rt.every(runtime.MAX_WAIT_S, relay.watch_end)
    rt.watch(*relay.watches)
    rt.events(h.rec.events)
    rt.log(f"{spec.controller} attitude stage, {spec.mode}, {spec.wire} wire; state on {ns.mav_listen}; commands "
           f"to {ns.plant}; references from Zenoh {keys.reference}")
    rt.log(f"{security.describe(sg, (mav.PLANT,))}; {zenoh_security}")
    rt.log(realtime.tune(ns, not relay.lockstep))
    return rt.serve(relay.finish)


if __name__ == "__main__":
    raise SystemExit(run_service("attitude", main))
