"""The service runtime every process of a distributed run shares: logging, signals, bounded
waits for peers, results written atomically, and one-line errors with the right exit code.

A service is ``main(argv) -> int``; :func:`run_service` wraps it so that a bad flag, a bad
config value, a peer that never appears or a dead peer ends it with one line on stderr and
a non-zero exit code (:mod:`foundation.errors`), SIGINT/SIGTERM end it cleanly (exit 0), and
nothing is printed as a traceback (set ``QUADCASCADE_DEBUG=1`` to see one). Started by the
launcher (``$QC_PARENT_PID``), a service also watches its parent (:func:`watch_parent`): a
launcher killed with SIGKILL leaves no orphan.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from foundation.errors import EXIT_RUNTIME, EXIT_USAGE, PeerError, QuadcascadeError, RunError, UsageError
from foundation.runargs import RunSpec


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


#: how much longer than ``--peer-timeout`` a service waits for the plant's data when it gets it through
#: another (the bridge; the position stage, whose states come only around its samples): a stalled
#: loop is the plant's to report (it watches its own peers within ``--peer-timeout``)
DOWNSTREAM_GRACE_S = 5.0


class PeerWatch:
    """A bounded wait for one peer: :meth:`check` raises :class:`PeerError` naming it once it
    has been silent for ``timeout`` seconds (``never`` / ``silent`` say what was expected;
    ``after_first``: wait for the peer's first word without a bound)."""

    def __init__(self, timeout: float, never: str, silent: str, hint: str = "", *, after_first: bool = False) -> None:
        self.timeout = timeout
        self.never, self.silent, self.hint = never, silent, hint
        self.last = time.monotonic()
        self.heard = False
        self.after_first = after_first

    def seen(self, now: float | None = None) -> None:
        self.last = time.monotonic() if now is None else now
        self.heard = True

    def check(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if now - self.last > self.timeout and (self.heard or not self.after_first):
            what = self.silent if self.heard else self.never
            hint = f" ({self.hint})" if self.hint else ""
            raise PeerError(f"{what} for {self.timeout:g} s{hint}")


class Waker:
    """A pipe that lets a callback thread wake a ``select`` in the service's loop."""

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


def now_ns() -> int:
    """Wall-clock time in ns (stamps measure latency only; they never enter a computation)."""
    return time.time_ns()


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON atomically (a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


def publish_summary(put: Callable[[bytes], Any], spec: RunSpec, service: str, summary: dict[str, Any]) -> None:
    """A stage's statistics at the end: ``put`` (e.g. on Zenoh, for the bridge) and ``<out>/<service>.json``."""
    if spec.out is not None:
        write_json(spec.out / f"{service}.json", summary)
    payload = json.dumps(summary).encode()
    for _ in range(3):  # the bridge may be busy; it keeps the last copy
        put(payload)
        time.sleep(0.02)


#: a file the service writes once its sockets and sessions are open (compose's healthchecks test it)
READY_FILE_ENV = "QC_READY_FILE"


def ready() -> None:
    """Say that this service's sockets and sessions are open: write ``$QC_READY_FILE`` (the compose
    file sets it to a file in the container's tmpfs; its healthcheck tests for it). Without the
    variable nothing happens."""
    path = os.environ.get(READY_FILE_ENV)
    if not path:
        return
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(f"{os.getpid()}\n")
    except OSError as exc:
        raise RunError(f"cannot write the ready file {path} ({READY_FILE_ENV}): {exc.strerror or exc}") from None


def linger(spec: RunSpec, stop: StopFlag, log: Logger) -> None:
    """With ``--linger S``: stay up ``S`` s after the run, or until SIGINT/SIGTERM (docker compose)."""
    if spec.linger > 0 and not stop:
        log(f"run over: staying up for {spec.linger:g} s (or until stopped)")
        stop.wait(spec.linger)


#: the launcher's pid (it sets it): the service stops when its parent is no longer that process
PARENT_ENV = "QC_PARENT_PID"
#: "1": also ask the kernel for a SIGTERM when the parent goes (the launcher sets it when it spawns the
#: service from its main thread: the kernel's PR_SET_PDEATHSIG fires when the spawning *thread* ends)
PDEATHSIG_ENV = "QC_PDEATHSIG"
PR_SET_PDEATHSIG = 1  #: prctl(2), Linux
PARENT_POLL_S = 0.2  #: how often the watcher compares the parent's pid


def _pdeathsig(sig: int) -> None:
    """``prctl(PR_SET_PDEATHSIG, sig)``: the kernel sends ``sig`` when the parent dies (Linux only)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, sig, 0, 0, 0)
    except (OSError, AttributeError):
        pass  # no prctl: the pid watch below still stops the service


def watch_parent(period: float = PARENT_POLL_S) -> threading.Thread | None:
    """Under the launcher (``$QC_PARENT_PID`` set): stop this service the SIGTERM way (its record is
    written) once its parent is gone -- the kernel's parent-death signal where it is asked for
    (``$QC_PDEATHSIG``), and a daemon thread that compares :func:`os.getppid` with the launcher's
    pid every ``period`` s (an orphan is re-parented). Without the variable (compose, tests,
    by hand) nothing is watched; returns the watcher thread."""
    text = os.environ.get(PARENT_ENV, "")
    if not text:
        return None
    try:
        parent = int(text)
    except ValueError:
        raise UsageError(f"environment variable {PARENT_ENV}={text!r} is not a process id") from None
    if os.environ.get(PDEATHSIG_ENV) == "1":
        _pdeathsig(signal.SIGTERM)

    def watch() -> None:  # the first check closes the race of a parent gone before prctl
        while os.getppid() == parent:
            time.sleep(period)
        os.kill(os.getpid(), signal.SIGTERM)

    thread = threading.Thread(target=watch, name="parent-watch", daemon=True)
    thread.start()
    return thread


def run_service(name: str, main: Callable[[list[str] | None], int], argv: list[str] | None = None) -> int:
    """Run a service's ``main`` with the shared error handling (and, under the launcher, the
    parent watch: :func:`watch_parent`); returns the exit code."""
    debug = bool(os.environ.get("QUADCASCADE_DEBUG"))
    try:
        watch_parent()
        return main(argv)
    except QuadcascadeError as exc:
        if debug:
            raise
        Logger(name)(f"error: {exc}")
        return exc.code
    except KeyboardInterrupt:
        return 0
    except (OSError, ValueError) as exc:
        if debug:
            raise
        Logger(name)(f"error: {exc}")
        return EXIT_USAGE
    except Exception as exc:
        if debug:
            raise
        Logger(name)(f"error: unexpected {type(exc).__name__}: {exc} (QUADCASCADE_DEBUG=1 shows the traceback)")
        return EXIT_RUNTIME
