"""The compiled attitude RTI (issue 11): DAQP in generated C against the interpreted qpOASES RTI.

Accuracy only: the speed of a step is measured by ``quadcascade bench``, never asserted here.
"""

from __future__ import annotations

import numpy as np
import pytest

from attitude_ctrl.rti import AttitudeRTI, evaluate
from foundation import scenarios
from foundation.config import Config
from model import quadrotor
from quadcascade import cosim, metrics

CFG = Config()
COMPILED = CFG.replace(attitude={"solver": "daqp"})
INTERPRETED = CFG.replace(attitude={"solver": "qpoases"})


def tilted(angle: float, w: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    N = CFG.attitude.N
    X_ref = np.zeros((N + 1, 7))
    X_ref[:, 0:4] = [np.cos(angle / 2), np.sin(angle / 2) * 0.6, np.sin(angle / 2) * 0.8, 0]
    U_ref = np.tile(quadrotor.hover_control(CFG.airframe), (N, 1))
    return np.r_[1.0, 0, 0, 0, w], X_ref, U_ref


#: small and large tilts, slow and fast rotations; 1 rad demands more torque than the motors give
CASES = [(0.02, (0.2, -0.1, 0.05)), (0.3, (0.2, -0.1, 0.05)), (0.3, (2.0, 1.0, -3.0)), (1.0, (0.2, -0.1, 0.05)),
         (1.0, (-4.0, 3.0, 1.0))]


@pytest.fixture(scope="module")
def rtis() -> tuple[AttitudeRTI, AttitudeRTI]:
    return AttitudeRTI(COMPILED.airframe, COMPILED.attitude), AttitudeRTI(INTERPRETED.airframe, INTERPRETED.attitude)


@pytest.mark.parametrize(("angle", "w"), CASES)
def test_compiled_and_interpreted_rti_agree(rtis: tuple[AttitudeRTI, AttitudeRTI], angle: float,
                                            w: tuple[float, float, float]) -> None:
    """30 RTI steps, each from the previous prediction's next state: every control and prediction to 1e-12."""
    compiled, interpreted = rtis
    compiled.reset()
    interpreted.reset()
    xa0, X_ref, U_ref = tilted(angle, w)
    saturated = False
    for _ in range(30):
        a, b = compiled.step(xa0, X_ref, U_ref), interpreted.step(xa0, X_ref, U_ref)
        assert a.ok and b.ok
        np.testing.assert_allclose(a.U, b.U, rtol=0, atol=1e-12 * np.abs(b.U).max())
        np.testing.assert_allclose(a.X, b.X, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(a.u, a.U[0])
        s = quadrotor.inverse_drive_map(CFG.airframe) @ a.u / CFG.airframe.omega_max**2
        saturated |= bool(s.max() > 1 - 1e-9 or s.min() < 1e-9)
        xa0 = a.X[1]
    if angle == 1.0:
        assert saturated  # the motor box bound: both solved the constrained QP alike


def test_compiled_step_is_casadi_evaluating_the_same_function_bit_for_bit(
        rtis: tuple[AttitudeRTI, AttitudeRTI]) -> None:
    compiled, _ = rtis
    for angle, w in CASES:
        xa0, X_ref, U_ref = tilted(angle, w)
        X, U = X_ref.copy(), U_ref.copy()
        X[0] = xa0
        got = compiled.iterate(xa0, X_ref, U_ref, X, U)
        want = evaluate(compiled.solver.function, xa0, X_ref, U_ref, X, U)  # CasADi's VM, DAQP through CasADi
        for g, v in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, v)


def test_compiled_rti_shifts_its_warm_start_and_resets(rtis: tuple[AttitudeRTI, AttitudeRTI]) -> None:
    compiled, _ = rtis
    compiled.reset()
    xa0, X_ref, U_ref = tilted(0.3, (0.2, -0.1, 0.05))
    first = compiled.step(xa0, X_ref, U_ref)
    _, _, X_shift, U_shift = compiled.iterate(xa0, X_ref, U_ref, np.vstack([xa0, X_ref[1:]]), U_ref)
    second = compiled.step(first.X[1], X_ref, U_ref)
    # the second step linearised around the first's shifted iterate: it equals one iteration from there
    X2, U2, _, _ = compiled.iterate(first.X[1], X_ref, U_ref, X_shift, U_shift)
    np.testing.assert_array_equal(second.U, U2)
    np.testing.assert_array_equal(second.X, X2)
    compiled.reset()
    again = compiled.step(xa0, X_ref, U_ref)
    np.testing.assert_array_equal(again.U, first.U)  # after reset: from the reference again


def test_compiled_rti_returns_fresh_arrays(rtis: tuple[AttitudeRTI, AttitudeRTI]) -> None:
    """The solutions handed out are copies: the next step does not overwrite a recorded control."""
    compiled, _ = rtis
    compiled.reset()
    xa0, X_ref, U_ref = tilted(0.3, (0.2, -0.1, 0.05))
    first = compiled.step(xa0, X_ref, U_ref)
    u, U = first.u.copy(), first.U.copy()
    compiled.step(first.X[1], X_ref, tilted(0.6, (1.0, 1.0, 1.0))[2] * 1.1)
    np.testing.assert_array_equal(first.u, u)
    np.testing.assert_array_equal(first.U, U)


def test_compiled_rti_rejects_nan_and_wrong_sizes(rtis: tuple[AttitudeRTI, AttitudeRTI]) -> None:
    compiled, _ = rtis
    xa0, X_ref, U_ref = tilted(0.02, (0.2, -0.1, 0.05))
    bad = xa0.copy()
    bad[4] = np.nan
    with pytest.raises(ValueError, match="not 7 finite numbers"):
        compiled.step(bad, X_ref, U_ref)
    with pytest.raises(ValueError):
        compiled.step(xa0[:6], X_ref, U_ref)


def test_failed_qp_falls_back_to_the_saturated_reference(rtis: tuple[AttitudeRTI, AttitudeRTI]) -> None:
    """A reference that makes the QP data non-finite: not ok, the reference control saturated to the box."""
    compiled, _ = rtis
    compiled.reset()
    xa0, X_ref, U_ref = tilted(0.3, (0.2, -0.1, 0.05))
    U_bad = U_ref.copy()
    U_bad[0, 1] = 1e300  # ru overflows to inf in the squared residual
    U_bad[1] = np.inf
    sol = compiled.step(xa0, X_ref, U_bad)
    assert not sol.ok
    s = quadrotor.inverse_drive_map(CFG.airframe) @ sol.u / CFG.airframe.omega_max**2
    assert np.all(np.isfinite(sol.u)) and s.min() >= -1e-9 and s.max() <= 1 + 1e-9


@pytest.mark.parametrize(("scenario", "sigma"), [("step", 0.0), ("step", 20.0)])
def test_closed_loop_compiled_flies_as_interpreted(scenario: str, sigma: float) -> None:
    """The cascade (IPOPT position stage) with either RTI: the same flight to 1e-9 m."""
    runs = {s: cosim.run(CFG.replace(position={"solver": "ipopt"}, attitude={"solver": s}), scenarios.get(scenario),
                         "cascade", duration=3.0, sigma=sigma, seed=1) for s in ("daqp", "qpoases")}
    assert metrics.max_diff_cm(runs["daqp"], runs["qpoases"]) < 1e-7  # cm
    assert runs["daqp"].qp_failures == 0


def test_folded_condensing_beyond_fold_above_agrees_with_qpoases() -> None:
    """Above FOLD_ABOVE the compiled RTI condenses stage by stage: still the interpreted RTI's steps to 1e-12."""
    from attitude_ctrl.problem import AttitudeProblem
    from attitude_ctrl.solvers import daqp

    N = daqp.FOLD_ABOVE + 2
    cfg_c, cfg_i = (CFG.replace(attitude={"N": N, "solver": s}) for s in ("daqp", "qpoases"))
    compiled, interpreted = AttitudeRTI(cfg_c.airframe, cfg_c.attitude), AttitudeRTI(cfg_i.airframe, cfg_i.attitude)
    assert compiled.solver.function.name() == "qc_attitude_rti_daqp" and daqp._compiled_rti(
        AttitudeProblem(cfg_c.airframe, cfg_c.attitude))[1] is compiled.solver.function
    X_ref = np.zeros((N + 1, 7))
    X_ref[:, 0:4] = [np.cos(0.5), np.sin(0.5) * 0.6, np.sin(0.5) * 0.8, 0]
    U_ref = np.tile(quadrotor.hover_control(CFG.airframe), (N, 1))
    xa0 = np.r_[1.0, 0, 0, 0, 2.0, -1.0, 0.5]
    for _ in range(10):
        a, b = compiled.step(xa0, X_ref, U_ref), interpreted.step(xa0, X_ref, U_ref)
        assert a.ok and b.ok
        np.testing.assert_allclose(a.U, b.U, rtol=0, atol=1e-12 * np.abs(b.U).max())
        np.testing.assert_allclose(a.X, b.X, rtol=0, atol=1e-12)
        xa0 = a.X[1]
