"""A 'foreign' quadrotor FMU, written here by hand and independently of plant.fmu.build, for the
mapping tests: other variable names, other units, start values as the initial state and extra
parameters that must be set to make it the built-in plant.

``build_foreign(path)`` compiles it (gcc) into an FMI 2.0 co-simulation FMU ``foreign_quad``:

* inputs ``rpm0..rpm3``: motor speeds in rpm (the model's are rad/s); ``dist_p, dist_q, dist_r``:
  the angular-acceleration disturbance in deg/s2 (the model's: rad/s2);
* outputs ``pos_n, pos_e`` (m), ``alt`` (m, **up**: ``alt = -pz``), ``vel_n, vel_e, vel_d``
  (m/s), ``q0..q3`` (the quaternion w, x, y, z), ``p, q, r`` (body rates in **deg/s**), each with
  ``initial="exact"``: their start values are the initial state;
* parameters ``m, J_xx, J_yy, J_zz, k_f, k_t, k_d`` (Table 1's values), ``gyro`` (Boolean,
  default true: adds the gyroscopic torque ``-w x (J w)``, which the built-in plant has not),
  ``max_substep`` (s, default 0.00025: RK4 sub-steps of at most this length) and ``n_rotors``
  (Integer, must be 4).

With ``gyro = false`` and ``max_substep = 0.001`` it integrates eq. 3 exactly as the built-in
plant does (one RK4 step per 1 ms tick, quaternion renormalised after it), in its own C.

``build_bouncing_ball(path)`` is an FMU of another thing entirely (a bouncing ball: ``h``, ``v``),
valid as an FMU but not a quadrotor.
"""

from __future__ import annotations

import subprocess
import tempfile
import zipfile
from pathlib import Path

FOREIGN_C = r"""
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef const char *fmi2String;
typedef int fmi2Status; /* 0 OK, 1 Warning, 2 Discard, 3 Error, 4 Fatal */
#define OK 0
#define ERR 3
#define EXPORT __attribute__((visibility("default")))

typedef struct {
    void (*logger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void *stepFinished;
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

/* value references */
enum { POS_N, POS_E, ALT, VEL_N, VEL_E, VEL_D, Q0, Q1, Q2, Q3, RATE_P, RATE_Q, RATE_R,
       RPM0, RPM1, RPM2, RPM3, DIST_P, DIST_Q, DIST_R,
       P_M, P_JXX, P_JYY, P_JZZ, P_KF, P_KT, P_KD, P_MAXSUB, NREAL };
enum { VR_GYRO = 100, VR_NROTORS = 200 };

static const double G = 9.81;
static const double DEG = 3.14159265358979323846 / 180.0;
static const double RPM = 2.0 * 3.14159265358979323846 / 60.0;

typedef struct {
    double r[NREAL];
    double start[NREAL];
    int gyro, n_rotors;
    double x[13]; /* p(3) v(3) quat w,x,y,z (4) rates rad/s (3) */
    fmi2CallbackFunctions cb;
} Quad;

static void defaults(Quad *s) {
    memset(s->r, 0, sizeof s->r);
    s->r[Q0] = 1.0;
    s->r[P_M] = 1.5; s->r[P_JXX] = 0.014; s->r[P_JYY] = 0.014; s->r[P_JZZ] = 0.024;
    s->r[P_KF] = 1.086e-5; s->r[P_KT] = 1.738e-6; s->r[P_KD] = 1.515e-7; s->r[P_MAXSUB] = 0.00025;
    s->gyro = 1;
    s->n_rotors = 4;
}

/* the state from the outputs (their units: alt up, rates in deg/s) and back */
static void from_outputs(Quad *s) {
    const double *r = s->r;
    s->x[0] = r[POS_N]; s->x[1] = r[POS_E]; s->x[2] = -r[ALT];
    s->x[3] = r[VEL_N]; s->x[4] = r[VEL_E]; s->x[5] = r[VEL_D];
    s->x[6] = r[Q0]; s->x[7] = r[Q1]; s->x[8] = r[Q2]; s->x[9] = r[Q3];
    s->x[10] = r[RATE_P] * DEG; s->x[11] = r[RATE_Q] * DEG; s->x[12] = r[RATE_R] * DEG;
}

static void to_outputs(Quad *s) {
    double *r = s->r;
    r[POS_N] = s->x[0]; r[POS_E] = s->x[1]; r[ALT] = -s->x[2];
    r[VEL_N] = s->x[3]; r[VEL_E] = s->x[4]; r[VEL_D] = s->x[5];
    r[Q0] = s->x[6]; r[Q1] = s->x[7]; r[Q2] = s->x[8]; r[Q3] = s->x[9];
    r[RATE_P] = s->x[10] / DEG; r[RATE_Q] = s->x[11] / DEG; r[RATE_R] = s->x[12] / DEG;
}

/* xdot of the rigid body: thrust along body -z, NED world, gravity +z */
static void deriv(const Quad *s, const double *x, const double *w2, const double *dist, double *dx) {
    const double *r = s->r;
    double F = r[P_KF] * (w2[0] + w2[1] + w2[2] + w2[3]);
    double tx = r[P_KT] * (-w2[0] - w2[1] + w2[2] + w2[3]);
    double ty = r[P_KT] * (w2[0] - w2[1] - w2[2] + w2[3]);
    double tz = r[P_KD] * (-w2[0] + w2[1] - w2[2] + w2[3]);
    double qw = x[6], qx = x[7], qy = x[8], qz = x[9];
    double wx = x[10], wy = x[11], wz = x[12];
    double J[3] = {r[P_JXX], r[P_JYY], r[P_JZZ]};
    if (s->gyro) {
        tx -= wy * J[2] * wz - wz * J[1] * wy;
        ty -= wz * J[0] * wx - wx * J[2] * wz;
        tz -= wx * J[1] * wy - wy * J[0] * wx;
    }
    dx[0] = x[3]; dx[1] = x[4]; dx[2] = x[5];
    /* R(q) (0, 0, -F): the body z axis in the world, times -F */
    dx[3] = -F * 2.0 * (qx * qz + qw * qy) / r[P_M];
    dx[4] = -F * 2.0 * (qy * qz - qw * qx) / r[P_M];
    dx[5] = -F * (1.0 - 2.0 * (qx * qx + qy * qy)) / r[P_M] + G;
    dx[6] = 0.5 * (-qx * wx - qy * wy - qz * wz);
    dx[7] = 0.5 * (qw * wx + qy * wz - qz * wy);
    dx[8] = 0.5 * (qw * wy - qx * wz + qz * wx);
    dx[9] = 0.5 * (qw * wz + qx * wy - qy * wx);
    dx[10] = tx / J[0] + dist[0];
    dx[11] = ty / J[1] + dist[1];
    dx[12] = tz / J[2] + dist[2];
}

static void rk4(const Quad *s, double *x, const double *w2, const double *dist, double h) {
    double k1[13], k2[13], k3[13], k4[13], t[13];
    int i;
    deriv(s, x, w2, dist, k1);
    for (i = 0; i < 13; i++) t[i] = x[i] + 0.5 * h * k1[i];
    deriv(s, t, w2, dist, k2);
    for (i = 0; i < 13; i++) t[i] = x[i] + 0.5 * h * k2[i];
    deriv(s, t, w2, dist, k3);
    for (i = 0; i < 13; i++) t[i] = x[i] + h * k3[i];
    deriv(s, t, w2, dist, k4);
    for (i = 0; i < 13; i++) x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

static void say(Quad *s, fmi2Status st, const char *msg) {
    if (s->cb.logger) s->cb.logger(s->cb.componentEnvironment, "foreign", st, "error", "%s", msg);
}

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }
EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    return OK;
}

EXPORT fmi2Component fmi2Instantiate(fmi2String name, int type, fmi2String guid, fmi2String location,
                                     const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    Quad *s;
    if (type != 1 || strcmp(guid, "{f0e1d2c3-0000-4000-8000-00000000f0f0}") != 0) return NULL;
    s = calloc(1, sizeof *s);
    if (!s) return NULL;
    if (cb) s->cb = *cb;
    defaults(s);
    return s;
}

EXPORT void fmi2FreeInstance(fmi2Component c) { free(c); }
EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0,
                                      fmi2Boolean stopDef, fmi2Real t1) { return OK; }
EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return OK; }
EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Quad *s = c;
    if (s->n_rotors != 4) { say(s, ERR, "n_rotors must be 4"); return ERR; }
    if (!(s->r[P_MAXSUB] > 0.0)) { say(s, ERR, "max_substep must be > 0"); return ERR; }
    from_outputs(s);
    return OK;
}
EXPORT fmi2Status fmi2Terminate(fmi2Component c) { return OK; }
EXPORT fmi2Status fmi2Reset(fmi2Component c) { defaults(c); return OK; }

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Quad *s = c;
    size_t i;
    for (i = 0; i < n; i++) { if (vr[i] >= NREAL) return ERR; v[i] = s->r[vr[i]]; }
    return OK;
}
EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Quad *s = c;
    size_t i;
    for (i = 0; i < n; i++) { if (vr[i] >= NREAL) return ERR; s->r[vr[i]] = v[i]; }
    return OK;
}
EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    size_t i;
    for (i = 0; i < n; i++) { if (vr[i] != VR_NROTORS) return ERR; v[i] = ((Quad *)c)->n_rotors; }
    return OK;
}
EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    size_t i;
    for (i = 0; i < n; i++) { if (vr[i] != VR_NROTORS) return ERR; ((Quad *)c)->n_rotors = v[i]; }
    return OK;
}
EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    size_t i;
    for (i = 0; i < n; i++) { if (vr[i] != VR_GYRO) return ERR; v[i] = ((Quad *)c)->gyro; }
    return OK;
}
EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    size_t i;
    for (i = 0; i < n; i++) { if (vr[i] != VR_GYRO) return ERR; ((Quad *)c)->gyro = v[i] != 0; }
    return OK;
}
EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    return n ? ERR : OK;
}
EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    return n ? ERR : OK;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Quad *s = c;
    double w2[4], dist[3], norm;
    int i, k, n;
    for (i = 0; i < 4; i++) { double w = s->r[RPM0 + i] * RPM; w2[i] = w * w; }
    for (i = 0; i < 3; i++) dist[i] = s->r[DIST_P + i] * DEG;
    n = (int)ceil(h / s->r[P_MAXSUB] - 1e-9);
    if (n < 1) n = 1;
    for (k = 0; k < n; k++) rk4(s, s->x, w2, dist, h / n);
    norm = sqrt(s->x[6] * s->x[6] + s->x[7] * s->x[7] + s->x[8] * s->x[8] + s->x[9] * s->x[9]);
    for (i = 6; i < 10; i++) s->x[i] /= norm;
    to_outputs(s);
    return OK;
}
EXPORT fmi2Status fmi2CancelStep(fmi2Component c) { return ERR; }

/* the rest of the FMI 2.0 co-simulation API: not supported (the model description says so) */
#define UNSUPPORTED(name, ...) EXPORT fmi2Status name(__VA_ARGS__) { return ERR; }
UNSUPPORTED(fmi2GetFMUstate, fmi2Component c, void **st)
UNSUPPORTED(fmi2SetFMUstate, fmi2Component c, void *st)
UNSUPPORTED(fmi2FreeFMUstate, fmi2Component c, void **st)
UNSUPPORTED(fmi2SerializedFMUstateSize, fmi2Component c, void *st, size_t *n)
UNSUPPORTED(fmi2SerializeFMUstate, fmi2Component c, void *st, char *b, size_t n)
UNSUPPORTED(fmi2DeSerializeFMUstate, fmi2Component c, const char *b, size_t n, void **st)
UNSUPPORTED(fmi2GetDirectionalDerivative, fmi2Component c, const fmi2ValueReference u[], size_t nu,
            const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[])
UNSUPPORTED(fmi2SetRealInputDerivatives, fmi2Component c, const fmi2ValueReference vr[], size_t n,
            const fmi2Integer order[], const fmi2Real v[])
UNSUPPORTED(fmi2GetRealOutputDerivatives, fmi2Component c, const fmi2ValueReference vr[], size_t n,
            const fmi2Integer order[], fmi2Real v[])
UNSUPPORTED(fmi2GetStatus, fmi2Component c, int kind, fmi2Status *v)
UNSUPPORTED(fmi2GetRealStatus, fmi2Component c, int kind, fmi2Real *v)
UNSUPPORTED(fmi2GetIntegerStatus, fmi2Component c, int kind, fmi2Integer *v)
UNSUPPORTED(fmi2GetBooleanStatus, fmi2Component c, int kind, fmi2Boolean *v)
UNSUPPORTED(fmi2GetStringStatus, fmi2Component c, int kind, fmi2String *v)
"""

_GUID = "{f0e1d2c3-0000-4000-8000-00000000f0f0}"

#: (name, vr, causality, unit, extra attributes)
_OUTPUTS = [("pos_n", "m"), ("pos_e", "m"), ("alt", "m"), ("vel_n", "m/s"), ("vel_e", "m/s"), ("vel_d", "m/s"),
            ("q0", "1"), ("q1", "1"), ("q2", "1"), ("q3", "1"), ("p", "deg/s"), ("q", "deg/s"), ("r", "deg/s")]
_INPUTS = [("rpm0", "rpm"), ("rpm1", "rpm"), ("rpm2", "rpm"), ("rpm3", "rpm"),
           ("dist_p", "deg/s2"), ("dist_q", "deg/s2"), ("dist_r", "deg/s2")]
_PARAMS = [("m", "kg", 1.5), ("J_xx", "kg.m2", 0.014), ("J_yy", "kg.m2", 0.014), ("J_zz", "kg.m2", 0.024),
           ("k_f", "N.s2/rad2", 1.086e-5), ("k_t", "N.m.s2/rad2", 1.738e-6), ("k_d", "N.m.s2/rad2", 1.515e-7),
           ("max_substep", "s", 0.00025)]


def model_description() -> str:
    units = sorted({u for _, u in _OUTPUTS + _INPUTS} | {u for _, u, _ in _PARAMS})
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<fmiModelDescription fmiVersion="2.0" modelName="ForeignQuad" guid="{_GUID}" '
           'generationTool="tests/foreign_fmu.py" variableNamingConvention="flat" numberOfEventIndicators="0">',
           '  <CoSimulation modelIdentifier="foreign_quad" canHandleVariableCommunicationStepSize="true"/>',
           "  <UnitDefinitions>", *[f'    <Unit name="{u}"/>' for u in units], "  </UnitDefinitions>",
           '  <DefaultExperiment startTime="0" stopTime="5" stepSize="0.001"/>', "  <ModelVariables>"]
    vr = 0
    for name, unit in _OUTPUTS:
        start = "1" if name == "q0" else "0"
        out.append(f'    <ScalarVariable name="{name}" valueReference="{vr}" causality="output" '
                   f'variability="continuous" initial="exact"><Real unit="{unit}" start="{start}"/></ScalarVariable>')
        vr += 1
    for name, unit in _INPUTS:
        out.append(f'    <ScalarVariable name="{name}" valueReference="{vr}" causality="input" '
                   f'variability="continuous"><Real unit="{unit}" start="0"/></ScalarVariable>')
        vr += 1
    for name, unit, value in _PARAMS:
        out.append(f'    <ScalarVariable name="{name}" valueReference="{vr}" causality="parameter" '
                   f'variability="fixed" initial="exact"><Real unit="{unit}" start="{value!r}"/></ScalarVariable>')
        vr += 1
    out += ['    <ScalarVariable name="gyro" valueReference="100" causality="parameter" variability="fixed" '
            'initial="exact" description="gyroscopic torque -w x (J w) on"><Boolean start="true"/></ScalarVariable>',
            '    <ScalarVariable name="n_rotors" valueReference="200" causality="parameter" variability="fixed" '
            'initial="exact"><Integer start="4"/></ScalarVariable>',
            "  </ModelVariables>", "  <ModelStructure>", "    <Outputs>",
            *[f'      <Unknown index="{i + 1}"/>' for i in range(len(_OUTPUTS))],
            "    </Outputs>", "    <InitialUnknowns>",
            *[f'      <Unknown index="{i + 1}"/>' for i in range(len(_OUTPUTS))],
            "    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>"]
    return "\n".join(out) + "\n"


def _compile(source: str, so: Path) -> None:
    with tempfile.TemporaryDirectory() as d:
        c = Path(d) / "model.c"
        c.write_text(source)
        subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-ffp-contract=off", "-fvisibility=hidden", "-o", str(so),
                        str(c), "-lm"], check=True, capture_output=True)


def _zip(path: Path, md: str, identifier: str, so: Path) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", md)
        zf.write(so, f"binaries/linux64/{identifier}.so")
    return path


def build_foreign(path: Path) -> Path:
    """Compile the foreign quadrotor FMU to ``path`` (FMI 2.0 co-simulation, linux64)."""
    so = path.with_suffix(".so")
    _compile(FOREIGN_C, so)
    return _zip(path, model_description(), "foreign_quad", so)


#: The map file that makes the foreign FMU the built-in plant (docs/fmu.md's example, in full).
FOREIGN_MAP = """\
# the foreign quadrotor FMU of tests/foreign_fmu.py as quadcascade's plant
inputs = "motors"
initial_state = "start_values"   # the outputs' start values are the initial state

[names]
px = "pos_n"
py = "pos_e"
pz = "alt"
vx = "vel_n"
vy = "vel_e"
vz = "vel_d"
qw = "q0"
qx = "q1"
qy = "q2"
qz = "q3"
wx = "p"
wy = "q"
wz = "r"
omega0 = "rpm0"
omega1 = "rpm1"
omega2 = "rpm2"
omega3 = "rpm3"
d_x = "dist_p"
d_y = "dist_q"
d_z = "dist_r"
mass = "m"
Ixx = "J_xx"
Iyy = "J_yy"
Izz = "J_zz"
a = "k_f"
b = "k_t"
c = "k_d"

[scale]            # FMU value = scale x model value, or a unit
pz = -1.0          # alt is up
wx = "deg/s"
wy = "deg/s"
wz = "deg/s"
omega0 = "rpm"
omega1 = "rpm"
omega2 = "rpm"
omega3 = "rpm"
d_x = "deg/s2"
d_y = "deg/s2"
d_z = "deg/s2"

[fmu_params]       # the FMU's own parameters
gyro = false       # the built-in model has no gyroscopic torque
max_substep = 0.001
n_rotors = 4
"""

BALL_C = r"""
#include <stdlib.h>
#define EXPORT __attribute__((visibility("default")))
typedef struct { double h, v; } Ball;
EXPORT void *fmi2Instantiate(const char *n, int t, const char *g, const char *l, const void *cb, int vis, int log) {
    Ball *b = calloc(1, sizeof *b); if (b) b->h = 1.0; return b;
}
EXPORT void fmi2FreeInstance(void *c) { free(c); }
EXPORT int fmi2DoStep(void *c, double t, double h, int np) {
    Ball *b = c; b->v -= 9.81 * h; b->h += b->v * h; if (b->h < 0) { b->h = -b->h; b->v = -0.7 * b->v; } return 0;
}
"""

BALL_MD = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="BouncingBall" guid="{8c4e810f-3df3-4a00-8276-176fa3c9f003}"
  generationTool="tests/foreign_fmu.py" variableNamingConvention="flat" numberOfEventIndicators="1">
  <CoSimulation modelIdentifier="BouncingBall" canHandleVariableCommunicationStepSize="true"/>
  <DefaultExperiment startTime="0" stopTime="3" stepSize="0.01"/>
  <ModelVariables>
    <ScalarVariable name="time" valueReference="0" causality="independent" variability="continuous">
      <Real/></ScalarVariable>
    <ScalarVariable name="h" valueReference="1" causality="output" variability="continuous" initial="exact">
      <Real start="1"/></ScalarVariable>
    <ScalarVariable name="v" valueReference="3" causality="output" variability="continuous" initial="exact">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="g" valueReference="5" causality="parameter" variability="fixed" initial="exact">
      <Real start="-9.81"/></ScalarVariable>
    <ScalarVariable name="e" valueReference="6" causality="parameter" variability="tunable" initial="exact">
      <Real start="0.7"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="2"/><Unknown index="3"/></Outputs></ModelStructure>
</fmiModelDescription>
"""


def build_bouncing_ball(path: Path) -> Path:
    """A valid FMU of a bouncing ball (``h``, ``v``, ``g``, ``e``): an FMU, but no quadrotor."""
    so = path.with_suffix(".so")
    _compile(BALL_C, so)
    return _zip(path, BALL_MD, "BouncingBall", so)
