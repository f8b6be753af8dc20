"""Set points from a ground station: the flight envelope they must keep, and the plan they make.

* :func:`envelope_violation`: why a set point (world NED, m) or a speed (m/s) is outside the
  config's ``[envelope]`` (a box and a speed), naming the bound; None when it is inside.
* :class:`SetpointPlan`: the position stage's set-point function (a
  :data:`foundation.scenarios.Setpoint`). Until a ground station's set point applies it *is* the
  scenario's function (the same values: a run without one computes what it always did); each
  set point applied at a position sample's time ``t0`` starts a straight segment from where the
  plan was at ``t0`` to the new point at the speed it asks (at most the envelope's), holding it
  once there. The scenario's function is then left behind: the ground station steers.

Time is the simulation's, in seconds of whole ticks (the caller applies a set point at the first
of its samples at or after the tick the set point carries).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from foundation.config import Envelope
from foundation.scenarios import Setpoint


def envelope_violation(env: Envelope, p: Sequence[float] | np.ndarray, speed: float | None = None) -> str | None:
    """Why the set point ``p`` (m, world NED) or ``speed`` (m/s, None: the envelope's) is outside
    ``env``, naming the bound of ``[envelope]``, short enough for a STATUSTEXT with a prefix: e.g.
    ``"x = 12 m above box_max[0] = 10"``; None if inside."""
    for i, axis in enumerate("xyz"):
        v = float(p[i])
        if not math.isfinite(v):
            return f"{axis} = {v} is not a number"
        if v < env.box_min[i]:
            return f"{axis} = {v:.3g} m below box_min[{i}] = {env.box_min[i]:g}"
        if v > env.box_max[i]:
            return f"{axis} = {v:.3g} m above box_max[{i}] = {env.box_max[i]:g}"
    if speed is not None and (not math.isfinite(speed) or speed > env.speed):
        return f"{speed:.3g} m/s above speed = {env.speed:g} m/s"
    return None


@dataclass(frozen=True)
class Segment:
    """From ``start`` at ``t0`` (s) straight to ``goal`` (m, world NED) at ``speed`` (m/s), yaw ``yaw`` (rad)."""

    t0: float
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    yaw: float
    speed: float


class SetpointPlan:
    """The scenario's set points, then the ground station's (see the module docstring)."""

    def __init__(self, scenario: Setpoint) -> None:
        self.scenario = scenario
        self.segments: list[Segment] = []

    def at(self, t: float) -> tuple[np.ndarray, float]:
        """The set point (position (3,), yaw) at time ``t``."""
        p, yaw = self(np.array([t]))
        return p[0], float(yaw[0])

    def apply(self, t0: float, goal: Sequence[float] | np.ndarray, yaw: float, speed: float) -> None:
        """A new set point from time ``t0`` (not before the last one's; ``yaw`` NaN: keep the yaw)."""
        if self.segments and t0 < self.segments[-1].t0:
            raise ValueError(f"a set point from t = {t0:g} s, before the last one's {self.segments[-1].t0:g} s")
        start, yaw0 = self.at(t0)
        self.segments.append(Segment(t0, (float(start[0]), float(start[1]), float(start[2])),
                                     (float(goal[0]), float(goal[1]), float(goal[2])),
                                     yaw0 if not math.isfinite(yaw) else float(yaw), float(speed)))

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        segs = self.segments
        if not segs or t.max() < segs[0].t0:
            return self.scenario(t)
        p, yaw = self.scenario(t)
        p, yaw = np.array(p, dtype=float), np.array(yaw, dtype=float)
        for i, s in enumerate(segs):
            end = segs[i + 1].t0 if i + 1 < len(segs) else math.inf
            sel = (t >= s.t0) & (t < end)
            if not sel.any():
                continue
            start, goal = np.array(s.start), np.array(s.goal)
            dist = float(np.linalg.norm(goal - start))
            frac = np.ones(int(sel.sum())) if dist == 0.0 else np.minimum(1.0, s.speed * (t[sel] - s.t0) / dist)
            p[sel] = start + frac[:, None] * (goal - start)
            yaw[sel] = s.yaw
        return p, yaw

