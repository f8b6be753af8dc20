/*
 * FMI 2.0 co-simulation wrapper for a quadcascade plant step function.
 *
 * Written for quadcascade by hand; the model itself is the CasADi-generated function
 * `qc_step(x, u, d, p) -> x_next` (qc_step.c), which advances the state by one fixed
 * internal step QC_H (RK4 sub-steps and the quaternion renormalisation included).
 * Everything model-specific (sizes, names, start values, value references) comes from the
 * generated header qc_config.h, so this file is the same for every FMU that is built.
 * This file is the FMI 2.0 API surface; what FMI 2.0 and 3.0 share (the instance, the value
 * references, logging, the checks and the stepping) is in qc_core.h.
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

#include <stddef.h>
#include <string.h>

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
/* The version-independent core (qc_core.h) for FMI 2.0                                        */

#define QC_FMI "fmi2"
#define QC_EXPORT FMI2_Export
typedef fmi2Status qc_status;
#define QC_STATUS_OK fmi2OK
#define QC_STATUS_ERROR fmi2Error

typedef struct {
    fmi2CallbackLogger logger;
    fmi2CallbackAllocateMemory allocate;
    fmi2CallbackFreeMemory release;
    fmi2ComponentEnvironment env;
} qc_callbacks;

#include "qc_core.h"

/* The FMI 2 logger takes a format string: the message is passed with '%' escaped. */
static void qc_emit(const qc_callbacks *cb, const char *name, qc_status status, const char *category,
                    const char *msg) {
    char esc[2 * QC_MSG];
    size_t i, j = 0;
    for (i = 0; msg[i] != '\0' && j + 2 < sizeof esc; i++) {
        if (msg[i] == '%') esc[j++] = '%';
        esc[j++] = msg[i];
    }
    esc[j] = '\0';
    cb->logger(cb->env, name != NULL ? name : QC_MODEL_IDENTIFIER, status, category, esc);
}

static void *qc_calloc(const qc_callbacks *cb, size_t nobj, size_t size) { return cb->allocate(nobj, size); }

static void qc_release(const qc_callbacks *cb, void *p) { cb->release(p); }

/* ------------------------------------------------------------------------------------------ */
/* Inquire version numbers and set debug logging                                             */

FMI2_Export const char *fmi2GetTypesPlatform(void) { return "default"; }

FMI2_Export const char *fmi2GetVersion(void) { return "2.0"; }

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                                           const fmi2String categories[]) {
    return qc_set_debug_logging((qc_instance *)comp, "fmi2SetDebugLogging", loggingOn, nCategories, categories);
}

/* ------------------------------------------------------------------------------------------ */
/* Creation and destruction                                                                   */

FMI2_Export fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                          fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                          fmi2Boolean loggingOn) {
    qc_callbacks cb;
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL) return NULL;
    cb.logger = functions->logger;
    cb.allocate = functions->allocateMemory;
    cb.release = functions->freeMemory;
    cb.env = functions->componentEnvironment;
    if (cb.allocate == NULL || cb.release == NULL) {
        qc_log_env(&cb, "fmi2Instantiate: allocateMemory and freeMemory callbacks are required");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        qc_log_env(&cb, "fmi2Instantiate: %s supports co-simulation only (fmi2CoSimulation)", QC_MODEL_IDENTIFIER);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, QC_GUID) != 0) {
        qc_log_env(&cb, "fmi2Instantiate: GUID %s does not match the binary's %s",
                   fmuGUID != NULL ? fmuGUID : "(null)", QC_GUID);
        return NULL;
    }
    return (fmi2Component)qc_new(&cb, "fmi2Instantiate", instanceName, loggingOn);
}

FMI2_Export void fmi2FreeInstance(fmi2Component comp) { qc_free((qc_instance *)comp, "fmi2FreeInstance"); }

/* ------------------------------------------------------------------------------------------ */
/* Initialisation, termination, reset                                                         */

FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined,
                                           fmi2Real tolerance, fmi2Real startTime,
                                           fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    return qc_setup((qc_instance *)comp, "fmi2SetupExperiment", startTime, stopTimeDefined, stopTime,
                    QC_INSTANTIATED);
}

FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    qc_instance *c = (qc_instance *)comp;
    if (!qc_allowed(c, "fmi2EnterInitializationMode", M_INST)) return fmi2Error;
    c->mode = QC_INIT;
    QC_TRACE(c, "fmi2EnterInitializationMode");
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    return qc_exit_initialization((qc_instance *)comp, "fmi2ExitInitializationMode");
}

FMI2_Export fmi2Status fmi2Terminate(fmi2Component comp) { return qc_terminate((qc_instance *)comp, "fmi2Terminate"); }

FMI2_Export fmi2Status fmi2Reset(fmi2Component comp) { return qc_reset((qc_instance *)comp, "fmi2Reset"); }

/* ------------------------------------------------------------------------------------------ */
/* Getting and setting values                                                                 */

FMI2_Export fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                   fmi2Real value[]) {
    qc_instance *c = (qc_instance *)comp;
    size_t i;
    if (!qc_allowed(c, "fmi2GetReal", M_INIT | M_STEP | M_TERM | M_ERR)) return fmi2Error;
    if (nvr > 0 && (vr == NULL || value == NULL)) return fmi2Error;
    if (qc_begin_get(c) != fmi2OK) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (qc_get_real(c, "fmi2GetReal", vr[i], &value[i]) != fmi2OK) return fmi2Error;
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
        if (qc_set_real(c, "fmi2SetReal", vr[i], value[i]) != fmi2OK) return fmi2Error;
    }
    return fmi2OK;
}

/* The FMU has Real variables only. */
#define QC_NO_GET(T)                                                                                   \
    QC_NO_VARIABLES(fmi2Get##T, #T, (fmi2Component instance, const fmi2ValueReference vr[], size_t nvr, \
                                     fmi2##T value[]), nvr, vr, value)
#define QC_NO_SET(T)                                                                                   \
    QC_NO_VARIABLES(fmi2Set##T, #T, (fmi2Component instance, const fmi2ValueReference vr[], size_t nvr, \
                                     const fmi2##T value[]), nvr, vr, value)

QC_NO_GET(Integer)
QC_NO_GET(Boolean)
QC_NO_GET(String)
QC_NO_SET(Integer)
QC_NO_SET(Boolean)
QC_NO_SET(String)

/* ------------------------------------------------------------------------------------------ */
/* Unsupported optional features (canGetAndSetFMUstate, directional derivatives, ...)         */

QC_UNSUPPORTED(fmi2GetFMUstate, (fmi2Component instance, fmi2FMUstate *FMUstate), FMUstate)
QC_UNSUPPORTED(fmi2SetFMUstate, (fmi2Component instance, fmi2FMUstate FMUstate), FMUstate)
QC_UNSUPPORTED(fmi2FreeFMUstate, (fmi2Component instance, fmi2FMUstate *FMUstate), FMUstate)
QC_UNSUPPORTED(fmi2SerializedFMUstateSize, (fmi2Component instance, fmi2FMUstate FMUstate, size_t *size),
               FMUstate, size)
QC_UNSUPPORTED(fmi2SerializeFMUstate, (fmi2Component instance, fmi2FMUstate FMUstate,
                                       fmi2Byte serializedState[], size_t size),
               FMUstate, serializedState, size)
QC_UNSUPPORTED(fmi2DeSerializeFMUstate, (fmi2Component instance, const fmi2Byte serializedState[], size_t size,
                                         fmi2FMUstate *FMUstate),
               serializedState, size, FMUstate)
QC_UNSUPPORTED(fmi2GetDirectionalDerivative, (fmi2Component instance, const fmi2ValueReference vUnknown_ref[],
                                              size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                              size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[]),
               vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown)
QC_UNSUPPORTED(fmi2SetRealInputDerivatives, (fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                                             const fmi2Integer order[], const fmi2Real value[]),
               vr, nvr, order, value)
QC_UNSUPPORTED(fmi2GetRealOutputDerivatives, (fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                                              const fmi2Integer order[], fmi2Real value[]),
               vr, nvr, order, value)
QC_UNSUPPORTED(fmi2CancelStep, (fmi2Component instance), instance)

/* ------------------------------------------------------------------------------------------ */
/* Stepping                                                                                   */

FMI2_Export fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint,
                                  fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    qc_instance *c = (qc_instance *)comp;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!qc_allowed(c, "fmi2DoStep", M_STEP)) return fmi2Error;
    return qc_do_step(c, "fmi2DoStep", currentCommunicationPoint, communicationStepSize);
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
        *value = qc_time(c);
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
