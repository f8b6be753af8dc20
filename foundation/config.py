"""Every tunable parameter of quadcascade, declared once, typed, with units and ranges.

Each section is a frozen dataclass whose fields carry their unit, allowed range and a
one-line description in the field metadata. Values are validated on construction: a bad
value raises :class:`ConfigError` naming the section, the field and the allowed range.

Table 1 of the paper (Schlagenhauf et al.) is the default airframe and controller tuning.

A TOML file may override any subset of fields::

    [airframe]
    mass = 1.65          # kg

    [position]
    h = 0.2              # s, must be a multiple of [sim] dt

Time in the simulation is counted in integer ticks of ``sim.dt``; ``h_a`` and ``h_p`` must be
integer multiples of it and ``h_p`` a whole multiple of ``h_a`` (checked here, and only here), and
:meth:`Config.ticks_a` / :meth:`Config.ticks_p` / :meth:`Config.ratio` give those multiples.

The ranges keep the model finite and sane, not just positive: masses, inertias and the motor
coefficients have lower bounds so that ``1 / I``, the hover speed and ``M^-1`` stay finite
(and the coefficients ``a, b, c`` within :data:`MAX_COEFFICIENT_RATIO` of each other, so ``M``
is well conditioned); every cost weight is at most :data:`MAX_WEIGHT`. Table 1 lies well
inside all of them.

``[verdict]`` holds the bounds a run is judged by (:mod:`foundation.verdict`, docs/verdicts.md).

``[plant]`` says which plant flies (``fmu = "builtin"`` or the path of an FMU) and, for a
foreign FMU, how its variables map onto the model: either ``map = "MAP.toml"`` or the map
file's keys inline (``inputs``, ``initial_state``, ``disturbance`` and the tables
``[plant.names]``, ``[plant.scale]``, ``[plant.fmu_params]``; docs/fmu.md). Relative paths are
relative to the config file. This layer checks the shape (keys, types); what the names mean
is checked by :mod:`plant.fmu.mapping`, which turns the section into an ``FmuMapping``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from foundation.errors import UsageError


class ConfigError(UsageError):
    """A configuration value is missing, of the wrong type or out of range (exit code 2)."""


#: largest cost weight accepted (Table 1's largest is 100): beyond it the OCPs are badly scaled
MAX_WEIGHT = 1e6
#: smallest cost weight accepted on the controls (R must stay positive definite in practice)
MIN_CONTROL_WEIGHT = 1e-12
#: largest ratio between the motor coefficients a, b, c (Table 1: 72): beyond it M is ill-conditioned
MAX_COEFFICIENT_RATIO = 1e6


def param(
    default: Any,
    *,
    unit: str,
    doc: str,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    length: int | None = None,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """Declare a parameter: default, unit, description, allowed range (inclusive unless lo_open)."""
    meta = {"unit": unit, "doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open, "length": length,
            "choices": choices}
    if isinstance(default, tuple):
        return field(default=default, metadata=meta)
    return field(default=default, metadata=meta)


def _range_text(meta: Mapping[str, Any]) -> str:
    if meta["choices"]:
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo, hi = meta["lo"], meta["hi"]
    if lo is None and hi is None and not meta["unit"]:
        return ""
    left = "(" if meta["lo_open"] else "["
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    text = f"{left}{lo_s}, {hi_s}]"
    if meta["length"]:
        text = f"{meta['length']} values in {text}"
    return text


def _check_scalar(section: str, name: str, value: Any, meta: Mapping[str, Any], kind: type) -> Any:
    where = f"[{section}] {name}"
    if kind is str:
        if not isinstance(value, str) or (meta["choices"] and value not in meta["choices"]):
            raise ConfigError(f"{where} = {value!r} is invalid: allowed {_range_text(meta)}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} = {value!r} is not a number ({meta['unit']}); "
                          f"allowed {_range_text(meta)}")
    if kind is int:
        if float(value) != int(value):
            raise ConfigError(f"{where} = {value!r} must be a whole number; allowed {_range_text(meta)}")
        value = int(value)
    else:
        value = float(value)
    lo, hi = meta["lo"], meta["hi"]
    bad = not math.isfinite(value)
    if lo is not None:
        bad = bad or (value <= lo if meta["lo_open"] else value < lo)
    if hi is not None:
        bad = bad or value > hi
    if bad:
        raise ConfigError(f"{where} = {value!r} is out of range: allowed {_range_text(meta)} "
                          f"{meta['unit']}".rstrip())
    return value


def _validate(obj: Any, section: str) -> None:
    for f in dataclasses.fields(obj):
        meta = f.metadata
        if "unit" not in meta:
            continue
        value = getattr(obj, f.name)
        kind = type(f.default) if f.default is not dataclasses.MISSING else float
        if meta["length"] is not None:
            if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
                raise ConfigError(f"[{section}] {f.name} = {value!r} must be a list of "
                                  f"{_range_text(meta)}")
            if len(value) != meta["length"]:
                raise ConfigError(f"[{section}] {f.name} has {len(value)} values, expected "
                                  f"{_range_text(meta)}")
            elem = {**meta, "length": None}
            checked = tuple(_check_scalar(section, f"{f.name}[{i}]", v, elem, float)
                            for i, v in enumerate(value))
            object.__setattr__(obj, f.name, checked)
        else:
            object.__setattr__(obj, f.name, _check_scalar(section, f.name, value, meta, kind))


@dataclass(frozen=True)
class Airframe:
    """Rigid-body quadrotor of eq. 1-3 (Table 1 defaults).

    Convention (see docs/conventions.md): the thrust F = a * sum(omega_i^2) >= 0 acts along
    the body's -z axis (z points down, NED-like world), so M's first row is +a, not the
    paper's -a.
    """

    mass: float = param(1.5, unit="kg", doc="vehicle mass m", lo=1e-3, hi=1e3)
    inertia: tuple[float, float, float] = param(
        (0.014, 0.014, 0.024), unit="kg m^2", doc="principal moments of inertia I = diag(Ixx, Iyy, Izz)",
        lo=1e-6, hi=1e3, length=3)
    a: float = param(1.086e-5, unit="N s^2 rad^-2", doc="thrust coefficient: F = a sum(omega^2)",
                     lo=1e-12, hi=1.0)
    b: float = param(1.738e-6, unit="N m s^2 rad^-2", doc="roll/pitch torque coefficient",
                     lo=1e-12, hi=1.0)
    c: float = param(1.515e-7, unit="N m s^2 rad^-2", doc="yaw (drag) torque coefficient",
                     lo=1e-12, hi=1.0)
    omega_max: float = param(1000.0, unit="rad/s", doc="maximum motor speed", lo=1.0, hi=1e5)
    g: float = param(9.81, unit="m/s^2", doc="gravitational acceleration (world +z, down)", lo=0.0, hi=100.0)

    def __post_init__(self) -> None:
        _validate(self, "airframe")
        coeffs = {"a": self.a, "b": self.b, "c": self.c}
        big, small = max(coeffs, key=coeffs.__getitem__), min(coeffs, key=coeffs.__getitem__)
        if coeffs[big] > MAX_COEFFICIENT_RATIO * coeffs[small]:
            raise ConfigError(f"[airframe] {big} = {coeffs[big]!r} is more than {MAX_COEFFICIENT_RATIO:g} times "
                              f"{small} = {coeffs[small]!r}: the mixer matrix M would be ill-conditioned")
        if self.hover_speed > self.omega_max:
            raise ConfigError(f"[airframe] cannot hover: needs omega = {self.hover_speed:.0f} rad/s "
                              f"per motor but omega_max = {self.omega_max:g} rad/s")

    @property
    def hover_thrust(self) -> float:
        """Thrust that balances gravity, N."""
        return self.mass * self.g

    @property
    def hover_speed(self) -> float:
        """Motor speed at which the four motors together balance gravity, rad/s."""
        return math.sqrt(self.hover_thrust / (4.0 * self.a))


@dataclass(frozen=True)
class PositionStage:
    """Position stage NMPC, eq. 5-7 (Table 1 defaults).

    ``Q`` has ten entries and weighs the error vector
    ``[p - p_ref (3), q_ref^-1 * q as (w, x, y, z) (4), Omega - Omega_ref (3)]``; the w entry
    is weighted 0 (it is ~1 at zero error), exactly as the attitude stage's 4x4 ``Q_a``.
    With Table 1 this weighs x, y by 1, z by 100, yaw (the quaternion's z) by 1, roll/pitch
    errors by 0 and angular rates by 0.05.
    """

    N: int = param(30, unit="", doc="prediction steps N_p", lo=1, hi=500)
    h: float = param(0.3, unit="s", doc="sampling time h_p", lo=0.0, lo_open=True, hi=10.0)
    Q: tuple[float, ...] = param((1.0, 1.0, 100.0, 0.0, 0.0, 0.0, 1.0, 0.05, 0.05, 0.05), unit="",
                                 doc="stage weights on [p, q (w,x,y,z), Omega] errors", lo=0.0,
                                 hi=MAX_WEIGHT, length=10)
    Q_N: tuple[float, ...] = param((0.1, 0.1, 0.1), unit="", doc="terminal weight on Omega",
                                   lo=0.0, hi=MAX_WEIGHT, length=3)
    R: tuple[float, ...] = param((1e-5, 1e-5, 1e-5, 1e-5), unit="", doc="weights on (F, tau) error",
                                 lo=MIN_CONTROL_WEIGHT, hi=MAX_WEIGHT, length=4)
    solver: str = param("sqp_rti", unit="", doc="OCP solver: sqp_rti (real-time iteration, HPIPM, compiled), "
                        "ipopt (the paper's), fatrop", choices=("ipopt", "fatrop", "sqp_rti"))
    max_iter: int = param(200, unit="", doc="solver iteration limit per sample (ipopt, fatrop; sqp_rti: at a "
                          "cold start)", lo=1, hi=10000)
    tol: float = param(1e-8, unit="", doc="solver convergence tolerance (sqp_rti: on the largest step)", lo=0.0,
                       lo_open=True, hi=1.0)
    sqp_iter: int = param(1, unit="", doc="sqp_rti: SQP iterations per sample (1 = the real-time iteration)",
                          lo=1, hi=100)

    def __post_init__(self) -> None:
        _validate(self, "position")


@dataclass(frozen=True)
class AttitudeStage:
    """Attitude stage NMPC, eq. 9-11, solved by the real-time iteration (Table 1 defaults).

    ``Q`` weighs ``q_ref^-1 * q`` as (w, x, y, z); ``R`` weighs (F, tau) - (F_ref, tau_ref).
    """

    N: int = param(5, unit="", doc="prediction steps N_a", lo=1, hi=200)
    h: float = param(0.002, unit="s", doc="sampling time h_a", lo=0.0, lo_open=True, hi=1.0)
    Q: tuple[float, ...] = param((0.0, 5.0, 5.0, 5.0), unit="", doc="weights on q error (w,x,y,z)",
                                 lo=0.0, hi=MAX_WEIGHT, length=4)
    R: tuple[float, ...] = param((1e-3, 1e-3, 1e-3, 1e-3), unit="", doc="weights on (F, tau) error",
                                 lo=MIN_CONTROL_WEIGHT, hi=MAX_WEIGHT, length=4)
    solver: str = param("daqp", unit="", doc="RTI's QP solver: daqp (the step compiled to C), qpoases (in "
                        "CasADi, the paper's)", choices=("daqp", "qpoases"))

    def __post_init__(self) -> None:
        _validate(self, "attitude")


@dataclass(frozen=True)
class Sim:
    """The co-simulation clock and the plant's integrator."""

    dt: float = param(0.001, unit="s", doc="plant step = one tick", lo=1e-6, hi=1.0)
    substeps: int = param(1, unit="", doc="RK4 sub-steps per plant step", lo=1, hi=1000)
    command_timeout: float = param(0.25, unit="s", doc="realtime: the plant holds the last motor command at most "
                                   "this long, then cuts the motors (failsafe)", lo=0.0, lo_open=True, hi=60.0)
    accept_window: float = param(0.1, unit="s", doc="realtime: inputs stamped further than this ahead of (or "
                                 "behind) what a receiver expects from its own clock are rejected",
                                 lo=0.0, lo_open=True, hi=60.0)

    def __post_init__(self) -> None:
        _validate(self, "sim")

    @property
    def dt_us(self) -> int:
        """Tick length in whole microseconds."""
        return round(self.dt * 1e6)


@dataclass(frozen=True)
class VerdictBounds:
    """What a run is judged by (``[verdict]``; :func:`foundation.verdict.judge`, docs/verdicts.md).

    The failure tolerances are **fractions** (of the position solves, of the attitude RTI
    steps); the rejected-input tolerance is a **count** over the whole run. A run is ``ok``
    only if it stays within every bound. The host bounds (``min_realtime_factor`` to
    ``max_stall_s``) say whether a realtime run's host kept real time (``host_overloaded``).
    """

    max_position_error_m: float = param(2.0, unit="m", doc="largest distance from the set point at any tick",
                                        lo=0.0, lo_open=True, hi=1e6)
    max_tilt_deg: float = param(60.0, unit="deg", doc="largest tilt of the body z axis from the vertical",
                                lo=0.0, lo_open=True, hi=180.0)
    max_solver_failures: float = param(0.05, unit="fraction", doc="tolerated fraction of position solves not converged",
                                       lo=0.0, hi=1.0)
    max_qp_failures: float = param(0.05, unit="fraction",
                                   doc="tolerated fraction of attitude RTI steps with a failed QP", lo=0.0, hi=1.0)
    max_overruns: float = param(0.05, unit="fraction", doc="tolerated fraction of position solves slower than h_p",
                                lo=0.0, hi=1.0)
    max_rejected_inputs: int = param(0, unit="count", doc="tolerated number of inputs refused over the run",
                                     lo=0, hi=1e12)
    max_touchdown_speed: float = param(1.0, unit="m/s", doc="fastest vertical speed at which the vehicle may touch "
                                       "the ground (faster: hard_landing; PX4 lands at 0.7 m/s, ArduCopter at 0.5)",
                                       lo=0.0, lo_open=True, hi=100.0)
    # did the host keep real time (realtime runs only; foundation.host, ``host_overloaded``)
    min_realtime_factor: float = param(0.9, unit="ratio", doc="realtime: least simulated time / wall time of the "
                                       "plant's clock for a host that kept real time", lo=0.0, hi=1.0)
    late_step_s: float = param(0.002, unit="s", doc="realtime: a plant step that runs later than this after its "
                               "deadline is late (default Table 1's h_a)", lo=0.0, lo_open=True, hi=10.0)
    max_late_steps: float = param(0.5, unit="fraction", doc="realtime: tolerated fraction of the plant's steps "
                                  "that ran later than late_step_s", lo=0.0, hi=1.0)
    max_step_lateness_s: float = param(0.2, unit="s", doc="realtime: the latest any one plant step may run after "
                                       "its deadline (below [sim] command_timeout: a plant stalled that long cuts "
                                       "the motors as it catches up)", lo=0.0, lo_open=True, hi=1e6)
    max_cpu_wait: float = param(0.6, unit="fraction", doc="realtime: tolerated share of a service's wall time "
                                "spent waiting for a CPU (on the run queue, or its cgroup throttled)",
                                lo=0.0, hi=1.0)
    max_stall_s: float = param(0.2, unit="s", doc="realtime: the longest any service's loop may go unrun by the "
                               "host (its threads not running; foundation.host.Stalls)", lo=0.0, lo_open=True,
                               hi=1e6)

    def __post_init__(self) -> None:
        _validate(self, "verdict")


@dataclass(frozen=True)
class Home:
    """Where the vehicle's local frame is on the Earth (``[home]``; docs/gcs.md): the origin of
    world NED, on the ground. The ground station sees HOME_POSITION and GLOBAL_POSITION_INT from it
    (a flat-Earth map of north/east metres onto latitude/longitude: exact enough for a flight of a
    few hundred metres)."""

    lat: float = param(47.397742, unit="deg", doc="latitude of the local origin (WGS84)", lo=-90.0, hi=90.0)
    lon: float = param(8.545594, unit="deg", doc="longitude of the local origin (WGS84)", lo=-180.0, hi=180.0)
    alt: float = param(488.0, unit="m", doc="altitude of the local origin above mean sea level", lo=-1000.0,
                       hi=10000.0)

    def __post_init__(self) -> None:
        _validate(self, "home")


@dataclass(frozen=True)
class Envelope:
    """Where a ground station may send the vehicle (``[envelope]``; docs/gcs.md): every set point
    (offboard, take-off, landing, reposition, mission item) must lie in the box and ask for at
    most ``speed``; the position stage's reference moves to a new set point at ``speed`` (or the
    slower speed asked)."""

    box_min: tuple[float, ...] = param((-10.0, -10.0, -5.0), unit="m", doc="least x, y, z (world NED; z down: "
                                       "-5 is 5 m above home)", lo=-1e4, hi=1e4, length=3)
    box_max: tuple[float, ...] = param((10.0, 10.0, 0.0), unit="m", doc="largest x, y, z (world NED; z = 0 is "
                                       "home's ground)", lo=-1e4, hi=1e4, length=3)
    speed: float = param(1.0, unit="m/s", doc="largest speed of the reference towards a set point", lo=0.0,
                         lo_open=True, hi=20.0)
    takeoff_altitude: float = param(1.0, unit="m", doc="take-off height above home when the command gives none",
                                    lo=0.0, lo_open=True, hi=1e4)
    land_speed: float = param(0.25, unit="m/s", doc="speed of the reference down to the ground when landing "
                              "(NAV_LAND, a mission's land item; at most speed): slow enough for the controllers, "
                              "whose model has no ground, to touch down below [verdict] max_touchdown_speed "
                              "without bouncing (the hop scenario's descent; at 1 m/s it touched down at 1.6 m/s)",
                              lo=0.0, lo_open=True, hi=20.0)
    reached: float = param(0.1, unit="m", doc="a set point is reached within this distance (and below a tenth "
                           "of speed): take-off, landing and mission items complete then", lo=0.0, lo_open=True,
                           hi=100.0)

    def __post_init__(self) -> None:
        _validate(self, "envelope")
        for i, axis in enumerate("xyz"):
            if self.box_min[i] >= self.box_max[i]:
                raise ConfigError(f"[envelope] box_min[{i}] = {self.box_min[i]:g} must be below box_max[{i}] = "
                                  f"{self.box_max[i]:g} (the box's {axis})")


#: the keys of a plant mapping (the map file's, and ``[plant]``'s besides ``fmu`` and ``map``)
PLANT_MAP_KEYS: tuple[str, ...] = ("inputs", "initial_state", "disturbance", "trust_scale", "names", "scale",
                                   "fmu_params")
_PLANT_TABLES = ("names", "scale", "fmu_params")


def _doc(doc: str, choices: tuple[str, ...] | None = None) -> dict[str, Any]:
    return {"unit": "", "doc": doc, "lo": None, "hi": None, "lo_open": False, "length": None, "choices": choices}


@dataclass(frozen=True)
class PlantSection:
    """``[plant]``: the plant that flies and, for a foreign FMU, its mapping (plain data, docs/fmu.md).

    The mapping fields are the map file's keys; :func:`plant.fmu.mapping.mapping_from_config`
    checks what they name and makes the ``FmuMapping``.
    """

    fmu: str = field(default="builtin", metadata=_doc("the plant: builtin or the path of an FMU (--plant)"))
    map: str = field(default="", metadata=_doc("a map file for a foreign FMU (--plant-map), instead of the "
                                               "inline keys below"))
    inputs: str = field(default="auto", metadata=_doc("FMU inputs: motor speeds, the wrench, or auto",
                                                      ("auto", "motors", "wrench")))
    initial_state: str = field(default="parameters", metadata=_doc(
        "how the scenario's initial state reaches the FMU: <state>_start parameters or the state outputs' "
        "start values", ("parameters", "start_values")))
    disturbance: bool = field(default=True, metadata=_doc("the FMU has the disturbance inputs d_x, d_y, d_z"))
    trust_scale: bool = field(default=False, metadata=_doc(
        "fly [plant.scale] as given where it contradicts a unit the FMU declares (else refused)"))
    names: Mapping[str, str] = field(default_factory=dict, metadata=_doc(
        "[plant.names] model quantity = FMU variable name (\"\" = the FMU has none)"))
    scale: Mapping[str, float | str] = field(default_factory=dict, metadata=_doc(
        "[plant.scale] model quantity = factor (FMU value = factor x model value) or a unit, e.g. \"rpm\""))
    fmu_params: Mapping[str, float | int | bool] = field(default_factory=dict, metadata=_doc(
        "[plant.fmu_params] FMU parameter = value, set before initialisation"))

    def __post_init__(self) -> None:
        for name in ("fmu", "map"):
            if not isinstance(getattr(self, name), str):
                raise ConfigError(f"[plant] {name} = {getattr(self, name)!r} must be a string (a path)")
        if not self.fmu.strip():
            raise ConfigError("[plant] fmu = '' must be builtin or the path of an FMU")
        for name in ("inputs", "initial_state"):
            choices = type(self).__dataclass_fields__[name].metadata["choices"]
            if getattr(self, name) not in choices:
                raise ConfigError(f"[plant] {name} = {getattr(self, name)!r} is invalid: allowed "
                                  f"{', '.join(map(repr, choices))}")
        for name in ("disturbance", "trust_scale"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"[plant] {name} = {getattr(self, name)!r} must be true or false")
        for name, kinds, what in (("names", (str,), "a string (the FMU's variable name)"),
                                  ("scale", (int, float, str), "a number or a unit name"),
                                  ("fmu_params", (int, float, bool), "a number or a boolean")):
            table = getattr(self, name)
            if not isinstance(table, Mapping):
                raise ConfigError(f"[plant] {name} = {table!r} must be a table ([plant.{name}])")
            for key, value in table.items():
                if not isinstance(value, kinds) or (name == "scale" and isinstance(value, bool)):
                    raise ConfigError(f"[plant.{name}] {key} = {value!r} must be {what}")
            object.__setattr__(self, name, dict(table))
        if self.map and self.mapping_given:
            raise ConfigError(f"[plant] map = {self.map!r} and inline mapping keys "
                              f"({', '.join(self.mapping_keys())}): give one or the other")

    def __hash__(self) -> int:  # the tables are dicts: hash their items (Config stays hashable)
        return hash(tuple(tuple(sorted(dict(v).items())) if k in _PLANT_TABLES else v
                          for k, v in ((f.name, getattr(self, f.name)) for f in dataclasses.fields(self))))

    def mapping_keys(self) -> list[str]:
        """The inline mapping keys that differ from the defaults."""
        default = PlantSection()
        return [k for k in PLANT_MAP_KEYS if getattr(self, k) != getattr(default, k)]

    @property
    def mapping_given(self) -> bool:
        """Does the section map the FMU inline (any mapping key not at its default)?"""
        return bool(self.mapping_keys())

    def mapping(self) -> dict[str, Any]:
        """The inline mapping as the map file's plain data (only the keys given)."""
        return {k: getattr(self, k) for k in self.mapping_keys()}


@dataclass(frozen=True)
class Config:
    """The whole configuration: airframe, both stages, the simulation clock, the verdict's bounds, the plant."""

    airframe: Airframe = field(default_factory=Airframe)
    position: PositionStage = field(default_factory=PositionStage)
    attitude: AttitudeStage = field(default_factory=AttitudeStage)
    sim: Sim = field(default_factory=Sim)
    verdict: VerdictBounds = field(default_factory=VerdictBounds)
    plant: PlantSection = field(default_factory=PlantSection)
    home: Home = field(default_factory=Home)
    envelope: Envelope = field(default_factory=Envelope)

    def __post_init__(self) -> None:
        if abs(self.sim.dt * 1e6 - self.sim.dt_us) > 1e-6:
            raise ConfigError(f"[sim] dt = {self.sim.dt!r} must be a whole number of microseconds")
        for section, h in (("attitude", self.attitude.h), ("position", self.position.h)):
            ratio = h / self.sim.dt
            if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
                raise ConfigError(f"[{section}] h = {h!r} s must be a whole multiple of "
                                  f"[sim] dt = {self.sim.dt!r} s")
        if self.ticks_p % self.ticks_a:
            raise ConfigError(f"[position] h = {self.position.h!r} s must be a whole multiple of "
                              f"[attitude] h = {self.attitude.h!r} s")

    @functools.cached_property  # read every tick: computed once (the config is frozen)
    def ticks_a(self) -> int:
        """Plant ticks per attitude sample."""
        return round(self.attitude.h / self.sim.dt)

    @functools.cached_property  # read every tick: computed once (the config is frozen)
    def ticks_p(self) -> int:
        """Plant ticks per position sample."""
        return round(self.position.h / self.sim.dt)

    @functools.cached_property  # read every tick: computed once (the config is frozen)
    def ratio(self) -> int:
        """``h_p / h_a``: attitude samples per position sample (a whole number >= 1, checked here)."""
        return self.ticks_p // self.ticks_a

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain-data form (for metadata in result files)."""
        return {s: {k: (list(v) if isinstance(v, tuple) else dict(v) if isinstance(v, Mapping) else v)
                    for k, v in dataclasses.asdict(getattr(self, s)).items()}
                for s in _SECTIONS}

    def replace(self, **sections: Mapping[str, Any]) -> Config:
        """A copy with some fields of some sections overridden, validated."""
        return from_dict({**self.to_dict(), **{k: {**self.to_dict()[k], **v} for k, v in sections.items()}})


_SECTIONS: dict[str, type] = {"airframe": Airframe, "position": PositionStage,
                              "attitude": AttitudeStage, "sim": Sim, "verdict": VerdictBounds, "plant": PlantSection,
                              "home": Home, "envelope": Envelope}


def _plant_section(values: Mapping[str, Any], source: Path | None) -> PlantSection:
    """``[plant]``, its paths made relative to the config file's folder; errors name the file."""
    where = f"{source}: " if source is not None else ""
    known = {f.name for f in dataclasses.fields(PlantSection)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"{where}[plant] has unknown key {unknown[0]!r}; known: {', '.join(sorted(known))}")
    vals = dict(values)
    if source is not None:
        for key in ("fmu", "map"):
            v = vals.get(key)
            if isinstance(v, str) and v and v != "builtin" and not Path(v).is_absolute():
                vals[key] = str(source.parent / v)
    try:
        return PlantSection(**vals)
    except ConfigError as exc:
        raise ConfigError(f"{where}{exc}") from None


def from_dict(data: Mapping[str, Any], source: Path | None = None) -> Config:
    """Build a validated :class:`Config` from nested plain data (e.g. parsed TOML from ``source``)."""
    sections: dict[str, Any] = {}
    for name, values in data.items():
        if name not in _SECTIONS:
            raise ConfigError(f"unknown config section [{name}]; allowed: {', '.join(_SECTIONS)}")
        cls = _SECTIONS[name]
        if not isinstance(values, Mapping):
            raise ConfigError(f"[{name}] must be a table of values")
        if cls is PlantSection:
            sections[name] = _plant_section(values, source)
            continue
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"[{name}] has unknown field {unknown[0]!r}; known: {', '.join(sorted(known))}")
        try:
            sections[name] = cls(**values)
        except TypeError as exc:  # pragma: no cover - guarded by the unknown-field check
            raise ConfigError(f"[{name}] {exc}") from None
    return Config(**sections)


def load(path: str | Path | None) -> Config:
    """Load a TOML config file over the defaults; ``None`` gives the defaults (Table 1)."""
    if path is None:
        return Config()
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {str(p)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {str(p)!r} is not valid TOML: {exc}") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {str(p)!r} is a directory, not a TOML file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {str(p)!r} is not a TOML file: not UTF-8 text ({exc.reason} at byte "
                          f"{exc.start})") from None
    except OSError as exc:
        raise ConfigError(f"config file {str(p)!r} cannot be read: {exc.strerror or exc}") from None
    return from_dict(data, p)


def describe() -> str:
    """A table of every parameter: section, name, default, unit, range, description."""
    rows = [(f"[{section}] {f.name}", f) for section, cls in _SECTIONS.items() for f in dataclasses.fields(cls)]
    width = max(len(name) for name, _ in rows)
    lines = []
    for name, f in rows:
        m = f.metadata
        default = f.default if f.default is not dataclasses.MISSING else "{}"
        lines.append(f"{name:{width}s} = {default!s:42s} {m['unit']:16s} {_range_text(m):28s} {m['doc']}")
    return "\n".join(lines)
