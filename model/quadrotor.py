"""The quadrotor model of the paper (eq. 1-3), written once, symbolically, in CasADi.

Everything that predicts or simulates the vehicle uses this module: the built-in plant,
the position stage (full model), the attitude stage (its rotational rows), the resampling
of eq. 8 and the FMU generator.

The model is written once, as Python functions that build the expressions from an **airframe
parameter vector** ``p = (mass, Ixx, Iyy, Izz, a, b, c)`` (:data:`AIRFRAME_PARAMS`). Given CasADi
symbols they give the parametrised model (:func:`dynamics_p`, :func:`ode`, what the FMU
generator compiles); given the numbers of one airframe (:func:`airframe_vector`) they give
:func:`dynamics` of that airframe, the same expressions with the values in place (so its
floating-point operations are exactly those of the symbolic model at those values). ``g`` is a
constant of the expressions, not a parameter.

Variants (:data:`VARIANTS`): ``nominal`` is eq. 3; ``motorlag_gyro`` adds four motor states with
a first-order lag (time constant ``tau_motor``, parameter 8) and the gyroscopic torque
``-Omega x (I Omega)``; its input is the commanded motor speeds.

Conventions (docs/conventions.md has the full text):

* World frame: x north, y east, z **down** (NED); gravity is ``+g`` along world z.
* Body frame: x forward, y right, z down. The thrust acts along body ``-z``.
* State and control layout: :mod:`foundation.state` (13 states p, v, q, Omega; 4 controls
  F, tau).
* Drive map (eq. 1) with the thrust row ``+a`` so that ``F = a * sum(omega_i^2) >= 0`` and
  the body force is ``(0, 0, -F)``; the paper writes ``-a`` *and* ``F = [0, 0, 0, -F]``,
  which together would push the vehicle down. Torque rows are the paper's.
* Disturbance ``d`` (3, rad/s^2, body) is added to the angular acceleration (eq. 14).
"""

from __future__ import annotations

import functools
import math
from typing import Any, TypeVar

import casadi as ca
import numpy as np

from foundation.config import Airframe
from foundation.state import ATT, ND, NU, NX, NXA, STATE_NAMES, P, Q, V, W  # noqa: F401  (the layout, as model.NX ...)

S = TypeVar("S", ca.SX, ca.MX)

#: The airframe parameter vector ``p`` of the parametrised model, in order (units: kg, kg m^2 (3),
#: N s^2/rad^2, N m s^2/rad^2 (2)).
AIRFRAME_PARAMS: tuple[str, ...] = ("mass", "Ixx", "Iyy", "Izz", "a", "b", "c")
NP = len(AIRFRAME_PARAMS)  #: airframe parameter vector size
_MASS, _INERTIA, _A, _B, _C = 0, slice(1, 4), 4, 5, 6  # entries of p

#: The model variants :func:`ode` builds.
VARIANTS: dict[str, str] = {
    "nominal": "eq. 3 of the paper, the same model as the built-in plant",
    "motorlag_gyro": "eq. 3 plus first-order motor dynamics (time constant tau_motor) and the "
                     "gyroscopic torque -Omega x (I Omega)",
}
MOTOR_STATES: tuple[str, ...] = ("omega_m0", "omega_m1", "omega_m2", "omega_m3")  #: motorlag_gyro's extra states
TAU_MOTOR = 0.02  #: default motor time constant of ``motorlag_gyro``, s
_EXTRA_STATES: dict[str, tuple[str, ...]] = {"nominal": (), "motorlag_gyro": MOTOR_STATES}
_EXTRA_PARAMS: dict[str, tuple[str, ...]] = {"nominal": (), "motorlag_gyro": ("tau_motor",)}
_DEFAULT_G = Airframe().g


def airframe_vector(af: Airframe) -> np.ndarray:
    """The parameter vector ``p`` of ``af`` (order :data:`AIRFRAME_PARAMS`)."""
    return np.array([af.mass, *af.inertia, af.a, af.b, af.c], dtype=float)


def parameter_names(variant: str = "nominal") -> tuple[str, ...]:
    """Names of the parameter vector of :func:`ode` ``(variant)``: the airframe's, then the variant's."""
    return AIRFRAME_PARAMS + _EXTRA_PARAMS[_checked(variant)]


def state_names(variant: str = "nominal") -> tuple[str, ...]:
    """Names of the state of :func:`ode` ``(variant)``: eq. 3's 13, then the variant's."""
    return STATE_NAMES + _EXTRA_STATES[_checked(variant)]


def parameter_values(af: Airframe, variant: str = "nominal") -> dict[str, float]:
    """The parameters of :func:`ode` ``(variant)`` for ``af`` by name (``tau_motor``: :data:`TAU_MOTOR`)."""
    values = dict(zip(AIRFRAME_PARAMS, airframe_vector(af).tolist(), strict=True))
    if _EXTRA_PARAMS[_checked(variant)]:
        values["tau_motor"] = TAU_MOTOR
    return values


def _checked(variant: str) -> str:
    if variant not in VARIANTS:
        raise ValueError(f"unknown model variant {variant!r}: allowed {', '.join(map(repr, VARIANTS))}")
    return variant


def _drive_rows(a: Any, b: Any, c: Any) -> list[list[Any]]:
    """The rows of M (eq. 1, thrust row +a) from its coefficients, numbers or symbols."""
    return [
        [a, a, a, a],
        [-b, -b, b, b],
        [b, -b, -b, b],
        [-c, c, -c, c],
    ]


@functools.lru_cache(maxsize=16)
def drive_map(af: Airframe) -> np.ndarray:
    """M of eq. 1 (thrust row +a): ``[F, tau] = M @ omega**2`` (read-only, cached per airframe)."""
    return _frozen(_drive_rows(af.a, af.b, af.c))


def drive_map_p(p: ca.SX | ca.DM) -> ca.SX | ca.DM:
    """M of eq. 1 from the airframe vector ``p`` (its entries a, b, c), symbols or numbers."""
    return ca.vertcat(*(ca.horzcat(*row) for row in _drive_rows(p[_A], p[_B], p[_C])))


@functools.lru_cache(maxsize=16)
def inverse_drive_map(af: Airframe) -> np.ndarray:
    """M^-1 of eq. 2: ``omega**2 = M^-1 @ [F, tau]``, in closed form (read-only, cached)."""
    a, b, c = af.a, af.b, af.c
    return _frozen(0.25 * np.array([
        [1 / a, -1 / b, 1 / b, -1 / c],
        [1 / a, -1 / b, -1 / b, 1 / c],
        [1 / a, 1 / b, -1 / b, -1 / c],
        [1 / a, 1 / b, 1 / b, 1 / c],
    ]))


def _frozen(rows: object) -> np.ndarray:
    arr = np.array(rows, dtype=float)
    arr.setflags(write=False)
    return arr


def quat_mul(a: S, b: S) -> S:
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return ca.vertcat(
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q: S) -> S:
    """Conjugate (= inverse for unit quaternions)."""
    return ca.vertcat(q[0], -q[1], -q[2], -q[3])


def quat_error(q: S, q_ref: S) -> S:
    """``q_ref^-1 * q`` as a 4-vector (w, x, y, z); its vector part is eq. 6's ``vec()``.

    It is ``(1, 0, 0, 0)`` (or its negative) at zero error, so cost weights on the w entry
    must be 0, as in Table 1's ``Q_a = diag(0, 5, 5, 5)``.
    """
    return quat_mul(quat_conj(q_ref), q)


def rotate(q: S, v: S) -> S:
    """Rotate a 3-vector from body to world: ``vec(q * [0, v] * q^-1)``."""
    qv = quat_mul(quat_mul(q, ca.vertcat(0, v)), quat_conj(q))
    return qv[1:4]


def hover_control(af: Airframe) -> np.ndarray:
    """Control that holds a level vehicle still: thrust m g, no torque."""
    return np.array([af.hover_thrust, 0.0, 0.0, 0.0])


def hover_speeds(af: Airframe) -> np.ndarray:
    """Motor speeds (rad/s) that hold a level vehicle still: all four at ``af.hover_speed``."""
    return np.full(4, af.hover_speed)


def _rigid_body(x: ca.SX, u: ca.SX, d: ca.SX, p: ca.SX | ca.DM, g: float) -> ca.SX:
    """Eq. 3 with eq. 14's disturbance, ``xdot`` for the airframe vector ``p`` (symbols or numbers)."""
    q = x[Q]
    omega = x[W]
    force_body = ca.vertcat(0, 0, -u[0])
    acc = rotate(q, force_body) / p[_MASS] + ca.DM([0, 0, g])
    qdot = 0.5 * quat_mul(q, ca.vertcat(0, omega))
    omegadot = u[1:4] / p[_INERTIA] + d
    return ca.vertcat(x[V], acc, qdot, omegadot)


def _motorlag_gyro(x: ca.SX, u: ca.SX, d: ca.SX, p: ca.SX | ca.DM, g: float) -> ca.SX:
    """The ``motorlag_gyro`` variant: ``x = (x13, omega_m)``, ``u`` the commanded motor speeds,
    ``p = (airframe, tau_motor)``. ``omega_m' = (u - omega_m) / tau_motor``; the wrench comes
    from the actual motor speeds through the drive map and ``-Omega x (I Omega)`` is added to the
    body torque."""
    x13, wm = x[:NX], x[NX:]
    pa = p[:NP]
    wrench = ca.mtimes(drive_map_p(pa), wm * wm)
    omega = x13[W]
    gyro = ca.cross(omega, pa[_INERTIA] * omega)
    u_eff = ca.vertcat(wrench[0], wrench[1:4] - gyro)
    return ca.vertcat(_rigid_body(x13, u_eff, d, pa, g), (u - wm) / p[NP])


_BUILDERS = {"nominal": _rigid_body, "motorlag_gyro": _motorlag_gyro}
_SIZES = {"nominal": (NX, NU), "motorlag_gyro": (NX + len(MOTOR_STATES), len(MOTOR_STATES))}


def ode(variant: str = "nominal", g: float = _DEFAULT_G) -> ca.Function:
    """The model with the parameters as an input: ``xdot = f(x, u, d, p)``.

    ``nominal``: eq. 3, ``u = (F, tau)``, ``p`` the airframe vector (:data:`AIRFRAME_PARAMS`).
    ``motorlag_gyro``: ``x`` has the motor speeds appended (:data:`MOTOR_STATES`), ``u`` is the
    commanded motor speeds (rad/s) and ``p`` ends with ``tau_motor`` (:func:`parameter_names`).
    """
    nx, nu = _SIZES[_checked(variant)]
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    d = ca.SX.sym("d", ND)
    p = ca.SX.sym("p", len(parameter_names(variant)))
    xdot = _BUILDERS[variant](x, u, d, p, g)
    return ca.Function(f"{variant}_ode", [x, u, d, p], [xdot], ["x", "u", "d", "p"], ["xdot"])


def dynamics_p(g: float = _DEFAULT_G) -> ca.Function:
    """Eq. 3 with eq. 14's disturbance and the airframe as a parameter: ``xdot = f(x, u, d, p)``."""
    return ode("nominal", g)


def dynamics(af: Airframe) -> ca.Function:
    """Eq. 3 with eq. 14's disturbance for airframe ``af``: ``xdot = f(x, u, d)``.

    The expressions of :func:`dynamics_p`, built with ``af``'s numbers in place of the symbols.
    """
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    d = ca.SX.sym("d", ND)
    xdot = _rigid_body(x, u, d, ca.DM(airframe_vector(af)), af.g)
    return ca.Function("quadrotor_ode", [x, u, d], [xdot], ["x", "u", "d"], ["xdot"])


def attitude_dynamics(af: Airframe) -> ca.Function:
    """Eq. 9: the rotational rows of eq. 3, ``xadot = f_a(xa, u)`` with ``xa = (q, Omega)``.

    Taken from :func:`dynamics` (the rotational rows do not depend on p or v), so the two
    can never disagree.
    """
    f = dynamics(af)
    xa = ca.SX.sym("xa", NXA)
    u = ca.SX.sym("u", NU)
    x = ca.vertcat(ca.SX.zeros(6), xa)
    xadot = f(x, u, ca.SX.zeros(ND))[ATT]
    return ca.Function("attitude_ode", [xa, u], [xadot], ["xa", "u"], ["xadot"])


def rk4(f: ca.Function, h: float, steps: int = 1, name: str = "rk4") -> ca.Function:
    """Discretise ``xdot = f(x, u, ...)`` by ``steps`` classic RK4 steps over ``h`` seconds.

    The returned function has the same inputs as ``f`` (all but the first held constant over
    the step) and returns the state after ``h``.
    """
    if steps < 1:
        raise ValueError(f"rk4 steps must be >= 1, got {steps}")
    args = [ca.SX.sym(f.name_in(i), f.size_in(i)) for i in range(f.n_in())]
    x, rest = args[0], args[1:]
    dt = h / steps
    for _ in range(steps):
        k1 = f(x, *rest)
        k2 = f(x + dt / 2 * k1, *rest)
        k3 = f(x + dt / 2 * k2, *rest)
        k4 = f(x + dt * k3, *rest)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(name, args, [x], [f.name_in(i) for i in range(f.n_in())], ["x_next"])


def motor_speeds(af: Airframe, u: np.ndarray) -> np.ndarray:
    """The mixer: motor speeds (rad/s) for control ``u = (F, tau)``, saturated to [0, omega_max]."""
    return mix(af, u)[0]


def mix(af: Airframe, u: np.ndarray) -> tuple[np.ndarray, float]:
    """The mixer and the motor-box check from one ``M^-1 u``: the saturated motor speeds (rad/s)
    and how far ``u`` lies outside eq. 5d's box, in units of omega_max^2 (0 if inside)."""
    s = inverse_drive_map(af) @ np.asarray(u, dtype=float)
    w2 = af.omega_max**2
    vals = s.tolist()  # 4 numbers: Python's min and max are cheaper than numpy's reductions
    if not all(map(math.isfinite, vals)):
        return np.sqrt(np.clip(s, 0.0, w2)), math.inf  # NaN stays NaN: the plant refuses the command
    sqrt = math.sqrt  # 4 numbers: correctly rounded as numpy's, without its dispatch
    return (np.array([sqrt(min(max(v, 0.0), w2)) for v in vals]),
            max(0.0, -(min(vals) / w2), max(vals) / w2 - 1.0))


def control_from_motor_speeds(af: Airframe, omega: np.ndarray) -> np.ndarray:
    """``(F, tau)`` produced by motor speeds ``omega`` (rad/s), eq. 1."""
    w = np.asarray(omega, dtype=float)
    return drive_map(af) @ (w * w)


def motor_limit_excess(af: Airframe, u: np.ndarray) -> float:
    """How far ``u`` lies outside the motor box of eq. 5d, in units of omega_max^2 (0 if inside)."""
    return mix(af, u)[1]
