/*
 * fmi_host: a plain C co-simulation master for FMI 2.0 FMUs (unzipped), used by the tests.
 *
 * It knows nothing about Python: it dlopens binaries/linux64/<model_identifier>.so and drives
 * the FMI 2.0 co-simulation API, like any C tool would. No LD_PRELOAD, no PYTHONPATH needed.
 *
 * Usage:
 *   fmi_host [OPTIONS] FMU_DIR MODEL_IDENTIFIER GUID STOP_TIME STEP OUT_CSV [VR=VALUE ...]
 *
 *   VR=VALUE        fmi2SetReal(VR, VALUE) on every instance before fmi2EnterInitializationMode
 *                   (VALUE is parsed by strtod: "nan" gives a quiet NaN).
 * OPTIONS:
 *   -o VR[,VR...]   Real value references read with fmi2GetReal after initialization and after
 *                   every step and written to OUT_CSV (one column per instance and VR).
 *   -n N            instantiate N instances of each FMU (default 1).
 *   -f DIR:ID:GUID  an additional FMU loaded into the same process and run in lock step with
 *                   the first one (same VR=VALUE, same -o); repeatable (at most 7).
 *   -i FILE         inputs per communication step: FILE has a header line "time,VR,VR,..."
 *                   (at most 64 value references) and then one line "t,VALUE,VALUE,..." per
 *                   step: before step n (from n * STEP) every instance gets the values of data
 *                   line n in one fmi2SetReal call (all the VRs, in the header's order; the
 *                   time column is for people and not read). Values are parsed by strtod (what
 *                   "%.17g" or Python's repr writes reads back exactly). Without a line for a
 *                   step (a shorter file) nothing is set before it.
 *   -r VR=VALUE     if a call of the run returns fmi2Error (a start value's fmi2SetReal, the
 *                   initialization, a step's fmi2SetReal or fmi2DoStep): call fmi2Reset on
 *                   every instance and run the whole simulation again once, with these values
 *                   applied after the VR=VALUE ones (a start value of the same VR is left out:
 *                   -r replaces it); the CSV then holds the re-run. Repeatable.
 *   -k              keep the libraries loaded: do not dlclose them before exit.
 *   -b N            after the run, time N calls of fmi2GetReal(first -o VR) on the first
 *                   instance and print "bench fmi2GetReal: <ns> ns/call" to stdout.
 *   -q              do not print log messages with status fmi2OK.
 *
 * Output CSV: header "time,<col>..." where <col> is "<VR>" with a single instance and
 * "<k>:<VR>" (k = 0-based instance index over all FMUs) with several; values printed "%.17g".
 *
 * Every logger message goes to stderr as "LOG <instance> <status> [<category>] <message>".
 * Every FMI call returning neither fmi2OK nor fmi2Warning is reported on stderr as
 * "CALL <function> <instance> returned <status>".
 *
 * Exit status: 0 success (also when an fmi2Error was followed by a successful -r re-run),
 * 1 usage or loading error, 2 an FMI call failed (fmi2Discard, fmi2Error or fmi2Fatal).
 *
 * Replay mode (tests/test_fuzz.py; tests/fuzz_calls.py is the same replayer on fmpy):
 *   fmi_host --replay SEQUENCE_FILE FMU_DIR MODEL_IDENTIFIER
 *
 *   dlopens FMU_DIR/binaries/linux64/MODEL_IDENTIFIER.so, resolves every FMI 2.0 co-simulation
 *   function (missing one: exit 1) and performs the calls of SEQUENCE_FILE in order, whatever
 *   they return, with no check of its own: a careless or hostile master.
 *
 *   SEQUENCE_FILE: plain text, one call per line, fields separated by single spaces; empty
 *   lines and lines starting with '#' are ignored; every other line is a call, numbered from 0.
 *   Value references: unsigned decimal (0..4294967295). Reals: anything strtod reads, as
 *   written by "%.17g" or Python's repr, including nan, inf, -inf. Integers: decimal (int32).
 *   Tokens for strings (names, GUIDs, string values, categories): - is NULL, "" (two
 *   double quotes) the empty string, anything else the text with %XX hex escapes decoded.
 *   One instance at a time: `instantiate` makes it; after `free_instance` the sequence may
 *   instantiate again. Calls that need an instance while there is none (before the first
 *   instantiate, after a NULL one, after free_instance) are not made: "skipped"; so is an
 *   instantiate while there is one.
 *
 *     instantiate NAME TYPE GUID LOGGER  fmi2Instantiate(NAME, TYPE (0 ModelExchange,
 *                                        1 CoSimulation), GUID, "file://<abs FMU_DIR>/resources"
 *                                        (percent-encoded as Python's Path.as_uri), callbacks,
 *                                        visible 0, loggingOn 0). GUID "GUID" is the FMU's own
 *                                        (read from modelDescription.xml); LOGGER 0: callbacks
 *                                        without a logger (NULL), 1: with one.
 *     setup_experiment TOLDEF TOL START STOPDEF STOP
 *     enter_init | exit_init | terminate | reset | cancel_step
 *     do_step T H NOSETPRIOR
 *     set_real N VR VALUE ... (N pairs)      get_real N VR ...
 *     set_integer N VR INT ...               get_integer N VR ...
 *     set_boolean N VR 0|1 ...               get_boolean N VR ...
 *     set_string N VR TOKEN ...              get_string N VR ...
 *     get_state SLOT                         fmi2GetFMUstate(c, &slots[SLOT]), SLOT 0..7
 *     set_state SLOT                         fmi2SetFMUstate(c, slots[SLOT]) (NULL if empty)
 *     free_state SLOT                        fmi2FreeFMUstate(c, &slots[SLOT])
 *     serialize SLOT BLOB                    fmi2SerializedFMUstateSize(c, slots[SLOT], &size),
 *                                            then fmi2SerializeFMUstate into a new buffer of
 *                                            that size; stored as blobs[BLOB] (0..7) only if
 *                                            both succeed (fmi2OK or fmi2Warning)
 *     deserialize BLOB SLOT                  fmi2DeSerializeFMUstate(c, blobs[BLOB], its size,
 *                                            &slots[SLOT]) (NULL, 0 if there is no such blob)
 *     corrupt BLOB OFFSET BYTE               blobs[BLOB][OFFSET % size] = BYTE (host only)
 *     free_instance                          fmi2FreeInstance(c); the slots are forgotten (a
 *                                            state never outlives its instance), blobs are kept
 *     set_debug_logging ON N CATEGORY ...
 *     get_status KIND | get_real_status KIND | get_integer_status KIND
 *         | get_boolean_status KIND | get_string_status KIND     (fmi2StatusKind 0..3)
 *     set_real_input_derivatives N VR ORDER VALUE ... (N triples)
 *     get_real_output_derivatives N VR ORDER ... (N pairs)
 *     get_directional_derivative NU VRU ... NK VRK ... DVK ... (NK seeds)
 *     get_types_platform | get_version       (need no instance)
 *
 *   Transcript on stdout, one line per call, in order, flushed after each line:
 *     <index> <call> <result> [values]
 *   <result>: the fmi2Status name (fmi2OK ... fmi2Pending, "status(<n>)" for anything else);
 *   for instantiate "ok-ptr" or "NULL"; "skipped" (no instance); "void" for free_instance;
 *   "ok" or "empty" (no such blob, or size 0) for corrupt; the text for get_types_platform and
 *   get_version. Values, printed only when the call returned fmi2OK or fmi2Warning: get_real,
 *   get_real_output_derivatives, get_directional_derivative and get_real_status "%.17g" (NaN as
 *   "nan", whatever its sign); integers and booleans decimal; strings as tokens (see above;
 *   bytes <= ' ', >= 0x7f, '%' and '"' escaped). get_state, free_state and deserialize print
 *   the slot afterwards ("ptr" or "null", whatever the status); serialize prints the size
 *   (after the size query succeeded; the status is then the serialize call's; a size above
 *   1 GiB is not allocated: result "toolarge" and the size).
 *   After the last call the live instance (if any) is freed and "end" is printed.
 *   stderr: "TIME <index> <seconds>" (wall time of the FMI call(s) of that line), the log
 *   messages as above.
 *   Exit status: 0 when every line was replayed (whatever the FMU returned); 1 usage, loading
 *   or file error.
 */

#define _GNU_SOURCE
#ifdef _WIN32
/* win64 (cross-compiled with mingw-w64, run under Wine by tests/test_native_fmu.py): the few
   POSIX calls this master makes, on the Win32 API; the FMU is binaries/win64/<id>.dll. */
#include <windows.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/types.h>
#define RTLD_NOW 0
#define RTLD_LOCAL 0
#define PLATFORM_DIR "win64"
#define LIBRARY_SUFFIX ".dll"
static void *dlopen(const char *path, int flags) { (void)flags; return (void *)LoadLibraryA(path); }
static void *dlsym(void *lib, const char *name) { return (void *)GetProcAddress((HMODULE)lib, name); }
static int dlclose(void *lib) { return FreeLibrary((HMODULE)lib) ? 0 : -1; }
static const char *dlerror(void)
{
    static char text[64];
    snprintf(text, sizeof text, "Win32 error %lu", (unsigned long)GetLastError());
    return text;
}
static char *realpath(const char *path, char *out)
{
    if (!_fullpath(out, path, 4096)) return NULL;
    for (char *c = out; *c; c++)
        if (*c == '\\') *c = '/';
    return out;
}
static char *strndup(const char *s, size_t n)
{
    size_t k = strnlen(s, n);
    char *out = malloc(k + 1);
    if (out) {
        memcpy(out, s, k);
        out[k] = '\0';
    }
    return out;
}
static ssize_t getline(char **line, size_t *cap, FILE *f)
{
    size_t k = 0;
    int c;
    if (!*line || !*cap) {
        *cap = 256;
        if (!(*line = malloc(*cap))) return -1;
    }
    while ((c = fgetc(f)) != EOF) {
        if (k + 2 > *cap) {
            char *bigger = realloc(*line, *cap * 2);
            if (!bigger) return -1;
            *line = bigger;
            *cap *= 2;
        }
        (*line)[k++] = (char)c;
        if (c == '\n') break;
    }
    if (k == 0) return -1;
    (*line)[k] = '\0';
    return (ssize_t)k;
}
#else
#include <dlfcn.h>
#define PLATFORM_DIR "linux64"
#define LIBRARY_SUFFIX ".so"
#endif
#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

/* The FMI 2.0 types this master needs (ABI of fmi2TypesPlatform.h / fmi2FunctionTypes.h). */
typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Boolean;
typedef const char *fmi2String;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String,
                                   fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

typedef fmi2Component (*InstantiateFn)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                       const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
typedef void (*FreeInstanceFn)(fmi2Component);
typedef fmi2Status (*SetupExperimentFn)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real,
                                        fmi2Boolean, fmi2Real);
typedef fmi2Status (*ComponentFn)(fmi2Component);
typedef fmi2Status (*RealArrayFn)(fmi2Component, const fmi2ValueReference *, size_t, fmi2Real *);
typedef fmi2Status (*SetRealFn)(fmi2Component, const fmi2ValueReference *, size_t,
                                const fmi2Real *);
typedef fmi2Status (*DoStepFn)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);

#define MAX_FMUS 8
#define MAX_VALUES 64
#define MAX_INSTANCES 64

typedef struct {
    const char *dir, *id, *guid;
    void *lib;
    InstantiateFn instantiate;
    FreeInstanceFn free_instance;
    SetupExperimentFn setup_experiment;
    ComponentFn enter_init, exit_init, terminate, reset;
    RealArrayFn get_real;
    SetRealFn set_real;
    DoStepFn do_step;
} Fmu;

typedef struct {
    Fmu *fmu;
    fmi2Component c;
    char name[32];
} Instance;

/* The -i input file: nin value references, nrows rows of nin values each. */
typedef struct {
    fmi2ValueReference vr[MAX_VALUES];
    int nin;
    long nrows;
    fmi2Real *values;
} Inputs;

static const char *STATUS_NAMES[] = {"fmi2OK", "fmi2Warning", "fmi2Discard",
                                     "fmi2Error", "fmi2Fatal", "fmi2Pending"};
static int quiet_ok = 0;

static const char *status_name(fmi2Status s)
{
    return (s >= fmi2OK && s <= fmi2Pending) ? STATUS_NAMES[s] : "unknown-status";
}

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    char buf[4096];
    va_list ap;
    (void)env;
    if (quiet_ok && status == fmi2OK) return;
    va_start(ap, message);
    vsnprintf(buf, sizeof buf, message ? message : "", ap);
    va_end(ap);
    fprintf(stderr, "LOG %s %s [%s] %s\n", instance ? instance : "?", status_name(status),
            category ? category : "", buf);
}

static int check(const char *fn, Instance *in, fmi2Status s)
{
    if (s == fmi2OK || s == fmi2Warning) return 0;
    fprintf(stderr, "CALL %s %s returned %s\n", fn, in->name, status_name(s));
    return s == fmi2Error ? 3 : 2;
}

static void *load_symbol(Fmu *f, const char *name)
{
    void *p = dlsym(f->lib, name);
    if (!p) fprintf(stderr, "fmi_host: %s: missing symbol %s\n", f->id, name);
    return p;
}

static int load_fmu(Fmu *f)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/binaries/" PLATFORM_DIR "/%s" LIBRARY_SUFFIX, f->dir, f->id);
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) {
        fprintf(stderr, "fmi_host: dlopen failed: %s\n", dlerror());
        return 1;
    }
    if (!(f->instantiate = (InstantiateFn)load_symbol(f, "fmi2Instantiate"))) return 1;
    if (!(f->free_instance = (FreeInstanceFn)load_symbol(f, "fmi2FreeInstance"))) return 1;
    if (!(f->setup_experiment = (SetupExperimentFn)load_symbol(f, "fmi2SetupExperiment")))
        return 1;
    if (!(f->enter_init = (ComponentFn)load_symbol(f, "fmi2EnterInitializationMode"))) return 1;
    if (!(f->exit_init = (ComponentFn)load_symbol(f, "fmi2ExitInitializationMode"))) return 1;
    if (!(f->terminate = (ComponentFn)load_symbol(f, "fmi2Terminate"))) return 1;
    if (!(f->reset = (ComponentFn)load_symbol(f, "fmi2Reset"))) return 1;
    if (!(f->get_real = (RealArrayFn)load_symbol(f, "fmi2GetReal"))) return 1;
    if (!(f->set_real = (SetRealFn)load_symbol(f, "fmi2SetReal"))) return 1;
    if (!(f->do_step = (DoStepFn)load_symbol(f, "fmi2DoStep"))) return 1;
    return 0;
}

static int parse_assignment(const char *s, fmi2ValueReference *vr, fmi2Real *value)
{
    char *end;
    unsigned long v = strtoul(s, &end, 10);
    if (end == s || *end != '=') return 1;
    *vr = (fmi2ValueReference)v;
    *value = strtod(end + 1, NULL);
    return 0;
}

/* Reads the -i file (see the top). Returns 0, or 1 with the reason on stderr. */
static int read_inputs(const char *path, Inputs *in)
{
    FILE *f = fopen(path, "r");
    char *line = NULL, *tok, *save = NULL, *end;
    size_t cap = 0;
    long allocated = 0;
    if (!f) { perror(path); return 1; }
    memset(in, 0, sizeof *in);
    if (getline(&line, &cap, f) < 0 || strncmp(line, "time", 4)) {
        fprintf(stderr, "fmi_host: %s: the first line must be \"time,VR,...\"\n", path);
        fclose(f);
        free(line);
        return 1;
    }
    strtok_r(line, ",\r\n", &save);
    while ((tok = strtok_r(NULL, ",\r\n", &save))) {
        if (in->nin >= MAX_VALUES) {
            fprintf(stderr, "fmi_host: %s: more than %d value references\n", path, MAX_VALUES);
            fclose(f);
            free(line);
            return 1;
        }
        in->vr[in->nin++] = (fmi2ValueReference)strtoul(tok, NULL, 10);
    }
    while (getline(&line, &cap, f) >= 0) {
        if (line[0] == '\n' || line[0] == '\0') continue;
        if (in->nrows == allocated) {
            allocated = allocated ? 2 * allocated : 1024;
            in->values = realloc(in->values, (size_t)allocated * in->nin * sizeof(fmi2Real) + 1);
            if (!in->values) { fprintf(stderr, "fmi_host: out of memory\n"); exit(1); }
        }
        save = NULL;
        strtok_r(line, ",\r\n", &save); /* the time column */
        for (int k = 0; k < in->nin; k++) {
            tok = strtok_r(NULL, ",\r\n", &save);
            double v = tok ? strtod(tok, &end) : 0.0;
            if (!tok || end == tok) {
                fprintf(stderr, "fmi_host: %s: data line %ld has fewer than %d values\n", path,
                        in->nrows + 1, in->nin);
                fclose(f);
                free(line);
                return 1;
            }
            in->values[in->nrows * in->nin + k] = v;
        }
        in->nrows++;
    }
    fclose(f);
    free(line);
    return 0;
}

static void usage(void)
{
    fprintf(stderr, "usage: fmi_host [-o VR,..] [-n N] [-i FILE] [-f DIR:ID:GUID]... [-r VR=VALUE]... "
                    "[-k] [-b N] [-q] FMU_DIR MODEL_IDENTIFIER GUID STOP_TIME STEP OUT_CSV "
                    "[VR=VALUE ...]\n");
}

/* Sets start values, initializes every instance. Returns 0 or an exit code. */
static int initialize(Instance *ins, int nins, const fmi2ValueReference *svr,
                      const fmi2Real *sval, int nset)
{
    int rc;
    for (int i = 0; i < nins; i++) {
        Instance *in = &ins[i];
        if ((rc = check("fmi2SetupExperiment", in,
                        in->fmu->setup_experiment(in->c, 0, 0.0, 0.0, 0, 0.0))))
            return rc;
        for (int k = 0; k < nset; k++)
            if ((rc = check("fmi2SetReal", in, in->fmu->set_real(in->c, &svr[k], 1, &sval[k]))))
                return rc;
        if ((rc = check("fmi2EnterInitializationMode", in, in->fmu->enter_init(in->c))))
            return rc;
        if ((rc = check("fmi2ExitInitializationMode", in, in->fmu->exit_init(in->c)))) return rc;
    }
    return 0;
}

static int record(FILE *csv, double t, Instance *ins, int nins, const fmi2ValueReference *ovr,
                  int nout)
{
    fmi2Real values[MAX_VALUES];
    int rc;
    fprintf(csv, "%.17g", t);
    for (int i = 0; i < nins; i++) {
        if (nout == 0) continue;
        if ((rc = check("fmi2GetReal", &ins[i], ins[i].fmu->get_real(ins[i].c, ovr, nout, values))))
            return rc;
        for (int k = 0; k < nout; k++) fprintf(csv, ",%.17g", values[k]);
    }
    fprintf(csv, "\n");
    return 0;
}

/* One complete run: initialize, record, step to stop_time. Returns 0 or an exit code. */
static int simulate(FILE *csv, Instance *ins, int nins, const fmi2ValueReference *svr,
                    const fmi2Real *sval, int nset, const fmi2ValueReference *ovr, int nout,
                    double stop, double step, const Inputs *inputs)
{
    int rc;
    long nsteps = (long)(stop / step + 0.5);
    fprintf(csv, "time");
    for (int i = 0; i < nins; i++)
        for (int k = 0; k < nout; k++) {
            if (nins == 1)
                fprintf(csv, ",%u", ovr[k]);
            else
                fprintf(csv, ",%d:%u", i, ovr[k]);
        }
    fprintf(csv, "\n");
    if ((rc = initialize(ins, nins, svr, sval, nset))) return rc;
    if ((rc = record(csv, 0.0, ins, nins, ovr, nout))) return rc;
    for (long n = 0; n < nsteps; n++) {
        /* communication points n * step, no accumulated rounding (as fmpy does) */
        double t = n * step, t_next = (n + 1) * step;
        if (inputs && n < inputs->nrows)
            for (int i = 0; i < nins; i++)
                if ((rc = check("fmi2SetReal", &ins[i],
                                ins[i].fmu->set_real(ins[i].c, inputs->vr, inputs->nin,
                                                     &inputs->values[n * inputs->nin]))))
                    return rc;
        for (int i = 0; i < nins; i++)
            if ((rc = check("fmi2DoStep", &ins[i],
                            ins[i].fmu->do_step(ins[i].c, t, t_next - t, 1))))
                return rc;
        if ((rc = record(csv, t_next, ins, nins, ovr, nout))) return rc;
    }
    for (int i = 0; i < nins; i++)
        if ((rc = check("fmi2Terminate", &ins[i], ins[i].fmu->terminate(ins[i].c)))) return rc;
    return 0;
}

/* ------------------------------------------------------------------------------------------ */
/* Replay mode: fmi_host --replay SEQUENCE_FILE FMU_DIR MODEL_IDENTIFIER (see the top).         */

typedef int fmi2Integer;
typedef char fmi2Byte;
typedef void *fmi2FMUstate;
typedef int fmi2StatusKind;

typedef struct {
    const char *(*GetTypesPlatform)(void);
    const char *(*GetVersion)(void);
    fmi2Status (*SetDebugLogging)(fmi2Component, fmi2Boolean, size_t, const fmi2String[]);
    InstantiateFn Instantiate;
    FreeInstanceFn FreeInstance;
    SetupExperimentFn SetupExperiment;
    ComponentFn EnterInitializationMode, ExitInitializationMode, Terminate, Reset, CancelStep;
    RealArrayFn GetReal;
    fmi2Status (*GetInteger)(fmi2Component, const fmi2ValueReference[], size_t, fmi2Integer[]);
    fmi2Status (*GetBoolean)(fmi2Component, const fmi2ValueReference[], size_t, fmi2Boolean[]);
    fmi2Status (*GetString)(fmi2Component, const fmi2ValueReference[], size_t, fmi2String[]);
    SetRealFn SetReal;
    fmi2Status (*SetInteger)(fmi2Component, const fmi2ValueReference[], size_t,
                             const fmi2Integer[]);
    fmi2Status (*SetBoolean)(fmi2Component, const fmi2ValueReference[], size_t,
                             const fmi2Boolean[]);
    fmi2Status (*SetString)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2String[]);
    fmi2Status (*GetFMUstate)(fmi2Component, fmi2FMUstate *);
    fmi2Status (*SetFMUstate)(fmi2Component, fmi2FMUstate);
    fmi2Status (*FreeFMUstate)(fmi2Component, fmi2FMUstate *);
    fmi2Status (*SerializedFMUstateSize)(fmi2Component, fmi2FMUstate, size_t *);
    fmi2Status (*SerializeFMUstate)(fmi2Component, fmi2FMUstate, fmi2Byte[], size_t);
    fmi2Status (*DeSerializeFMUstate)(fmi2Component, const fmi2Byte[], size_t, fmi2FMUstate *);
    fmi2Status (*GetDirectionalDerivative)(fmi2Component, const fmi2ValueReference[], size_t,
                                           const fmi2ValueReference[], size_t, const fmi2Real[],
                                           fmi2Real[]);
    fmi2Status (*SetRealInputDerivatives)(fmi2Component, const fmi2ValueReference[], size_t,
                                          const fmi2Integer[], const fmi2Real[]);
    fmi2Status (*GetRealOutputDerivatives)(fmi2Component, const fmi2ValueReference[], size_t,
                                           const fmi2Integer[], fmi2Real[]);
    DoStepFn DoStep;
    fmi2Status (*GetStatus)(fmi2Component, fmi2StatusKind, fmi2Status *);
    fmi2Status (*GetRealStatus)(fmi2Component, fmi2StatusKind, fmi2Real *);
    fmi2Status (*GetIntegerStatus)(fmi2Component, fmi2StatusKind, fmi2Integer *);
    fmi2Status (*GetBooleanStatus)(fmi2Component, fmi2StatusKind, fmi2Boolean *);
    fmi2Status (*GetStringStatus)(fmi2Component, fmi2StatusKind, fmi2String *);
} ReplayApi;

#define REPLAY_SLOTS 8
#define REPLAY_MAX_N 100000

typedef struct {
    char *data;
    size_t size;
    int present;
} Blob;

static struct {
    const char *file;
    long line_no;
    char *save;     /* strtok_r state of the current line */
    int index;      /* call index */
    char call[64];  /* name of the current call */
} rp;

static void replay_fail(const char *what)
{
    fprintf(stderr, "fmi_host: %s:%ld: %s\n", rp.file, rp.line_no, what);
    exit(1);
}

static const char *next_token(void)
{
    const char *t = strtok_r(NULL, " \t\r\n", &rp.save);
    if (!t) replay_fail("missing field");
    return t;
}

static unsigned long long parse_unsigned(const char *t, unsigned long long max)
{
    char *end;
    errno = 0;
    unsigned long long v = strtoull(t, &end, 10);
    if (end == t || *end || t[0] == '-' || errno || v > max) replay_fail("bad unsigned number");
    return v;
}

static long long parse_signed(const char *t, long long min, long long max)
{
    char *end;
    errno = 0;
    long long v = strtoll(t, &end, 10);
    if (end == t || *end || errno || v < min || v > max) replay_fail("bad integer");
    return v;
}

static double parse_real(const char *t)
{
    char *end;
    double v = strtod(t, &end);
    if (end == t || *end) replay_fail("bad real");
    return v;
}

static unsigned next_u(unsigned long long max) { return (unsigned)parse_unsigned(next_token(), max); }
static fmi2ValueReference next_vr(void) { return (fmi2ValueReference)parse_unsigned(next_token(), 4294967295ull); }
static double next_real(void) { return parse_real(next_token()); }
static int next_int(void) { return (int)parse_signed(next_token(), -2147483648ll, 2147483647ll); }
static size_t next_n(void) { return (size_t)parse_unsigned(next_token(), REPLAY_MAX_N); }

static void *xcalloc(size_t n, size_t size)
{
    void *p = calloc(n ? n : 1, size ? size : 1);
    if (!p) replay_fail("out of memory");
    return p;
}

static int hexdigit(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* A string token: "-" NULL, "\"\"" empty, else %XX-decoded text (malloc'ed). */
static char *decode_token(const char *t)
{
    if (!strcmp(t, "-")) return NULL;
    if (!strcmp(t, "\"\"")) return strdup("");
    size_t n = strlen(t), k = 0;
    char *out = xcalloc(n + 1, 1);
    for (size_t i = 0; i < n; i++) {
        if (t[i] == '%' && i + 2 < n && hexdigit(t[i + 1]) >= 0 && hexdigit(t[i + 2]) >= 0) {
            out[k++] = (char)(hexdigit(t[i + 1]) * 16 + hexdigit(t[i + 2]));
            i += 2;
        } else {
            out[k++] = t[i];
        }
    }
    out[k] = '\0';
    return out;
}

static void print_token(const char *s)
{
    if (!s) { fputs(" -", stdout); return; }
    if (!*s) { fputs(" \"\"", stdout); return; }
    if (!strcmp(s, "-")) { fputs(" %2D", stdout); return; }
    fputc(' ', stdout);
    for (const unsigned char *p = (const unsigned char *)s; *p; p++) {
        if (*p <= ' ' || *p >= 0x7f || *p == '%' || *p == '"')
            printf("%%%02X", *p);
        else
            fputc(*p, stdout);
    }
}

static void print_real(double v)
{
    if (isnan(v))
        fputs(" nan", stdout);
    else
        printf(" %.17g", v);
}

static int values_valid(fmi2Status s) { return s == fmi2OK || s == fmi2Warning; }

static void begin_line(const char *result)
{
    printf("%d %s %s", rp.index, rp.call, result);
}

static void begin_status(fmi2Status s)
{
    if (s >= fmi2OK && s <= fmi2Pending)
        begin_line(STATUS_NAMES[s]);
    else
        printf("%d %s status(%d)", rp.index, rp.call, (int)s);
}

static void end_line(void)
{
    fputc('\n', stdout);
    fflush(stdout);
}

static struct timespec call_t0;
static void tic(void) { clock_gettime(CLOCK_MONOTONIC, &call_t0); }
static void toc(void)
{
    struct timespec t1;
    clock_gettime(CLOCK_MONOTONIC, &t1);
    fprintf(stderr, "TIME %d %.6f\n", rp.index,
            (t1.tv_sec - call_t0.tv_sec) + 1e-9 * (t1.tv_nsec - call_t0.tv_nsec));
    fflush(stderr);
}

#define API_SYM(field, name)                                                                   \
    do {                                                                                       \
        *(void **)(&api->field) = dlsym(lib, name);                                            \
        if (!api->field) {                                                                     \
            fprintf(stderr, "fmi_host: %s: missing symbol %s\n", id, name);                    \
            return 1;                                                                          \
        }                                                                                      \
    } while (0)

static int load_api(void *lib, const char *id, ReplayApi *api)
{
    API_SYM(GetTypesPlatform, "fmi2GetTypesPlatform");
    API_SYM(GetVersion, "fmi2GetVersion");
    API_SYM(SetDebugLogging, "fmi2SetDebugLogging");
    API_SYM(Instantiate, "fmi2Instantiate");
    API_SYM(FreeInstance, "fmi2FreeInstance");
    API_SYM(SetupExperiment, "fmi2SetupExperiment");
    API_SYM(EnterInitializationMode, "fmi2EnterInitializationMode");
    API_SYM(ExitInitializationMode, "fmi2ExitInitializationMode");
    API_SYM(Terminate, "fmi2Terminate");
    API_SYM(Reset, "fmi2Reset");
    API_SYM(GetReal, "fmi2GetReal");
    API_SYM(GetInteger, "fmi2GetInteger");
    API_SYM(GetBoolean, "fmi2GetBoolean");
    API_SYM(GetString, "fmi2GetString");
    API_SYM(SetReal, "fmi2SetReal");
    API_SYM(SetInteger, "fmi2SetInteger");
    API_SYM(SetBoolean, "fmi2SetBoolean");
    API_SYM(SetString, "fmi2SetString");
    API_SYM(GetFMUstate, "fmi2GetFMUstate");
    API_SYM(SetFMUstate, "fmi2SetFMUstate");
    API_SYM(FreeFMUstate, "fmi2FreeFMUstate");
    API_SYM(SerializedFMUstateSize, "fmi2SerializedFMUstateSize");
    API_SYM(SerializeFMUstate, "fmi2SerializeFMUstate");
    API_SYM(DeSerializeFMUstate, "fmi2DeSerializeFMUstate");
    API_SYM(GetDirectionalDerivative, "fmi2GetDirectionalDerivative");
    API_SYM(SetRealInputDerivatives, "fmi2SetRealInputDerivatives");
    API_SYM(GetRealOutputDerivatives, "fmi2GetRealOutputDerivatives");
    API_SYM(DoStep, "fmi2DoStep");
    API_SYM(CancelStep, "fmi2CancelStep");
    API_SYM(GetStatus, "fmi2GetStatus");
    API_SYM(GetRealStatus, "fmi2GetRealStatus");
    API_SYM(GetIntegerStatus, "fmi2GetIntegerStatus");
    API_SYM(GetBooleanStatus, "fmi2GetBooleanStatus");
    API_SYM(GetStringStatus, "fmi2GetStringStatus");
    return 0;
}

/* The guid="..." attribute of FMU_DIR/modelDescription.xml (malloc'ed), NULL if not found. */
static char *read_guid(const char *dir)
{
    char path[4200];
    snprintf(path, sizeof path, "%s/modelDescription.xml", dir);
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    static char text[1 << 16];
    size_t n = fread(text, 1, sizeof text - 1, f);
    fclose(f);
    text[n] = '\0';
    for (char *p = strstr(text, "guid"); p; p = strstr(p + 1, "guid")) {
        char *q = p + 4;
        while (*q == ' ') q++;
        if (*q != '=') continue;
        q++;
        while (*q == ' ') q++;
        if (*q != '"' && *q != '\'') continue;
        char quote = *q++, *end = strchr(q, quote);
        if (!end) return NULL;
        return strndup(q, (size_t)(end - q));
    }
    return NULL;
}

/* "file://" + path, percent-encoded like Python's pathlib.Path.as_uri(). */
static void file_uri(const char *path, char *out, size_t n)
{
    size_t k = (size_t)snprintf(out, n, path[0] == '/' ? "file://" : "file:///"); /* C:/... */
    for (const unsigned char *p = (const unsigned char *)path; *p && k + 4 < n; p++) {
        unsigned char c = *p;
        if ((c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') ||
            c == '_' || c == '.' || c == '-' || c == '~' || c == '/')
            out[k++] = (char)c;
        else
            k += (size_t)snprintf(out + k, n - k, "%%%02X", c);
    }
    out[k] = '\0';
}

static int replay_main(int argc, char **argv)
{
    if (argc != 3) {
        fprintf(stderr, "usage: fmi_host --replay SEQUENCE_FILE FMU_DIR MODEL_IDENTIFIER\n");
        return 1;
    }
    const char *seq_path = argv[0], *dir_arg = argv[1], *id = argv[2];
    char dir[4096], path[4200], uri[13000];
    if (!realpath(dir_arg, dir)) { perror(dir_arg); return 1; }
    snprintf(path, sizeof path, "%s/binaries/" PLATFORM_DIR "/%s" LIBRARY_SUFFIX, dir, id);
    char resources[4200];
    snprintf(resources, sizeof resources, "%s/resources", dir);
    file_uri(resources, uri, sizeof uri);
    char *guid = read_guid(dir);
    if (!guid) { fprintf(stderr, "fmi_host: no guid in %s/modelDescription.xml\n", dir); return 1; }
    FILE *seq = fopen(seq_path, "r");
    if (!seq) { perror(seq_path); return 1; }
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "fmi_host: dlopen failed: %s\n", dlerror()); return 1; }
    ReplayApi api_, *api = &api_;
    if (load_api(lib, id, api)) return 1;

    static fmi2CallbackFunctions with_logger = {logger, calloc, free, NULL, NULL};
    static fmi2CallbackFunctions without_logger = {NULL, calloc, free, NULL, NULL};
    fmi2Component c = NULL;
    fmi2FMUstate slots[REPLAY_SLOTS] = {0};
    Blob blobs[REPLAY_SLOTS];
    memset(blobs, 0, sizeof blobs);
    char *line = NULL;
    size_t cap = 0;
    rp.file = seq_path;
    rp.index = 0;
    setvbuf(stdout, NULL, _IOFBF, 1 << 16);

    while (getline(&line, &cap, seq) >= 0) {
        rp.line_no++;
        char *first = strtok_r(line, " \t\r\n", &rp.save);
        if (!first || first[0] == '#') continue;
        snprintf(rp.call, sizeof rp.call, "%s", first);
        const char *cmd = rp.call;
        int needs_instance = strcmp(cmd, "instantiate") && strcmp(cmd, "corrupt") &&
                             strcmp(cmd, "get_types_platform") && strcmp(cmd, "get_version");
        if (needs_instance && !c) {
            /* not made, not parsed further */
            begin_line("skipped");
            end_line();
            rp.index++;
            continue;
        }
        fmi2Status s = fmi2OK;
        if (!strcmp(cmd, "instantiate")) {
            char *name = decode_token(next_token());
            unsigned type = next_u(1);
            const char *g = next_token();
            char *gv = strcmp(g, "GUID") ? decode_token(g) : strdup(guid);
            unsigned with_log = next_u(1);
            if (c) {
                begin_line("skipped");
            } else {
                tic();
                c = api->Instantiate(name, (fmi2Type)type, gv, uri,
                                     with_log ? &with_logger : &without_logger, 0, 0);
                toc();
                begin_line(c ? "ok-ptr" : "NULL");
            }
            free(name);
            free(gv);
        } else if (!strcmp(cmd, "setup_experiment")) {
            unsigned tol_def = next_u(1);
            double tol = next_real(), start = next_real();
            unsigned stop_def = next_u(1);
            double stop = next_real();
            tic();
            s = api->SetupExperiment(c, tol_def, tol, start, stop_def, stop);
            toc();
            begin_status(s);
        } else if (!strcmp(cmd, "enter_init") || !strcmp(cmd, "exit_init") ||
                   !strcmp(cmd, "terminate") || !strcmp(cmd, "reset") ||
                   !strcmp(cmd, "cancel_step")) {
            ComponentFn fn = !strcmp(cmd, "enter_init")  ? api->EnterInitializationMode
                             : !strcmp(cmd, "exit_init") ? api->ExitInitializationMode
                             : !strcmp(cmd, "terminate") ? api->Terminate
                             : !strcmp(cmd, "reset")     ? api->Reset
                                                         : api->CancelStep;
            tic();
            s = fn(c);
            toc();
            begin_status(s);
        } else if (!strcmp(cmd, "do_step")) {
            double t = next_real(), h = next_real();
            unsigned prior = next_u(1);
            tic();
            s = api->DoStep(c, t, h, prior);
            toc();
            begin_status(s);
        } else if (!strncmp(cmd, "set_", 4) &&
                   (!strcmp(cmd + 4, "real") || !strcmp(cmd + 4, "integer") ||
                    !strcmp(cmd + 4, "boolean") || !strcmp(cmd + 4, "string"))) {
            size_t n = next_n();
            fmi2ValueReference *vr = xcalloc(n, sizeof *vr);
            fmi2Real *rv = xcalloc(n, sizeof *rv);
            fmi2Integer *iv = xcalloc(n, sizeof *iv);
            char **sv = xcalloc(n, sizeof *sv);
            for (size_t k = 0; k < n; k++) {
                vr[k] = next_vr();
                if (cmd[4] == 'r') rv[k] = next_real();
                else if (cmd[4] == 'i') iv[k] = next_int();
                else if (cmd[4] == 'b') iv[k] = (int)next_u(1);
                else sv[k] = decode_token(next_token());
            }
            tic();
            if (cmd[4] == 'r') s = api->SetReal(c, vr, n, rv);
            else if (cmd[4] == 'i') s = api->SetInteger(c, vr, n, iv);
            else if (cmd[4] == 'b') s = api->SetBoolean(c, vr, n, iv);
            else s = api->SetString(c, vr, n, (const fmi2String *)sv);
            toc();
            begin_status(s);
            for (size_t k = 0; k < n; k++) free(sv[k]);
            free(vr); free(rv); free(iv); free(sv);
        } else if (!strncmp(cmd, "get_", 4) &&
                   (!strcmp(cmd + 4, "real") || !strcmp(cmd + 4, "integer") ||
                    !strcmp(cmd + 4, "boolean") || !strcmp(cmd + 4, "string"))) {
            size_t n = next_n();
            fmi2ValueReference *vr = xcalloc(n, sizeof *vr);
            fmi2Real *rv = xcalloc(n, sizeof *rv);
            fmi2Integer *iv = xcalloc(n, sizeof *iv);
            fmi2String *sv = xcalloc(n, sizeof *sv);
            for (size_t k = 0; k < n; k++) vr[k] = next_vr();
            tic();
            if (cmd[4] == 'r') s = api->GetReal(c, vr, n, rv);
            else if (cmd[4] == 'i') s = api->GetInteger(c, vr, n, iv);
            else if (cmd[4] == 'b') s = api->GetBoolean(c, vr, n, iv);
            else s = api->GetString(c, vr, n, sv);
            toc();
            begin_status(s);
            if (values_valid(s))
                for (size_t k = 0; k < n; k++) {
                    if (cmd[4] == 'r') print_real(rv[k]);
                    else if (cmd[4] == 's') print_token(sv[k]);
                    else printf(" %d", iv[k]);
                }
            free(vr); free(rv); free(iv); free(sv);
        } else if (!strcmp(cmd, "get_state") || !strcmp(cmd, "set_state") ||
                   !strcmp(cmd, "free_state")) {
            unsigned k = next_u(REPLAY_SLOTS - 1);
            tic();
            if (cmd[0] == 'g') s = api->GetFMUstate(c, &slots[k]);
            else if (cmd[0] == 's') s = api->SetFMUstate(c, slots[k]);
            else s = api->FreeFMUstate(c, &slots[k]);
            toc();
            begin_status(s);
            if (cmd[0] != 's') fputs(slots[k] ? " ptr" : " null", stdout);
        } else if (!strcmp(cmd, "serialize")) {
            unsigned k = next_u(REPLAY_SLOTS - 1), b = next_u(REPLAY_SLOTS - 1);
            size_t size = 0;
            tic();
            s = api->SerializedFMUstateSize(c, slots[k], &size);
            if (values_valid(s) && size <= ((size_t)1 << 30)) {
                char *data = xcalloc(size, 1);
                s = api->SerializeFMUstate(c, slots[k], data, size);
                toc();
                begin_status(s);
                printf(" %zu", size);
                if (values_valid(s)) {
                    free(blobs[b].data);
                    blobs[b].data = data;
                    blobs[b].size = size;
                    blobs[b].present = 1;
                } else {
                    free(data);
                }
            } else {
                toc();
                if (values_valid(s)) {
                    begin_line("toolarge");
                    printf(" %zu", size);
                } else {
                    begin_status(s);
                }
            }
        } else if (!strcmp(cmd, "deserialize")) {
            unsigned b = next_u(REPLAY_SLOTS - 1), k = next_u(REPLAY_SLOTS - 1);
            tic();
            s = api->DeSerializeFMUstate(c, blobs[b].present ? blobs[b].data : NULL,
                                         blobs[b].present ? blobs[b].size : 0, &slots[k]);
            toc();
            begin_status(s);
            fputs(slots[k] ? " ptr" : " null", stdout);
        } else if (!strcmp(cmd, "corrupt")) {
            unsigned b = next_u(REPLAY_SLOTS - 1);
            unsigned long long offset = parse_unsigned(next_token(), ~0ull);
            unsigned byte = next_u(255);
            if (blobs[b].present && blobs[b].size > 0) {
                blobs[b].data[offset % blobs[b].size] = (char)byte;
                begin_line("ok");
            } else {
                begin_line("empty");
            }
        } else if (!strcmp(cmd, "free_instance")) {
            tic();
            api->FreeInstance(c);
            toc();
            c = NULL;
            memset(slots, 0, sizeof slots);
            begin_line("void");
        } else if (!strcmp(cmd, "set_debug_logging")) {
            unsigned on = next_u(1);
            size_t n = next_n();
            char **cats = xcalloc(n, sizeof *cats);
            for (size_t k = 0; k < n; k++) cats[k] = decode_token(next_token());
            tic();
            s = api->SetDebugLogging(c, on, n, (const fmi2String *)cats);
            toc();
            begin_status(s);
            for (size_t k = 0; k < n; k++) free(cats[k]);
            free(cats);
        } else if (!strcmp(cmd, "get_status") || !strcmp(cmd, "get_real_status") ||
                   !strcmp(cmd, "get_integer_status") || !strcmp(cmd, "get_boolean_status") ||
                   !strcmp(cmd, "get_string_status")) {
            int kind = (int)next_u(3);
            fmi2Status st = fmi2OK;
            fmi2Real r = 0;
            fmi2Integer i = 0;
            fmi2String str = NULL;
            char which = cmd[4];
            tic();
            if (which == 's' && cmd[5] == 't' && cmd[6] == 'a') s = api->GetStatus(c, kind, &st);
            else if (which == 'r') s = api->GetRealStatus(c, kind, &r);
            else if (which == 'i') s = api->GetIntegerStatus(c, kind, &i);
            else if (which == 'b') s = api->GetBooleanStatus(c, kind, &i);
            else s = api->GetStringStatus(c, kind, &str);
            toc();
            begin_status(s);
            if (values_valid(s)) {
                if (which == 's' && cmd[5] == 't' && cmd[6] == 'a') printf(" %d", (int)st);
                else if (which == 'r') print_real(r);
                else if (which == 's') print_token(str);
                else printf(" %d", i);
            }
        } else if (!strcmp(cmd, "set_real_input_derivatives") ||
                   !strcmp(cmd, "get_real_output_derivatives")) {
            int set = cmd[0] == 's';
            size_t n = next_n();
            fmi2ValueReference *vr = xcalloc(n, sizeof *vr);
            fmi2Integer *order = xcalloc(n, sizeof *order);
            fmi2Real *v = xcalloc(n, sizeof *v);
            for (size_t k = 0; k < n; k++) {
                vr[k] = next_vr();
                order[k] = next_int();
                if (set) v[k] = next_real();
            }
            tic();
            s = set ? api->SetRealInputDerivatives(c, vr, n, order, v)
                    : api->GetRealOutputDerivatives(c, vr, n, order, v);
            toc();
            begin_status(s);
            if (!set && values_valid(s))
                for (size_t k = 0; k < n; k++) print_real(v[k]);
            free(vr); free(order); free(v);
        } else if (!strcmp(cmd, "get_directional_derivative")) {
            size_t nu = next_n();
            fmi2ValueReference *vu = xcalloc(nu, sizeof *vu);
            for (size_t k = 0; k < nu; k++) vu[k] = next_vr();
            size_t nk = next_n();
            fmi2ValueReference *vk = xcalloc(nk, sizeof *vk);
            for (size_t k = 0; k < nk; k++) vk[k] = next_vr();
            fmi2Real *dk = xcalloc(nk, sizeof *dk), *du = xcalloc(nu, sizeof *du);
            for (size_t k = 0; k < nk; k++) dk[k] = next_real();
            tic();
            s = api->GetDirectionalDerivative(c, vu, nu, vk, nk, dk, du);
            toc();
            begin_status(s);
            if (values_valid(s))
                for (size_t k = 0; k < nu; k++) print_real(du[k]);
            free(vu); free(vk); free(dk); free(du);
        } else if (!strcmp(cmd, "get_types_platform") || !strcmp(cmd, "get_version")) {
            tic();
            const char *text = cmd[4] == 't' ? api->GetTypesPlatform() : api->GetVersion();
            toc();
            printf("%d %s", rp.index, rp.call);
            print_token(text);
        } else {
            replay_fail("unknown call");
        }
        if (strtok_r(NULL, " \t\r\n", &rp.save)) replay_fail("extra fields");
        end_line();
        rp.index++;
    }
    free(line);
    fclose(seq);
    if (c) api->FreeInstance(c);
    for (int b = 0; b < REPLAY_SLOTS; b++) free(blobs[b].data);
    free(guid);
    fputs("end\n", stdout);
    fflush(stdout);
    return 0;
}

int main(int argc, char **argv)
{
    Fmu fmus[MAX_FMUS];
    Instance ins[MAX_INSTANCES];
    fmi2ValueReference svr[MAX_VALUES], ovr[MAX_VALUES];
    fmi2Real sval[MAX_VALUES];
    int nfmus = 1, nset = 0, nout = 0, ncopies = 1, nreset = 0, keep = 0, nins = 0;
    long bench = 0;
    char *extra[MAX_FMUS];
    int nextra = 0;
    fmi2ValueReference rvr[MAX_VALUES];
    fmi2Real rval[MAX_VALUES];
    int argi = 1, rc = 0;
    Inputs inputs;
    const char *inputs_path = NULL;

    if (argc >= 2 && !strcmp(argv[1], "--replay")) return replay_main(argc - 2, argv + 2);
    memset(fmus, 0, sizeof fmus);
    while (argi < argc && argv[argi][0] == '-' && argv[argi][1] != '\0') {
        const char *opt = argv[argi];
        const char *arg = argi + 1 < argc ? argv[argi + 1] : NULL;
        if (!strcmp(opt, "-k")) { keep = 1; argi++; continue; }
        if (!strcmp(opt, "-q")) { quiet_ok = 1; argi++; continue; }
        if (!arg) { usage(); return 1; }
        if (!strcmp(opt, "-o")) {
            char *copy = strdup(arg), *tok, *save = NULL;
            for (tok = strtok_r(copy, ",", &save); tok && nout < MAX_VALUES;
                 tok = strtok_r(NULL, ",", &save))
                ovr[nout++] = (fmi2ValueReference)strtoul(tok, NULL, 10);
            free(copy);
        } else if (!strcmp(opt, "-i")) {
            inputs_path = arg;
        } else if (!strcmp(opt, "-n")) {
            ncopies = atoi(arg);
        } else if (!strcmp(opt, "-f")) {
            if (nextra >= MAX_FMUS - 1) { usage(); return 1; }
            extra[nextra++] = strdup(arg);
        } else if (!strcmp(opt, "-r")) {
            if (nreset >= MAX_VALUES || parse_assignment(arg, &rvr[nreset], &rval[nreset])) {
                usage();
                return 1;
            }
            nreset++;
        } else if (!strcmp(opt, "-b")) {
            bench = atol(arg);
        } else {
            usage();
            return 1;
        }
        argi += 2;
    }
    if (argc - argi < 6 || ncopies < 1) { usage(); return 1; }
    fmus[0].dir = argv[argi];
    fmus[0].id = argv[argi + 1];
    fmus[0].guid = argv[argi + 2];
    double stop = strtod(argv[argi + 3], NULL);
    double step = strtod(argv[argi + 4], NULL);
    const char *out_path = argv[argi + 5];
    for (int k = argi + 6; k < argc; k++) {
        if (nset >= MAX_VALUES || parse_assignment(argv[k], &svr[nset], &sval[nset])) {
            usage();
            return 1;
        }
        nset++;
    }
    for (int e = 0; e < nextra; e++) {
        char *dir = extra[e], *id = strchr(dir, ':'), *guid = id ? strchr(id + 1, ':') : NULL;
        if (!id || !guid) { usage(); return 1; }
        *id++ = '\0';
        *guid++ = '\0';
        fmus[nfmus].dir = dir;
        fmus[nfmus].id = id;
        fmus[nfmus].guid = guid;
        nfmus++;
    }
    if (nfmus * ncopies > MAX_INSTANCES || step <= 0) { usage(); return 1; }

    for (int f = 0; f < nfmus; f++) {
        char uri[4200];
        if (load_fmu(&fmus[f])) return 1;
        snprintf(uri, sizeof uri, "%s%s/resources", fmus[f].dir[0] == '/' ? "file://" : "file:///",
                 fmus[f].dir);
        for (int k = 0; k < ncopies; k++) {
            static fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
            Instance *in = &ins[nins];
            in->fmu = &fmus[f];
            snprintf(in->name, sizeof in->name, "inst%d", nins);
            in->c = fmus[f].instantiate(in->name, fmi2CoSimulation, fmus[f].guid, uri, &callbacks,
                                        0, 0);
            if (!in->c) {
                fprintf(stderr, "CALL fmi2Instantiate %s returned NULL\n", in->name);
                return 2;
            }
            nins++;
        }
    }

    if (inputs_path && read_inputs(inputs_path, &inputs)) return 1;
    FILE *csv = fopen(out_path, "w");
    if (!csv) { perror(out_path); return 1; }
    rc = simulate(csv, ins, nins, svr, sval, nset, ovr, nout, stop, step,
                  inputs_path ? &inputs : NULL);
    if (rc == 3 && nreset > 0) {
        /* fmi2Error: reset every instance and run again with the replacement values. */
        fmi2ValueReference avr[2 * MAX_VALUES];
        fmi2Real aval[2 * MAX_VALUES];
        int n = 0;
        for (int k = 0; k < nset; k++) {
            int replaced = 0; /* a start value of a VR that -r gives is left out */
            for (int j = 0; j < nreset; j++) replaced |= rvr[j] == svr[k];
            if (!replaced) { avr[n] = svr[k]; aval[n++] = sval[k]; }
        }
        for (int k = 0; k < nreset; k++) { avr[n] = rvr[k]; aval[n++] = rval[k]; }
        rc = 0;
        for (int i = 0; i < nins && !rc; i++)
            rc = check("fmi2Reset", &ins[i], ins[i].fmu->reset(ins[i].c));
        if (!rc) {
            fprintf(stderr, "RESET all instances; running again\n");
            fclose(csv);
            csv = fopen(out_path, "w");
            rc = simulate(csv, ins, nins, avr, aval, n, ovr, nout, stop, step,
                          inputs_path ? &inputs : NULL);
        }
    }
    fclose(csv);
    if (rc == 3) rc = 2;

    if (!rc && bench > 0 && nout > 0) {
        struct timespec t0, t1;
        fmi2Real v;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (long k = 0; k < bench; k++) ins[0].fmu->get_real(ins[0].c, &ovr[0], 1, &v);
        clock_gettime(CLOCK_MONOTONIC, &t1);
        double ns = ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / bench;
        printf("bench fmi2GetReal: %.1f ns/call\n", ns);
    }

    for (int i = 0; i < nins; i++) ins[i].fmu->free_instance(ins[i].c);
    if (!keep)
        for (int f = 0; f < nfmus; f++) dlclose(fmus[f].lib);
    if (inputs_path) free(inputs.values);
    fprintf(stderr, "fmi_host: done, exit status %d\n", rc);
    return rc;
}
