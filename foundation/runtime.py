"""The one service loop: start-up, links, the ``select`` loop, timers, peer watchdogs, shutdown
and the end-of-run record, shared by every service of a distributed run.

A service module declares what it does and hands over::

    ns, spec, rt = runtime.start("position", build_parser(), argv)
    rt.route(states, relay.on_states)          # input link -> handler method (it sends on its outputs)
    rt.every(1.0, relay.beat)                  # a periodic timer
    rt.watch(PeerWatch(...))                   # a peer watchdog: PeerError when it is silent
    return rt.serve(relay.finish)              # the loop, then the record; the exit code

The runtime knows no transport: a link is anything with ``fileno()`` (a descriptor for
``select``; -1 if the link wakes the loop through :attr:`Runtime.waker` instead), ``recv()``
(the payloads pending now, oldest first; never blocks) and ``close()``; a link with a delay
line also has ``due_in()`` (seconds until its next payload is due, or None). The Zenoh and
MAVLink links are the wires' (:mod:`bridge.links`).

Each pass of the loop waits in one ``select`` until a link is readable, a timer or delayed
payload is due, or :attr:`Runtime.max_wait` has passed; then calls each route's handler with
the batch its link has (nothing is called for an empty link), fires the due timers, logs the
handlers' new event lines and checks the watchdogs. It ends when a handler calls
:meth:`Runtime.end` (the end of the run), on SIGINT/SIGTERM, or on an error (a watchdog's
:class:`~foundation.errors.PeerError`, a crashing handler): :meth:`Runtime.serve` then calls
the service's ``finish`` with the :class:`Outcome` (it writes the record), closes what was
registered with :meth:`Runtime.closing` (newest first), re-raises the error (for
:func:`foundation.service.run_service`'s one line and exit code) or stays up ``--linger``
seconds and returns ``finish``'s exit code.
From the loop's start to the record the runtime meters the service's CPU starvation and its
loop's stalls (passes that came back more than :data:`foundation.host.STALL_S` late: where,
and whether its threads ran; :meth:`Runtime.host_record`, :mod:`foundation.host`): each record
carries them as ``host``.

The per-pass cost is one ``select``, four clock reads (two of them CPU clocks, for the stall
meter) and, per link with data, one ``recv``, one bound-method call and one clock read: the 2 ms
loop of the plant and the attitude stage runs on it.
"""

from __future__ import annotations

import argparse
import select
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from foundation import host, runargs
from foundation.errors import QuadcascadeError
from foundation.runargs import RunSpec
from foundation.service import Logger, StopFlag, Waker, linger, ready

MAX_WAIT_S = 0.05  #: the longest one pass waits when nothing is due (stop flag, watchdogs)


class Link(Protocol):
    """An input of the loop (see the module docstring; ``due_in`` is optional)."""

    def fileno(self) -> int: ...

    def recv(self) -> Sequence[Any]: ...

    def close(self) -> None: ...


class Watch(Protocol):
    """A peer watchdog: :meth:`check` raises :class:`~foundation.errors.PeerError` when its peer is lost."""

    def check(self, now: float) -> None: ...


class Timer:
    """Calls ``fire(now)`` once ``now >= due``; ``fire`` returns the next due time (a handler may
    also move :attr:`due`, e.g. to start a clock)."""

    __slots__ = ("due", "fire")

    def __init__(self, fire: Callable[[float], float], due: float) -> None:
        self.fire = fire
        self.due = due


def next_due(due: float, now: float, period: float) -> float:
    """The next time a periodic timer is due: on its grid (no drift), unless it fell a period behind."""
    return due + period if now - due < period else now + period


@dataclass(frozen=True)
class Outcome:
    """How the loop ended: the end of the run (``status``, a handler's word), a signal, or an error."""

    status: str | None
    signal: bool
    failure: str | None  #: the error's text (None: no error)

    @property
    def reason(self) -> str:
        return self.status or ("signal" if self.signal else "error")


class Runtime:
    """The loop of one service (see the module docstring). ``stop``: a test's own flag (default:
    one set by SIGINT / SIGTERM); ``clock``: the loop's time (``time.monotonic``, as :class:`PeerWatch`'s)."""

    def __init__(self, name: str, spec: RunSpec, *, stop: StopFlag | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.name = name
        self.spec = spec
        self.log = Logger(name)
        self.stop = stop if stop is not None else StopFlag().install()
        self.clock = clock
        self.waker = Waker()  #: links without a descriptor (callbacks on other threads) wake the loop here
        self.max_wait = MAX_WAIT_S
        self.status: str | None = None
        self._routes: list[tuple[Link, Callable[[Sequence[Any]], None]]] = []
        self._timers: list[Timer] = []
        self._watches: list[Watch] = []
        self._events: list[list[str]] = []
        self._closers: list[Callable[[], Any]] = [self.waker.close]
        self.meter = host.Meter()  #: this service's CPU starvation (restarted when the loop starts)
        self.stalls = host.Stalls()  #: its loop's stalls (:data:`foundation.host.STALL_S`)

    # -- declarations -------------------------------------------------------------------------
    def route(self, link: Link, handler: Callable[[Sequence[Any]], None]) -> None:
        """Hand every batch ``link`` receives to ``handler`` (bound once); the link is closed at the end."""
        self._routes.append((link, handler))
        self._closers.append(link.close)

    def timer(self, fire: Callable[[float], float], due: float = 0.0) -> Timer:
        """A timer ``fire(now) -> next due`` first due at ``due`` (the loop's clock; 0: at once)."""
        t = Timer(fire, due)
        self._timers.append(t)
        return t

    def every(self, period: float, fn: Callable[[float], Any], first: float | None = None) -> Timer:
        """Call ``fn(now)`` every ``period`` s (on its grid), first at ``first`` (default: at once)."""
        def fire(now: float) -> float:
            fn(now)
            return next_due(t.due, now, period)
        t = self.timer(fire, 0.0 if first is None else first)
        return t

    def watch(self, *watches: Watch) -> None:
        """Check each of ``watches`` on every pass (a PeerError ends the service)."""
        self._watches.extend(watches)

    def events(self, lines: list[str]) -> None:
        """Log each line a handler appends to ``lines`` (once, in order)."""
        self._events.append(lines)

    def closing(self, fn: Callable[[], Any]) -> None:
        """Call ``fn`` at shutdown, after the record (the newest registered first)."""
        self._closers.append(fn)

    def end(self, status: str) -> None:
        """The end of the run (a handler's word; the first counts): the loop stops once this
        pass's routes are done (no timer fires after it)."""
        if self.status is None:
            self.status = status

    def host_record(self) -> dict[str, Any]:
        """This service's CPU starvation since its loop started (:class:`foundation.host.Meter`):
        the ``host`` entry of its end-of-run record."""
        return {**self.meter.figures(), "stalls": self.stalls.figures()}

    # -- the loop -----------------------------------------------------------------------------
    def run(self) -> None:
        """Pass after pass until :meth:`end`, the stop flag or an error."""
        clock, stop, waker, sel = self.clock, self.stop, self.waker, select.select
        perf, thread_cpu, process_cpu = time.perf_counter, time.thread_time, time.process_time
        routes = [(link.recv, handler) for link, handler in self._routes]
        wake_fd = waker.r
        fds = [fd for fd in (link.fileno() for link, _ in self._routes) if fd >= 0] + [wake_fd]
        delayed = [due_in for due_in in (getattr(link, "due_in", None) for link, _ in self._routes)
                   if due_in is not None]
        timers, watches = self._timers, self._watches
        reported: list[list[Any]] = [[lines, len(lines)] for lines in self._events]
        stalls, stall_s = self.stalls, host.STALL_S
        t_start = perf()

        def report(r: list[Any]) -> None:
            lines, done = r
            for line in lines[done:]:
                self.log(line)
            r[1] = len(lines)

        def stalled(where: Any, since: float, now: float, cpu0: float, pcpu0: float) -> None:
            stalls.add(where if isinstance(where, str) else _name(where), now - since, thread_cpu() - cpu0,
                       process_cpu() - pcpu0, since - t_start)
        while self.status is None and not stop:
            wait = self.max_wait
            if timers:
                now = clock()
                for t in timers:
                    if t.due - now < wait:
                        wait = t.due - now
            for due_in in delayed:
                d = due_in()
                if d is not None and d < wait:
                    wait = d
            if wait < 0.0:
                wait = 0.0
            cpu0, pcpu0, t0 = thread_cpu(), process_cpu(), perf()
            if wake_fd in sel(fds, (), (), wait)[0]:
                waker.drain()
            t1 = perf()
            if t1 - t0 - wait > stall_s:  # woke this much after its timeout: the loop was not run
                stalled("select", t0 + wait, t1, cpu0, pcpu0)
            for recv, handler in routes:
                batch = recv()
                if batch:
                    handler(batch)
                    t2 = perf()
                    if t2 - t1 > stall_s:
                        stalled(handler, t1, t2, cpu0, pcpu0)
                    t1 = t2
            if self.status is not None:
                break
            now = clock()
            for t in timers:
                if now >= t.due:
                    t.due = t.fire(now)
                    t2 = perf()
                    if t2 - t1 > stall_s:
                        stalled(t.fire, t1, t2, cpu0, pcpu0)
                    t1 = t2
            for r in reported:
                if r[1] < len(r[0]):
                    report(r)
            for w in watches:
                w.check(now)
        for r in reported:
            report(r)

    def serve(self, finish: Callable[[Outcome], int]) -> int:
        """Say ready, run the loop, then ``finish`` (the record) and close; the exit code (an
        error is re-raised after the record, for :func:`foundation.service.run_service`)."""
        failure: str | None = None
        code = 0
        try:
            ready()  # links and sessions open: the container's healthcheck passes
            self.meter, self.stalls = host.Meter(), host.Stalls()
            self.run()
        except QuadcascadeError as exc:
            failure = str(exc)
            raise
        except BaseException as exc:
            failure = f"unexpected {type(exc).__name__}: {exc}"
            raise
        finally:
            try:
                code = finish(Outcome(self.status, bool(self.stop), failure))
            finally:
                for close in reversed(self._closers):
                    close()
        linger(self.spec, self.stop, self.log)
        return code


def _name(fn: Any) -> str:
    """A handler's or timer's name for a stall's ``where``: ``Class.method`` (a timer made by
    :meth:`Runtime.every` is named after the function it calls)."""
    inner = getattr(fn, "__closure__", None)
    if getattr(fn, "__name__", "") == "fire" and inner:
        for cell in inner:
            if callable(cell.cell_contents) and not isinstance(cell.cell_contents, Timer):
                return _name(cell.cell_contents)
    return str(getattr(fn, "__qualname__", None) or type(fn).__name__)


def start(name: str, parser: argparse.ArgumentParser, argv: list[str] | None,
          prepare: Callable[[argparse.Namespace], Any] | None = None,
          stop: StopFlag | None = None) -> tuple[argparse.Namespace, RunSpec, Runtime]:
    """A service's start-up: its flags (``prepare`` completes them, e.g. the Zenoh defaults), the
    run spec they describe and the runtime (its logger and stop flag)."""
    ns = parser.parse_args(argv)
    if prepare is not None:
        prepare(ns)
    spec = runargs.run_spec(ns)
    return ns, spec, Runtime(name, spec, stop=stop)
