/*
 * thread_host: a C master that steps instances of one FMU on threads, for the threads figure
 * of benchmarks/bench_native.py (issue 10: two instances on two threads within 1.3x one alone).
 *
 *   thread_host FMU_DIR MODEL_IDENTIFIER GUID STEPS VR[,VR...] [VR=VALUE ...]
 *
 * fmpy cannot measure this: its Python wrapper holds the GIL around every call, so two
 * instances driven from Python threads run one after the other whatever the FMU does. Here
 * each thread is plain C, as in libcosim or a commercial master: instantiate and initialize
 * (VR=VALUE set before initialization), then STEPS times fmi2DoStep(1 ms) and fmi2GetReal of
 * the VRs. Prints the best of three wall times of one instance alone and of two instances on
 * two threads (both started together), in seconds, and their ratio:
 *
 *   alone 0.0123
 *   pair 0.0131
 *   ratio 1.07
 */
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2_abi.h" /* fmu_src/suspension_fmu/native: the FMI 2.0 types and function types */

#define MAX_VRS 256
#define STEP 1e-3

static fmi2InstantiateTYPE *instantiate;
static fmi2FreeInstanceTYPE *free_instance;
static fmi2SetupExperimentTYPE *setup;
static fmi2EnterInitializationModeTYPE *enter_init;
static fmi2ExitInitializationModeTYPE *exit_init;
static fmi2SetRealTYPE *set_real;
static fmi2GetRealTYPE *get_real;
static fmi2DoStepTYPE *do_step;

static const char *g_uri, *g_guid;
static fmi2ValueReference g_vrs[MAX_VRS], g_start_vr[MAX_VRS];
static double g_start[MAX_VRS];
static size_t g_nvrs, g_nstart;
static long g_steps;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    (void)category;
    if (status >= fmi2Warning) fprintf(stderr, "LOG %s %d %s\n", name, (int)status, message);
}

static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}

static void fail(const char *what)
{
    fprintf(stderr, "thread_host: %s\n", what);
    exit(2);
}

static fmi2Component open_instance(const char *name)
{
    fmi2Component c = instantiate(name, fmi2CoSimulation, g_guid, g_uri, &callbacks, fmi2False,
                                  fmi2False);
    if (!c) fail("fmi2Instantiate returned NULL");
    if (setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) > fmi2Warning) fail("fmi2SetupExperiment");
    if (g_nstart && set_real(c, g_start_vr, g_nstart, g_start) > fmi2Warning) fail("fmi2SetReal");
    if (enter_init(c) > fmi2Warning || exit_init(c) > fmi2Warning) fail("initialization");
    return c;
}

typedef struct {
    fmi2Component c;
    double t;  /* the instance's time: each run steps on from where the last one ended */
} Worker;

static void *run(void *arg)
{
    Worker *w = arg;
    double values[MAX_VRS];
    for (long k = 0; k < g_steps; k++) {
        if (do_step(w->c, w->t, STEP, fmi2True) > fmi2Warning) fail("fmi2DoStep");
        w->t += STEP;
        if (get_real(w->c, g_vrs, g_nvrs, values) > fmi2Warning) fail("fmi2GetReal");
    }
    return NULL;
}

static double timed(Worker *workers, int n)
{
    pthread_t threads[2];
    double t0 = now();
    for (int i = 0; i < n; i++)
        if (pthread_create(&threads[i], NULL, run, &workers[i])) fail("pthread_create");
    for (int i = 0; i < n; i++) pthread_join(threads[i], NULL);
    return now() - t0;
}

int main(int argc, char **argv)
{
    if (argc < 6) {
        fprintf(stderr, "usage: thread_host FMU_DIR MODEL_IDENTIFIER GUID STEPS VR[,VR...] [VR=VALUE ...]\n");
        return 2;
    }
    char path[4096], uri[4200];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", argv[1], argv[2]);
    snprintf(uri, sizeof uri, "file://%s/resources", argv[1]);
    g_uri = uri;
    g_guid = argv[3];
    g_steps = atol(argv[4]);
    for (char *p = strtok(argv[5], ","); p && g_nvrs < MAX_VRS; p = strtok(NULL, ","))
        g_vrs[g_nvrs++] = (fmi2ValueReference)atol(p);
    for (int i = 6; i < argc && g_nstart < MAX_VRS; i++) {
        char *eq = strchr(argv[i], '=');
        if (!eq) fail("a start value is VR=VALUE");
        g_start_vr[g_nstart] = (fmi2ValueReference)atol(argv[i]);
        g_start[g_nstart++] = strtod(eq + 1, NULL);
    }
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) fail(dlerror());
#define LOAD(var, name) \
    if (!(*(void **)&var = dlsym(lib, name))) fail("missing " name)
    LOAD(instantiate, "fmi2Instantiate");
    LOAD(free_instance, "fmi2FreeInstance");
    LOAD(setup, "fmi2SetupExperiment");
    LOAD(enter_init, "fmi2EnterInitializationMode");
    LOAD(exit_init, "fmi2ExitInitializationMode");
    LOAD(set_real, "fmi2SetReal");
    LOAD(get_real, "fmi2GetReal");
    LOAD(do_step, "fmi2DoStep");
    Worker w[2] = {{open_instance("thread0"), 0.0}, {open_instance("thread1"), 0.0}};
    double alone = 1e30, pair = 1e30;
    for (int r = 0; r < 3; r++) {
        double a = timed(w, 1), p = timed(w, 2);
        if (a < alone) alone = a;
        if (p < pair) pair = p;
    }
    printf("alone %.6f\npair %.6f\nratio %.3f\n", alone, pair, pair / alone);
    free_instance(w[0].c);
    free_instance(w[1].c);
    return 0;
}
