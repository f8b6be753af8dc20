/*
 * The FMI-version-independent core of the quadcascade plant FMU wrappers.
 *
 * Written for quadcascade by hand; included (not compiled on its own) by fmi2_wrapper.c and
 * fmi3_wrapper.c, which keep only the API surface of their FMI version. The core holds the
 * instance (the value array, the modes, the internal step counter), the logging, the checks of
 * the parameters and values, the initial-state normalisation and the stepping of the
 * CasADi-generated `qc_step` on the internal step grid QC_H.
 *
 * Value references index one array of reals, in this order:
 *   [0, NX)                 states            (causality output, initial calculated)
 *   [NX, 2 NX)              initial states    (causality parameter, fixed, "<name>_start")
 *   [2 NX, 2 NX + NU)       control inputs    (motor speeds or wrench)
 *   [.., .. + ND)           disturbance inputs
 *   [.., .. + NP)           physical parameters (tunable): the first QC_NP_POSITIVE > 0, then
 *                           ground_z (the ground plane's z, world NED; any finite value)
 *
 * Before including this file a wrapper defines
 *   QC_FMI                           "fmi2" or "fmi3" (the prefix of the API's function names)
 *   QC_EXPORT                        the export attribute of the API's functions
 *   qc_status, QC_STATUS_OK, QC_STATUS_ERROR   the API's status type, its OK and Error values
 *   qc_callbacks                     a struct of the environment's callbacks with at least the
 *                                    members `logger` (NULL: no logging) and `env`
 * and after including it defines the functions declared under "Provided by the wrapper".
 */

#ifndef QC_CORE_H
#define QC_CORE_H

#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <string.h>

#include "qc_config.h"
#include "qc_step.h"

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
    qc_callbacks cb;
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

/* ------------------------------------------------------------------------------------------ */
/* Provided by the wrapper                                                                    */

/* Pass one formatted message to the environment's logger (cb->logger is not NULL); `name` is the
 * instance name, NULL before there is an instance. */
static void qc_emit(const qc_callbacks *cb, const char *name, qc_status status, const char *category,
                    const char *msg);
/* Zeroed memory for nobj objects of size bytes (NULL if out of memory), and its release. */
static void *qc_calloc(const qc_callbacks *cb, size_t nobj, size_t size);
static void qc_release(const qc_callbacks *cb, void *p);

/* ------------------------------------------------------------------------------------------ */
/* Logging                                                                                    */

/* Log a message. Errors are always reported (if a logger was given); other messages only when
 * debug logging is on. */
static void qc_vlog(const qc_callbacks *cb, const char *name, int log_calls, qc_status status,
                    const char *category, const char *fmt, va_list args) {
    char msg[QC_MSG];
    if (cb->logger == NULL) return;
    if (status < QC_STATUS_ERROR && !log_calls) return;
    vsnprintf(msg, sizeof msg, fmt, args);
    qc_emit(cb, name, status, category, msg);
}

static void qc_log(const qc_instance *c, qc_status status, const char *category, const char *fmt, ...) {
    va_list args;
    if (c == NULL) return;
    va_start(args, fmt);
    qc_vlog(&c->cb, c->name, c->log_calls, status, category, fmt, args);
    va_end(args);
}

/* An error before there is an instance (instantiation). */
static void qc_log_env(const qc_callbacks *cb, const char *fmt, ...) {
    va_list args;
    va_start(args, fmt);
    qc_vlog(cb, NULL, 1, QC_STATUS_ERROR, "logStatusError", fmt, args);
    va_end(args);
}

#define QC_ERROR_LOG(c, ...) qc_log((c), QC_STATUS_ERROR, "logStatusError", __VA_ARGS__)
#define QC_TRACE(c, ...) qc_log((c), QC_STATUS_OK, "logCalls", __VA_ARGS__)

/* Set debug logging: the categories are "logStatusError" (always on) and "logCalls". */
static qc_status qc_set_debug_logging(qc_instance *c, const char *fname, int loggingOn, size_t nCategories,
                                      const char *const categories[]) {
    size_t i;
    if (c == NULL) return QC_STATUS_ERROR;
    if (nCategories == 0) {
        c->log_calls = loggingOn ? 1 : 0;
        return QC_STATUS_OK;
    }
    if (categories == NULL) {
        QC_ERROR_LOG(c, "%s: %u categories announced but none given", fname, (unsigned)nCategories);
        return QC_STATUS_ERROR;
    }
    for (i = 0; i < nCategories; i++) {
        if (categories[i] != NULL && strcmp(categories[i], "logCalls") == 0) {
            c->log_calls = loggingOn ? 1 : 0;
        } else if (categories[i] == NULL || strcmp(categories[i], "logStatusError") != 0) {
            QC_ERROR_LOG(c, "%s: unknown log category '%s' (known: logStatusError, logCalls)", fname,
                         categories[i] != NULL ? categories[i] : "(null)");
            return QC_STATUS_ERROR;
        }
    }
    return QC_STATUS_OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Modes                                                                                      */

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
static qc_status qc_initial_state(qc_instance *c) {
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
        return QC_STATUS_ERROR;
    }
    for (i = 0; i < 4; i++) x[QC_IQ + i] = x[QC_IQ + i] / nrm;
    memcpy(c->r + QC_VR_X, x, sizeof x);
    return QC_STATUS_OK;
}

static qc_status qc_check_parameters(qc_instance *c, const char *fname) {
    int i;
    for (i = 0; i < QC_NP_POSITIVE; i++) {
        double v = c->r[QC_VR_P + i];
        if (!(v > 0.0) || !isfinite(v)) {
            QC_ERROR_LOG(c, "%s: parameter %s = %g must be finite and > 0", fname, qc_names[QC_VR_P + i], v);
            return QC_STATUS_ERROR;
        }
    }
    return QC_STATUS_OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Creation and destruction                                                                   */

/* A new instance in the instantiated mode with the start values (NULL, logged, if out of memory). */
static qc_instance *qc_new(const qc_callbacks *cb, const char *fname, const char *instanceName, int loggingOn) {
    qc_instance *c;
    size_t len;
    c = (qc_instance *)qc_calloc(cb, 1, sizeof(qc_instance));
    if (c == NULL) {
        qc_log_env(cb, "%s: out of memory", fname);
        return NULL;
    }
    memset(c, 0, sizeof *c);
    c->cb = *cb;
    if (instanceName == NULL) instanceName = QC_MODEL_IDENTIFIER;
    len = strlen(instanceName);
    c->name = (char *)qc_calloc(cb, len + 1, 1);
    if (c->name != NULL) memcpy(c->name, instanceName, len + 1);
    c->log_calls = loggingOn ? 1 : 0;
    qc_defaults(c);
    QC_TRACE(c, "%s: %s (%s)", fname, c->name != NULL ? c->name : "", QC_MODEL_IDENTIFIER);
    return c;
}

static void qc_free(qc_instance *c, const char *fname) {
    qc_callbacks cb;
    if (c == NULL) return;
    QC_TRACE(c, "%s", fname);
    cb = c->cb;
    if (c->name != NULL) qc_release(&cb, c->name);
    qc_release(&cb, c);
}

/* ------------------------------------------------------------------------------------------ */
/* Initialisation, termination, reset                                                         */

/* Start and stop time of the experiment (instantiated mode only); then the instance is in `mode`. */
static qc_status qc_setup(qc_instance *c, const char *fname, double startTime, int stopTimeDefined,
                          double stopTime, qc_mode mode) {
    if (!qc_allowed(c, fname, M_INST)) return QC_STATUS_ERROR;
    if (!isfinite(startTime) || (stopTimeDefined && (!isfinite(stopTime) || stopTime < startTime))) {
        QC_ERROR_LOG(c, "%s: invalid start time %g / stop time %g", fname, startTime, stopTime);
        return QC_STATUS_ERROR;
    }
    c->start_time = startTime;
    c->stop_defined = stopTimeDefined ? 1 : 0;
    c->stop_time = stopTime;
    c->mode = mode;
    QC_TRACE(c, "%s: start %g s", fname, startTime);
    return QC_STATUS_OK;
}

/* Leave initialisation mode for step mode (there is no event mode). */
static qc_status qc_exit_initialization(qc_instance *c, const char *fname) {
    if (!qc_allowed(c, fname, M_INIT)) return QC_STATUS_ERROR;
    if (qc_check_parameters(c, fname) != QC_STATUS_OK || qc_initial_state(c) != QC_STATUS_OK) {
        c->mode = QC_ERROR;
        return QC_STATUS_ERROR;
    }
    c->n = 0;
    c->mode = QC_STEP;
    QC_TRACE(c, "%s", fname);
    return QC_STATUS_OK;
}

static qc_status qc_terminate(qc_instance *c, const char *fname) {
    if (!qc_allowed(c, fname, M_STEP)) return QC_STATUS_ERROR;
    c->mode = QC_TERMINATED;
    QC_TRACE(c, "%s", fname);
    return QC_STATUS_OK;
}

static qc_status qc_reset(qc_instance *c, const char *fname) {
    if (!qc_allowed(c, fname, M_INST | M_INIT | M_STEP | M_TERM | M_ERR)) return QC_STATUS_ERROR;
    qc_defaults(c);
    QC_TRACE(c, "%s", fname);
    return QC_STATUS_OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Getting and setting values                                                                 */

/* Before getting values: in initialisation mode the outputs are the normalised *_start values. */
static qc_status qc_begin_get(qc_instance *c) {
    if (c->mode == QC_INIT) return qc_initial_state(c);
    return QC_STATUS_OK;
}

/* The real with value reference k. */
static qc_status qc_get_real(const qc_instance *c, const char *fname, unsigned long k, double *value) {
    if (k >= QC_NV) {
        QC_ERROR_LOG(c, "%s: unknown value reference %lu", fname, k);
        return QC_STATUS_ERROR;
    }
    *value = c->r[k];
    return QC_STATUS_OK;
}

/* Set the real with value reference k (not an output, a *_start value only before step mode,
 * finite, a parameter > 0). */
static qc_status qc_set_real(qc_instance *c, const char *fname, unsigned long k, double v) {
    if (k >= QC_NV) {
        QC_ERROR_LOG(c, "%s: unknown value reference %lu", fname, k);
        return QC_STATUS_ERROR;
    }
    if (k < QC_VR_X0) {
        QC_ERROR_LOG(c, "%s: %s is an output and cannot be set (set %s_start instead)", fname, qc_names[k],
                     qc_names[k]);
        return QC_STATUS_ERROR;
    }
    if (k < QC_VR_U && c->mode == QC_STEP) {
        QC_ERROR_LOG(c, "%s: %s is a fixed parameter; it can only be set before initialisation (use " QC_FMI
                     "Reset)", fname, qc_names[k]);
        return QC_STATUS_ERROR;
    }
    if (!isfinite(v)) {
        QC_ERROR_LOG(c, "%s: %s = %g is not finite", fname, qc_names[k], v);
        return QC_STATUS_ERROR;
    }
    if (k >= QC_VR_P && k < QC_VR_P + QC_NP_POSITIVE && !(v > 0.0)) {
        QC_ERROR_LOG(c, "%s: parameter %s = %g must be > 0", fname, qc_names[k], v);
        return QC_STATUS_ERROR;
    }
    c->r[k] = v;
    return QC_STATUS_OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Stepping                                                                                   */

/* Advance from currentCommunicationPoint by communicationStepSize, a whole multiple of the
 * internal step QC_H, calling qc_step once per internal step (step mode only; the caller checks).
 * A failed or non-finite step puts the instance in the error mode. */
static qc_status qc_do_step(qc_instance *c, const char *fname, double currentCommunicationPoint,
                            double communicationStepSize) {
    double ratio, t_fmu;
    long long k, j;
    int i;
    ratio = communicationStepSize / QC_H;
    k = (long long)llround(ratio);
    if (!(communicationStepSize > 0.0) || !isfinite(ratio) || k < 1 ||
        fabs((double)k * QC_H - communicationStepSize) > 1e-9 * QC_H * (double)k) {
        QC_ERROR_LOG(c, "%s: communication step size %.15g s is not a whole multiple of the "
                     "internal step %.15g s", fname, communicationStepSize, QC_H);
        return QC_STATUS_ERROR;
    }
    t_fmu = qc_time(c);
    if (fabs(currentCommunicationPoint - t_fmu) > 1e-6 * QC_H) {
        QC_ERROR_LOG(c, "%s: currentCommunicationPoint %.15g s does not match the FMU's time "
                     "%.15g s (after %lld internal steps)", fname, currentCommunicationPoint, t_fmu, c->n);
        return QC_STATUS_ERROR;
    }
    if (c->stop_defined && t_fmu + communicationStepSize > c->stop_time + 1e-6 * QC_H) {
        QC_ERROR_LOG(c, "%s: step to %.15g s goes past the stop time %.15g s", fname,
                     t_fmu + communicationStepSize, c->stop_time);
        return QC_STATUS_ERROR;
    }
    c->arg[0] = c->r + QC_VR_X;
    c->arg[1] = c->r + QC_VR_U;
    c->arg[2] = c->r + QC_VR_D;
    c->arg[3] = c->r + QC_VR_P;
    c->res[0] = c->x_next;
    for (j = 0; j < k; j++) {
        if (qc_step(c->arg, c->res, c->iw, c->w, 0) != 0) {
            QC_ERROR_LOG(c, "%s: the step function failed at t = %.15g s", fname, qc_time(c));
            c->mode = QC_ERROR;
            return QC_STATUS_ERROR;
        }
        for (i = 0; i < QC_NX; i++) {
            if (!isfinite(c->x_next[i])) {
                QC_ERROR_LOG(c, "%s: state %s = %g is not finite after the step from t = %.15g s", fname,
                             qc_names[QC_VR_X + i], c->x_next[i], qc_time(c));
                c->mode = QC_ERROR;
                return QC_STATUS_ERROR;
            }
        }
        memcpy(c->r + QC_VR_X, c->x_next, sizeof c->x_next);
        c->n += 1;
    }
    QC_TRACE(c, "%s: t = %.15g s, %lld internal step(s)", fname, currentCommunicationPoint, k);
    return QC_STATUS_OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Unsupported parts of the API                                                               */

/* Mark parameters as used (the stubs below ignore them). */
static void qc_unused(int dummy, ...) { (void)dummy; }

/* Getting or setting a type of variable the FMU does not have is an error (unless no value
 * references are given). */
static qc_status qc_no_variables(void *instance, const char *fname, const char *type, size_t nvr) {
    if (nvr == 0) return QC_STATUS_OK;
    QC_ERROR_LOG((qc_instance *)instance, "%s: this FMU has no %s variables", fname, type);
    return QC_STATUS_ERROR;
}

static qc_status qc_unsupported(void *instance, const char *fname) {
    QC_ERROR_LOG((qc_instance *)instance, "%s: not supported by %s", fname, QC_MODEL_IDENTIFIER);
    return QC_STATUS_ERROR;
}

/* Define the exported API function `fname` with the parameter list `params` (in parentheses; its
 * first parameter named `instance`) that logs "<fname>: not supported by <model>" and returns the
 * error status. The remaining arguments name the other parameters (just `instance` if none). */
#define QC_UNSUPPORTED(fname, params, ...)                                                       \
    QC_EXPORT qc_status fname params {                                                           \
        qc_unused(0, __VA_ARGS__);                                                               \
        return qc_unsupported(instance, #fname);                                                 \
    }

/* Likewise a getter or setter of the variable type `type` (a string), which the FMU has none
 * of: an error unless the number of value references `nvr` (a parameter name) is 0. */
#define QC_NO_VARIABLES(fname, type, params, nvr, ...)                                           \
    QC_EXPORT qc_status fname params {                                                           \
        qc_unused(0, __VA_ARGS__);                                                               \
        return qc_no_variables(instance, #fname, type, nvr);                                     \
    }

#endif /* QC_CORE_H */
