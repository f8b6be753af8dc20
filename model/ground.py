"""The ground under the vehicle: a contact model beside the one model (eq. 3), written once in CasADi.

The ground is the plane ``z = ground_z`` of the world frame (NED, z down: the vehicle is above
the ground while ``z < ground_z``). It acts **after** each integrator step, on the step's result,
never inside the ODE: the plant integrates eq. 3 over the step (RK4, :func:`model.quadrotor.rk4`)
as it always has, and :func:`contact` then decides from that result alone:

* the step ends at or below the ground (``z_next >= ground_z``): the vehicle is **on the ground**.
  It rests where the step started (``x, y`` of the step's start: the friction holds it), at
  ``z = ground_z``, with no velocity (the vertical speed is removed by the contact, the
  horizontal by the friction), its attitude held (the quaternion of the step's start: it stands
  on its legs) and no angular rate. A vehicle at rest whose thrust (its vertical component) is
  below its weight, motors idle included, therefore stays put, bit for bit;
* otherwise the step's result stands untouched (the same bits: :func:`contact` selects by a
  branch, ``if_else`` short-circuited, no arithmetic on the free path). A vehicle at rest lifts
  off at the first step whose thrust exceeds its weight (the step then ends above the ground).

Because the contact is a pure function of the step's start, the step's result and ``ground_z``,
it is deterministic and composes with any integrator of fixed steps: the built-in plant
(:mod:`plant.simulator`) and the generated FMU (:mod:`plant.fmu.build`) both wrap their own step
of eq. 3 by :func:`with_ground`, the one definition, so they touch down and rest alike, and a
ground that is never reached leaves a trajectory exactly as it was without one. The rows after
eq. 3's 13 (the ``motorlag_gyro`` motor states) are the step's, untouched: the motors spin on.

The touchdown speed (the verdict's ``hard_landing``, docs/verdicts.md) is measured from the states
by :func:`touchdown_speed`: the vertical speed of the last state above the ground before one on it.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from foundation.state import NX, Q, V, W

GROUND_PARAM = "ground_z"  #: the name of the ground's height as a parameter (the generated FMU's)
Z = 2  #: the state's row of z (world NED, down)
VZ = V.start + 2  #: the state's row of the vertical velocity (down)


def contact(x: ca.MX, x_next: ca.MX, ground_z: ca.MX) -> ca.MX:
    """The state after a step from ``x`` that the integrator ended at ``x_next``, with the ground at ``ground_z``.

    On the ground (``x_next[z] >= ground_z``): ``(x[0], x[1], ground_z, 0, 0, 0, q of x, 0, 0, 0)``
    followed by ``x_next``'s rows after the 13th; else ``x_next`` itself (selected, not computed).
    """
    n = x_next.numel()
    rest = [x_next[NX:n]] if n > NX else []
    resting = ca.vertcat(x[0:2], ground_z, ca.MX.zeros(V.stop - V.start), x[Q], ca.MX.zeros(W.stop - W.start), *rest)
    return ca.if_else(x_next[Z] >= ground_z, resting, x_next, True)


def with_ground(step: ca.Function, name: str) -> ca.Function:
    """``step(x, *rest) -> x_next`` (one fixed integrator step) with the ground:
    ``name(x, *rest, ground_z) -> contact(x, step(x, *rest), ground_z)``."""
    args = [ca.MX.sym(step.name_in(i), step.sparsity_in(i)) for i in range(step.n_in())]
    gz = ca.MX.sym("ground_z")
    x_next = step(*args)
    return ca.Function(name, [*args, gz], [contact(args[0], x_next, gz)],
                       [*(step.name_in(i) for i in range(step.n_in())), "ground_z"], ["x_next"])


def on_ground(x: np.ndarray, ground_z: float) -> bool:
    """Is the state ``x`` on the ground (at or below the plane ``z = ground_z``)?"""
    return bool(x[Z] >= ground_z)


def idle_touchdown_speed(x: np.ndarray, ground_z: float, g: float) -> float:
    """How fast the vehicle in state ``x`` would touch the ground ``ground_z`` with its motors idle (a free
    fall under ``g``, m/s^2): ``sqrt(vz^2 + 2 g h)`` from the height ``h`` above it (an upward speed rises
    first and falls back as fast); 0 on the ground. The land detectors of both stages weigh it."""
    if on_ground(x, ground_z):
        return 0.0
    vz, height = float(x[VZ]), ground_z - float(x[Z])
    return math.sqrt(vz * vz + 2.0 * g * height)


def touchdown_speed(x_before: np.ndarray, x_after: np.ndarray, ground_z: float) -> float | None:
    """The touchdown speed (m/s) of a step from ``x_before`` (above the ground) to ``x_after`` (on it):
    the vertical speed of ``x_before`` towards the ground (at most ``g dt`` below the speed at the
    contact, within the step); None if the step is no touchdown."""
    if on_ground(x_after, ground_z) and not on_ground(x_before, ground_z):
        return max(0.0, float(x_before[VZ]))
    return None
