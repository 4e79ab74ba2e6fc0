/*
 * fmi2_shim.c: the FMU's binaries/linux64/<modelIdentifier>.so, a native layer between an
 * FMI 2.0 co-simulation host and pythonfmu's binary (shipped in the FMU renamed to
 * <modelIdentifier>_pythonfmu.so, named by the "real_binary" entry of resources/python_env.txt).
 * This file is the process side; fmi2_calls.c checks and forwards the calls on an instance.
 *
 * What it adds to pythonfmu's binary:
 *  1. Loading in a host that is not a Python process: if no libpython is loaded it dlopens the
 *     one recorded at build time (RTLD_GLOBAL, so numpy's C extensions resolve against it),
 *     initialises Python itself (Py_InitializeEx(0): no signal handlers) and makes sys.path the
 *     one of the build environment (recorded "path" entries, then site.addsitedir() of every
 *     "site" entry so .pth files, e.g. editable installs, work), before pythonfmu sees Python.
 *  2. fmi2Error: the host's logger is wrapped; a message logged with status fmi2Error or
 *     fmi2Fatal during a call (pythonfmu: self.log(msg, Fmi2Status.error)) makes that call
 *     return at least that status instead of fmi2OK/fmi2Discard. Error and fatal messages
 *     always reach the host, whatever loggingOn says; pythonfmu's messages are passed on as
 *     data ("%s"), never as a format string.
 *  3. A shield against pythonfmu 0.7.0's fatal flaws (fmi2_calls.c): after any Python exception
 *     it has released the instance's Python objects without forgetting them, so the next
 *     exception or fmi2FreeInstance crashes the process; it wraps value references >= 2^31 to
 *     negative list indices; it aborts on a NULL instanceName; it frees any pointer given to
 *     fmi2FreeFMUstate; it ignores the GUID and fmuType. The shim checks every call against the
 *     FMI 2.0 co-simulation state table and its arguments against resources/fmu_interface.txt,
 *     wraps FMU states (so only states of the instance reach pythonfmu) and frames serialized
 *     states with a header (GUID, state-machine state).
 *     The error policy: a refused call returns fmi2Error, logs function, offending value and
 *     rule (category logStatusError) and changes nothing, so a master may go on (a leniency
 *     beyond the standard). fmi2Fatal only when pythonfmu returns it or the slave logs it: the
 *     instance is then unusable, every later call but fmi2FreeInstance returns fmi2Fatal.
 *  4. fmi2Instantiate checks (functions, instanceName, fmuType, fmuGUID) before loading Python.
 *  5. A clean process exit: see shim_at_exit().
 *  6. A clear message when a Python module is missing (fmi2Instantiate returns NULL).
 *  7. A reference-count fix for pythonfmu's fmi2Instantiate: see pin_slave_globals().
 *
 * Inside a Python host (libpython loaded, Python initialised) it neither initialises Python nor
 * touches sys.path.
 *
 * resources/python_env.txt: UTF-8 text, one "key=value" per line, '#' starts a comment line.
 *   format=1, real_binary=<path relative to the FMU root>, libpython=<absolute path>,
 *   home=<sys.base_prefix>, executable=<sys.executable>, python_version=<x.y.z>,
 *   path=<sys.path entry> (repeated, in order), site=<site-packages dir> (repeated).
 * resources/fmu_interface.txt: same syntax. format=1, guid=<the FMU's GUID>,
 *   model_identifier=<id>, real_variables=<N> (value references 0..N-1, all Real).
 */
#define _GNU_SOURCE
#include "shim.h"

#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#define ENV_FILE_NAME "python_env.txt"
#define INTERFACE_FILE_NAME "fmu_interface.txt"

PyApi py;
RealApi real;

#define PY_FILE_INPUT 257 /* Py_file_input */
#define BOOTSTRAP_MODULE "_suspension_fmu_native"

/* Runs in the module BOOTSTRAP_MODULE, which also marks "a shim initialised this Python". */
static const char BOOTSTRAP_CODE[] =
    "import os, site, sys\n"
    "\n"
    "def _read(env_file):\n"
    "    cfg = {}\n"
    "    with open(env_file, encoding='utf-8') as f:\n"
    "        for line in f:\n"
    "            line = line.rstrip('\\n')\n"
    "            if line and not line.startswith('#') and '=' in line:\n"
    "                key, value = line.split('=', 1)\n"
    "                cfg.setdefault(key, []).append(value)\n"
    "    return cfg\n"
    "\n"
    "def _add_sites(cfg):\n"
    "    for d in cfg.get('site', []):\n"
    "        if os.path.isdir(d):\n"
    "            site.addsitedir(d)\n"
    "\n"
    "def configure(env_file, drop_home):\n"
    "    \"\"\"sys.path := $PYTHONPATH + the build environment's path (+ its .pth files).\"\"\"\n"
    "    try:\n"
    "        if drop_home:\n"
    "            os.environ.pop('PYTHONHOME', None)\n"
    "        cfg = _read(env_file)\n"
    "        user = [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p]\n"
    "        sys.path[:] = list(dict.fromkeys(user + cfg.get('path', []) + cfg.get('site', [])))\n"
    "        _add_sites(cfg)\n"
    "        exe = cfg.get('executable', [''])[0]\n"
    "        if exe and os.path.exists(exe):\n"
    "            sys.executable = exe\n"
    "        return ''\n"
    "    except Exception as e:\n"
    "        return f'{type(e).__name__}: {e}'\n"
    "\n"
    "def extend(env_file):\n"
    "    \"\"\"Another FMU in a process whose Python a shim initialised: append its paths.\"\"\"\n"
    "    try:\n"
    "        cfg = _read(env_file)\n"
    "        for p in cfg.get('path', []) + cfg.get('site', []):\n"
    "            if p not in sys.path:\n"
    "                sys.path.append(p)\n"
    "        _add_sites(cfg)\n"
    "        return ''\n"
    "    except Exception as e:\n"
    "        return f'{type(e).__name__}: {e}'\n"
    "\n"
    "def flush():\n"
    "    for stream in (sys.stdout, sys.stderr):\n"
    "        try:\n"
    "            stream.flush()\n"
    "        except Exception:\n"
    "            pass\n";

/* ------------------------------------------------------------------------------------------ */
/* Process state of this shim (one per FMU binary; two FMUs have two independent copies).       */

static pthread_mutex_t g_lock = PTHREAD_MUTEX_INITIALIZER;
static int g_python_ready;    /* libpython loaded, Python initialised, sys.path done */
static int g_loaded;          /* real binary loaded, at-exit handler registered */
static int g_owner;           /* this shim initialised Python */
static void *g_main_tstate;   /* thread state saved after Py_InitializeEx (owner only) */
static pthread_t g_init_thread;
static char g_executable[PATH_MAX]; /* build interpreter, for the pip hint */

typedef struct {
    char env_file[PATH_MAX];
    char fmu_root[PATH_MAX];
    char resources[PATH_MAX];
    char real_binary[PATH_MAX];
    char libpython[PATH_MAX];
    char home[PATH_MAX];
    char executable[PATH_MAX];
    int have_env_file;
} Layout;

/* ------------------------------------------------------------------------------------------ */
/* Helpers                                                                                      */

static const char *default_category(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

static void host_log(const fmi2CallbackFunctions *cb, fmi2String name, fmi2Status status,
                     const char *fmt, ...) __attribute__((format(printf, 4, 5)));

static void host_log(const fmi2CallbackFunctions *cb, fmi2String name, fmi2Status status,
                     const char *fmt, ...)
{
    char msg[4 * PATH_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (cb && cb->logger)
        cb->logger(cb->componentEnvironment, name ? name : "", status, default_category(status),
                   "%s", msg);
    else
        fprintf(stderr, "[%s] %s\n", name ? name : "fmu", msg);
}

void printable(char *out, size_t n, const char *bytes, size_t size, size_t limit)
{
    size_t k = 0, i = 0;
    for (; i < size && i < limit && k + 5 < n; i++) {
        unsigned char ch = (unsigned char)bytes[i];
        if (ch >= 0x20 && ch < 0x7f && ch != '\'' && ch != '\\')
            out[k++] = (char)ch;
        else
            k += snprintf(out + k, n - k, "\\x%02x", ch);
    }
    if (i < size && k + 4 < n) k += snprintf(out + k, n - k, "...");
    out[k < n ? k : n - 1] = '\0';
}

static int copy_str(char *dst, size_t n, const char *src)
{
    size_t len = strlen(src);
    if (len >= n) return -1;
    memcpy(dst, src, len + 1);
    return 0;
}

/* dst := a + b; -1 (dst empty) if it does not fit. */
static int join(char *dst, size_t n, const char *a, const char *b)
{
    size_t la = strlen(a), lb = strlen(b);
    if (la + lb + 1 > n) {
        dst[0] = '\0';
        return -1;
    }
    memmove(dst, a, la);
    memcpy(dst + la, b, lb + 1);
    return 0;
}

static int hexval(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* file:///p, file://localhost/p, file:/p or a plain path -> percent-decoded path. */
static int uri_to_path(const char *uri, char *out, size_t n)
{
    const char *p = uri;
    size_t k = 0;
    if (!strncmp(p, "file://", 7)) {
        p += 7;
        if (!strncmp(p, "localhost/", 10)) p += 9;
        if (*p != '/') return -1; /* another host: not a local file */
    } else if (!strncmp(p, "file:", 5)) {
        p += 5;
    }
    for (; *p; p++) {
        char c = *p;
        if (c == '%' && hexval(p[1]) >= 0 && hexval(p[2]) >= 0) {
            c = (char)(hexval(p[1]) * 16 + hexval(p[2]));
            p += 2;
        }
        if (k + 1 >= n) return -1;
        out[k++] = c;
    }
    while (k > 1 && out[k - 1] == '/') k--;
    out[k] = '\0';
    return k ? 0 : -1;
}

static void dirname_inplace(char *path)
{
    char *slash = strrchr(path, '/');
    if (slash && slash != path)
        *slash = '\0';
    else if (slash)
        slash[1] = '\0';
}

static int readable(const char *path) { return access(path, R_OK) == 0; }

/* Reads the keys the C side needs from python_env.txt. */
static int read_env_file(Layout *L)
{
    char line[PATH_MAX + 64];
    FILE *f = fopen(L->env_file, "r");
    if (!f) return -1;
    while (fgets(line, sizeof line, f)) {
        char *eq, *nl = strchr(line, '\n');
        if (nl) *nl = '\0';
        if (line[0] == '#' || !(eq = strchr(line, '='))) continue;
        *eq = '\0';
        const char *key = line, *value = eq + 1;
        if (!strcmp(key, "libpython"))
            copy_str(L->libpython, sizeof L->libpython, value);
        else if (!strcmp(key, "home"))
            copy_str(L->home, sizeof L->home, value);
        else if (!strcmp(key, "executable"))
            copy_str(L->executable, sizeof L->executable, value);
        else if (!strcmp(key, "real_binary") && value[0] != '/') {
            char root[PATH_MAX];
            if (join(root, sizeof root, L->fmu_root, "/") == 0)
                join(L->real_binary, sizeof L->real_binary, root, value);
        }
    }
    fclose(f);
    return 0;
}

/* Where the FMU is: from fmuResourceLocation, else from this library's own path. */
static void find_layout(const char *resource_uri, Layout *L)
{
    Dl_info info;
    char self[PATH_MAX] = "";
    memset(L, 0, sizeof *L);
    if (dladdr((void *)&find_layout, &info) && info.dli_fname)
        copy_str(self, sizeof self, info.dli_fname);

    if (resource_uri && uri_to_path(resource_uri, L->resources, sizeof L->resources) == 0) {
        join(L->env_file, sizeof L->env_file, L->resources, "/" ENV_FILE_NAME);
        copy_str(L->fmu_root, sizeof L->fmu_root, L->resources);
        dirname_inplace(L->fmu_root);
    }
    if ((!L->env_file[0] || !readable(L->env_file)) && self[0] == '/') {
        /* <root>/binaries/linux64/<id>.so */
        char root[PATH_MAX];
        copy_str(root, sizeof root, self);
        dirname_inplace(root);
        dirname_inplace(root);
        dirname_inplace(root);
        char resources[PATH_MAX], candidate[PATH_MAX];
        if (join(resources, sizeof resources, root, "/resources") == 0 &&
            join(candidate, sizeof candidate, resources, "/" ENV_FILE_NAME) == 0 &&
            readable(candidate)) {
            copy_str(L->fmu_root, sizeof L->fmu_root, root);
            copy_str(L->resources, sizeof L->resources, resources);
            copy_str(L->env_file, sizeof L->env_file, candidate);
        }
    }
    L->have_env_file = L->env_file[0] && read_env_file(L) == 0;
    if (!L->real_binary[0] && self[0]) {
        /* default: <dir of this library>/<its name without .so>_pythonfmu.so */
        char *dot = strrchr(self, '.');
        if (dot && !strcmp(dot, ".so")) *dot = '\0';
        join(L->real_binary, sizeof L->real_binary, self, "_pythonfmu.so");
    }
}

/* What the build recorded about the FMU's interface (resources/fmu_interface.txt). */
typedef struct {
    char guid[GUID_MAX];
    size_t real_variables;
} Interface;

/* Reads fmu_interface.txt from the resources folder find_layout() found; -1 and err if it is
   missing or does not say what the shim needs. */
static int read_interface(const Layout *L, Interface *I, const char *resource_uri, char *err,
                          size_t errn)
{
    char path[PATH_MAX], line[GUID_MAX + 64], shown[4 * 200 + 8];
    int format = 0, have_count = 0, lineno = 0, rc = 0;
    memset(I, 0, sizeof *I);
    if (!L->resources[0] ||
        join(path, sizeof path, L->resources, "/" INTERFACE_FILE_NAME)) {
        if (resource_uri)
            printable(shown, sizeof shown, resource_uri, strlen(resource_uri), 200);
        snprintf(err, errn, "fmi2Instantiate: cannot find the FMU's resources folder "
                 "(fmuResourceLocation %s, nor next to this library), so not "
                 "resources/" INTERFACE_FILE_NAME, resource_uri ? shown : "NULL");
        return -1;
    }
    FILE *f = fopen(path, "r");
    if (!f) {
        int e = errno;
        printable(shown, sizeof shown, path, strlen(path), 200);
        snprintf(err, errn, "fmi2Instantiate: cannot read %s (%s): the FMU is incomplete, "
                 "rebuild it with build_fmu.py", shown, strerror(e));
        return -1;
    }
    while (!rc && fgets(line, sizeof line, f)) {
        lineno++;
        size_t n = strlen(line);
        if (n && line[n - 1] == '\n')
            line[--n] = '\0';
        else if (!feof(f)) {
            snprintf(err, errn, "fmi2Instantiate: %s line %d is too long", path, lineno);
            rc = -1;
            break;
        }
        if (n && line[n - 1] == '\r') line[--n] = '\0';
        char *eq = strchr(line, '=');
        if (line[0] == '#' || !eq) continue;
        *eq = '\0';
        const char *key = line, *value = eq + 1;
        if (!strcmp(key, "format")) {
            format = !strcmp(value, "1");
            if (!format) {
                snprintf(err, errn, "fmi2Instantiate: %s has format=%s; this binary reads "
                         "format 1", path, value);
                rc = -1;
            }
        } else if (!strcmp(key, "guid")) {
            /* one token of the serialized-state header (fmi2_calls.c) */
            if (copy_str(I->guid, sizeof I->guid, value) || strpbrk(value, " \t")) {
                snprintf(err, errn, "fmi2Instantiate: %s line %d: the guid has a blank or is "
                         "longer than %d bytes", path, lineno, GUID_MAX - 1);
                rc = -1;
            }
        } else if (!strcmp(key, "real_variables")) {
            char *end;
            errno = 0;
            unsigned long long v = strtoull(value, &end, 10);
            /* pythonfmu passes value references to Python as a C int */
            if (!value[0] || *end || value[0] == '-' || errno || v > INT_MAX) {
                snprintf(err, errn, "fmi2Instantiate: %s line %d: real_variables=%s is not a "
                         "count from 0 to %d", path, lineno, value, INT_MAX);
                rc = -1;
            }
            I->real_variables = (size_t)v;
            have_count = 1;
        }
    }
    fclose(f);
    if (!rc && (!format || !I->guid[0] || !have_count)) {
        snprintf(err, errn, "fmi2Instantiate: %s lacks %s", path,
                 !format ? "format=1" : !I->guid[0] ? "guid=" : "real_variables=");
        rc = -1;
    }
    return rc;
}

/* ------------------------------------------------------------------------------------------ */
/* Python                                                                                       */

#define RESOLVE(field, name)                                                                   \
    do {                                                                                       \
        *(void **)(&py.field) = dlsym(RTLD_DEFAULT, name);                                     \
        if (!py.field) {                                                                       \
            snprintf(err, errn, "libpython lacks %s", name);                                   \
            return -1;                                                                         \
        }                                                                                      \
    } while (0)

static int resolve_python(char *err, size_t errn)
{
    RESOLVE(IsInitialized, "Py_IsInitialized");
    RESOLVE(InitializeEx, "Py_InitializeEx");
    RESOLVE(FinalizeEx, "Py_FinalizeEx");
    RESOLVE(SaveThread, "PyEval_SaveThread");
    RESOLVE(RestoreThread, "PyEval_RestoreThread");
    RESOLVE(GILStateEnsure, "PyGILState_Ensure");
    RESOLVE(GILStateRelease, "PyGILState_Release");
    RESOLVE(ImportAddModule, "PyImport_AddModule");
    RESOLVE(ImportGetModuleDict, "PyImport_GetModuleDict");
    RESOLVE(ModuleGetDict, "PyModule_GetDict");
    RESOLVE(RunStringFlags, "PyRun_StringFlags");
    RESOLVE(DictGetItemString, "PyDict_GetItemString");
    RESOLVE(ObjectCallFunction, "PyObject_CallFunction");
    RESOLVE(ObjectIsInstance, "PyObject_IsInstance");
    RESOLVE(UnicodeAsUTF8, "PyUnicode_AsUTF8");
    RESOLVE(SysGetObject, "PySys_GetObject");
    RESOLVE(DecRef, "Py_DecRef");
    RESOLVE(ErrPrint, "PyErr_Print");
    RESOLVE(ErrClear, "PyErr_Clear");
    RESOLVE(None, "_Py_NoneStruct");
    RESOLVE(DictType, "PyDict_Type");
    return 0;
}

/* Calls BOOTSTRAP_MODULE.<fn>(env_file[, flag]) with the GIL held; <fn> returns '' or an
   error text. */
static int call_bootstrap(PyObj *dict, const char *fn, const char *env_file, int with_flag,
                          int flag, char *err, size_t errn)
{
    PyObj *f = py.DictGetItemString(dict, fn);
    PyObj *r = NULL;
    if (f)
        r = with_flag ? py.ObjectCallFunction(f, "si", env_file, flag)
                      : py.ObjectCallFunction(f, "s", env_file);
    if (!r) {
        py.ErrPrint();
        snprintf(err, errn, "calling " BOOTSTRAP_MODULE ".%s failed (traceback on stderr)", fn);
        return -1;
    }
    const char *text = py.UnicodeAsUTF8(r);
    int rc = 0;
    if (text && text[0]) {
        snprintf(err, errn, "setting up sys.path from %s failed: %s", env_file, text);
        rc = -1;
    }
    py.DecRef(r);
    return rc;
}

/* Owner: Python is not initialised yet. Initialise it, set sys.path, release the GIL. */
static int init_python(const Layout *L, char *err, size_t errn)
{
    int set_home = 0;
    if (!getenv("PYTHONHOME") && L->home[0]) {
        /* Where the recorded libpython's standard library is, whatever the host executable is.
           Read once by Py_InitializeEx, removed again right after. */
        setenv("PYTHONHOME", L->home, 1);
        set_home = 1;
    }
    py.InitializeEx(0);
    if (set_home) unsetenv("PYTHONHOME");
    if (!py.IsInitialized()) {
        snprintf(err, errn, "Py_InitializeEx failed");
        return -1;
    }
    g_owner = 1;
    g_init_thread = pthread_self();

    PyObj *mod = py.ImportAddModule(BOOTSTRAP_MODULE);
    PyObj *dict = mod ? py.ModuleGetDict(mod) : NULL;
    PyObj *r = dict ? py.RunStringFlags(BOOTSTRAP_CODE, PY_FILE_INPUT, dict, dict, NULL) : NULL;
    int rc = 0;
    if (!r) {
        py.ErrPrint();
        snprintf(err, errn, "running the sys.path bootstrap failed (traceback on stderr)");
        rc = -1;
    } else {
        py.DecRef(r);
        if (L->have_env_file)
            rc = call_bootstrap(dict, "configure", L->env_file, 1, set_home, err, errn);
    }
    g_main_tstate = py.SaveThread(); /* pythonfmu takes the GIL with PyGILState_Ensure */
    return rc;
}

/* Python already initialised: by a Python host (leave it alone) or by another FMU's shim
   (then add this FMU's environment to sys.path). */
static int join_python(const Layout *L, char *err, size_t errn)
{
    int rc = 0;
    if (!L->have_env_file) return 0;
    int gil = py.GILStateEnsure();
    PyObj *mod = py.DictGetItemString(py.ImportGetModuleDict(), BOOTSTRAP_MODULE);
    if (mod) rc = call_bootstrap(py.ModuleGetDict(mod), "extend", L->env_file, 0, 0, err, errn);
    py.GILStateRelease(gil);
    return rc;
}

static int ensure_python(const Layout *L, char *err, size_t errn)
{
    if (g_python_ready) return 0;
    if (!dlsym(RTLD_DEFAULT, "Py_IsInitialized")) {
        if (!L->have_env_file) {
            snprintf(err, errn, "no libpython in this process and cannot read %s to find one",
                     L->env_file[0] ? L->env_file : "resources/" ENV_FILE_NAME);
            return -1;
        }
        if (!L->libpython[0] || !readable(L->libpython)) {
            snprintf(err, errn,
                     "libpython '%s' recorded in %s does not exist: install that Python or "
                     "rebuild the FMU",
                     L->libpython, L->env_file);
            return -1;
        }
        /* RTLD_GLOBAL: pythonfmu's binary and numpy's C extensions resolve the C-API here.
           RTLD_NODELETE: an interpreter cannot be unloaded. */
        if (!dlopen(L->libpython, RTLD_NOW | RTLD_GLOBAL | RTLD_NODELETE)) {
            snprintf(err, errn, "cannot load libpython: %s", dlerror());
            return -1;
        }
    }
    if (resolve_python(err, errn)) return -1;
    copy_str(g_executable, sizeof g_executable, L->executable);
    int rc = py.IsInitialized() ? join_python(L, err, errn) : init_python(L, err, errn);
    if (rc == 0) g_python_ready = 1;
    return rc;
}

/* ------------------------------------------------------------------------------------------ */
/* pythonfmu's reference-count error in fmi2Instantiate.
 *
 * pythonfmu 0.7.0's PySlaveInstance constructor (findClass() in PySlaveInstance.cpp) imports the
 * slave module named in resources/slavemodule.txt, takes its globals with PyModule_GetDict() -
 * a *borrowed* reference - and ends with Py_DECREF() of it. Every fmi2Instantiate therefore
 * takes one reference from the module's __dict__ that it never owned. When nothing but the module
 * refers to that dict (the generated slave script of this project defines no function, so no
 * function's __globals__ holds it), the first fmi2Instantiate frees the dict while the module in
 * sys.modules still points to it. What happens next depends on what reuses the memory: a
 * second fmi2Instantiate of the same FMU crashes (SIGSEGV) or fails, and a process that logged
 * an error, called fmi2Reset and initialized again dies with SIGSEGV in the garbage collection
 * of Py_FinalizeEx at exit (the module's md_dict then points into a different object).
 *
 * Fix: before each call of pythonfmu's fmi2Instantiate the shim imports that module itself
 * (with the resources folder first on sys.path, as pythonfmu does, and only for the import)
 * and keeps the new reference to its __dict__ that pin() returns: that is the reference
 * pythonfmu releases. The dict is then owned by the module alone, as it should be, and freed
 * with it. fmi2Reset and fmi2FreeInstance do not call findClass(), so one reference per
 * fmi2Instantiate is exact. If the import fails nothing is pinned; pythonfmu's own import then
 * fails the same way and reports it (see note_missing_module()).
 * tests/test_native.py checks the count (sys.getrefcount of the dict) after instantiations: on
 * a pythonfmu that no longer drops the reference it fails, and this compensation must go.
 */
#define PIN_MODULE "_suspension_fmu_shim_pin_1"

static const char PIN_CODE[] =
    "import importlib, sys\n"
    "\n"
    "def pin(resources):\n"
    "    \"\"\"The __dict__ of the slave module pythonfmu is about to import, or None.\"\"\"\n"
    "    try:\n"
    "        with open(resources + '/slavemodule.txt', encoding='utf-8') as f:\n"
    "            name = f.readline().strip()\n"
    "        if not name:\n"
    "            return None\n"
    "        module = sys.modules.get(name)\n"
    "        if module is None:\n"
    "            sys.path.insert(0, resources)\n"
    "            try:\n"
    "                module = importlib.import_module(name)\n"
    "            finally:\n"
    "                if sys.path and sys.path[0] == resources:\n"
    "                    del sys.path[0]\n"
    "        return module.__dict__\n"
    "    except BaseException:\n"
    "        return None\n";

static void pin_slave_globals(const char *resources)
{
    if (!resources || !resources[0]) return;
    int gil = py.GILStateEnsure();
    PyObj *mod = py.ImportAddModule(PIN_MODULE); /* borrowed; created on first use */
    PyObj *dict = mod ? py.ModuleGetDict(mod) : NULL;
    PyObj *f = dict ? py.DictGetItemString(dict, "pin") : NULL;
    if (dict && !f) {
        PyObj *r = py.RunStringFlags(PIN_CODE, PY_FILE_INPUT, dict, dict, NULL);
        if (r)
            py.DecRef(r);
        else
            py.ErrPrint();
        f = py.DictGetItemString(dict, "pin");
    }
    PyObj *globals = f ? py.ObjectCallFunction(f, "s", resources) : NULL;
    if (!globals && f)
        py.ErrPrint(); /* pin() catches everything; never leave an exception set */
    else if (globals == py.None)
        py.DecRef(globals);
    /* else: keep the reference on purpose - pythonfmu's fmi2Instantiate releases it. */
    py.GILStateRelease(gil);
}

/* ------------------------------------------------------------------------------------------ */
/* Process exit.
 *
 * pythonfmu's binary keeps its interpreter state in a global std::shared_ptr<PyState> whose
 * destructor is registered with __cxa_atexit when the binary is loaded, and it has an
 * __attribute__((destructor)) onLibraryUnload() that assigns nullptr to that shared_ptr. glibc
 * never really unloads that binary (it defines STB_GNU_UNIQUE symbols, which make it
 * NODELETE), so both run at exit: first the shared_ptr destructor (atexit list), then
 * _dl_fini calls onLibraryUnload(), which releases the already-destroyed shared_ptr a second
 * time: heap corruption, "free(): corrupted unsorted chunks", SIGABRT.
 *
 * Fix: this handler, registered with atexit() *after* the real binary was loaded, runs before
 * the shared_ptr destructor and calls the binary's own exported finalizePythonInterpreter()
 * (pyState = nullptr) while the object is alive. The destructor and onLibraryUnload() then find
 * an empty shared_ptr. If the host dlcloses the shim first, the same handler runs at that
 * dlclose (glibc runs a library's atexit handlers when it is unloaded), with the same effect.
 *
 * The shim that initialised Python pins itself (RTLD_NODELETE), so its handler runs only at
 * process exit; there it finalises Python when called on the thread that initialised it, and
 * otherwise only flushes sys.stdout/sys.stderr.
 */
static void shim_at_exit(void)
{
    if (real.finalize) real.finalize();
    if (!g_owner || !py.IsInitialized || !py.IsInitialized()) return;
    if (pthread_equal(pthread_self(), g_init_thread) && g_main_tstate) {
        py.RestoreThread(g_main_tstate);
        g_main_tstate = NULL;
        py.FinalizeEx();
    } else {
        int gil = py.GILStateEnsure();
        PyObj *mod = py.DictGetItemString(py.ImportGetModuleDict(), BOOTSTRAP_MODULE);
        PyObj *f = mod ? py.DictGetItemString(py.ModuleGetDict(mod), "flush") : NULL;
        PyObj *r = f ? py.ObjectCallFunction(f, NULL) : NULL;
        if (r) py.DecRef(r);
        py.GILStateRelease(gil);
    }
}

#define REAL_SYM(field, name)                                                                  \
    do {                                                                                       \
        *(void **)(&real.field) = dlsym(h, name);                                              \
        if (!real.field) {                                                                     \
            snprintf(err, errn, "%s lacks %s", L->real_binary, name);                          \
            return -1;                                                                         \
        }                                                                                      \
    } while (0)

static int load_real(const Layout *L, char *err, size_t errn)
{
    /* Two FMUs each carry a copy of this binary, all with DT_SONAME libpythonfmu-export.so.
       Loaded by absolute path they do not collide (glibc matches a path containing '/' by
       name and inode, never by SONAME): two link maps, two sets of globals (two pyState).
       RTLD_LOCAL keeps their identical fmi2* symbols from interposing each other. Only the
       STB_GNU_UNIQUE statics of libstdc++ templates (regex tables, guards) are bound
       process-wide to the first copy; they are identical constants and, like the whole
       binary, never unloaded (glibc marks a dlopened object with unique symbols NODELETE;
       RTLD_NODELETE says so explicitly). Checked with LD_DEBUG=bindings,files. */
    void *h = dlopen(L->real_binary, RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE);
    if (!h) {
        snprintf(err, errn, "cannot load pythonfmu's binary: %s", dlerror());
        return -1;
    }
    REAL_SYM(Instantiate, "fmi2Instantiate");
    REAL_SYM(FreeInstance, "fmi2FreeInstance");
    REAL_SYM(SetupExperiment, "fmi2SetupExperiment");
    REAL_SYM(EnterInitializationMode, "fmi2EnterInitializationMode");
    REAL_SYM(ExitInitializationMode, "fmi2ExitInitializationMode");
    REAL_SYM(Terminate, "fmi2Terminate");
    REAL_SYM(Reset, "fmi2Reset");
    REAL_SYM(GetReal, "fmi2GetReal");
    REAL_SYM(SetReal, "fmi2SetReal");
    REAL_SYM(GetFMUstate, "fmi2GetFMUstate");
    REAL_SYM(SetFMUstate, "fmi2SetFMUstate");
    REAL_SYM(FreeFMUstate, "fmi2FreeFMUstate");
    REAL_SYM(SerializedFMUstateSize, "fmi2SerializedFMUstateSize");
    REAL_SYM(SerializeFMUstate, "fmi2SerializeFMUstate");
    REAL_SYM(DeSerializeFMUstate, "fmi2DeSerializeFMUstate");
    REAL_SYM(DoStep, "fmi2DoStep");
    REAL_SYM(GetStatus, "fmi2GetStatus");
    REAL_SYM(GetRealStatus, "fmi2GetRealStatus");
    REAL_SYM(GetIntegerStatus, "fmi2GetIntegerStatus");
    REAL_SYM(GetBooleanStatus, "fmi2GetBooleanStatus");
    REAL_SYM(GetStringStatus, "fmi2GetStringStatus");
    *(void **)(&real.finalize) = dlsym(h, "finalizePythonInterpreter"); /* optional */
    real.handle = h;
    return 0;
}

/* Everything before the first fmi2Instantiate can be forwarded; serialised by g_lock. */
static int ensure_loaded(const Layout *L, char *err, size_t errn)
{
    int rc = 0;
    pthread_mutex_lock(&g_lock);
    if (!g_loaded) {
        rc = ensure_python(L, err, errn);
        if (rc == 0) rc = load_real(L, err, errn);
        if (rc == 0) {
            if (g_owner) {
                Dl_info info;
                if (dladdr((void *)&ensure_loaded, &info) && info.dli_fname)
                    dlopen(info.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE);
            }
            atexit(shim_at_exit);
            g_loaded = 1;
        }
    }
    pthread_mutex_unlock(&g_lock);
    return rc;
}

/* ------------------------------------------------------------------------------------------ */
/* The logger given to pythonfmu                                                                */

static int category_enabled(const ShimInstance *s, const char *category)
{
    if (!s->logging_on) return 0;
    if (s->ncategories == 0) return 1;
    for (size_t i = 0; i < s->ncategories; i++)
        if (!strcmp(s->categories[i], category) || !strcmp(s->categories[i], "logAll")) return 1;
    return 0;
}

static void note_missing_module(ShimInstance *s, const char *message)
{
    static const char marker[] = "No module named '";
    const char *p = strstr(message, marker);
    if (!p || s->missing_module[0]) return;
    p += sizeof marker - 1;
    size_t k = 0;
    while (p[k] && p[k] != '\'' && p[k] != '\\' && k + 1 < sizeof s->missing_module) k++;
    memcpy(s->missing_module, p, k);
    s->missing_module[k] = '\0';
}

/* pythonfmu calls the logger with the message as the format and no arguments; the message is
   therefore taken as text, so a '%' in a Python message cannot crash the host. */
static void shim_logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    ShimInstance *s = (ShimInstance *)env;
    if (!s || s->magic != SHIM_MAGIC) return;
    if (!message) message = "";
    if (!category || !category[0]) category = default_category(status);
    if ((status == fmi2Error || status == fmi2Fatal) && status > s->worst) s->worst = status;
    if (status == fmi2Fatal && !s->fatal_message[0])
        snprintf(s->fatal_message, sizeof s->fatal_message, "%s", message);
    note_missing_module(s, message);
    if ((status == fmi2Error || status == fmi2Fatal || category_enabled(s, category)) &&
        s->host.logger)
        s->host.logger(s->host.componentEnvironment, instance ? instance : s->name, status,
                       category, "%s", message);
}

static void *shim_calloc(size_t n, size_t size) { return calloc(n, size); }
static void shim_free(void *p) { free(p); }

/* The shim's own messages about an instance. Errors and fatal messages always reach the host
   (as pythonfmu's do); the others only with the category enabled. */
void shim_log(const ShimInstance *s, fmi2Status status, const char *fmt, ...)
{
    char msg[4 * MSG_MAX];
    const char *category = default_category(status);
    if (status < fmi2Error && !category_enabled(s, category)) return;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (s->host.logger)
        s->host.logger(s->host.componentEnvironment, s->name, status, category, "%s", msg);
}

/* ------------------------------------------------------------------------------------------ */
/* Instances                                                                                    */

/* Live instances of this shim. A call is forwarded only for a pointer found here, so a NULL,
   foreign, freed or garbage fmi2Component is answered with fmi2Error and never dereferenced. */
static pthread_mutex_t g_instances_lock = PTHREAD_MUTEX_INITIALIZER;
static ShimInstance *g_instances;

static void register_instance(ShimInstance *s)
{
    pthread_mutex_lock(&g_instances_lock);
    s->next_live = g_instances;
    g_instances = s;
    pthread_mutex_unlock(&g_instances_lock);
}

void unregister_instance(ShimInstance *s)
{
    pthread_mutex_lock(&g_instances_lock);
    for (ShimInstance **p = &g_instances; *p; p = &(*p)->next_live)
        if (*p == s) {
            *p = s->next_live;
            break;
        }
    pthread_mutex_unlock(&g_instances_lock);
}

ShimInstance *shim_of(fmi2Component c)
{
    ShimInstance *found = NULL;
    if (!c) return NULL;
    pthread_mutex_lock(&g_instances_lock);
    for (ShimInstance *s = g_instances; s; s = s->next_live)
        if (s == c) {
            found = s;
            break;
        }
    pthread_mutex_unlock(&g_instances_lock);
    return found;
}

void free_categories(ShimInstance *s)
{
    for (size_t i = 0; i < s->ncategories; i++) free(s->categories[i]);
    free(s->categories);
    s->categories = NULL;
    s->ncategories = 0;
}

void free_shim(ShimInstance *s)
{
    free_categories(s);
    free(s->name);
    s->magic = 0;
    free(s);
}

EXPORT const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

EXPORT const char *fmi2GetVersion(void) { return fmi2Version; }

/* The checks pythonfmu skips (it aborts on a NULL instanceName, ignores fmuType and fmuGUID),
   done before Python is loaded; the GUID against resources/fmu_interface.txt. */
static int check_instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                             fmi2String fmuResourceLocation, const Layout *L, Interface *I,
                             char *err, size_t errn)
{
    if (!instanceName || !instanceName[0]) {
        snprintf(err, errn, "fmi2Instantiate: instanceName is %s (FMI 2.0 requires a non-empty "
                 "name)", instanceName ? "empty" : "NULL");
        return -1;
    }
    if (fmuType != fmi2CoSimulation) {
        snprintf(err, errn, "fmi2Instantiate: fmuType %s (%d) refused: this FMU implements "
                 "co-simulation only (fmi2CoSimulation = 1)",
                 fmuType == fmi2ModelExchange ? "fmi2ModelExchange" : "unknown", (int)fmuType);
        return -1;
    }
    if (read_interface(L, I, fmuResourceLocation, err, errn)) return -1;
    if (!fmuGUID) {
        snprintf(err, errn, "fmi2Instantiate: fmuGUID is NULL (this FMU's GUID is %s)", I->guid);
        return -1;
    }
    if (strcmp(fmuGUID, I->guid)) {
        char given[4 * 80 + 8];
        printable(given, sizeof given, fmuGUID, strlen(fmuGUID), 80);
        snprintf(err, errn, "fmi2Instantiate: fmuGUID %s does not match this FMU's GUID %s (the "
                 "host read the modelDescription.xml of another FMU or build)", given, I->guid);
        return -1;
    }
    return 0;
}

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                     fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                     const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                     fmi2Boolean loggingOn)
{
    Layout L;
    Interface I;
    char err[2 * PATH_MAX];
    char uri[PATH_MAX + 8];
    if (!functions || !functions->logger) return NULL; /* no way to say why */
    find_layout(fmuResourceLocation, &L);
    if (check_instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, &L, &I, err,
                          sizeof err) ||
        ensure_loaded(&L, err, sizeof err)) {
        host_log(functions, instanceName, fmi2Error, "%s", err);
        return NULL;
    }

    ShimInstance *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->magic = SHIM_MAGIC;
    s->host = *functions;
    s->name = strdup(instanceName);
    if (!s->name) {
        free(s);
        return NULL;
    }
    s->logging_on = loggingOn;
    s->mode = MODE_INSTANTIATED;
    copy_str(s->guid, sizeof s->guid, I.guid);
    s->real_variables = I.real_variables;
    s->to_real.logger = shim_logger;
    s->to_real.allocateMemory = functions->allocateMemory ? functions->allocateMemory : shim_calloc;
    s->to_real.freeMemory = functions->freeMemory ? functions->freeMemory : shim_free;
    s->to_real.stepFinished = NULL;
    s->to_real.componentEnvironment = s;

    /* pythonfmu strips "file://" and does not decode: give it the decoded local path (always
       known here: fmu_interface.txt was read from it). */
    snprintf(uri, sizeof uri, "file://%s", L.resources);
    /* loggingOn is always true for pythonfmu (it drops messages otherwise, errors included);
       the shim filters for the host. */
    pin_slave_globals(L.resources);
    s->real = real.Instantiate(instanceName, fmuType, fmuGUID, uri, &s->to_real, visible,
                               fmi2True);
    if (!s->real) {
        if (s->missing_module[0]) {
            char top[sizeof s->missing_module];
            char exe[PATH_MAX] = "";
            copy_str(top, sizeof top, s->missing_module);
            char *dot = strchr(top, '.');
            if (dot) *dot = '\0';
            if (g_owner) {
                copy_str(exe, sizeof exe, g_executable[0] ? g_executable : "python3");
            } else {
                int gil = py.GILStateEnsure();
                PyObj *e = py.SysGetObject("executable");
                const char *t = e ? py.UnicodeAsUTF8(e) : NULL;
                copy_str(exe, sizeof exe, (t && t[0]) ? t : "python3");
                py.GILStateRelease(gil);
            }
            host_log(functions, instanceName, fmi2Error,
                     "Python module '%s' cannot be imported by the Python this FMU runs in, so "
                     "the FMU cannot be instantiated. Install it with: %s -m pip install %s "
                     "(the distribution name may differ from the module name)",
                     s->missing_module, exe, top);
        }
        free_shim(s);
        return NULL;
    }
    s->fatal_message[0] = '\0'; /* only what happens to the instance from now on counts */
    register_instance(s);
    return s;
}
