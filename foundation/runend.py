"""The end of a run: when a receiver takes a run-control word (complete / failed) for the run it flies.

The plant says how the run ended (``bridge.messages.ControlMsg`` on the exact wire; on a
standard wire the receivers read one from the last state or a POWEROFF heartbeat). Anyone on
the network could send such a word, so a receiver takes it only if it fits the run as the
receiver knows it: :func:`control_fits`, a pure function of ticks.
"""

from __future__ import annotations

from typing import Protocol


class RunEnd(Protocol):
    """What a run-control word says (``bridge.messages.ControlMsg`` is one): the sender's tick when
    it sent it, the run's planned number of ticks as the sender knows it, and whether the run is
    complete (else: failed)."""

    @property
    def tick(self) -> int: ...

    @property
    def planned(self) -> int: ...

    @property
    def complete(self) -> bool: ...


def control_fits(msg: RunEnd, planned: int, newest_tick: int | None, slack_ticks: int,
                 horizon: int | None = None) -> str | None:
    """Why a run-control word does not fit the run the receiver is flying (None if it does).

    ``planned`` is the run's planned number of ticks, ``newest_tick`` the newest input tick the
    receiver has accepted (None if none yet), ``slack_ticks`` its acceptance window and
    ``horizon`` the latest tick its clock allows now (default ``newest_tick + slack_ticks``).
    A completion must be at the planned end of the run, and any word near the states seen.
    """
    text = "run complete" if msg.complete else "run failed"
    if msg.planned != planned:
        return f"{text}: planned {msg.planned} ticks, this run has {planned}"
    if msg.complete and msg.tick != planned:
        return f"{text} at tick {msg.tick}, but the run ends at tick {planned}"
    seen = -1 if newest_tick is None else newest_tick
    hi = seen + slack_ticks if horizon is None else max(horizon, seen + slack_ticks)
    if not seen - slack_ticks <= msg.tick <= hi:
        return f"{text} at tick {msg.tick}, but the newest state here is tick {seen}"
    return None
