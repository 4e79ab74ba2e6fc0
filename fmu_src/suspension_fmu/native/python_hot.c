/*
 * python_hot.c: the Python FMU's model side - pythonfmu's calls, or, once the slave has
 * handed its initialized corner over, the compiled corner's (corner_fmu.c, the native FMU's
 * model side) for the calls a master makes every step.
 *
 * Hot calls, without Python and without the GIL (instances on different threads step in
 * parallel): fmi2DoStep, fmi2SetReal of inputs only, fmi2GetReal, fmi2GetRealStatus. Their
 * checks and messages are corner_fmu.c's, which are slave.py's (tests/test_native_fmu.py runs
 * the cases and the faults both ways). Every other call - and fmi2SetReal of a parameter -
 * runs in Python: the shim first writes the instance's state into the slave's exchange block
 * and the slave takes it back (hot.pull); after the call the slave hands its corner over again
 * (hot.image), or keeps it while it has none (before initialization, after fmi2Reset).
 *
 * The slave is found as the one object the FMU's __init__ registers in the module
 * HOT_MODULE.claimed while the shim instantiates or resets it (serialised by g_claim). Slaves
 * that do not register (the vehicle's block FMUs) always run in Python. SUSPENSION_FMU_HOT=0
 * in the environment at fmi2Instantiate keeps an instance in Python (the reference the hot
 * path is tested against). Which path an instance steps on is logged (logAll).
 *
 * The slave's hand-over methods never log: pythonfmu 0.7.0 forwards the slave's log queue only
 * within its own calls, and an entry queued between them crashed its fmi2FreeInstance. They
 * return why they refuse, and this file logs it.
 */
#define _GNU_SOURCE
#include "corner_fmu.h"
#include "shim.h"

#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define HOT_MODULE "_suspension_fmu_hot"

RealApi real;
RealApi pythonfmu;

typedef struct {
    fmi2Component pfmu;             /* pythonfmu's instance */
    PyObj *slave;                   /* the slave (a reference held), NULL: not a corner's */
    const fmi2CallbackFunctions *cb;
    char *name;
    double *image;                  /* the hand-over's bytes (copied), owned by d */
    CornerData *d;
    CornerModel *C;                 /* non-NULL: the hot path holds the state */
    double *exchange;               /* the slave's exchange block (corner_saved) */
    int python_only;                /* SUSPENSION_FMU_HOT=0, or a refused hand-over */
    int lost;                       /* the slave could not take the state back: until fmi2Reset */
    int told;                       /* the path the instance steps on is logged (logAll) */
} Hot;

static pthread_mutex_t g_claim = PTHREAD_MUTEX_INITIALIZER;

static Hot *hot_of(fmi2Component c) { return (Hot *)c; }

/* The slave's method `name` (no arguments): its result, a new reference, or NULL (the error
   printed and cleared: the slave's methods catch everything, so this is a bug report). The
   caller holds the GIL. */
static PyObj *call(Hot *h, const char *name)
{
    PyObj *r = py.ObjectCallMethod(h->slave, name, NULL);
    if (!r) py.ErrPrint();
    return r;
}

static void drop_corner(Hot *h)
{
    corner_model_free(h->C);
    corner_data_free(h->d);
    free(h->image);
    h->C = NULL;
    h->d = NULL;
    h->image = NULL;
    h->exchange = NULL;
}

/* Log what the slave's hand-over methods return instead of logging themselves (pythonfmu
   forwards the slave's log queue only within its own calls). Needs no GIL. The logger is the
   shim's, which takes the message as text (as pythonfmu passes it). */
static void say(Hot *h, fmi2Status status, const char *what, const char *why)
{
    char text[1024];
    snprintf(text, sizeof text, "%s (%s)", what, why);
    h->cb->logger(h->cb->componentEnvironment, h->name, status,
                  status == fmi2Error ? "logStatusError"
                  : status == fmi2Warning ? "logStatusWarning" : "logAll", text);
}

/* The text of a str the slave returned, copied into out. The caller holds the GIL. */
static void text_of(PyObj *r, char *out, size_t n)
{
    const char *s = py.UnicodeAsUTF8(r);
    if (!s) py.ErrClear();
    snprintf(out, n, "%s", s ? s : "no reason given");
}

/* Hand the state back to the slave before a call that runs in Python: 0, or -1 when the
   slave could not take it (logged; the call then returns fmi2Error). */
static int leave(Hot *h)
{
    if (h->lost) {
        say(h, fmi2Error, "the instance lost its state", "an earlier hand-back failed: reset it");
        return -1;
    }
    if (!h->C) return 0;
    corner_model_store(h->C, h->exchange);
    char why[512] = "";
    int gil = py.GILStateEnsure();
    PyObj *r = call(h, "_hot_pull");
    if (!r) snprintf(why, sizeof why, "the slave's _hot_pull raised");
    else if (r != py.None) text_of(r, why, sizeof why);
    if (r) py.DecRef(r);
    py.GILStateRelease(gil);
    drop_corner(h);
    if (!why[0]) return 0;
    say(h, fmi2Error, "the state of the compiled steps cannot be handed back to Python", why);
    h->lost = 1;
    return -1;
}

/* Take the slave's corner over, if it has one. A hand-over the slave or the model side
   refuses is logged as a warning and the instance stays in Python (slower, not wrong). */
static void enter(Hot *h)
{
    if (!h->slave || h->python_only) return;
    char why[512] = "";
    int gil = py.GILStateEnsure();
    PyObj *r = call(h, "_hot_image");
    char *bytes = NULL;
    long n = 0;
    if (!r) {
        snprintf(why, sizeof why, "the slave's _hot_image raised");
    } else if (r != py.None) {
        bytes = py.BytesAsString(r);
        n = bytes ? py.BytesSize(r) : 0;
        if (!bytes) {
            py.ErrClear();
            text_of(r, why, sizeof why);
        }
    }
    double *image = n > (long)(F_HEADER * sizeof(double)) ? malloc((size_t)n) : NULL;
    if (image) memcpy(image, bytes, (size_t)n);
    else if (bytes) snprintf(why, sizeof why, n > 0 ? "out of memory" : "an empty image");
    if (r) py.DecRef(r);
    py.GILStateRelease(gil);
    if (image) {
        const double *tables = (const double *)(uintptr_t)image[F_TABLES_AT];
        if (!tables) snprintf(why, sizeof why, "no tables");
        h->d = tables ? corner_data_new(image, (size_t)n, tables, why, sizeof why) : NULL;
        h->C = h->d ? corner_model_new(h->d, h->name, h->cb) : NULL;
        if (h->d && !h->C) snprintf(why, sizeof why, "out of memory");
    }
    if (h->C) {
        h->image = image;
        h->exchange = (double *)(uintptr_t)image[F_EXCHANGE_AT];
        corner_model_load(h->C, h->exchange);
        if (!h->told) {
            h->told = 1;
            say(h, fmi2OK, "the compiled corner (corner_fmu.c) steps this instance",
                "fmi2DoStep, fmi2SetReal of inputs and fmi2GetReal without Python");
        }
        return;
    }
    corner_data_free(h->d);
    free(image);
    h->d = NULL;
    if (why[0]) {
        say(h, fmi2Warning, "the corner cannot be handed to the compiled step: this instance steps in Python", why);
        h->python_only = 1;
    }
}

/* ------------------------------------------------------------------------------------------ */

/* The slave the FMU's __init__ registers while pythonfmu constructs it: around
   fmi2Instantiate, and fmi2Reset (which constructs a new slave and drops the old one). */
static PyObj *claim_begin(void)
{
    pthread_mutex_lock(&g_claim);
    int gil = py.GILStateEnsure();
    PyObj *mod = py.ImportAddModule(HOT_MODULE); /* borrowed; in sys.modules from now on */
    PyObj *dict = mod ? py.ModuleGetDict(mod) : NULL;
    if (dict) py.DictSetItemString(dict, "claimed", py.None);
    else py.ErrClear();
    py.GILStateRelease(gil);
    return dict;
}

/* Take the registered slave (if the call constructed one) in place of the instance's old one. */
static void claim_end(Hot *h, PyObj *dict, int constructed)
{
    int gil = py.GILStateEnsure();
    PyObj *slave = dict ? py.DictGetItemString(dict, "claimed") : NULL; /* borrowed */
    if (constructed) {
        if (h->slave) py.DecRef(h->slave);
        h->slave = NULL;
        if (slave && slave != py.None) {
            py.IncRef(slave);
            h->slave = slave;
        }
    }
    if (dict) py.DictSetItemString(dict, "claimed", py.None);
    py.GILStateRelease(gil);
    pthread_mutex_unlock(&g_claim);
}

static fmi2Component hot_Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                                     fmi2String uri, const fmi2CallbackFunctions *cb,
                                     fmi2Boolean visible, fmi2Boolean logging)
{
    Hot *h = calloc(1, sizeof *h);
    if (!h || !(h->name = strdup(name ? name : ""))) {
        free(h);
        return NULL;
    }
    h->cb = cb;
    const char *env = getenv("SUSPENSION_FMU_HOT");
    h->python_only = env && strcmp(env, "0") == 0;
    PyObj *dict = claim_begin();
    h->pfmu = pythonfmu.Instantiate(name, type, guid, uri, cb, visible, logging);
    claim_end(h, dict, h->pfmu != NULL);
    if (!h->pfmu) {
        free(h->name);
        free(h);
        return NULL;
    }
    if (h->slave && h->python_only)
        say(h, fmi2OK, "this instance steps in Python", "SUSPENSION_FMU_HOT=0");
    return h;
}

static void hot_FreeInstance(fmi2Component c)
{
    Hot *h = hot_of(c);
    drop_corner(h);
    pythonfmu.FreeInstance(h->pfmu);
    if (h->slave) {
        int gil = py.GILStateEnsure();
        py.DecRef(h->slave);
        py.GILStateRelease(gil);
    }
    free(h->name);
    free(h);
}

/* A call that runs in Python with the state handed back, and the corner taken over after. */
#define IN_PYTHON(fn, ...)                                                                     \
    do {                                                                                       \
        Hot *h_ = hot_of(c);                                                                   \
        if (leave(h_)) return fmi2Error;                                                       \
        fmi2Status st_ = pythonfmu.fn(h_->pfmu, __VA_ARGS__);                                  \
        enter(h_);                                                                             \
        return st_;                                                                            \
    } while (0)
#define IN_PYTHON0(fn)                                                                         \
    do {                                                                                       \
        Hot *h_ = hot_of(c);                                                                   \
        if (leave(h_)) return fmi2Error;                                                       \
        fmi2Status st_ = pythonfmu.fn(h_->pfmu);                                               \
        enter(h_);                                                                             \
        return st_;                                                                            \
    } while (0)

static fmi2Status hot_SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol,
                                      fmi2Real start, fmi2Boolean sd, fmi2Real stop)
{
    IN_PYTHON(SetupExperiment, td, tol, start, sd, stop);
}

static fmi2Status hot_EnterInitializationMode(fmi2Component c) { IN_PYTHON0(EnterInitializationMode); }

static fmi2Status hot_ExitInitializationMode(fmi2Component c) { IN_PYTHON0(ExitInitializationMode); }

static fmi2Status hot_Terminate(fmi2Component c) { IN_PYTHON0(Terminate); }

/* pythonfmu's fmi2Reset constructs a new slave: the instance follows it. */
static fmi2Status hot_Reset(fmi2Component c)
{
    Hot *h = hot_of(c);
    h->lost = 0;
    leave(h); /* the state is dropped anyway */
    PyObj *dict = claim_begin();
    fmi2Status st = pythonfmu.Reset(h->pfmu);
    claim_end(h, dict, 1);
    enter(h);
    return st;
}

static fmi2Status hot_GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                              fmi2Real value[])
{
    Hot *h = hot_of(c);
    if (h->C) return cf_GetReal(h->C, vr, nvr, value);
    IN_PYTHON(GetReal, vr, nvr, value);
}

static fmi2Status hot_SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                              const fmi2Real value[])
{
    Hot *h = hot_of(c);
    if (h->C && corner_model_all_inputs(h->C, vr, nvr)) return cf_SetReal(h->C, vr, nvr, value);
    IN_PYTHON(SetReal, vr, nvr, value);
}

static fmi2Status hot_DoStep(fmi2Component c, fmi2Real t, fmi2Real step, fmi2Boolean no_prior)
{
    Hot *h = hot_of(c);
    if (h->C) return cf_DoStep(h->C, t, step, no_prior);
    IN_PYTHON(DoStep, t, step, no_prior);
}

static fmi2Status hot_GetRealStatus(fmi2Component c, const fmi2StatusKind kind, fmi2Real *value)
{
    Hot *h = hot_of(c);
    if (h->C && kind == fmi2LastSuccessfulTime) return cf_GetRealStatus(h->C, kind, value);
    IN_PYTHON(GetRealStatus, kind, value);
}

static fmi2Status hot_GetFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    IN_PYTHON(GetFMUstate, state);
}

static fmi2Status hot_SetFMUstate(fmi2Component c, fmi2FMUstate state)
{
    IN_PYTHON(SetFMUstate, state);
}

/* Calls on FMU states and status queries read nothing of the instance's present state. */
#define PASS(fn, ...) return pythonfmu.fn(hot_of(c)->pfmu, __VA_ARGS__)

static fmi2Status hot_FreeFMUstate(fmi2Component c, fmi2FMUstate *state) { PASS(FreeFMUstate, state); }

static fmi2Status hot_SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size)
{
    PASS(SerializedFMUstateSize, state, size);
}

static fmi2Status hot_SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[],
                                        size_t size)
{
    PASS(SerializeFMUstate, state, bytes, size);
}

static fmi2Status hot_DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                          fmi2FMUstate *state)
{
    PASS(DeSerializeFMUstate, bytes, size, state);
}

static fmi2Status hot_GetStatus(fmi2Component c, const fmi2StatusKind kind, fmi2Status *value)
{
    PASS(GetStatus, kind, value);
}

static fmi2Status hot_GetIntegerStatus(fmi2Component c, const fmi2StatusKind kind,
                                       fmi2Integer *value)
{
    PASS(GetIntegerStatus, kind, value);
}

static fmi2Status hot_GetBooleanStatus(fmi2Component c, const fmi2StatusKind kind,
                                       fmi2Boolean *value)
{
    PASS(GetBooleanStatus, kind, value);
}

static fmi2Status hot_GetStringStatus(fmi2Component c, const fmi2StatusKind kind,
                                      fmi2String *value)
{
    PASS(GetStringStatus, kind, value);
}

void hot_install(void)
{
    real = pythonfmu;
    real.Instantiate = hot_Instantiate;
    real.FreeInstance = hot_FreeInstance;
    real.SetupExperiment = hot_SetupExperiment;
    real.EnterInitializationMode = hot_EnterInitializationMode;
    real.ExitInitializationMode = hot_ExitInitializationMode;
    real.Terminate = hot_Terminate;
    real.Reset = hot_Reset;
    real.GetReal = hot_GetReal;
    real.SetReal = hot_SetReal;
    real.GetFMUstate = hot_GetFMUstate;
    real.SetFMUstate = hot_SetFMUstate;
    real.FreeFMUstate = hot_FreeFMUstate;
    real.SerializedFMUstateSize = hot_SerializedFMUstateSize;
    real.SerializeFMUstate = hot_SerializeFMUstate;
    real.DeSerializeFMUstate = hot_DeSerializeFMUstate;
    real.DoStep = hot_DoStep;
    real.GetStatus = hot_GetStatus;
    real.GetRealStatus = hot_GetRealStatus;
    real.GetIntegerStatus = hot_GetIntegerStatus;
    real.GetBooleanStatus = hot_GetBooleanStatus;
    real.GetStringStatus = hot_GetStringStatus;
}
