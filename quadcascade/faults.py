"""The fault-injection harness of ``quadcascade run --inject FAULT[@T]`` (docs/verdicts.md).

A fault happens at simulation time ``T`` (s), as a flight-computer bench would inject it:
the harness follows the run's clock on the vehicle's Zenoh state key (as a ground station
would), in lockstep and realtime alike, and acts when the state of ``T`` has been relayed.

=============================  ==============================================================
fault                          what happens
=============================  ==============================================================
``kill:STAGE@T``               SIGKILL the service (``attitude``, ``position``, ``plant``, ``bridge``)
``stop:STAGE:SECONDS@T``       SIGSTOP it, SIGCONT ``SECONDS`` later
``restart:STAGE@T``            start it again (after a kill; or kill it and start it again)
``loss:P``                     every receiver drops each input with probability P (seeded)
``delay:MS``                   every receiver delays every input by MS ms
``forge:actuator-future@T``    well-formed HIL_ACTUATOR_CONTROLS + exact copy stamped far in
                               the future, to the plant's port
``forge:state-future@T``       a far-future state to the attitude stage's port and on Zenoh
``forge:reference-future@T``   a far-future reference on Zenoh
``forge:control-complete@T``   "run complete" to the attitude stage and the bridge (a forged
                               run-control message and the old STATUSTEXT), and on Zenoh
``forge:actuator@T``           in-window HIL_ACTUATOR_CONTROLS + exact copy (the tick being
                               flown and the next two), unsigned, to the plant's port
``forge:actuator-badkey@T``    the same, signed with a random key (and a timestamp an hour
                               ahead, which must not lock the genuine stream out)
``forge:actuator-replay@T``    genuine signed command datagrams captured 0.2 s earlier on the
                               way to the plant (a tap in the harness), re-sent
``forge:actuator-sysid@T``     the in-window command signed with the run's key from system 99
``forge:reference@T``          an in-window reference, from an unauthenticated Zenoh session
                               and as the attitude stage (which may not put references)
``forge:state@T``              an in-window state, unauthenticated and as the position stage
``forge:metrics@T``            forged statistics (events ``FORGED``) of both stages,
                               unauthenticated and as the read-only observer
=============================  ==============================================================

The ``-future`` and ``control-complete`` forgeries test the acceptance windows behind the
authentication: with security on, they are signed with the run's key (on a link id of their
own) and put as the "insider" identity that may put what the services put (a compromised
service). The others test the authentication itself; for the Zenoh ones, the harness records
whether the unauthenticated session was refused and how many forged puts its read-only
observer saw delivered (none, when the ACL denies them).

What was injected, and at which tick, goes to ``faults.json`` in the results folder.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from foundation.errors import UsageError

STAGES = ("bridge", "position", "attitude", "plant")
PROCESS_FAULTS = ("kill", "stop", "restart")
WIRE_FAULTS = ("loss", "delay")
#: forgeries that pass the authentication (the run's key, the insider identity) to test the windows behind it
INSIDER_FORGERIES = ("actuator-future", "state-future", "reference-future", "control-complete")
#: forgeries the authentication itself must stop
AUTH_FORGERIES = ("actuator", "actuator-badkey", "actuator-replay", "actuator-sysid", "reference", "state",
                  "metrics")
FORGERIES = INSIDER_FORGERIES + AUTH_FORGERIES
FORGER_LINK_ID = 200  #: the link id the harness signs with (its own stream: it never disturbs a genuine one)
REPLAY_AGE_S = 0.2  #: forge:actuator-replay re-sends datagrams captured this long before
FUTURE_TICKS = 10_000_000  #: how far ahead a forged "future" stamp is (1e4 s at dt = 1 ms)
COPIES = 3  #: each forgery is sent this many times, 10 ms apart


class FaultError(UsageError):
    """A ``--inject`` value is malformed (one line, exit 2)."""


@dataclass(frozen=True)
class Fault:
    kind: str  #: kill, stop, restart, loss, delay, forge
    target: str = ""  #: the stage (process faults) or the forgery
    value: float = 0.0  #: stop: seconds; loss: probability; delay: ms
    at: float = 0.0  #: simulation time, s

    def __str__(self) -> str:
        if self.kind in WIRE_FAULTS:
            return f"{self.kind}:{self.value:g}"
        arg = f":{self.value:g}" if self.kind == "stop" else ""
        return f"{self.kind}:{self.target}{arg}@{self.at:g}"


def parse(text: str) -> Fault:
    """``kill:attitude@2``, ``stop:position:1.5@2``, ``restart:position@4``, ``loss:0.1``,
    ``delay:5``, ``forge:actuator-future@1``; a one-line :class:`FaultError` otherwise."""
    usage = ("use kill:STAGE@T, stop:STAGE:SECONDS@T, restart:STAGE@T, loss:P, delay:MS or forge:WHAT@T "
             f"(STAGE one of {', '.join(STAGES)}; WHAT one of {', '.join(FORGERIES)})")
    body, _, at_s = text.partition("@")
    parts = body.split(":")
    kind = parts[0]

    def number(s: str, what: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise FaultError(f"--inject {text!r}: {what} {s!r} is not a number; {usage}") from None
        if not (v >= 0 and v != float("inf")):
            raise FaultError(f"--inject {text!r}: {what} {s!r} must be a finite number >= 0")
        return v

    if kind in WIRE_FAULTS:
        if len(parts) != 2 or at_s:
            raise FaultError(f"--inject {text!r}: {kind} applies to the whole run and takes one value, "
                             f"e.g. {kind}:{'0.1' if kind == 'loss' else '5'}")
        v = number(parts[1], "loss probability" if kind == "loss" else "delay (ms)")
        if kind == "loss" and v >= 1:
            raise FaultError(f"--inject {text!r}: a loss probability must be below 1")
        return Fault(kind, value=v)
    if not at_s:
        raise FaultError(f"--inject {text!r} needs a time: {text}@T (simulation seconds); {usage}")
    at = number(at_s, "time")
    if kind in PROCESS_FAULTS:
        want = 3 if kind == "stop" else 2
        if len(parts) != want or parts[1] not in STAGES:
            raise FaultError(f"--inject {text!r}: {usage}")
        return Fault(kind, parts[1], number(parts[2], "stop duration (s)") if kind == "stop" else 0.0, at)
    if kind == "forge":
        if len(parts) != 2 or parts[1] not in FORGERIES:
            raise FaultError(f"--inject {text!r}: unknown forgery; {usage}")
        return Fault(kind, parts[1], at=at)
    raise FaultError(f"--inject {text!r}: unknown fault {kind!r}; {usage}")


def wire_settings(faults: Sequence[Fault]) -> tuple[float, float]:
    """(loss probability, delay ms) of the wire faults (0 where none is given)."""
    loss = max((f.value for f in faults if f.kind == "loss"), default=0.0)
    delay = max((f.value for f in faults if f.kind == "delay"), default=0.0)
    return loss, delay


class Tap:
    """A man in the middle of the attitude stage's commands: forwards every datagram from its port
    to the plant's and keeps the last few seconds of them (``forge:actuator-replay``)."""

    def __init__(self, port: int, plant_port: int, keep: int = 20_000) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", port))
        self._sock.settimeout(0.1)
        self._plant = ("127.0.0.1", plant_port)
        self._out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.captured: deque[tuple[float, bytes]] = deque(maxlen=keep)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fault-tap", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                self._out.sendto(data, self._plant)
            except OSError:
                pass
            with self._lock:
                self.captured.append((time.monotonic(), data))

    def older_than(self, age: float, n: int) -> list[bytes]:
        """Up to ``n`` captured datagrams from about ``age`` s ago."""
        cut = time.monotonic() - age
        with self._lock:
            old = [d for t, d in self.captured if t <= cut]
        return old[-n:]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()
        self._out.close()


class Injector:
    """Watches the run's clock on Zenoh and injects the timed faults (a thread of the launcher).

    ``actions`` carries out the process faults (the launcher's ``kill`` / ``stop_for`` /
    ``restart``); ``ports`` are the services' UDP ports, ``zenoh`` the router's endpoint,
    ``secrets`` the run's credentials (None: an insecure run), ``tap`` the replay tap.
    """

    def __init__(self, faults: Sequence[Fault], *, zenoh: str, ports: dict[str, int], dt: float, dt_us: int,
                 omega_max: float, planned: int, out: Path,
                 actions: dict[str, Callable[[str, float], None]], secrets: Any = None,
                 tap: Tap | None = None, realtime: bool = False, grid: int = 1) -> None:
        self.grid = max(1, grid)  #: forged ticks lie on it (ticks_p: every stage's grid)
        self.pending = sorted((f for f in faults if f.kind not in WIRE_FAULTS), key=lambda f: f.at)
        self.zenoh_endpoint = zenoh
        self.ports = ports
        self.dt, self.dt_us, self.omega_max, self.planned = dt, dt_us, omega_max, planned
        self.out = out
        self.actions = actions
        self.secrets = secrets
        self.tap = tap
        self._seen: deque[bytes] = deque(maxlen=4096)  #: payloads the observer received (forgeries delivered?)
        self.done: list[dict[str, Any]] = []
        self.error: str | None = None
        self._tick = -1
        self._seen_at = 0.0  #: monotonic time of the newest state (realtime: the clock runs on between them)
        self.realtime = realtime
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fault-injector", daemon=True)

    def start(self) -> None:
        if self.pending:
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self._write()

    def _write(self) -> None:
        if self.done or self.error:
            from foundation.service import write_json

            write_json(self.out / "faults.json", {"injected": self.done, "error": self.error,
                                                  "pending": [str(f) for f in self.pending]})

    def now(self) -> int:
        """The run's tick: the newest state's; in realtime, run on by the wall clock since it came (the
        bridge forwards only the position stage's states, so a timed fault must not wait for the next
        sample and land at the moment the position stage starts to solve)."""
        if not self.realtime or self._tick < 0:
            return self._tick
        return self._tick + int((time.monotonic() - self._seen_at) / self.dt)

    def _run(self) -> None:

        from bridge import keys as keys_mod
        from bridge.messages import StateMsg, try_decode

        try:
            session = self._open("observer")
            if session is None:
                return
            keys = keys_mod.keys()

            def on_state(sample: Any) -> None:
                msg = try_decode(sample.payload.to_bytes(), None, StateMsg)
                if msg is not None and msg.tick < self.planned + 1 and msg.tick > self._tick:  # not forgeries
                    self._tick, self._seen_at = msg.tick, time.monotonic()

            def on_any(sample: Any) -> None:
                self._seen.append(sample.payload.to_bytes())

            sub = session.declare_subscriber(keys.state, on_state)
            sub_all = session.declare_subscriber(keys.all, on_any)
            try:
                while self.pending and not self._stop.is_set():
                    f = self.pending[0]
                    if self.now() >= round(f.at / self.dt):
                        self.pending.pop(0)
                        self._inject(f, session, keys)
                    else:
                        time.sleep(0.001)
            finally:
                sub.undeclare()
                sub_all.undeclare()
                session.close()
        except Exception as exc:  # the run goes on; the record says the injection failed
            self.error = f"{type(exc).__name__}: {exc}"

    def _config(self, identity: str | None, tls: str = "own") -> Any:
        """The client config of ``identity`` (None: no credentials at all). ``tls``: ``own`` (its
        certificate), ``none`` (its password and the CA, but no client certificate), ``foreign`` (its
        password, the CA, and a certificate of the same name from another CA)."""
        from bridge.session import build_config, load_config

        base = load_config(self.secrets.zenoh(identity)) if identity and self.secrets is not None else None
        conf = build_config("client", [self.zenoh_endpoint], [], base=base)
        if base is not None and tls != "own":
            path = "transport/link/tls/"
            if tls == "none":
                for k, v in (("enable_mtls", False), ("connect_private_key", None), ("connect_certificate", None)):
                    conf.insert_json5(path + k, json.dumps(v))
            else:
                from quadcascade.secrets import SecretsSet, make_certificates

                assert identity is not None and self.secrets is not None
                other = SecretsSet(self.secrets.root / "foreign-ca")
                if not other.cert(identity).exists():
                    make_certificates(other, [identity])
                conf.insert_json5(path + "connect_private_key", json.dumps(str(other.key(identity))))
                conf.insert_json5(path + "connect_certificate", json.dumps(str(other.cert(identity))))
        return conf

    def _open(self, identity: str | None, retry: bool = True, tls: str = "own") -> Any:
        """A Zenoh session as ``identity``, retrying (the router may not be up yet) if ``retry``."""
        import zenoh as z

        while not self._stop.is_set():
            try:
                return z.open(self._config(identity, tls))
            except z.ZError:
                if not retry:
                    raise
                time.sleep(0.2)
        return None

    def _inject(self, f: Fault, session: Any, keys: Any) -> None:
        tick = self.now()
        record: dict[str, Any] = {"fault": str(f), "tick": tick, "t": tick * self.dt, "wall": time.time()}
        if f.kind in PROCESS_FAULTS:
            self.actions[f.kind](f.target, f.value)
        elif f.target in INSIDER_FORGERIES:
            insider = self._open("insider") if self.secrets is not None else session
            try:
                self._forge(f.target, tick, insider, keys)
            finally:
                if insider is not session and insider is not None:
                    insider.close()
        else:
            record.update(self._forge_unauthenticated(f.target, tick, keys))
        self.done.append(record)
        self._write()

    def _key(self) -> bytes | None:
        from bridge.security import read_key

        return None if self.secrets is None else read_key(self.secrets.mavlink_key)

    def _zenoh_forgery(self, what: str, tick: int, keys: Any) -> list[tuple[str, bytes]]:
        """(key, payload) of an in-window forged reference / state / statistics put."""
        import numpy as np

        from bridge.messages import StateMsg, encode
        from foundation.state import Prediction, hover_state

        x = hover_state()
        x[2] += 2.0  # 2 m off: it would show in the trajectory
        stamp = time.time_ns()
        if what == "reference":
            n = 20
            pred = Prediction(tick, stamp, 0.1, x, np.tile(x, (n + 1, 1)), np.zeros((n, 4)), 1.0)
            return [(keys.reference, encode(pred))]
        if what == "state":
            return [(keys.state, encode(StateMsg(tick + 1, stamp, x)))]
        forged = {"service": "?", "events": ["FORGED"], "solves": 1, "stamp": stamp, "rejected": {}}
        return [(keys.metric(s), json.dumps({**forged, "service": s}).encode()) for s in ("attitude", "position")]

    def _forge_unauthenticated(self, what: str, tick: int, keys: Any) -> dict[str, Any]:
        """The forgeries the authentication must stop; what the harness saw of them."""
        import zenoh as z

        if what.startswith("actuator"):
            return self._forge_actuator(what, tick)
        #: the identity that holds credentials but not the right to put this
        identity = {"reference": "attitude", "state": "position", "metrics": "observer"}[what]
        out: dict[str, Any] = {}
        # over TLS also: the identity's password without a client certificate, and with another CA's
        attempts: list[tuple[str | None, str, str]] = [(None, "own", "unauthenticated")]
        if self.secrets is not None:
            attempts += [(identity, "none", f"as {identity} without certificate"),
                         (identity, "foreign", f"as {identity} with another CA's certificate")]
        attempts.append((identity, "own", f"as {identity}"))
        for who, tls, label in attempts:
            sent: set[bytes] = set()
            try:
                s = self._open(who, retry=False, tls=tls) if (who or self.secrets is not None) else None
                if s is None:  # insecure run: an unauthenticated session is just a session
                    s = z.open(self._config(None))
            except z.ZError as exc:
                out[label] = {"refused": str(exc).splitlines()[0][:160], "sent": 0, "delivered": 0}
                continue
            try:
                n = 0
                # each copy made for the run's tick when it goes out: in the window of that moment (opening the
                # session takes a while; a lockstep run at 3x real time passes a position sample in 0.1 s)
                for _ in range(COPIES):
                    for key, payload in self._zenoh_forgery(what, self.now(), keys):
                        s.put(key, payload)
                        sent.add(payload)
                        n += 1
                    time.sleep(0.01)
                time.sleep(0.3)  # time for a delivered put to reach the observer
            finally:
                s.close()
            out[label] = {"refused": None, "sent": n,
                          "delivered": sum(1 for p in list(self._seen) if p in sent)}
        return {"zenoh": out}

    def _forge_actuator(self, what: str, tick: int) -> dict[str, Any]:
        import numpy as np

        from bridge import mavlink_mapping as mav
        from bridge.mavlink_codec import MavCodec, Signing
        from bridge.messages import ActuatorMsg
        from bridge.security import LINK_IDS

        key = self._key()
        plant = ("127.0.0.1", self.ports["plant"])
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sent = 0
        try:
            if what == "actuator-replay":
                if self.tap is None:
                    return {"error": "no tap: the launcher starts one for forge:actuator-replay"}
                for data in self.tap.older_than(REPLAY_AGE_S, COPIES * 3):
                    udp.sendto(data, plant)
                    sent += 1
                return {"sent": sent}
            if what == "actuator":
                codec = MavCodec(mav.ATTITUDE_CTRL)
            elif what == "actuator-badkey":
                codec = MavCodec(mav.ATTITUDE_CTRL, signing=Signing(os.urandom(32), LINK_IDS["attitude_ctrl"]))
                codec._tx.signing.timestamp += 3600 * 100_000  # an hour ahead: must not poison the stream
            else:  # actuator-sysid: the right key (if any), the wrong vehicle
                codec = MavCodec(mav.ATTITUDE_CTRL.with_system(99),
                                 signing=None if key is None else Signing(key, FORGER_LINK_ID))
            omega = np.full(4, 0.3 * self.omega_max)  # far below hover: it would show in the trajectory
            for _ in range(COPIES):
                now = self._tick
                for k in (now, now + 1, now + 2):
                    msgs = mav.actuator_messages(ActuatorMsg(k, time.time_ns(), 0, omega), self.omega_max, self.dt_us)
                    udp.sendto(codec.pack(*msgs), plant)
                    sent += 1
                time.sleep(0.01)
        finally:
            udp.close()
        return {"sent": sent}

    def _forge(self, what: str, tick: int, session: Any, keys: Any) -> None:
        import numpy as np

        from bridge import mavlink_mapping as mav
        from bridge.mavlink_codec import MavCodec, Signing
        from bridge.messages import CONTROL_COMPLETE, ActuatorMsg, ControlMsg, StateMsg, encode
        from foundation.state import Prediction, hover_state

        # far ahead and on every stage's grid, so that the acceptance window refuses it (and counts
        # it), not the attitude stage's grid check (which drops an off-grid state: the plant never sends one)
        future = (tick + FUTURE_TICKS) // self.grid * self.grid
        key = self._key()
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        codecs: dict[str, MavCodec] = {}
        try:
            def to(service: str, component: mav.Component, msgs: list[Any]) -> None:
                codec = codecs.get(component.name)
                if codec is None:  # signed with the run's key on the harness's own link id
                    codec = codecs[component.name] = MavCodec(
                        component, signing=None if key is None else Signing(key, FORGER_LINK_ID))
                udp.sendto(codec.pack(*msgs), ("127.0.0.1", self.ports[service]))

            for _ in range(COPIES):
                if what == "actuator-future":
                    omega = np.full(4, 0.5 * self.omega_max)
                    to("plant", mav.ATTITUDE_CTRL,
                       mav.actuator_messages(ActuatorMsg(future, 0, 0, omega), self.omega_max, self.dt_us))
                elif what == "state-future":
                    st = StateMsg(future, 0, hover_state())
                    to("attitude", mav.PLANT, mav.state_messages(st, self.dt_us))
                    session.put(keys.state, encode(st))
                elif what == "reference-future":
                    x = hover_state()
                    n = 20
                    pred = Prediction(future, 0, 0.1, x, np.tile(x, (n + 1, 1)), np.zeros((n, 4)), 1.0)
                    session.put(keys.reference, encode(pred))
                elif what == "control-complete":
                    ctl = ControlMsg(self.planned, CONTROL_COMPLETE, self.planned)
                    text = mav.mavlink.MAVLink_statustext_message(
                        mav.mavlink.MAV_SEVERITY_INFO, b"quadcascade: run complete", 0, 0)
                    for service in ("attitude", "bridge"):
                        to(service, mav.PLANT, [*mav.control_messages(ctl), text])
                    session.put(keys.control, encode(ctl))
                time.sleep(0.01)
        finally:
            udp.close()


def load_record(out: Path) -> dict[str, Any]:
    """``faults.json`` of a run (empty if nothing was injected)."""
    try:
        data = json.loads((out / "faults.json").read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def interrupted(record: dict[str, Any]) -> set[str]:
    """The services the harness stopped, killed or restarted in a run (its ``faults.json``): their
    loops' stalls are the harness's, not the host's (:func:`quadcascade.host.figures`)."""
    out: set[str] = set()
    for done in record.get("injected") or ():
        try:
            f = parse(str(done.get("fault", "")))
        except (UsageError, ValueError, AttributeError):
            continue
        if f.kind in PROCESS_FAULTS:
            out.add(f.target)
    return out
