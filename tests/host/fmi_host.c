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
 *   -r VR=VALUE     if a step returns fmi2Error: call fmi2Reset on every instance, apply these
 *                   values (after the VR=VALUE ones), and run the whole simulation again once;
 *                   the CSV then holds the re-run. Repeatable.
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
 */

#define _GNU_SOURCE
#include <dlfcn.h>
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
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", f->dir, f->id);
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

static void usage(void)
{
    fprintf(stderr, "usage: fmi_host [-o VR,..] [-n N] [-f DIR:ID:GUID]... [-r VR=VALUE]... "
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
                    double stop, double step)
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
        snprintf(uri, sizeof uri, "file://%s/resources", fmus[f].dir);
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

    FILE *csv = fopen(out_path, "w");
    if (!csv) { perror(out_path); return 1; }
    rc = simulate(csv, ins, nins, svr, sval, nset, ovr, nout, stop, step);
    if (rc == 3 && nreset > 0) {
        /* fmi2Error: reset every instance and run again with the replacement values. */
        fmi2ValueReference avr[2 * MAX_VALUES];
        fmi2Real aval[2 * MAX_VALUES];
        int n = 0;
        for (int k = 0; k < nset; k++) { avr[n] = svr[k]; aval[n++] = sval[k]; }
        for (int k = 0; k < nreset; k++) { avr[n] = rvr[k]; aval[n++] = rval[k]; }
        rc = 0;
        for (int i = 0; i < nins && !rc; i++)
            rc = check("fmi2Reset", &ins[i], ins[i].fmu->reset(ins[i].c));
        if (!rc) {
            fprintf(stderr, "RESET all instances; running again\n");
            fclose(csv);
            csv = fopen(out_path, "w");
            rc = simulate(csv, ins, nins, avr, aval, n, ovr, nout, stop, step);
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
    fprintf(stderr, "fmi_host: done, exit status %d\n", rc);
    return rc;
}
