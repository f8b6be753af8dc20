"""Export the plant as an FMI 2.0 or 3.0 co-simulation FMU generated from the one model (model.quadrotor).

The FMU's model is a CasADi step function ``qc_step(x, u, d, p) -> x_next`` over one fixed
internal step ``dt`` (``substeps`` RK4 sub-steps, quaternion renormalised at the end, exactly
as :class:`plant.simulator.BuiltinPlant` does per tick) of :func:`model.quadrotor.ode`, the model's
own expressions with the airframe as the parameter vector ``p``, followed by the ground's contact
(:func:`model.ground.with_ground`, the one definition the built-in plant uses too). CasADi generates its C code; a hand
written FMI wrapper (``fmi2_wrapper.c`` or ``fmi3_wrapper.c``, both including the shared,
version-independent ``qc_core.h``) and a generated ``qc_config.h`` turn it into an FMU. The
physical parameters are inputs of the step function, so one compiled binary serves every
parameter value; they are FMI parameters (``causality="parameter"``, ``variability="tunable"``).

Variables (value references in this order):

* outputs: the state ``px py pz vx vy vz qw qx qy qz wx wy wz`` (plus ``omega_m0..3`` for the
  ``motorlag_gyro`` variant), ``initial="calculated"``;
* initial state: parameters ``<state>_start`` (``variability="fixed"``), the Modelica
  convention; the start quaternion is renormalised when initialisation ends;
* inputs: ``omega0..omega3`` (rad/s, ``inputs="motors"``) or ``F tau_x tau_y tau_z``
  (``inputs="wrench"``), and the disturbance ``d_x d_y d_z`` (rad/s^2, eq. 14);
* parameters: ``mass Ixx Iyy Izz a b c`` (plus ``tau_motor`` for ``motorlag_gyro``), then
  ``ground_z`` (m, world NED: the ground plane's z, any finite value; default
  :data:`foundation.scenarios.FREE_AIR_GROUND_Z`), which the plant sets from the scenario;
* FMI 3.0 only: the independent variable ``time`` (value reference after all the others).

``g`` is a build-time constant (taken from the airframe). The communication step size must
be a whole multiple of ``dt``; otherwise ``fmi2DoStep`` / ``fmi3DoStep`` returns an error and
logs why.

FMI 2.0 FMUs have their binary in ``binaries/linux64/``; FMI 3.0 FMUs in
``binaries/x86_64-linux/``, Float64 variables, ``instantiationToken`` for the GUID, no event
mode, and ``sources/buildDescription.xml`` describing how to compile ``sources/``.

Builds are cached under ``~/.cache/quadcascade/fmu/<hash>/`` (``$XDG_CACHE_HOME`` honoured)
by a hash of the generated sources and the compiler command, so an identical build does not
run gcc again (the mechanism of :mod:`model.codegen`, shared with the compiled plant step and
the stages' compiled solvers).
"""

from __future__ import annotations

import math
import os
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal
from xml.etree import ElementTree as ET

import casadi as ca

from foundation import __version__
from foundation.config import Airframe
from foundation.scenarios import FREE_AIR_GROUND_Z
from foundation.state import hover_state
from model import codegen, ground, quadrotor
from plant.fmu.mapping import DISTURBANCE_INPUTS, MOTOR_INPUTS, START_SUFFIX, WRENCH_INPUTS, FmuError

Inputs = Literal["motors", "wrench"]

#: The plant variants :func:`build_fmu` can export (those of :mod:`model.quadrotor`).
VARIANTS: dict[str, str] = quadrotor.VARIANTS

STEP_NAME = "qc_step"
WRAPPER = Path(__file__).with_name("fmi2_wrapper.c")
WRAPPER3 = Path(__file__).with_name("fmi3_wrapper.c")
CORE = Path(__file__).with_name("qc_core.h")  #: the wrappers' shared, version-independent core (included)
CFLAGS = ("-shared", "-fPIC", "-O2", "-ffp-contract=off", "-fvisibility=hidden", "-std=c99")
PLATFORM = "linux64"  #: FMI 2.0 platform folder under binaries/
PLATFORM3 = "x86_64-linux"  #: FMI 3.0 platform tuple under binaries/
FMI_VERSIONS = (2, 3)

_STATE_INFO: dict[str, tuple[str, str]] = {
    "px": ("m", "position north (world x)"),
    "py": ("m", "position east (world y)"),
    "pz": ("m", "position down (world z)"),
    "vx": ("m/s", "velocity north (world x)"),
    "vy": ("m/s", "velocity east (world y)"),
    "vz": ("m/s", "velocity down (world z)"),
    "qw": ("1", "attitude quaternion body->world, w"),
    "qx": ("1", "attitude quaternion body->world, x"),
    "qy": ("1", "attitude quaternion body->world, y"),
    "qz": ("1", "attitude quaternion body->world, z"),
    "wx": ("rad/s", "body angular rate, roll"),
    "wy": ("rad/s", "body angular rate, pitch"),
    "wz": ("rad/s", "body angular rate, yaw"),
    **{m: ("rad/s", f"actual speed of motor {i} (first-order lag)") for i, m in enumerate(quadrotor.MOTOR_STATES)},
}

_INPUT_INFO: dict[str, tuple[str, str]] = {
    **{n: ("rad/s", f"commanded speed of motor {i}") for i, n in enumerate(MOTOR_INPUTS)},
    "F": ("N", "total thrust (along body -z)"),
    "tau_x": ("N.m", "body roll torque"),
    "tau_y": ("N.m", "body pitch torque"),
    "tau_z": ("N.m", "body yaw torque"),
    "d_x": ("rad/s2", "angular-acceleration disturbance, body x (eq. 14)"),
    "d_y": ("rad/s2", "angular-acceleration disturbance, body y (eq. 14)"),
    "d_z": ("rad/s2", "angular-acceleration disturbance, body z (eq. 14)"),
}

_PARAM_INFO: dict[str, tuple[str, str]] = {
    "mass": ("kg", "vehicle mass m"),
    "Ixx": ("kg.m2", "moment of inertia about body x"),
    "Iyy": ("kg.m2", "moment of inertia about body y"),
    "Izz": ("kg.m2", "moment of inertia about body z"),
    "a": ("N.s2/rad2", "thrust coefficient: F = a sum(omega^2)"),
    "b": ("N.m.s2/rad2", "roll/pitch torque coefficient"),
    "c": ("N.m.s2/rad2", "yaw (drag) torque coefficient"),
    "tau_motor": ("s", "motor time constant (first-order lag)"),
    ground.GROUND_PARAM: ("m", "the ground plane's z, world NED (the vehicle is above it while pz < ground_z)"),
}

#: FMI unit definitions: name -> SI base-unit exponents.
_UNITS: dict[str, dict[str, int]] = {
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "1": {},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "N.s2/rad2": {"kg": 1, "m": 1, "rad": -2},
    "N.m.s2/rad2": {"kg": 1, "m": 2, "rad": -2},
    "s": {"s": 1},
}


@dataclass(frozen=True)
class PlantLayout:
    """Names of the step function's vectors, in value-reference order."""

    states: tuple[str, ...]
    controls: tuple[str, ...]
    disturbance: tuple[str, ...]
    params: tuple[str, ...]

    @property
    def starts(self) -> tuple[str, ...]:
        return tuple(s + START_SUFFIX for s in self.states)

    @property
    def all_names(self) -> tuple[str, ...]:
        return self.states + self.starts + self.controls + self.disturbance + self.params


def layout(inputs: Inputs = "motors", variant: str = "nominal") -> PlantLayout:
    """The variables of the FMU for these ``inputs`` and ``variant``."""
    _check_kind(inputs, variant)
    controls = MOTOR_INPUTS if inputs == "motors" else WRENCH_INPUTS
    return PlantLayout(quadrotor.state_names(variant), controls, DISTURBANCE_INPUTS,
                       (*quadrotor.parameter_names(variant), ground.GROUND_PARAM))


def _check_kind(inputs: str, variant: str) -> None:
    if inputs not in ("motors", "wrench"):
        raise FmuError(f"unknown FMU inputs {inputs!r}: allowed 'motors', 'wrench'")
    if variant not in VARIANTS:
        raise FmuError(f"unknown FMU variant {variant!r}: allowed {', '.join(map(repr, VARIANTS))}")
    if variant == "motorlag_gyro" and inputs != "motors":
        raise FmuError("variant 'motorlag_gyro' models the motors, so it needs inputs='motors'")


# ---------------------------------------------------------------------------------------------
# The model: model.quadrotor's parametrised expressions (quadrotor.ode), with the FMU's inputs


def _symbols(inputs: Inputs, variant: str) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """The FMU's ``x, u, d, p`` as symbols."""
    lay = layout(inputs, variant)
    return (ca.SX.sym("x", len(lay.states)), ca.SX.sym("u", len(lay.controls)), ca.SX.sym("d", quadrotor.ND),
            ca.SX.sym("p", len(lay.params)))


def _model_input(inputs: Inputs, variant: str, u: ca.SX, p: ca.SX) -> ca.SX:
    """The ``u`` of :func:`model.quadrotor.ode` for the FMU's input ``u``: for the nominal motor plant
    the wrench of the motor speeds (the drive map), otherwise ``u`` itself."""
    return ca.mtimes(quadrotor.drive_map_p(p), u * u) if variant == "nominal" and inputs == "motors" else u


def plant_ode(inputs: Inputs = "motors", variant: str = "nominal", g: float = 9.81) -> ca.Function:
    """The FMU's ODE ``(x, u, d, p) -> xdot``: :func:`model.quadrotor.ode` of ``variant`` on the FMU's inputs.

    ``nominal``: eq. 3; ``u`` is the motor speeds (through the drive map) or the wrench.
    ``motorlag_gyro``: ``x = (x13, omega_m)``, ``u`` the commanded motor speeds (see model.quadrotor).
    """
    x, u, d, p = _symbols(inputs, variant)
    pm = p[: len(quadrotor.parameter_names(variant))]  # the model's parameters (ground_z is the contact's)
    xdot = quadrotor.ode(variant, g)(x, _model_input(inputs, variant, u, pm), d, pm)
    return ca.Function("plant_ode", [x, u, d, p], [xdot], ["x", "u", "d", "p"], ["xdot"])


def step_function(inputs: Inputs = "motors", variant: str = "nominal", dt: float = 0.001,
                  substeps: int = 1, g: float = 9.81) -> ca.Function:
    """``qc_step(x, u, d, p) -> x_next``: ``substeps`` RK4 steps over ``dt``, the ground's contact
    (``p``'s last entry is ``ground_z``), then |q| = 1: the order of :class:`plant.simulator.BuiltinPlant`.

    For the nominal motor plant the drive map is applied once, outside the integrator, as
    :class:`plant.simulator.BuiltinPlant` does.
    """
    x, u, d, p = _symbols(inputs, variant)
    n_model = len(quadrotor.parameter_names(variant))
    pm = ca.SX.sym("p", n_model)
    rk = quadrotor.rk4(quadrotor.ode(variant, g), dt, substeps, name="plant_step")
    free = ca.Function("qc_free_step", [x, u, d, pm], [rk(x, _model_input(inputs, variant, u, pm), d, pm)],
                       ["x", "u", "d", "p"], ["x_next"])
    grounded = ground.with_ground(free, "qc_ground_step")
    q = x[quadrotor.Q]
    renorm = ca.Function("qc_renormalise", [x], [ca.vertcat(x[: quadrotor.Q.start], q / ca.norm_2(q),
                                                           x[quadrotor.Q.stop:])])
    xm, um, dm, pa = (ca.MX.sym(n, s.sparsity()) for n, s in (("x", x), ("u", u), ("d", d), ("p", p)))
    x_next = renorm(grounded(xm, um, dm, pa[:n_model], pa[n_model]))
    return ca.Function(STEP_NAME, [xm, um, dm, pa], [x_next], ["x", "u", "d", "p"], ["x_next"])


# ---------------------------------------------------------------------------------------------
# Sources


@dataclass(frozen=True)
class _Sources:
    files: dict[str, str]  # file name -> text (GUID still a placeholder)
    model_description: str
    model_identifier: str
    c_files: tuple[str, ...]  # the files gcc compiles
    platform: str  # folder under binaries/


_GUID_PLACEHOLDER = "@QC_GUID@"


def _c_double(v: float) -> str:
    if not math.isfinite(v):
        raise FmuError(f"start value {v!r} is not finite")
    return repr(float(v))


def _config_header(model_identifier: str, lay: PlantLayout, dt: float, starts: list[float]) -> str:
    names = ",\n    ".join(f'"{n}"' for n in lay.all_names)
    values = ",\n    ".join(_c_double(v) for v in starts)
    return f"""/* Generated by quadcascade {__version__} (plant.fmu.build): do not edit. */
#ifndef QC_CONFIG_H
#define QC_CONFIG_H

#define QC_MODEL_IDENTIFIER "{model_identifier}"
#define QC_GUID "{_GUID_PLACEHOLDER}"
#define QC_NX {len(lay.states)}
#define QC_NU {len(lay.controls)}
#define QC_ND {len(lay.disturbance)}
#define QC_NP {len(lay.params)}
#define QC_NP_POSITIVE {len(lay.params) - 1} /* the model's parameters, > 0; ground_z (the last) any finite value */
#define QC_IQ {quadrotor.Q.start} /* first quaternion entry of the state */
#define QC_H {_c_double(dt)} /* internal step, s */

static const char *const qc_names[] = {{
    {names}
}};

static const double qc_start[] = {{
    {values}
}};

#define QC_NV_CHECK (2 * QC_NX + QC_NU + QC_ND + QC_NP)
typedef char qc_check_names[(sizeof qc_names / sizeof qc_names[0] == QC_NV_CHECK) ? 1 : -1];
typedef char qc_check_start[(sizeof qc_start / sizeof qc_start[0] == QC_NV_CHECK) ? 1 : -1];

#endif
"""


def _generate_casadi(fn: ca.Function) -> dict[str, str]:
    with tempfile.TemporaryDirectory(prefix="qc_cg_") as tmp:
        cg = ca.CodeGenerator(f"{STEP_NAME}.c", {"with_header": True, "casadi_real": "double",
                                                 "casadi_int": "long long int"})
        cg.add(fn)
        cg.generate(tmp + os.sep)
        return {name: (Path(tmp) / name).read_text() for name in (f"{STEP_NAME}.c", f"{STEP_NAME}.h")}


def _start_values(lay: PlantLayout, variant: str, params: dict[str, float], airframe: Airframe,
                  inputs: Inputs) -> list[float]:
    x0 = list(hover_state())
    hover_w = math.sqrt(params["mass"] * airframe.g / (4.0 * params["a"]))
    if variant == "motorlag_gyro":
        x0 += [hover_w] * 4
    if inputs == "motors":
        u0 = [hover_w] * 4
    else:
        u0 = [params["mass"] * airframe.g, 0.0, 0.0, 0.0]
    d0 = [0.0] * len(lay.disturbance)
    return x0 + x0 + u0 + d0 + [params[n] for n in lay.params]


def _variable_info() -> dict[str, tuple[str, str]]:
    """Unit and description of every variable name."""
    return {**_STATE_INFO, **{s + START_SUFFIX: (u, f"initial value of {s}: {d}")
                              for s, (u, d) in _STATE_INFO.items()},
            **_INPUT_INFO, **_PARAM_INFO}


def _variable_kind(vr: int, name: str, lay: PlantLayout) -> dict[str, str]:
    """causality, variability and initial of the variable with value reference ``vr``."""
    n_states = len(lay.states)
    if vr < n_states:
        return {"causality": "output", "variability": "continuous", "initial": "calculated"}
    if vr < 2 * n_states:
        return {"causality": "parameter", "variability": "fixed", "initial": "exact"}
    if name in lay.controls or name in lay.disturbance:
        return {"causality": "input", "variability": "continuous"}
    return {"causality": "parameter", "variability": "tunable", "initial": "exact"}


def _unit_definitions(root: ET.Element, used_units: list[str]) -> None:
    units = ET.SubElement(root, "UnitDefinitions")
    for uname in used_units:
        unit_el = ET.SubElement(units, "Unit", {"name": uname})
        ET.SubElement(unit_el, "BaseUnit", {k: str(v) for k, v in _UNITS[uname].items()})


def _log_categories(root: ET.Element) -> None:
    cats = ET.SubElement(root, "LogCategories")
    ET.SubElement(cats, "Category", {"name": "logStatusError",
                                     "description": "errors (always reported)"})
    ET.SubElement(cats, "Category", {"name": "logCalls", "description": "trace of FMI calls"})


def _initial_dependencies(i: int, n_states: int) -> list[int]:
    """Output ``i`` at initialisation is its ``*_start`` parameter; the quaternion rows depend on
    all four (|q| = 1). Zero-based positions in the value-reference order."""
    quat = range(quadrotor.Q.start, quadrotor.Q.stop)
    return [n_states + j for j in (quat if i in quat else (i,))]


def _xml_text(root: ET.Element) -> str:
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


#: The CoSimulation capability flags of each FMI version (FMI 3.0 adds ``fixedInternalStepSize``).
_CO_SIMULATION: dict[int, dict[str, str]] = {
    2: {
        "canHandleVariableCommunicationStepSize": "true",
        "canInterpolateInputs": "false",
        "maxOutputDerivativeOrder": "0",
        "canRunAsynchronuously": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "canNotUseMemoryManagementFunctions": "false",
        "canGetAndSetFMUstate": "false",
        "canSerializeFMUstate": "false",
        "providesDirectionalDerivative": "false",
    },
    3: {
        "needsExecutionTool": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "canGetAndSetFMUState": "false",
        "canSerializeFMUState": "false",
        "providesDirectionalDerivatives": "false",
        "providesAdjointDerivatives": "false",
        "providesPerElementDependencies": "false",
        "canHandleVariableCommunicationStepSize": "true",
        "fixedInternalStepSize": "@DT@",  # the internal step dt, filled in
        "maxOutputDerivativeOrder": "0",
        "providesIntermediateUpdate": "false",
        "mightReturnEarlyFromDoStep": "false",
        "canReturnEarlyAfterIntermediateUpdate": "false",
        "hasEventMode": "false",
        "providesEvaluateDiscreteStates": "false",
    },
}


def _model_description(fmi_version: int, model_identifier: str, model_name: str, lay: PlantLayout,
                       starts: list[float], dt: float, source_files: list[str], description: str) -> str:
    """modelDescription.xml in FMI 2.0 or 3.0 form: the same variables and value references in
    both; FMI 3.0 adds the independent variable ``time`` (value reference after all the others)
    and lists its sources in buildDescription.xml instead of here."""
    fmi2 = fmi_version == 2
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": f"{fmi_version}.0",
        "modelName": model_name,
        "guid" if fmi2 else "instantiationToken": _GUID_PLACEHOLDER,
        "description": description,
        "generationTool": f"quadcascade {__version__} (CasADi {ca.CasadiMeta.version()})",
        "variableNamingConvention": "flat",
        **({"numberOfEventIndicators": "0"} if fmi2 else {}),
    })
    flags = {k: repr(float(dt)) if v == "@DT@" else v for k, v in _CO_SIMULATION[fmi_version].items()}
    cs = ET.SubElement(root, "CoSimulation", {"modelIdentifier": model_identifier, **flags})
    if fmi2:
        sf = ET.SubElement(cs, "SourceFiles")
        for name in source_files:
            ET.SubElement(sf, "File", {"name": name})

    info = _variable_info()
    _unit_definitions(root, sorted({info[n][0] for n in lay.all_names} | (set() if fmi2 else {"s"})))
    _log_categories(root)
    ET.SubElement(root, "DefaultExperiment", {"startTime": "0.0", "stepSize": repr(float(dt))})

    mv = ET.SubElement(root, "ModelVariables")
    if not fmi2:
        ET.SubElement(mv, "Float64", {"name": "time", "valueReference": str(len(lay.all_names)),
                                      "description": "simulation time", "causality": "independent",
                                      "variability": "continuous", "unit": "s"})
    n_states = len(lay.states)
    for vr, name in enumerate(lay.all_names):
        unit, desc = info[name]
        attrs = {"name": name, "valueReference": str(vr), "description": desc, **_variable_kind(vr, name, lay)}
        real = {"unit": unit}
        if vr >= n_states:
            real["start"] = repr(float(starts[vr]))
        if name in lay.params and name != ground.GROUND_PARAM:
            real["min"] = "0.0"
        if fmi2:
            ET.SubElement(ET.SubElement(mv, "ScalarVariable", attrs), "Real", real)
        else:
            ET.SubElement(mv, "Float64", {**attrs, **real})

    # FMI 2 names unknowns by 1-based variable index (here value reference + 1), FMI 3 by value reference
    ref, base = ("index", 1) if fmi2 else ("valueReference", 0)
    ms = ET.SubElement(root, "ModelStructure")
    outputs = ET.SubElement(ms, "Outputs") if fmi2 else ms
    for i in range(n_states):
        ET.SubElement(outputs, "Unknown" if fmi2 else "Output", {ref: str(i + base), "dependencies": ""})
    initial = ET.SubElement(ms, "InitialUnknowns") if fmi2 else ms
    for i in range(n_states):
        deps = " ".join(str(j + base) for j in _initial_dependencies(i, n_states))
        ET.SubElement(initial, "Unknown" if fmi2 else "InitialUnknown", {ref: str(i + base), "dependencies": deps})
    return _xml_text(root)


def _build_description(model_identifier: str, c_files: tuple[str, ...]) -> str:
    """sources/buildDescription.xml (FMI 3.0): how to compile the files in sources/."""
    root = ET.Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    bc = ET.SubElement(root, "BuildConfiguration", {
        "modelIdentifier": model_identifier,
        "description": "the C sources of the FMU; they need no headers besides those in sources/",
    })
    options = " ".join(f for f in CFLAGS if f not in ("-shared", "-fPIC"))  # linking is the importer's
    sfs = ET.SubElement(bc, "SourceFileSet", {"language": "C99", "compiler": "gcc", "compilerOptions": options})
    for name in c_files:
        ET.SubElement(sfs, "SourceFile", {"name": name})
    ET.SubElement(sfs, "IncludeDirectory", {"name": "."})
    ET.SubElement(bc, "Library", {"name": "m", "external": "true", "description": "the C math library (-lm)"})
    return _xml_text(root)


def _generate(inputs: Inputs, variant: str, params: dict[str, float], airframe: Airframe, dt: float,
              substeps: int, fmi_version: int = 2) -> _Sources:
    lay = layout(inputs, variant)
    model_identifier = f"qc_{variant}_{inputs}"
    fn = step_function(inputs, variant, dt, substeps, airframe.g)
    files = _generate_casadi(fn)
    starts = _start_values(lay, variant, params, airframe, inputs)
    files["qc_config.h"] = _config_header(model_identifier, lay, dt, starts)
    wrapper = WRAPPER if fmi_version == 2 else WRAPPER3
    files[wrapper.name] = wrapper.read_text()
    files[CORE.name] = CORE.read_text()
    c_files = (wrapper.name, f"{STEP_NAME}.c")  # qc_core.h is included by the wrapper, not compiled
    model_name = f"quadcascade quadrotor plant ({variant}, {inputs} inputs)"
    description = (f"{VARIANTS[variant]}; internal step {dt:g} s with {substeps} RK4 sub-step(s), "
                   f"g = {airframe.g:g} m/s2; initial state via the *_start parameters")
    md = _model_description(fmi_version, model_identifier, model_name, lay, starts, dt, list(c_files), description)
    if fmi_version == 2:
        return _Sources(files, md, model_identifier, c_files, PLATFORM)
    files["buildDescription.xml"] = _build_description(model_identifier, c_files)
    return _Sources(files, md, model_identifier, c_files, PLATFORM3)


# ---------------------------------------------------------------------------------------------
# Compiling, caching, packaging


def cache_root() -> Path:
    """Where compiled FMU binaries are cached."""
    return codegen.cache_root("fmu")


def _gcc() -> str:
    try:
        return codegen.gcc()
    except codegen.CompileError:
        raise FmuError("gcc not found: building an FMU needs a C compiler on PATH") from None


def _gcc_version(gcc: str) -> str:
    try:
        return codegen.gcc_version(gcc)
    except codegen.CompileError as exc:
        raise FmuError(str(exc)) from None


def _run_gcc(cmd: list[str], cwd: Path) -> None:
    """Run the compiler (separate so that tests can check it is not called on a cache hit)."""
    try:
        codegen.run_gcc(cmd, cwd)
    except codegen.CompileError as exc:
        raise FmuError(str(exc).replace("gcc failed", "gcc failed to compile the FMU", 1)) from None


def _compile(src: _Sources, guid: str, key: str, cache_dir: Path) -> Path:
    files = {name: text.replace(_GUID_PLACEHOLDER, guid) for name, text in src.files.items()}
    _gcc()
    return codegen.compile_library(f"{src.model_identifier}.so", files, src.c_files, key, cache_dir, CFLAGS,
                                   ("-lm",), run=lambda cmd, cwd: _run_gcc(cmd, cwd))


def _zip_write(zf: zipfile.ZipFile, name: str, data: bytes) -> None:
    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    zf.writestr(info, data)


def build_fmu(
    out: Path,
    *,
    inputs: Literal["motors", "wrench"] = "motors",
    fmi_version: Literal[2, 3] = 2,
    variant: str = "nominal",
    params: dict[str, float] | None = None,
    airframe: Airframe | None = None,
    dt: float = 0.001,
    substeps: int = 1,
    cache_dir: Path | None = None,
) -> Path:
    """Build a co-simulation FMU of the plant model into ``out`` and return its path.

    ``airframe`` (Table 1 by default) gives the parameters' start values and ``g``;
    ``params`` overrides start values by FMU parameter name (``mass``, ``Ixx``, ``Iyy``,
    ``Izz``, ``a``, ``b``, ``c``, and ``tau_motor`` for ``motorlag_gyro``). ``dt`` is the
    FMU's fixed internal step (s) and ``substeps`` the RK4 sub-steps in it. ``cache_dir``
    overrides the binary cache (default :func:`cache_root`). ``fmi_version`` 2 builds an FMI 2.0
    co-simulation FMU, 3 an FMI 3.0 one of the same model (same variables, value references
    and behaviour). Raises :class:`FmuError` with a one-line message on bad arguments or a
    failed compile.
    """
    out = Path(out)
    if isinstance(fmi_version, bool) or fmi_version not in FMI_VERSIONS:
        raise FmuError(f"unsupported FMI version {fmi_version!r}: allowed {', '.join(map(str, FMI_VERSIONS))}")
    _check_kind(inputs, variant)
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or not dt > 0:
        raise FmuError(f"FMU internal step dt = {dt!r} s must be a finite number > 0")
    if isinstance(substeps, bool) or not isinstance(substeps, int) or not 1 <= substeps <= 1000:
        raise FmuError(f"FMU substeps = {substeps!r} must be a whole number in [1, 1000]")
    af = airframe or Airframe()
    values = {**quadrotor.parameter_values(af, variant), ground.GROUND_PARAM: FREE_AIR_GROUND_Z}
    for name, value in (params or {}).items():
        if name not in values:
            raise FmuError(f"unknown FMU parameter {name!r} for variant {variant!r}; known: "
                           f"{', '.join(values)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or not (value > 0 or name == ground.GROUND_PARAM):
            raise FmuError(f"FMU parameter {name} = {value!r} must be a finite number"
                           + ("" if name == ground.GROUND_PARAM else " > 0"))
        values[name] = float(value)

    src = _generate(inputs, variant, values, af, float(dt), substeps, fmi_version)
    gcc = _gcc()
    _gcc_version(gcc)
    key = codegen.source_key(src.files, CFLAGS, gcc)
    guid = "{" + str(uuid.UUID(key[:32])) + "}"
    so_path = _compile(src, guid, key[:24], cache_dir or cache_root())

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        with zipfile.ZipFile(tmp_out, "w") as zf:
            _zip_write(zf, "modelDescription.xml", src.model_description.replace(_GUID_PLACEHOLDER, guid)
                       .encode())
            _zip_write(zf, f"binaries/{src.platform}/{src.model_identifier}.so", so_path.read_bytes())
            for name, text in sorted(src.files.items()):
                _zip_write(zf, f"sources/{name}", text.replace(_GUID_PLACEHOLDER, guid).encode())
        os.replace(tmp_out, out)
    except OSError as exc:
        tmp_out.unlink(missing_ok=True)
        raise FmuError(f"cannot write FMU {str(out)!r}: {exc}") from None
    return out


__all__ = ["FMI_VERSIONS", "VARIANTS", "PlantLayout", "build_fmu", "layout", "plant_ode", "step_function"]
