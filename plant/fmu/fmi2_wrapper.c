/*
 * FMI 2.0 co-simulation wrapper for a quadcascade plant step function.
 *
 * Written for quadcascade by hand; the model itself is the CasADi-generated function
 * `qc_step(x, u, d, p) -> x_next` (qc_step.c), which advances the state by one fixed
 * internal step QC_H (RK4 sub-steps and the quaternion renormalisation included).
 * Everything model-specific (sizes, names, start values, value references) comes from the
 * generated header qc_config.h, so this file is the same for every FMU that is built.
 *
 * Value references index one array of reals, in this order:
 *   [0, NX)                 states            (causality output, initial calculated)
 *   [NX, 2 NX)              initial states    (causality parameter, fixed, "<name>_start")
 *   [2 NX, 2 NX + NU)       control inputs    (motor speeds or wrench)
 *   [.., .. + ND)           disturbance inputs
 *   [.., .. + NP)           physical parameters (tunable)
 *
 * The FMI 2.0 types and prototypes below are declared here from the published standard
 * (so that sources/ is self-contained); compile with -DQC_STANDARD_HEADERS and the
 * standard's fmi2Functions.h on the include path to check them against the official headers.
 */

#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <string.h>

#include "qc_config.h"
#include "qc_step.h"

#ifdef QC_STANDARD_HEADERS
#include "fmi2Functions.h"
#else

#if defined(_WIN32)
#define FMI2_Export __declspec(dllexport)
#elif defined(__GNUC__)
#define FMI2_Export __attribute__((visibility("default")))
#else
#define FMI2_Export
#endif

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;

#define fmi2True 1
#define fmi2False 0

typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;

typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String,
                                   fmi2String, ...);
typedef void *(*fmi2CallbackAllocateMemory)(size_t, size_t);
typedef void (*fmi2CallbackFreeMemory)(void *);
typedef void (*fmi2StepFinished)(fmi2ComponentEnvironment, fmi2Status);

typedef struct {
    const fmi2CallbackLogger logger;
    const fmi2CallbackAllocateMemory allocateMemory;
    const fmi2CallbackFreeMemory freeMemory;
    const fmi2StepFinished stepFinished;
    const fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#endif /* QC_STANDARD_HEADERS */

/* ------------------------------------------------------------------------------------------ */

#define QC_NV (2 * QC_NX + QC_NU + QC_ND + QC_NP)
#define QC_VR_X 0
#define QC_VR_X0 (QC_NX)
#define QC_VR_U (2 * QC_NX)
#define QC_VR_D (QC_VR_U + QC_NU)
#define QC_VR_P (QC_VR_D + QC_ND)
#define QC_MAX1(n) ((n) > 0 ? (n) : 1)
#define QC_MSG 1024

typedef enum { QC_INSTANTIATED, QC_INIT, QC_STEP, QC_TERMINATED, QC_ERROR } qc_mode;

typedef struct {
    fmi2CallbackLogger logger;
    fmi2CallbackAllocateMemory allocate;
    fmi2CallbackFreeMemory release;
    fmi2ComponentEnvironment env;
    char *name;
    int log_calls; /* debug logging of the "logCalls" category */
    qc_mode mode;
    double r[QC_NV];
    double start_time;
    int stop_defined;
    double stop_time;
    long long n; /* internal steps since start_time */
    double x_next[QC_NX];
    const casadi_real *arg[QC_MAX1(qc_step_SZ_ARG)];
    casadi_real *res[QC_MAX1(qc_step_SZ_RES)];
    casadi_int iw[QC_MAX1(qc_step_SZ_IW)];
    casadi_real w[QC_MAX1(qc_step_SZ_W)];
} qc_instance;

static const char *const qc_mode_name[] = {"instantiated", "initialization mode", "step mode",
                                          "terminated", "error"};

/* Log a message. Errors are always reported (if a logger was given); other messages only when
 * debug logging is on. The message is formatted here and '%' is escaped, so the environment
 * may treat it as a format string. */
static void qc_log(const qc_instance *c, fmi2Status status, const char *category, const char *fmt, ...) {
    char raw[QC_MSG], esc[2 * QC_MSG];
    va_list args;
    size_t i, j = 0;
    if (c == NULL || c->logger == NULL) return;
    if (status < fmi2Error && !c->log_calls) return;
    va_start(args, fmt);
    vsnprintf(raw, sizeof raw, fmt, args);
    va_end(args);
    for (i = 0; raw[i] != '\0' && j + 2 < sizeof esc; i++) {
        if (raw[i] == '%') esc[j++] = '%';
        esc[j++] = raw[i];
    }
    esc[j] = '\0';
    c->logger(c->env, c->name != NULL ? c->name : QC_MODEL_IDENTIFIER, status, category, esc);
}

#define QC_ERROR_LOG(c, ...) qc_log((c), fmi2Error, "logStatusError", __VA_ARGS__)
#define QC_TRACE(c, ...) qc_log((c), fmi2OK, "logCalls", __VA_ARGS__)

/* Fail with a message if the instance is not in one of the allowed modes (bit mask). */
static int qc_allowed(qc_instance *c, const char *fname, unsigned mask) {
    if (c == NULL) return 0;
    if (mask & (1u << c->mode)) return 1;
    QC_ERROR_LOG(c, "%s: not allowed in %s", fname, qc_mode_name[c->mode]);
    return 0;
}

#define M_INST (1u << QC_INSTANTIATED)
#define M_INIT (1u << QC_INIT)
#define M_STEP (1u << QC_STEP)
#define M_TERM (1u << QC_TERMINATED)
#define M_ERR (1u << QC_ERROR)

static void qc_defaults(qc_instance *c) {
    memcpy(c->r, qc_start, sizeof c->r);
    c->start_time = 0.0;
    c->stop_defined = 0;
    c->stop_time = 0.0;
    c->n = 0;
    c->mode = QC_INSTANTIATED;
}

/* The state at the start: the *_start parameters with the quaternion renormalised. */
static fmi2Status qc_initial_state(qc_instance *c) {
    double x[QC_NX];
    double s, nrm;
    int i;
    memcpy(x, c->r + QC_VR_X0, sizeof x);
    s = x[QC_IQ] * x[QC_IQ];
    s = s + x[QC_IQ + 1] * x[QC_IQ + 1];
    s = s + x[QC_IQ + 2] * x[QC_IQ + 2];
    s = s + x[QC_IQ + 3] * x[QC_IQ + 3];
    nrm = sqrt(s);
    if (!(nrm > 0.0) || !isfinite(nrm)) {
        QC_ERROR_LOG(c, "initial quaternion (%s .. %s) has norm %g; it must be nonzero and finite",
                     qc_names[QC_VR_X0 + QC_IQ], qc_names[QC_VR_X0 + QC_IQ + 3], nrm);
        return fmi2Error;
    }
    for (i = 0; i < 4; i++) x[QC_IQ + i] = x[QC_IQ + i] / nrm;
    memcpy(c->r + QC_VR_X, x, sizeof x);
    return fmi2OK;
}

static fmi2Status qc_check_parameters(qc_instance *c, const char *fname) {
    int i;
    for (i = 0; i < QC_NP; i++) {
        double v = c->r[QC_VR_P + i];
        if (!(v > 0.0) || !isfinite(v)) {
            QC_ERROR_LOG(c, "%s: parameter %s = %g must be finite and > 0", fname, qc_names[QC_VR_P + i], v);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Inquire version numbers and set debug logging                                             */

FMI2_Export const char *fmi2GetTypesPlatform(void) { return "default"; }

FMI2_Export const char *fmi2GetVersion(void) { return "2.0"; }

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                                           const fmi2String categories[]) {
    qc_instance *c = (qc_instance *)comp;
    size_t i;
    if (c == NULL) return fmi2Error;
    if (nCategories == 0) {
        c->log_calls = loggingOn ? 1 : 0;
        return fmi2OK;
    }
    for (i = 0; i < nCategories; i++) {
        if (categories[i] != NULL && strcmp(categories[i], "logCalls") == 0) {
            c->log_calls = loggingOn ? 1 : 0;
        } else if (categories[i] == NULL || strcmp(categories[i], "logStatusError") != 0) {
            QC_ERROR_LOG(c, "fmi2SetDebugLogging: unknown log category '%s' (known: logStatusError, logCalls)",
                         categories[i] != NULL ? categories[i] : "(null)");
            return fmi2Error;
        }
    }
    return fmi2OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Creation and destruction                                                                   */

FMI2_Export fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                          fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                          fmi2Boolean loggingOn) {
    qc_instance tmp;
    qc_instance *c;
    size_t len;
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL) return NULL;
    memset(&tmp, 0, sizeof tmp);
    tmp.logger = functions->logger;
    tmp.env = functions->componentEnvironment;
    tmp.name = NULL;
    if (functions->allocateMemory == NULL || functions->freeMemory == NULL) {
        QC_ERROR_LOG(&tmp, "fmi2Instantiate: allocateMemory and freeMemory callbacks are required");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        QC_ERROR_LOG(&tmp, "fmi2Instantiate: %s supports co-simulation only (fmi2CoSimulation)",
                     QC_MODEL_IDENTIFIER);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, QC_GUID) != 0) {
        QC_ERROR_LOG(&tmp, "fmi2Instantiate: GUID %s does not match the binary's %s",
                     fmuGUID != NULL ? fmuGUID : "(null)", QC_GUID);
        return NULL;
    }
    c = (qc_instance *)functions->allocateMemory(1, sizeof(qc_instance));
    if (c == NULL) {
        QC_ERROR_LOG(&tmp, "fmi2Instantiate: out of memory");
        return NULL;
    }
    memset(c, 0, sizeof *c);
    c->logger = functions->logger;
    c->allocate = functions->allocateMemory;
    c->release = functions->freeMemory;
    c->env = functions->componentEnvironment;
    if (instanceName == NULL) instanceName = QC_MODEL_IDENTIFIER;
    len = strlen(instanceName);
    c->name = (char *)c->allocate(len + 1, 1);
    if (c->name != NULL) memcpy(c->name, instanceName, len + 1);
    c->log_calls = loggingOn ? 1 : 0;
    qc_defaults(c);
    QC_TRACE(c, "fmi2Instantiate: %s (%s)", c->name != NULL ? c->name : "", QC_MODEL_IDENTIFIER);
    return (fmi2Component)c;
}

FMI2_Export void fmi2FreeInstance(fmi2Component comp) {
    qc_instance *c = (qc_instance *)comp;
    fmi2CallbackFreeMemory release;
    if (c == NULL) return;
    QC_TRACE(c, "fmi2FreeInstance");
    release = c->release;
    if (c->name != NULL) release(c->name);
    release(c);
}

/* ------------------------------------------------------------------------------------------ */
/* Initialisation, termination, reset                                                         */

FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined,
                                           fmi2Real tolerance, fmi2Real startTime,
                                           fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    qc_instance *c = (qc_instance *)comp;
    (void)toleranceDefined;
    (void)tolerance;
    if (!qc_allowed(c, "fmi2SetupExperiment", M_INST)) return fmi2Error;
    if (!isfinite(startTime) || (stopTimeDefined && (!isfinite(stopTime) || stopTime < startTime))) {
        QC_ERROR_LOG(c, "fmi2SetupExperiment: invalid start time %g / stop time %g", startTime, stopTime);
        return fmi2Error;
    }
    c->start_time = startTime;
    c->stop_defined = stopTimeDefined ? 1 : 0;
    c->stop_time = stopTime;
    QC_TRACE(c, "fmi2SetupExperiment: start %g s", startTime);
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    qc_instance *c = (qc_instance *)comp;
    if (!qc_allowed(c, "fmi2EnterInitializationMode", M_INST)) return fmi2Error;
    c->mode = QC_INIT;
    QC_TRACE(c, "fmi2EnterInitializationMode");
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    qc_instance *c = (qc_instance *)comp;
    if (!qc_allowed(c, "fmi2ExitInitializationMode", M_INIT)) return fmi2Error;
    if (qc_check_parameters(c, "fmi2ExitInitializationMode") != fmi2OK ||
        qc_initial_state(c) != fmi2OK) {
        c->mode = QC_ERROR;
        return fmi2Error;
    }
    c->n = 0;
    c->mode = QC_STEP;
    QC_TRACE(c, "fmi2ExitInitializationMode");
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2Terminate(fmi2Component comp) {
    qc_instance *c = (qc_instance *)comp;
    if (!qc_allowed(c, "fmi2Terminate", M_STEP)) return fmi2Error;
    c->mode = QC_TERMINATED;
    QC_TRACE(c, "fmi2Terminate");
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2Reset(fmi2Component comp) {
    qc_instance *c = (qc_instance *)comp;
    if (!qc_allowed(c, "fmi2Reset", M_INST | M_INIT | M_STEP | M_TERM | M_ERR)) return fmi2Error;
    qc_defaults(c);
    QC_TRACE(c, "fmi2Reset");
    return fmi2OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Getting and setting values                                                                 */

FMI2_Export fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                   fmi2Real value[]) {
    qc_instance *c = (qc_instance *)comp;
    size_t i;
    if (!qc_allowed(c, "fmi2GetReal", M_INIT | M_STEP | M_TERM | M_ERR)) return fmi2Error;
    if (nvr > 0 && (vr == NULL || value == NULL)) return fmi2Error;
    if (c->mode == QC_INIT && qc_initial_state(c) != fmi2OK) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (vr[i] >= QC_NV) {
            QC_ERROR_LOG(c, "fmi2GetReal: unknown value reference %u", vr[i]);
            return fmi2Error;
        }
        value[i] = c->r[vr[i]];
    }
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                   const fmi2Real value[]) {
    qc_instance *c = (qc_instance *)comp;
    size_t i;
    if (!qc_allowed(c, "fmi2SetReal", M_INST | M_INIT | M_STEP)) return fmi2Error;
    if (nvr > 0 && (vr == NULL || value == NULL)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        fmi2ValueReference k = vr[i];
        double v = value[i];
        if (k >= QC_NV) {
            QC_ERROR_LOG(c, "fmi2SetReal: unknown value reference %u", k);
            return fmi2Error;
        }
        if (k < QC_VR_X0) {
            QC_ERROR_LOG(c, "fmi2SetReal: %s is an output and cannot be set (set %s_start instead)",
                         qc_names[k], qc_names[k]);
            return fmi2Error;
        }
        if (k < QC_VR_U && c->mode == QC_STEP) {
            QC_ERROR_LOG(c, "fmi2SetReal: %s is a fixed parameter; it can only be set before "
                         "initialisation (use fmi2Reset)", qc_names[k]);
            return fmi2Error;
        }
        if (!isfinite(v)) {
            QC_ERROR_LOG(c, "fmi2SetReal: %s = %g is not finite", qc_names[k], v);
            return fmi2Error;
        }
        if (k >= QC_VR_P && !(v > 0.0)) {
            QC_ERROR_LOG(c, "fmi2SetReal: parameter %s = %g must be > 0", qc_names[k], v);
            return fmi2Error;
        }
        c->r[k] = v;
    }
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                      fmi2Integer value[]) {
    (void)vr;
    (void)value;
    if (nvr == 0) return fmi2OK;
    QC_ERROR_LOG((qc_instance *)comp, "fmi2GetInteger: this FMU has no Integer variables");
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                      fmi2Boolean value[]) {
    (void)vr;
    (void)value;
    if (nvr == 0) return fmi2OK;
    QC_ERROR_LOG((qc_instance *)comp, "fmi2GetBoolean: this FMU has no Boolean variables");
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                     fmi2String value[]) {
    (void)vr;
    (void)value;
    if (nvr == 0) return fmi2OK;
    QC_ERROR_LOG((qc_instance *)comp, "fmi2GetString: this FMU has no String variables");
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                      const fmi2Integer value[]) {
    (void)vr;
    (void)value;
    if (nvr == 0) return fmi2OK;
    QC_ERROR_LOG((qc_instance *)comp, "fmi2SetInteger: this FMU has no Integer variables");
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                      const fmi2Boolean value[]) {
    (void)vr;
    (void)value;
    if (nvr == 0) return fmi2OK;
    QC_ERROR_LOG((qc_instance *)comp, "fmi2SetBoolean: this FMU has no Boolean variables");
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                     const fmi2String value[]) {
    (void)vr;
    (void)value;
    if (nvr == 0) return fmi2OK;
    QC_ERROR_LOG((qc_instance *)comp, "fmi2SetString: this FMU has no String variables");
    return fmi2Error;
}

/* ------------------------------------------------------------------------------------------ */
/* Unsupported optional features (canGetAndSetFMUstate, directional derivatives, ...)         */

#define QC_UNSUPPORTED(comp, fname)                                                             \
    do {                                                                                        \
        QC_ERROR_LOG((qc_instance *)(comp), "%s: not supported by %s", fname, QC_MODEL_IDENTIFIER); \
        return fmi2Error;                                                                       \
    } while (0)

FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    (void)FMUstate;
    QC_UNSUPPORTED(comp, "fmi2GetFMUstate");
}

FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate) {
    (void)FMUstate;
    QC_UNSUPPORTED(comp, "fmi2SetFMUstate");
}

FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    (void)FMUstate;
    QC_UNSUPPORTED(comp, "fmi2FreeFMUstate");
}

FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t *size) {
    (void)FMUstate;
    (void)size;
    QC_UNSUPPORTED(comp, "fmi2SerializedFMUstateSize");
}

FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate,
                                             fmi2Byte serializedState[], size_t size) {
    (void)FMUstate;
    (void)serializedState;
    (void)size;
    QC_UNSUPPORTED(comp, "fmi2SerializeFMUstate");
}

FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[],
                                               size_t size, fmi2FMUstate *FMUstate) {
    (void)serializedState;
    (void)size;
    (void)FMUstate;
    QC_UNSUPPORTED(comp, "fmi2DeSerializeFMUstate");
}

FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference vUnknown_ref[],
                                                    size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                                    size_t nKnown, const fmi2Real dvKnown[],
                                                    fmi2Real dvUnknown[]) {
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    QC_UNSUPPORTED(comp, "fmi2GetDirectionalDerivative");
}

FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[],
                                                   size_t nvr, const fmi2Integer order[],
                                                   const fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    QC_UNSUPPORTED(comp, "fmi2SetRealInputDerivatives");
}

FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[],
                                                    size_t nvr, const fmi2Integer order[],
                                                    fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    QC_UNSUPPORTED(comp, "fmi2GetRealOutputDerivatives");
}

FMI2_Export fmi2Status fmi2CancelStep(fmi2Component comp) { QC_UNSUPPORTED(comp, "fmi2CancelStep"); }

/* ------------------------------------------------------------------------------------------ */
/* Stepping                                                                                   */

FMI2_Export fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint,
                                  fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    qc_instance *c = (qc_instance *)comp;
    double ratio, t_fmu;
    long long k, j;
    int i;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!qc_allowed(c, "fmi2DoStep", M_STEP)) return fmi2Error;
    ratio = communicationStepSize / QC_H;
    k = (long long)llround(ratio);
    if (!(communicationStepSize > 0.0) || !isfinite(ratio) || k < 1 ||
        fabs((double)k * QC_H - communicationStepSize) > 1e-9 * QC_H * (double)k) {
        QC_ERROR_LOG(c, "fmi2DoStep: communication step size %.15g s is not a whole multiple of the "
                     "internal step %.15g s", communicationStepSize, QC_H);
        return fmi2Error;
    }
    t_fmu = c->start_time + (double)c->n * QC_H;
    if (fabs(currentCommunicationPoint - t_fmu) > 1e-6 * QC_H) {
        QC_ERROR_LOG(c, "fmi2DoStep: currentCommunicationPoint %.15g s does not match the FMU's time "
                     "%.15g s (after %lld internal steps)", currentCommunicationPoint, t_fmu, c->n);
        return fmi2Error;
    }
    if (c->stop_defined && t_fmu + communicationStepSize > c->stop_time + 1e-6 * QC_H) {
        QC_ERROR_LOG(c, "fmi2DoStep: step to %.15g s goes past the stop time %.15g s",
                     t_fmu + communicationStepSize, c->stop_time);
        return fmi2Error;
    }
    c->arg[0] = c->r + QC_VR_X;
    c->arg[1] = c->r + QC_VR_U;
    c->arg[2] = c->r + QC_VR_D;
    c->arg[3] = c->r + QC_VR_P;
    c->res[0] = c->x_next;
    for (j = 0; j < k; j++) {
        if (qc_step(c->arg, c->res, c->iw, c->w, 0) != 0) {
            QC_ERROR_LOG(c, "fmi2DoStep: the step function failed at t = %.15g s",
                         c->start_time + (double)c->n * QC_H);
            c->mode = QC_ERROR;
            return fmi2Error;
        }
        for (i = 0; i < QC_NX; i++) {
            if (!isfinite(c->x_next[i])) {
                QC_ERROR_LOG(c, "fmi2DoStep: state %s = %g is not finite after the step from t = %.15g s",
                             qc_names[QC_VR_X + i], c->x_next[i], c->start_time + (double)c->n * QC_H);
                c->mode = QC_ERROR;
                return fmi2Error;
            }
        }
        memcpy(c->r + QC_VR_X, c->x_next, sizeof c->x_next);
        c->n += 1;
    }
    QC_TRACE(c, "fmi2DoStep: t = %.15g s, %lld internal step(s)", currentCommunicationPoint, k);
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status *value) {
    qc_instance *c = (qc_instance *)comp;
    if (c == NULL || value == NULL) return fmi2Error;
    if (s == fmi2DoStepStatus) {
        *value = fmi2OK;
        return fmi2OK;
    }
    QC_ERROR_LOG(c, "fmi2GetStatus: status kind %d not supported", (int)s);
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *value) {
    qc_instance *c = (qc_instance *)comp;
    if (c == NULL || value == NULL) return fmi2Error;
    if (s == fmi2LastSuccessfulTime) {
        *value = c->start_time + (double)c->n * QC_H;
        return fmi2OK;
    }
    QC_ERROR_LOG(c, "fmi2GetRealStatus: status kind %d not supported", (int)s);
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer *value) {
    (void)value;
    QC_ERROR_LOG((qc_instance *)comp, "fmi2GetIntegerStatus: status kind %d not supported", (int)s);
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean *value) {
    qc_instance *c = (qc_instance *)comp;
    if (c == NULL || value == NULL) return fmi2Error;
    if (s == fmi2Terminated) {
        *value = fmi2False;
        return fmi2OK;
    }
    QC_ERROR_LOG(c, "fmi2GetBooleanStatus: status kind %d not supported", (int)s);
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String *value) {
    (void)value;
    QC_ERROR_LOG((qc_instance *)comp, "fmi2GetStringStatus: status kind %d not supported", (int)s);
    return fmi2Error;
}
