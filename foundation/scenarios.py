"""The paper's scenarios as set-point functions of time (world NED, z down, metres).

* ``hover``: hold the origin (5 s).
* ``step``: hover at the origin; at t = 1 s the set point steps 1 m along +y (5 s), sec. 6.1.
* ``rectangle``: sec. 6.2, a 4 m x 4 m square in the Y-Z plane from hover back to the start.
  Corner timing (the paper does not give it): hover until t = 1 s, then the set point moves
  at a constant 1 m/s along each edge, 4 s per edge -- +y to (0, 4, 0) at 5 s, up (-z) to
  (0, 4, -4) at 9 s, -y to (0, 0, -4) at 13 s, down to the origin at 17 s -- and holds
  there until the end (19 s).
* ``gcs``: starts **landed** at home on the ground (z = 0, motors idle) and waits for the ground
  station: its own set point is home on the ground for the whole run (``--duration``, default
  60 s); a ground station's set points and arming steer it (docs/gcs.md).
* ``hop``: ``gcs`` scripted, without a ground station: starts landed at home; at t = 1 s
  the set point climbs at :data:`HOP_CLIMB` to :data:`HOP_HEIGHT` above home, holds there until
  :data:`HOP_LAND` and descends at :data:`HOP_DESCENT` back onto home (at 8.5 s), where it rests to
  the end (12 s).

The ground (docs/conventions.md, "The ground"): every scenario has one, the plane
``z = ground_z`` (world NED). The paper's scenarios (``hover``, ``step``, ``rectangle``) fly in free air
about an origin the paper puts at no altitude: their ground lies :data:`FREE_AIR_GROUND_Z` = 10 m
below the origin, out of their reach, so the plant evaluates it at every step and never touches it;
``gcs`` and ``hop`` have home on the ground (``ground_z`` = 0) and start there
(:meth:`Scenario.initial_state`), and only they constrain the position stage's track above the
ground (:attr:`Scenario.ground_constraint`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from foundation.config import ConfigError
from foundation.state import hover_state

#: set point function: times (n,) s -> positions (n, 3) m (world NED) and yaws (n,) rad
Setpoint = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


#: m, world NED: the ground of the paper's scenarios, 10 m below their origin (they fly in free air)
FREE_AIR_GROUND_Z = 10.0
#: m, world NED: home on the ground, where the landed scenarios start
HOME_GROUND_Z = 0.0


@dataclass(frozen=True)
class Scenario:
    """A named set-point function with its default duration, its ground and how it starts."""

    name: str
    duration: float  #: s
    setpoint: Setpoint
    description: str
    #: the ground plane's z (world NED, m; the vehicle is above it while z < ground_z)
    ground_z: float = FREE_AIR_GROUND_Z
    landed: bool = False  #: starts at rest on the ground at home, motors idle (else hovering at the origin)
    #: flown from a ground station: the vehicle starts disarmed, holding, and waits for its commands
    #: (else it starts armed and flies the scenario's set points: PX4's MISSION)
    steered: bool = False

    @property
    def ground_constraint(self) -> bool:
        """Does the position stage keep its predicted track above this scenario's ground? Only where
        the ground is near: the scenarios that start on it (in free air the constraint is never active,
        and an inactive inequality still changes IPOPT's and HPIPM's iterates: docs/conventions.md)."""
        return self.landed

    @property
    def near_ground_z(self) -> float | None:
        """The ground the stages keep to (the position stage's constraint, the attitude stage's land
        detector): :attr:`ground_z` where :attr:`ground_constraint` holds, else None (free air)."""
        return self.ground_z if self.ground_constraint else None

    def initial_state(self) -> np.ndarray:
        """The state at tick 0: landed, at rest at home on the ground (level); else hovering at the origin."""
        x = hover_state()
        if self.landed:
            x[2] = self.ground_z
        return x


def _hover(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.atleast_1d(np.asarray(t, dtype=float))
    return np.zeros((t.size, 3)), np.zeros(t.size)


STEP_TIME = 1.0  #: s
STEP_SIZE = 1.0  #: m along +y


def _step(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.atleast_1d(np.asarray(t, dtype=float))
    p = np.zeros((t.size, 3))
    p[:, 1] = np.where(t >= STEP_TIME, STEP_SIZE, 0.0)
    return p, np.zeros(t.size)


RECT_START = 1.0  #: s
RECT_SIDE = 4.0  #: m
RECT_SPEED = 1.0  #: m/s
RECT_CORNERS = np.array([[0, 0, 0], [0, 4, 0], [0, 4, -4], [0, 0, -4], [0, 0, 0]], dtype=float)


def _rectangle(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.atleast_1d(np.asarray(t, dtype=float))
    edge_time = RECT_SIDE / RECT_SPEED
    s = np.clip((t - RECT_START) / edge_time, 0.0, len(RECT_CORNERS) - 1.0)
    i = np.minimum(np.floor(s).astype(int), len(RECT_CORNERS) - 2)
    frac = (s - i)[:, None]
    p = RECT_CORNERS[i] * (1 - frac) + RECT_CORNERS[i + 1] * frac
    return p, np.zeros(t.size)


def _home(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.atleast_1d(np.asarray(t, dtype=float))
    p = np.zeros((t.size, 3))
    p[:, 2] = HOME_GROUND_Z
    return p, np.zeros(t.size)


HOP_START = 1.0  #: s: the set point leaves the ground
HOP_HEIGHT = 1.0  #: m above home
HOP_CLIMB = 0.5  #: m/s
#: m/s: slower than PX4's MPC_LAND_SPEED (0.7 m/s): at 0.5 m/s the set point reaches the ground with the
#: vehicle still 5 cm above it and braking, and it bounced (up to 0.66 m) before it landed
HOP_DESCENT = 0.25
HOP_LAND = 4.5  #: s: the descent starts


def hop_setpoint(descent_start: float = HOP_LAND) -> Setpoint:
    """``hop``'s set point, its descent starting at ``descent_start`` s (``hop`` itself: :data:`HOP_LAND`)."""
    def hop(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        up = np.clip((t - HOP_START) * HOP_CLIMB, 0.0, HOP_HEIGHT)
        down = np.clip((t - descent_start) * HOP_DESCENT, 0.0, HOP_HEIGHT)
        p = np.zeros((t.size, 3))
        p[:, 2] = HOME_GROUND_Z - (up - down)  # NED: up is -z
        return p, np.zeros(t.size)
    return hop


SCENARIOS: dict[str, Scenario] = {
    "hover": Scenario("hover", 5.0, _hover, "hold the origin"),
    "step": Scenario("step", 5.0, _step, "1 m step along y at t = 1 s (paper sec. 6.1)"),
    "rectangle": Scenario("rectangle", 19.0, _rectangle,
                          "4 m x 4 m square in the Y-Z plane at 1 m/s per edge (paper sec. 6.2)"),
    "gcs": Scenario("gcs", 60.0, _home, "landed at home, disarmed, waiting for the ground station",
                    ground_z=HOME_GROUND_Z, landed=True, steered=True),
    "hop": Scenario("hop", 12.0, hop_setpoint(),
                    f"landed at home: take off to {HOP_HEIGHT:g} m at t = {HOP_START:g} s, "
                    f"hover, land from t = {HOP_LAND:g} s at {HOP_DESCENT:g} m/s", ground_z=HOME_GROUND_Z, landed=True),
}


def get(name: str) -> Scenario:
    """The scenario called ``name``, or a ConfigError listing the known ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ConfigError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None
