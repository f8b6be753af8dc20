"""The one model (eq. 1-3): drive map, sign convention, hover, RK4 order, attitude rows, the parametrised
model and its motorlag_gyro variant."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from foundation.config import Airframe, Config
from foundation.state import STATE_NAMES, hover_state
from model import quadrotor


def test_drive_map_inverse(cfg: Config) -> None:
    M, Minv = quadrotor.drive_map(cfg.airframe), quadrotor.inverse_drive_map(cfg.airframe)
    np.testing.assert_allclose(M @ Minv, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(Minv @ M, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(Minv, np.linalg.inv(M), rtol=1e-10)


def test_hover_needs_positive_motor_speeds_of_582(cfg: Config) -> None:
    omega = quadrotor.motor_speeds(cfg.airframe, quadrotor.hover_control(cfg.airframe))
    np.testing.assert_allclose(omega, 582.0, atol=0.5)
    assert np.all(omega > 0)


def test_hover_is_an_equilibrium(cfg: Config) -> None:
    f = quadrotor.dynamics(cfg.airframe)
    xdot = np.asarray(f(hover_state((1.0, -2.0, -3.0), yaw=0.7), quadrotor.hover_control(cfg.airframe),
                        np.zeros(3))).ravel()
    np.testing.assert_allclose(xdot, 0.0, atol=1e-12)


def test_thrust_lifts_and_torques_turn_the_right_way(cfg: Config) -> None:
    f = quadrotor.dynamics(cfg.airframe)
    x = hover_state()
    more = quadrotor.hover_control(cfg.airframe) * np.array([1.2, 1, 1, 1])
    xdot = np.asarray(f(x, more, np.zeros(3))).ravel()
    assert xdot[quadrotor.V][2] < 0  # more thrust accelerates up (-z, world z is down)
    for axis in range(3):
        u = quadrotor.hover_control(cfg.airframe)
        u[1 + axis] = 0.01
        wdot = np.asarray(f(x, u, np.zeros(3))).ravel()[quadrotor.W]
        assert wdot[axis] == pytest.approx(0.01 / cfg.airframe.inertia[axis])
        assert np.count_nonzero(wdot) == 1
    # motors 2, 3 (positive b in the roll row) faster -> positive roll torque
    omega = np.array([580.0, 580.0, 590.0, 590.0])
    assert quadrotor.control_from_motor_speeds(cfg.airframe, omega)[1] > 0


def test_tilt_accelerates_sideways(cfg: Config) -> None:
    f = quadrotor.dynamics(cfg.airframe)
    x = hover_state()
    roll = 0.1  # right wing down: thrust gets a +y component
    x[quadrotor.Q] = [np.cos(roll / 2), np.sin(roll / 2), 0, 0]
    acc = np.asarray(f(x, quadrotor.hover_control(cfg.airframe), np.zeros(3))).ravel()[quadrotor.V]
    assert acc[1] == pytest.approx(9.81 * np.sin(roll), rel=1e-9)


def test_rk4_error_shrinks_at_fourth_order(cfg: Config) -> None:
    f = quadrotor.dynamics(cfg.airframe)
    x0 = hover_state()
    x0[quadrotor.W] = [0.8, -0.5, 0.3]
    x0[quadrotor.V] = [1.0, 0.0, -0.5]
    u = quadrotor.hover_control(cfg.airframe) + np.array([2.0, 0.02, -0.01, 0.005])
    T = 0.4
    ref = np.asarray(quadrotor.rk4(f, T, 4096)(x0, u, np.zeros(3))).ravel()
    errs = [np.linalg.norm(np.asarray(quadrotor.rk4(f, T, n)(x0, u, np.zeros(3))).ravel() - ref) for n in (4, 8, 16)]
    orders = [np.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert all(3.7 < o < 4.3 for o in orders), orders


def test_attitude_dynamics_are_the_rotational_rows(cfg: Config) -> None:
    f, fa = quadrotor.dynamics(cfg.airframe), quadrotor.attitude_dynamics(cfg.airframe)
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.normal(size=13)
        x[quadrotor.Q] /= np.linalg.norm(x[quadrotor.Q])
        u = rng.normal(size=4)
        np.testing.assert_allclose(np.asarray(fa(x[quadrotor.ATT], u)).ravel(),
                                   np.asarray(f(x, u, np.zeros(3))).ravel()[quadrotor.ATT], rtol=1e-14)


def test_quaternion_error_is_identity_at_zero_error() -> None:
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    e = np.asarray(ca.DM(quadrotor.quat_error(ca.DM(q), ca.DM(q)))).ravel()
    np.testing.assert_allclose(e, [1, 0, 0, 0], atol=1e-15)
    e_neg = np.asarray(ca.DM(quadrotor.quat_error(ca.DM(-q), ca.DM(q)))).ravel()
    np.testing.assert_allclose(e_neg[1:], 0, atol=1e-15)  # the double cover costs nothing


def test_mixer_saturates(cfg: Config) -> None:
    af = cfg.airframe
    huge = np.array([1e3, 0, 0, 0])
    assert quadrotor.motor_limit_excess(af, huge) > 1
    np.testing.assert_allclose(quadrotor.motor_speeds(af, huge), af.omega_max)
    assert quadrotor.motor_limit_excess(af, quadrotor.hover_control(af)) == 0.0
    assert np.all(quadrotor.motor_speeds(af, np.array([0, 0, 0, 1.0])) >= 0)


def test_mixer_gives_the_numbers_of_its_textbook_form_bit_for_bit(cfg: Config) -> None:
    """The mixer's fast form (Python min/max of the 4 numbers) against clip and numpy reductions."""
    af = cfg.airframe
    minv, w2 = quadrotor.inverse_drive_map(af), af.omega_max**2
    rng = np.random.default_rng(7)
    hover = quadrotor.hover_control(af)
    for u in hover * rng.uniform(-0.5, 3.0, (2000, 4)):
        s = minv @ u
        omega, excess = quadrotor.mix(af, u)
        assert omega.tobytes() == np.sqrt(np.clip(s, 0.0, w2)).tobytes()
        assert excess == max(0.0, -(s / w2).min(), (s / w2).max() - 1.0)
    omega, excess = quadrotor.mix(af, np.array([np.nan, 0.0, 0.0, 0.0]))
    assert np.isnan(omega).all() and excess == np.inf  # not a command: the plant refuses NaN


# --- the parametrised model (the airframe as a parameter vector) --------------------------------

OTHER_AIRFRAMES = (Airframe(), Airframe(mass=2.1, inertia=(0.02, 0.03, 0.05), a=1.3e-5, b=2e-6, c=3e-7, g=9.7))


def random_point(rng: np.random.Generator, nx: int = quadrotor.NX) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = rng.normal(size=nx)
    x[quadrotor.Q] /= np.linalg.norm(x[quadrotor.Q])
    return x, rng.normal(size=4) * np.array([10.0, 0.1, 0.1, 0.01]), rng.normal(size=3)


def test_parameter_vector_layout() -> None:
    af = OTHER_AIRFRAMES[1]
    assert quadrotor.AIRFRAME_PARAMS == ("mass", "Ixx", "Iyy", "Izz", "a", "b", "c") and quadrotor.NP == 7
    p = quadrotor.airframe_vector(af)
    assert p.tolist() == [af.mass, *af.inertia, af.a, af.b, af.c]
    assert quadrotor.parameter_values(af) == dict(zip(quadrotor.AIRFRAME_PARAMS, p.tolist(), strict=True))
    assert quadrotor.parameter_names("motorlag_gyro") == (*quadrotor.AIRFRAME_PARAMS, "tau_motor")
    assert quadrotor.parameter_values(af, "motorlag_gyro")["tau_motor"] == quadrotor.TAU_MOTOR == 0.02
    assert quadrotor.state_names() == STATE_NAMES
    assert quadrotor.state_names("motorlag_gyro") == (*STATE_NAMES, *quadrotor.MOTOR_STATES)
    assert set(quadrotor.VARIANTS) == {"nominal", "motorlag_gyro"}
    with pytest.raises(ValueError, match="unknown model variant 'nope'"):
        quadrotor.ode("nope")
    with pytest.raises(ValueError, match="unknown model variant"):
        quadrotor.parameter_names("nope")


@pytest.mark.parametrize("af", OTHER_AIRFRAMES, ids=["table1", "other"])
def test_dynamics_is_dynamics_p_at_the_airframe_vector(af: Airframe) -> None:
    """The numeric model is the parametrised one at ``airframe_vector(af)``, to the bit."""
    f, fp = quadrotor.dynamics(af), quadrotor.dynamics_p(af.g)
    assert fp.name_in() == ["x", "u", "d", "p"] and fp.size_in(3) == (quadrotor.NP, 1)
    p = quadrotor.airframe_vector(af)
    rng = np.random.default_rng(7)
    for _ in range(20):
        x, u, d = random_point(rng)
        assert np.array_equal(np.asarray(f(x, u, d)), np.asarray(fp(x, u, d, p)))
    # and the discretised step (what the plant and the stages integrate)
    x, u, d = random_point(rng)
    step, step_p = quadrotor.rk4(f, 0.001, 2), quadrotor.rk4(fp, 0.001, 2)
    assert np.array_equal(np.asarray(step(x, u, d)), np.asarray(step_p(x, u, d, p)))


def test_drive_map_p_is_the_drive_map() -> None:
    for af in OTHER_AIRFRAMES:
        p = ca.SX.sym("p", quadrotor.NP)
        m = ca.Function("m", [p], [quadrotor.drive_map_p(p)])
        assert np.array_equal(np.asarray(m(quadrotor.airframe_vector(af))), quadrotor.drive_map(af))
        numeric = quadrotor.drive_map_p(ca.DM(quadrotor.airframe_vector(af)))
        assert np.array_equal(np.asarray(numeric), quadrotor.drive_map(af))


def test_motorlag_gyro_reduces_to_the_nominal_model() -> None:
    """Without gyroscopic torque (Omega along a principal axis, or I isotropic) the variant's first
    13 rows are eq. 3 at the wrench of its motor states, and the motor rows are the first-order lag."""
    fv, fn = quadrotor.ode("motorlag_gyro"), quadrotor.dynamics_p()
    assert fv.size_in(0) == (quadrotor.NX + 4, 1) and fv.size_in(1) == (4, 1) and fv.size_in(3) == (quadrotor.NP + 1, 1)
    rng = np.random.default_rng(5)
    for iso in (False, True):
        af = Airframe(inertia=(0.02, 0.02, 0.02)) if iso else Airframe()
        p = quadrotor.airframe_vector(af)
        pv = np.append(p, 0.03)
        for axis in range(3):
            x, _, d = random_point(rng)
            if not iso:
                x[quadrotor.W] = 0.0
                x[quadrotor.W.start + axis] = rng.normal()  # a principal axis: Omega x (I Omega) = 0
            wm = 580.0 + 20.0 * rng.normal(size=4)
            cmd = 580.0 + 20.0 * rng.normal(size=4)
            xdot = np.asarray(fv(np.concatenate([x, wm]), cmd, d, pv)).ravel()
            nominal = np.asarray(fn(x, quadrotor.drive_map(af) @ (wm * wm), d, p)).ravel()
            np.testing.assert_allclose(xdot[: quadrotor.NX], nominal, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(xdot[quadrotor.NX:], (cmd - wm) / 0.03, rtol=1e-14)
    # the translational and attitude-kinematics rows never see the gyroscopic torque
    af = Airframe()
    x, _, d = random_point(rng)
    wm = np.full(4, 600.0)
    xdot = np.asarray(fv(np.concatenate([x, wm]), wm, d, np.append(quadrotor.airframe_vector(af), 0.02))).ravel()
    nominal = np.asarray(fn(x, quadrotor.drive_map(af) @ (wm * wm), d, quadrotor.airframe_vector(af))).ravel()
    np.testing.assert_allclose(xdot[: quadrotor.W.start], nominal[: quadrotor.W.start], rtol=1e-12, atol=1e-12)
    assert not np.allclose(xdot[quadrotor.W], nominal[quadrotor.W])  # a general Omega: the gyroscopic torque shows
    omega, inertia = x[quadrotor.W], np.array(af.inertia)
    np.testing.assert_allclose(xdot[quadrotor.W] - nominal[quadrotor.W], -np.cross(omega, inertia * omega) / inertia,
                               rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(xdot[quadrotor.NX:], 0.0)  # motors at their command
