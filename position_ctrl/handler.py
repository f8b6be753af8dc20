"""The position stage's side of the wire, without the wire: states in, reference trajectories out.

* **lockstep**: solves for every state whose tick is a multiple of ``ticks_p``; a repeated
  state (a retransmission) gets the cached answer, so the warm start is never disturbed.
* **realtime**: solves from the first state on the h_a grid at or after each position
  sample time; states that arrive while it is due but off the grid are skipped.
"""

from __future__ import annotations

from typing import Literal

from bridge.messages import ReferenceMsg, StateMsg
from position_ctrl.reference import Setpoint
from position_ctrl.stage import PositionStage
from quadcascade.config import Config

Mode = Literal["lockstep", "realtime"]


class PositionHandler:
    def __init__(self, cfg: Config, setpoint: Setpoint, mode: Mode, preview: bool = True) -> None:
        self.cfg = cfg
        self.stage = PositionStage(cfg, setpoint, preview)
        self.mode = mode
        self._next_due = 0
        self._last: ReferenceMsg | None = None
        self.solve_ms: list[float] = []

    def on_state(self, msg: StateMsg) -> ReferenceMsg | None:
        """A reference when this state is one the stage solves for (or re-asks for), else None."""
        if self._last is not None and msg.tick == self._last.tick:
            return self._last  # retransmitted state: same answer
        if self.mode == "lockstep":
            if msg.tick % self.cfg.ticks_p:
                return None
        elif msg.tick < self._next_due or msg.tick % self.cfg.ticks_a:
            return None
        traj = self.stage.step(msg.tick, msg.x)
        self.solve_ms.append(traj.solve_ms)
        self._next_due = (msg.tick // self.cfg.ticks_p + 1) * self.cfg.ticks_p
        self._last = ReferenceMsg(msg.tick, 0, traj.h, traj.x0, traj.X, traj.U, traj.solve_ms)
        return self._last

    def restamp(self, msg: ReferenceMsg, stamp_ns: int) -> ReferenceMsg:
        """The same reference with a new send time (the service stamps just before sending)."""
        return ReferenceMsg(msg.tick, stamp_ns, msg.h, msg.x0, msg.X, msg.U, msg.solve_ms)
