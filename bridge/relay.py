"""The bridge's decisions: what the gateway's routes and timers call.

* :class:`TelemetryRelay`: the plant's MAVLink telemetry within the acceptance window
  (:class:`foundation.window.TickWindow`; the others dropped and counted) -> Zenoh states, only
  those the position stage can solve from (:func:`foundation.ticks.position_input`: its samples
  and a few h_a after each; the ground station's telemetry at its own rate), the plant's
  end of the run -> the stages on ``.../control``, every service's events -> stderr and
  ``events.log``, the stages' statistics as heard on Zenoh, and at the end ``bridge.json`` (and
  ``flight.tlog`` closed).
* :class:`GroundStation`: the vehicle's MAVLink router towards a ground station (docs/gcs.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from bridge import mavlink_mapping as mav
from bridge import security
from bridge.mavlink_codec import VEHICLE_MOVING, MavCodec
from bridge.mavlink_udp import MavConnection
from bridge.messages import RUN_FAILED, SetpointMsg, StateMsg, encode, try_decode
from bridge.tlog import TelemetryLog, tee
from foundation import service
from foundation.config import Home
from foundation.errors import EXIT_OK, EXIT_RUNTIME
from foundation.ratelimit import SourceLimiter
from foundation.rejects import RejectCounter
from foundation.runend import control_fits
from foundation.runtime import Outcome, Runtime, next_due
from foundation.scenarios import Setpoint
from foundation.setpoints import SetpointPlan
from foundation.ticks import position_input
from foundation.window import TickWindow

_ANSWERED = frozenset({mav.mavlink.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL, mav.mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
                       mav.mavlink.MAVLINK_MSG_ID_COMMAND_INT})  #: refused or answered by GroundStation itself
GCS_RATE = 50.0  #: ground-station messages a second from one source address (UDP host and port)
GCS_BURST = 100.0  #: ... saved up (a parameter download's re-reads, MAVProxy's batched MAVFTP frames)
GCS_TOTAL_RATE = 200.0  #: ... from all sources together: at most this many a second go up to the vehicle
GCS_TOTAL_BURST = 200.0
GCS_POLL_S = 0.01  #: the bridge reads the ground station's socket this often (a timer: a flood wakes nothing)
GCS_PER_PASS = 256  #: ground-station datagrams taken each time (the rest wait in the socket, or the kernel drops them)
GCS_TEXT_S = 1.0  #: at most one STATUSTEXT a second explains the refusals
#: commands that only ask for information, which the vehicle serves on no link (it answers them
#: UNSUPPORTED too): unsigned, they get UNSUPPORTED without a STATUSTEXT; every other unsigned
#: command (arming, moving, configuring the vehicle) DENIED with one
QUERY_COMMANDS = frozenset(getattr(mav.mavlink, f"MAV_CMD_{name}") for name in (
    "REQUEST_MESSAGE", "GET_HOME_POSITION", "GET_MESSAGE_INTERVAL", "REQUEST_AUTOPILOT_CAPABILITIES",
    "REQUEST_PROTOCOL_VERSION", "REQUEST_CAMERA_INFORMATION", "REQUEST_CAMERA_SETTINGS",
    "REQUEST_STORAGE_INFORMATION", "REQUEST_FLIGHT_INFORMATION", "SET_MESSAGE_INTERVAL")
    if hasattr(mav.mavlink, f"MAV_CMD_{name}"))
GCS_PERIOD_S = 1.0 / mav.TELEMETRY_HZ  #: ground-station telemetry period (20 Hz, wall clock)
GCS_BEAT_S = 1.0 / mav.STATUS_HZ  #: the bridge's own heartbeat to the ground station (1 Hz)
COLLECT_S = 5.0  #: how long to wait for the stages' statistics after the end of the run
STAGES = ("attitude", "position")

Put = Callable[[bytes], Any]


class GroundStation:
    """The ground station's link (docs/gcs.md): ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED
    and POSITION_TARGET_LOCAL_NED (the scenario's set point) of the newest state as component 1
    at :data:`GCS_PERIOD_S`; the bridge's own HEARTBEAT (component 191, MAV_AUTOPILOT_INVALID)
    once a second; the attitude stage's HEARTBEAT, SYS_STATUS and replies (``gcs/down``) out as
    component 1; the ground station's accepted messages up to the attitude stage (``put_up``,
    ``gcs/up``) with their signed flag. The plant's heartbeat is not forwarded (the simulator is
    no part of the vehicle). With ``log`` every frame it sends also goes into ``flight.tlog``
    (:mod:`bridge.tlog`); without ``--gcs`` the stream exists for that log only (no socket).

    The link is read by a timer of the bridge's loop (:meth:`poll`, every :data:`GCS_POLL_S`, at
    most :data:`GCS_PER_PASS` datagrams each time), never by the loop waking on its socket, so a
    flood does not wake the bridge more often; rate limits per source address and in total
    (:data:`GCS_RATE`, :data:`GCS_TOTAL_RATE`; above them datagrams are dropped before they are
    parsed and counted, ``gcs_rate_limited``),
    so at most :data:`GCS_TOTAL_RATE` messages a second go up to the vehicle. The bridge answers
    for the vehicle what it refuses itself: an unsigned COMMAND_LONG / COMMAND_INT gets
    COMMAND_ACK DENIED (a query of :data:`QUERY_COMMANDS` UNSUPPORTED), another refused message
    nothing but, like a denied command, at most once per :data:`GCS_TEXT_S` a STATUSTEXT saying
    why; MAVFTP requests a NAK "unknown command" (the vehicle has no file server; never relayed)."""

    def __init__(self, ns: argparse.Namespace, dt_us: int, setpoint: Setpoint,
                 log: TelemetryLog | None = None, clock: Callable[[], float] = time.monotonic, *,
                 home: Home | None = None, ticks_p: int = 1) -> None:
        sg = security.gcs_signing(ns)
        self.signed = sg is not None
        #: addresses the user trusts to steer unsigned (``--gcs-trust``: local tools that cannot sign)
        self.trust = security.gcs_trust(ns)
        self.counter = RejectCounter()
        # a trusted address's frames: parsed without the signature check and the unsigned refusal
        self.trust_codec = MavCodec(mav.BRIDGE, self.counter)
        self.trusted = {"datagrams": 0, "relayed": 0}
        # signed with its own key if given; never a vehicle-moving message unsigned (MAVFTP and the commands:
        # answered and, but for queries, counted by on_ground)
        self.conn = MavConnection(ns.gcs, mav.BRIDGE, self.counter, refuse_unsigned=VEHICLE_MOVING - _ANSWERED,
                                  link=None if log is None else tee(ns.gcs, log),
                                  signing=None if sg is None else dataclasses.replace(
                                      sg, allow_unsigned=frozenset({mav.mavlink.MAVLINK_MSG_ID_HEARTBEAT})))
        self.conn.codec.on_refused = self._refused
        # the vehicle's messages towards the ground station: component 1, signed like the bridge's own
        self.as_vehicle = MavCodec(mav.ATTITUDE_CTRL, signing=self.conn.codec.signing)
        self.down_counter = RejectCounter()  # the attitude stage's gcs/down frames that do not parse
        self.down_rx = MavCodec(mav.BRIDGE, self.down_counter, senders=security.ids(mav.ATTITUDE_CTRL))
        self.dt_us, self.home, self.ticks_p = dt_us, home or Home(), ticks_p
        #: the set points shown (POSITION_TARGET_LOCAL_NED): the scenario's, then the vehicle's (``setpoint``)
        self.plan = SetpointPlan(setpoint)
        self.setpoint_counter = RejectCounter()
        self.put_up: Put | None = None
        self.heard: dict[str, int] = {}
        self.relayed = {"up": 0, "down": 0}
        #: the bridge's own answers for the vehicle: COMMAND_ACK denied, STATUSTEXT, MAVFTP NAK
        self.answered = {"command_denied": 0, "command_unsupported": 0, "statustext": 0, "ftp_nak": 0}
        self.bytes = {"in": 0, "out": 0}  #: UDP payload bytes from and to the ground station
        self.clock = clock
        self.limits = SourceLimiter(GCS_RATE, GCS_BURST, GCS_TOTAL_RATE, GCS_TOTAL_BURST)
        self._next = 0.0
        self._text_at = -math.inf

    def describe(self) -> str:
        trust = (f"; TRUSTED to steer unsigned: {', '.join(map(security.trust_text, self.trust))}" if self.trust
                 else "")
        return ("ground station " + ("signed" if self.signed else "UNSIGNED: commands that move the vehicle refused")
                + trust + f"; at most {GCS_RATE:g} messages/s per source, {GCS_TOTAL_RATE:g}/s in total")

    def is_trusted(self, source: Any) -> bool:
        """Is the UDP address ``source`` (host, port, ...) one of ``--gcs-trust``'s?"""
        if not self.trust or not source:
            return False
        host, port = str(source[0]), int(source[1])
        if host.startswith("::ffff:"):
            host = host[7:]
        return any(ip == host and (p is None or p == port) for ip, p in self.trust)

    def on_setpoint(self, batch: Sequence[bytes]) -> None:
        """The vehicle's set points (Zenoh ``setpoint``): shown from the position sample that applies them."""
        for data in batch:
            sp = try_decode(data, self.setpoint_counter, SetpointMsg)
            if sp is None:
                continue
            tick = -(-sp.tick // self.ticks_p) * self.ticks_p
            t0 = tick * self.dt_us * 1e-6
            last = self.plan.segments[-1].t0 if self.plan.segments else -math.inf
            self.plan.apply(max(t0, last), sp.p, sp.yaw, sp.speed)

    def _send(self, data: bytes) -> None:
        if self.conn.link.send(data):
            self.bytes["out"] += len(data)

    def telemetry(self, states: list[StateMsg]) -> None:
        now = time.monotonic()
        if now >= self._next:
            self._send(self.as_vehicle.pack(*mav.gcs_telemetry(states[-1], self.dt_us, self.plan, self.home)))
            self._next = next_due(self._next, now, GCS_PERIOD_S)

    def beat(self, now: float) -> None:
        self._send(self.conn.codec.pack(mav.heartbeat(mav.BRIDGE)))

    def on_down(self, batch: Sequence[bytes]) -> None:
        """The vehicle's heartbeat, status and replies, as component 1."""
        for data in batch:
            down = self.down_rx.parse(data)
            if down:
                self._send(self.as_vehicle.pack(*down))
                self.relayed["down"] += len(down)

    # -- up: read by a timer ---------------------------------------------------------------------
    def poll(self, now: float) -> None:
        """The loop's timer (every :data:`GCS_POLL_S`): what waits in the socket, within the limits, up."""
        msgs = self.recv()
        if msgs:
            self.on_ground(msgs)

    def recv(self) -> list[Any]:
        """The messages of the datagrams waiting now (at most :data:`GCS_PER_PASS`; the rest wait for
        the next pass), each datagram and message within its source's and the total rate limits."""
        link, parse, allow, counter = self.conn.link, self.conn.codec.parse, self.limits.allow, self.counter
        now = self.clock()
        out: list[Any] = []
        for _ in range(GCS_PER_PASS):
            data = link.recv(0.0)
            if data is None:
                break
            self.bytes["in"] += len(data)
            source = link.sender
            if not allow(source, now):  # before parsing: a flood costs a recvfrom and a dict look-up
                counter.reject("gcs_rate_limited", f"a datagram from {source}")
                continue
            trusted = self.trust and self.is_trusted(source)
            if trusted:
                self.trusted["datagrams"] += 1
                msgs = self.trust_codec.parse(data)
                for m in msgs:
                    m._gcs_trusted = True
            else:
                msgs = parse(data)
            for i in range(1, len(msgs)):  # several frames in one datagram: each counts against the limits
                if not allow(source, now):
                    counter.reject("gcs_rate_limited", f"{len(msgs) - i} messages from {source}")
                    msgs = msgs[:i]
                    break
            out += msgs
        return out

    def close(self) -> None:
        self.conn.close()

    def on_ground(self, msgs: Sequence[Any]) -> None:
        """The accepted messages go to the vehicle (unsigned vehicle-moving commands are refused
        and counted by the link, and answered by :meth:`_refused`); MAVFTP is answered here."""
        assert self.put_up is not None
        for m in msgs:
            typ = m.get_type()
            self.heard[typ] = self.heard.get(typ, 0) + 1
            if typ == "HEARTBEAT":
                continue
            if typ == "FILE_TRANSFER_PROTOCOL":
                if m.target_system in (0, mav.SYSTEM_ID) and m.target_component in (0, mav.ATTITUDE_CTRL.component_id):
                    self._answer("ftp_nak", mav.ftp_nak(m))
                continue
            trusted = getattr(m, "_gcs_trusted", False)
            if not self.signed and not trusted and typ in ("COMMAND_LONG", "COMMAND_INT"):
                self._unsigned_command(m)
                continue
            self.put_up(mav.up_payload(m, self.signed and m.get_signed(), trusted))
            self.relayed["up"] += 1
            self.trusted["relayed"] += trusted

    def _answer(self, what: str, *msgs: Any) -> None:
        self._send(self.as_vehicle.pack(*msgs))
        self.answered[what] += 1

    def _unsigned_command(self, m: Any) -> None:
        """A COMMAND_LONG / COMMAND_INT on the unsigned link, never relayed: a query the vehicle serves
        on no link (:data:`QUERY_COMMANDS`) gets UNSUPPORTED, as the vehicle would answer; any other
        is refused and counted (``mavlink_unsigned_command``) and gets DENIED and a STATUSTEXT."""
        if m.command in QUERY_COMMANDS:
            self._answer("command_unsupported", mav.command_ack(m, mav.mavlink.MAV_RESULT_UNSUPPORTED))
            return
        self.counter.reject("mavlink_unsigned_command", f"{m.get_type()} {m.command} on an unsigned link")
        self._answer("command_denied", mav.command_ack(m, mav.mavlink.MAV_RESULT_DENIED))
        self._refused(m)

    def _refused(self, m: Any) -> None:
        """A message that would move the vehicle, refused on the unsigned link: a STATUSTEXT says why
        (at most once per :data:`GCS_TEXT_S`)."""
        now = self.clock()
        if now - self._text_at >= GCS_TEXT_S:
            self._text_at = now
            typ = m.get_type()
            what = f"command {m.command}" if typ.startswith("COMMAND") else typ
            self._answer("statustext", mav.statustext(mav.mavlink.MAV_SEVERITY_WARNING,
                                                      f"{what} denied: link unsigned (needs gcs key)"))

    def record(self) -> dict[str, Any]:
        """The link's part of ``bridge.json``."""
        return {"gcs_heard": self.heard, "gcs_relayed": self.relayed, "gcs_answered": self.answered,
                "gcs_bytes": self.bytes, "gcs_trust": [security.trust_text(a) for a in self.trust],
                "gcs_trusted": self.trusted}


class TelemetryRelay:
    """See the module docstring. ``put_*``: Zenoh publishers; ``gcs``: the ground station, if any."""

    def __init__(self, rt: Runtime, counter: RejectCounter, planned: int, state_key: str, put_state: Put,
                 put_control: Put, put_events: Put, gcs: GroundStation | None) -> None:
        spec = rt.spec
        cfg = spec.config
        self.rt, self.counter, self.planned, self.gcs = rt, counter, planned, gcs
        self.put_state, self.put_control, self.put_events = put_state, put_control, put_events
        # lockstep: the plant cannot pass the next position sample before this relay's state reached the stage
        self.lockstep = spec.mode == "lockstep"
        self.window = TickWindow(cfg.sim.dt, cfg.sim.accept_window, max_step=cfg.ticks_p if self.lockstep else None)
        self.exact = spec.wire == "exact"  # standard: ODOMETRY only, the end of the run read from it (docs/wire.md)
        self.run_control = mav.RunControl(self.exact, planned)
        self.dt_us = cfg.sim.dt_us
        self.ticks_p, self.ticks_a = cfg.ticks_p, cfg.ticks_a
        self.relayed = 0  #: states forwarded to the position stage
        self.plant = service.PeerWatch(spec.peer_timeout + service.DOWNSTREAM_GRACE_S, "the plant never sent telemetry",
                                       "no telemetry from the plant", after_first=True)
        self.state_key = state_key  #: named in the first telemetry's log line
        self._lock = threading.Lock()
        self.heard: dict[str, dict[str, Any]] = {}
        self.tlog: TelemetryLog | None = None  #: flight.tlog of the ground-station stream (closed at the end)
        self.event_log: Path | None = (spec.out / "events.log") if spec.out is not None else None
        if self.event_log is not None:
            self.event_log.parent.mkdir(parents=True, exist_ok=True)
            self.event_log.write_text("")

    def record_event(self, who: str, text: str) -> None:
        if self.event_log is not None:
            with self._lock, self.event_log.open("a") as f:
                f.write(f"{time.strftime('%H:%M:%S')} [{who}] {text}\n")

    def on_event(self, sample: Any) -> None:  # a Zenoh thread
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        if who == "bridge":
            return  # the bridge's own lines are recorded as they are logged
        text = sample.payload.to_bytes().decode(errors="replace")
        print(f"[bridge] event from {who}: {text}", flush=True, file=sys.stderr)
        self.record_event(who, text)

    def on_metrics(self, sample: Any) -> None:  # a Zenoh thread
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        try:
            data = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        if isinstance(data, dict):
            with self._lock:
                self.heard[who] = data

    def on_telemetry(self, msgs: Sequence[Any]) -> None:
        counter, window = self.counter, self.window
        states = []
        decoded = mav.states_from_messages(msgs, self.dt_us, counter, exact=self.exact)
        for st in decoded:
            if not self.exact and st.tick == self.planned and self.lockstep:
                continue  # the end of the run (run_control), not a state the position stage flies from
            decision = window.decide(st.tick)
            if decision in ("future", "stale"):
                counter.reject(decision, f"state for tick {st.tick}, outside [sim] accept_window of tick "
                                         f"{window.newest}")
                continue
            window.accept(st.tick)
            states.append(st)
            if position_input(st.tick, self.ticks_p, self.ticks_a):  # the others would wake it for nothing
                self.put_state(encode(st))
                self.relayed += 1
        self._end_of_run(msgs, decoded)
        if states:
            if not self.plant.heard:
                self.rt.log(f"telemetry from the plant: relaying to {self.state_key}")
            self.plant.seen()
            if self.gcs is not None:
                self.gcs.telemetry(states)

    def _end_of_run(self, msgs: Sequence[Any], decoded: Sequence[StateMsg]) -> None:
        """The plant's word that fits the run ends it, relayed to the stages (three times)."""
        window = self.window
        for control in self.run_control.controls(msgs, decoded, self.counter, newest=window.newest):
            why = control_fits(control, self.planned, window.newest, window.slack_ticks, window.horizon())
            if why is not None:
                self.counter.reject("control", why)
                continue
            self.rt.end(control.text)
            for _ in range(3):
                self.put_control(encode(control))

    def watch_end(self, now: float) -> None:
        """The standard wire's end of the run: a POWEROFF heartbeat and then silence (RunControl's grace)."""
        self._end_of_run((), ())

    def _collect(self, status: str) -> None:
        """Tell every service the plant's word, then wait (at most :data:`COLLECT_S`) for the stages' statistics."""
        self.rt.log(f"the plant reports: {status}")
        for _ in range(3):
            self.put_events(status.encode())
            time.sleep(0.05)
        deadline = time.monotonic() + COLLECT_S
        while time.monotonic() < deadline:
            with self._lock:
                if set(STAGES) <= set(self.heard):
                    break
            time.sleep(0.05)

    def finish(self, end: Outcome) -> int:
        """``bridge.json``; the exit code: 0 if the plant completed the run, 4 if it failed or was cut short."""
        status = None if end.failure is not None else end.status
        if status is not None:
            self._collect(status)
        with self._lock:
            stages = dict(self.heard)
        gcs = self.gcs
        out = self.rt.spec.out
        if self.tlog is not None:
            self.tlog.close()
        if out is not None:
            service.write_json(out / "bridge.json", {
                "service": "bridge", "relayed": self.relayed, "status": status,
                "rejected": {"mavlink": self.counter.counts(), **({"gcs": gcs.counter.counts(),
                                                                    "gcs_down": gcs.down_counter.counts()}
                                                                   if gcs is not None else {})},
                **({"gcs_heard": {}, "gcs_relayed": {"up": 0, "down": 0}} if gcs is None else gcs.record()),
                "tlog": None if self.tlog is None else self.tlog.record(),
                "stages_heard": sorted(stages), "stages": stages, "host": self.rt.host_record()})
        if status is None:
            if end.failure is None:
                self.rt.log("stopped before the run ended")
            return EXIT_RUNTIME
        return EXIT_RUNTIME if status == RUN_FAILED else EXIT_OK
