/*
 * FMI 3.0 co-simulation wrapper for a quadcascade plant step function.
 *
 * Written for quadcascade by hand; the model itself is the CasADi-generated function
 * `qc_step(x, u, d, p) -> x_next` (qc_step.c), which advances the state by one fixed
 * internal step QC_H (RK4 sub-steps and the quaternion renormalisation included).
 * Everything model-specific (sizes, names, start values) comes from the generated header
 * qc_config.h, so this file is the same for every FMU that is built. It is the FMI 3.0
 * counterpart of fmi2_wrapper.c and behaves the same way.
 *
 * Value references index one array of Float64 values, in this order (as in the FMI 2 FMU):
 *   [0, NX)                 states            (causality output, initial calculated)
 *   [NX, 2 NX)              initial states    (causality parameter, fixed, "<name>_start")
 *   [2 NX, 2 NX + NU)       control inputs    (motor speeds or wrench)
 *   [.., .. + ND)           disturbance inputs
 *   [.., .. + NP)           physical parameters (tunable)
 * and one more, QC_VR_TIME = NV: the independent variable "time" (read only).
 *
 * Only co-simulation without event mode is supported: after fmi3ExitInitializationMode the
 * instance is in step mode. Every other FMI 3.0 function is exported (the standard requires
 * it) and returns fmi3Error with a log message.
 *
 * The FMI 3.0 types and prototypes below are declared here from the published standard
 * (so that sources/ is self-contained); compile with -DQC_STANDARD_HEADERS and the
 * standard's fmi3Functions.h on the include path to check them against the official headers.
 */

#include <math.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "qc_config.h"
#include "qc_step.h"

#ifdef QC_STANDARD_HEADERS
#include "fmi3Functions.h"
#else

#if defined(_WIN32)
#define FMI3_Export __declspec(dllexport)
#elif defined(__GNUC__)
#define FMI3_Export __attribute__((visibility("default")))
#else
#define FMI3_Export
#endif

typedef void *fmi3Instance;
typedef void *fmi3InstanceEnvironment;
typedef void *fmi3FMUState;
typedef uint32_t fmi3ValueReference;
typedef float fmi3Float32;
typedef double fmi3Float64;
typedef int8_t fmi3Int8;
typedef uint8_t fmi3UInt8;
typedef int16_t fmi3Int16;
typedef uint16_t fmi3UInt16;
typedef int32_t fmi3Int32;
typedef uint32_t fmi3UInt32;
typedef int64_t fmi3Int64;
typedef uint64_t fmi3UInt64;
typedef bool fmi3Boolean;
typedef char fmi3Char;
typedef const fmi3Char *fmi3String;
typedef uint8_t fmi3Byte;
typedef const fmi3Byte *fmi3Binary;
typedef bool fmi3Clock;

#define fmi3True true
#define fmi3False false

typedef enum { fmi3OK, fmi3Warning, fmi3Discard, fmi3Error, fmi3Fatal } fmi3Status;
typedef enum {
    fmi3Independent,
    fmi3Constant,
    fmi3Fixed,
    fmi3Tunable,
    fmi3Discrete,
    fmi3Dependent
} fmi3DependencyKind;
typedef enum { fmi3IntervalNotYetKnown, fmi3IntervalUnchanged, fmi3IntervalChanged } fmi3IntervalQualifier;

typedef void (*fmi3LogMessageCallback)(fmi3InstanceEnvironment instanceEnvironment, fmi3Status status,
                                       fmi3String category, fmi3String message);
typedef void (*fmi3ClockUpdateCallback)(fmi3InstanceEnvironment instanceEnvironment);
typedef void (*fmi3IntermediateUpdateCallback)(fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3Float64 intermediateUpdateTime,
                                               fmi3Boolean intermediateVariableSetRequested,
                                               fmi3Boolean intermediateVariableGetAllowed,
                                               fmi3Boolean intermediateStepFinished, fmi3Boolean canReturnEarly,
                                               fmi3Boolean *earlyReturnRequested, fmi3Float64 *earlyReturnTime);
typedef void (*fmi3LockPreemptionCallback)(void);
typedef void (*fmi3UnlockPreemptionCallback)(void);

#endif /* QC_STANDARD_HEADERS */

/* ------------------------------------------------------------------------------------------ */

#define QC_NV (2 * QC_NX + QC_NU + QC_ND + QC_NP)
#define QC_VR_X 0
#define QC_VR_X0 (QC_NX)
#define QC_VR_U (2 * QC_NX)
#define QC_VR_D (QC_VR_U + QC_NU)
#define QC_VR_P (QC_VR_D + QC_ND)
#define QC_VR_TIME (QC_NV)
#define QC_MAX1(n) ((n) > 0 ? (n) : 1)
#define QC_MSG 1024
#define QC_UNUSED(x) ((void)(x))

typedef enum { QC_INSTANTIATED, QC_INIT, QC_STEP, QC_TERMINATED, QC_ERROR } qc_mode;

typedef struct {
    fmi3LogMessageCallback logger;
    fmi3InstanceEnvironment env;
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
 * debug logging is on. FMI 3 passes the message as plain text (not a format string). */
static void qc_vlog(fmi3LogMessageCallback logger, fmi3InstanceEnvironment env, int log_calls, fmi3Status status,
                    const char *category, const char *fmt, va_list args) {
    char msg[QC_MSG];
    if (logger == NULL) return;
    if (status < fmi3Error && !log_calls) return;
    vsnprintf(msg, sizeof msg, fmt, args);
    logger(env, status, category, msg);
}

static void qc_log(const qc_instance *c, fmi3Status status, const char *category, const char *fmt, ...) {
    va_list args;
    if (c == NULL) return;
    va_start(args, fmt);
    qc_vlog(c->logger, c->env, c->log_calls, status, category, fmt, args);
    va_end(args);
}

/* An error before there is an instance (fmi3Instantiate...). */
static void qc_log_env(fmi3LogMessageCallback logger, fmi3InstanceEnvironment env, const char *fmt, ...) {
    va_list args;
    va_start(args, fmt);
    qc_vlog(logger, env, 1, fmi3Error, "logStatusError", fmt, args);
    va_end(args);
}

#define QC_ERROR_LOG(c, ...) qc_log((c), fmi3Error, "logStatusError", __VA_ARGS__)
#define QC_TRACE(c, ...) qc_log((c), fmi3OK, "logCalls", __VA_ARGS__)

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

static double qc_time(const qc_instance *c) { return c->start_time + (double)c->n * QC_H; }

/* The state at the start: the *_start parameters with the quaternion renormalised. */
static fmi3Status qc_initial_state(qc_instance *c) {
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
        return fmi3Error;
    }
    for (i = 0; i < 4; i++) x[QC_IQ + i] = x[QC_IQ + i] / nrm;
    memcpy(c->r + QC_VR_X, x, sizeof x);
    return fmi3OK;
}

static fmi3Status qc_check_parameters(qc_instance *c, const char *fname) {
    int i;
    for (i = 0; i < QC_NP; i++) {
        double v = c->r[QC_VR_P + i];
        if (!(v > 0.0) || !isfinite(v)) {
            QC_ERROR_LOG(c, "%s: parameter %s = %g must be finite and > 0", fname, qc_names[QC_VR_P + i], v);
            return fmi3Error;
        }
    }
    return fmi3OK;
}

/* Scalar variables only: one value per value reference. */
static int qc_check_counts(qc_instance *c, const char *fname, const fmi3ValueReference vr[], size_t nvr,
                           const void *values, size_t nValues) {
    if (nvr > 0 && (vr == NULL || values == NULL)) {
        QC_ERROR_LOG(c, "%s: NULL value references or values", fname);
        return 0;
    }
    if (nValues != nvr) {
        QC_ERROR_LOG(c, "%s: %lu values for %lu value references (all variables are scalars)", fname,
                     (unsigned long)nValues, (unsigned long)nvr);
        return 0;
    }
    return 1;
}

/* ------------------------------------------------------------------------------------------ */
/* Inquire version numbers and set debug logging                                             */

FMI3_Export const char *fmi3GetVersion(void) { return "3.0"; }

FMI3_Export fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                                           const fmi3String categories[]) {
    qc_instance *c = (qc_instance *)instance;
    size_t i;
    if (c == NULL) return fmi3Error;
    if (nCategories == 0) {
        c->log_calls = loggingOn ? 1 : 0;
        return fmi3OK;
    }
    if (categories == NULL) return fmi3Error;
    for (i = 0; i < nCategories; i++) {
        if (categories[i] != NULL && strcmp(categories[i], "logCalls") == 0) {
            c->log_calls = loggingOn ? 1 : 0;
        } else if (categories[i] == NULL || strcmp(categories[i], "logStatusError") != 0) {
            QC_ERROR_LOG(c, "fmi3SetDebugLogging: unknown log category '%s' (known: logStatusError, logCalls)",
                         categories[i] != NULL ? categories[i] : "(null)");
            return fmi3Error;
        }
    }
    return fmi3OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Creation and destruction                                                                   */

FMI3_Export fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                                     fmi3String resourcePath, fmi3Boolean visible,
                                                     fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                                     fmi3Boolean earlyReturnAllowed,
                                                     const fmi3ValueReference requiredIntermediateVariables[],
                                                     size_t nRequiredIntermediateVariables,
                                                     fmi3InstanceEnvironment instanceEnvironment,
                                                     fmi3LogMessageCallback logMessage,
                                                     fmi3IntermediateUpdateCallback intermediateUpdate) {
    qc_instance *c;
    size_t len;
    QC_UNUSED(resourcePath);
    QC_UNUSED(visible);
    QC_UNUSED(earlyReturnAllowed); /* this FMU never returns early */
    QC_UNUSED(requiredIntermediateVariables);
    QC_UNUSED(intermediateUpdate);
    if (instantiationToken == NULL || strcmp(instantiationToken, QC_GUID) != 0) {
        qc_log_env(logMessage, instanceEnvironment,
                   "fmi3InstantiateCoSimulation: instantiation token %s does not match the binary's %s",
                   instantiationToken != NULL ? instantiationToken : "(null)", QC_GUID);
        return NULL;
    }
    if (eventModeUsed) {
        qc_log_env(logMessage, instanceEnvironment,
                   "fmi3InstantiateCoSimulation: %s has no event mode (hasEventMode=\"false\"); "
                   "instantiate with eventModeUsed = false", QC_MODEL_IDENTIFIER);
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        qc_log_env(logMessage, instanceEnvironment,
                   "fmi3InstantiateCoSimulation: %s provides no intermediate updates, so no intermediate "
                   "variables can be required", QC_MODEL_IDENTIFIER);
        return NULL;
    }
    c = (qc_instance *)calloc(1, sizeof(qc_instance));
    if (c == NULL) {
        qc_log_env(logMessage, instanceEnvironment, "fmi3InstantiateCoSimulation: out of memory");
        return NULL;
    }
    c->logger = logMessage;
    c->env = instanceEnvironment;
    if (instanceName == NULL) instanceName = QC_MODEL_IDENTIFIER;
    len = strlen(instanceName);
    c->name = (char *)malloc(len + 1);
    if (c->name != NULL) memcpy(c->name, instanceName, len + 1);
    c->log_calls = loggingOn ? 1 : 0;
    qc_defaults(c);
    QC_TRACE(c, "fmi3InstantiateCoSimulation: %s (%s)", c->name != NULL ? c->name : "", QC_MODEL_IDENTIFIER);
    return (fmi3Instance)c;
}

FMI3_Export fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                                      fmi3String resourcePath, fmi3Boolean visible,
                                                      fmi3Boolean loggingOn,
                                                      fmi3InstanceEnvironment instanceEnvironment,
                                                      fmi3LogMessageCallback logMessage) {
    QC_UNUSED(instanceName);
    QC_UNUSED(instantiationToken);
    QC_UNUSED(resourcePath);
    QC_UNUSED(visible);
    QC_UNUSED(loggingOn);
    qc_log_env(logMessage, instanceEnvironment,
               "fmi3InstantiateModelExchange: %s supports co-simulation only", QC_MODEL_IDENTIFIER);
    return NULL;
}

FMI3_Export fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                                           fmi3String resourcePath, fmi3Boolean visible,
                                                           fmi3Boolean loggingOn,
                                                           fmi3InstanceEnvironment instanceEnvironment,
                                                           fmi3LogMessageCallback logMessage,
                                                           fmi3ClockUpdateCallback clockUpdate,
                                                           fmi3LockPreemptionCallback lockPreemption,
                                                           fmi3UnlockPreemptionCallback unlockPreemption) {
    QC_UNUSED(instanceName);
    QC_UNUSED(instantiationToken);
    QC_UNUSED(resourcePath);
    QC_UNUSED(visible);
    QC_UNUSED(loggingOn);
    QC_UNUSED(clockUpdate);
    QC_UNUSED(lockPreemption);
    QC_UNUSED(unlockPreemption);
    qc_log_env(logMessage, instanceEnvironment,
               "fmi3InstantiateScheduledExecution: %s supports co-simulation only", QC_MODEL_IDENTIFIER);
    return NULL;
}

FMI3_Export void fmi3FreeInstance(fmi3Instance instance) {
    qc_instance *c = (qc_instance *)instance;
    if (c == NULL) return;
    QC_TRACE(c, "fmi3FreeInstance");
    free(c->name);
    free(c);
}

/* ------------------------------------------------------------------------------------------ */
/* Initialisation, termination, reset                                                         */

FMI3_Export fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                                   fmi3Float64 tolerance, fmi3Float64 startTime,
                                                   fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    qc_instance *c = (qc_instance *)instance;
    QC_UNUSED(toleranceDefined);
    QC_UNUSED(tolerance);
    if (!qc_allowed(c, "fmi3EnterInitializationMode", M_INST)) return fmi3Error;
    if (!isfinite(startTime) || (stopTimeDefined && (!isfinite(stopTime) || stopTime < startTime))) {
        QC_ERROR_LOG(c, "fmi3EnterInitializationMode: invalid start time %g / stop time %g", startTime, stopTime);
        return fmi3Error;
    }
    c->start_time = startTime;
    c->stop_defined = stopTimeDefined ? 1 : 0;
    c->stop_time = stopTime;
    c->mode = QC_INIT;
    QC_TRACE(c, "fmi3EnterInitializationMode: start %g s", startTime);
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    qc_instance *c = (qc_instance *)instance;
    if (!qc_allowed(c, "fmi3ExitInitializationMode", M_INIT)) return fmi3Error;
    if (qc_check_parameters(c, "fmi3ExitInitializationMode") != fmi3OK || qc_initial_state(c) != fmi3OK) {
        c->mode = QC_ERROR;
        return fmi3Error;
    }
    c->n = 0;
    c->mode = QC_STEP; /* no event mode: straight to step mode */
    QC_TRACE(c, "fmi3ExitInitializationMode");
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    qc_instance *c = (qc_instance *)instance;
    if (c == NULL) return fmi3Error;
    QC_ERROR_LOG(c, "fmi3EnterEventMode: %s has no event mode (hasEventMode=\"false\")", QC_MODEL_IDENTIFIER);
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    qc_instance *c = (qc_instance *)instance;
    if (c == NULL) return fmi3Error;
    QC_ERROR_LOG(c, "fmi3EnterStepMode: %s has no event mode, so it is in step mode after "
                 "fmi3ExitInitializationMode (now: %s)", QC_MODEL_IDENTIFIER, qc_mode_name[c->mode]);
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3Terminate(fmi3Instance instance) {
    qc_instance *c = (qc_instance *)instance;
    if (!qc_allowed(c, "fmi3Terminate", M_STEP)) return fmi3Error;
    c->mode = QC_TERMINATED;
    QC_TRACE(c, "fmi3Terminate");
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3Reset(fmi3Instance instance) {
    qc_instance *c = (qc_instance *)instance;
    if (!qc_allowed(c, "fmi3Reset", M_INST | M_INIT | M_STEP | M_TERM | M_ERR)) return fmi3Error;
    qc_defaults(c);
    QC_TRACE(c, "fmi3Reset");
    return fmi3OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Getting and setting values                                                                 */

FMI3_Export fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                      size_t nValueReferences, fmi3Float64 values[], size_t nValues) {
    qc_instance *c = (qc_instance *)instance;
    size_t i;
    if (!qc_allowed(c, "fmi3GetFloat64", M_INIT | M_STEP | M_TERM | M_ERR)) return fmi3Error;
    if (!qc_check_counts(c, "fmi3GetFloat64", valueReferences, nValueReferences, values, nValues)) {
        return fmi3Error;
    }
    if (c->mode == QC_INIT && qc_initial_state(c) != fmi3OK) return fmi3Error;
    for (i = 0; i < nValueReferences; i++) {
        fmi3ValueReference k = valueReferences[i];
        if (k == QC_VR_TIME) {
            values[i] = qc_time(c);
        } else if (k < QC_NV) {
            values[i] = c->r[k];
        } else {
            QC_ERROR_LOG(c, "fmi3GetFloat64: unknown value reference %lu", (unsigned long)k);
            return fmi3Error;
        }
    }
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                      size_t nValueReferences, const fmi3Float64 values[], size_t nValues) {
    qc_instance *c = (qc_instance *)instance;
    size_t i;
    if (!qc_allowed(c, "fmi3SetFloat64", M_INST | M_INIT | M_STEP)) return fmi3Error;
    if (!qc_check_counts(c, "fmi3SetFloat64", valueReferences, nValueReferences, values, nValues)) {
        return fmi3Error;
    }
    for (i = 0; i < nValueReferences; i++) {
        fmi3ValueReference k = valueReferences[i];
        double v = values[i];
        if (k == QC_VR_TIME) {
            QC_ERROR_LOG(c, "fmi3SetFloat64: time is the independent variable and cannot be set");
            return fmi3Error;
        }
        if (k >= QC_NV) {
            QC_ERROR_LOG(c, "fmi3SetFloat64: unknown value reference %lu", (unsigned long)k);
            return fmi3Error;
        }
        if (k < QC_VR_X0) {
            QC_ERROR_LOG(c, "fmi3SetFloat64: %s is an output and cannot be set (set %s_start instead)",
                         qc_names[k], qc_names[k]);
            return fmi3Error;
        }
        if (k < QC_VR_U && c->mode == QC_STEP) {
            QC_ERROR_LOG(c, "fmi3SetFloat64: %s is a fixed parameter; it can only be set before "
                         "initialisation (use fmi3Reset)", qc_names[k]);
            return fmi3Error;
        }
        if (!isfinite(v)) {
            QC_ERROR_LOG(c, "fmi3SetFloat64: %s = %g is not finite", qc_names[k], v);
            return fmi3Error;
        }
        if (k >= QC_VR_P && !(v > 0.0)) {
            QC_ERROR_LOG(c, "fmi3SetFloat64: parameter %s = %g must be > 0", qc_names[k], v);
            return fmi3Error;
        }
        c->r[k] = v;
    }
    return fmi3OK;
}

/* The FMU has Float64 variables only: getting or setting any other type is an error (unless
 * no value references are given). */
static fmi3Status qc_no_variables(fmi3Instance instance, const char *fname, const char *type, size_t nvr) {
    if (nvr == 0) return fmi3OK;
    QC_ERROR_LOG((qc_instance *)instance, "%s: this FMU has no %s variables", fname, type);
    return fmi3Error;
}

#define QC_NO_GET(T)                                                                                 \
    FMI3_Export fmi3Status fmi3Get##T(fmi3Instance instance, const fmi3ValueReference valueReferences[], \
                                      size_t nValueReferences, fmi3##T values[], size_t nValues) {   \
        QC_UNUSED(valueReferences);                                                                  \
        QC_UNUSED(values);                                                                           \
        QC_UNUSED(nValues);                                                                          \
        return qc_no_variables(instance, "fmi3Get" #T, #T, nValueReferences);                        \
    }

#define QC_NO_SET(T)                                                                                 \
    FMI3_Export fmi3Status fmi3Set##T(fmi3Instance instance, const fmi3ValueReference valueReferences[], \
                                      size_t nValueReferences, const fmi3##T values[], size_t nValues) { \
        QC_UNUSED(valueReferences);                                                                  \
        QC_UNUSED(values);                                                                           \
        QC_UNUSED(nValues);                                                                          \
        return qc_no_variables(instance, "fmi3Set" #T, #T, nValueReferences);                        \
    }

QC_NO_GET(Float32)
QC_NO_GET(Int8)
QC_NO_GET(UInt8)
QC_NO_GET(Int16)
QC_NO_GET(UInt16)
QC_NO_GET(Int32)
QC_NO_GET(UInt32)
QC_NO_GET(Int64)
QC_NO_GET(UInt64)
QC_NO_GET(Boolean)
QC_NO_GET(String)

QC_NO_SET(Float32)
QC_NO_SET(Int8)
QC_NO_SET(UInt8)
QC_NO_SET(Int16)
QC_NO_SET(UInt16)
QC_NO_SET(Int32)
QC_NO_SET(UInt32)
QC_NO_SET(Int64)
QC_NO_SET(UInt64)
QC_NO_SET(Boolean)
QC_NO_SET(String)

FMI3_Export fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                     size_t nValueReferences, size_t valueSizes[], fmi3Binary values[],
                                     size_t nValues) {
    QC_UNUSED(valueReferences);
    QC_UNUSED(valueSizes);
    QC_UNUSED(values);
    QC_UNUSED(nValues);
    return qc_no_variables(instance, "fmi3GetBinary", "Binary", nValueReferences);
}

FMI3_Export fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                     size_t nValueReferences, const size_t valueSizes[], const fmi3Binary values[],
                                     size_t nValues) {
    QC_UNUSED(valueReferences);
    QC_UNUSED(valueSizes);
    QC_UNUSED(values);
    QC_UNUSED(nValues);
    return qc_no_variables(instance, "fmi3SetBinary", "Binary", nValueReferences);
}

FMI3_Export fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, fmi3Clock values[]) {
    QC_UNUSED(valueReferences);
    QC_UNUSED(values);
    return qc_no_variables(instance, "fmi3GetClock", "Clock", nValueReferences);
}

FMI3_Export fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Clock values[]) {
    QC_UNUSED(valueReferences);
    QC_UNUSED(values);
    return qc_no_variables(instance, "fmi3SetClock", "Clock", nValueReferences);
}

/* ------------------------------------------------------------------------------------------ */
/* Unsupported optional features (per-element dependencies, FMU state, derivatives,            */
/* configuration mode, clocks, model exchange, scheduled execution): fmi3Error                */

static fmi3Status qc_unsupported(fmi3Instance instance, const char *fname) {
    QC_ERROR_LOG((qc_instance *)instance, "%s: not supported by %s", fname, QC_MODEL_IDENTIFIER);
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                                           size_t *nDependencies) {
    QC_UNUSED(valueReference);
    QC_UNUSED(nDependencies);
    return qc_unsupported(instance, "fmi3GetNumberOfVariableDependencies");
}

FMI3_Export fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                                   size_t elementIndicesOfDependent[],
                                                   fmi3ValueReference independents[],
                                                   size_t elementIndicesOfIndependents[],
                                                   fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    QC_UNUSED(dependent);
    QC_UNUSED(elementIndicesOfDependent);
    QC_UNUSED(independents);
    QC_UNUSED(elementIndicesOfIndependents);
    QC_UNUSED(dependencyKinds);
    QC_UNUSED(nDependencies);
    return qc_unsupported(instance, "fmi3GetVariableDependencies");
}

FMI3_Export fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    QC_UNUSED(FMUState);
    return qc_unsupported(instance, "fmi3GetFMUState");
}

FMI3_Export fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    QC_UNUSED(FMUState);
    return qc_unsupported(instance, "fmi3SetFMUState");
}

FMI3_Export fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    QC_UNUSED(FMUState);
    return qc_unsupported(instance, "fmi3FreeFMUState");
}

FMI3_Export fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    QC_UNUSED(FMUState);
    QC_UNUSED(size);
    return qc_unsupported(instance, "fmi3SerializedFMUStateSize");
}

FMI3_Export fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                             fmi3Byte serializedState[], size_t size) {
    QC_UNUSED(FMUState);
    QC_UNUSED(serializedState);
    QC_UNUSED(size);
    return qc_unsupported(instance, "fmi3SerializeFMUState");
}

FMI3_Export fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                               size_t size, fmi3FMUState *FMUState) {
    QC_UNUSED(serializedState);
    QC_UNUSED(size);
    QC_UNUSED(FMUState);
    return qc_unsupported(instance, "fmi3DeserializeFMUState");
}

FMI3_Export fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                                    fmi3Float64 sensitivity[], size_t nSensitivity) {
    QC_UNUSED(unknowns);
    QC_UNUSED(nUnknowns);
    QC_UNUSED(knowns);
    QC_UNUSED(nKnowns);
    QC_UNUSED(seed);
    QC_UNUSED(nSeed);
    QC_UNUSED(sensitivity);
    QC_UNUSED(nSensitivity);
    return qc_unsupported(instance, "fmi3GetDirectionalDerivative");
}

FMI3_Export fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                                size_t nUnknowns, const fmi3ValueReference knowns[],
                                                size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                                fmi3Float64 sensitivity[], size_t nSensitivity) {
    QC_UNUSED(unknowns);
    QC_UNUSED(nUnknowns);
    QC_UNUSED(knowns);
    QC_UNUSED(nKnowns);
    QC_UNUSED(seed);
    QC_UNUSED(nSeed);
    QC_UNUSED(sensitivity);
    QC_UNUSED(nSensitivity);
    return qc_unsupported(instance, "fmi3GetAdjointDerivative");
}

FMI3_Export fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    return qc_unsupported(instance, "fmi3EnterConfigurationMode");
}

FMI3_Export fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    return qc_unsupported(instance, "fmi3ExitConfigurationMode");
}

FMI3_Export fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                              size_t nValueReferences, fmi3Float64 intervals[],
                                              fmi3IntervalQualifier qualifiers[]) {
    QC_UNUSED(valueReferences);
    QC_UNUSED(nValueReferences);
    QC_UNUSED(intervals);
    QC_UNUSED(qualifiers);
    return qc_unsupported(instance, "fmi3GetIntervalDecimal");
}

FMI3_Export fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                               size_t nValueReferences, fmi3UInt64 counters[],
                                               fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
    QC_UNUSED(valueReferences);
    QC_UNUSED(nValueReferences);
    QC_UNUSED(counters);
    QC_UNUSED(resolutions);
    QC_UNUSED(qualifiers);
    return qc_unsupported(instance, "fmi3GetIntervalFraction");
}

FMI3_Export fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                           size_t nValueReferences, fmi3Float64 shifts[]) {
    QC_UNUSED(valueReferences);
    QC_UNUSED(nValueReferences);
    QC_UNUSED(shifts);
    return qc_unsupported(instance, "fmi3GetShiftDecimal");
}

FMI3_Export fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                            size_t nValueReferences, fmi3UInt64 counters[],
                                            fmi3UInt64 resolutions[]) {
    QC_UNUSED(valueReferences);
    QC_UNUSED(nValueReferences);
    QC_UNUSED(counters);
    QC_UNUSED(resolutions);
    return qc_unsupported(instance, "fmi3GetShiftFraction");
}

FMI3_Export fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                              size_t nValueReferences, const fmi3Float64 intervals[]) {
    QC_UNUSED(valueReferences);
    QC_UNUSED(nValueReferences);
    QC_UNUSED(intervals);
    return qc_unsupported(instance, "fmi3SetIntervalDecimal");
}

FMI3_Export fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                               size_t nValueReferences, const fmi3UInt64 counters[],
                                               const fmi3UInt64 resolutions[]) {
    QC_UNUSED(valueReferences);
    QC_UNUSED(nValueReferences);
    QC_UNUSED(counters);
    QC_UNUSED(resolutions);
    return qc_unsupported(instance, "fmi3SetIntervalFraction");
}

FMI3_Export fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                           size_t nValueReferences, const fmi3Float64 shifts[]) {
    QC_UNUSED(valueReferences);
    QC_UNUSED(nValueReferences);
    QC_UNUSED(shifts);
    return qc_unsupported(instance, "fmi3SetShiftDecimal");
}

FMI3_Export fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                            size_t nValueReferences, const fmi3UInt64 counters[],
                                            const fmi3UInt64 resolutions[]) {
    QC_UNUSED(valueReferences);
    QC_UNUSED(nValueReferences);
    QC_UNUSED(counters);
    QC_UNUSED(resolutions);
    return qc_unsupported(instance, "fmi3SetShiftFraction");
}

FMI3_Export fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    return qc_unsupported(instance, "fmi3EvaluateDiscreteStates");
}

FMI3_Export fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                                fmi3Boolean *terminateSimulation,
                                                fmi3Boolean *nominalsOfContinuousStatesChanged,
                                                fmi3Boolean *valuesOfContinuousStatesChanged,
                                                fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    QC_UNUSED(discreteStatesNeedUpdate);
    QC_UNUSED(terminateSimulation);
    QC_UNUSED(nominalsOfContinuousStatesChanged);
    QC_UNUSED(valuesOfContinuousStatesChanged);
    QC_UNUSED(nextEventTimeDefined);
    QC_UNUSED(nextEventTime);
    return qc_unsupported(instance, "fmi3UpdateDiscreteStates");
}

FMI3_Export fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    return qc_unsupported(instance, "fmi3EnterContinuousTimeMode");
}

FMI3_Export fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                                   fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    QC_UNUSED(noSetFMUStatePriorToCurrentPoint);
    QC_UNUSED(enterEventMode);
    QC_UNUSED(terminateSimulation);
    return qc_unsupported(instance, "fmi3CompletedIntegratorStep");
}

FMI3_Export fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    QC_UNUSED(time);
    return qc_unsupported(instance, "fmi3SetTime");
}

FMI3_Export fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                               size_t nContinuousStates) {
    QC_UNUSED(continuousStates);
    QC_UNUSED(nContinuousStates);
    return qc_unsupported(instance, "fmi3SetContinuousStates");
}

FMI3_Export fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                                         size_t nContinuousStates) {
    QC_UNUSED(derivatives);
    QC_UNUSED(nContinuousStates);
    return qc_unsupported(instance, "fmi3GetContinuousStateDerivatives");
}

FMI3_Export fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[],
                                              size_t nEventIndicators) {
    QC_UNUSED(eventIndicators);
    QC_UNUSED(nEventIndicators);
    return qc_unsupported(instance, "fmi3GetEventIndicators");
}

FMI3_Export fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                               size_t nContinuousStates) {
    QC_UNUSED(continuousStates);
    QC_UNUSED(nContinuousStates);
    return qc_unsupported(instance, "fmi3GetContinuousStates");
}

FMI3_Export fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                                         size_t nContinuousStates) {
    QC_UNUSED(nominals);
    QC_UNUSED(nContinuousStates);
    return qc_unsupported(instance, "fmi3GetNominalsOfContinuousStates");
}

FMI3_Export fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    QC_UNUSED(nEventIndicators);
    return qc_unsupported(instance, "fmi3GetNumberOfEventIndicators");
}

FMI3_Export fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    QC_UNUSED(nContinuousStates);
    return qc_unsupported(instance, "fmi3GetNumberOfContinuousStates");
}

FMI3_Export fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                                size_t nValueReferences, const fmi3Int32 orders[],
                                                fmi3Float64 values[], size_t nValues) {
    QC_UNUSED(valueReferences);
    QC_UNUSED(nValueReferences);
    QC_UNUSED(orders);
    QC_UNUSED(values);
    QC_UNUSED(nValues);
    return qc_unsupported(instance, "fmi3GetOutputDerivatives");
}

FMI3_Export fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                                  fmi3Float64 activationTime) {
    QC_UNUSED(clockReference);
    QC_UNUSED(activationTime);
    return qc_unsupported(instance, "fmi3ActivateModelPartition");
}

/* ------------------------------------------------------------------------------------------ */
/* Stepping                                                                                   */

FMI3_Export fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                                  fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                  fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                                  fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    qc_instance *c = (qc_instance *)instance;
    double ratio, t_fmu;
    long long k, j;
    int i;
    fmi3Status status = fmi3OK;
    QC_UNUSED(noSetFMUStatePriorToCurrentPoint);
    if (!qc_allowed(c, "fmi3DoStep", M_STEP)) return fmi3Error;
    if (eventHandlingNeeded == NULL || terminateSimulation == NULL || earlyReturn == NULL ||
        lastSuccessfulTime == NULL) {
        QC_ERROR_LOG(c, "fmi3DoStep: NULL output argument");
        return fmi3Error;
    }
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    ratio = communicationStepSize / QC_H;
    k = (long long)llround(ratio);
    t_fmu = qc_time(c);
    if (!(communicationStepSize > 0.0) || !isfinite(ratio) || k < 1 ||
        fabs((double)k * QC_H - communicationStepSize) > 1e-9 * QC_H * (double)k) {
        QC_ERROR_LOG(c, "fmi3DoStep: communication step size %.15g s is not a whole multiple of the "
                     "internal step %.15g s", communicationStepSize, QC_H);
        status = fmi3Error;
    } else if (fabs(currentCommunicationPoint - t_fmu) > 1e-6 * QC_H) {
        QC_ERROR_LOG(c, "fmi3DoStep: currentCommunicationPoint %.15g s does not match the FMU's time "
                     "%.15g s (after %lld internal steps)", currentCommunicationPoint, t_fmu, c->n);
        status = fmi3Error;
    } else if (c->stop_defined && t_fmu + communicationStepSize > c->stop_time + 1e-6 * QC_H) {
        QC_ERROR_LOG(c, "fmi3DoStep: step to %.15g s goes past the stop time %.15g s",
                     t_fmu + communicationStepSize, c->stop_time);
        status = fmi3Error;
    }
    if (status != fmi3OK) {
        *lastSuccessfulTime = t_fmu;
        return status;
    }
    c->arg[0] = c->r + QC_VR_X;
    c->arg[1] = c->r + QC_VR_U;
    c->arg[2] = c->r + QC_VR_D;
    c->arg[3] = c->r + QC_VR_P;
    c->res[0] = c->x_next;
    for (j = 0; j < k; j++) {
        if (qc_step(c->arg, c->res, c->iw, c->w, 0) != 0) {
            QC_ERROR_LOG(c, "fmi3DoStep: the step function failed at t = %.15g s", qc_time(c));
            c->mode = QC_ERROR;
            *lastSuccessfulTime = qc_time(c);
            return fmi3Error;
        }
        for (i = 0; i < QC_NX; i++) {
            if (!isfinite(c->x_next[i])) {
                QC_ERROR_LOG(c, "fmi3DoStep: state %s = %g is not finite after the step from t = %.15g s",
                             qc_names[QC_VR_X + i], c->x_next[i], qc_time(c));
                c->mode = QC_ERROR;
                *lastSuccessfulTime = qc_time(c);
                return fmi3Error;
            }
        }
        memcpy(c->r + QC_VR_X, c->x_next, sizeof c->x_next);
        c->n += 1;
    }
    *lastSuccessfulTime = qc_time(c);
    QC_TRACE(c, "fmi3DoStep: t = %.15g s, %lld internal step(s)", currentCommunicationPoint, k);
    return fmi3OK;
}
