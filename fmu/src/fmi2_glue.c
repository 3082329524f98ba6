/* fmi2_glue.c: the FMI 2.0 Co-Simulation and Model Exchange interface, written once for every
 * plant. The physics comes from the model file through the model_* functions of fmu_glue.h.
 *
 * Conventions
 * - Every entry point checks the instance, the state it is called in, its pointers and array
 *   sizes and every value reference, and says through the logger what was wrong and what to do.
 * - A refused call changes nothing. Bad inputs (NaN torque, negative payload) refuse the step
 *   and leave the instance usable; a state that leaves the model's domain during a step puts
 *   the instance in the error state (fmi2SetFMUstate or fmi2Reset recover it).
 * - Co-simulation time is start_time + n * h_internal (never accumulated); a communication step
 *   must be an integer multiple of h_internal. Fixed-step RK4 inside; per-stage quantities of
 *   the model (aux) are averaged with the RK4 weights over the communication step.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define FMU_DEFINE_VAR_TABLE
#include "fmu_glue.h"

#define SETTABLE_STATES (ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP_COMPLETE | ST_EVENT | ST_CONTINUOUS)
#define GETTABLE_STATES (ST_INITIALIZATION | ST_STEP_COMPLETE | ST_EVENT | ST_CONTINUOUS | ST_TERMINATED | ST_ERROR)
#define ANY_STATE (ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP_COMPLETE | ST_EVENT | ST_CONTINUOUS | ST_TERMINATED | ST_ERROR)
#define FMUSTATE_MAGIC 0x52344653u /* "R4FS" */

typedef struct {
    unsigned magic;
    SimData s;
} FMUStateCopy;

/* ------------------------------------------------------------------ logging */

static void vlog(const ModelInstance *c, fmi2Status status, const char *category, const char *fmt, va_list ap)
{
    char buf[1024], msg[2048];
    size_t i, j = 0;
    if (!c || !c->logger)
        return;
    vsnprintf(buf, sizeof buf, fmt, ap);
    /* the logger treats the message as a printf format: escape any percent sign (user strings) */
    for (i = 0; buf[i] && j + 2 < sizeof msg; i++) {
        if (buf[i] == '%')
            msg[j++] = '%';
        msg[j++] = buf[i];
    }
    msg[j] = '\0';
    c->logger(c->env, c->name ? c->name : "?", status, category, msg);
}

void fmu_log_error(const ModelInstance *c, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(c, fmi2Error, "logStatusError", fmt, ap);
    va_end(ap);
}

void fmu_log_info(const ModelInstance *c, const char *fmt, ...)
{
    va_list ap;
    if (!c || !c->logging_on)
        return;
    va_start(ap, fmt);
    vlog(c, fmi2OK, "logEvents", fmt, ap);
    va_end(ap);
}

const char *fmu_var_name(unsigned vr)
{
    return vr < N_VR && VAR_INFO[vr].type != VT_NONE ? VAR_INFO[vr].name : "?";
}

static const char *state_name(ModelState s)
{
    switch (s) {
    case ST_INSTANTIATED: return "instantiated";
    case ST_INITIALIZATION: return "initialization mode";
    case ST_STEP_COMPLETE: return "step complete";
    case ST_EVENT: return "event mode";
    case ST_CONTINUOUS: return "continuous-time mode";
    case ST_TERMINATED: return "terminated";
    case ST_ERROR: return "error (after a failed call: fmi2SetFMUstate, fmi2Reset or fmi2FreeInstance)";
    }
    return "unknown";
}

static int bad_state(ModelInstance *c, const char *fn, unsigned allowed)
{
    char list[400];
    unsigned b;
    if (c->s.state & allowed)
        return 0;
    list[0] = '\0';
    for (b = 1; b <= ST_ERROR; b <<= 1)
        if (allowed & b) {
            if (list[0])
                strncat(list, ", ", sizeof list - strlen(list) - 1);
            strncat(list, state_name((ModelState)b), sizeof list - strlen(list) - 1);
        }
    fmu_log_error(c, "%s must not be called in state '%s'; allowed in: %s", fn, state_name(c->s.state), list);
    return 1;
}

#define GET_INSTANCE(fn, allowed)                       \
    ModelInstance *c = (ModelInstance *)comp;           \
    if (!c)                                             \
        return fmi2Error; /* nobody to log to */        \
    if (bad_state(c, fn, (allowed)))                    \
        return fmi2Error

#define CHECK_PTR(fn, p, n)                                                                   \
    do {                                                                                      \
        if ((n) > 0 && !(p)) {                                                                \
            fmu_log_error(c, "%s: argument '%s' is NULL but its length is %lu", fn, #p,       \
                          (unsigned long)(n));                                                \
            return fmi2Error;                                                                 \
        }                                                                                     \
    } while (0)

static int require_type(ModelInstance *c, const char *fn, fmi2Type t)
{
    if (c->type == t)
        return 0;
    fmu_log_error(c, "%s is a %s function but this instance was instantiated for %s", fn,
                  t == fmi2CoSimulation ? "co-simulation" : "model-exchange",
                  c->type == fmi2CoSimulation ? "co-simulation" : "model exchange");
    return 1;
}

/* ------------------------------------------------------------------ helpers */

static void set_defaults(ModelInstance *c)
{
    unsigned vr;
    memset(&c->s, 0, sizeof c->s);
    for (vr = 0; vr < N_VR; vr++) {
        if (!VAR_INFO[vr].has_start)
            continue;
        if (VAR_INFO[vr].type == VT_REAL)
            c->s.d.r[vr] = VAR_INFO[vr].start;
        else if (VAR_INFO[vr].type == VT_INTEGER)
            c->s.d.i[vr] = (int)VAR_INFO[vr].start;
    }
    c->s.state = ST_INSTANTIATED;
    c->s.dirty = 1;
    c->s.params_dirty = 1;
}

static fmi2Status ensure_parameters(ModelInstance *c)
{
    if (!c->s.params_dirty)
        return fmi2OK;
    if (model_validate_parameters(c) != fmi2OK)
        return fmi2Error;
    c->s.params_dirty = 0;
    return fmi2OK;
}

/* before initialization is complete the states are those set by the start parameters */
static void sync_start_states(ModelInstance *c)
{
    if (c->s.state & (ST_INSTANTIATED | ST_INITIALIZATION)) {
        double x[NX];
        model_start_states(c, x);
        model_set_states(c, x);
    }
}

/* recompute outputs from the present states and inputs if they are stale */
static fmi2Status ensure_outputs(ModelInstance *c, const char *fn)
{
    if (!c->s.dirty)
        return fmi2OK;
    if (ensure_parameters(c) != fmi2OK || model_check_inputs(c) != fmi2OK) {
        fmu_log_error(c, "%s: the outputs cannot be computed (see the previous message)", fn);
        return fmi2Error;
    }
    sync_start_states(c);
    if (model_eval(c) != 0) {
        fmu_log_error(c, "%s: the outputs cannot be computed at t = %.17g s (see the previous message)", fn, c->s.time);
        return fmi2Error;
    }
    c->s.dirty = 0;
    return fmi2OK;
}

static int outputs_follow_inputs(const ModelInstance *c)
{
    /* model exchange and initialization: outputs are functions of the present states and inputs;
     * co-simulation after initialization: outputs are those of the last step */
    return c->type == fmi2ModelExchange || (c->s.state & (ST_INSTANTIATED | ST_INITIALIZATION));
}

static int is_computed(VarCausality k)
{
    return k == CAUS_OUTPUT || k == CAUS_LOCAL || k == CAUS_CALCULATED_PARAMETER;
}

static fmi2Status check_vr(ModelInstance *c, const char *fn, fmi2ValueReference vr, VarType t)
{
    if (vr >= N_VR || VAR_INFO[vr].type != t) {
        if (vr < N_VR && VAR_INFO[vr].type != VT_NONE)
            fmu_log_error(c, "%s: value reference %u is %s, which is not of type %s", fn, vr, VAR_INFO[vr].name,
                          t == VT_REAL ? "Real" : "Integer");
        else
            fmu_log_error(c, "%s: unknown value reference %u (see modelDescription.xml for the valid ones)", fn, vr);
        return fmi2Error;
    }
    return fmi2OK;
}

static fmi2Status get_values(ModelInstance *c, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                             VarType t, fmi2Real *rv, fmi2Integer *iv)
{
    size_t k;
    int need_eval = 0, need_params = 0;
    for (k = 0; k < nvr; k++) {
        if (check_vr(c, fn, vr[k], t) != fmi2OK)
            return fmi2Error;
        if (VAR_INFO[vr[k]].causality == CAUS_CALCULATED_PARAMETER)
            need_params = 1;
        else if (is_computed(VAR_INFO[vr[k]].causality))
            need_eval = 1;
    }
    if (need_params && ensure_parameters(c) != fmi2OK)
        return fmi2Error;
    if (need_eval && outputs_follow_inputs(c) && ensure_outputs(c, fn) != fmi2OK)
        return fmi2Error;
    for (k = 0; k < nvr; k++) {
        if (t == VT_REAL)
            rv[k] = c->s.d.r[vr[k]];
        else
            iv[k] = c->s.d.i[vr[k]];
    }
    return fmi2OK;
}

static fmi2Status set_values(ModelInstance *c, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                             VarType t, const fmi2Real *rv, const fmi2Integer *iv)
{
    size_t k;
    /* check all first: a refused call changes nothing */
    for (k = 0; k < nvr; k++) {
        const VarInfo *info;
        if (check_vr(c, fn, vr[k], t) != fmi2OK)
            return fmi2Error;
        info = &VAR_INFO[vr[k]];
        switch (info->causality) {
        case CAUS_INPUT:
            break;
        case CAUS_PARAMETER:
            if (info->variability == VAR_FIXED && !(c->s.state & (ST_INSTANTIATED | ST_INITIALIZATION))) {
                fmu_log_error(c, "%s: %s is a fixed parameter: set it before fmi2ExitInitializationMode "
                                 "(or call fmi2Reset first)", fn, info->name);
                return fmi2Error;
            }
            if (c->s.state == ST_CONTINUOUS) {
                fmu_log_error(c, "%s: parameter %s can only be set in event mode or before initialization, "
                                 "not in continuous-time mode", fn, info->name);
                return fmi2Error;
            }
            break;
        default:
            fmu_log_error(c, "%s: %s is %s and cannot be set", fn, info->name,
                          info->causality == CAUS_OUTPUT ? "an output"
                          : info->causality == CAUS_CALCULATED_PARAMETER ? "a calculated parameter"
                                                                          : "a local variable");
            return fmi2Error;
        }
    }
    for (k = 0; k < nvr; k++) {
        if (t == VT_REAL)
            c->s.d.r[vr[k]] = rv[k];
        else
            c->s.d.i[vr[k]] = iv[k];
        if (VAR_INFO[vr[k]].causality == CAUS_PARAMETER)
            c->s.params_dirty = 1;
    }
    if (nvr > 0 && outputs_follow_inputs(c))
        c->s.dirty = 1;
    return fmi2OK;
}

/* ------------------------------------------------------------------ common functions */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    size_t k;
    GET_INSTANCE("fmi2SetDebugLogging", ANY_STATE);
    CHECK_PTR("fmi2SetDebugLogging", categories, nCategories);
    for (k = 0; k < nCategories; k++) {
        const char *s = categories[k];
        if (!s || (strcmp(s, "logStatusError") && strcmp(s, "logStatusWarning") && strcmp(s, "logEvents"))) {
            fmu_log_error(c, "fmi2SetDebugLogging: unknown log category '%s' (known: logStatusError, "
                             "logStatusWarning, logEvents)", s ? s : "(null)");
            return fmi2Error;
        }
    }
    c->logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    ModelInstance tmp, *c;
    size_t n;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions)
        return NULL;
    memset(&tmp, 0, sizeof tmp);
    tmp.logger = functions->logger;
    tmp.env = functions->componentEnvironment;
    tmp.name = (char *)(instanceName ? instanceName : "?");
    if (!instanceName || !instanceName[0]) {
        fmu_log_error(&tmp, "fmi2Instantiate: instanceName must be a non-empty string");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation && fmuType != fmi2ModelExchange) {
        fmu_log_error(&tmp, "fmi2Instantiate: fmuType must be fmi2ModelExchange (0) or fmi2CoSimulation (1)");
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        fmu_log_error(&tmp, "fmi2Instantiate: GUID '%s' does not match this binary's '%s': the binary and "
                            "modelDescription.xml come from different builds; rebuild the FMU",
                      fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
        return NULL;
    }
    c = functions->allocateMemory ? (ModelInstance *)functions->allocateMemory(1, sizeof *c)
                                  : (ModelInstance *)calloc(1, sizeof *c);
    if (!c) {
        fmu_log_error(&tmp, "fmi2Instantiate: out of memory");
        return NULL;
    }
    memset(c, 0, sizeof *c);
    c->logger = functions->logger;
    c->env = functions->componentEnvironment;
    c->allocate = functions->allocateMemory;
    c->free_memory = functions->freeMemory;
    c->type = fmuType;
    c->logging_on = loggingOn ? 1 : 0;
    n = strlen(instanceName) + 1;
    c->name = c->allocate ? (char *)c->allocate(n, 1) : (char *)calloc(n, 1);
    if (!c->name) {
        if (c->free_memory) c->free_memory(c); else free(c);
        fmu_log_error(&tmp, "fmi2Instantiate: out of memory");
        return NULL;
    }
    memcpy(c->name, instanceName, n);
    set_defaults(c);
    fmu_log_info(c, "fmi2Instantiate: %s instance of %s", fmuType == fmi2CoSimulation ? "co-simulation"
                                                                                      : "model-exchange", MODEL_NAME);
    return c;
}

void fmi2FreeInstance(fmi2Component comp)
{
    ModelInstance *c = (ModelInstance *)comp;
    fmi2CallbackFreeMemory fr;
    if (!c)
        return;
    fr = c->free_memory;
    if (fr) { fr(c->name); fr(c); }
    else { free(c->name); free(c); }
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    GET_INSTANCE("fmi2SetupExperiment", ST_INSTANTIATED);
    (void)toleranceDefined;
    (void)tolerance; /* fixed-step RK4: no tolerance */
    if (!isfinite(startTime) || (stopTimeDefined && !(stopTime >= startTime))) {
        fmu_log_error(c, "fmi2SetupExperiment: need a finite startTime and stopTime >= startTime "
                         "(got %g, %g)", startTime, stopTime);
        return fmi2Error;
    }
    c->s.start_time = startTime;
    c->s.time = startTime;
    c->s.stop_time = stopTime;
    c->s.stop_time_defined = stopTimeDefined ? 1 : 0;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp)
{
    GET_INSTANCE("fmi2EnterInitializationMode", ST_INSTANTIATED);
    c->s.state = ST_INITIALIZATION;
    c->s.dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp)
{
    double x[NX];
    GET_INSTANCE("fmi2ExitInitializationMode", ST_INITIALIZATION);
    c->s.params_dirty = 1;
    if (ensure_parameters(c) != fmi2OK) {
        fmu_log_error(c, "fmi2ExitInitializationMode: initialization failed: fix the parameter named above");
        return fmi2Error;
    }
    if (model_check_inputs(c) != fmi2OK) {
        fmu_log_error(c, "fmi2ExitInitializationMode: initialization failed: fix the input named above");
        return fmi2Error;
    }
    model_start_states(c, x);
    model_set_states(c, x);
    if (model_eval(c) != 0) {
        fmu_log_error(c, "fmi2ExitInitializationMode: initialization failed at the start state (see the "
                         "previous message): choose x_start inside the reachable workspace");
        return fmi2Error;
    }
    c->s.dirty = 0;
    c->s.time = c->s.start_time;
    c->s.n_steps = 0;
    c->s.state = c->type == fmi2CoSimulation ? ST_STEP_COMPLETE : ST_EVENT;
    fmu_log_info(c, "fmi2ExitInitializationMode: initialized at t = %g s", c->s.time);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component comp)
{
    GET_INSTANCE("fmi2Terminate", ST_STEP_COMPLETE | ST_EVENT | ST_CONTINUOUS | ST_ERROR | ST_TERMINATED);
    c->s.state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component comp)
{
    GET_INSTANCE("fmi2Reset", ANY_STATE);
    set_defaults(c);
    return fmi2OK;
}

/* ------------------------------------------------------------------ get / set */

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    GET_INSTANCE("fmi2GetReal", GETTABLE_STATES);
    CHECK_PTR("fmi2GetReal", vr, nvr);
    CHECK_PTR("fmi2GetReal", value, nvr);
    return get_values(c, "fmi2GetReal", vr, nvr, VT_REAL, value, NULL);
}

fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    GET_INSTANCE("fmi2GetInteger", GETTABLE_STATES);
    CHECK_PTR("fmi2GetInteger", vr, nvr);
    CHECK_PTR("fmi2GetInteger", value, nvr);
    return get_values(c, "fmi2GetInteger", vr, nvr, VT_INTEGER, NULL, value);
}

fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    GET_INSTANCE("fmi2GetBoolean", GETTABLE_STATES);
    CHECK_PTR("fmi2GetBoolean", vr, nvr);
    CHECK_PTR("fmi2GetBoolean", value, nvr);
    if (nvr > 0) {
        fmu_log_error(c, "fmi2GetBoolean: unknown value reference %u: %s has no Boolean variables", vr[0], MODEL_NAME);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    GET_INSTANCE("fmi2GetString", GETTABLE_STATES);
    CHECK_PTR("fmi2GetString", vr, nvr);
    CHECK_PTR("fmi2GetString", value, nvr);
    if (nvr > 0) {
        fmu_log_error(c, "fmi2GetString: unknown value reference %u: %s has no String variables", vr[0], MODEL_NAME);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    GET_INSTANCE("fmi2SetReal", SETTABLE_STATES);
    CHECK_PTR("fmi2SetReal", vr, nvr);
    CHECK_PTR("fmi2SetReal", value, nvr);
    return set_values(c, "fmi2SetReal", vr, nvr, VT_REAL, value, NULL);
}

fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    GET_INSTANCE("fmi2SetInteger", SETTABLE_STATES);
    CHECK_PTR("fmi2SetInteger", vr, nvr);
    CHECK_PTR("fmi2SetInteger", value, nvr);
    return set_values(c, "fmi2SetInteger", vr, nvr, VT_INTEGER, NULL, value);
}

fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    GET_INSTANCE("fmi2SetBoolean", SETTABLE_STATES);
    CHECK_PTR("fmi2SetBoolean", vr, nvr);
    CHECK_PTR("fmi2SetBoolean", value, nvr);
    if (nvr > 0) {
        fmu_log_error(c, "fmi2SetBoolean: unknown value reference %u: %s has no Boolean variables", vr[0], MODEL_NAME);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    GET_INSTANCE("fmi2SetString", SETTABLE_STATES);
    CHECK_PTR("fmi2SetString", vr, nvr);
    CHECK_PTR("fmi2SetString", value, nvr);
    if (nvr > 0) {
        fmu_log_error(c, "fmi2SetString: unknown value reference %u: %s has no String variables", vr[0], MODEL_NAME);
        return fmi2Error;
    }
    return fmi2OK;
}

/* ------------------------------------------------------------------ FMU states */

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    FMUStateCopy *st;
    GET_INSTANCE("fmi2GetFMUstate", ANY_STATE & ~ST_ERROR);
    if (!FMUstate) {
        fmu_log_error(c, "fmi2GetFMUstate: argument 'FMUstate' is NULL");
        return fmi2Error;
    }
    st = (FMUStateCopy *)*FMUstate;
    if (st && st->magic != FMUSTATE_MAGIC) {
        fmu_log_error(c, "fmi2GetFMUstate: *FMUstate is neither NULL nor a state made by this FMU");
        return fmi2Error;
    }
    if (!st) {
        st = c->allocate ? (FMUStateCopy *)c->allocate(1, sizeof *st) : (FMUStateCopy *)calloc(1, sizeof *st);
        if (!st) {
            fmu_log_error(c, "fmi2GetFMUstate: out of memory");
            return fmi2Error;
        }
        st->magic = FMUSTATE_MAGIC;
    }
    st->s = c->s;
    *FMUstate = st;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate)
{
    const FMUStateCopy *st = (const FMUStateCopy *)FMUstate;
    GET_INSTANCE("fmi2SetFMUstate", ANY_STATE);
    if (!st || st->magic != FMUSTATE_MAGIC) {
        fmu_log_error(c, "fmi2SetFMUstate: FMUstate is NULL or not a state made by fmi2GetFMUstate of this FMU");
        return fmi2Error;
    }
    c->s = st->s;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    FMUStateCopy *st;
    GET_INSTANCE("fmi2FreeFMUstate", ANY_STATE);
    if (!FMUstate || !*FMUstate)
        return fmi2OK;
    st = (FMUStateCopy *)*FMUstate;
    if (st->magic != FMUSTATE_MAGIC) {
        fmu_log_error(c, "fmi2FreeFMUstate: not a state made by fmi2GetFMUstate of this FMU");
        return fmi2Error;
    }
    st->magic = 0;
    if (c->free_memory) c->free_memory(st); else free(st);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t *size)
{
    GET_INSTANCE("fmi2SerializedFMUstateSize", ANY_STATE);
    (void)FMUstate;
    (void)size;
    fmu_log_error(c, "fmi2SerializedFMUstateSize: not supported (canSerializeFMUstate=false); use fmi2GetFMUstate");
    return fmi2Error;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    GET_INSTANCE("fmi2SerializeFMUstate", ANY_STATE);
    (void)FMUstate;
    (void)serializedState;
    (void)size;
    fmu_log_error(c, "fmi2SerializeFMUstate: not supported (canSerializeFMUstate=false); use fmi2GetFMUstate");
    return fmi2Error;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    GET_INSTANCE("fmi2DeSerializeFMUstate", ANY_STATE);
    (void)serializedState;
    (void)size;
    (void)FMUstate;
    fmu_log_error(c, "fmi2DeSerializeFMUstate: not supported (canSerializeFMUstate=false)");
    return fmi2Error;
}

/* ------------------------------------------------------------------ directional derivatives */

/* central finite differences of the continuous-time model (outputs and state derivatives as
 * functions of states and inputs at the present point), along the direction dvKnown */
fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    static const char *fn = "fmi2GetDirectionalDerivative";
    ModelInstance plus, minus;
    double zmax = 1.0, dmax = 0.0, delta;
    size_t k;
    GET_INSTANCE(fn, ST_INITIALIZATION | ST_STEP_COMPLETE | ST_EVENT | ST_CONTINUOUS | ST_TERMINATED);
    CHECK_PTR(fn, vUnknown_ref, nUnknown);
    CHECK_PTR(fn, dvUnknown, nUnknown);
    CHECK_PTR(fn, vKnown_ref, nKnown);
    CHECK_PTR(fn, dvKnown, nKnown);
    for (k = 0; k < nUnknown; k++) {
        if (check_vr(c, fn, vUnknown_ref[k], VT_REAL) != fmi2OK)
            return fmi2Error;
        if (!is_computed(VAR_INFO[vUnknown_ref[k]].causality)) {
            fmu_log_error(c, "%s: unknown %s must be an output or a state derivative", fn, VAR_INFO[vUnknown_ref[k]].name);
            return fmi2Error;
        }
    }
    for (k = 0; k < nKnown; k++) {
        if (check_vr(c, fn, vKnown_ref[k], VT_REAL) != fmi2OK)
            return fmi2Error;
        if (VAR_INFO[vKnown_ref[k]].causality != CAUS_INPUT && !VAR_INFO[vKnown_ref[k]].is_state) {
            fmu_log_error(c, "%s: known %s must be an input or a continuous state", fn, VAR_INFO[vKnown_ref[k]].name);
            return fmi2Error;
        }
        if (!isfinite(dvKnown[k])) {
            fmu_log_error(c, "%s: dvKnown[%lu] = %g is not finite", fn, (unsigned long)k, dvKnown[k]);
            return fmi2Error;
        }
        if (fabs(c->s.d.r[vKnown_ref[k]]) > zmax)
            zmax = fabs(c->s.d.r[vKnown_ref[k]]);
        if (fabs(dvKnown[k]) > dmax)
            dmax = fabs(dvKnown[k]);
    }
    if (ensure_parameters(c) != fmi2OK || model_check_inputs(c) != fmi2OK) {
        fmu_log_error(c, "%s: cannot evaluate the model (see the previous message)", fn);
        return fmi2Error;
    }
    if (dmax == 0.0) {
        for (k = 0; k < nUnknown; k++)
            dvUnknown[k] = 0.0;
        return fmi2OK;
    }
    sync_start_states(c);
    delta = 1e-6 * zmax / dmax;
    plus = *c;
    minus = *c;
    for (k = 0; k < nKnown; k++) {
        plus.s.d.r[vKnown_ref[k]] += delta * dvKnown[k];
        minus.s.d.r[vKnown_ref[k]] -= delta * dvKnown[k];
    }
    if (model_eval(&plus) != 0 || model_eval(&minus) != 0) {
        fmu_log_error(c, "%s: the model cannot be evaluated near the present point (see the previous message)", fn);
        return fmi2Error;
    }
    for (k = 0; k < nUnknown; k++)
        dvUnknown[k] = (plus.s.d.r[vUnknown_ref[k]] - minus.s.d.r[vUnknown_ref[k]]) / (2.0 * delta);
    return fmi2OK;
}

/* ------------------------------------------------------------------ co-simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    GET_INSTANCE("fmi2SetRealInputDerivatives", ANY_STATE);
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0)
        return fmi2OK;
    fmu_log_error(c, "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs=false): inputs are held over a step");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    GET_INSTANCE("fmi2GetRealOutputDerivatives", ANY_STATE);
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0)
        return fmi2OK;
    fmu_log_error(c, "fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder=0)");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    static const char *fn = "fmi2DoStep";
    double x[NX], xs[NX], k1[NX], k2[NX], k3[NX], k4[NX];
    double a1[NAUX], a2[NAUX], a3[NAUX], a4[NAUX], aux_sum[NAUX];
    double hi, h, t_end;
    unsigned flags = 0;
    long long n_sub, n;
    int j;
    GET_INSTANCE(fn, ST_STEP_COMPLETE);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (require_type(c, fn, fmi2CoSimulation))
        return fmi2Error;
    if (ensure_parameters(c) != fmi2OK) {
        fmu_log_error(c, "%s: step refused: fix the parameter named above", fn);
        return fmi2Error;
    }
    hi = model_internal_step(c);
    h = communicationStepSize;
    if (!(h > 0.0) || !isfinite(h)) {
        fmu_log_error(c, "%s: communicationStepSize = %g s must be positive and finite", fn, h);
        return fmi2Error;
    }
    n_sub = llround(h / hi);
    if (n_sub < 1 || fabs((double)n_sub * hi - h) > 1e-9 * h) {
        fmu_log_error(c, "%s: communicationStepSize = %.17g s is not an integer multiple of h_internal = %.17g s: "
                         "use a multiple of h_internal (e.g. %.17g s) or set h_internal before initialization",
                      fn, h, hi, n_sub < 1 ? hi : (double)n_sub * hi);
        return fmi2Error;
    }
    if (!(fabs(currentCommunicationPoint - c->s.time) <= 0.5 * hi)) {
        fmu_log_error(c, "%s: currentCommunicationPoint = %.17g s does not match the FMU's time %.17g s: "
                         "steps must follow each other (no gaps, no repeats; use fmi2SetFMUstate to go back)",
                      fn, currentCommunicationPoint, c->s.time);
        return fmi2Error;
    }
    t_end = c->s.start_time + (double)(c->s.n_steps + (uint64_t)n_sub) * hi;
    if (c->s.stop_time_defined && t_end > c->s.stop_time + 0.5 * hi) {
        fmu_log_error(c, "%s: the step would end at t = %.17g s, after stopTime = %.17g s of fmi2SetupExperiment",
                      fn, t_end, c->s.stop_time);
        return fmi2Error;
    }
    if (model_check_inputs(c) != fmi2OK) {
        fmu_log_error(c, "%s: step from t = %.17g s refused; the FMU state is unchanged: set a valid input and "
                         "call fmi2DoStep again", fn, c->s.time);
        return fmi2Error;
    }

    model_get_states(c, x);
    for (j = 0; j < NAUX; j++)
        aux_sum[j] = 0.0;
    for (n = 0; n < n_sub; n++) {
        if (model_rhs(c, x, k1, a1, &flags)) goto fail;
        for (j = 0; j < NX; j++) xs[j] = x[j] + 0.5 * hi * k1[j];
        if (model_rhs(c, xs, k2, a2, &flags)) goto fail;
        for (j = 0; j < NX; j++) xs[j] = x[j] + 0.5 * hi * k2[j];
        if (model_rhs(c, xs, k3, a3, &flags)) goto fail;
        for (j = 0; j < NX; j++) xs[j] = x[j] + hi * k3[j];
        if (model_rhs(c, xs, k4, a4, &flags)) goto fail;
        for (j = 0; j < NX; j++) {
            x[j] += hi / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
            if (!isfinite(x[j])) {
                fmu_log_error(c, "%s: the state became non-finite (state %d = %g)", fn, j + 1, x[j]);
                goto fail;
            }
        }
        for (j = 0; j < NAUX; j++)
            aux_sum[j] += (a1[j] + 2.0 * a2[j] + 2.0 * a3[j] + a4[j]) / 6.0;
    }
    for (j = 0; j < NAUX; j++)
        aux_sum[j] /= (double)n_sub;
    if (model_step_outputs(c, x, aux_sum, flags))
        goto fail;
    model_set_states(c, x);
    c->s.n_steps += (uint64_t)n_sub;
    c->s.time = c->s.start_time + (double)c->s.n_steps * hi;
    return fmi2OK;

fail:
    fmu_log_error(c, "%s: the step from t = %.17g s failed (see the previous message); the FMU keeps its state at "
                     "that time and is now in the error state: restore a state with fmi2SetFMUstate or call fmi2Reset",
                  fn, c->s.time);
    c->s.state = ST_ERROR;
    return fmi2Error;
}

fmi2Status fmi2CancelStep(fmi2Component comp)
{
    GET_INSTANCE("fmi2CancelStep", ANY_STATE);
    fmu_log_error(c, "fmi2CancelStep: not supported: fmi2DoStep never returns fmi2Pending");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status *value)
{
    GET_INSTANCE("fmi2GetStatus", ANY_STATE);
    (void)s;
    (void)value;
    fmu_log_error(c, "fmi2GetStatus: no asynchronous steps, no status to report");
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *value)
{
    GET_INSTANCE("fmi2GetRealStatus", ANY_STATE);
    if (s == fmi2LastSuccessfulTime && value) {
        *value = c->s.time;
        return fmi2OK;
    }
    fmu_log_error(c, "fmi2GetRealStatus: only fmi2LastSuccessfulTime (with a non-NULL value) is available");
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer *value)
{
    GET_INSTANCE("fmi2GetIntegerStatus", ANY_STATE);
    (void)s;
    (void)value;
    fmu_log_error(c, "fmi2GetIntegerStatus: no integer status is available");
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean *value)
{
    GET_INSTANCE("fmi2GetBooleanStatus", ANY_STATE);
    if (s == fmi2Terminated && value) {
        *value = fmi2False;
        return fmi2OK;
    }
    fmu_log_error(c, "fmi2GetBooleanStatus: only fmi2Terminated (with a non-NULL value) is available");
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String *value)
{
    GET_INSTANCE("fmi2GetStringStatus", ANY_STATE);
    (void)s;
    (void)value;
    fmu_log_error(c, "fmi2GetStringStatus: no string status is available");
    return fmi2Discard;
}

/* ------------------------------------------------------------------ model exchange */

fmi2Status fmi2EnterEventMode(fmi2Component comp)
{
    GET_INSTANCE("fmi2EnterEventMode", ST_EVENT | ST_CONTINUOUS);
    if (require_type(c, "fmi2EnterEventMode", fmi2ModelExchange))
        return fmi2Error;
    c->s.state = ST_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component comp, fmi2EventInfo *eventInfo)
{
    GET_INSTANCE("fmi2NewDiscreteStates", ST_EVENT);
    if (require_type(c, "fmi2NewDiscreteStates", fmi2ModelExchange))
        return fmi2Error;
    if (!eventInfo) {
        fmu_log_error(c, "fmi2NewDiscreteStates: argument 'eventInfo' is NULL");
        return fmi2Error;
    }
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component comp)
{
    GET_INSTANCE("fmi2EnterContinuousTimeMode", ST_EVENT);
    if (require_type(c, "fmi2EnterContinuousTimeMode", fmi2ModelExchange))
        return fmi2Error;
    c->s.state = ST_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component comp, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    GET_INSTANCE("fmi2CompletedIntegratorStep", ST_CONTINUOUS);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!enterEventMode || !terminateSimulation) {
        fmu_log_error(c, "fmi2CompletedIntegratorStep: arguments 'enterEventMode' and 'terminateSimulation' must not be NULL");
        return fmi2Error;
    }
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component comp, fmi2Real time)
{
    GET_INSTANCE("fmi2SetTime", ST_INSTANTIATED | ST_INITIALIZATION | ST_EVENT | ST_CONTINUOUS);
    if (require_type(c, "fmi2SetTime", fmi2ModelExchange))
        return fmi2Error;
    if (!isfinite(time)) {
        fmu_log_error(c, "fmi2SetTime: time = %g is not finite", time);
        return fmi2Error;
    }
    c->s.time = time;
    return fmi2OK;
}

static fmi2Status check_nx(ModelInstance *c, const char *fn, const void *p, size_t nx)
{
    if (nx != NX) {
        fmu_log_error(c, "%s: nx = %lu but %s has %d continuous states", fn, (unsigned long)nx, MODEL_NAME, NX);
        return fmi2Error;
    }
    if (!p) {
        fmu_log_error(c, "%s: the state array is NULL", fn);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component comp, const fmi2Real x[], size_t nx)
{
    GET_INSTANCE("fmi2SetContinuousStates", ST_CONTINUOUS);
    if (require_type(c, "fmi2SetContinuousStates", fmi2ModelExchange) ||
        check_nx(c, "fmi2SetContinuousStates", x, nx) != fmi2OK)
        return fmi2Error;
    model_set_states(c, x);
    c->s.dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx)
{
    GET_INSTANCE("fmi2GetContinuousStates", GETTABLE_STATES);
    if (check_nx(c, "fmi2GetContinuousStates", x, nx) != fmi2OK)
        return fmi2Error;
    sync_start_states(c);
    model_get_states(c, x);
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component comp, fmi2Real x_nominal[], size_t nx)
{
    GET_INSTANCE("fmi2GetNominalsOfContinuousStates", ANY_STATE);
    if (check_nx(c, "fmi2GetNominalsOfContinuousStates", x_nominal, nx) != fmi2OK)
        return fmi2Error;
    model_nominals(c, x_nominal);
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component comp, fmi2Real derivatives[], size_t nx)
{
    static const char *fn = "fmi2GetDerivatives";
    double x[NX], aux[NAUX];
    unsigned flags = 0;
    GET_INSTANCE(fn, GETTABLE_STATES);
    if (check_nx(c, fn, derivatives, nx) != fmi2OK)
        return fmi2Error;
    if (ensure_parameters(c) != fmi2OK || model_check_inputs(c) != fmi2OK) {
        fmu_log_error(c, "%s: refused at t = %.17g s (see the previous message)", fn, c->s.time);
        return fmi2Error;
    }
    sync_start_states(c);
    model_get_states(c, x);
    if (model_rhs(c, x, derivatives, aux, &flags)) {
        fmu_log_error(c, "%s: the model cannot be evaluated at t = %.17g s (see the previous message)", fn, c->s.time);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component comp, fmi2Real eventIndicators[], size_t ni)
{
    GET_INSTANCE("fmi2GetEventIndicators", GETTABLE_STATES);
    (void)eventIndicators;
    if (ni != 0) {
        fmu_log_error(c, "fmi2GetEventIndicators: ni = %lu but %s has no event indicators", (unsigned long)ni, MODEL_NAME);
        return fmi2Error;
    }
    return fmi2OK;
}
