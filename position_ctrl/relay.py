"""The position handler on the wires: what the position service's routes call.

:class:`PositionRelay` decodes the states the bridge relays and its run-control messages, hands
them to :class:`position_ctrl.handler.PositionHandler` (which decides), publishes its references,
watches the bridge, and at the end publishes the record (``position.json``) and writes the
predictions it sent (``position.npz``: ``ticks``, ``h``, ``solve_ms``, ``flags``, ``X`` (k, N+1, 13),
one per position sample; what ``flight.mcap`` shows of this stage).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bridge.messages import ControlMsg, SetpointMsg, StateMsg, encode, try_decode
from foundation import service
from foundation.record import Column
from foundation.runtime import Outcome, Runtime
from foundation.state import NX, Prediction
from foundation.stats import summary
from position_ctrl.handler import PositionHandler


class PositionRelay:
    """Between the links and the handler. ``put_*``: Zenoh publishers."""

    def __init__(self, rt: Runtime, h: PositionHandler, planned: int, put_reference: Callable[[bytes], Any],
                 put_metrics: Callable[[bytes], Any]) -> None:
        self.rt, self.h, self.planned, self.counter = rt, h, planned, h.counter
        self.put_reference, self.put_metrics = put_reference, put_metrics
        self.bridge = service.PeerWatch(rt.spec.peer_timeout + service.DOWNSTREAM_GRACE_S,
                                        "the bridge never relayed a state",
                                        "no state from the bridge",
                                        "is it running, and the plant sending it telemetry?")
        out = rt.spec.out
        self._spill = None if out is None else out / ".position.predictions.f64"
        self.predictions: Column | None = None  #: tick, h, solve_ms, flags, X: one row per prediction sent
        self._recorded = -1  #: the newest tick recorded (a re-sent answer to a re-sent state is no new row)

    def record(self, pred: Prediction) -> None:
        """Keep ``pred`` for ``position.npz`` (after it was sent; bounded memory: spilled to the results folder),
        once: the same answer sent again to a retransmitted state is not recorded again."""
        if pred.tick <= self._recorded:
            return
        self._recorded = pred.tick
        if self.predictions is None:
            if self._spill is not None:
                self._spill.parent.mkdir(parents=True, exist_ok=True)
            self.predictions = Column(4 + pred.X.size, self._spill)
            self.rt.closing(self.predictions.close)
        if 4 + pred.X.size == self.predictions.width:  # N is the config's: always the same
            self.predictions.append(np.concatenate(((pred.tick, pred.h, pred.solve_ms, pred.flags), pred.X.ravel())))

    def save(self, path: Path) -> None:
        """``position.npz`` of the predictions sent (none: empty arrays)."""
        rows = self.predictions.array() if self.predictions is not None else np.empty((0, 4))
        n1 = (rows.shape[1] - 4) // NX
        tmp = path.with_name(path.stem + ".tmp.npz")
        np.savez_compressed(tmp, ticks=rows[:, 0].astype(np.int64), h=rows[:, 1], solve_ms=rows[:, 2],
                            flags=rows[:, 3].astype(np.int64), X=rows[:, 4:].reshape(len(rows), n1, NX))
        tmp.replace(path)

    def on_controls(self, batch: Sequence[bytes]) -> None:
        """The run-control messages relayed by the bridge: the first that fits this run ends it (the others counted)."""
        for data in batch:
            msg = try_decode(data, self.counter, ControlMsg)
            if msg is not None:
                why = self.h.end_fits(msg, self.planned)
                if why is None:
                    self.rt.end(msg.text)
                else:
                    self.counter.reject("control", why)

    def on_setpoints(self, batch: Sequence[bytes]) -> None:
        """The ground station's set points, as the vehicle accepted them: the handler keeps each for its sample."""
        for data in batch:
            msg = try_decode(data, self.counter, SetpointMsg)
            if msg is not None:
                self.h.on_setpoint(msg)

    def on_states(self, batch: Sequence[bytes]) -> None:
        """Every state, in order (the acceptance window decides, not the newest arrival)."""
        self.bridge.seen()
        msgs = [m for m in (try_decode(d, self.counter, StateMsg) for d in batch) if m is not None]
        for msg in self.h.answerable(msgs):
            pred = self.h.on_state(msg)
            if pred is not None:
                self.put_reference(encode(pred.restamped(service.now_ns())))
                self.record(pred)

    def finish(self, end: Outcome) -> int:
        h, out = self.h, self.rt.spec.out
        if out is not None:  # before the summary: the recorder reads it once the summary is out
            self.save(out / "position.npz")
        stats = {"service": "position", "mode": h.mode, "solve_ms": summary(h.solve_ms),
                 "solves": len(h.solve_ms), "solver_failures": h.solver_failures,
                 "overruns": h.overruns, "events": h.events, "rejected": self.counter.counts(),
                 "setpoints": h.setpoints,
                 "host": self.rt.host_record()}
        service.publish_summary(self.put_metrics, self.rt.spec, "position", stats)
        self.rt.log(f"stopping ({end.reason}); {len(h.solve_ms)} solves, {h.solver_failures} not converged, "
                    f"{h.overruns} overruns")
        return 0
