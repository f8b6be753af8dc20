"""The live view in the browser (docs/view.md): Rerun's bundled web viewer, served locally, fed off the loop.

:class:`View` is one Rerun recording (``rerun-sdk``) streamed to a Rerun relay (gRPC) in this process
and to ``flight.rrd``; Rerun's own web viewer, served from the SDK's packaged files over HTTP on
``--view PORT`` (no internet), connects to the relay. The entities (:data:`ENTITIES`) live under
``world`` (z up); ``world/ned`` is the run's NED frame (docs/conventions.md) seen from it, as in
``flight.mcap`` (:mod:`quadcascade.flightlog`). Every row carries the run's tick (timeline ``tick``)
and simulation time (``sim_time``).

Where the data come from (never from inside the 2 ms loop of the plant and the attitude stage):

* ``quadcascade sim --view``: :class:`SimFeed`, called by the in-process runner after each tick
  (:func:`quadcascade.cosim.run`'s ``observe``); it keeps every :attr:`View.every`-th tick
  (:data:`POSE_HZ` of simulation time) and each new prediction. It only reads what the handlers
  computed (the attitude stage's resampled reference is read from its resampler's cache, the window
  the step just used), so a run with the view flies the same trajectory as one without.
* ``quadcascade run --view`` and compose's ``view`` profile: ``quadcascade view`` (:func:`main`), a
  process of its own beside the four services: the vehicle's pose and the set point from the
  bridge's ground-station stream (MAVLink LOCAL_POSITION_NED, ATTITUDE_QUATERNION and
  POSITION_TARGET_LOCAL_NED at 20 Hz of the wall clock, docs/gcs.md), the position stage's
  predictions (each one) and every service's events from Zenoh as its read-only ``observer``
  identity. The motor speeds and the control latency are not on any wire off the loop (the commands
  go from the attitude stage to the plant only, the latency is timed at the plant): they come when
  the run is recorded, from the records the recorder merged (``plant.npz``, the hop records, the
  same sources as ``flight.mcap``), with the verdict.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import sys
import threading
import time
import urllib.parse
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from foundation.config import Config
from foundation.errors import UsageError
from foundation.state import P, Q

VIEW_PORT = 9090  #: the web viewer's default HTTP port (``--view`` without a value)
RRD = "flight.rrd"  #: the view's recording in the results folder
POSE_HZ = 25.0  #: the pose, set point, motor speeds and attitude reference are kept at this rate (sim time)
TRAIL_S = 20.0  #: seconds of past positions in the trail
SILENT_S = 10.0  #: ``quadcascade view`` says once when no ground-station datagram came for this long
APP = "quadcascade"
#: entity paths and what they show (docs/view.md)
ENTITIES = {
    "world/ned/vehicle": "the vehicle's pose (Transform3D) with its model (body: Boxes3D, Arrows3D)",
    "world/ned/trail": "its past positions (LineStrips3D)",
    "world/ned/setpoint": "the scenario's set point (Points3D)",
    "world/ned/prediction": "the position stage's predicted trajectory, replaced each sample (LineStrips3D)",
    "world/ned/attitude_reference": "the attitude stage's resampled reference over its horizon (sim only)",
    "motors/omega_i": "motor speeds, rad/s (Scalars), with motors/limit_max and motors/limit_min",
    "latency/control_us": "control latency, us (Scalars; run, realtime)",
    "events": "every service's events (TextLog)",
    "verdict": "the run's verdict (TextLog, at the end)",
}
VEHICLE = (255, 140, 0)  #: orange
TRAIL = (255, 0, 255)  #: magenta
PREDICTION = (0, 200, 255)  #: cyan
SETPOINT = (0, 230, 0)  #: green
ATT_REF = (255, 230, 0)  #: yellow
MOTORS = ((70, 70, 200), (110, 60, 170), (60, 110, 190), (140, 100, 210))  #: blues and violets
LIMIT = (200, 0, 0)


class ViewError(UsageError):
    """The view cannot start (its port is taken, Rerun is missing): one line, exit code 2."""


def require() -> Any:
    """The ``rerun`` module, or a one-line :class:`ViewError` where it is not installed (the image)."""
    try:
        import rerun
    except ImportError:
        raise ViewError("the live view needs rerun-sdk: pip install 'quadcascade[view]' (docs/view.md)") from None
    return rerun


def view_port(text: str) -> int:
    """``--view PORT``: a TCP port 1..65535."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid port {text!r}: a whole number 1..65535") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port {port} is out of range 1..65535")
    return port


def add_view_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--view", nargs="?", const=VIEW_PORT, default=None, type=view_port, metavar="PORT",
                   help=f"a live view in the browser (Rerun's web viewer, served locally on PORT, default "
                        f"{VIEW_PORT}; docs/view.md)")


def relay_uri(host: str, grpc_port: int) -> str:
    return f"rerun+http://{host}:{grpc_port}/relay"


def view_url(host: str, web_port: int, grpc_port: int) -> str:
    """The page to open: the web viewer, told to connect to the relay."""
    return f"http://{host}:{web_port}/?url={urllib.parse.quote(relay_uri(host, grpc_port), safe='')}"


def check_ports(web_port: int, bind: str = "127.0.0.1") -> int:
    """Before a run starts: Rerun is there and ``web_port`` is free (else one line); a free port for the relay."""
    require()
    if not _port_free(bind, web_port):
        raise ViewError(f"port {web_port} on {bind} is in use: give --view another PORT")
    grpc = free_port()
    while grpc == web_port:
        grpc = free_port()
    return grpc


def free_port() -> int:
    """A free loopback TCP port, below the kernel's ephemeral range (:func:`quadcascade.launch.free_ports`: a
    socket bound to port 0 meanwhile cannot take it)."""
    from quadcascade.launch import free_ports

    return free_ports(socket.SOCK_STREAM, 1)[0]


def _port_free(bind: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((bind, port))
        except OSError:
            return False
    return True


class View:
    """One live view: a Rerun recording, its relay, the web viewer and ``flight.rrd``.

    ``web_port`` None: no server, the recording goes to ``rrd`` only. ``bind``: the address both
    servers listen on; ``host``: the one the browser reaches them at (compose: 0.0.0.0 inside, the
    published 127.0.0.1 outside).
    """

    def __init__(self, cfg: Config, *, web_port: int | None = VIEW_PORT, rrd: Path | None = None,
                 bind: str = "127.0.0.1", host: str | None = None, grpc_port: int | None = None) -> None:
        rr = require()
        self.rr = rr
        self.cfg = cfg
        self.dt = cfg.sim.dt
        self.every = max(1, round(1.0 / (POSE_HZ * self.dt)))  #: ticks between two kept samples
        self.omega_max = cfg.airframe.omega_max
        self._lock = threading.Lock()
        self._trail: deque[np.ndarray] = deque(maxlen=max(2, round(TRAIL_S * POSE_HZ)))
        self.counts: dict[str, int] = {}
        self.url: str | None = None
        self.rec = rr.RecordingStream(APP, recording_id=f"{APP}-{os.getpid()}-{time.time_ns()}")
        sinks: list[Any] = []
        if web_port is not None:
            if not _port_free(bind, web_port):
                raise ViewError(f"port {web_port} on {bind} is in use: give --view another PORT")
            grpc = grpc_port if grpc_port is not None else free_port()
            if grpc == web_port or not _port_free(bind, grpc):
                raise ViewError(f"port {grpc} on {bind} (the view's relay) is in use")
            sinks.append(rr.RelayServerSink(bind_ip=bind, port=grpc))
        if rrd is not None:
            rrd.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(rrd)))
        self.rrd = rrd
        self.rec.set_sinks(*sinks, default_blueprint=self._blueprint())
        if web_port is not None:
            self.url = view_url(host or bind, web_port, grpc)
            rr.serve_web_viewer(bind_ip=bind, web_port=web_port, open_browser=False,
                                connect_to=relay_uri(host or bind, grpc))
        self._static()

    def _blueprint(self) -> Any:
        rrb = self.rr.blueprint
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="world", name="flight"),
                rrb.Vertical(rrb.TimeSeriesView(origin="motors", name="motor speeds (rad/s) and limits"),
                             rrb.TimeSeriesView(origin="latency", name="control latency (us)"),
                             rrb.TextLogView(origin="/", name="events and verdict")),
                column_shares=[3, 2]),
            rrb.TimePanel(state="collapsed"), collapse_panels=True)

    def _static(self) -> None:
        rr, rec = self.rr, self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        # NED seen from the z-up world: x_w = y_n, y_w = x_n, z_w = -z_n (flightlog's world -> ned)
        rec.log("world/ned", rr.Transform3D(quaternion=rr.Quaternion(xyzw=[math.sqrt(0.5), math.sqrt(0.5), 0, 0])),
                static=True)
        arm = 0.25
        rec.log("world/ned/vehicle/body", rr.Boxes3D(
            centers=[[0, 0, 0], [0, 0, 0], [0, 0, 0]],
            half_sizes=[[arm, 0.025, 0.02], [0.025, arm, 0.02], [0.07, 0.07, 0.04]],
            rotation_axis_angles=[rr.RotationAxisAngle(axis=[0, 0, 1], degrees=45)] * 2
            + [rr.RotationAxisAngle(axis=[0, 0, 1], degrees=0)],
            colors=[VEHICLE] * 3, fill_mode="solid"), static=True)
        rec.log("world/ned/vehicle/axes", rr.Arrows3D(vectors=[[0.4, 0, 0], [0, 0, -0.3]], colors=[VEHICLE, VEHICLE],
                                                      radii=0.015), static=True)
        for i, c in enumerate(MOTORS):
            rec.log(f"motors/omega_{i}", rr.SeriesLines(colors=[c], names=[f"omega {i}"], widths=1.5), static=True)
        for name in ("limit_max", "limit_min"):
            rec.log(f"motors/{name}", rr.SeriesLines(colors=[LIMIT], names=[name.replace("_", " ")], widths=1.0),
                    static=True)
        rec.log("latency/control_us", rr.SeriesLines(colors=[(90, 90, 90)], names=["control latency"]), static=True)

    def _at(self, tick: int) -> None:
        self.rec.set_time("tick", sequence=int(tick))
        self.rec.set_time("sim_time", duration=int(tick) * self.dt)

    def _count(self, what: str, n: int = 1) -> None:
        self.counts[what] = self.counts.get(what, 0) + n

    # -- what a feed sends ---------------------------------------------------------------------
    def pose(self, tick: int, p: np.ndarray, q: np.ndarray) -> None:
        """The vehicle at ``tick``: position (NED) and attitude quaternion (w x y z, body FRD -> NED)."""
        rr = self.rr
        p = np.asarray(p, dtype=float)
        with self._lock:
            self._at(tick)
            self.rec.log("world/ned/vehicle", rr.Transform3D(
                translation=p, quaternion=rr.Quaternion(xyzw=[q[1], q[2], q[3], q[0]])))
            self._trail.append(p)
            if len(self._trail) > 1:
                self.rec.log("world/ned/trail", rr.LineStrips3D([np.array(self._trail)], colors=[TRAIL], radii=0.02))
            self._count("pose")

    def setpoint(self, tick: int, p: np.ndarray) -> None:
        with self._lock:
            self._at(tick)
            self.rec.log("world/ned/setpoint", self.rr.Points3D([np.asarray(p, dtype=float)], colors=[SETPOINT],
                                                                radii=0.06))
            self._count("setpoint")

    def prediction(self, tick: int, positions: np.ndarray) -> None:
        """The position stage's prediction computed from the state at ``tick``: (N+1, 3) positions, NED."""
        with self._lock:
            self._at(tick)
            self.rec.log("world/ned/prediction", self.rr.LineStrips3D([np.asarray(positions, dtype=float)],
                                                                      colors=[PREDICTION], radii=0.025))
            self._count("prediction")

    def attitude_reference(self, tick: int, positions: np.ndarray) -> None:
        """The attitude stage's resampled reference over its horizon: (N_a+1, 3) positions, NED."""
        with self._lock:
            self._at(tick)
            self.rec.log("world/ned/attitude_reference", self.rr.LineStrips3D(
                [np.asarray(positions, dtype=float)], colors=[ATT_REF], radii=0.03))
            self._count("attitude_reference")

    def motors(self, tick: int, omega: np.ndarray) -> None:
        rr = self.rr
        with self._lock:
            self._at(tick)
            for i, w in enumerate(np.asarray(omega, dtype=float)):
                self.rec.log(f"motors/omega_{i}", rr.Scalars(float(w)))
            self.rec.log("motors/limit_max", rr.Scalars(self.omega_max))
            self.rec.log("motors/limit_min", rr.Scalars(0.0))
            self._count("motors")

    def latency(self, tick: int, control_us: float) -> None:
        with self._lock:
            self._at(tick)
            self.rec.log("latency/control_us", self.rr.Scalars(float(control_us)))
            self._count("latency")

    def event(self, tick: int, text: str, error: bool = False) -> None:
        with self._lock:
            self._at(tick)
            self.rec.log("events", self.rr.TextLog(text, level="ERROR" if error else "INFO"))
            self._count("events")

    def verdict(self, tick: int, verdict: dict[str, Any]) -> None:
        """The run's verdict (``metrics.json``'s ``verdict``) at its last tick."""
        ok = bool(verdict.get("ok"))
        kinds = [str(r.get("kind")) for r in verdict.get("reasons", []) if isinstance(r, dict)]
        detail = "; ".join(str(r.get("detail", "")) for r in verdict.get("reasons", []) if isinstance(r, dict))
        text = "verdict ok" if ok else f"verdict NOT ok: {', '.join(kinds)}" + (f" ({detail})" if detail else "")
        with self._lock:
            self._at(tick)
            self.rec.log("verdict", self.rr.TextLog(text, level="INFO" if ok else "ERROR"))
            self._count("verdict")

    def records(self, folder: Path, m: dict[str, Any]) -> None:
        """After a distributed run is recorded: motor speeds and control latency from the records the
        recorder merged (the sources of ``flight.mcap``), every :attr:`every`-th tick; then the verdict."""
        from quadcascade import flightlog

        last = 0
        try:
            with np.load(folder / "plant.npz", allow_pickle=False) as z:
                omega, ticks = np.asarray(z["omega"]), np.asarray(z["ticks"])
        except (OSError, KeyError, ValueError):
            omega, ticks = np.empty((0, 4)), np.empty(0, dtype=np.int64)
        for i in range(0, len(omega), self.every):
            self.motors(int(ticks[i]), omega[i])
        last = int(ticks[-1]) if len(ticks) else 0
        next_tick = 0
        for row in flightlog.latencies(folder):
            k = int(row["tick"])
            if "control_us" in row and k >= next_tick:
                self.latency(k, row["control_us"])
                next_tick = k + self.every
        if isinstance(m.get("verdict"), dict):
            self.verdict(last, m["verdict"])

    def close(self) -> None:
        self.rec.flush(timeout_sec=10.0)


class SimFeed:
    """The in-process runner's observer (``cosim.run(observe=...)``): every :attr:`View.every`-th tick
    the pose, set point, motor speeds and the attitude stage's resampled reference; each prediction."""

    def __init__(self, view: View, setpoint: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]) -> None:
        self.view, self.setpoint = view, setpoint
        self.every = view.every

    def __call__(self, tick: int, x: np.ndarray, ref: Any, omega: np.ndarray | None, attitude: Any) -> None:
        v = self.view
        if ref is not None:
            v.prediction(ref.tick, np.asarray(ref.X)[:, P])
        if tick % self.every:
            return
        v.pose(tick, x[P], x[Q])
        p_ref, _ = self.setpoint(np.array([tick * v.dt]))
        v.setpoint(tick, np.asarray(p_ref).reshape(-1, 3)[0])
        if omega is not None:
            v.motors(tick, omega)
        ctrl = getattr(attitude, "ctrl", None)
        if ctrl is not None and ctrl.ref_tick is not None:  # the window the step at ``tick`` used (cached)
            j0, rem = divmod(tick - ctrl.ref_tick, v.cfg.ticks_a)
            if not rem and j0 >= 0:
                xs, _ = ctrl.resampler.window(j0, v.cfg.attitude.N + 1)
                v.attitude_reference(tick, xs[:, P])

    def finish(self, tick: int, m: dict[str, Any]) -> None:
        for e in m.get("events", []) or []:
            self.view.event(tick, str(e))
        self.view.verdict(tick, m["verdict"])


# --------------------------------------------------------------------------------------------
# quadcascade view: the distributed run's view, a process of its own


class RunFeed:
    """``quadcascade view``: the ground-station stream (UDP) and Zenoh as the read-only observer."""

    def __init__(self, view: View, gcs_listen: str, dt_us: int) -> None:
        from pymavlink import mavutil

        self.view, self.dt_us, self.gcs_listen = view, dt_us, gcs_listen
        self.conn = mavutil.mavlink_connection(gcs_listen, source_system=255, source_component=190)
        self.ended = threading.Event()  #: the bridge said the run is over (``control``)
        self._stop = threading.Event()
        self._pos: tuple[int, np.ndarray] | None = None
        self._q: tuple[int, np.ndarray] | None = None
        self.last_tick = -1  #: the newest pose's tick (events without a tick of their own are shown there)
        self.ref_tick = -1  #: the newest prediction's tick
        self._last_event: dict[str, str] = {}  #: per service (the bridge says the run's end three times)
        self._thread = threading.Thread(target=self._gcs, name="view-gcs", daemon=True)

    def tick(self, time_boot_ms: int) -> int:
        return round(time_boot_ms * 1000 / self.dt_us)

    def _gcs(self) -> None:
        quiet_until = time.monotonic() + SILENT_S
        while not self._stop.is_set():
            m = self.conn.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "POSITION_TARGET_LOCAL_NED"],
                                     blocking=True, timeout=0.2)
            if m is None:
                if self.last_tick < 0 and time.monotonic() > quiet_until:
                    print(f"[view] no ground-station stream at {self.gcs_listen} for {SILENT_S:g} s: point the "
                          "bridge's --gcs here (compose: GCS=udpout:view:14550); poses and set points need it",
                          file=sys.stderr, flush=True)
                    quiet_until = math.inf
                continue
            k = self.tick(m.time_boot_ms)
            typ = m.get_type()
            if typ == "LOCAL_POSITION_NED":
                self._pos = (k, np.array([m.x, m.y, m.z]))
            elif typ == "ATTITUDE_QUATERNION":
                self._q = (k, np.array([m.q1, m.q2, m.q3, m.q4]))
            else:
                self.view.setpoint(k, np.array([m.x, m.y, m.z]))
            if self._pos is not None and self._q is not None and self._pos[0] == self._q[0]:
                if k > self.last_tick:  # each tick once (the plant says tick 0 until the first command)
                    self.view.pose(k, self._pos[1], self._q[1])
                    self.last_tick = k
                self._pos = None

    def start(self) -> None:
        self._thread.start()

    def on_reference(self, sample: Any) -> None:  # a Zenoh thread
        from bridge.messages import try_decode
        from foundation.state import Prediction

        ref = try_decode(sample.payload.to_bytes(), None, Prediction)
        if ref is not None and ref.tick > self.ref_tick:  # each sample once (a re-sent one is not shown again)
            self.ref_tick = ref.tick
            self.view.prediction(ref.tick, np.asarray(ref.X)[:, P])

    def on_event(self, sample: Any) -> None:  # a Zenoh thread
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        text = sample.payload.to_bytes().decode(errors="replace")
        if self._last_event.get(who) == text:
            return
        self._last_event[who] = text
        from quadcascade.flightlog import event_tick

        k = event_tick(text, self.view.dt, max(self.last_tick, 0))
        self.view.event(k, f"[{who}] {text}", error="failsafe" in text or "error" in text)

    def on_control(self, sample: Any) -> None:  # a Zenoh thread
        self.ended.set()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()


def build_parser() -> argparse.ArgumentParser:
    from bridge.session import add_zenoh_args
    from foundation import runargs
    from quadcascade.cli import OneLineParser

    p = OneLineParser(prog="quadcascade view", description="The live view of a distributed run "
                                "(docs/view.md): Rerun's web viewer fed by the bridge's ground-station stream "
                                "and Zenoh (read-only observer).")
    p.add_argument("--port", type=view_port, default=int(os.environ.get("VIEW_PORT") or VIEW_PORT),
                   help=f"the web viewer's HTTP port (default {VIEW_PORT}, env VIEW_PORT)")
    p.add_argument("--grpc-port", type=view_port, default=None,
                   help="the relay's port the web viewer connects to (default: a free one; env VIEW_GRPC_PORT)")
    p.add_argument("--bind", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--host", default=None, help="address the browser reaches the servers at (default: --bind)")
    p.add_argument("--gcs-listen", default="udpin:127.0.0.1:14550", metavar="ENDPOINT",
                   help="where the bridge's ground-station stream arrives (the bridge's --gcs)")
    p.add_argument("--wait-record", type=float, default=60.0, metavar="S",
                   help="after the run ends, wait at most S s for metrics.json (then the records and verdict)")
    add_zenoh_args(p)
    runargs.add_run_args(p, service=True, plant=False)
    p.add_argument("--insecure", action="store_true", help="Zenoh without credentials (debugging only)")
    return p


def main(argv: list[str] | None = None) -> int:
    from bridge import keys as keys_mod
    from bridge.session import open_retrying, zenoh_default
    from foundation import runargs, service

    ns = build_parser().parse_args(argv)
    if ns.grpc_port is None and os.environ.get("VIEW_GRPC_PORT"):
        ns.grpc_port = view_port(os.environ["VIEW_GRPC_PORT"])
    zenoh_default(ns, "connect")
    ns.mode = ns.mode or "client"
    spec = runargs.run_spec(ns)
    folder = spec.out
    view = View(spec.config, web_port=ns.port, rrd=folder / RRD if folder is not None else None, bind=ns.bind,
                host=ns.host, grpc_port=ns.grpc_port)
    print(f"[view] live view: {view.url}", file=sys.stderr, flush=True)
    feed = RunFeed(view, ns.gcs_listen, spec.config.sim.dt_us)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    _await_credentials(ns, spec.peer_timeout)
    session = open_retrying(ns, spec.peer_timeout)
    keys = keys_mod.keys(ns.vehicle)
    subs = [session.declare_subscriber(keys.reference, feed.on_reference),
            session.declare_subscriber(keys.events_all, feed.on_event),
            session.declare_subscriber(keys.control, feed.on_control)]
    feed.start()
    service.ready()  # the launcher starts the plant once the view listens (as it waits for the stages)
    metrics = folder / "metrics.json" if folder is not None else None
    started = time.time()
    deadline: float | None = None
    try:
        while not stop.is_set():  # until the run is recorded (or SIGINT / SIGTERM)
            if feed.ended.is_set() and deadline is None:
                deadline = time.monotonic() + ns.wait_record
            if metrics is not None and _fresh(metrics, started):
                break
            if deadline is not None and time.monotonic() > deadline:
                break
            stop.wait(0.2)
        m = _read(metrics) if metrics is not None and _fresh(metrics, started) else {}
        if m and folder is not None:
            view.records(folder, m)
            print(f"[view] verdict {'ok' if m['verdict'].get('ok') else 'NOT ok'} shown; {view.counts}",
                  file=sys.stderr, flush=True)
        if ns.linger:
            stop.wait(ns.linger)
    finally:
        for s in subs:
            s.undeclare()
        session.close()
        feed.stop()
        view.close()
    return 0


def _await_credentials(ns: argparse.Namespace, timeout: float) -> None:
    """Wait until the observer's Zenoh config is there, and its secrets set complete if it is in one
    (compose starts the view beside the bridge, which makes the set on its first start): the view's
    servers are up meanwhile, before the flight starts."""
    from quadcascade.secrets import SecretsSet

    path = Path(ns.zenoh_config) if getattr(ns, "zenoh_config", None) else None
    if path is None:
        return
    in_set = SecretsSet(path.parent.parent)

    def there() -> bool:
        return path.exists() and (in_set.complete() or not (in_set.root / "tls").is_dir())  # a set: complete

    if there():
        return
    print(f"[view] waiting for {path} (the bridge makes the credentials)", file=sys.stderr, flush=True)
    deadline = time.monotonic() + timeout
    while not there():
        if time.monotonic() > deadline:
            raise ViewError(f"{path} did not appear within {timeout:g} s: is the bridge running, with the same "
                            "secrets?")
        time.sleep(0.2)


def _fresh(path: Path, since: float) -> bool:
    """``metrics.json`` is there, written after ``since`` (not a previous run's), and complete."""
    try:
        return path.stat().st_mtime >= since and bool(_read(path))
    except OSError:
        return False


def _read(path: Path | None) -> dict[str, Any]:
    import json

    if path is None:
        return {}
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) and isinstance(data.get("verdict"), dict) else {}


def rrd_rows(path: Path) -> dict[str, list[tuple[int, float]]]:
    """Entity path -> ``(tick, sim_time s)`` of its rows in a recording (``flight.rrd``), read with Rerun's
    own reader (static rows, which have neither, as ``(-1, nan)``), in tick order."""
    from rerun.chunk import RrdReader

    out: dict[str, list[tuple[int, float]]] = {}
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        rows = out.setdefault(chunk.entity_path, [])
        names = batch.schema.names
        if "tick" in names:
            ticks = [int(k) for k in batch.column("tick").to_pylist()]
            ns = batch.column("sim_time").cast("int64").to_pylist() if "sim_time" in names else [None] * len(ticks)
            rows += [(k, math.nan if t is None else t / 1e9) for k, t in zip(ticks, ns, strict=True)]
        else:
            rows += [(-1, math.nan)] * chunk.num_rows
    return {k: sorted(v) for k, v in sorted(out.items())}


def rrd_ticks(path: Path) -> dict[str, list[int]]:
    """Entity path -> the ticks of its rows (static rows as -1), in order: :func:`rrd_rows` without the times."""
    return {e: [k for k, _ in rows] for e, rows in rrd_rows(path).items()}


def rrd_texts(path: Path, entity: str) -> list[str]:
    """The TextLog texts of ``entity`` (e.g. ``/verdict``) in a recording."""
    from rerun.chunk import RrdReader

    texts: list[str] = []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        if "TextLog:text" in batch.schema.names:
            for row in batch.column("TextLog:text").to_pylist():
                texts += [str(t) for t in (row if isinstance(row, list) else [row])]
    return texts


def rrd_summary(path: Path) -> list[str]:
    """``quadcascade log flight.rrd``: entities, rows, the span and each entity's rate (rows per second of
    simulation time)."""
    try:
        rows = rrd_rows(path)
    except (OSError, ValueError, RuntimeError) as exc:
        raise ValueError(str(exc)) from None
    timed = {e: [t for k, t in rs if k >= 0] for e, rs in rows.items()}
    span = [t for ts in timed.values() for t in ts if not math.isnan(t)]
    if not span:
        raise ValueError("no rows on the sim_time timeline (not a quadcascade view recording?)")
    lines = [f"{path}: Rerun recording, {sum(len(v) for v in rows.values())} rows of {len(rows)} entities, "
             f"sim time {min(span):.3f} .. {max(span):.3f} s"]
    lines.append(f"  {'entity':<32} {'rows':>7} {'static':>7} {'rate Hz':>8}")
    for e, rs in rows.items():
        t = timed[e]
        rate = f"{(len(t) - 1) / (t[-1] - t[0]):8.2f}" if len(t) > 1 and t[-1] > t[0] else f"{'-':>8}"
        lines.append(f"  {e:<32} {len(t):>7} {len(rs) - len(t):>7} {rate}")
    return lines
