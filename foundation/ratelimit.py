"""Rate limits for inputs from outside the run (the ground-station link, docs/gcs.md).

:class:`TokenBucket` allows ``rate`` items a second with bursts of ``burst``; :class:`SourceLimiter`
keeps one bucket per source (at most ``max_sources``; the one heard least recently is forgotten
first) and one bucket for all sources together, so many sources cannot add up to more than the
total. The clock is the caller's (``now``, seconds): the tests drive it, the services pass their
loop's monotonic clock.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable


class TokenBucket:
    """``rate`` tokens a second, at most ``burst`` saved up; starts full at ``now``."""

    __slots__ = ("at", "burst", "rate", "tokens")

    def __init__(self, rate: float, burst: float, now: float) -> None:
        if rate <= 0 or burst < 1:
            raise ValueError(f"a token bucket needs rate > 0 and burst >= 1 (got {rate}, {burst})")
        self.rate, self.burst = float(rate), float(burst)
        self.tokens, self.at = float(burst), now

    def take(self, now: float, n: float = 1.0) -> bool:
        """Take ``n`` tokens if there are (True), else take none (False)."""
        if now > self.at:
            self.tokens = min(self.burst, self.tokens + (now - self.at) * self.rate)
            self.at = now
        if self.tokens >= n:
            self.tokens -= n
            return True
        return False


class SourceLimiter:
    """Per-source buckets (``rate`` / ``burst``) under one total bucket (``total_rate`` / ``total_burst``)."""

    def __init__(self, rate: float, burst: float, total_rate: float, total_burst: float, *,
                 max_sources: int = 64) -> None:
        self.rate, self.burst, self.max_sources = rate, burst, max_sources
        self.total: TokenBucket | None = None
        self._total = (total_rate, total_burst)
        self._sources: OrderedDict[Hashable, TokenBucket] = OrderedDict()
        TokenBucket(rate, burst, 0.0), TokenBucket(total_rate, total_burst, 0.0)  # bad limits: raised here

    def allow(self, source: Hashable, now: float) -> bool:
        """One item from ``source`` at ``now``: within both limits (True, counted against them) or not."""
        sources = self._sources
        bucket = sources.get(source)
        if bucket is None:
            bucket = sources[source] = TokenBucket(self.rate, self.burst, now)
            if len(sources) > self.max_sources:
                sources.popitem(last=False)
        else:
            sources.move_to_end(source)
        if self.total is None:
            self.total = TokenBucket(*self._total, now)
        if not bucket.take(now):
            return False
        return self.total.take(now)

    @property
    def sources(self) -> int:
        """The sources remembered now."""
        return len(self._sources)
