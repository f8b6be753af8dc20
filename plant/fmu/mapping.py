"""What the plant needs of an FMU, how our variable names map to the FMU's, and the checks.

:func:`inspect_fmu` opens an FMU file once, checks it (zip, modelDescription.xml, FMI
version 2.0 or 3.0, co-simulation, a binary for this platform, every required variable with
the right causality and type) and returns an :class:`FmuInterface` naming the value
references the plant uses.
Every failed check is one :class:`FmuError` line such as
``plant.fmu: not a quadrotor plant: missing output 'vz'``.

:func:`load_mapping` reads a mapping file (``--plant-map MAP.toml``, docs/fmu.md) and
:func:`mapping_from_config` the config's ``[plant]`` section into an :class:`FmuMapping`; both
check every key and value and name the file and the key in their one-line errors.
"""

from __future__ import annotations

import math
import os
import tomllib
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal
from xml.etree import ElementTree as ET

import fmpy
from fmpy.model_description import ModelDescription, ModelVariable

from foundation.config import PlantSection
from foundation.errors import EXIT_USAGE, QuadcascadeError
from foundation.state import STATE_NAMES
from model.ground import GROUND_PARAM
from model.quadrotor import MOTOR_STATES, parameter_names


class FmuError(QuadcascadeError, RuntimeError):
    """An FMU cannot be built, is not a usable quadrotor plant, or failed while running (a user
    error: exit code 2, one line)."""

    code = EXIT_USAGE


MOTOR_INPUTS: tuple[str, ...] = ("omega0", "omega1", "omega2", "omega3")
WRENCH_INPUTS: tuple[str, ...] = ("F", "tau_x", "tau_y", "tau_z")
DISTURBANCE_INPUTS: tuple[str, ...] = ("d_x", "d_y", "d_z")
START_SUFFIX = "_start"
MOTOR_STARTS: tuple[str, ...] = tuple(m + START_SUFFIX for m in MOTOR_STATES)
#: The parameters the plant recognises: the airframe's (model.quadrotor's parameter vector), tau_motor and
#: the ground's height ground_z (model.ground; the plant sets it from the scenario when the FMU has it).
RECOGNISED_PARAMS: tuple[str, ...] = (*parameter_names("motorlag_gyro"), GROUND_PARAM)
SUPPORTED_FMI = ("2.0", "3.0")

#: Every name a mapping may map (our side).
OUR_NAMES: frozenset[str] = frozenset(
    STATE_NAMES + tuple(s + START_SUFFIX for s in STATE_NAMES) + MOTOR_INPUTS + WRENCH_INPUTS
    + DISTURBANCE_INPUTS + RECOGNISED_PARAMS + MOTOR_STARTS)

_REAL_TYPES = ("Real", "Float64")
_INT_TYPES = ("Integer", "Enumeration", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")
_PARAM_TYPES = (*_REAL_TYPES, "Float32", *_INT_TYPES, "Boolean")

#: Our unit of every name a mapping may map (the built-in model's, SI).
_STATE_UNITS = {"px": "m", "py": "m", "pz": "m", "vx": "m/s", "vy": "m/s", "vz": "m/s", "qw": "1", "qx": "1",
                "qy": "1", "qz": "1", "wx": "rad/s", "wy": "rad/s", "wz": "rad/s"}
OUR_UNITS: dict[str, str] = {
    **_STATE_UNITS, **{s + START_SUFFIX: u for s, u in _STATE_UNITS.items()},
    **{n: "rad/s" for n in MOTOR_INPUTS}, "F": "N", "tau_x": "N.m", "tau_y": "N.m", "tau_z": "N.m",
    **{n: "rad/s2" for n in DISTURBANCE_INPUTS}, **{n: "rad/s" for n in MOTOR_STARTS},
    "mass": "kg", "Ixx": "kg.m2", "Iyy": "kg.m2", "Izz": "kg.m2", "a": "N.s2/rad2", "b": "N.m.s2/rad2",
    "c": "N.m.s2/rad2", "tau_motor": "s", GROUND_PARAM: "m",
}
_RAD = 180.0 / math.pi
#: Units a mapping's ``[scale]`` may name instead of a number: our unit -> {unit: FMU value per our unit}.
UNIT_FACTORS: dict[str, dict[str, float]] = {
    "m": {"m": 1.0, "cm": 100.0, "mm": 1000.0, "km": 1e-3, "ft": 1.0 / 0.3048, "in": 1.0 / 0.0254},
    "m/s": {"m/s": 1.0, "cm/s": 100.0, "mm/s": 1000.0, "km/h": 3.6, "ft/s": 1.0 / 0.3048},
    "1": {"1": 1.0},
    "rad/s": {"rad/s": 1.0, "rpm": 60.0 / (2.0 * math.pi), "1/min": 60.0 / (2.0 * math.pi),
              "rev/s": 1.0 / (2.0 * math.pi), "deg/s": _RAD},
    "rad/s2": {"rad/s2": 1.0, "deg/s2": _RAD},
    "N": {"N": 1.0, "mN": 1000.0, "kN": 1e-3},
    "N.m": {"N.m": 1.0, "mN.m": 1000.0, "N.mm": 1000.0},
    "kg": {"kg": 1.0, "g": 1000.0},
    "kg.m2": {"kg.m2": 1.0, "g.cm2": 1e7, "g.mm2": 1e9},
    "N.s2/rad2": {"N.s2/rad2": 1.0},
    "N.m.s2/rad2": {"N.m.s2/rad2": 1.0},
    "s": {"s": 1.0, "ms": 1000.0},
}
#: The keys of a mapping file (and of the config's ``[plant]`` mapping).
MAP_KEYS: tuple[str, ...] = ("inputs", "initial_state", "disturbance", "trust_scale", "names", "scale",
                             "fmu_params")
_INPUT_KINDS = ("auto", "motors", "wrench")
_INITIAL_MODES = ("parameters", "start_values")
ParamValue = float | int | bool


def normalise_unit(text: str) -> str:
    """``rad/s^2`` -> ``rad/s2``, ``N*m`` / ``N·m`` -> ``N.m`` (the spellings a map may use)."""
    return text.strip().replace(" ", "").replace("^", "").replace("²", "2").replace("*", ".").replace("·", ".")


def unit_factor(ours: str, unit: str) -> float | None:
    """FMU value per our value when the FMU's quantity ``ours`` is in ``unit`` (None: not a unit of it)."""
    table = UNIT_FACTORS.get(OUR_UNITS.get(ours, ""), {})
    return table.get(normalise_unit(unit))


@dataclass(frozen=True)
class FmuMapping:
    """How our variable names (``px``, ``omega0``, ``mass``, ...) map onto an FMU's variables.

    ``names`` maps our name to the FMU's variable name; names not listed map to themselves
    (the default matches FMUs built by :func:`plant.fmu.build.build_fmu`), and ``None``
    means "the FMU has no such variable" (only allowed for optional ones: parameters,
    motor starts). ``scale`` gives, per our name, the factor ``FMU value = scale * our
    value`` (e.g. ``60 / (2 pi)`` for an FMU whose motor speeds are in rpm); the initial
    state ``<state>_start`` uses the state's factor unless it has its own.

    ``inputs``: ``"auto"`` picks motor inputs ``omega0..3`` if present, else the wrench
    ``F, tau_x, tau_y, tau_z``. ``initial_state``: ``"parameters"`` writes the initial state
    into parameters ``<state>_start`` (ours); ``"start_values"`` writes it as start values of
    the state outputs themselves (they must have ``initial="exact"`` or ``"approx"``).
    ``disturbance=False`` for an FMU without disturbance inputs (then sigma must be 0).
    ``trust_scale=True``: fly the scales as given where they contradict a unit the FMU declares
    (by default such a contradiction is refused: :func:`unit_conflicts`).
    """

    names: Mapping[str, str | None] = field(default_factory=dict)
    scale: Mapping[str, float] = field(default_factory=dict)
    inputs: Literal["auto", "motors", "wrench"] = "auto"
    initial_state: Literal["parameters", "start_values"] = "parameters"
    disturbance: bool = True
    trust_scale: bool = False
    #: the FMU's own parameters to set before initialisation, by the FMU's names (e.g. ``{"gyro": 0}``)
    fmu_params: Mapping[str, ParamValue] = field(default_factory=dict)
    #: where the mapping came from (a map file, the config's ``[plant]``), for messages and reports
    source: str = ""
    #: the TOML table holding the mapping's keys: "" (a map file) or "plant" (the config)
    section: str = ""

    def __post_init__(self) -> None:
        for key in list(self.names) + list(self.scale):
            if key not in OUR_NAMES:
                raise FmuError(f"FMU mapping: unknown name {key!r}; known: {', '.join(sorted(OUR_NAMES))}")
        for key, pv in self.fmu_params.items():
            if not isinstance(pv, (bool, int, float)) or not math.isfinite(pv):
                raise FmuError(f"FMU mapping: fmu_params {key} = {pv!r} must be a finite number or a boolean")
        for key, value in self.scale.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value == 0:
                raise FmuError(f"FMU mapping: scale of {key!r} = {value!r} must be finite and nonzero")
        if self.inputs not in ("auto", "motors", "wrench"):
            raise FmuError(f"FMU mapping: inputs = {self.inputs!r}: allowed 'auto', 'motors', 'wrench'")
        if self.initial_state not in ("parameters", "start_values"):
            raise FmuError(f"FMU mapping: initial_state = {self.initial_state!r}: allowed 'parameters', "
                           "'start_values'")

    def table(self, name: str) -> str:
        """How the map's source names its table ``name``: ``[fmu_params]`` or ``[plant.fmu_params]``."""
        return f"[{self.section}.{name}]" if self.section else f"[{name}]"

    @property
    def is_default(self) -> bool:
        """Is this the identity mapping (the FMUs :func:`plant.fmu.build.build_fmu` makes)?"""
        return (not self.names and not self.scale and not self.fmu_params and self.inputs == "auto"
                and self.initial_state == "parameters" and self.disturbance and not self.trust_scale)

    def fmu_name(self, ours: str) -> str | None:
        """The FMU's name for our variable ``ours`` (None: not in the FMU)."""
        return self.names.get(ours, ours)

    def factor(self, ours: str) -> float:
        """``FMU value = factor * our value``."""
        if ours in self.scale:
            return float(self.scale[ours])
        if ours.endswith(START_SUFFIX) and ours[: -len(START_SUFFIX)] in self.scale:
            return float(self.scale[ours[: -len(START_SUFFIX)]])
        return 1.0


def missing_file(p: Path, what: str, env: str) -> str:
    """The message for a file ``p`` (an FMU, a map file) that does not exist or is a directory.

    Inside a container (``QC_FMU_HOST_DIR`` set to the host folder mounted at ``/fmus``) it says
    that the path is looked up inside the container and what to give instead."""
    given = f"{env}={p}" if os.environ.get(env) == str(p) else f"{str(p)!r}"
    if p.is_dir():
        return f"{what} {given} is a directory, not {'an .fmu' if what == 'FMU' else 'a TOML'} file"
    host = os.environ.get("QC_FMU_HOST_DIR")
    if host:
        inside = Path("/fmus") / p.name
        hint = (f"is {p.name} in {host}?" if p.parent == Path("/fmus")
                else f"give {env + '=' if given.startswith(env) else ''}{inside}")
        return (f"{what} {given} does not exist inside the container; the host folder {host} is mounted at "
                f"/fmus: {hint}")
    return f"{what} {given} does not exist"


def _kind(value: object) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    return "a table" if isinstance(value, Mapping) else "an array" if isinstance(value, list) else "a value"


def mapping_from_dict(data: Mapping[str, Any], file: str, table: str = "") -> FmuMapping:
    """An :class:`FmuMapping` from a map file's plain data (``table`` = ``"plant"``: the config's
    ``[plant]`` section, whose ``fmu`` / ``map`` keys are not the mapping's). Every error is one
    line naming ``file`` and the key."""
    def key(name: str) -> str:
        return f"[{table}] {name}" if table else name

    def sub(name: str) -> str:
        return f"[{table}.{name}]" if table else f"[{name}]"

    def err(text: str) -> FmuError:
        return FmuError(f"{file}: {text}")

    extra = ("fmu", "map") if table else ()
    for k in data:
        if k not in MAP_KEYS and k not in extra:
            raise err(f"unknown key {key(k)!r}; known: {', '.join(MAP_KEYS)}" if not table else
                      f"[{table}] has unknown key {k!r}; known: {', '.join((*extra, *MAP_KEYS))}")
    inputs = data.get("inputs", "auto")
    if inputs not in _INPUT_KINDS:
        raise err(f"{key('inputs')} = {inputs!r} is invalid: allowed {', '.join(map(repr, _INPUT_KINDS))}")
    initial = data.get("initial_state", "parameters")
    if initial not in _INITIAL_MODES:
        raise err(f"{key('initial_state')} = {initial!r} is invalid: allowed "
                  f"{', '.join(map(repr, _INITIAL_MODES))}")
    disturbance, trust_scale = data.get("disturbance", True), data.get("trust_scale", False)
    for name, flag in (("disturbance", disturbance), ("trust_scale", trust_scale)):
        if not isinstance(flag, bool):
            raise err(f"{key(name)} = {flag!r} must be true or false")

    def tab(name: str) -> Mapping[str, Any]:
        t = data.get(name, {})
        if not isinstance(t, Mapping):
            raise err(f"{key(name)} = {t!r} must be a table {sub(name)}")
        return t

    def known_quantity(tname: str, k: str) -> None:
        if k not in OUR_NAMES:
            raise err(f"{sub(tname)} {k}: unknown model quantity; known: {', '.join(sorted(OUR_NAMES))}")

    names: dict[str, str | None] = {}
    taken: dict[str, str] = {}
    for k, v in tab("names").items():
        known_quantity("names", k)
        if not isinstance(v, str):
            raise err(f"{sub('names')} {k} = {v!r} must be a string (the FMU's variable name), not {_kind(v)}")
        if v and v in taken:
            raise err(f"{sub('names')} {k} = {v!r}: {v!r} is already the FMU variable of {taken[v]}")
        if v:
            taken[v] = k
        names[k] = v or None
    scale: dict[str, float] = {}
    for k, v in tab("scale").items():
        known_quantity("scale", k)
        if isinstance(v, str):
            f = unit_factor(k, v)
            if f is None:
                units = ", ".join(UNIT_FACTORS.get(OUR_UNITS[k], {}))
                raise err(f"{sub('scale')} {k} = {v!r} is not a unit of {k} ({OUR_UNITS[k]}); give a number "
                          f"(FMU value = scale x model value) or one of: {units}")
            scale[k] = f
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            raise err(f"{sub('scale')} {k} = {v!r} must be a number (FMU value = scale x model value) or a "
                      f"unit name, not {_kind(v)}")
        elif not math.isfinite(v) or v == 0:
            raise err(f"{sub('scale')} {k} = {v!r} must be finite and nonzero (FMU value = scale x model value)")
        else:
            scale[k] = float(v)
    params: dict[str, ParamValue] = {}
    for k, v in tab("fmu_params").items():
        if isinstance(v, bool):
            params[k] = v
        elif not isinstance(v, (int, float)) or not math.isfinite(v):
            raise err(f"{sub('fmu_params')} {k} = {v!r} must be a finite number or true/false, not {_kind(v)}")
        else:
            params[k] = v
    return FmuMapping(names=names, scale=scale, inputs=inputs, initial_state=initial, disturbance=disturbance,
                      trust_scale=trust_scale, fmu_params=params, source=file, section=table)


def load_mapping(path: str | Path) -> FmuMapping:
    """Read a map file (TOML, docs/fmu.md) into an :class:`FmuMapping`; one-line errors naming the file."""
    p = Path(path)
    if not p.is_file():
        raise FmuError(missing_file(p, "map file", "PLANT_MAP"))
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise FmuError(f"{p}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FmuError(f"{p}: cannot read the map file: {exc}") from None
    return mapping_from_dict(data, str(p))


def mapping_from_config(section: PlantSection, file: str | Path | None) -> FmuMapping | None:
    """The mapping of the config's ``[plant]`` (its ``map`` file or its inline keys), None if it has none."""
    if section.map:
        return load_mapping(section.map)
    if not section.mapping_given:
        return None
    return mapping_from_dict(section.mapping(), str(file) if file is not None else "config", "plant")


@dataclass(frozen=True)
class FmuVar:
    """One FMU variable the plant uses."""

    ours: str
    name: str
    vr: int
    scale: float
    unit: str | None
    causality: str
    start: float | None

    def label(self) -> str:
        return self.name if self.name == self.ours else f"{self.ours} -> {self.name}"


@dataclass(frozen=True)
class FmuParam:
    """One of the FMU's own parameters a mapping sets (``[fmu_params]``), checked against its type."""

    name: str
    vr: int
    type: str  #: the FMU's type: Real, Integer, Boolean (FMI 2), Float64, Int32, ... (FMI 3)
    value: ParamValue  #: converted to the type (float, int or bool)
    start: str | None  #: the FMU's own start value (shown by ``fmu check``)


@dataclass(frozen=True)
class FmuInterface:
    """An FMU checked to be a quadrotor plant, with the variables the plant reads and writes."""

    path: Path
    model_description: ModelDescription
    input_kind: Literal["motors", "wrench"]
    controls: tuple[FmuVar, ...]
    disturbance: tuple[FmuVar, ...]
    outputs: tuple[FmuVar, ...]
    initial: tuple[FmuVar, ...]
    motor_initial: tuple[FmuVar, ...]
    airframe_params: dict[str, FmuVar]
    mapping: FmuMapping
    fmu_params: tuple[FmuParam, ...] = ()

    @property
    def fmi_version(self) -> str:
        return str(self.model_description.fmiVersion)

    @property
    def is_fmi3(self) -> bool:
        return is_fmi3(self.model_description)

    @property
    def model_name(self) -> str:
        return str(self.model_description.modelName)

    @property
    def model_identifier(self) -> str:
        return str(self.model_description.coSimulation.modelIdentifier)

    @property
    def guid(self) -> str:
        """The GUID (FMI 2.0) or instantiation token (FMI 3.0)."""
        return str(self.model_description.guid)

    @property
    def step_size(self) -> float | None:
        """The FMU's suggested step size (DefaultExperiment), if it gives one."""
        de = self.model_description.defaultExperiment
        if de is None or de.stepSize is None:
            return None
        return float(de.stepSize)

    def variable(self, name: str) -> ModelVariable | None:
        return next((v for v in self.model_description.modelVariables if v.name == name), None)

    @property
    def parameters(self) -> list[ModelVariable]:
        return [v for v in self.model_description.modelVariables if v.causality == "parameter"]


def _unit(v: ModelVariable) -> str | None:
    if v.unit is not None:
        return str(v.unit)
    if v.declaredType is not None and getattr(v.declaredType, "unit", None) is not None:
        return str(v.declaredType.unit)
    return None


def _start(v: ModelVariable) -> float | None:
    try:
        return None if v.start is None else float(v.start)
    except (TypeError, ValueError):
        return None


def is_fmi3(md: ModelDescription) -> bool:
    """Is this the model description of an FMI 3.0 FMU?"""
    return str(md.fmiVersion).startswith("3.")


def binary_platform(md: ModelDescription) -> str:
    """The folder under ``binaries/`` that holds this platform's binary (FMI 3.0: the platform
    tuple, e.g. ``x86_64-linux``; FMI 2.0: e.g. ``linux64``)."""
    return str(fmpy.platform_tuple if is_fmi3(md) else fmpy.platform)


def _platform_binaries(names: list[str], model_identifier: str, fmi3: bool = False) -> tuple[bool, list[str]]:
    """Is there a binary of ``model_identifier`` for this platform? And which platforms have one.

    FMI 3.0 binaries must be under the platform tuple (``binaries/x86_64-linux/``), where fmpy
    loads them from."""
    ext = fmpy.sharedLibraryExtension
    if fmi3:
        wanted = {f"binaries/{fmpy.platform_tuple}/{model_identifier}{ext}"}
    else:
        wanted = {f"binaries/{fmpy.platform}/{model_identifier}{ext}",
                  f"binaries/{fmpy.platform_tuple}/{model_identifier}{ext}"}
    found = sorted({n.split("/")[1] for n in names
                    if n.startswith("binaries/") and n.count("/") >= 2 and not n.endswith("/")})
    return bool(wanted & set(names)), found


def read_checked(path: str | Path) -> tuple[Path, ModelDescription]:
    """Open ``path`` as an FMI 2.0 or 3.0 co-simulation FMU with a binary for this platform."""
    p = Path(path)
    where = p.name
    if not p.is_file():
        raise FmuError(missing_file(p, "FMU", "PLANT_FMU"))
    if not zipfile.is_zipfile(p):
        raise FmuError(f"{where}: not an FMU: the file is not a zip archive")
    try:
        with zipfile.ZipFile(p) as zf:
            names = zf.namelist()
    except (zipfile.BadZipFile, OSError) as exc:
        raise FmuError(f"{where}: not an FMU: cannot read the zip archive ({exc})") from None
    if "modelDescription.xml" not in names:
        raise FmuError(f"{where}: not an FMU: no modelDescription.xml in the archive")
    try:
        with zipfile.ZipFile(p) as zf:
            version = ET.fromstring(zf.read("modelDescription.xml")).get("fmiVersion")
    except (ET.ParseError, zipfile.BadZipFile, OSError) as exc:
        raise FmuError(f"{where}: invalid modelDescription.xml: {' '.join(str(exc).split())}") from None
    if version not in SUPPORTED_FMI:
        raise FmuError(f"{where}: unsupported FMI version {version!r}; the plant supports FMI "
                       f"{', '.join(SUPPORTED_FMI)}")
    try:
        md = fmpy.read_model_description(str(p), validate=False)
    except Exception as exc:  # fmpy raises plain Exceptions (and lxml errors) on bad content
        text = " ".join(str(exc).split())
        raise FmuError(f"{where}: invalid modelDescription.xml: {text[:300]}") from None
    if md.coSimulation is None:
        kinds = [n for n, i in (("ModelExchange", md.modelExchange),
                                ("ScheduledExecution", getattr(md, "scheduledExecution", None))) if i is not None]
        raise FmuError(f"{where}: {' and '.join(kinds) or 'no interface'} only; quadcascade needs an FMI "
                       "CoSimulation interface (ModelExchange and ScheduledExecution are not supported)")
    ok, found = _platform_binaries(names, md.coSimulation.modelIdentifier, is_fmi3(md))
    if not ok:
        have = ", ".join(found) if found else "none"
        raise FmuError(f"{where}: no binary for this platform ({binary_platform(md)}): "
                       f"{md.coSimulation.modelIdentifier}{fmpy.sharedLibraryExtension} not in binaries/; "
                       f"binaries found: {have}")
    return p, md


class _Resolver:
    """Finds the FMU variables for our names through the mapping, each checked (causality, type, shape)."""

    def __init__(self, where: str, md: Any, mp: FmuMapping) -> None:
        self.where, self.mp, self.fmi3 = where, mp, is_fmi3(md)
        self.by_name: dict[str, ModelVariable] = {v.name: v for v in md.modelVariables}

    def bad(self, msg: str) -> FmuError:
        src = f" (mapping {self.mp.source})" if self.mp.source else ""
        return FmuError(f"{self.where}: not a quadrotor plant: {msg}{src}")

    @staticmethod
    def label(ours: str, name: str) -> str:
        return f"'{name}'" if name == ours else f"'{name}' (for '{ours}')"

    def find(self, ours: str, role: str, causality: str, *, required: bool = True) -> FmuVar | None:
        """The FMU variable of ``ours`` (None for an optional one the FMU does not have)."""
        name = self.mp.fmu_name(ours)
        if name is None:
            if required:
                raise self.bad(f"{role} '{ours}' is required but the mapping gives it no FMU variable")
            return None
        v = self.by_name.get(name)
        if v is None:
            if required or ours in self.mp.names:  # a name the mapping gives must exist
                raise self.bad(f"missing {role} {self.label(ours, name)}")
            return None
        what = f"{role} {self.label(ours, name)}"
        if v.causality != causality:
            raise self.bad(f"{what} has causality '{v.causality}', expected '{causality}'")
        if self.fmi3 and v.type != "Float64":
            raise self.bad(f"{what} is of type {v.type}, expected Float64")
        if v.type not in _REAL_TYPES:
            raise self.bad(f"{what} is of type {v.type}, expected Real")
        if self.fmi3 and v.dimensions:
            raise self.bad(f"{what} is an array, expected a scalar")
        return FmuVar(ours, name, int(v.valueReference), self.mp.factor(ours), _unit(v), str(v.causality),
                      _start(v))

    def required(self, ours: str, role: str, causality: str) -> FmuVar:
        var = self.find(ours, role, causality)
        assert var is not None
        return var

    def has_input(self, ours: str) -> bool:
        name = self.mp.fmu_name(ours)
        v = self.by_name.get(name) if name is not None else None
        return v is not None and v.causality == "input"

    def input_kind(self) -> Literal["motors", "wrench"]:
        """The mapping's ``inputs``; ``auto``: motor inputs if the FMU has them all, else wrench inputs."""
        if self.mp.inputs != "auto":
            return self.mp.inputs
        if all(self.has_input(n) for n in MOTOR_INPUTS):
            return "motors"
        if all(self.has_input(n) for n in WRENCH_INPUTS):
            return "wrench"
        missing = next(n for n in MOTOR_INPUTS if not self.has_input(n))
        raise self.bad(f"missing input {self.label(missing, self.mp.fmu_name(missing) or missing)} (needs motor "
                       f"inputs {', '.join(MOTOR_INPUTS)} or wrench inputs {', '.join(WRENCH_INPUTS)})")

    def initial_state(self, outputs: tuple[FmuVar, ...]) -> tuple[FmuVar, ...]:
        """The variables that set the initial state: parameters, or the outputs' start values."""
        if self.mp.initial_state == "parameters":
            return tuple(self.required(n + START_SUFFIX, "initial-state parameter", "parameter")
                         for n in STATE_NAMES)
        for var in outputs:
            if self.by_name[var.name].initial not in ("exact", "approx"):
                raise self.bad(f"output {self.label(var.ours, var.name)} has initial="
                               f"'{self.by_name[var.name].initial}', so its start value cannot set the initial "
                               "state (use initial-state parameters)")
        return outputs


def inspect_fmu(path: str | Path, mapping: FmuMapping | None = None) -> FmuInterface:
    """Check that ``path`` is an FMU the plant can run and resolve the variables it uses."""
    mp = mapping or FmuMapping()
    p, md = read_checked(path)
    r = _Resolver(p.name, md, mp)
    kind = r.input_kind()
    names = MOTOR_INPUTS if kind == "motors" else WRENCH_INPUTS
    controls = tuple(r.required(n, "input", "input") for n in names)
    disturbance = tuple(r.required(n, "input", "input") for n in DISTURBANCE_INPUTS) if mp.disturbance else ()
    outputs = tuple(r.required(n, "output", "output") for n in STATE_NAMES)
    initial = r.initial_state(outputs)
    found_motor = [r.find(n, "motor initial-speed parameter", "parameter", required=False) for n in MOTOR_STARTS]
    motor_initial = tuple(v for v in found_motor if v is not None)
    motor_initial = motor_initial if len(motor_initial) == len(MOTOR_STARTS) else ()
    params = {n: v for n in RECOGNISED_PARAMS
              if (v := r.find(n, "parameter", "parameter", required=False)) is not None}
    fi = FmuInterface(p, md, kind, controls, disturbance, outputs, initial, motor_initial, params, mp,
                      _fmu_params(mp, r.by_name, p.name))
    conflicts = unit_conflicts(fi)
    if conflicts and not mp.trust_scale:
        raise FmuError(f"{mp.source or p.name}: the mapping contradicts the FMU's units: {'; '.join(conflicts)} "
                       f"(or trust_scale = true{' in [plant]' if mp.section else ''} to fly the scale as given; "
                       "docs/fmu.md)")
    return fi


def _fmu_params(mp: FmuMapping, by_name: Mapping[str, ModelVariable], where: str) -> tuple[FmuParam, ...]:
    """The mapping's ``[fmu_params]``, each checked to be a settable parameter of a matching type."""
    out = []
    src = f"{mp.source}: " if mp.source else ""
    for name, value in mp.fmu_params.items():
        what = f"{where}: {src}{mp.table('fmu_params')} {name} = {value!r}"
        v = by_name.get(name)
        if v is None:
            known = ", ".join(n for n, x in by_name.items() if x.causality == "parameter") or "none"
            raise FmuError(f"{what}: the FMU has no variable {name!r}; its parameters: {known}")
        if v.causality != "parameter" or v.variability == "constant":
            what_it_is = "a constant" if v.variability == "constant" else f"causality '{v.causality}'"
            raise FmuError(f"{what}: {name!r} is not a parameter the plant can set ({what_it_is})")
        kind = str(v.type)
        converted: ParamValue
        if kind not in _PARAM_TYPES:
            raise FmuError(f"{what}: {name!r} is of type {kind}; [fmu_params] sets Real, Integer and Boolean ones")
        if kind == "Boolean":
            if not (isinstance(value, bool) or value in (0, 1)):
                raise FmuError(f"{what}: {name!r} is a Boolean parameter: give true, false, 1 or 0")
            converted = bool(value)
        elif kind in _INT_TYPES:
            if isinstance(value, bool) or float(value) != int(value):
                raise FmuError(f"{what}: {name!r} is an {kind} parameter: give a whole number")
            converted = int(value)
        else:
            if isinstance(value, bool):
                raise FmuError(f"{what}: {name!r} is a {kind} parameter: give a number, not true/false")
            converted = float(value)
        out.append(FmuParam(name, int(v.valueReference), kind, converted,
                            None if v.start is None else str(v.start)))
    return tuple(out)


def unit_conflicts(fi: FmuInterface) -> list[str]:
    """Variables whose declared FMU unit is a known unit of the quantity but whose scale does not
    convert to it: an input in rpm with scale 1 (a missing ``[scale]`` entry), or ``[scale] wx =
    "deg/s"`` on an output the FMU declares in rad/s. :func:`inspect_fmu` refuses them unless
    the mapping says ``trust_scale = true``."""
    out = []
    for v in (*fi.controls, *fi.disturbance, *fi.outputs, *fi.motor_initial):
        f = unit_factor(v.ours, v.unit) if v.unit else None
        if f is not None and abs(abs(v.scale) - f) > 1e-9 * f:
            out.append(f"{v.label()}: the FMU's unit is {v.unit} (scale {f:.10g} from {OUR_UNITS[v.ours]}) but "
                       f"the scale is {v.scale:.10g}: give {fi.mapping.table('scale')} {v.ours} = {v.unit!r}")
    return out


def _toml_value(v: ParamValue) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else repr(v)


def describe_mapping(fi: FmuInterface) -> list[str]:
    """The mapping as a table: each model quantity -> FMU variable, scale, our unit, the FMU's unit."""
    mp = fi.mapping
    rows: list[tuple[str, ...]] = [("model", "unit", "FMU variable", "scale", "FMU unit")]
    groups = [fi.controls, fi.disturbance, fi.outputs,
              fi.initial if mp.initial_state == "parameters" else (), fi.motor_initial,
              tuple(fi.airframe_params.values())]
    for group in groups:
        for v in group:
            rows.append((v.ours, OUR_UNITS.get(v.ours, ""), v.name, f"{v.scale:.10g}", v.unit or "-"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    init = ("the parameters <state>_start above (set from the scenario)" if mp.initial_state == "parameters"
            else "the start values of the state outputs (set from the scenario before initialisation)")
    return ([f"  mapping{' from ' + mp.source if mp.source else ''} (FMU value = scale x model value; inputs "
             f"{mp.inputs}, disturbance {'mapped' if fi.disturbance else 'none'}):"]
            + ["    " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
            + [f"  initial-state mode: {mp.initial_state}: {init}"])


def describe_interface(fi: FmuInterface) -> list[str]:
    """Lines of a human-readable report of what the plant would use."""
    md = fi.model_description

    def fmt(vars_: tuple[FmuVar, ...]) -> str:
        parts = []
        for v in vars_:
            s = v.label()
            if v.unit:
                s += f" [{v.unit}]"
            if v.scale != 1.0:
                s += f" x{v.scale:g}"
            parts.append(s)
        return ", ".join(parts)

    lines = [
        f"FMU {fi.path}",
        f"  FMI {fi.fmi_version} co-simulation, model {fi.model_name!r} (identifier "
        f"{fi.model_identifier}), generated by {md.generationTool or 'unknown tool'}",
        (f"  instantiation token {fi.guid}" if fi.is_fmi3 else f"  guid {fi.guid}")
        + f"; binary for {binary_platform(md)}: yes",
        f"  inputs ({fi.input_kind}): {fmt(fi.controls)}",
        "  disturbance: " + (fmt(fi.disturbance) if fi.disturbance else "none (sigma must be 0)"),
        f"  outputs (state): {fmt(fi.outputs)}",
        "  initial state: " + ("parameters " + fmt(fi.initial) if fi.mapping.initial_state == "parameters"
                               else "start values of the state outputs"),
    ]
    if fi.motor_initial:
        lines.append(f"  initial motor speeds: {fmt(fi.motor_initial)}")
    airframe = {k: v for k, v in fi.airframe_params.items() if k != GROUND_PARAM}
    lines.append("  airframe parameters (recognised; quadcascade's plant keeps the FMU's own values): "
                 + (", ".join(f"{k} -> {v.name}" if k != v.name else k for k, v in airframe.items()) or "none"))
    gv = fi.airframe_params.get(GROUND_PARAM)
    lines.append(f"  ground: {gv.name} (set from the scenario, docs/fmu.md)" if gv is not None else
                 "  ground: no ground_z parameter (the FMU's own ground, or none)")
    if not fi.mapping.is_default:
        lines += describe_mapping(fi)
    lines += [f"  warning (trust_scale): {c}" for c in unit_conflicts(fi)]  # flown as given: the user said so
    params = []
    for v in fi.parameters:
        if v.name in {x.name for x in fi.initial}:
            continue
        unit = _unit(v)
        params.append(f"{v.name} = {v.start}{' ' + unit if unit else ''}"
                      f"{' (' + str(v.variability) + ')' if v.variability else ''}")
    lines.append("  parameters: " + ("; ".join(params) if params else "none"))
    if fi.fmu_params:
        lines.append("  FMU parameters set: " + "; ".join(
            f"{q.name} = {_toml_value(q.value)} ({q.type}, FMU default {q.start})" for q in fi.fmu_params))
    step = fi.step_size
    cs = md.coSimulation
    fixed = getattr(cs, "fixedInternalStepSize", None) if fi.is_fmi3 else None
    lines.append(f"  step size: {f'{step:g} s (DefaultExperiment)' if step else 'not given'}; "
                 + (f"fixed internal step: {float(fixed):g} s; " if fixed else "")
                 + f"variable communication step: {'yes' if cs.canHandleVariableCommunicationStepSize else 'no'}")
    return lines
