"""Fault injection: the seeded loss and the fixed delay a receiver is put through.

:class:`Impairment` is the ``loss:P`` / ``delay:MS`` fault of ``quadcascade run --inject``,
applied at every receiver of a distributed run on the wall clock (:meth:`RunSpec.impairment
<foundation.runargs.RunSpec.impairment>`), and the impaired position -> attitude link of the
in-process runner (``quadcascade sim`` / ``compare --ref-delay``, ``--ref-loss``) on its tick
clock: a seeded drop decision per input and a fixed delay line. Which inputs a receiver then
accepts is its acceptance window (:mod:`foundation.window`).
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable
from typing import Generic, TypeVar

import numpy as np

T = TypeVar("T")


class Impairment(Generic[T]):
    """Seeded loss and a fixed delay at one receiver.

    :meth:`admit` says whether an arriving input survives (a generator of its own, seeded by
    the run's seed and ``name``, the receiver's (or a number), so every run with the same seed drops the same
    inputs); :meth:`push` / :meth:`due` are a delay line (inputs come out ``delay`` s later, in
    order). With ``loss = 0`` and ``delay = 0`` it is transparent and draws nothing.

    ``clock`` is the wall clock by default; with ``dt`` it counts ticks of ``dt`` s and the
    delay is rounded to whole ticks (the in-process runner's link, on its simulation clock).
    """

    def __init__(self, loss: float = 0.0, delay: float = 0.0, seed: int = 0, name: str | int = "",
                 clock: Callable[[], float] = time.monotonic, *, dt: float | None = None) -> None:
        if not (0.0 <= loss < 1.0):
            raise ValueError(f"loss = {loss!r} must be a probability in [0, 1)")
        if not (math.isfinite(delay) and delay >= 0.0):
            raise ValueError(f"delay = {delay!r} s must be >= 0")
        self.loss = loss
        self.delay = delay if dt is None else round(delay / dt)  #: in the unit of ``clock``
        key = [*name.encode()] if isinstance(name, str) else [name]
        self._rng = np.random.default_rng([seed, *key]) if loss > 0 else None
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
