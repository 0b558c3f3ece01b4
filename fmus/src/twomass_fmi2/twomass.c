/*
 * twomass: a one-axis two-mass stage as an FMI 2.0 FMU (Model Exchange and Co-Simulation).
 *
 * Written by hand against the FMI 2.0 headers that fmpy ships (fmpy/c-code), so that casapeak's
 * FMU import is tested on a model that casadi did not export.
 *
 * Physics (free-free: the motor mass m1 is driven by the force F, the load m2 sits on a
 * spring k / damper c and takes the disturbance force d_F):
 *   m1 a1 = F   - k (x1 - x2) - c (v1 - v2)
 *   m2 a2 = d_F + k (x1 - x2) + c (v1 - v2)
 * States (x1, v1, x2, v2); outputs x_motor = x1, x_load = x2, acc_load = a2 (which depends
 * directly on d_F, so D is not zero). Hand-derived matrices: see fmus/twomass.py.
 *
 * Co-Simulation: fmi2DoStep integrates with the classical 4th-order Runge-Kutta method, inputs
 * held constant over the communication step (zero-order hold), internal step
 * h = H / ceil(H / TWOMASS_MAX_STEP_S) with TWOMASS_MAX_STEP_S = 1e-5 s (omega h < 0.003 at the
 * 46 Hz mode; the global RK4 error, about (omega h)^4 omega T / 120, is ~1e-11 relative over 0.1 s).
 *
 * No directional derivatives (providesDirectionalDerivative="false"): fmi2GetDirectionalDerivative
 * returns fmi2Error. No event indicators, no FMU state get/set.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef MODEL_GUID
#error "compile with -DMODEL_GUID=\"{...}\" (fmus/build.py does)"
#endif

#define TWOMASS_MAX_STEP_S 1e-5

/* value references, as in modelDescription.xml */
enum {
    VR_M1 = 0, VR_M2, VR_K, VR_C,      /* parameters */
    VR_F, VR_DF,                       /* inputs */
    VR_X_MOTOR, VR_X_LOAD, VR_ACC_LOAD, /* outputs */
    VR_X1, VR_V1, VR_X2, VR_V2,        /* states */
    VR_A1, VR_A2,                      /* derivatives of v1, v2 */
    N_VR
};
#define N_STATES 4

typedef enum { MODE_INSTANTIATED, MODE_INIT, MODE_EVENT, MODE_CONT, MODE_STEP, MODE_TERMINATED } Mode;

typedef struct {
    double r[N_VR];          /* every variable, indexed by value reference */
    double time;
    int is_cs;
    Mode mode;
    char *instance_name;
    fmi2CallbackFunctions cb;
    int logging;
} Model;

static void logmsg(Model *m, fmi2Status status, const char *category, const char *fmt, ...) {
    char buf[512];
    va_list ap;
    if (!m->cb.logger) return;
    if (status == fmi2OK && !m->logging) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    m->cb.logger(m->cb.componentEnvironment, m->instance_name, status, category, "%s", buf);
}

static void set_defaults(Model *m) {
    memset(m->r, 0, sizeof(m->r));
    m->r[VR_M1] = 2.0;     /* kg   motor mass */
    m->r[VR_M2] = 3.0;     /* kg   load mass */
    m->r[VR_K] = 1.0e5;    /* N/m  coupling stiffness */
    m->r[VR_C] = 20.0;     /* N.s/m coupling damping */
    m->time = 0.0;
}

/* state derivative of s = (x1, v1, x2, v2) for inputs F, dF */
static void rhs(const Model *m, const double s[N_STATES], double F, double dF, double ds[N_STATES]) {
    double k = m->r[VR_K], c = m->r[VR_C];
    double spring = k * (s[0] - s[2]) + c * (s[1] - s[3]);
    ds[0] = s[1];
    ds[1] = (F - spring) / m->r[VR_M1];
    ds[2] = s[3];
    ds[3] = (dF + spring) / m->r[VR_M2];
}

/* recompute everything that depends on states, inputs and parameters */
static void update(Model *m) {
    double s[N_STATES] = {m->r[VR_X1], m->r[VR_V1], m->r[VR_X2], m->r[VR_V2]};
    double ds[N_STATES];
    rhs(m, s, m->r[VR_F], m->r[VR_DF], ds);
    m->r[VR_A1] = ds[1];
    m->r[VR_A2] = ds[3];
    m->r[VR_X_MOTOR] = s[0];
    m->r[VR_X_LOAD] = s[2];
    m->r[VR_ACC_LOAD] = ds[3];
}

static int params_ok(Model *m) {
    if (!(m->r[VR_M1] > 0) || !(m->r[VR_M2] > 0) || !(m->r[VR_K] >= 0) || !(m->r[VR_C] >= 0)) {
        logmsg(m, fmi2Error, "logStatusError",
               "parameters must be m1 > 0, m2 > 0, k >= 0, c >= 0; got m1=%g m2=%g k=%g c=%g",
               m->r[VR_M1], m->r[VR_M2], m->r[VR_K], m->r[VR_C]);
        return 0;
    }
    return 1;
}

/* ---------------------------------------------------------------- common functions */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories; (void)categories;
    if (!c) return fmi2Error;
    ((Model *)c)->logging = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Model *m;
    (void)fmuResourceLocation; (void)visible;
    if (!functions) return NULL;
    m = (Model *)calloc(1, sizeof(Model));
    if (!m) return NULL;
    m->cb = *functions;
    m->logging = loggingOn;
    m->instance_name = (char *)calloc(strlen(instanceName ? instanceName : "") + 1, 1);
    if (!m->instance_name) { free(m); return NULL; }
    strcpy(m->instance_name, instanceName ? instanceName : "");
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        logmsg(m, fmi2Error, "logStatusError", "wrong GUID %s, expected %s", fmuGUID ? fmuGUID : "(null)",
               MODEL_GUID);
        free(m->instance_name);
        free(m);
        return NULL;
    }
    m->is_cs = (fmuType == fmi2CoSimulation);
    m->mode = MODE_INSTANTIATED;
    set_defaults(m);
    update(m);
    return m;
}

void fmi2FreeInstance(fmi2Component c) {
    Model *m = (Model *)c;
    if (!m) return;
    free(m->instance_name);
    free(m);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (!c) return fmi2Error;
    ((Model *)c)->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    if (!c) return fmi2Error;
    ((Model *)c)->mode = MODE_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Model *m = (Model *)c;
    if (!m) return fmi2Error;
    if (!params_ok(m)) return fmi2Error;
    update(m);
    m->mode = m->is_cs ? MODE_STEP : MODE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    if (!c) return fmi2Error;
    ((Model *)c)->mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    Model *m = (Model *)c;
    if (!m) return fmi2Error;
    set_defaults(m);
    update(m);
    m->mode = MODE_INSTANTIATED;
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Model *m = (Model *)c;
    size_t i;
    if (!m) return fmi2Error;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    update(m);
    for (i = 0; i < nvr; i++) {
        if (vr[i] >= N_VR) {
            logmsg(m, fmi2Error, "logStatusError", "fmi2GetReal: unknown value reference %u (valid 0..%d)",
                   (unsigned)vr[i], N_VR - 1);
            return fmi2Error;
        }
        value[i] = m->r[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    Model *m = (Model *)c;
    size_t i;
    if (!m) return fmi2Error;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        fmi2ValueReference r = vr[i];
        int settable = (r == VR_F || r == VR_DF) ||
                       ((r <= VR_C || (r >= VR_X1 && r <= VR_V2)) &&
                        (m->mode == MODE_INSTANTIATED || m->mode == MODE_INIT));
        if (r >= N_VR || !settable) {
            logmsg(m, fmi2Error, "logStatusError",
                   "fmi2SetReal: value reference %u cannot be set now (inputs always; parameters and state "
                   "start values before fmi2ExitInitializationMode)", (unsigned)r);
            return fmi2Error;
        }
        m->r[r] = value[i];
    }
    return fmi2OK;
}

static fmi2Status no_vars(fmi2Component c, size_t nvr, const char *what) {
    if (!c) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    logmsg((Model *)c, fmi2Error, "logStatusError", "%s: this model has no such variables", what);
    return fmi2Error;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    (void)vr; (void)value; return no_vars(c, nvr, "fmi2GetInteger");
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    (void)vr; (void)value; return no_vars(c, nvr, "fmi2GetBoolean");
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)vr; (void)value; return no_vars(c, nvr, "fmi2GetString");
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    (void)vr; (void)value; return no_vars(c, nvr, "fmi2SetInteger");
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    (void)vr; (void)value; return no_vars(c, nvr, "fmi2SetBoolean");
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)vr; (void)value; return no_vars(c, nvr, "fmi2SetString");
}

/* FMU state and directional derivatives are not provided (canGetAndSetFMUstate="false",
 * providesDirectionalDerivative="false" in the XML). */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    (void)c; (void)s; (void)n; return fmi2Error;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)c; (void)s; (void)b; (void)n; return fmi2Error;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) {
    (void)c; (void)b; (void)n; (void)s; return fmi2Error;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    if (c) logmsg((Model *)c, fmi2Error, "logStatusError",
                  "fmi2GetDirectionalDerivative is not provided by this FMU (providesDirectionalDerivative=false)");
    return fmi2Error;
}

/* ---------------------------------------------------------------- Model Exchange */
fmi2Status fmi2EnterEventMode(fmi2Component c) {
    if (!c) return fmi2Error;
    ((Model *)c)->mode = MODE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    if (!c || !info) return fmi2Error;
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    if (!c) return fmi2Error;
    ((Model *)c)->mode = MODE_CONT;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!c) return fmi2Error;
    if (enterEventMode) *enterEventMode = fmi2False;
    if (terminateSimulation) *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    if (!c) return fmi2Error;
    ((Model *)c)->time = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    Model *m = (Model *)c;
    if (!m || nx != N_STATES || !x) return fmi2Error;
    m->r[VR_X1] = x[0]; m->r[VR_V1] = x[1]; m->r[VR_X2] = x[2]; m->r[VR_V2] = x[3];
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    Model *m = (Model *)c;
    if (!m || nx != N_STATES || !derivatives) return fmi2Error;
    update(m);
    derivatives[0] = m->r[VR_V1];
    derivatives[1] = m->r[VR_A1];
    derivatives[2] = m->r[VR_V2];
    derivatives[3] = m->r[VR_A2];
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    (void)eventIndicators;
    if (!c || ni != 0) return fmi2Error;
    return fmi2OK;  /* no event indicators: nothing to do, and that is not an error */
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    Model *m = (Model *)c;
    if (!m || nx != N_STATES || !x) return fmi2Error;
    x[0] = m->r[VR_X1]; x[1] = m->r[VR_V1]; x[2] = m->r[VR_X2]; x[3] = m->r[VR_V2];
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    size_t i;
    if (!c || nx != N_STATES || !x_nominal) return fmi2Error;
    for (i = 0; i < nx; i++) x_nominal[i] = 1.0;
    return fmi2OK;
}

/* ---------------------------------------------------------------- Co-Simulation */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)order; (void)value;
    return no_vars(c, nvr, "fmi2SetRealInputDerivatives (canInterpolateInputs=false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)order; (void)value;
    return no_vars(c, nvr, "fmi2GetRealOutputDerivatives (maxOutputDerivativeOrder=0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentCommunicationPoint) {
    Model *m = (Model *)c;
    double s[N_STATES], k1[N_STATES], k2[N_STATES], k3[N_STATES], k4[N_STATES], tmp[N_STATES];
    double F, dF, h;
    long n, step;
    int i;
    (void)noSetFMUStatePriorToCurrentCommunicationPoint;
    if (!m) return fmi2Error;
    if (!m->is_cs) return fmi2Error;
    if (!(communicationStepSize > 0)) {
        logmsg(m, fmi2Error, "logStatusError", "fmi2DoStep: communicationStepSize must be > 0, got %g",
               communicationStepSize);
        return fmi2Error;
    }
    F = m->r[VR_F];
    dF = m->r[VR_DF];
    n = (long)ceil(communicationStepSize / TWOMASS_MAX_STEP_S - 1e-9);
    if (n < 1) n = 1;
    h = communicationStepSize / (double)n;
    s[0] = m->r[VR_X1]; s[1] = m->r[VR_V1]; s[2] = m->r[VR_X2]; s[3] = m->r[VR_V2];
    for (step = 0; step < n; step++) {
        rhs(m, s, F, dF, k1);
        for (i = 0; i < N_STATES; i++) tmp[i] = s[i] + 0.5 * h * k1[i];
        rhs(m, tmp, F, dF, k2);
        for (i = 0; i < N_STATES; i++) tmp[i] = s[i] + 0.5 * h * k2[i];
        rhs(m, tmp, F, dF, k3);
        for (i = 0; i < N_STATES; i++) tmp[i] = s[i] + h * k3[i];
        rhs(m, tmp, F, dF, k4);
        for (i = 0; i < N_STATES; i++) s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    for (i = 0; i < N_STATES; i++) {
        if (!isfinite(s[i])) {
            logmsg(m, fmi2Error, "logStatusError", "fmi2DoStep: state %d is not finite", i);
            return fmi2Error;
        }
    }
    m->r[VR_X1] = s[0]; m->r[VR_V1] = s[1]; m->r[VR_X2] = s[2]; m->r[VR_V2] = s[3];
    m->time = currentCommunicationPoint + communicationStepSize;
    update(m);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)c; (void)s; (void)value; return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    Model *m = (Model *)c;
    if (!m || !value) return fmi2Error;
    if (s == fmi2LastSuccessfulTime) { *value = m->time; return fmi2OK; }
    return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)c; (void)s; (void)value; return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)c; (void)s; (void)value; return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)c; (void)s; (void)value; return fmi2Discard;
}
