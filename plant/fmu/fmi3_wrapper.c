/*
 * FMI 3.0 co-simulation wrapper for a quadcascade plant step function.
 *
 * Written for quadcascade by hand; the model itself is the CasADi-generated function
 * `qc_step(x, u, d, p) -> x_next` (qc_step.c), which advances the state by one fixed
 * internal step QC_H (RK4 sub-steps and the quaternion renormalisation included).
 * Everything model-specific (sizes, names, start values) comes from the generated header
 * qc_config.h, so this file is the same for every FMU that is built. It is the FMI 3.0
 * counterpart of fmi2_wrapper.c and behaves the same way: this file is the FMI 3.0 API surface;
 * what FMI 2.0 and 3.0 share (the instance, the value references, logging, the checks and the
 * stepping) is in qc_core.h.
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

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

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
/* The version-independent core (qc_core.h) for FMI 3.0                                        */

#define QC_FMI "fmi3"
#define QC_EXPORT FMI3_Export
typedef fmi3Status qc_status;
#define QC_STATUS_OK fmi3OK
#define QC_STATUS_ERROR fmi3Error

typedef struct {
    fmi3LogMessageCallback logger;
    fmi3InstanceEnvironment env;
} qc_callbacks;

#include "qc_core.h"

#define QC_VR_TIME (QC_NV)
#define QC_UNUSED(x) ((void)(x))

/* FMI 3 passes the message as plain text (not a format string) and without the instance name. */
static void qc_emit(const qc_callbacks *cb, const char *name, qc_status status, const char *category,
                    const char *msg) {
    QC_UNUSED(name);
    cb->logger(cb->env, status, category, msg);
}

static void *qc_calloc(const qc_callbacks *cb, size_t nobj, size_t size) {
    QC_UNUSED(cb);
    return calloc(nobj, size);
}

static void qc_release(const qc_callbacks *cb, void *p) {
    QC_UNUSED(cb);
    free(p);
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
    return qc_set_debug_logging((qc_instance *)instance, "fmi3SetDebugLogging", loggingOn, nCategories,
                                categories);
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
    qc_callbacks cb;
    QC_UNUSED(resourcePath);
    QC_UNUSED(visible);
    QC_UNUSED(earlyReturnAllowed); /* this FMU never returns early */
    QC_UNUSED(requiredIntermediateVariables);
    QC_UNUSED(intermediateUpdate);
    cb.logger = logMessage;
    cb.env = instanceEnvironment;
    if (instantiationToken == NULL || strcmp(instantiationToken, QC_GUID) != 0) {
        qc_log_env(&cb, "fmi3InstantiateCoSimulation: instantiation token %s does not match the binary's %s",
                   instantiationToken != NULL ? instantiationToken : "(null)", QC_GUID);
        return NULL;
    }
    if (eventModeUsed) {
        qc_log_env(&cb, "fmi3InstantiateCoSimulation: %s has no event mode (hasEventMode=\"false\"); "
                   "instantiate with eventModeUsed = false", QC_MODEL_IDENTIFIER);
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        qc_log_env(&cb, "fmi3InstantiateCoSimulation: %s provides no intermediate updates, so no intermediate "
                   "variables can be required", QC_MODEL_IDENTIFIER);
        return NULL;
    }
    return (fmi3Instance)qc_new(&cb, "fmi3InstantiateCoSimulation", instanceName, loggingOn);
}

/* The other interface types: only an error message (there is no instance to log with). */
static fmi3Instance qc_not_cosimulation(const char *fname, fmi3InstanceEnvironment instanceEnvironment,
                                        fmi3LogMessageCallback logMessage) {
    qc_callbacks cb;
    cb.logger = logMessage;
    cb.env = instanceEnvironment;
    qc_log_env(&cb, "%s: %s supports co-simulation only", fname, QC_MODEL_IDENTIFIER);
    return NULL;
}

FMI3_Export fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                                      fmi3String resourcePath, fmi3Boolean visible,
                                                      fmi3Boolean loggingOn,
                                                      fmi3InstanceEnvironment instanceEnvironment,
                                                      fmi3LogMessageCallback logMessage) {
    qc_unused(0, instanceName, instantiationToken, resourcePath, visible, loggingOn);
    return qc_not_cosimulation("fmi3InstantiateModelExchange", instanceEnvironment, logMessage);
}

FMI3_Export fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                                           fmi3String resourcePath, fmi3Boolean visible,
                                                           fmi3Boolean loggingOn,
                                                           fmi3InstanceEnvironment instanceEnvironment,
                                                           fmi3LogMessageCallback logMessage,
                                                           fmi3ClockUpdateCallback clockUpdate,
                                                           fmi3LockPreemptionCallback lockPreemption,
                                                           fmi3UnlockPreemptionCallback unlockPreemption) {
    qc_unused(0, instanceName, instantiationToken, resourcePath, visible, loggingOn, clockUpdate, lockPreemption,
              unlockPreemption);
    return qc_not_cosimulation("fmi3InstantiateScheduledExecution", instanceEnvironment, logMessage);
}

FMI3_Export void fmi3FreeInstance(fmi3Instance instance) { qc_free((qc_instance *)instance, "fmi3FreeInstance"); }

/* ------------------------------------------------------------------------------------------ */
/* Initialisation, termination, reset                                                         */

FMI3_Export fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                                   fmi3Float64 tolerance, fmi3Float64 startTime,
                                                   fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    QC_UNUSED(toleranceDefined);
    QC_UNUSED(tolerance);
    return qc_setup((qc_instance *)instance, "fmi3EnterInitializationMode", startTime, stopTimeDefined, stopTime,
                    QC_INIT);
}

FMI3_Export fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    /* no event mode: straight to step mode */
    return qc_exit_initialization((qc_instance *)instance, "fmi3ExitInitializationMode");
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
    return qc_terminate((qc_instance *)instance, "fmi3Terminate");
}

FMI3_Export fmi3Status fmi3Reset(fmi3Instance instance) { return qc_reset((qc_instance *)instance, "fmi3Reset"); }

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
    if (qc_begin_get(c) != fmi3OK) return fmi3Error;
    for (i = 0; i < nValueReferences; i++) {
        if (valueReferences[i] == QC_VR_TIME) {
            values[i] = qc_time(c);
        } else if (qc_get_real(c, "fmi3GetFloat64", valueReferences[i], &values[i]) != fmi3OK) {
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
        if (valueReferences[i] == QC_VR_TIME) {
            QC_ERROR_LOG(c, "fmi3SetFloat64: time is the independent variable and cannot be set");
            return fmi3Error;
        }
        if (qc_set_real(c, "fmi3SetFloat64", valueReferences[i], values[i]) != fmi3OK) return fmi3Error;
    }
    return fmi3OK;
}

/* The FMU has Float64 variables only. */
#define QC_NO_GET(T)                                                                                  \
    QC_NO_VARIABLES(fmi3Get##T, #T, (fmi3Instance instance, const fmi3ValueReference valueReferences[], \
                                     size_t nValueReferences, fmi3##T values[], size_t nValues),        \
                    nValueReferences, valueReferences, values, nValues)
#define QC_NO_SET(T)                                                                                  \
    QC_NO_VARIABLES(fmi3Set##T, #T, (fmi3Instance instance, const fmi3ValueReference valueReferences[], \
                                     size_t nValueReferences, const fmi3##T values[], size_t nValues),  \
                    nValueReferences, valueReferences, values, nValues)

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

QC_NO_VARIABLES(fmi3GetBinary, "Binary", (fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                          size_t nValueReferences, size_t valueSizes[], fmi3Binary values[],
                                          size_t nValues),
                nValueReferences, valueReferences, valueSizes, values, nValues)
QC_NO_VARIABLES(fmi3SetBinary, "Binary", (fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                          size_t nValueReferences, const size_t valueSizes[],
                                          const fmi3Binary values[], size_t nValues),
                nValueReferences, valueReferences, valueSizes, values, nValues)
QC_NO_VARIABLES(fmi3GetClock, "Clock", (fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                        size_t nValueReferences, fmi3Clock values[]),
                nValueReferences, valueReferences, values)
QC_NO_VARIABLES(fmi3SetClock, "Clock", (fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                        size_t nValueReferences, const fmi3Clock values[]),
                nValueReferences, valueReferences, values)

/* ------------------------------------------------------------------------------------------ */
/* Unsupported optional features (per-element dependencies, FMU state, derivatives,            */
/* configuration mode, clocks, model exchange, scheduled execution): fmi3Error                */

QC_UNSUPPORTED(fmi3GetNumberOfVariableDependencies,
               (fmi3Instance instance, fmi3ValueReference valueReference, size_t *nDependencies),
               valueReference, nDependencies)
QC_UNSUPPORTED(fmi3GetVariableDependencies,
               (fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[],
                fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
                fmi3DependencyKind dependencyKinds[], size_t nDependencies),
               dependent, elementIndicesOfDependent, independents, elementIndicesOfIndependents, dependencyKinds,
               nDependencies)

QC_UNSUPPORTED(fmi3GetFMUState, (fmi3Instance instance, fmi3FMUState *FMUState), FMUState)
QC_UNSUPPORTED(fmi3SetFMUState, (fmi3Instance instance, fmi3FMUState FMUState), FMUState)
QC_UNSUPPORTED(fmi3FreeFMUState, (fmi3Instance instance, fmi3FMUState *FMUState), FMUState)
QC_UNSUPPORTED(fmi3SerializedFMUStateSize, (fmi3Instance instance, fmi3FMUState FMUState, size_t *size),
               FMUState, size)
QC_UNSUPPORTED(fmi3SerializeFMUState,
               (fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size),
               FMUState, serializedState, size)
QC_UNSUPPORTED(fmi3DeserializeFMUState,
               (fmi3Instance instance, const fmi3Byte serializedState[], size_t size, fmi3FMUState *FMUState),
               serializedState, size, FMUState)

QC_UNSUPPORTED(fmi3GetDirectionalDerivative,
               (fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                fmi3Float64 sensitivity[], size_t nSensitivity),
               unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity, nSensitivity)
QC_UNSUPPORTED(fmi3GetAdjointDerivative,
               (fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                fmi3Float64 sensitivity[], size_t nSensitivity),
               unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity, nSensitivity)

QC_UNSUPPORTED(fmi3EnterConfigurationMode, (fmi3Instance instance), instance)
QC_UNSUPPORTED(fmi3ExitConfigurationMode, (fmi3Instance instance), instance)

QC_UNSUPPORTED(fmi3GetIntervalDecimal,
               (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]),
               valueReferences, nValueReferences, intervals, qualifiers)
QC_UNSUPPORTED(fmi3GetIntervalFraction,
               (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]),
               valueReferences, nValueReferences, counters, resolutions, qualifiers)
QC_UNSUPPORTED(fmi3GetShiftDecimal,
               (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                fmi3Float64 shifts[]),
               valueReferences, nValueReferences, shifts)
QC_UNSUPPORTED(fmi3GetShiftFraction,
               (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                fmi3UInt64 counters[], fmi3UInt64 resolutions[]),
               valueReferences, nValueReferences, counters, resolutions)
QC_UNSUPPORTED(fmi3SetIntervalDecimal,
               (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                const fmi3Float64 intervals[]),
               valueReferences, nValueReferences, intervals)
QC_UNSUPPORTED(fmi3SetIntervalFraction,
               (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]),
               valueReferences, nValueReferences, counters, resolutions)
QC_UNSUPPORTED(fmi3SetShiftDecimal,
               (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                const fmi3Float64 shifts[]),
               valueReferences, nValueReferences, shifts)
QC_UNSUPPORTED(fmi3SetShiftFraction,
               (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]),
               valueReferences, nValueReferences, counters, resolutions)
QC_UNSUPPORTED(fmi3EvaluateDiscreteStates, (fmi3Instance instance), instance)
QC_UNSUPPORTED(fmi3UpdateDiscreteStates,
               (fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate, fmi3Boolean *terminateSimulation,
                fmi3Boolean *nominalsOfContinuousStatesChanged, fmi3Boolean *valuesOfContinuousStatesChanged,
                fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime),
               discreteStatesNeedUpdate, terminateSimulation, nominalsOfContinuousStatesChanged,
               valuesOfContinuousStatesChanged, nextEventTimeDefined, nextEventTime)

QC_UNSUPPORTED(fmi3EnterContinuousTimeMode, (fmi3Instance instance), instance)
QC_UNSUPPORTED(fmi3CompletedIntegratorStep,
               (fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *enterEventMode,
                fmi3Boolean *terminateSimulation),
               noSetFMUStatePriorToCurrentPoint, enterEventMode, terminateSimulation)
QC_UNSUPPORTED(fmi3SetTime, (fmi3Instance instance, fmi3Float64 time), time)
QC_UNSUPPORTED(fmi3SetContinuousStates,
               (fmi3Instance instance, const fmi3Float64 continuousStates[], size_t nContinuousStates),
               continuousStates, nContinuousStates)
QC_UNSUPPORTED(fmi3GetContinuousStateDerivatives,
               (fmi3Instance instance, fmi3Float64 derivatives[], size_t nContinuousStates),
               derivatives, nContinuousStates)
QC_UNSUPPORTED(fmi3GetEventIndicators, (fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators),
               eventIndicators, nEventIndicators)
QC_UNSUPPORTED(fmi3GetContinuousStates,
               (fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates),
               continuousStates, nContinuousStates)
QC_UNSUPPORTED(fmi3GetNominalsOfContinuousStates,
               (fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates),
               nominals, nContinuousStates)
QC_UNSUPPORTED(fmi3GetNumberOfEventIndicators, (fmi3Instance instance, size_t *nEventIndicators), nEventIndicators)
QC_UNSUPPORTED(fmi3GetNumberOfContinuousStates, (fmi3Instance instance, size_t *nContinuousStates),
               nContinuousStates)

QC_UNSUPPORTED(fmi3GetOutputDerivatives,
               (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues),
               valueReferences, nValueReferences, orders, values, nValues)
QC_UNSUPPORTED(fmi3ActivateModelPartition,
               (fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime),
               clockReference, activationTime)

/* ------------------------------------------------------------------------------------------ */
/* Stepping                                                                                   */

FMI3_Export fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                                  fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                  fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                                  fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    qc_instance *c = (qc_instance *)instance;
    fmi3Status status;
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
    status = qc_do_step(c, "fmi3DoStep", currentCommunicationPoint, communicationStepSize);
    *lastSuccessfulTime = qc_time(c);
    return status;
}
