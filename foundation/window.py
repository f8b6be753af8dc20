"""Acceptance windows: which ticks a receiver takes.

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
  with each other, so one forged far-future stamp cannot capture it. The estimate is only as
  good as its fastest arrival: a receiver whose first anchor came late (a stall of the host, of
  the receiver or of a hop before it, longer than the slack) would see every timely input after
  it as the future. So an input at most ``resync`` beyond the window is refused as the future
  (and counted), but remembered; the next one beyond the window, with no timely input between
  them, that agrees with it (no further past it than the wall clock allows since, as a joining
  receiver's two) shows that the estimate, not the sender, was off: it is taken and re-anchors
  the window. A forged stamp further ahead than ``resync`` never is.

The faults a receiver is put through (seeded loss, a delay line) are :mod:`foundation.impairment`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Literal

Decision = Literal["accept", "duplicate", "future", "stale"]
#: reasons a window rejects an input (counted with the receiver's other rejections)
WINDOW_REASONS: tuple[str, ...] = ("future", "stale")
#: an input at most this many slacks beyond a realtime window may re-anchor it (TickWindow._resync)
RESYNC = 10.0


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
                 max_step: int | None = None, resync: float | None = None) -> None:
        if not (dt > 0 and slack > 0):
            raise ValueError(f"dt = {dt!r} and slack = {slack!r} must be > 0")
        self.dt = dt
        self.slack_ticks = max(1, math.ceil(slack / dt))
        #: how far beyond the window (ticks) an input may be to re-anchor it (default RESYNC x the slack)
        self.resync_ticks = math.ceil((RESYNC * slack if resync is None else resync) / dt)
        self._ahead: tuple[int, float] | None = None  #: the last refused input within resync beyond the window
        self.max_step = max_step
        self._clock = clock
        self.newest: int | None = None  #: newest accepted tick
        self._offset: float | None = None  #: min over accepted ticks > 0 of (arrival - tick * dt)
        self._at = 0.0  #: when the newest was accepted
        self._candidate: tuple[int, float] | None = None  #: unconfirmed first tick of a joining receiver
        self.resyncs = 0  #: times the window re-anchored on two agreeing inputs beyond it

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
        horizon = self.horizon(now)
        if tick > horizon:
            return self._resync(tick, now, horizon)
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

    def _resync(self, tick: int, now: float, horizon: int) -> Decision:
        """A tick beyond the window: ``future``; ``accept`` if it agrees with the refused one before it
        (both within ``resync_ticks`` of the window, this one no further past it than the wall clock
        allows since): the window's anchor came late, not the input early."""
        if self.max_step is not None or tick - horizon > self.resync_ticks:
            return "future"
        cand, self._ahead = self._ahead, (tick, now)
        if cand is not None and cand[0] < tick <= cand[0] + int((now - cand[1]) / self.dt) + self.slack_ticks:
            self._ahead = None
            self.resyncs += 1
            return "accept"  # accept() then lowers the offset to this arrival's
        return "future"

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
            self._ahead = None  # two beyond the window re-anchor it only with no timely input between them
