/*
 * fmi2_calls.c: every FMI call on an instance, checked by the shim before pythonfmu sees it.
 *
 * Why: pythonfmu 0.7.0 must never see a call that could make Python raise. After an exception
 * its handle_py_exception() has released the instance's Python objects without forgetting them,
 * and the next exception (or fmi2FreeInstance) crashes the process. The Python slave never
 * raises for values and steps; what it cannot check - a state-machine violation, a value
 * reference that does not exist (pythonfmu wraps vr >= 2^31 to a negative list index, which
 * Python takes from the end of the list), a variable type this FMU does not have, a pointer
 * that is not an FMU state of the instance, a serialized state of another FMU - the shim answers
 * itself. The Modelica Reference FMUs (src/fmi2Functions.c) are the model.
 *
 * The error policy:
 *  - A call refused for a bad argument, a bad value or because the state table below does not
 *    allow it returns fmi2Error, logs (status fmi2Error, category logStatusError) the function,
 *    the offending argument or value and the rule, and changes nothing: the instance stays in
 *    its state and a master may go on (a documented leniency: the standard makes fmi2Error
 *    final for the instance until fmi2Reset). Time, step and value-range checks are the Python
 *    slave's, with the same policy (it logs fmi2Error, the shim returns it).
 *  - fmi2Fatal when pythonfmu returns fmi2Fatal or the slave logs fmi2Fatal: the instance is
 *    Fatal for good, every later call but fmi2FreeInstance returns fmi2Fatal and says why, and
 *    no call on it reaches pythonfmu again (fmi2FreeInstance included, see there).
 *
 * The FMI 2.0 co-simulation state table (the Reference FMUs' MASK_fmi2* restricted to the states
 * a synchronous co-simulation FMU enters; transitions only when the call succeeds):
 *   fmi2SetDebugLogging                          any state
 *   fmi2SetupExperiment                          Instantiated
 *   fmi2EnterInitializationMode                  Instantiated -> InitializationMode
 *   fmi2ExitInitializationMode                   InitializationMode -> StepComplete
 *                                                (fmi2Error: stays, the master may fix and retry)
 *   fmi2DoStep                                   StepComplete
 *   fmi2Terminate                                StepComplete -> Terminated
 *   fmi2Reset                                    any state -> Instantiated
 *   fmi2GetReal/Integer/Boolean/String,
 *   fmi2GetDirectionalDerivative                 InitializationMode, StepComplete, Terminated
 *   fmi2SetReal/Integer/Boolean/String,
 *   fmi2SetRealInputDerivatives                  Instantiated, InitializationMode, StepComplete
 *   fmi2GetRealOutputDerivatives, fmi2Get*Status StepComplete, Terminated
 *   fmi2CancelStep                               StepInProgress (never entered)
 *   fmi2Get/Set/FreeFMUstate, (De)Serialize*     any state; fmi2SetFMUstate -> the state's mode
 *   fmi2FreeInstance                             any state, Fatal included
 * "Any state" is Instantiated, InitializationMode, StepComplete or Terminated; in Fatal every
 * call but fmi2FreeInstance returns fmi2Fatal. Broken (fmi2_shim.c: fmi2Instantiate found no
 * usable Python, or the slave could not be imported) is an instance that never reached
 * pythonfmu: every call but fmi2FreeInstance returns fmi2Error and logs the reason again.
 *
 * Serialized FMU state: one ASCII line "suspension-fmu-state 1 <GUID> <mode>\n", then
 * pythonfmu's bytes (the Python slave's JSON). The header makes a state of another FMU or
 * format fail with a message instead of reaching Python, and carries the state-machine state.
 */
#define _GNU_SOURCE
#include "shim.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define ANY_MODE (MODE_INSTANTIATED | MODE_INITIALIZATION | MODE_STEP_COMPLETE | MODE_TERMINATED)
#define MASK_GET (MODE_INITIALIZATION | MODE_STEP_COMPLETE | MODE_TERMINATED)
#define MASK_SET (MODE_INSTANTIATED | MODE_INITIALIZATION | MODE_STEP_COMPLETE)
#define MASK_STATUS (MODE_STEP_COMPLETE | MODE_TERMINATED)

#define HEADER_PREFIX "suspension-fmu-state "
#define HEADER_VERSION "1"
#define HEADER_MAX 512 /* prefix, version, GUID (< GUID_MAX), mode, blanks, newline */

static const struct {
    Mode mode;
    const char *name;
} MODES[] = {
    {MODE_INSTANTIATED, "Instantiated"},
    {MODE_INITIALIZATION, "InitializationMode"},
    {MODE_STEP_COMPLETE, "StepComplete"},
    {MODE_TERMINATED, "Terminated"},
    {MODE_FATAL, "Fatal"},
    {MODE_BROKEN, "Broken"},
};

static const char *mode_name(Mode mode)
{
    for (size_t i = 0; i < sizeof MODES / sizeof MODES[0]; i++)
        if (MODES[i].mode == mode) return MODES[i].name;
    return "?";
}

/* A mode of a serialized-state header: one a state can be taken in (not Fatal). */
static int parse_mode(const char *name, Mode *mode)
{
    for (size_t i = 0; i < sizeof MODES / sizeof MODES[0]; i++)
        if (MODES[i].mode != MODE_FATAL && MODES[i].mode != MODE_BROKEN &&
            !strcmp(MODES[i].name, name)) {
            *mode = MODES[i].mode;
            return 0;
        }
    return -1;
}

static void mask_names(unsigned mask, char *out, size_t n)
{
    size_t k = 0;
    out[0] = '\0';
    for (size_t i = 0; i < sizeof MODES / sizeof MODES[0]; i++)
        if ((mask & MODES[i].mode) && k < n)
            k += snprintf(out + k, n - k, "%s%s", k ? ", " : "", MODES[i].name);
}

/* A refused call: logged as fmi2Error, nothing changed. */
static fmi2Status refuse(ShimInstance *s, const char *fmt, ...)
    PRINTF_LIKE(2, 3);

static fmi2Status refuse(ShimInstance *s, const char *fmt, ...)
{
    char msg[2 * MSG_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    shim_log(s, fmi2Error, "%s", msg);
    return fmi2Error;
}

/* fmi2OK if `fn` may be called in the instance's state; else what the call returns. */
static fmi2Status check_state(ShimInstance *s, const char *fn, unsigned mask)
{
    if (s->mode == MODE_BROKEN) {
        /* the reason can be long (every Python candidate): not through shim_log's buffer */
        if (s->host.logger)
            s->host.logger(s->host.componentEnvironment, s->name, fmi2Error, "logStatusError",
                           "%s refused: this instance could not start: %s", fn,
                           s->broken_reason ? s->broken_reason : "(reason unknown)");
        return fmi2Error;
    }
    if (s->mode == MODE_FATAL) {
        shim_log(s, fmi2Fatal, "%s: this instance is unusable since %s; only fmi2FreeInstance "
                 "is allowed", fn, s->fatal_reason);
        return fmi2Fatal;
    }
    if (!(s->mode & mask)) {
        char allowed[128];
        mask_names(mask, allowed, sizeof allowed);
        return refuse(s, "%s refused: not allowed in state %s (allowed in: %s)", fn,
                      mode_name(s->mode), allowed);
    }
    return fmi2OK;
}

/* Opens every call on an instance: c must be a live instance (no log possible otherwise) in
   one of the states of MASK. Declares `s`. */
#define BEGIN(fn, MASK)                                                                        \
    ShimInstance *s = shim_of(c);                                                              \
    if (!s) return fmi2Error;                                                                  \
    do {                                                                                       \
        fmi2Status state_ok_ = check_state(s, fn, MASK);                                       \
        if (state_ok_ != fmi2OK) return state_ok_;                                             \
    } while (0)

#define REQUIRE(cond, ...)                                                                     \
    do {                                                                                       \
        if (!(cond)) return refuse(s, __VA_ARGS__);                                            \
    } while (0)

static int succeeded(fmi2Status st) { return st == fmi2OK || st == fmi2Warning; }

static void mark_fatal(ShimInstance *s, const char *fn)
{
    if (s->fatal_message[0])
        snprintf(s->fatal_reason, sizeof s->fatal_reason, "%s ended in fmi2Fatal (%s)", fn,
                 s->fatal_message);
    else
        snprintf(s->fatal_reason, sizeof s->fatal_reason, "%s ended in fmi2Fatal", fn);
    s->mode = MODE_FATAL;
    shim_log(s, fmi2Fatal, "%s: the instance is unusable from now on: pythonfmu has released its "
             "Python objects; only fmi2FreeInstance is allowed", fn);
}

/* The status of a forwarded call: pythonfmu's, raised to the worst status logged during the
   call (the slave reports errors by logging them); fmi2Fatal makes the instance Fatal. */
static fmi2Status finish(ShimInstance *s, const char *fn, fmi2Status st)
{
    if (s->worst >= fmi2Error && st < s->worst) st = s->worst;
    if (st == fmi2Fatal) mark_fatal(s, fn);
    return st;
}

#define FORWARD(fn, ...) (s->worst = fmi2OK, finish(s, "fmi2" #fn, real.fn(s->real, __VA_ARGS__)))
#define FORWARD0(fn) (s->worst = fmi2OK, finish(s, "fmi2" #fn, real.fn(s->real)))

/* ------------------------------------------------------------------------------------------ */
/* Value references                                                                             */

static fmi2Status check_arrays(ShimInstance *s, const char *fn, const fmi2ValueReference vr[],
                               size_t nvr, const void *value)
{
    REQUIRE(vr, "%s: vr is NULL with nvr = %zu", fn, nvr);
    REQUIRE(value, "%s: value is NULL with nvr = %zu", fn, nvr);
    return fmi2OK;
}

/* Every value reference must name a Real variable: 0 .. real_variables - 1. */
static fmi2Status check_reals(ShimInstance *s, const char *fn, const fmi2ValueReference vr[],
                              size_t nvr, const void *value)
{
    fmi2Status st = check_arrays(s, fn, vr, nvr, value);
    if (st != fmi2OK) return st;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] < s->real_variables) continue;
        char where[40] = "";
        if (nvr > 1) snprintf(where, sizeof where, " (vr[%zu])", i);
        if (s->real_variables == 0)
            return refuse(s, "%s: value reference %u%s does not exist (this FMU has no Real "
                          "variables)", fn, vr[i], where);
        return refuse(s, "%s: value reference %u%s does not exist (this FMU has %zu Real "
                      "variables: 0..%zu)", fn, vr[i], where, s->real_variables,
                      s->real_variables - 1);
    }
    return fmi2OK;
}

/* Integer, Boolean, String: this FMU has none; nothing is forwarded (pythonfmu would look the
   value reference up in Python, which raises). */
static fmi2Status no_variables(ShimInstance *s, const char *fn, const char *type,
                               const fmi2ValueReference vr[], size_t nvr, const void *value)
{
    if (nvr == 0) return fmi2OK;
    fmi2Status st = check_arrays(s, fn, vr, nvr, value);
    if (st != fmi2OK) return st;
    return refuse(s, "%s: this FMU has no %s variables (value reference %u)", fn, type, vr[0]);
}

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                              fmi2Real value[])
{
    BEGIN("fmi2GetReal", MASK_GET);
    if (nvr == 0) return fmi2OK;
    fmi2Status st = check_reals(s, "fmi2GetReal", vr, nvr, value);
    return st != fmi2OK ? st : FORWARD(GetReal, vr, nvr, value);
}

EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                              const fmi2Real value[])
{
    BEGIN("fmi2SetReal", MASK_SET);
    if (nvr == 0) return fmi2OK;
    fmi2Status st = check_reals(s, "fmi2SetReal", vr, nvr, value);
    return st != fmi2OK ? st : FORWARD(SetReal, vr, nvr, value);
}

#define NO_VARIABLES(fn, MASK, type, T)                                                        \
    EXPORT fmi2Status fmi2##fn(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,     \
                               T value[])                                                      \
    {                                                                                          \
        BEGIN("fmi2" #fn, MASK);                                                               \
        return no_variables(s, "fmi2" #fn, type, vr, nvr, value);                              \
    }

NO_VARIABLES(GetInteger, MASK_GET, "Integer", fmi2Integer)
NO_VARIABLES(GetBoolean, MASK_GET, "Boolean", fmi2Boolean)
NO_VARIABLES(GetString, MASK_GET, "String", fmi2String)
NO_VARIABLES(SetInteger, MASK_SET, "Integer", const fmi2Integer)
NO_VARIABLES(SetBoolean, MASK_SET, "Boolean", const fmi2Boolean)
NO_VARIABLES(SetString, MASK_SET, "String", const fmi2String)

/* ------------------------------------------------------------------------------------------ */
/* Logging, the simulation phases                                                               */

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn,
                                      size_t nCategories, const fmi2String categories[])
{
    BEGIN("fmi2SetDebugLogging", ANY_MODE);
    REQUIRE(categories || nCategories == 0,
            "fmi2SetDebugLogging: categories is NULL with nCategories = %zu", nCategories);
    for (size_t i = 0; i < nCategories; i++)
        REQUIRE(categories[i], "fmi2SetDebugLogging: categories[%zu] is NULL", i);
    char **copy = NULL; /* built first: a failure leaves the old setting */
    if (nCategories > 0) {
        copy = calloc(nCategories, sizeof *copy);
        REQUIRE(copy, "fmi2SetDebugLogging: out of memory");
        for (size_t i = 0; i < nCategories; i++)
            if (!(copy[i] = strdup(categories[i]))) {
                while (i > 0) free(copy[--i]);
                free(copy);
                return refuse(s, "fmi2SetDebugLogging: out of memory");
            }
    }
    free_categories(s);
    s->categories = copy;
    s->ncategories = nCategories;
    s->logging_on = loggingOn;
    /* pythonfmu keeps logging everything to the shim, which filters (see shim_logger). */
    return fmi2OK;
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                                      fmi2Real tolerance, fmi2Real startTime,
                                      fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    BEGIN("fmi2SetupExperiment", MODE_INSTANTIATED);
    return FORWARD(SetupExperiment, toleranceDefined, tolerance, startTime, stopTimeDefined,
                   stopTime);
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    BEGIN("fmi2EnterInitializationMode", MODE_INSTANTIATED);
    fmi2Status st = FORWARD0(EnterInitializationMode);
    if (succeeded(st)) s->mode = MODE_INITIALIZATION;
    return st;
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    BEGIN("fmi2ExitInitializationMode", MODE_INITIALIZATION);
    fmi2Status st = FORWARD0(ExitInitializationMode);
    if (succeeded(st)) s->mode = MODE_STEP_COMPLETE;
    return st;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                             fmi2Real communicationStepSize,
                             fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    BEGIN("fmi2DoStep", MODE_STEP_COMPLETE);
    return FORWARD(DoStep, currentCommunicationPoint, communicationStepSize,
                   noSetFMUStatePriorToCurrentPoint);
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c)
{
    BEGIN("fmi2Terminate", MODE_STEP_COMPLETE);
    fmi2Status st = FORWARD0(Terminate);
    if (succeeded(st)) s->mode = MODE_TERMINATED;
    return st;
}

EXPORT fmi2Status fmi2Reset(fmi2Component c)
{
    BEGIN("fmi2Reset", ANY_MODE);
    fmi2Status st = FORWARD0(Reset);
    if (succeeded(st)) s->mode = MODE_INSTANTIATED;
    return st;
}

/* ------------------------------------------------------------------------------------------ */
/* What modelDescription.xml does not declare: answered here, never forwarded.                  */

EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c,
                                               const fmi2ValueReference vUnknown_ref[],
                                               size_t nUnknown,
                                               const fmi2ValueReference vKnown_ref[],
                                               size_t nKnown, const fmi2Real dvKnown[],
                                               fmi2Real dvUnknown[])
{
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown,
        (void)dvUnknown;
    BEGIN("fmi2GetDirectionalDerivative", MASK_GET);
    return refuse(s, "fmi2GetDirectionalDerivative: not supported (modelDescription.xml does "
                  "not declare providesDirectionalDerivative)");
}

EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                              size_t nvr, const fmi2Integer order[],
                                              const fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    BEGIN("fmi2SetRealInputDerivatives", MASK_SET);
    return refuse(s, "fmi2SetRealInputDerivatives: not supported (modelDescription.xml declares "
                  "canInterpolateInputs=\"false\"; the inputs' rates are Real inputs of their "
                  "own, e.g. road.dz)");
}

EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                               size_t nvr, const fmi2Integer order[],
                                               fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    BEGIN("fmi2GetRealOutputDerivatives", MASK_STATUS);
    return refuse(s, "fmi2GetRealOutputDerivatives: not supported (modelDescription.xml does "
                  "not declare maxOutputDerivativeOrder)");
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c)
{
    BEGIN("fmi2CancelStep", ANY_MODE); /* only to answer a Fatal instance with fmi2Fatal */
    return refuse(s, "fmi2CancelStep refused: not allowed in state %s (allowed in: "
                  "StepInProgress, which this FMU never enters: modelDescription.xml does not "
                  "declare canRunAsynchronuously, every fmi2DoStep completes before it returns)",
                  mode_name(s->mode));
}

/* fmi2Get*Status do not enter Python: pythonfmu answers them. */
#define STATUS_CALL(fn, T)                                                                     \
    EXPORT fmi2Status fmi2##fn(fmi2Component c, const fmi2StatusKind kind, T *value)           \
    {                                                                                          \
        BEGIN("fmi2" #fn, MASK_STATUS);                                                        \
        REQUIRE(value, "fmi2" #fn ": value is NULL");                                          \
        return FORWARD(fn, kind, value);                                                       \
    }

STATUS_CALL(GetStatus, fmi2Status)
STATUS_CALL(GetRealStatus, fmi2Real)
STATUS_CALL(GetIntegerStatus, fmi2Integer)
STATUS_CALL(GetBooleanStatus, fmi2Boolean)
STATUS_CALL(GetStringStatus, fmi2String)

/* ------------------------------------------------------------------------------------------ */
/* FMU states: wrapped, and registered with the instance that handed them out, so that only    */
/* pythonfmu states of this instance reach pythonfmu (it Py_XDECREFs any pointer it is given). */

static ShimState *find_state(const ShimInstance *s, fmi2FMUstate p)
{
    for (ShimState *w = s->states; w; w = w->next)
        if ((void *)w == p) return w; /* compared, never dereferenced before found */
    return NULL;
}

static fmi2Status not_ours(ShimInstance *s, const char *fn, fmi2FMUstate p)
{
    char name[4 * 80 + 8];
    printable(name, sizeof name, s->name, strlen(s->name), 80);
    return refuse(s, "%s: FMUstate %p is not an FMU state of this instance (not handed out by "
                  "fmi2GetFMUstate or fmi2DeSerializeFMUstate of instance '%s', or already "
                  "freed)", fn, p, name);
}

/* pythonfmu's state: a Python object, released under the GIL. */
static void free_real_state(ShimInstance *s, fmi2FMUstate real_state)
{
    if (real_state) real.FreeFMUstate(s->real, &real_state);
}

/* Puts a new pythonfmu state into `into` (replacing its content) or into a new wrapper that
   *out receives. Returns st, or fmi2Error if no wrapper can be allocated. */
static fmi2Status keep_state(ShimInstance *s, const char *fn, ShimState *into,
                             fmi2FMUstate fresh, Mode mode, fmi2FMUstate *out, fmi2Status st)
{
    if (into) {
        free_real_state(s, into->real);
        into->real = fresh;
        into->mode = mode;
        return st;
    }
    ShimState *w = calloc(1, sizeof *w);
    if (!w) {
        free_real_state(s, fresh);
        return refuse(s, "%s: out of memory", fn);
    }
    w->magic = STATE_MAGIC;
    w->owner = s;
    w->mode = mode;
    w->real = fresh;
    w->next = s->states;
    s->states = w;
    *out = w;
    return st;
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    static const char fn[] = "fmi2GetFMUstate";
    BEGIN(fn, ANY_MODE);
    REQUIRE(FMUstate, "%s: FMUstate is NULL (pass the address of an fmi2FMUstate)", fn);
    ShimState *into = NULL;
    if (*FMUstate && !(into = find_state(s, *FMUstate))) return not_ours(s, fn, *FMUstate);
    fmi2FMUstate fresh = NULL;
    fmi2Status st = FORWARD(GetFMUstate, &fresh);
    if (s->mode == MODE_FATAL) return st; /* nothing of pythonfmu's may be touched now */
    if (!succeeded(st) || !fresh) {
        free_real_state(s, fresh);
        return succeeded(st) ? refuse(s, "%s: pythonfmu returned no state", fn) : st;
    }
    /* replaced only now that the new state exists: a failed call changes nothing */
    return keep_state(s, fn, into, fresh, s->mode, FMUstate, st);
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    static const char fn[] = "fmi2SetFMUstate";
    BEGIN(fn, ANY_MODE);
    ShimState *w = find_state(s, FMUstate);
    if (!w) return not_ours(s, fn, FMUstate);
    fmi2Status st = FORWARD(SetFMUstate, w->real);
    if (succeeded(st)) s->mode = w->mode; /* as the Reference FMUs' setFMUState */
    return st;
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    static const char fn[] = "fmi2FreeFMUstate";
    BEGIN(fn, ANY_MODE);
    if (!FMUstate || !*FMUstate) return fmi2OK; /* nothing to free, as free(NULL) */
    ShimState *w = find_state(s, *FMUstate);
    if (!w) return not_ours(s, fn, *FMUstate);
    for (ShimState **p = &s->states; *p; p = &(*p)->next)
        if (*p == w) {
            *p = w->next;
            break;
        }
    free_real_state(s, w->real);
    w->magic = 0;
    free(w);
    *FMUstate = NULL; /* pythonfmu leaves the caller's pointer dangling */
    return fmi2OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Serialization                                                                                */

static int header(const ShimInstance *s, Mode mode, char *out, size_t n)
{
    return snprintf(out, n, HEADER_PREFIX HEADER_VERSION " %s %s\n", s->guid, mode_name(mode));
}

/* pythonfmu's serialized size of a registered state (one call of the slave's to_bytes). */
static fmi2Status payload_size(ShimInstance *s, const ShimState *w, size_t *n)
{
    *n = 0;
    return FORWARD(SerializedFMUstateSize, w->real, n);
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate,
                                             size_t *size)
{
    static const char fn[] = "fmi2SerializedFMUstateSize";
    BEGIN(fn, ANY_MODE);
    ShimState *w = find_state(s, FMUstate);
    if (!w) return not_ours(s, fn, FMUstate);
    REQUIRE(size, "%s: size is NULL", fn);
    size_t n;
    fmi2Status st = payload_size(s, w, &n);
    if (succeeded(st)) *size = (size_t)header(s, w->mode, NULL, 0) + n;
    return st;
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                        fmi2Byte serializedState[], size_t size)
{
    static const char fn[] = "fmi2SerializeFMUstate";
    BEGIN(fn, ANY_MODE);
    ShimState *w = find_state(s, FMUstate);
    if (!w) return not_ours(s, fn, FMUstate);
    REQUIRE(serializedState, "%s: serializedState is NULL", fn);
    size_t n;
    fmi2Status st = payload_size(s, w, &n);
    if (!succeeded(st)) return st;
    char head[HEADER_MAX];
    size_t hlen = (size_t)header(s, w->mode, head, sizeof head);
    REQUIRE(size >= hlen + n, "%s: size %zu is smaller than the serialized state (%zu bytes, as "
            "fmi2SerializedFMUstateSize says)", fn, size, hlen + n);
    memcpy(serializedState, head, hlen);
    /* exactly n: pythonfmu copies as many bytes as it is told, past its own buffer if asked */
    return FORWARD(SerializeFMUstate, w->real, serializedState + hlen, n);
}

/* Checks the header line of serialized bytes; *hlen: its length with the newline. */
static fmi2Status parse_header(ShimInstance *s, const fmi2Byte *bytes, size_t size, Mode *mode,
                               size_t *hlen)
{
    static const char fn[] = "fmi2DeSerializeFMUstate";
    static const char expected[] = "'" HEADER_PREFIX HEADER_VERSION " <GUID> <mode>'";
    const size_t plen = sizeof HEADER_PREFIX - 1;
    char seen[4 * 80 + 8], got[4 * 80 + 8];
    if (size < plen || memcmp(bytes, HEADER_PREFIX, plen) != 0) {
        printable(seen, sizeof seen, bytes, size, 32);
        return refuse(s, "%s: the %zu bytes are not a serialized state of this FMU: they do not "
                      "start with a header line %s (they start with '%s')", fn, size, expected,
                      seen);
    }
    const char *nl = memchr(bytes, '\n', size < HEADER_MAX ? size : HEADER_MAX);
    REQUIRE(nl, "%s: the state's header line %s has no end (no newline within %d bytes)", fn,
            expected, HEADER_MAX);
    char line[HEADER_MAX];
    size_t n = (size_t)(nl - bytes);
    memcpy(line, bytes, n);
    line[n] = '\0';
    REQUIRE(strlen(line) == n, "%s: the state's header line contains a NUL byte", fn);
    char *field[3] = {NULL, NULL, NULL}, *save = NULL, *tok;
    int k = 0;
    for (tok = strtok_r(line + plen, " ", &save); tok; tok = strtok_r(NULL, " ", &save), k++)
        if (k < 3) field[k] = tok;
    if (k != 3) {
        printable(seen, sizeof seen, bytes, n, 80);
        return refuse(s, "%s: the state's header line '%s' is malformed (expected %s)", fn, seen,
                      expected);
    }
    /* the fields are the host's bytes: quoted printable, never raw, in a message */
    printable(got, sizeof got, field[0], strlen(field[0]), 80);
    REQUIRE(!strcmp(field[0], HEADER_VERSION), "%s: state format version '%s' is not supported "
            "(this FMU reads version " HEADER_VERSION ")", fn, got);
    printable(got, sizeof got, field[1], strlen(field[1]), 80);
    REQUIRE(!strcmp(field[1], s->guid), "%s: the state was saved by an FMU with GUID %s, not by "
            "this FMU (GUID %s)", fn, got, s->guid);
    printable(got, sizeof got, field[2], strlen(field[2]), 80);
    REQUIRE(!parse_mode(field[2], mode), "%s: the state's header names the unknown mode '%s' "
            "(expected Instantiated, InitializationMode, StepComplete or Terminated)", fn, got);
    *hlen = n + 1;
    return fmi2OK;
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                          size_t size, fmi2FMUstate *FMUstate)
{
    static const char fn[] = "fmi2DeSerializeFMUstate";
    BEGIN(fn, ANY_MODE);
    REQUIRE(FMUstate, "%s: FMUstate is NULL (pass the address of an fmi2FMUstate)", fn);
    ShimState *into = NULL;
    if (*FMUstate && !(into = find_state(s, *FMUstate))) return not_ours(s, fn, *FMUstate);
    REQUIRE(serializedState || size == 0, "%s: serializedState is NULL with size = %zu", fn,
            size);
    Mode mode = MODE_INSTANTIATED;
    size_t hlen = 0;
    fmi2Status st = parse_header(s, serializedState, size, &mode, &hlen);
    if (st != fmi2OK) return st;
    fmi2FMUstate fresh = NULL;
    st = FORWARD(DeSerializeFMUstate, serializedState + hlen, size - hlen, &fresh);
    if (s->mode == MODE_FATAL) return st;
    if (!succeeded(st) || !fresh) {
        free_real_state(s, fresh);
        return succeeded(st) ? refuse(s, "%s: pythonfmu returned no state", fn) : st;
    }
    char why[MSG_MAX];
    if (real.StateRefused && real.StateRefused(fresh, why, sizeof why)) {
        free_real_state(s, fresh);
        return refuse(s, "%s: %s", fn, why);
    }
    /* into's content is replaced only now, on success */
    return keep_state(s, fn, into, fresh, mode, FMUstate, st);
}

/* ------------------------------------------------------------------------------------------ */

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    ShimInstance *s = shim_of(c);
    if (!s) return;
    unregister_instance(s); /* no call reaches it from now on */
    if (s->mode == MODE_BROKEN) { /* nothing of pythonfmu's was ever made */
        free_shim(s);
        return;
    }
    /* A Fatal instance: pythonfmu's handle_py_exception() has already released the instance's
       Python objects (class, instance, log queue) without forgetting them, and its
       fmi2FreeInstance would release them again (SIGSEGV). Its instance and the states are
       leaked on purpose: nothing of pythonfmu's is called for this instance again. */
    int fatal = s->mode == MODE_FATAL;
    while (s->states) {
        ShimState *w = s->states;
        s->states = w->next;
        if (!fatal) free_real_state(s, w->real);
        w->magic = 0;
        free(w);
    }
    if (!fatal) real.FreeInstance(s->real); /* may still log: s stays valid until it returns */
    free_shim(s);
}
