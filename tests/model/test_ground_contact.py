"""The ground's contact model (model.ground): a select after the integrator step, the one definition."""

from __future__ import annotations

import casadi as ca
import numpy as np

from foundation.state import NX, hover_state
from model import ground


def _contact_fn(n: int = NX) -> ca.Function:
    x, xn, gz = ca.MX.sym("x", n), ca.MX.sym("xn", n), ca.MX.sym("gz")
    return ca.Function("contact", [x, xn, gz], [ground.contact(x, xn, gz)])


def test_above_the_ground_the_steps_result_stands_bit_for_bit() -> None:
    """The free path is a select, no arithmetic: every bit of the step's result survives, -0.0 included
    (an SX if_else would add +0.0 and turn -0.0 into +0.0)."""
    f = _contact_fn()
    rng = np.random.default_rng(5)
    for _ in range(200):
        x, xn = rng.standard_normal(NX), rng.standard_normal(NX)
        xn[[0, 3, 7]] = -0.0
        gz = float(xn[ground.Z]) + abs(rng.standard_normal()) + 1e-12  # the ground below the step's end
        out = np.asarray(f(x, xn, gz)).reshape(-1)
        assert out.tobytes() == xn.tobytes()


def test_on_the_ground_the_vehicle_rests_where_the_step_started() -> None:
    f = _contact_fn(NX + 4)  # the motorlag variant's motor states pass through
    x = np.r_[hover_state((1.5, -2.0, -0.01), yaw=0.3), 400.0, 401.0, 402.0, 403.0]
    x[3:6] = (0.2, -0.1, 3.0)
    x[10:13] = (0.5, 0.4, 0.3)
    xn = x + 0.01
    out = np.asarray(f(x, xn, 0.0)).reshape(-1)
    want = np.r_[1.5, -2.0, 0.0, 0.0, 0.0, 0.0, x[6:10], 0.0, 0.0, 0.0, xn[NX:]]
    assert out.tobytes() == want.tobytes()
    at_plane = x.copy()
    at_plane[ground.Z] = 0.0  # exactly on the plane is on the ground
    assert np.asarray(f(x, at_plane, 0.0)).reshape(-1)[ground.VZ] == 0.0


def test_touchdown_speed_is_the_vertical_speed_of_the_last_state_above_the_ground() -> None:
    above, on = hover_state((0, 0, -0.001)), hover_state((0, 0, 0.0))
    above[ground.VZ] = 4.43
    assert ground.touchdown_speed(above, on, 0.0) == 4.43
    assert ground.touchdown_speed(on, on, 0.0) is None  # resting is no touchdown
    assert ground.touchdown_speed(above, above, 0.0) is None  # still flying
    up = above.copy()
    up[ground.VZ] = -0.2  # a touch while climbing (a tilted hop): no speed towards the ground
    assert ground.touchdown_speed(up, on, 0.0) == 0.0
    assert ground.on_ground(on, 0.0) and not ground.on_ground(above, 0.0) and ground.on_ground(above, -1.0)
