"""The attitude stage: RTI against the fully solved OCP, motor limits, resampling (eq. 8)."""

from __future__ import annotations

import numpy as np
import pytest
from reference_solvers import AttitudeReference, rti_iterations

from attitude_ctrl.resample import AHEAD, Resampler
from attitude_ctrl.rti import AttitudeRTI
from foundation.config import Config
from foundation.scenarios import get
from foundation.state import hover_state
from model import quadrotor
from position_ctrl.ocp import PositionOCP
from position_ctrl.reference import reference_trajectory


@pytest.fixture(scope="module")
def rti(cfg: Config) -> AttitudeRTI:
    return AttitudeRTI(cfg.airframe, cfg.attitude)


@pytest.fixture(scope="module")
def reference(cfg: Config) -> AttitudeReference:
    return AttitudeReference(cfg.airframe, cfg.attitude)


def tilted_problem(cfg: Config, angle: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    N = cfg.attitude.N
    X_ref = np.zeros((N + 1, 7))
    X_ref[:, 0:4] = [np.cos(angle / 2), np.sin(angle / 2) * 0.6, np.sin(angle / 2) * 0.8, 0]
    U_ref = np.tile(quadrotor.hover_control(cfg.airframe), (N, 1))
    xa0 = np.r_[1.0, 0, 0, 0, 0.2, -0.1, 0.05]
    return xa0, X_ref, U_ref


@pytest.mark.parametrize("angle", [0.02, 0.3, 1.0])
def test_rti_iterations_converge_to_the_full_solution(rti: AttitudeRTI, reference: AttitudeReference, cfg: Config,
                                                      angle: float) -> None:
    xa0, X_ref, U_ref = tilted_problem(cfg, angle)
    full = reference.solve(xa0, X_ref, U_ref)
    assert full.ok
    X, U = rti_iterations(rti, xa0, X_ref, U_ref, 40)
    np.testing.assert_allclose(U, full.U, atol=1e-6 * np.abs(full.U).max())
    np.testing.assert_allclose(X, full.X, atol=1e-8)


def test_rti_respects_motor_limits_when_they_bind(rti: AttitudeRTI, reference: AttitudeReference,
                                                  cfg: Config) -> None:
    rti.reset()
    xa0, X_ref, U_ref = tilted_problem(cfg, 1.0)  # demands far more torque than the motors give
    sol = rti.step(xa0, X_ref, U_ref)
    assert sol.ok
    s = quadrotor.inverse_drive_map(cfg.airframe) @ sol.u / cfg.airframe.omega_max**2
    assert s.min() >= -1e-9 and s.max() <= 1 + 1e-9
    assert s.max() > 0.999 or s.min() < 1e-3  # some motor is at a limit
    full = reference.solve(xa0, X_ref, U_ref)
    assert quadrotor.motor_limit_excess(cfg.airframe, full.u) < 1e-6
    s_full = quadrotor.inverse_drive_map(cfg.airframe) @ full.u / cfg.airframe.omega_max**2
    assert s_full.max() > 0.999 or s_full.min() < 1e-6  # the fully solved OCP saturates a motor as well


def test_rti_step_shifts_its_warm_start(rti: AttitudeRTI, cfg: Config) -> None:
    rti.reset()
    xa0, X_ref, U_ref = tilted_problem(cfg, 0.02)
    first = rti.step(xa0, X_ref, U_ref)
    second = rti.step(first.X[1], X_ref, U_ref)
    assert first.ok and second.ok
    # after the shift the linearisation point already matches; the new solution is close to the old tail
    np.testing.assert_allclose(second.U[:-1], first.U[1:], atol=0.05)


def test_rti_rejects_nan(rti: AttitudeRTI, cfg: Config) -> None:
    xa0, X_ref, U_ref = tilted_problem(cfg, 0.02)
    xa0[4] = np.nan
    with pytest.raises(ValueError, match="not 7 finite numbers"):
        rti.step(xa0, X_ref, U_ref)


@pytest.fixture(scope="module")
def step_solution(cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    ocp = PositionOCP(cfg.airframe, cfg.position)
    X_ref, U_ref = reference_trajectory(get("step").setpoint, 0.9, 30, 0.3, cfg.airframe)
    sol = ocp.step(hover_state(), X_ref, U_ref)
    return sol.X, sol.U


def test_resampling_passes_through_every_node(cfg: Config, step_solution: tuple[np.ndarray, np.ndarray]) -> None:
    X, U = step_solution
    ratio = cfg.ticks_p // cfg.ticks_a
    rs = Resampler(cfg.airframe, cfg.attitude.h, ratio)
    rs.set_trajectory(X, U)
    xs, us = rs.window(0, 5 * ratio + 1)
    for k in range(6):
        np.testing.assert_array_equal(xs[k * ratio], X[k])
        np.testing.assert_array_equal(us[min(k * ratio, 5 * ratio - 1)], U[min(k, 4)] if k < 5 else U[4])


def test_resampling_reproduces_the_prediction_between_nodes(
        cfg: Config, step_solution: tuple[np.ndarray, np.ndarray]) -> None:
    """Simulating node k for h_p on the fine grid lands on node k+1 (RK4 at h_p vs. at h_a)."""
    X, U = step_solution
    ratio = cfg.ticks_p // cfg.ticks_a
    rs = Resampler(cfg.airframe, cfg.attitude.h, ratio)
    rs.set_trajectory(X, U)
    f_a = quadrotor.rk4(quadrotor.dynamics(cfg.airframe), cfg.attitude.h)
    for k in range(10):
        xs, _ = rs.window(k * ratio, ratio)
        end = np.asarray(f_a(xs[-1], U[k], np.zeros(3))).ravel()
        assert np.abs(end[quadrotor.P] - X[k + 1, quadrotor.P]).max() < 2e-3
        assert np.abs(end[quadrotor.Q] - X[k + 1, quadrotor.Q]).max() < 2e-3
    # with h_a = h_p the resampled trajectory is the prediction itself, to the bit
    same = Resampler(cfg.airframe, cfg.position.h, 1)
    same.set_trajectory(X, U)
    np.testing.assert_array_equal(same.window(0, 31)[0], X)


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled-steps", "casadi-mapaccum"])
def test_resampling_in_pieces_gives_the_whole_node_simulation_bit_for_bit(
        cfg: Config, step_solution: tuple[np.ndarray, np.ndarray], compiled: bool) -> None:
    """Windows as a realtime stage asks for them (one sample on each step, a late reference that
    starts mid-node, a window across two nodes, one beyond the prediction) against each node
    simulated whole, h_p / h_a RK4 steps at once by CasADi's virtual machine, as eq. 8 reads: the
    compiled step (one call per sample) and CasADi's pieces give its states bit for bit."""
    import casadi as ca

    X, U = step_solution
    ratio = cfg.ticks_p // cfg.ticks_a
    f_a = quadrotor.rk4(quadrotor.dynamics(cfg.airframe), cfg.attitude.h, 1)
    x, u = ca.SX.sym("x", quadrotor.NX), ca.SX.sym("u", quadrotor.NU)
    whole = ca.Function("f", [x, u], [f_a(x, u, ca.SX.zeros(quadrotor.ND))]).mapaccum("whole", ratio - 1)

    def node(k: int) -> np.ndarray:
        if k >= len(U):
            return np.tile(X[-1], (ratio, 1))
        return np.vstack([X[k], np.asarray(whole(X[k], np.tile(U[k], (ratio - 1, 1)).T)).T])

    full = np.vstack([node(k) for k in range(len(U) + 1)])
    n = cfg.attitude.N + 1
    starts = [*range(0, 2 * ratio + 3), 3 * ratio + 77, 3 * ratio + 78, 5 * ratio - 3, len(U) * ratio + 4]
    for ahead in (None, 0, AHEAD):
        rs = Resampler(cfg.airframe, cfg.attitude.h, ratio, n, ahead, compiled=compiled)
        assert (rs._step is not None) == compiled
        check_pieces(rs, X, U, full, starts, n)


def check_pieces(rs: Resampler, X: np.ndarray, U: np.ndarray, full: np.ndarray, starts: list[int], n: int) -> None:
    for j0 in starts:
        if j0 == 3 * rs.ratio + 77:
            rs.set_trajectory(X, U)  # a new prediction: the cache starts again, mid-node
        elif j0 == 0:
            rs.set_trajectory(X, U)
        if j0 % 3 == 0:
            rs.prepare(j0 + 1, n)  # as the service does after a command: the next step's samples, early
        xs, us = rs.window(j0, n)
        assert xs.tobytes() == full[j0:j0 + n].tobytes(), (rs.ahead, j0)
        assert us.tobytes() == U[np.minimum(np.arange(j0, j0 + n) // rs.ratio, len(U) - 1)].tobytes(), j0


def test_a_window_of_any_length_takes_each_samples_node_and_control(
        cfg: Config, step_solution: tuple[np.ndarray, np.ndarray]) -> None:
    """Windows within one node, across two and across several, and beyond the prediction: the
    states of the nodes simulated whole, stacked, and each sample's node's control (the last
    one beyond the prediction), as eq. 8 reads."""
    X, U = step_solution
    ratio = cfg.ticks_p // cfg.ticks_a
    whole = Resampler(cfg.airframe, cfg.attitude.h, ratio, ahead=None)
    whole.set_trajectory(X, U)
    full = np.vstack([whole.window(k * ratio, ratio)[0] for k in range(len(U) + 4)])
    rs = Resampler(cfg.airframe, cfg.attitude.h, ratio, cfg.attitude.N + 1)
    rs.set_trajectory(X, U)
    for j0 in (0, 1, ratio - 1, ratio, 2 * ratio + 7, (len(U) - 1) * ratio + 3, len(U) * ratio + 9):
        for count in (1, 21, ratio - 1, ratio + 1, 2 * ratio + 5):
            xs, us = rs.window(j0, count)
            assert xs.shape == (count, quadrotor.NX) and us.shape == (count, quadrotor.NU)
            assert xs.tobytes() == full[j0:j0 + count].tobytes(), (j0, count)
            ks = np.minimum(np.arange(j0, j0 + count) // ratio, len(U) - 1)
            assert us.tobytes() == U[ks].tobytes(), (j0, count)


def test_resampled_quaternions_stay_unit(cfg: Config, step_solution: tuple[np.ndarray, np.ndarray]) -> None:
    X, U = step_solution
    rs = Resampler(cfg.airframe, cfg.attitude.h, cfg.ticks_p // cfg.ticks_a)
    rs.set_trajectory(X, U)
    xs, _ = rs.window(0, 400)
    # RK4 at h_p does not keep |q| = 1 exactly: the prediction drifts by ~1e-5, the fine grid adds nothing
    assert np.abs(np.linalg.norm(xs[:, quadrotor.Q], axis=1) - 1).max() < 1e-4
