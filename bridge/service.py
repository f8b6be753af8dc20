"""What every service process shares: run flags, logging, signals, one-line errors, results.

A service is ``main(argv) -> int``; :func:`run_service` wraps it so that a bad flag, a bad
config value, a peer that never appears or a dead peer ends it with one line on stderr and a
non-zero exit code, SIGINT/SIGTERM end it cleanly (exit 0), and nothing is printed as a
traceback (set ``QUADCASCADE_DEBUG=1`` to see one).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quadcascade import config as config_mod

EXIT_ERROR = 2  #: bad input (flags, config, FMU)
EXIT_PEER = 3  #: a peer never appeared or stopped answering
EXIT_RUNTIME = 4  #: the run failed (solver, plant)

#: defaults of the loopback layout; the launcher picks free ports instead
DEFAULT_PLANT_LISTEN = "udpin:127.0.0.1:14560"  #: plant <- actuator commands
DEFAULT_ATTITUDE_LISTEN = "udpin:127.0.0.1:14561"  #: attitude <- plant state
DEFAULT_BRIDGE_LISTEN = "udpin:127.0.0.1:14562"  #: bridge <- plant telemetry
DEFAULT_ZENOH = "tcp/127.0.0.1:7447"  #: the bridge's Zenoh router
GCS_PORT = 14550  #: ground-station UDP port (MAVProxy / QGroundControl)

def udpout(udpin: str) -> str:
    """The sending endpoint that reaches a listening one: ``udpin:H:P`` -> ``udpout:H:P``."""
    return "udpout:" + udpin.split(":", 1)[1]


RUN_COMPLETE = "quadcascade: run complete"  #: STATUSTEXT the plant sends when the run ends
RUN_FAILED = "quadcascade: run failed"


class ServiceError(RuntimeError):
    """A one-line, user-facing error; ``code`` is the exit code."""

    def __init__(self, message: str, code: int = EXIT_ERROR) -> None:
        super().__init__(message)
        self.code = code


class PeerError(ServiceError):
    """A peer never appeared, or stopped answering."""

    def __init__(self, message: str) -> None:
        super().__init__(message, EXIT_PEER)


@dataclass(frozen=True)
class RunSpec:
    """What is being flown; every service of one run gets the same."""

    scenario: str
    controller: str
    mode: str
    duration: float | None
    sigma: float
    seed: int
    preview: bool
    config: config_mod.Config
    out: Path | None
    peer_timeout: float
    linger: float = 0.0


def add_run_args(p: argparse.ArgumentParser) -> None:
    """The flags that describe the run (the same on every service)."""
    from quadcascade.scenarios import SCENARIOS

    g = p.add_argument_group("run")
    g.add_argument("--config", type=Path, help="TOML file overriding Table 1's defaults")
    g.add_argument("--scenario", choices=sorted(SCENARIOS), default=os.environ.get("SCENARIO", "step"))
    g.add_argument("--controller", choices=("cascade", "monolithic"),
                   default=os.environ.get("CONTROLLER", "cascade"))
    g.add_argument("--run-mode", dest="run_mode", choices=("lockstep", "realtime"),
                   default=os.environ.get("RUN_MODE", "lockstep"))
    g.add_argument("--duration", type=float, default=_env_float("DURATION"), help="s (default: the scenario's)")
    g.add_argument("--disturbance", type=float, default=_env_float("DISTURBANCE") or 0.0, metavar="SIGMA",
                   help="rad/s^2 (eq. 13-14)")
    g.add_argument("--seed", type=int, default=int(os.environ.get("SEED", "0")))
    g.add_argument("--no-preview", action="store_true")
    g.add_argument("--out", type=Path, default=Path(os.environ["RESULTS"]) if os.environ.get("RESULTS") else None,
                   help="results folder (trajectory, metrics, logs)")
    g.add_argument("--peer-timeout", type=float, default=_env_float("PEER_TIMEOUT") or 10.0,
                   help="s to wait for a peer before giving up (default 10)")
    g.add_argument("--linger", type=float, default=_env_float("LINGER") or 0.0, metavar="S",
                   help="after the run, stay up S seconds (or until SIGINT/SIGTERM) before exiting: for "
                        "docker compose, where the first service to exit stops the others (env LINGER)")


def _env_float(name: str) -> float | None:
    v = os.environ.get(name)
    if v in (None, ""):
        return None
    try:
        return float(v)
    except ValueError:
        raise ServiceError(f"environment variable {name}={v!r} is not a number") from None


def run_spec(ns: argparse.Namespace) -> RunSpec:
    """Validate the run flags into a :class:`RunSpec` (one-line errors)."""
    import math

    cfg = config_mod.load(ns.config)
    if ns.duration is not None and not (math.isfinite(ns.duration) and ns.duration > 0):
        raise ServiceError(f"--duration {ns.duration} must be a finite number > 0")
    if not (math.isfinite(ns.disturbance) and ns.disturbance >= 0):
        raise ServiceError(f"--disturbance {ns.disturbance} must be a finite number >= 0")
    if not (math.isfinite(ns.linger) and ns.linger >= 0):
        raise ServiceError(f"--linger {ns.linger} must be a finite number >= 0")
    if not (math.isfinite(ns.peer_timeout) and ns.peer_timeout > 0):
        raise ServiceError(f"--peer-timeout {ns.peer_timeout} must be a finite number > 0")
    return RunSpec(scenario=ns.scenario, controller=ns.controller, mode=ns.run_mode, duration=ns.duration,
                   sigma=ns.disturbance, seed=ns.seed, preview=not ns.no_preview, config=cfg, out=ns.out,
                   peer_timeout=ns.peer_timeout, linger=ns.linger)


class Logger:
    """``[service] message`` lines on stderr (and optionally a callback, e.g. a Zenoh publisher).

    With ``QUADCASCADE_LOG_DIR`` set (the compose file sets it) every line also goes to
    ``<dir>/<service>.log``.
    """

    def __init__(self, service: str) -> None:
        self.service = service
        self.sink: Callable[[str], None] | None = None
        log_dir = os.environ.get("QUADCASCADE_LOG_DIR")
        self._file: Path | None = None
        if log_dir:
            self._file = Path(log_dir) / f"{service}.log"
            self._file.parent.mkdir(parents=True, exist_ok=True)

    def __call__(self, text: str) -> None:
        line = f"[{self.service}] {text}"
        print(line, file=sys.stderr, flush=True)
        if self._file is not None:
            with self._file.open("a") as f:
                f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {line}\n")
        if self.sink is not None:
            try:
                self.sink(text)
            except Exception:  # a broken sink must not break the service
                self.sink = None


class StopFlag:
    """Set by SIGINT / SIGTERM; services poll it in their loops."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signal: int | None = None

    def install(self) -> StopFlag:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.signal = signum
        self._event.set()

    def set(self) -> None:
        self._event.set()

    def __bool__(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float) -> bool:
        return self._event.wait(timeout)


def zenoh_default(ns: argparse.Namespace, attr: str) -> None:
    """Give ``--connect`` / ``--listen`` the loopback router endpoint when the flag is absent.

    (A default list in the parser would be appended to by the flag, not replaced.)
    """
    if getattr(ns, attr) is None:
        setattr(ns, attr, [DEFAULT_ZENOH])


def publish_summary(publisher: Any, spec: RunSpec, service: str, summary: dict[str, Any]) -> None:
    """A stage's statistics at the end: on Zenoh (for the bridge) and as ``<out>/<service>.json``."""
    payload = json.dumps(summary).encode()
    for _ in range(3):  # the bridge may be busy; it keeps the last copy
        publisher.put(payload)
        time.sleep(0.02)
    if spec.out is not None:
        write_json(spec.out / f"{service}.json", summary)


def linger(spec: RunSpec, stop: StopFlag, log: Logger) -> None:
    """With ``--linger S``: stay up ``S`` s after the run, or until SIGINT/SIGTERM (docker compose)."""
    if spec.linger > 0 and not stop:
        log(f"run over: staying up for {spec.linger:g} s (or until stopped)")
        stop.wait(spec.linger)


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON atomically (a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


def percentiles(values: list[float]) -> dict[str, float | None]:
    """p50 / p90 / p99 / max (ms) and the count (None where there are no values)."""
    import numpy as np

    if not values:
        return {"p50": None, "p90": None, "p99": None, "max": None, "n": 0}
    a = np.asarray(values)
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {"p50": float(p50), "p90": float(p90), "p99": float(p99), "max": float(a.max()), "n": int(a.size)}


def run_service(name: str, main: Callable[[list[str] | None], int], argv: list[str] | None = None) -> int:
    """Run a service's ``main`` with the shared error handling; returns the exit code."""
    from bridge.mavlink_map import EndpointError
    from bridge.messages import MessageError
    from bridge.session import SessionConfigError, SessionOpenError
    from plant.simulator import PlantError
    from position_ctrl.ocp import SolverError

    expected: tuple[type[BaseException], ...] = (config_mod.ConfigError, EndpointError, SessionConfigError,
                                                 SessionOpenError, MessageError, OSError, ValueError)
    try:
        return main(argv)
    except ServiceError as exc:
        if os.environ.get("QUADCASCADE_DEBUG"):
            raise
        Logger(name)(f"error: {exc}")
        return exc.code
    except (PlantError, SolverError) as exc:
        if os.environ.get("QUADCASCADE_DEBUG"):
            raise
        print(f"[{name}] error: {exc}", file=sys.stderr, flush=True)
        return EXIT_RUNTIME
    except KeyboardInterrupt:
        return 0
    except Exception as exc:
        if os.environ.get("QUADCASCADE_DEBUG"):
            raise
        known = isinstance(exc, expected)
        what = "" if known else f"unexpected {type(exc).__name__}: "
        hint = "" if known else " (QUADCASCADE_DEBUG=1 shows the traceback)"
        print(f"[{name}] error: {what}{exc}{hint}", file=sys.stderr, flush=True)
        return EXIT_ERROR if known else EXIT_RUNTIME


def now_ns() -> int:
    return time.time_ns()


def statustext(text: str) -> Any:
    """A MAVLink STATUSTEXT (how the plant announces the end of a run)."""
    from bridge.mavlink_map import mavlink

    return mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, text.encode()[:50], 0, 0)


def status_in(msgs: list[Any]) -> str | None:
    """The run status (:data:`RUN_COMPLETE` / :data:`RUN_FAILED`) announced in a batch, if any."""
    for m in msgs:
        if m.get_type() == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else bytes(m.text).decode(errors="replace")
            text = text.rstrip("\x00")
            if text in (RUN_COMPLETE, RUN_FAILED):
                return text
    return None


class Waker:
    """A pipe that lets a Zenoh callback thread wake a ``select`` in the service's loop."""

    def __init__(self) -> None:
        self.r, self.w = os.pipe()
        os.set_blocking(self.r, False)
        os.set_blocking(self.w, False)

    def wake(self) -> None:
        try:
            os.write(self.w, b"x")
        except BlockingIOError:
            pass  # already awake

    def drain(self) -> None:
        try:
            while os.read(self.r, 4096):
                pass
        except BlockingIOError:
            pass

    def close(self) -> None:
        os.close(self.r)
        os.close(self.w)


def open_zenoh(ns: argparse.Namespace, timeout: float, log: Logger) -> Any:
    """Open the Zenoh session the flags describe, retrying until ``timeout`` s (router not up yet)."""
    import zenoh

    from bridge.session import SessionOpenError, config_from_args, describe

    deadline = time.monotonic() + timeout
    while True:
        conf = config_from_args(ns)
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            if time.monotonic() > deadline:
                raise PeerError(f"cannot reach Zenoh ({describe(conf)}) within {timeout:g} s: is the bridge "
                                f"(the router) running? ({str(exc).splitlines()[0][:120]})") from None
            time.sleep(0.2)
        except SessionOpenError:
            raise
