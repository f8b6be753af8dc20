"""The position stage (eq. 5-7) on fixed problems, without a network."""

from __future__ import annotations

import numpy as np
import pytest

from foundation.config import Config
from foundation.scenarios import get
from foundation.state import Prediction, hover_state
from model import quadrotor
from position_ctrl.ocp import PositionOCP
from position_ctrl.problem import SolverError
from position_ctrl.reference import reference_trajectory
from quadcascade import cosim, metrics


@pytest.fixture(scope="module")
def ocp(cfg: Config) -> PositionOCP:
    """IPOPT, the paper's solver, named since the default is the real-time iteration (test_sqp_rti.py)."""
    icfg = cfg.replace(position={"solver": "ipopt"})
    return PositionOCP(icfg.airframe, icfg.position)


@pytest.fixture(scope="module")
def fatrop_ocp(cfg: Config) -> PositionOCP:
    fcfg = cfg.replace(position={"solver": "fatrop"})
    return PositionOCP(fcfg.airframe, fcfg.position)


def test_hover_reference_from_hover_gives_hover(ocp: PositionOCP, cfg: Config) -> None:
    ocp.reset()
    X_ref, U_ref = reference_trajectory(get("hover").setpoint, 0.0, 30, 0.3, cfg.airframe)
    sol = ocp.step(hover_state(), X_ref, U_ref)
    assert ocp.info is not None and ocp.info.success
    np.testing.assert_allclose(sol.U, U_ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(sol.X[:, quadrotor.P], 0.0, atol=1e-6)


def test_step_solution_is_dynamically_consistent_and_within_motor_limits(ocp: PositionOCP, cfg: Config) -> None:
    ocp.reset()
    X_ref, U_ref = reference_trajectory(get("step").setpoint, 0.9, 30, 0.3, cfg.airframe)
    sol = ocp.step(hover_state(), X_ref, U_ref)
    assert ocp.info is not None and ocp.info.success, ocp.info
    f = quadrotor.rk4(quadrotor.dynamics(cfg.airframe), 0.3)
    for k in range(30):
        np.testing.assert_allclose(np.asarray(f(sol.X[k], sol.U[k], np.zeros(3))).ravel(), sol.X[k + 1],
                                   atol=1e-7)
        assert quadrotor.motor_limit_excess(cfg.airframe, sol.U[k]) < 1e-6
    assert sol.X[-1, 1] == pytest.approx(1.0, abs=0.02)  # the prediction reaches the target
    assert sol.X[2, 1] > 0.05  # and moves towards it early (preview)


def test_warm_start_needs_fewer_iterations(ocp: PositionOCP, cfg: Config) -> None:
    ocp.reset()
    sp = get("step").setpoint
    X_ref, U_ref = reference_trajectory(sp, 0.9, 30, 0.3, cfg.airframe)
    cold = ocp.step(hover_state(), X_ref, U_ref)
    cold_info = ocp.info
    X_ref2, U_ref2 = reference_trajectory(sp, 1.2, 30, 0.3, cfg.airframe)
    ocp.step(cold.X[1], X_ref2, U_ref2)
    warm_info = ocp.info
    assert cold_info is not None and warm_info is not None
    assert warm_info.success and warm_info.iterations < cold_info.iterations


def test_nan_state_is_rejected(ocp: PositionOCP, cfg: Config) -> None:
    X_ref, U_ref = reference_trajectory(get("hover").setpoint, 0.0, 30, 0.3, cfg.airframe)
    x = hover_state()
    x[3] = np.nan
    with pytest.raises(SolverError, match="not 13 finite numbers"):
        ocp.step(x, X_ref, U_ref)
    with pytest.raises(SolverError, match="reference shapes"):
        ocp.step(hover_state(), X_ref[:5], U_ref)


def test_no_preview_reference_is_constant(cfg: Config) -> None:
    X_ref, _ = reference_trajectory(get("step").setpoint, 0.9, 30, 0.3, cfg.airframe, preview=False)
    assert np.all(X_ref[:, 1] == 0.0)
    X_ref, _ = reference_trajectory(get("step").setpoint, 0.9, 30, 0.3, cfg.airframe, preview=True)
    assert X_ref[0, 1] == 0.0 and np.all(X_ref[1:, 1] == 1.0)


def _cold_then_warm(ocp: PositionOCP, cfg: Config) -> list[Prediction]:
    """The step problem from hover at t = 0.9 s, then warm-started from its X[1] at t = 1.2 s."""
    ocp.reset()
    sp = get("step").setpoint
    out = []
    x = hover_state()
    for t in (0.9, 1.2):
        X_ref, U_ref = reference_trajectory(sp, t, 30, 0.3, cfg.airframe)
        out.append(ocp.step(x, X_ref, U_ref))
        assert ocp.info is not None and ocp.info.success, (ocp.problem.cfg.solver, ocp.info)
        x = out[-1].X[1]
    return out


def test_fatrop_solves_the_same_ocp_as_ipopt(ocp: PositionOCP, fatrop_ocp: PositionOCP, cfg: Config) -> None:
    """fatrop gets the NLP in its stage-wise layout; the solution, mapped back, is IPOPT's."""
    (ip_cold, ip_warm), (fa_cold, fa_warm) = _cold_then_warm(ocp, cfg), _cold_then_warm(fatrop_ocp, cfg)
    np.testing.assert_allclose(fa_cold.U[0], ip_cold.U[0], rtol=0, atol=1e-8)
    np.testing.assert_allclose(fa_cold.X[:, quadrotor.P], ip_cold.X[:, quadrotor.P], rtol=0, atol=1e-6)
    np.testing.assert_allclose(fa_cold.U, ip_cold.U, rtol=0, atol=1e-5)
    # warm-started from each solver's own previous solution: equal to the solvers' tolerances
    np.testing.assert_allclose(fa_warm.U[0], ip_warm.U[0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(fa_warm.X[:, quadrotor.P], ip_warm.X[:, quadrotor.P], rtol=0, atol=1e-5)


@pytest.mark.slow
def test_fatrop_flies_the_step_like_ipopt(cfg: Config) -> None:
    step = get("step")
    runs = {s: cosim.run(cfg.replace(position={"solver": s}), step, "cascade") for s in ("ipopt", "fatrop")}
    mse = {s: metrics.mse_cm2(r.X[:, 0:3], r.P_ref) for s, r in runs.items()}
    assert mse["fatrop"] == pytest.approx(mse["ipopt"], rel=1e-4), mse
    assert np.abs(runs["fatrop"].X[:, quadrotor.P] - runs["ipopt"].X[:, quadrotor.P]).max() < 1e-4
    assert runs["fatrop"].motor_limit_violations == 0 and runs["fatrop"].qp_failures == 0
