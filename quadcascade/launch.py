"""The launcher: the four services as separate OS processes on loopback, started and stopped cleanly.

``quadcascade run`` uses it; so do the integration tests. Every service gets its own process
group (so a stop reaches its children too), its own log file in the results folder, and free
ports chosen here (several runs can share a machine). The bridge is the Zenoh router
(embedded; no external router) and the recorder: the run is over when it exits.

When a service fails, the launcher stops the others the normal way (so each writes what it
has), records the partial run (``metrics.json`` with ``complete: false`` and its verdict) and
raises a :class:`LaunchError` naming the service that failed first, quoting its own error.
``--inject`` faults (:mod:`quadcascade.faults`) are carried out by an injector thread.

Every way a run stops leaves its record: SIGINT or SIGTERM to the launcher stops the services
the normal way and records the partial run (``metrics.json`` with ``complete: false``, its
verdict and ``interrupted``: the signal's name; :func:`run` then raises
:class:`StopSignalError` with it, ``quadcascade run`` prints it and exits 130 / 143); a
launcher killed with SIGKILL leaves no orphan, since every service watches its parent
(:func:`foundation.service.watch_parent`). The services' pids are in ``<out>/pids.json``
(``launcher``, and ``services``: every pid each service had).

Secure by default (docs/security.md): the launcher makes a fresh secrets set in
``<out>/secrets`` (:mod:`quadcascade.secrets`) and gives every service its key and Zenoh
credentials; ``insecure`` runs without (``--insecure``, debugging only).
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from foundation.errors import RunError
from foundation.runargs import RunSpec
from foundation.service import PARENT_ENV, PDEATHSIG_ENV, READY_FILE_ENV, write_json
from foundation.ticks import ticks_for
from quadcascade import prebuild, secrets
from quadcascade.faults import INSIDER_FORGERIES, Fault, Injector, Tap

SERVICES = ("bridge", "position", "attitude", "plant")  #: start order
#: the plant starts once these say they are ready (sockets and sessions open, solvers loaded), so
#: that the peers' timeouts count from a start that does not race their start-up (compose's
#: healthchecks do the same)
READY_BEFORE_PLANT = ("bridge", "position", "attitude")
#: each service's module (its ``main``); ``python -m <package>`` runs the same
MODULES = {"bridge": "bridge.gateway", "position": "position_ctrl.node", "attitude": "attitude_ctrl.node",
           "plant": "plant.node", "view": "quadcascade.view"}
VIEW = "view"  #: the live view's process (``--view``, :mod:`quadcascade.view`): no flight service, off the loop


class LaunchError(RunError):
    """A service failed, or the run did not finish in time (one line, names the service)."""


class StopSignalError(RunError):
    """SIGINT or SIGTERM reached the launcher; ``code`` is 128 + the signal's number, ``metrics``
    the partial record :func:`run` wrote (empty until then)."""

    def __init__(self, signum: int) -> None:
        self.signame = signal.Signals(signum).name
        self.metrics: dict[str, Any] = {}
        super().__init__(f"stopped by {self.signame}", code=128 + signum)


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _stop_signals() -> dict[int, Any] | None:
    """Make SIGINT / SIGTERM raise :class:`StopSignalError` where the launcher is (the first one;
    later ones -- ``timeout`` sends SIGTERM twice -- are ignored while the run is stopped and
    recorded); the previous handlers, or None off the main thread (signals cannot be caught there)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def ignore(signum: int, frame: Any) -> None:
        pass

    def interrupt(signum: int, frame: Any) -> None:
        for sig in STOP_SIGNALS:
            signal.signal(sig, ignore)
        raise StopSignalError(signum)

    return {sig: signal.signal(sig, interrupt) for sig in STOP_SIGNALS}


def _ephemeral_range() -> tuple[int, int]:
    """The kernel's range of ports for sockets bound to port 0 (Linux; the IANA range elsewhere)."""
    try:
        lo, hi = (int(v) for v in Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
        return lo, hi
    except (OSError, ValueError):
        return 49152, 65535


def free_ports(kind: int, n: int) -> list[int]:
    """``n`` distinct free loopback ports (all held open while choosing, so none repeats).

    They are drawn at random from below the kernel's ephemeral range: the services bind them a
    moment after this returns, and a port from that range could meanwhile be handed to any
    socket bound to port 0 (a udpout link, a Zenoh session), which then takes a service's port."""
    lo, hi = _ephemeral_range()
    top = lo - 1 if lo > 11000 else 65535
    bottom = 10000 if lo > 11000 else hi + 1
    rng = random.SystemRandom()
    socks: list[socket.socket] = []
    try:
        while len(socks) < n:
            s = socket.socket(socket.AF_INET, kind)
            try:
                s.bind(("127.0.0.1", rng.randint(bottom, top)))
            except OSError:
                s.close()
                continue
            socks.append(s)
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


class Launcher:
    """Start the four services; wait for the run; stop everything, whatever happened."""

    def __init__(self, spec: RunSpec, out: Path, extra: dict[str, list[str]] | None = None, *,
                 insecure: bool = False, insider: bool = False, tap: bool = False,
                 view: tuple[int, int] | None = None) -> None:
        self.spec = spec
        self.extra = extra or {}  #: more flags per service
        self.out = out
        #: this run's credentials (None: ``insecure``); ``insider``: with the fault harness's insider identity
        self.secrets = None if insecure else secrets.init(out / "secrets", force=True, insider=insider)
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._lock = threading.Lock()  #: between the wait loop's polls and the fault injector's restarts
        self.killed: set[str] = set()  #: services stopped on purpose (their exit is no failure)
        self.exits: dict[str, tuple[float, int]] = {}  #: service -> (when its exit was seen, exit code)
        self._logs: dict[str, Any] = {}
        self.pids: dict[str, list[int]] = {}  #: every pid each service had (``pids.json``)
        self.view = view  #: the live view's HTTP and relay ports (None: no view)
        names = ("plant", "attitude", "bridge", *(("tap",) if tap else ()), *(("gcs",) if view is not None else ()))
        udp = dict(zip(names, free_ports(socket.SOCK_DGRAM, len(names)), strict=True))
        zenoh_port = free_ports(socket.SOCK_STREAM, 1)[0]
        self.zenoh = f"{'tcp' if insecure else 'tls'}/127.0.0.1:{zenoh_port}"  # TLS unless --insecure
        self.ports = udp
        self.commands = self._commands(udp)

    def _commands(self, udp: dict[str, int]) -> dict[str, list[str]]:
        common = self.spec.flags(self.out)
        z = self.zenoh
        def py(s: str) -> list[str]:
            return [sys.executable, "-m", MODULES[s].split(".")[0]]

        def sec(s: str) -> list[str]:
            if self.secrets is None:
                return ["--insecure"]
            key = [] if s == "position" else ["--mavlink-key", str(self.secrets.mavlink_key)]
            return key + ([] if s == "plant" else ["--zenoh-config", str(self.secrets.zenoh(s))])

        # with a tap (forge:actuator-replay), the commands pass through the harness on their way to the plant
        to_plant = udp.get("tap", udp["plant"])
        cmds = {
            "bridge": [*py("bridge"), "--mavlink-listen", f"udpin:127.0.0.1:{udp['bridge']}", "--mode", "router",
                       "--listen", z],
            "position": [*py("position"), "--mode", "client", "--connect", z],
            "attitude": [*py("attitude"), "--mavlink-listen", f"udpin:127.0.0.1:{udp['attitude']}",
                         "--mavlink-plant", f"udpout:127.0.0.1:{to_plant}", "--mode", "client", "--connect", z],
            "plant": [*py("plant"), "--mavlink-listen", f"udpin:127.0.0.1:{udp['plant']}",
                      "--mavlink-attitude", f"udpout:127.0.0.1:{udp['attitude']}",
                      "--mavlink-telemetry", f"udpout:127.0.0.1:{udp['bridge']}", "--plant", self.spec.plant,
                      *(["--plant-map", str(self.spec.plant_map)] if self.spec.plant_map is not None else [])],
        }
        if self.view is not None:  # fed by the bridge's ground-station stream and Zenoh, as the read-only observer
            cmds["bridge"] += ["--gcs", f"udpout:127.0.0.1:{udp['gcs']}"]
            cmds[VIEW] = [sys.executable, "-m", "quadcascade", VIEW, "--port", str(self.view[0]),
                          "--grpc-port", str(self.view[1]),
                          "--gcs-listen", f"udpin:127.0.0.1:{udp['gcs']}", "--connect", z]
        return {s: c + common + (sec(s) if s != VIEW else self._observer()) + self.extra.get(s, [])
                for s, c in cmds.items()}

    def _observer(self) -> list[str]:
        return ["--insecure"] if self.secrets is None else ["--zenoh-config", str(self.secrets.zenoh("observer"))]

    @property
    def services(self) -> tuple[str, ...]:
        """The processes of this run, in start order (the view right after the bridge, ready before the plant)."""
        return (SERVICES[0], VIEW, *SERVICES[1:]) if self.view is not None else SERVICES

    def start(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        for f in ("metrics.json", "plant.npz", "plant.json", "attitude.json", "attitude.npz", "position.json",
                  "bridge.json", "faults.json", "pids.json"):
            (self.out / f).unlink(missing_ok=True)
        for s in self.services:
            if s == "plant":
                ready = READY_BEFORE_PLANT + ((VIEW,) if self.view is not None else ())
                self.wait_ready(ready, max(60.0, 6 * self.spec.peer_timeout))
            self._spawn(s, "wb")

    def ready_file(self, s: str) -> Path:
        return self.out / f".ready-{s}"

    def wait_ready(self, services: tuple[str, ...], timeout: float) -> None:
        """Until each of ``services`` has written its ready file, one has exited (:meth:`wait` then
        says why) or ``timeout`` s have passed (the plant then starts anyway and the peers'
        timeouts tell who never answered)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(self.ready_file(s).exists() for s in services):
                return
            if any(self.procs[s].poll() is not None for s in services if s in self.procs):
                return
            time.sleep(0.02)

    def _spawn(self, s: str, mode: str) -> None:
        main_thread = threading.current_thread() is threading.main_thread()  # else no PDEATHSIG (it is per thread)
        self.ready_file(s).unlink(missing_ok=True)
        env = {**os.environ, "PYTHONUNBUFFERED": "1", PARENT_ENV: str(os.getpid()),
               PDEATHSIG_ENV: "1" if main_thread else "0", READY_FILE_ENV: str(self.ready_file(s))}
        log = open(self.out / f"{s}.log", mode)  # closed in stop()
        old = self._logs.get(s)
        if old is not None:
            old.close()
        self._logs[s] = log
        self.procs[s] = subprocess.Popen(self.commands[s], stdout=log, stderr=subprocess.STDOUT, env=env,
                                         start_new_session=True)
        self.exits.pop(s, None)
        self.pids.setdefault(s, []).append(self.procs[s].pid)
        write_json(self.out / "pids.json", {"launcher": os.getpid(), "services": self.pids})

    def last_line(self, s: str) -> str:
        """The service's own last error line (``[s] error: ...``), else its last line."""
        try:
            lines = (self.out / f"{s}.log").read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        own = [ln for ln in lines if ln.startswith(f"[{s}] error:")]
        errors = own or [ln for ln in lines if "error" in ln.lower() and ln.startswith(f"[{s}]")]
        return (errors or lines or [""])[-1]

    def _poll(self) -> None:
        with self._lock:  # not while the injector restarts a service: its old process's exit is no failure
            now = time.monotonic()
            for s, p in self.procs.items():
                rc = p.poll()
                if rc is not None and s not in self.exits:
                    self.exits[s] = (now, rc)

    def first_failure(self) -> str | None:
        """The service that failed first (a non-zero exit, not stopped on purpose); the bridge last,
        since it exits because of the others. The view is no flight service: its exit fails no run
        (:meth:`view_failure` says why it ended, after the run)."""
        failed = [(s == "bridge", t, s) for s, (t, rc) in self.exits.items()
                  if rc != 0 and s not in self.killed and s != VIEW]
        return min(failed)[2] if failed else None

    def wait(self, timeout: float) -> int:
        """Wait for the bridge to finish the run, then record it (:meth:`record`). If a service
        fails first, stop the others (each writes what it has), record the partial run and raise
        :class:`LaunchError` naming that service."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self._poll()
            failed = self.first_failure()
            if "bridge" in self.exits or failed is not None:
                if failed == "bridge":  # it ends because of the others: give them time to say why
                    settle = time.monotonic() + 3.0
                    while time.monotonic() < settle and any(p.poll() is None for p in self.procs.values()):
                        time.sleep(0.05)
                    self._poll()
                    failed = self.first_failure()
                if failed is not None and failed != "bridge":
                    self.stop(grace=15.0, keep_view=True)  # the view shows the record written next
                    self._poll()
                self.record()
                failed = self.first_failure()
                if failed is not None:
                    rc = self.exits[failed][1]
                    raise LaunchError(f"{failed} service exited with code {rc}: {self.last_line(failed)} "
                                      f"(partial record in {self.out / 'metrics.json'})")
                return self.exits["bridge"][1]
            time.sleep(0.05)
        self.stop(grace=15.0, keep_view=True)
        self.record()
        raise LaunchError(f"the run did not finish within {timeout:g} s ({self._culprit()}; partial record in "
                          f"{self.out / 'metrics.json'})")

    def record(self) -> dict[str, Any]:
        """Merge the services' records into ``metrics.json`` (a partial one if the plant left none)."""
        from quadcascade import recorder

        return recorder.finalize(self.spec, self.out)

    def _culprit(self) -> str:
        failed = self.first_failure()
        if failed is not None:
            return f"{failed}: {self.last_line(failed)}"
        return f"bridge: {self.last_line('bridge')}"

    def kill(self, s: str, sig: int = signal.SIGKILL) -> None:
        """Kill one service on purpose (fault tests); its exit then does not fail the run."""
        self.killed.add(s)
        try:
            os.killpg(self.procs[s].pid, sig)
        except ProcessLookupError:
            pass

    def stop_for(self, s: str, seconds: float) -> None:
        """SIGSTOP one service, SIGCONT it ``seconds`` later (a frozen process, e.g. a stalled computer)."""
        pid = self.procs[s].pid
        os.killpg(pid, signal.SIGSTOP)

        def resume() -> None:
            try:
                os.killpg(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass

        timer = threading.Timer(seconds, resume)
        timer.daemon = True
        timer.start()

    def restart(self, s: str, _: float = 0.0) -> None:
        """Start a service again (killing it first if it still runs); its exit counts again."""
        p = self.procs[s]
        if p.poll() is None:
            self.kill(s)
            p.wait()
        with self._lock:
            self.killed.discard(s)
            self._spawn(s, "ab")

    def stop(self, grace: float = 5.0, keep_view: bool = False) -> dict[str, int | None]:
        """SIGINT every service still running (but the view if ``keep_view``), SIGKILL after ``grace`` s;
        return the exit codes."""
        procs = {s: p for s, p in self.procs.items() if not (keep_view and s == VIEW)}
        for s in procs:
            self.ready_file(s).unlink(missing_ok=True)
        for p in procs.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace
        for p in procs.values():
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait()
        if not keep_view:
            for log in self._logs.values():
                log.close()
        return {s: p.returncode for s, p in procs.items()}

    def view_failure(self) -> str | None:
        """Why the live view ended badly (its exit code and last line), or None (no view, or it ended well)."""
        p = self.procs.get(VIEW)
        if p is None or p.returncode in (None, 0):
            return None
        return f"the live view exited with code {p.returncode}: {self.last_line(VIEW)}"

    def __enter__(self) -> Launcher:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def preflight(spec: RunSpec) -> None:
    """Check the plant before any service starts: an FMU is read, its mapping (``--plant-map`` or
    the config's ``[plant]``) resolved against it, and it is instantiated and initialised once, so
    a bad FMU or a mapping that does not fit it is one line (FmuError, exit code 2), not a run
    that starts four services and fails in the plant."""
    from plant.factory import check_plant

    check_plant(spec.plant, spec.config, spec.sigma, spec.plant_map, spec.config_file)


def run(spec: RunSpec, out: Path, timeout: float | None = None, extra: dict[str, list[str]] | None = None,
        faults: tuple[Fault, ...] = (), insecure: bool = False, check: bool = True,
        view: tuple[int, int] | None = None) -> dict[str, Any]:
    """Fly one run with the services as processes; record it (``metrics.json``) and return its metrics.

    ``faults``: the timed faults of ``--inject`` (the wire faults are already in ``spec``).
    ``insecure``: no signing, no Zenoh authentication (else a fresh secrets set in ``out/secrets``).
    ``check``: run :func:`preflight` first (``quadcascade run`` has done it already).
    ``view``: also the live view on these HTTP and relay ports (:mod:`quadcascade.view`, a process of its own, fed
    by the bridge's ground-station stream and Zenoh; it shows the records and the verdict once the run
    is recorded, and is stopped with the services).
    SIGINT / SIGTERM (in the main thread) stop the run: the partial record is written, with
    ``interrupted`` (the signal's name), and :class:`StopSignalError` raised carrying it.
    """
    if check:
        preflight(spec)
    prebuild.warm(spec.config, spec.controller)  # no service compiles at start-up (quadcascade.prebuild)
    timeout = timeout if timeout is not None else 60.0 + 10.0 * spec.run_duration + 3 * spec.peer_timeout
    forged = {f.target for f in faults if f.kind == "forge"}
    launcher = Launcher(spec, out, extra, insecure=insecure, insider=bool(forged & set(INSIDER_FORGERIES)),
                        tap="actuator-replay" in forged, view=view)
    tap = Tap(launcher.ports["tap"], launcher.ports["plant"]) if "tap" in launcher.ports else None
    previous = _stop_signals()
    try:
        with launcher:
            cfg = spec.config
            injector = Injector(faults, zenoh=launcher.zenoh, ports=launcher.ports, dt=cfg.sim.dt,
                                dt_us=cfg.sim.dt_us, omega_max=cfg.airframe.omega_max,
                                planned=ticks_for(cfg, spec.run_duration), out=out,
                                realtime=spec.mode == "realtime", grid=cfg.ticks_p,
                                actions={"kill": lambda s, _: launcher.kill(s), "stop": launcher.stop_for,
                                         "restart": launcher.restart},
                                secrets=launcher.secrets, tap=tap)
            injector.start()
            try:
                launcher.wait(timeout)
            finally:
                injector.stop()
    except StopSignalError as exc:
        launcher.stop(grace=15.0)  # again: the signal may have come before or inside the first stop
        exc.metrics = {**launcher.record(), "interrupted": exc.signame}
        write_json(out / "metrics.json", exc.metrics)
        raise
    finally:
        if tap is not None:
            tap.close()
        for sig, handler in (previous or {}).items():
            signal.signal(sig, handler)
    failure = launcher.view_failure()
    if failure is not None:  # the flight and its record stand
        print(f"run: {failure} (logs in {out / 'view.log'})", file=sys.stderr, flush=True)
    path = out / "metrics.json"
    m: dict[str, Any] = json.loads(path.read_text())
    return m


def service_main(name: str, argv: list[str]) -> int:
    """``quadcascade <service> ...``: run one service in this process.

    ``quadcascade bridge`` also records the run (``metrics.json``) once the relay has seen it
    end: in compose the bridge is the last service standing, so it writes the run's verdict.
    """
    import importlib

    from foundation import service

    module = importlib.import_module(MODULES[name])
    if name != "bridge":
        return service.run_service(name, module.main, argv)

    def relay_then_record(args: list[str] | None) -> int:
        from foundation import runargs, verdict
        from quadcascade import recorder

        ns, _ = module.build_parser().parse_known_args(args)
        spec = runargs.run_spec(ns)
        rc = int(module.main(args))
        if spec.out is None or not (spec.out / "plant.npz").exists():
            return rc
        m = recorder.finalize(spec)
        v = verdict.Verdict.from_dict(m["verdict"])
        service.Logger("bridge")(f"metrics written to {spec.out / 'metrics.json'}: MSE {m['mse_cm2']:.2f} cm², "
                                 f"verdict {'ok' if v.ok else 'NOT ok: ' + ', '.join(v.kinds)}")
        return v.exit_code if not v.ok else rc  # the exit code is the run's (compose: docker wait on the bridge)

    return service.run_service(name, relay_then_record, argv)
