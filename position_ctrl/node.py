"""The position service: the companion computer. States in over Zenoh, reference trajectories out.

    bridge --Zenoh <prefix>/<vehicle>/state--> position --Zenoh .../reference--> attitude stage

All decisions are :class:`position_ctrl.handler.PositionHandler`'s; this module only moves
bytes. It ends when the bridge relays the plant's end of the run (a ControlMsg on
``.../control`` that fits the run this stage flies) or on SIGINT/SIGTERM, publishing its
statistics on ``.../metrics/position`` and writing ``position.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import zenoh

from bridge import security
from bridge.messages import ControlMsg, StateMsg, encode, try_decode
from bridge.session import (
    add_zenoh_args,
    check_security,
    config_from_args,
    keys_from_args,
    open_retrying,
    zenoh_default,
)
from foundation import runargs, scenarios, service
from foundation.rejects import RejectCounter
from foundation.runend import control_fits
from foundation.stats import summary
from foundation.ticks import ticks_for
from position_ctrl.handler import PositionHandler

POLL_S = 0.001  #: idle poll period of the state subscription, s


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadcascade position",
                                description="The position stage (NMPC over the full model) on Zenoh.")
    add_zenoh_args(p)
    runargs.add_run_args(p, service=True, plant=False)
    security.add_security_args(p, mavlink=False)
    p.set_defaults(mode="client")
    return p


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    zenoh_default(ns, "connect")
    spec = runargs.run_spec(ns)
    log = service.Logger("position")
    stop = service.StopFlag().install()
    counter = RejectCounter()
    handler = PositionHandler(spec.config, scenarios.get(spec.scenario).setpoint, spec.mode, spec.preview,
                              counter=counter)
    planned = ticks_for(spec.config, spec.run_duration)
    keys = keys_from_args(ns)
    zenoh_security = check_security(config_from_args(ns), ns.insecure)  # no credentials: one line, exit 2
    session = open_retrying(ns, spec.peer_timeout)
    line = spec.impairment("position")
    ended: list[str] = []

    # every state, in order (the acceptance window decides, not the newest arrival)
    channel: zenoh.handlers.FifoChannel[zenoh.Sample] = zenoh.handlers.FifoChannel(1 << 16)
    controls: zenoh.handlers.FifoChannel[zenoh.Sample] = zenoh.handlers.FifoChannel(64)
    sub = session.declare_subscriber(keys.state, channel)
    sub_ctl = session.declare_subscriber(keys.control, controls)
    pub = session.declare_publisher(keys.reference)
    events = session.declare_publisher(keys.event("position"))
    metrics = session.declare_publisher(keys.metric("position"))
    log.sink = lambda text: events.put(text.encode())
    log(f"{spec.scenario} position stage, {spec.mode}; states from {keys.state}; references to {keys.reference}")
    log(zenoh_security)
    service.ready()  # session open: the container's healthcheck passes
    bridge = service.PeerWatch(spec.peer_timeout, "the bridge never relayed a state", "no state from the bridge",
                               "is it running, and the plant sending it telemetry?")
    reported = 0
    try:
        while not stop and not ended:
            ended += _run_control(sub_ctl, handler, planned, counter)
            sample = sub.try_recv()
            while sample is not None:
                line.push(sample.payload.to_bytes())
                sample = sub.try_recv()
            batch = line.due()
            if not batch:
                bridge.check()
                time.sleep(POLL_S)
                continue
            bridge.seen()
            msgs = [m for m in (try_decode(d, counter, StateMsg) for d in batch) if m is not None]
            if spec.mode == "realtime":  # solve from the newest acceptable state; older ones are superseded
                msgs = _superseding(handler, msgs)
            for msg in msgs:
                pred = handler.on_state(msg)
                if pred is not None:
                    pub.put(encode(pred.restamped(service.now_ns())))
                while reported < len(handler.events):
                    log(handler.events[reported])
                    reported += 1
    finally:
        stats = {"service": "position", "mode": spec.mode, "solve_ms": summary(handler.solve_ms),
                 "solves": len(handler.solve_ms), "solver_failures": handler.solver_failures,
                 "overruns": handler.overruns, "events": handler.events, "rejected": counter.counts()}
        service.publish_summary(metrics.put, spec, "position", stats)
        log(f"stopping ({ended[0] if ended else 'signal' if stop else 'error'}); {len(handler.solve_ms)} solves, "
            f"{handler.solver_failures} not converged, {handler.overruns} overruns")
        sub.undeclare()
        sub_ctl.undeclare()
        session.close()
    service.linger(spec, stop, log)
    return 0


def _run_control(sub: Any, handler: PositionHandler, planned: int, counter: RejectCounter) -> list[str]:
    """The run-control messages relayed by the bridge that fit this run (the others counted)."""
    out: list[str] = []
    sample = sub.try_recv()
    while sample is not None:
        msg = try_decode(sample.payload.to_bytes(), counter, ControlMsg)
        if msg is not None:
            horizon = handler.window.horizon() if handler.mode == "realtime" else None
            why = control_fits(msg, planned, handler.newest_state_tick, handler.window.slack_ticks, horizon)
            if why is None:
                out.append(msg.text)
            else:
                counter.reject("control", why)
        sample = sub.try_recv()
    return out


def _superseding(handler: PositionHandler, msgs: list[StateMsg]) -> list[StateMsg]:
    """Realtime: of a backlog of states, those to hand on: the ones beyond the window (to be
    rejected and counted) and the newest within it; the older ones within it are superseded."""
    hi = handler.window.horizon()
    inside = [m for m in msgs if m.tick <= hi]
    newest = max(inside, key=lambda m: m.tick, default=None)
    return [m for m in msgs if m.tick > hi or m is newest]


if __name__ == "__main__":
    raise SystemExit(service.run_service("position", main))
