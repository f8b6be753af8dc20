"""The plant service: the simulated quadrotor behind MAVLink, as a simulator behind a flight controller.

    plant --ODOMETRY + exact TUNNEL (every tick)--> attitude stage   (--attitude)
    plant --the same, as telemetry----------------> bridge           (--telemetry)
    plant <--HIL_ACTUATOR_CONTROLS + exact TUNNEL-- attitude stage   (--listen)

With ``--wire standard`` (docs/wire.md) the TUNNEL copies stay off the wire (and are refused
when they arrive), a command must carry the LOCKSTEP flag in lockstep runs and must not in
realtime runs, and the end of the run is the state of the last tick and a POWEROFF heartbeat
(:class:`bridge.mavlink_mapping.RunControl`).

It integrates on ``dt`` and publishes its state every ``h_a``. In lockstep runs the plant is
the clock master (as PX4 SITL's simulator): it sends the state of tick k and steps only when
the command stamped k arrives, re-sending the state while it waits (:class:`Retransmit`: a
timeout that adapts to the measured round trip and backs off). In realtime runs it re-sends
the initial state until the first command answers it, then steps every ``dt`` of wall-clock
time with the command it holds, and cuts the motors when the attitude stage stays silent
longer than ``[sim] command_timeout`` (:class:`plant.handler.PlantHandler`).
It streams its trajectory to the results folder while it flies; at the end it writes
``plant.npz`` and ``plant.json`` (latency, deadline misses, failsafe, rejected datagrams) into
``--out`` and tells its peers with a run-control message (:class:`bridge.messages.ControlMsg`).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from bridge import mavlink_mapping as mav
from bridge import security
from bridge.mavlink_mapping import armed_by_tick
from bridge.mavlink_udp import (
    DEFAULT_ATTITUDE_LISTEN,
    DEFAULT_BRIDGE_LISTEN,
    DEFAULT_PLANT_LISTEN,
    MavConnection,
    udpout,
)
from bridge.messages import CONTROL_COMPLETE, CONTROL_FAILED, ControlMsg, StateMsg
from foundation import hops, realtime, runargs, service
from foundation.errors import PeerError, QuadcascadeError
from foundation.hops import HopLog
from foundation.rejects import RejectCounter
from foundation.runargs import RunSpec
from foundation.stats import summary
from foundation.ticks import ticks_for
from plant.factory import make_plant
from plant.handler import PlantHandler


class Retransmit:
    """Lockstep's re-send timeout: RFC 6298's estimator of the round trip, doubled per re-send.

    ``timeout`` is ``srtt + 4 rttvar``, kept within [:data:`RTO_MIN`, :data:`RTO_MAX`]; each
    re-send of the same state doubles it (back-off) until an answer arrives.
    """

    RTO_MIN = 0.002  #: s
    RTO_MAX = 0.2  #: s
    RTO_START = 0.05  #: s, before the first measurement (the stages' cold start is longer)

    def __init__(self) -> None:
        self.srtt: float | None = None
        self.rttvar = 0.0
        self.backoff = 1
        self.resends = 0

    @property
    def timeout(self) -> float:
        base = self.RTO_START if self.srtt is None else self.srtt + 2 * self.rttvar
        return min(self.RTO_MAX, max(self.RTO_MIN, base) * self.backoff)

    def answered(self, rtt: float, first_try: bool) -> None:
        """An answer came ``rtt`` s after the state was (last) sent; Karn's rule: only first tries
        measure the round trip."""
        self.backoff = 1
        if not first_try:
            return
        if self.srtt is None:
            self.srtt, self.rttvar = rtt, rtt / 2
        else:
            self.rttvar = 0.75 * self.rttvar + 0.25 * abs(self.srtt - rtt)
            self.srtt = 0.875 * self.srtt + 0.125 * rtt

    def resent(self) -> None:
        self.resends += 1
        self.backoff = min(self.backoff * 2, 1024)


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


class _Links:
    """The plant's three MAVLink sockets."""

    def __init__(self, ns: argparse.Namespace, spec: RunSpec, counter: RejectCounter) -> None:
        sg = security.signing(ns, mav.PLANT)  # a missing key fails here, before any socket
        self.security = security.describe(sg, (mav.ATTITUDE_CTRL,))
        self.rx = MavConnection(ns.mav_listen, mav.PLANT, counter, impairment=spec.impairment("plant"), signing=sg,
                                senders=security.ids(mav.ATTITUDE_CTRL))
        self.out = [MavConnection(ns.attitude, mav.PLANT, signing=sg)]
        if ns.telemetry not in ("", "none"):
            self.out.append(MavConnection(ns.telemetry, mav.PLANT))
        self.dt_us = spec.config.sim.dt_us
        self.omega_max = spec.config.airframe.omega_max
        self.exact = spec.wire == "exact"  #: False: ODOMETRY / HIL_ACTUATOR_CONTROLS only (docs/wire.md)
        #: standard wire: the mode a command's LOCKSTEP flag must announce (None: not checked)
        self.lockstep = None if self.exact else spec.mode == "lockstep"
        self._armed: dict[int, bool] = {}  #: the SAFETY_ARMED flag of the newest batch's commands, by tick
        self._armed_last = True

    def send_state(self, state: StateMsg) -> None:
        self.send_bytes(self.pack_state(state))

    def pack_state(self, state: StateMsg) -> bytes:
        """The one datagram that carries ``state`` to the attitude stage and the bridge."""
        return self.out[0].codec.pack(*mav.state_messages(state, self.dt_us, exact=self.exact))

    def send_bytes(self, data: bytes) -> None:
        for link in self.out:
            link.link.send(data)

    def end_messages(self, h: PlantHandler) -> list[Any]:
        """What tells the peers the run is over: the exact wire's run-control TUNNEL; on a standard
        wire the state of the last tick (if the run got there) and a POWEROFF heartbeat."""
        if self.exact:
            control = ControlMsg(h.tick, CONTROL_COMPLETE if h.done else CONTROL_FAILED, h.n_ticks)
            return [mav.heartbeat(mav.PLANT), *mav.control_messages(control)]
        final = mav.state_messages(h.state_msg(), self.dt_us, exact=False) if h.done else []
        return [*final, mav.run_end_heartbeat(mav.PLANT)]

    def send(self, *msgs: Any) -> None:
        self.send_bytes(self.out[0].codec.pack(*msgs))

    def commands(self, timeout: float) -> list[Any]:
        """The commands that arrived within ``timeout`` s (oldest first)."""
        msgs = self.rx.poll(timeout)
        self._armed = armed_by_tick(msgs, self.dt_us)
        return mav.actuators_from_messages(msgs, self.omega_max, self.dt_us, self.rx.counter,
                                           exact=self.exact, lockstep=self.lockstep)

    def armed(self, tick: int) -> bool:
        """The flight controller's armed flag sent with the command of ``tick`` (the HIL_ACTUATOR_CONTROLS
        beside it; the last one known if none came)."""
        self._armed_last = self._armed.get(tick, self._armed_last)
        return self._armed_last

    def close(self) -> None:
        self.rx.close()
        for link in self.out:
            link.close()


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    spec = runargs.run_spec(ns)
    cfg = spec.config
    log = service.Logger("plant")
    stop = service.StopFlag().install()
    n = ticks_for(cfg, spec.run_duration)
    plant, plant_name = make_plant(spec.plant, cfg, spec.sigma, spec.plant_map, spec.config_file)
    counter = RejectCounter()
    handler = PlantHandler(cfg, plant, spec.mode, n, spec.seed, record_dir=spec.out, counter=counter)
    links = _Links(ns, spec, counter)
    log(f"{plant_name} plant, {spec.mode}, {spec.wire} wire, {n} ticks of {cfg.sim.dt * 1e3:g} ms; actuator "
        f"commands on {ns.mav_listen}; state to {ns.attitude}; telemetry to {ns.telemetry}"
        + (f"; failsafe after {cfg.sim.command_timeout * 1e3:g} ms without a command" if spec.mode == "realtime"
           else "")
        + (f"; fault injection: loss {spec.loss:g}, delay {spec.delay_ms:g} ms" if spec.loss or spec.delay_ms
           else ""))
    log(links.security)
    log(realtime.tune(ns, spec.mode == "realtime"))
    service.ready()  # sockets open: the container's healthcheck passes
    failure: str | None = None
    wall0 = time.perf_counter()
    resend = {"sample": Retransmit(), "solve": Retransmit()}  # position-sample ticks wait for a solve too
    try:
        if spec.mode == "lockstep":
            _lockstep(handler, links, spec, stop, resend)
        else:
            _realtime(handler, links, spec, stop, log)
    except QuadcascadeError as exc:
        failure = str(exc)
        raise
    except BaseException as exc:
        failure = f"unexpected {type(exc).__name__}: {exc}"
        raise
    finally:
        wall = time.perf_counter() - (handler.clock_start or wall0)
        if spec.out is not None:
            _write(spec.out, handler, counter, plant_name, wall, failure, bool(stop), resend)
        handler.log.close()
        end = links.end_messages(handler)
        for _ in range(3):
            links.send(*end)
            time.sleep(0.05)
        links.close()
        log(f"{'done' if handler.done else 'stopped'} at tick {handler.tick}/{n} after {wall:.2f} s on the clock "
            f"(real-time factor {handler.tick * cfg.sim.dt / max(wall, 1e-9):.2f}); rejected messages: "
            f"{counter.total} {counter.counts() or ''}"
            + (f"; {sum(r.resends for r in resend.values())} re-sends" if spec.mode == "lockstep" else ""))
    service.linger(spec, stop, log)
    return 0


def _lockstep(h: PlantHandler, links: _Links, spec: RunSpec, stop: service.StopFlag,
              resends: dict[str, Retransmit]) -> None:
    ticks_p = spec.config.ticks_p
    state = h.state_msg(service.now_ns())  # stamps only measure latency; they never enter a computation
    links.send_state(state)
    h.clock_start = time.perf_counter()
    last_send = last_progress = time.monotonic()
    first_try = True
    next_beat = last_send + 1.0
    while not h.done and not stop:
        resend = resends["solve" if state.tick % ticks_p == 0 else "sample"]
        wait = max(0.0, min(0.05, last_send + resend.timeout - time.monotonic()))
        cmds = links.commands(wait)
        now = time.monotonic()
        for cmd in cmds:
            nxt = h.on_actuator(cmd, service.now_ns(), links.armed(cmd.tick))
            if nxt is not None or h.done:
                resend.answered(now - last_send, first_try)
                first_try = True
                last_progress = now
                if nxt is not None:
                    state = h.state_msg(service.now_ns())
                    links.send_state(state)
                    last_send = now
        if h.done:
            break
        if now - last_send >= resend.timeout:
            links.send_state(state)
            last_send = now
            first_try = False
            resend.resent()
        if now >= next_beat:
            links.send(mav.heartbeat(mav.PLANT))
            next_beat = now + 1.0
        if now - last_progress > spec.peer_timeout:
            refused = links.rx.counter.counts().get("lockstep", 0)
            raise PeerError(f"no actuator command for tick {h.tick} from the attitude stage within "
                            f"{spec.peer_timeout:g} s (is it running and sending to this plant?"
                            + (f" {refused} commands came without the LOCKSTEP flag: is it in --mode lockstep?"
                               if refused else "") + ")")


def _realtime(h: PlantHandler, links: _Links, spec: RunSpec, stop: service.StopFlag,
              log: service.Logger) -> None:
    dt = spec.config.sim.dt
    # re-send the initial state until the attitude stage answers it, then start the clock
    state = h.state_msg(service.now_ns())
    waited = time.monotonic()
    started = False
    while not stop and not started:
        links.send_state(state)
        deadline = time.monotonic() + 0.05
        while not started and time.monotonic() < deadline:
            for cmd in links.commands(max(0.0, deadline - time.monotonic())):
                h.on_actuator(cmd, service.now_ns(), links.armed(cmd.tick))
                started = started or h.rec.commands > 0
        if not started and time.monotonic() - waited > spec.peer_timeout:
            refused = links.rx.counter.counts().get("lockstep", 0)
            raise PeerError(f"no actuator command from the attitude stage within {spec.peer_timeout:g} s "
                            "of start-up (is it running and sending to this plant?"
                            + (f" {refused} commands came with the LOCKSTEP flag: is it in --mode realtime?"
                               if refused else "") + ")")
    if stop:
        return
    log("first command received: clock started")
    t0 = time.perf_counter()
    h.clock_start = t0
    next_beat = time.monotonic() + 1.0
    reported = len(h.rec.events)
    out = spec.out
    hops_out = HopLog(hops.PLANT_OUT, None if out is None else out / ".plant.hops.f64")
    hops_in = HopLog(hops.PLANT_IN, None if out is None else out / ".plant.in.hops.f64")
    perf_ns, wall_ns = time.perf_counter_ns, time.time_ns
    try:
        while not h.done and not stop:
            target = t0 + (h.tick + 1) * dt
            while True:
                remaining = target - time.perf_counter()
                cmds = links.commands(max(0.0, remaining))
                if cmds:
                    now_ns = wall_ns()
                    rx_ns = links.rx.rx_ns
                    for cmd in cmds:
                        h.on_actuator(cmd, now_ns, links.armed(cmd.tick))
                        if cmd.state_stamp_ns:
                            hops_in.add(cmd.tick, (rx_ns - cmd.state_stamp_ns) / 1e3, (now_ns - rx_ns) / 1e3)
                if remaining <= 0:
                    break
            p0 = perf_ns()
            state_out = h.advance(wall_ns())
            if state_out is not None:
                p1 = perf_ns()
                data = links.pack_state(state_out)
                p2 = perf_ns()
                links.send_bytes(data)
                hops_out.add(state_out.tick, (p1 - p0) / 1e3, (p2 - p1) / 1e3, (perf_ns() - p2) / 1e3)
            while reported < len(h.rec.events):
                log(h.rec.events[reported])
                reported += 1
            now = time.monotonic()
            if now >= next_beat:
                links.send(mav.heartbeat(mav.PLANT))
                next_beat = now + 1.0
    finally:
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            hops_out.save(out / "plant.hops.npz")
            hops_in.save(out / "plant.in.hops.npz")
        hops_out.close()
        hops_in.close()


def _write(out: Path, h: PlantHandler, counter: RejectCounter, plant_name: str, wall: float,
           failure: str | None, interrupted: bool, resend: dict[str, Retransmit]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    h.log.write_npz(out / "plant.npz", h.cfg.sim.dt)
    rec = h.rec
    service.write_json(out / "plant.json", {
        "plant": plant_name, "mode": h.mode, "ticks": h.tick, "ticks_planned": h.n_ticks, "complete": h.done,
        "failure": failure, "interrupted": interrupted, "wall_s": wall,
        "realtime_factor": h.tick * h.cfg.sim.dt / max(wall, 1e-9),
        "latency_ms": {"control": summary(rec.control_latency_ms)},
        "deadline_misses": rec.deadline_misses, "stale_commands": rec.stale_commands,
        "held_ticks": rec.held_ticks, "commands": rec.commands, "max_command_gap_ms": rec.max_command_gap_ms,
        "failsafe": None if rec.failsafe_tick is None else {
            "tick": rec.failsafe_tick, "t": rec.failsafe_tick * h.cfg.sim.dt, "reason": rec.failsafe_reason},
        "events": rec.events, "resends": {k: r.resends for k, r in resend.items()},
        "saturated_commands": h.plant.stats.saturated_commands,
        "disarmed": {"ticks": rec.disarmed_ticks, "s": rec.disarmed_ticks * h.cfg.sim.dt,
                     "disarmed_at": [t * h.cfg.sim.dt for t in rec.disarms],
                     "armed_at": [t * h.cfg.sim.dt for t in rec.arms]},
        "rejected": counter.counts(),
    })


if __name__ == "__main__":
    raise SystemExit(service.run_service("plant", main))
