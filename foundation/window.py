"""Acceptance windows: which ticks a receiver takes, and the seeded impairments of the fault harness.

Time is integer ticks, and a receiver accepts an input only if its tick is one it can expect
(docs/conventions.md, "Acceptance windows"); nothing is "newest wins":

* **lockstep**: the expected tick exactly (older ticks are retransmissions: answered from a
  cache or ignored, never counted as rejections; later ticks are impossible and rejected);
* **realtime**: :class:`TickWindow` bounds an input from the receiver's own clock: the sender's
  clock cannot run faster than the wall clock, so a tick may be at most ``slack`` beyond the
  newest tick the sender can have reached by now (estimated from the fastest arrival seen),
  and at most ``slack`` ticks behind the newest accepted one. Before its first input a receiver takes a
  tick within ``slack`` of 0 (the start of the run); a receiver that joins a running flight
  (a restarted stage) takes its first anchor only from two consecutive inputs that agree
  with each other, so one forged far-future stamp cannot capture it.

:class:`Impairment` is the ``loss:P`` / ``delay:MS`` fault of ``quadcascade run --inject``,
applied at every receiver: a seeded drop decision per input and a fixed delay line.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable
from typing import Generic, Literal, TypeVar

import numpy as np

Decision = Literal["accept", "duplicate", "future", "stale"]
#: reasons a window rejects an input (counted with the receiver's other rejections)
WINDOW_REASONS: tuple[str, ...] = ("future", "stale")


class TickWindow:
    """The acceptance window of one input stream.

    ``dt`` is the tick length (s), ``slack`` the window (s, ``[sim] accept_window``).
    :meth:`decide` says what to do with a tick; :meth:`accept` records one that was taken.

    **Realtime** (default): the sender's clock cannot run ahead of the wall clock, so the
    newest tick it can have sent is ``(now - offset) / dt``, where ``offset`` is the smallest
    ``arrival - tick * dt`` seen over the accepted inputs (the fastest path: a receiver that
    was itself slow to read an input does not shift it). Tick 0 is left out of the estimate:
    the plant re-sends its initial state until its clock starts. **Lockstep** (``max_step``):
    the sender waits for this receiver's side of the loop, so a tick may be at most
    ``max_step`` beyond the newest accepted one (no clock).
    """

    def __init__(self, dt: float, slack: float, *, clock: Callable[[], float] = time.monotonic,
                 max_step: int | None = None) -> None:
        if not (dt > 0 and slack > 0):
            raise ValueError(f"dt = {dt!r} and slack = {slack!r} must be > 0")
        self.dt = dt
        self.slack_ticks = max(1, math.ceil(slack / dt))
        self.max_step = max_step
        self._clock = clock
        self.newest: int | None = None  #: newest accepted tick
        self._offset: float | None = None  #: min over accepted ticks > 0 of (arrival - tick * dt)
        self._at = 0.0  #: when the newest was accepted
        self._candidate: tuple[int, float] | None = None  #: unconfirmed first tick of a joining receiver

    def horizon(self, now: float | None = None) -> int:
        """The largest tick acceptable now."""
        if self.max_step is not None:
            return (self.slack_ticks if self.newest is None else self.newest + self.max_step)
        now = self._clock() if now is None else now
        if self._offset is None:  # only tick 0 so far (re-sent until the sender's clock started)
            if self.newest is None:
                return self.slack_ticks
            return self.newest + int((now - self._at) / self.dt) + self.slack_ticks
        return max(self.newest or 0, int((now - self._offset) / self.dt)) + self.slack_ticks

    def decide(self, tick: int, now: float | None = None) -> Decision:
        """``accept``, ``duplicate`` (not newer than the newest accepted, within the window:
        ignore), or a rejection reason (``future`` / ``stale``)."""
        now = self._clock() if now is None else now
        if self.newest is None and tick > self.slack_ticks:
            return self._join(tick, now)
        if tick > self.horizon(now):
            return "future"
        if self.newest is not None and tick <= self.newest:
            return "duplicate" if tick >= self.newest - self.slack_ticks else "stale"
        return "accept"

    def _join(self, tick: int, now: float) -> Decision:
        cand = self._candidate
        self._candidate = (tick, now)
        if cand is None:
            return "duplicate"  # remembered, not yet taken
        k, at = cand
        if k < tick <= k + int((now - at) / self.dt) + self.slack_ticks:
            self._note(k, at)
            return "accept"
        return "duplicate"  # the two disagree: keep the newer one as the candidate

    def _note(self, tick: int, at: float) -> None:
        if tick > 0 and self.max_step is None:
            off = at - tick * self.dt
            self._offset = off if self._offset is None else min(self._offset, off)

    def accept(self, tick: int, now: float | None = None) -> None:
        """Record ``tick`` as accepted."""
        now = self._clock() if now is None else now
        self._note(tick, now)
        if self.newest is None or tick > self.newest:
            self.newest = tick
            self._at = now
            self._candidate = None


T = TypeVar("T")


class Impairment(Generic[T]):
    """Seeded loss and a fixed delay at one receiver (``--inject loss:P``, ``delay:MS``).

    :meth:`admit` says whether an arriving input survives (a generator of its own, seeded by
    the run's seed and the receiver's name, so every run with the same seed drops the same
    inputs); :meth:`push` / :meth:`due` are a delay line (inputs come out ``delay`` s later, in
    order). With ``loss = 0`` and ``delay = 0`` it is transparent and draws nothing.
    """

    def __init__(self, loss: float = 0.0, delay: float = 0.0, seed: int = 0, name: str = "",
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (0.0 <= loss < 1.0):
            raise ValueError(f"loss = {loss!r} must be a probability in [0, 1)")
        if not (math.isfinite(delay) and delay >= 0.0):
            raise ValueError(f"delay = {delay!r} s must be >= 0")
        self.loss, self.delay = loss, delay
        self._rng = np.random.default_rng([seed, *name.encode()]) if loss > 0 else None
        self._clock = clock
        self._line: list[tuple[float, int, T]] = []
        self._ready: list[T] = []  #: admitted inputs with no delay to wait
        self._n = 0
        self.dropped = 0

    @property
    def active(self) -> bool:
        return self.loss > 0 or self.delay > 0

    def admit(self) -> bool:
        """False if the next input is lost."""
        if self._rng is not None and self._rng.random() < self.loss:
            self.dropped += 1
            return False
        return True

    def push(self, item: T) -> None:
        """Delay ``item`` (dropped here already if the loss says so)."""
        if not self.admit():
            return
        if not self.delay:  # no delay line: due at once, in order
            self._ready.append(item)
            return
        heapq.heappush(self._line, (self._clock() + self.delay, self._n, item))
        self._n += 1

    def due(self) -> list[T]:
        """The delayed inputs whose time has come, oldest first."""
        out, self._ready = self._ready, []
        if self._line:
            now = self._clock()
            while self._line and self._line[0][0] <= now:
                out.append(heapq.heappop(self._line)[2])
        return out

    def next_due_in(self) -> float | None:
        """Seconds until the next delayed input comes out (None if none waits)."""
        if not self._line:
            return None
        return max(0.0, self._line[0][0] - self._clock())
