"""The plant service: the simulated quadrotor behind MAVLink, as a simulator behind a flight controller.

    plant --ODOMETRY + exact TUNNEL (every tick)--> attitude stage   (--attitude)
    plant --the same, as telemetry----------------> bridge           (--telemetry)
    plant <--HIL_ACTUATOR_CONTROLS + exact TUNNEL-- attitude stage   (--listen)

With ``--wire standard`` (docs/wire.md) the TUNNEL copies stay off the wire (and are refused
when they arrive), a command must carry the LOCKSTEP flag in lockstep runs and must not in
realtime runs, and the end of the run is the state of the last tick and a POWEROFF heartbeat
(:class:`bridge.mavlink_mapping.RunControl`).

Routes and timers only (:mod:`foundation.runtime`); the run mode picks the clock once
(:data:`plant.relay.CLOCKS`: lockstep, the plant as the clock master, or realtime, a step
every ``dt`` of wall-clock time), every decision is :class:`plant.handler.PlantHandler`'s.
At the end it writes ``plant.npz`` and ``plant.json`` (latency, deadline misses, failsafe,
rejected datagrams) into ``--out`` and tells its peers with a run-control message
(:class:`bridge.messages.ControlMsg`).
"""

from __future__ import annotations

import argparse

from bridge import security
from bridge.links import MavLink
from bridge.mavlink_udp import DEFAULT_ATTITUDE_LISTEN, DEFAULT_BRIDGE_LISTEN, DEFAULT_PLANT_LISTEN, udpout
from foundation import realtime, runargs, runtime, scenarios
from foundation.rejects import RejectCounter
from foundation.service import run_service
from foundation.ticks import ticks_for
from plant.factory import make_plant
from plant.handler import PlantHandler
from plant.relay import CLOCKS, PlantLinks


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadcascade plant", description="The simulated quadrotor (MAVLink).")
    p.add_argument("--mavlink-listen", dest="mav_listen", default=DEFAULT_PLANT_LISTEN,
                   help=f"MAVLink endpoint for actuator commands (default {DEFAULT_PLANT_LISTEN})")
    p.add_argument("--mavlink-attitude", dest="attitude", default=udpout(DEFAULT_ATTITUDE_LISTEN),
                   help="MAVLink endpoint of the attitude stage (the state goes there)")
    p.add_argument("--mavlink-telemetry", dest="telemetry", default=udpout(DEFAULT_BRIDGE_LISTEN),
                   help="MAVLink endpoint of the bridge ('none' to send no telemetry)")
    runargs.add_run_args(p, service=True)
    security.add_security_args(p)
    realtime.add_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    ns, spec, rt = runtime.start("plant", build_parser(), argv)
    cfg = spec.config
    n = ticks_for(cfg, spec.run_duration)
    plant, plant_name = make_plant(spec.plant, cfg, spec.sigma, spec.plant_map, spec.config_file)
    counter = RejectCounter()
    h = PlantHandler(cfg, plant, spec.mode, n, spec.seed, record_dir=spec.out, counter=counter,
                     scenario=scenarios.get(spec.scenario))  # its ground and its start (hovering or landed)
    links = PlantLinks(ns, rt, counter)
    clock = CLOCKS[spec.mode](rt, h, links, plant_name)
    rt.route(MavLink(links.rx), clock.on_commands)  # the attitude stage's commands -> states out
    clock.timer = rt.timer(clock.on_due)  # lockstep: the first state, then re-sends; realtime: the steps
    rt.every(1.0, clock.beat, first=rt.clock() + 1.0)
    rt.watch(*clock.watches)
    rt.events(clock.events)
    rt.log(f"{plant_name} plant, {spec.mode}, {spec.wire} wire, {n} ticks of {cfg.sim.dt * 1e3:g} ms; actuator "
           f"commands on {ns.mav_listen}; state to {ns.attitude}; telemetry to {ns.telemetry}" + clock.note()
           + (f"; fault injection: loss {spec.loss:g}, delay {spec.delay_ms:g} ms" if spec.loss or spec.delay_ms
              else ""))
    rt.log(links.security)
    rt.log(realtime.tune(ns, clock.realtime))
    return rt.serve(clock.finish)


if __name__ == "__main__":
    raise SystemExit(run_service("plant", main))
