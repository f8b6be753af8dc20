"""The position stage's real-time iteration (issue 11): the compiled SQP-RTI against IPOPT and itself.

Accuracy only: its speed is measured by ``quadcascade bench`` (docs/solvers.md), never asserted here.
"""

from __future__ import annotations

import numpy as np
import pytest

from foundation import scenarios
from foundation.config import Config
from foundation.scenarios import get
from foundation.state import hover_state
from model import quadrotor
from position_ctrl.ocp import PositionOCP
from position_ctrl.problem import PositionProblem
from position_ctrl.reference import reference_trajectory
from position_ctrl.solvers import sqp_rti
from quadcascade import cosim, metrics

RTI = Config().replace(position={"solver": "sqp_rti"})
PROBLEM = PositionProblem(RTI.airframe, RTI.position)
IPOPT_TIGHT = Config().replace(position={"solver": "ipopt", "tol": 1e-12})


def moving_state() -> np.ndarray:
    x = hover_state() + np.r_[0.3, -0.2, 0.1, 0.5, 0.0, -0.3, 0.0, 0.05, -0.03, 0.1, 0.5, -0.4, 0.2]
    x[quadrotor.Q] /= np.linalg.norm(x[quadrotor.Q])
    return x


def problems() -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """Fixed OCPs (x0, X_ref, U_ref): the step seen by the horizon, a moving vehicle on the rectangle,
    and a climb of 2 m with 1 m sideways that drives motors against both limits of the box."""
    af = RTI.airframe
    out = []
    X_ref, U_ref = reference_trajectory(get("step").setpoint, 0.9, 30, 0.3, af)
    out.append(("step", hover_state(), X_ref, U_ref))
    X_ref, U_ref = reference_trajectory(get("rectangle").setpoint, 2.0, 30, 0.3, af)
    out.append(("rectangle", moving_state(), X_ref, U_ref))
    X_ref = np.tile(hover_state(), (31, 1))
    X_ref[:, quadrotor.P] = [0.0, 1.0, -2.0]
    out.append(("climb", hover_state(), X_ref, np.tile(quadrotor.hover_control(af), (30, 1))))
    return out


PROBLEMS = problems()


@pytest.fixture(scope="module")
def rti() -> PositionOCP:
    return PositionOCP(RTI.airframe, RTI.position)


def iterate(ocp: PositionOCP, x0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray,
            n: int) -> tuple[np.ndarray, np.ndarray, list[sqp_rti.IterationReport]]:
    assert isinstance(ocp.solver, sqp_rti.Solver)
    X, U = X_ref.copy(), U_ref.copy()
    X[0] = x0
    reports = []
    for _ in range(n):
        X, U, rep = ocp.solver.iterate(x0, X_ref, U_ref, X, U)
        reports.append(rep)
    return X, U, reports


@pytest.mark.parametrize("name", [p[0] for p in PROBLEMS])
def test_iterated_rti_converges_to_the_ipopt_solution(rti: PositionOCP, name: str) -> None:
    _, x0, X_ref, U_ref = next(p for p in PROBLEMS if p[0] == name)
    ipopt = PositionOCP(IPOPT_TIGHT.airframe, IPOPT_TIGHT.position)
    full = ipopt.step(x0, X_ref, U_ref)
    assert ipopt.info is not None and ipopt.info.success
    X, U, reports = iterate(rti, x0, X_ref, U_ref, 60)
    assert all(r.accepted for r in reports)
    assert reports[-1].step < 1e-10 and reports[-1].defect < 1e-10
    np.testing.assert_allclose(X, full.X, rtol=0, atol=1e-8)
    np.testing.assert_allclose(U, full.U, rtol=0, atol=1e-8 * np.abs(full.U).max())
    if name == "climb":  # the motor box binds: the boxed QP was needed and IPOPT's solution is at both limits
        s = (quadrotor.inverse_drive_map(RTI.airframe) @ full.U.T) / RTI.airframe.omega_max**2
        assert s.max() > 1 - 1e-6 and s.min() < 1e-6
        assert any(r.qp == "box" for r in reports)
    else:
        assert reports[-1].qp == "free"


def test_one_rti_step_is_not_yet_the_solution(rti: PositionOCP) -> None:
    """The iterations above do real work: a single step from the reference leaves a dynamics defect."""
    _, x0, X_ref, U_ref = PROBLEMS[1]
    _, _, reports = iterate(rti, x0, X_ref, U_ref, 1)
    assert reports[0].accepted and reports[0].defect > 1e-3


@pytest.mark.parametrize("which", ["step", "step_free"])
def test_compiled_step_equals_casadi_evaluating_the_same_function(which: str) -> None:
    """The generated C against CasADi evaluating the function it was generated from. Not to the bit:
    CasADi's own HPIPM call declares every variable bounded and uses the square-root Riccati
    recursion, the generated one only the real bounds and the classical recursion (sqp_rti.HPIPM_FIELDS),
    so the two interior point methods stop at different points within their tolerance (1e-8)."""
    fns = sqp_rti.build_functions(PROBLEM)
    compiled = getattr(sqp_rti.compile_functions(PROBLEM), which)
    fn = getattr(fns, which)
    for _, x0, X_ref, U_ref in PROBLEMS:
        Xh, Uh = X_ref.copy(), U_ref.copy()
        Xh[0] = x0
        args = (x0, Xh.T, Uh.T, X_ref.T, U_ref.T)
        want = [np.asarray(o).ravel(order="F") for o in fn(*args)]
        got = compiled(*args)
        for w, g in zip(want[:4], got[:4], strict=True):  # X, U and their shifts
            np.testing.assert_allclose(g, w, rtol=0, atol=1e-8 * max(1.0, np.abs(w).max()))


def test_free_qp_shortcut_is_the_boxed_qps_solution(rti: PositionOCP) -> None:
    """Where the QP without the motor box stays inside it, the boxed QP (HPIPM with the bounds) agrees."""
    c = sqp_rti.compile_functions(PROBLEM)
    _, x0, X_ref, U_ref = PROBLEMS[0]
    Xh, Uh = X_ref.copy(), U_ref.copy()
    Xh[0] = x0
    args = (x0, Xh.T, Uh.T, X_ref.T, U_ref.T)
    free = [o.copy() for o in c.step_free(*args)]
    boxed = c.step(*args)
    assert free[4][sqp_rti.BOX_EXCESS] == 0.0
    np.testing.assert_allclose(boxed[0], free[0], rtol=0, atol=1e-7)
    np.testing.assert_allclose(boxed[1], free[1], rtol=0, atol=1e-7 * np.abs(free[1]).max())


def test_cold_start_converges_then_one_iteration_per_sample() -> None:
    ocp = PositionOCP(RTI.airframe, RTI.position)
    _, x0, X_ref, U_ref = PROBLEMS[1]
    first = ocp.step(x0, X_ref, U_ref)
    assert ocp.info is not None and ocp.info.success and ocp.info.iterations > 3
    assert isinstance(ocp.solver, sqp_rti.Solver) and ocp.solver.last_report is not None
    assert ocp.solver.last_report.step <= RTI.position.tol
    ocp.step(first.X[1], X_ref, U_ref)
    assert ocp.info.success and ocp.info.iterations == 1
    several = PositionOCP(RTI.airframe, RTI.replace(position={"sqp_iter": 3, "tol": 1e-300}).position)
    several.step(x0, X_ref, U_ref)
    several.step(first.X[1], X_ref, U_ref)
    assert several.info is not None and several.info.iterations == 3


def test_a_refused_iteration_publishes_the_shifted_previous_solution(monkeypatch: pytest.MonkeyPatch) -> None:
    ocp = PositionOCP(RTI.airframe, RTI.position)
    _, x0, X_ref, U_ref = PROBLEMS[0]
    first = ocp.step(x0, X_ref, U_ref)
    monkeypatch.setattr(sqp_rti, "QP_RESIDUAL_TOL", -1.0)  # every QP solution is now refused
    second = ocp.step(first.X[1], X_ref, U_ref, tick=300)
    assert ocp.info is not None and not ocp.info.success and ocp.info.iterations == 0
    assert "fallback to the shifted previous solution" in ocp.info.status and "linearised dynamics" in ocp.info.status
    np.testing.assert_array_equal(second.X[:-1], first.X[1:])
    np.testing.assert_array_equal(second.U[:-1], first.U[1:])
    np.testing.assert_array_equal(second.U[-1], first.U[-1])
    assert second.tick == 300 and np.array_equal(second.x0, first.X[1])
    third = ocp.step(second.X[1], X_ref, U_ref, tick=600)  # and shifts on from there
    np.testing.assert_array_equal(third.X[:-1], second.X[1:])


def test_rejects_bad_input(rti: PositionOCP) -> None:
    from position_ctrl.problem import SolverError

    _, x0, X_ref, U_ref = PROBLEMS[0]
    bad = x0.copy()
    bad[3] = np.nan
    with pytest.raises(SolverError, match="13 finite numbers"):
        rti.step(bad, X_ref, U_ref)
    with pytest.raises(SolverError, match="reference shapes"):
        rti.step(x0, X_ref[:-1], U_ref)


@pytest.mark.parametrize("scenario", ["step", "rectangle"])
def test_closed_loop_tracks_as_ipopt_does(scenario: str) -> None:
    """The cascade with the RTI flies the scenario as with IPOPT: MSE within 1 %, trajectories within 1 cm."""
    duration = 5.0 if scenario == "step" else 8.0
    runs = {s: cosim.run(Config().replace(position={"solver": s}), scenarios.get(scenario), "cascade",
                         duration=duration) for s in ("ipopt", "sqp_rti")}
    mse = {s: metrics.mse_cm2(r.X[:, 0:3], r.P_ref) for s, r in runs.items()}
    assert mse["ipopt"] > 1.0  # the scenario really moves the vehicle
    assert abs(mse["sqp_rti"] / mse["ipopt"] - 1) < 0.01
    assert metrics.max_diff_cm(runs["sqp_rti"], runs["ipopt"]) < 1.0
    assert runs["sqp_rti"].position_solver_failures == 0


def test_drift_tolerance_is_what_the_receivers_accept() -> None:
    from bridge.messages import PREDICTION_QUAT_NORM_TOL

    assert sqp_rti.QUAT_DRIFT_TOL == PREDICTION_QUAT_NORM_TOL


def test_an_iterate_off_unit_quaternions_iterates_on() -> None:
    """Issue 24: one RTI step from far off (the monolithic step at sigma 50, seed 1, tick 300) left
    quaternions 8 % off unit length, a prediction the attitude stage rejects; the stage iterates on."""
    r = cosim.run(RTI, scenarios.get("step"), "monolithic", duration=0.4, sigma=50.0, seed=1)
    assert r.missed_commands == 0 and r.refs_rejected == 0 and r.position_solver_failures == 0


def test_an_iterate_still_off_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    ocp = PositionOCP(RTI.airframe, RTI.position)
    _, x0, X_ref, U_ref = PROBLEMS[0]
    first = ocp.step(x0, X_ref, U_ref)
    monkeypatch.setattr(sqp_rti, "QUAT_DRIFT_TOL", -1.0)  # no iterate is publishable now
    second = ocp.step(first.X[1], X_ref, U_ref, tick=300)
    assert ocp.info is not None and not ocp.info.success and "quaternions" in ocp.info.status
    np.testing.assert_array_equal(second.X[:-1], first.X[1:])  # the shifted previous solution


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["sqp_rti", "ipopt"])
def test_monolithic_sigma_50_flies_to_a_verdict_on_10_seeds(solver: str) -> None:
    """Issue 24: the disturbed step of Fig. 7's range on either solver ends in a verdict, never a traceback."""
    cfg = Config().replace(position={"solver": solver})
    for seed in range(10):
        r = cosim.run(cfg, scenarios.get("step"), "monolithic", sigma=50.0, seed=seed)
        m = metrics.summarize(r)
        assert m["samples"] == len(r.t) == round(scenarios.get("step").duration / cfg.sim.dt) + 1
        assert m["verdict"]["reasons"] or m["verdict"]["ok"]
        assert r.missed_commands == 0 and not r.failsafe
