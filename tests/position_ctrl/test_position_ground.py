"""The ground in the position OCP: declared once (position_ctrl.problem), kept by every strategy."""

from __future__ import annotations

import numpy as np
import pytest

from foundation.config import Config
from foundation.state import PREDICTION_LANDING, hover_state
from model import ground
from position_ctrl import ocp as ocp_mod
from position_ctrl import shooting
from position_ctrl.ocp import PositionOCP
from position_ctrl.problem import LAND_SPEED, PositionProblem
from position_ctrl.solvers import fatrop as fatrop_solver

CFG = Config()
SOLVERS = ("ipopt", "fatrop", "sqp_rti")


def diving(ground_z: float = 0.0, ref_below: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """0.3 m above the ground, falling at 2 m/s; the reference ``ref_below`` below the ground."""
    x0 = hover_state((0.0, 0.0, ground_z - 0.3))
    x0[5] = 2.0
    N = CFG.position.N
    X_ref = np.tile(hover_state((0.0, 0.0, ground_z + ref_below)), (N + 1, 1))
    U_ref = np.tile([CFG.airframe.hover_thrust, 0.0, 0.0, 0.0], (N, 1))
    return x0, X_ref, U_ref


@pytest.mark.parametrize("solver", SOLVERS)
def test_the_predicted_track_stays_above_the_ground(solver: str) -> None:
    """A reference 0.5 m below the ground: without a ground the track goes there; with one it stays above
    the ground (at every node), at any height of the ground."""
    cfg = CFG.position.__class__(solver=solver)
    free = PositionOCP(CFG.airframe, cfg)
    x0, X_ref, U_ref = diving(ref_below=0.5)
    assert free.step(x0, X_ref, U_ref).X[:, 2].max() > 0.4  # the free track goes through the ground
    for gz in (0.0, -3.0):
        grounded = PositionOCP(CFG.airframe, cfg, ground_z=gz)
        x0, X_ref, U_ref = diving(gz, ref_below=0.5)
        pred = grounded.step(x0, X_ref, U_ref)
        assert grounded.info is not None and grounded.info.success, grounded.info
        assert pred.X[1:, 2].max() <= gz + 1e-6, (solver, gz, pred.X[:, 2].max() - gz)


def test_without_a_ground_the_nlp_is_the_one_before_it() -> None:
    """No ground, no rows: the paper's NLP (and so its digests) unchanged; a ground adds N rows z_k <= ground_z."""
    free = shooting.transcribe(PositionProblem(CFG.airframe, CFG.position))
    grounded = shooting.transcribe(PositionProblem(CFG.airframe, CFG.position, 0.5))
    N = CFG.position.N
    assert grounded.g.numel() == free.g.numel() + N
    assert np.all(grounded.ubg[-N:] == 0.5) and np.all(np.isneginf(grounded.lbg[-N:]))
    assert np.array_equal(grounded.ubg[:-N], free.ubg) and np.array_equal(grounded.lbg[:-N], free.lbg)
    _, rows, sign, eq = fatrop_solver.stagewise_layout(N, 13, 4, ground=True)
    assert sorted(rows.tolist()) == list(range(grounded.g.numel())) and len(sign) == len(eq) == len(rows)


@pytest.mark.parametrize("solver", SOLVERS)
def test_landed_the_stage_predicts_the_rest_with_the_motors_idle(solver: str) -> None:
    ocp = PositionOCP(CFG.airframe, CFG.position.__class__(solver=solver), ground_z=0.0)
    x0, X_ref, U_ref = diving()
    x0[2], x0[5] = -0.005, 0.2  # 5 mm above, slow: idle, it touches at 0.37 m/s
    assert np.hypot(x0[5], np.sqrt(2 * CFG.airframe.g * 0.005)) < LAND_SPEED
    pred = ocp.step(x0, X_ref, U_ref, tick=600)
    assert ocp.info is ocp_mod.LANDED and np.all(pred.U == 0.0) and np.all(pred.X == x0) and pred.tick == 600
    x0[5] = 0.6  # too fast to idle: solved
    ocp.step(x0, X_ref, U_ref)
    assert ocp.info is not ocp_mod.LANDED
    X_ref[-1, 2] = -1.0  # the reference leaves the ground within the horizon: solved (the take-off)
    x0[2], x0[5] = 0.0, 0.0
    ocp.step(x0, X_ref, U_ref)
    assert ocp.info is not ocp_mod.LANDED


def test_a_reference_on_the_ground_from_the_next_node_on_is_flagged_a_landing() -> None:
    """PREDICTION_LANDING (the attitude stage's land detector reads it): the rest, and a solve whose reference
    is on the ground from node 1 on (node 0 may still be above: the set point reaches the ground within this
    sample); not a reference that leaves it, nor any prediction without a ground."""
    ocp = PositionOCP(CFG.airframe, CFG.position, ground_z=0.0)
    x0, X_ref, U_ref = diving()
    x0[5] = 0.25
    X_ref[0, 2] = -0.02  # 2 cm above the ground now, on it from the next node
    assert ocp.step(x0, X_ref, U_ref).flags == PREDICTION_LANDING and ocp.info is not ocp_mod.LANDED
    x0[2], x0[5], X_ref[0, 2] = 0.0, 0.0, 0.0  # landed (its reference on the ground): the rest, a landing too
    assert ocp.step(x0, X_ref, U_ref).flags == PREDICTION_LANDING and ocp.info is ocp_mod.LANDED
    X_ref[-1, 2] = -1.0  # it leaves the ground within the horizon: the take-off
    assert ocp.step(x0, X_ref, U_ref).flags == 0
    free = PositionOCP(CFG.airframe, CFG.position)
    x0, X_ref, U_ref = diving()
    assert free.step(x0, X_ref, U_ref).flags == 0


def test_the_idle_touchdown_speed_is_the_free_fall_from_the_state() -> None:
    x = hover_state((0.0, 0.0, -0.05))
    g = CFG.airframe.g
    assert ground.idle_touchdown_speed(x, 0.0, g) == pytest.approx(np.sqrt(2 * g * 0.05))
    x[5] = -0.4  # rising: up and back, as fast as the fall from its peak
    assert ground.idle_touchdown_speed(x, 0.0, g) == pytest.approx(np.sqrt(0.16 + 2 * g * 0.05))
    x[2] = 0.0
    assert ground.idle_touchdown_speed(x, 0.0, g) == 0.0  # on the ground
