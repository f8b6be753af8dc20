"""The position service: the companion computer. States in over Zenoh, reference trajectories out.

    bridge --Zenoh <prefix>/<vehicle>/state--> position --Zenoh .../reference--> attitude stage

Routes only (:mod:`foundation.runtime`); every decision is
:class:`position_ctrl.handler.PositionHandler`'s, the wire work :class:`position_ctrl.relay.PositionRelay`'s.
It ends when the bridge relays the plant's end of the run (a ControlMsg on ``.../control`` that
fits the run this stage flies) or on SIGINT/SIGTERM, publishing its statistics on
``.../metrics/position`` and writing ``position.json`` into ``--out``.
"""

from __future__ import annotations

import argparse

from bridge import security
from bridge.links import ZenohLink, open_zenoh, publisher, zenoh_start
from bridge.session import add_zenoh_args, zenoh_default
from foundation import runargs, runtime, scenarios
from foundation.rejects import RejectCounter
from foundation.service import run_service
from foundation.ticks import ticks_for
from position_ctrl.handler import PositionHandler
from position_ctrl.relay import PositionRelay


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadcascade position",
                                description="The position stage (NMPC over the full model) on Zenoh.")
    add_zenoh_args(p)
    runargs.add_run_args(p, service=True, plant=False)
    security.add_security_args(p, mavlink=False)
    p.set_defaults(mode="client")
    return p


def main(argv: list[str] | None = None) -> int:
    ns, spec, rt = runtime.start("position", build_parser(), argv, lambda ns: zenoh_default(ns, "connect"))
    sc = scenarios.get(spec.scenario)
    h = PositionHandler(spec.config, sc.setpoint, spec.mode, spec.preview, counter=RejectCounter(),
                        ground_z=sc.near_ground_z)
    keys, zenoh_security = zenoh_start(ns)  # no credentials: one line, exit 2
    session = open_zenoh(ns, rt)
    put_event = publisher(session, keys.event("position"))
    rt.log.sink = lambda text: put_event(text.encode())
    relay = PositionRelay(rt, h, ticks_for(spec.config, spec.run_duration), publisher(session, keys.reference),
                          publisher(session, keys.metric("position")))
    rt.route(ZenohLink(session, keys.control, rt), relay.on_controls)
    rt.route(ZenohLink(session, keys.setpoint, rt), relay.on_setpoints)  # the ground station's, from the vehicle
    rt.route(ZenohLink(session, keys.state, rt, spec.impairment("position")), relay.on_states)  # -> references
    rt.watch(relay.bridge)
    rt.events(h.events)
    rt.log(f"{spec.scenario} position stage, {spec.mode}; states from {keys.state}; references to {keys.reference}")
    rt.log(zenoh_security)
    return rt.serve(relay.finish)


if __name__ == "__main__":
    raise SystemExit(run_service("position", main))
