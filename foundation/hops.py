"""Where the control latency of the 500 Hz loop goes: per-hop timing of realtime runs.

Every state the plant publishes and every command that answers it cross six hops:

    plant step | plant encode | plant send | wire + wake-up | attitude decode | attitude compute |
    attitude encode | attitude send | wire + wake-up | plant decode

Each side times its own hops with the monotonic clock and records, per tick, how long after the
state's stamp (wall clock, taken when the plant starts the step) the datagram was in its hands
(``arrive``). The two wire hops are what is left of those ``arrive`` times once the sender's own
hops are taken off, so they hold the kernel's delivery and the receiver's wake-up (the time from
the datagram being queued to the receiver's ``select`` returning and the receive call done).
The hops of one command add up to its control latency (the plant's ``latency_ms.control``).

The services record rows with :class:`HopLog` (bounded memory: :class:`foundation.record.Column`
spills to the results folder) and save them as ``<service>.hops.npz``; :func:`breakdown` joins
the plant's and the attitude stage's rows by tick (``quadcascade.recorder`` puts it in
``metrics.json`` as ``hops_us``; ``quadcascade bench-wire`` prints it).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from foundation.record import Column
from foundation.stats import summary

#: the plant's rows per state sent: tick, then us spent integrating, encoding and sending it
PLANT_OUT = ("tick", "step", "encode", "send")
#: the plant's rows per command received: tick, us from the state's stamp to the datagram received, decode us
PLANT_IN = ("tick", "arrive", "decode")
#: the attitude stage's rows per command sent: tick, us from the state's stamp to the stage awake with the
#: datagram read, then us decoding, computing (resampling + RTI), encoding and sending the command
ATTITUDE = ("tick", "arrive", "decode", "compute", "encode", "send")
#: the hops of :func:`breakdown`, in the order a state and its command cross them
HOPS = ("plant step", "plant encode", "plant send", "wire + wake-up to attitude", "attitude decode",
        "attitude compute", "attitude encode", "attitude send", "wire + wake-up to plant", "plant decode", "total")


class HopLog:
    """Rows of one of the layouts above (``names``), in bounded memory; saved as an ``.npz``."""

    def __init__(self, names: tuple[str, ...], spill: Path | None = None) -> None:
        self.names = names
        self._col = Column(len(names), spill)

    @property
    def rows(self) -> int:
        return self._col.rows

    def add(self, *values: float) -> None:
        self._col.append(values)  # numpy converts the row as it stores it

    def save(self, path: Path) -> None:
        """Write the rows as ``path`` (one array per column name), then drop the spill file."""
        data = self._col.array()
        cols: dict[str, Any] = {n: data[:, i] for i, n in enumerate(self.names)}
        np.savez(path, **cols)
        self._col.close()

    def close(self) -> None:
        self._col.close()


def _load(path: Path, names: tuple[str, ...]) -> dict[int, np.ndarray] | None:
    try:
        with np.load(path) as z:
            cols = [np.asarray(z[n], dtype=float) for n in names]
    except (OSError, KeyError, ValueError):
        return None
    rows = np.column_stack(cols) if cols and cols[0].size else np.empty((0, len(names)))
    return {int(r[0]): r[1:] for r in rows}  # a re-sent or repeated tick: the last row


def breakdown(folder: Path) -> dict[str, dict[str, float | int | None]] | None:
    """Per-hop summaries (us) over the commands both sides timed, from ``plant.hops.npz`` and
    ``attitude.hops.npz`` in ``folder``; None if either file is missing (lockstep runs have none)."""
    out_rows = _load(folder / "plant.hops.npz", PLANT_OUT)
    in_rows = _load(folder / "plant.in.hops.npz", PLANT_IN)
    att_rows = _load(folder / "attitude.hops.npz", ATTITUDE)
    if out_rows is None or in_rows is None or att_rows is None:
        return None
    ticks = sorted(set(out_rows) & set(in_rows) & set(att_rows))
    hops: dict[str, list[float]] = {h: [] for h in HOPS}
    for k in ticks:
        step, enc, snd = out_rows[k]
        arrive, dec = in_rows[k]
        a_arrive, a_dec, a_comp, a_enc, a_snd = att_rows[k]
        a_done = a_arrive + a_dec + a_comp + a_enc + a_snd
        for name, v in zip(HOPS, (step, enc, snd, a_arrive - step - enc - snd, a_dec, a_comp, a_enc, a_snd,
                                  arrive - a_done, dec, arrive + dec), strict=True):
            hops[name].append(v)
    return {h: summary(v) for h, v in hops.items()}
