/*
 * fmi2_shim.c: the FMU's binaries/linux64/<modelIdentifier>.so, a native layer between an
 * FMI 2.0 co-simulation host and pythonfmu's binary (shipped in the FMU renamed to
 * <modelIdentifier>_pythonfmu.so, named by the "real_binary" entry of resources/python_env.txt).
 * This file is the process side; fmi2_calls.c checks and forwards the calls on an instance.
 *
 * What it adds to pythonfmu's binary:
 *  1. Loading in a host that is not a Python process: it finds a Python on the target (see
 *     "Finding Python" below), dlopens its libpython (RTLD_GLOBAL, so numpy's C extensions
 *     resolve against it), initialises it (Py_InitializeEx(0): no signal handlers) and makes
 *     sys.path that interpreter's own, before pythonfmu sees Python.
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
 *  6. The failure policy of fmi2Instantiate. Bad arguments (NULL or empty name, wrong GUID or
 *     fmuType, no logger) and an incomplete FMU (no fmu_interface.txt, no pythonfmu binary)
 *     are the master's or the packager's mistake: NULL, the reason logged. A failure of the
 *     environment - no usable Python, Python that cannot be set up, pythonfmu's binary that
 *     does not load, a Python module the slave imports that is missing (the message has the
 *     pip line), pythonfmu's fmi2Instantiate failing - gives a *Broken* instance (non-NULL,
 *     MODE_BROKEN): the reason is logged at once (fmi2Error), every later call but
 *     fmi2FreeInstance returns fmi2Error and logs the same reason, fmi2FreeInstance frees it.
 *     A master that does not check for NULL (libcosimpy 0.0.6 segfaults on NULL) stays alive;
 *     one that checks statuses sees fmi2Error at its first call.
 *  7. A reference-count fix for pythonfmu's fmi2Instantiate: see pin_slave_globals().
 *
 * Finding Python. One process holds one interpreter:
 *  - Python already initialised in the process (a Python host such as fmpy or libcosimpy, or
 *    another FMU's shim): it is used as it is (sys.path untouched). If it is older than 3.9 or
 *    cannot import numpy, every fmi2Instantiate logs a warning saying so (with the pip line).
 *  - Otherwise the candidates, in this order, the first that passes the probe is used:
 *      1. $SUSPENSION_FMU_PYTHON: a Python executable (a path, or a name looked up on PATH);
 *      2. the build interpreter, "executable" of resources/python_env.txt, if it still exists
 *         (a convenience, never a requirement);
 *      3. python3 on the host's PATH.
 *    The probe (run_probe) runs `<candidate> -E -c PROBE_CODE` with posix_spawn, stdin
 *    /dev/null, the host's environment without PYTHONHOME and PYTHONPATH, killed after 10 s.
 *    It prints the version, the shared libpython (sysconfig INSTSONAME/LDLIBRARY in LIBDIR or
 *    sys.base_prefix/lib), sys.prefix and sys.base_prefix, sys.path, the site directories,
 *    and numpy's version or import error. Rejected: no answer, Python < 3.9, no shared
 *    libpython (the fix: apt-get install libpython3.X / PYTHON_CONFIGURE_OPTS=--enable-shared
 *    pyenv install), numpy not importable (the fix: <python> -m pip install 'numpy>=1.21'),
 *    a libpython that does not dlopen. If a libpython is loaded but not initialised, only a
 *    candidate with that very libpython is accepted.
 *    The chosen one is initialised with Py_IgnoreEnvironmentFlag (no PYTHON* variable of the
 *    host is read: PYTHONHOME, PYTHONPATH, PYTHONMALLOC, ...), Py_SetPythonHome(its
 *    sys.base_prefix), Py_NoSiteFlag; then configure() sets sys.path to the probe's, runs
 *    site.addsitedir() on its site directories (.pth files, editable installs work) and sets
 *    sys.executable, sys.prefix. The host's environment is never modified. The host's
 *    PYTHONPATH is thus ignored by the embedded interpreter (a PYTHONPATH cannot break the
 *    FMU, nor the host); to add packages, install them into the chosen interpreter's
 *    environment, or point SUSPENSION_FMU_PYTHON at a venv's python.
 *  - fmi2Instantiate logs the choice (fmi2OK, category logAll, when loggingOn): "using Python
 *    3.x.y, <sys.executable> (<how it was found>), libpython <path>, numpy <version>", and a
 *    warning when $SUSPENSION_FMU_PYTHON was set but rejected. When none passes, the Broken
 *    instance's reason lists every candidate with why it was rejected, then "Fix: <one
 *    command>" (the first rejected candidate's fix, else how to install a suitable Python).
 *  - A failed search loads nothing, so the next fmi2Instantiate searches again; once a
 *    libpython is loaded the process is committed to it.
 *
 * resources/python_env.txt: UTF-8 text, one "key=value" per line, '#' starts a comment line.
 *   format=2, real_binary=<path relative to the FMU root>, executable=<build sys.executable>,
 *   python_version=<x.y.z>, libpython=<path or empty> (information only). Format 1 files
 *   (with home=, path=, site=) are read the same way; those keys are ignored.
 * resources/fmu_interface.txt: same syntax. format=1, guid=<the FMU's GUID>,
 *   model_identifier=<id>, real_variables=<N> (value references 0..N-1, all Real).
 */
#define _GNU_SOURCE
#include "shim.h"

#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <spawn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>
#include <wchar.h>

#define ENV_FILE_NAME "python_env.txt"

PyApi py;

#define PY_FILE_INPUT 257 /* Py_file_input */
#define BOOTSTRAP_MODULE "_suspension_fmu_native_2"
#define PYTHON_ENV_VAR "SUSPENSION_FMU_PYTHON"

/* Runs in the module BOOTSTRAP_MODULE (in the interpreter this shim initialised, and in one it
   found already running). configure() takes the probe's output (see PROBE_CODE). */
static const char BOOTSTRAP_CODE[] =
    "import os, sys\n"
    "\n"
    "configured = False\n"
    "\n"
    "def configure(text):\n"
    "    \"\"\"sys.path := the chosen interpreter's own sys.path, its site dirs processed.\"\"\"\n"
    "    global configured\n"
    "    try:\n"
    "        import site\n"
    "        cfg = {}\n"
    "        for line in text.splitlines():\n"
    "            if '=' in line:\n"
    "                key, value = line.split('=', 1)\n"
    "                cfg.setdefault(key, []).append(value)\n"
    "        sys.path[:] = list(dict.fromkeys(cfg.get('path', [])))\n"
    "        for d in cfg.get('site', []):\n"
    "            if os.path.isdir(d):\n"
    "                site.addsitedir(d)\n"
    "        exe = cfg.get('executable', [''])[0]\n"
    "        if exe:\n"
    "            sys.executable = exe\n"
    "        prefix = cfg.get('prefix', [''])[0]\n"
    "        if prefix:\n"
    "            sys.prefix = sys.exec_prefix = prefix\n"
    "        configured = True\n"
    "        return ''\n"
    "    except Exception as e:\n"
    "        return '%s: %s' % (type(e).__name__, e)\n"
    "\n"
    "def describe():\n"
    "    lines = ['version=%d.%d.%d' % tuple(sys.version_info[:3]),\n"
    "             'executable=' + (sys.executable or ''),\n"
    "             'by=' + ('shim' if configured else 'host')]\n"
    "    try:\n"
    "        import numpy\n"
    "        lines.append('numpy=' + str(numpy.__version__))\n"
    "    except Exception as e:\n"
    "        lines.append('numpy_error=%s: %s' % (type(e).__name__, e))\n"
    "    return '\\n'.join(line.replace('\\n', ' ') for line in lines)\n"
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
static char g_executable[PATH_MAX]; /* sys.executable of the Python in use, for pip hints */

typedef struct {
    char env_file[PATH_MAX];
    char fmu_root[PATH_MAX];
    char resources[PATH_MAX];
    char real_binary[PATH_MAX];
    char executable[PATH_MAX]; /* the build interpreter: the second candidate */
    int have_env_file;
} Layout;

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
        if (!strcmp(key, "executable"))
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

/* ------------------------------------------------------------------------------------------ */
/* Python: which interpreter (see the header comment, "Finding Python").                       */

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
    RESOLVE(IncRef, "Py_IncRef");
    RESOLVE(ObjectCallMethod, "PyObject_CallMethod");
    RESOLVE(DictSetItemString, "PyDict_SetItemString");
    RESOLVE(BytesAsString, "PyBytes_AsString");
    RESOLVE(BytesSize, "PyBytes_Size");
    RESOLVE(ErrPrint, "PyErr_Print");
    RESOLVE(ErrClear, "PyErr_Clear");
    RESOLVE(None, "_Py_NoneStruct");
    RESOLVE(DictType, "PyDict_Type");
    return 0;
}

/* The probe: run as `<candidate> -E -c PROBE_CODE` (Python 2.7 syntax too, so that an old
   interpreter is named as old rather than as broken). One key=value per line on stdout; the
   same text is given to configure() once the candidate is chosen. */
static const char PROBE_CODE[] =
    "import os, sys\n"
    "def out(k, v):\n"
    "    v = str(v)\n"
    "    if '\\n' not in v and '\\r' not in v:\n"
    "        sys.stdout.write(k + '=' + v + '\\n')\n"
    "out('version', '%d.%d.%d' % tuple(sys.version_info[:3]))\n"
    "out('executable', sys.executable)\n"
    "out('prefix', sys.prefix)\n"
    "out('base_prefix', getattr(sys, 'base_prefix', sys.prefix))\n"
    "try:\n"
    "    import sysconfig\n"
    "    cv = sysconfig.get_config_var\n"
    "    names = [n for n in (cv('INSTSONAME'), cv('LDLIBRARY')) if n and '.so' in n]\n"
    "    found, looked = '', []\n"
    "    for d in (cv('LIBDIR') or '', os.path.join(getattr(sys, 'base_prefix', sys.prefix), 'lib')):\n"
    "        for n in names:\n"
    "            p = os.path.join(d, n)\n"
    "            if p not in looked:\n"
    "                looked.append(p)\n"
    "            if not found and os.path.isfile(p):\n"
    "                found = os.path.realpath(p)\n"
    "    out('shared', cv('Py_ENABLE_SHARED'))\n"
    "    out('libpython', found)\n"
    "    out('looked', ', '.join(looked) or 'nothing: sysconfig names no shared library')\n"
    "except Exception as e:\n"
    "    out('libpython', '')\n"
    "    out('looked', 'nothing: sysconfig failed (%s)' % e)\n"
    "for p in sys.path:\n"
    "    if p:\n"
    "        out('path', p)\n"
    "try:\n"
    "    import site, sysconfig\n"
    "    dirs = list(getattr(site, 'getsitepackages', lambda: [])())\n"
    "    dirs += [sysconfig.get_paths()[k] for k in ('purelib', 'platlib')]\n"
    "    if getattr(site, 'ENABLE_USER_SITE', False):\n"
    "        u = site.getusersitepackages()\n"
    "        if u in sys.path:\n"
    "            dirs.append(u)\n"
    "    seen = set()\n"
    "    for d in dirs:\n"
    "        if d not in seen and os.path.isdir(d):\n"
    "            seen.add(d)\n"
    "            out('site', d)\n"
    "except Exception:\n"
    "    pass\n"
    "try:\n"
    "    import numpy\n"
    "    out('numpy', numpy.__version__)\n"
    "except Exception as e:\n"
    "    out('numpy_error', '%s: %s' % (type(e).__name__, e))\n"
    "out('end', 'ok')\n"
    "sys.stdout.flush()\n";

#define PROBE_TIMEOUT_MS 10000
#define PROBE_OUT_MAX (256 * 1024)
#define MIN_MINOR 9 /* Python 3.9 or newer */
#define NUMPY_REQUIREMENT "'numpy>=1.21'"
#define NCANDIDATES 3
#define REPORT_MAX 8192

typedef struct {
    const char *how;          /* how it was found: "SUSPENSION_FMU_PYTHON=...", ... */
    char exe[PATH_MAX];       /* what is run (empty: no such candidate) */
    char missing[PATH_MAX];   /* why there is none, e.g. "not set" */
    char *output;             /* the probe's stdout (malloc'ed) */
    char version[32];
    int major, minor;
    char executable[PATH_MAX]; /* its sys.executable */
    char base_prefix[PATH_MAX];
    char libpython[PATH_MAX];
    char looked[1024];
    char numpy[64];
    char reason[1024];        /* why rejected (empty: accepted) */
    char fix[512];            /* the command that fixes the rejection, if there is one */
} Candidate;

static char g_chosen[3 * PATH_MAX];  /* "Python 3.x.y, <exe> (<how>), libpython <path>, numpy v" */
static char g_failure[REPORT_MAX];   /* Python loaded but unusable: every later call fails */
static char g_warning[REPORT_MAX / 2]; /* why the Python in use may not suit the FMU */

static const char *line_value(const char *text, const char *key, char *out, size_t n)
{
    size_t klen = strlen(key);
    out[0] = '\0';
    for (const char *p = text; p && *p;) {
        const char *nl = strchr(p, '\n');
        size_t len = nl ? (size_t)(nl - p) : strlen(p);
        if (len > klen && !strncmp(p, key, klen) && p[klen] == '=') {
            size_t vlen = len - klen - 1;
            if (vlen >= n) vlen = n - 1;
            memcpy(out, p + klen + 1, vlen);
            out[vlen] = '\0';
            return out;
        }
        p = nl ? nl + 1 : NULL;
    }
    return NULL;
}

/* An executable file `name` on $PATH (the host's), or -1. */
static int find_in_path(const char *name, char *out, size_t n)
{
    const char *path = getenv("PATH");
    if (!path) return -1;
    while (*path) {
        const char *colon = strchr(path, ':');
        size_t len = colon ? (size_t)(colon - path) : strlen(path);
        if (len > 0 && len + strlen(name) + 2 <= n) {
            memcpy(out, path, len);
            out[len] = '/';
            strcpy(out + len + 1, name);
            if (access(out, X_OK) == 0) return 0;
        }
        if (!colon) break;
        path = colon + 1;
    }
    out[0] = '\0';
    return -1;
}

/* Runs the probe in a child (posix_spawn, stdin /dev/null, the host's environment without
   PYTHONHOME and PYTHONPATH, and -E), at most PROBE_TIMEOUT_MS. Fills c->output or c->reason. */
static void run_probe(Candidate *c)
{
    extern char **environ;
    int out[2] = {-1, -1}, errp[2] = {-1, -1};
    size_t nenv = 0, k = 0;
    for (char **e = environ; e && *e; e++) nenv++;
    char **envp = calloc(nenv + 1, sizeof *envp);
    char *outbuf = malloc(PROBE_OUT_MAX + 1);
    char errbuf[512] = "";
    size_t nout = 0, nerr = 0;
    if (!envp || !outbuf || pipe2(out, O_CLOEXEC) || pipe2(errp, O_CLOEXEC)) {
        snprintf(c->reason, sizeof c->reason, "cannot run a probe: %s", strerror(errno));
        goto done;
    }
    for (char **e = environ; e && *e; e++)
        if (strncmp(*e, "PYTHONHOME=", 11) && strncmp(*e, "PYTHONPATH=", 11)) envp[k++] = *e;
    char *argv[] = {c->exe, "-E", "-c", (char *)PROBE_CODE, NULL};
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_addopen(&fa, 0, "/dev/null", O_RDONLY, 0);
    posix_spawn_file_actions_adddup2(&fa, out[1], 1);
    posix_spawn_file_actions_adddup2(&fa, errp[1], 2);
    pid_t pid;
    int rc = posix_spawn(&pid, c->exe, &fa, NULL, argv, envp);
    posix_spawn_file_actions_destroy(&fa);
    close(out[1]);
    close(errp[1]);
    out[1] = errp[1] = -1;
    if (rc) {
        snprintf(c->reason, sizeof c->reason, "cannot be run (%s)", strerror(rc));
        goto done;
    }
    struct timespec t0, t;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    int timed_out = 0, open_fds = 2;
    struct pollfd fds[2] = {{out[0], POLLIN, 0}, {errp[0], POLLIN, 0}};
    while (open_fds > 0) {
        clock_gettime(CLOCK_MONOTONIC, &t);
        long elapsed = (t.tv_sec - t0.tv_sec) * 1000 + (t.tv_nsec - t0.tv_nsec) / 1000000;
        if (elapsed >= PROBE_TIMEOUT_MS) {
            timed_out = 1;
            break;
        }
        int r = poll(fds, 2, (int)(PROBE_TIMEOUT_MS - elapsed));
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) {
            timed_out = r == 0;
            break;
        }
        for (int i = 0; i < 2; i++) {
            if (fds[i].fd < 0 || !(fds[i].revents & (POLLIN | POLLHUP | POLLERR))) continue;
            char chunk[4096];
            ssize_t got = read(fds[i].fd, chunk, sizeof chunk);
            if (got < 0 && errno == EINTR) continue;
            if (got <= 0) {
                fds[i].fd = -1;
                open_fds--;
                continue;
            }
            if (i == 0) {
                size_t take = (size_t)got;
                if (nout + take > PROBE_OUT_MAX) take = PROBE_OUT_MAX - nout;
                memcpy(outbuf + nout, chunk, take);
                nout += take;
            } else { /* keep the last bytes of stderr */
                for (ssize_t j = 0; j < got; j++) {
                    if (nerr + 1 >= sizeof errbuf) {
                        memmove(errbuf, errbuf + 256, nerr - 256);
                        nerr -= 256;
                    }
                    errbuf[nerr++] = chunk[j];
                }
            }
        }
    }
    if (timed_out) kill(pid, SIGKILL);
    int status = 0;
    pid_t w;
    do w = waitpid(pid, &status, 0); while (w < 0 && errno == EINTR);
    outbuf[nout] = '\0';
    errbuf[nerr] = '\0';
    char value[16];
    if (timed_out) {
        snprintf(c->reason, sizeof c->reason, "did not answer within %d s", PROBE_TIMEOUT_MS / 1000);
    } else if (!line_value(outbuf, "end", value, sizeof value)) {
        /* the last line of stderr, printable */
        while (nerr && (errbuf[nerr - 1] == '\n' || errbuf[nerr - 1] == '\r')) errbuf[--nerr] = '\0';
        char *last = strrchr(errbuf, '\n');
        char shown[4 * 200 + 8] = "";
        last = last ? last + 1 : errbuf;
        printable(shown, sizeof shown, last, strlen(last), 200);
        char how[64];
        if (w == pid && WIFEXITED(status))
            snprintf(how, sizeof how, "exit status %d", WEXITSTATUS(status));
        else if (w == pid && WIFSIGNALED(status))
            snprintf(how, sizeof how, "killed by signal %d", WTERMSIG(status));
        else
            snprintf(how, sizeof how, "no exit status");
        snprintf(c->reason, sizeof c->reason, "is not a working Python: the probe `%s -E -c "
                 "<code>` failed (%s%s%s)", c->exe, how, shown[0] ? ": " : ", no message",
                 shown);
    } else {
        c->output = outbuf;
        outbuf = NULL;
    }
done:
    for (int i = 0; i < 2; i++) {
        if (out[i] >= 0) close(out[i]);
        if (errp[i] >= 0) close(errp[i]);
    }
    free(outbuf);
    free(envp);
}

/* Judges a probed candidate: c->reason and c->fix stay empty if it can be embedded. */
static void judge(Candidate *c)
{
    char shared[16];
    line_value(c->output, "version", c->version, sizeof c->version);
    line_value(c->output, "executable", c->executable, sizeof c->executable);
    line_value(c->output, "base_prefix", c->base_prefix, sizeof c->base_prefix);
    line_value(c->output, "libpython", c->libpython, sizeof c->libpython);
    line_value(c->output, "looked", c->looked, sizeof c->looked);
    line_value(c->output, "shared", shared, sizeof shared);
    if (!c->executable[0]) copy_str(c->executable, sizeof c->executable, c->exe);
    if (sscanf(c->version, "%d.%d", &c->major, &c->minor) != 2) c->major = c->minor = 0;
    if (c->major != 3 || c->minor < MIN_MINOR) {
        snprintf(c->reason, sizeof c->reason, "is Python %s, older than 3.%d (the FMU needs "
                 "Python 3.%d or newer)", c->version[0] ? c->version : "?", MIN_MINOR, MIN_MINOR);
        return;
    }
    if (!c->libpython[0]) {
        snprintf(c->reason, sizeof c->reason, "has no shared libpython (Py_ENABLE_SHARED=%s, "
                 "looked for %s), so it cannot be embedded in a host that is not Python. Fix: "
                 "Debian/Ubuntu: apt-get install libpython%d.%d; pyenv: "
                 "PYTHON_CONFIGURE_OPTS=--enable-shared pyenv install --force %s",
                 shared[0] ? shared : "?", c->looked, c->major, c->minor, c->version);
        if (strstr(c->executable, "/.pyenv/"))
            snprintf(c->fix, sizeof c->fix, "PYTHON_CONFIGURE_OPTS=--enable-shared pyenv "
                     "install --force %s", c->version);
        else
            snprintf(c->fix, sizeof c->fix, "apt-get install libpython%d.%d", c->major,
                     c->minor);
        return;
    }
    char numpy_error[512];
    if (!line_value(c->output, "numpy", c->numpy, sizeof c->numpy)) {
        line_value(c->output, "numpy_error", numpy_error, sizeof numpy_error);
        snprintf(c->reason, sizeof c->reason, "cannot import numpy (%s). Fix: %s -m pip install "
                 NUMPY_REQUIREMENT, numpy_error[0] ? numpy_error : "no answer", c->executable);
        snprintf(c->fix, sizeof c->fix, "%s -m pip install " NUMPY_REQUIREMENT, c->executable);
    }
}

/* The candidates in order: $SUSPENSION_FMU_PYTHON, the build interpreter (python_env.txt's
   "executable"), python3 on $PATH. */
static void find_candidates(const Layout *L, Candidate c[NCANDIDATES])
{
    static char how_env[PATH_MAX + 32];
    const char *env = getenv(PYTHON_ENV_VAR);
    memset(c, 0, NCANDIDATES * sizeof *c);
    if (env && env[0]) {
        snprintf(how_env, sizeof how_env, PYTHON_ENV_VAR "=%s", env);
        c[0].how = how_env;
        if (strchr(env, '/'))
            copy_str(c[0].exe, sizeof c[0].exe, env);
        else if (find_in_path(env, c[0].exe, sizeof c[0].exe))
            snprintf(c[0].missing, sizeof c[0].missing, "'%s' is not on PATH", env);
    } else {
        c[0].how = PYTHON_ENV_VAR;
        copy_str(c[0].missing, sizeof c[0].missing, "not set");
    }
    c[1].how = "the build interpreter (resources/" ENV_FILE_NAME ")";
    if (!L->executable[0])
        copy_str(c[1].missing, sizeof c[1].missing, "not recorded");
    else if (access(L->executable, X_OK))
        snprintf(c[1].missing, sizeof c[1].missing, "%.3800s: %s", L->executable, strerror(errno));
    else
        copy_str(c[1].exe, sizeof c[1].exe, L->executable);
    c[2].how = "python3 on PATH";
    if (find_in_path("python3", c[2].exe, sizeof c[2].exe)) {
        const char *path = getenv("PATH");
        char shown[4 * 200 + 8];
        printable(shown, sizeof shown, path ? path : "", path ? strlen(path) : 0, 200);
        snprintf(c[2].missing, sizeof c[2].missing, "none (PATH=%s)", path ? shown : "unset");
    }
}

/* Calls BOOTSTRAP_MODULE.<fn>(arg) with the GIL held; <fn> returns a str. */
static int call_bootstrap(const char *fn, const char *arg, char *out, size_t n)
{
    PyObj *mod = py.DictGetItemString(py.ImportGetModuleDict(), BOOTSTRAP_MODULE);
    PyObj *dict = mod ? py.ModuleGetDict(mod) : NULL;
    PyObj *f = dict ? py.DictGetItemString(dict, fn) : NULL;
    PyObj *r = f ? (arg ? py.ObjectCallFunction(f, "s", arg) : py.ObjectCallFunction(f, NULL))
                 : NULL;
    if (!r) {
        if (f) py.ErrPrint();
        snprintf(out, n, "calling " BOOTSTRAP_MODULE ".%s failed (traceback on stderr)", fn);
        return -1;
    }
    const char *text = py.UnicodeAsUTF8(r);
    snprintf(out, n, "%s", text ? text : "");
    if (!text) py.ErrClear();
    py.DecRef(r);
    return 0;
}

/* Defines BOOTSTRAP_MODULE in the running interpreter (once); GIL held. */
static int define_bootstrap(char *err, size_t errn)
{
    PyObj *mod = py.ImportAddModule(BOOTSTRAP_MODULE); /* borrowed; created if missing */
    PyObj *dict = mod ? py.ModuleGetDict(mod) : NULL;
    if (dict && py.DictGetItemString(dict, "describe")) return 0;
    PyObj *r = dict ? py.RunStringFlags(BOOTSTRAP_CODE, PY_FILE_INPUT, dict, dict, NULL) : NULL;
    if (!r) {
        py.ErrPrint();
        snprintf(err, errn, "running the shim's Python bootstrap failed (traceback on stderr)");
        return -1;
    }
    py.DecRef(r);
    return 0;
}

static void *py_sym(const char *name) { return dlsym(RTLD_DEFAULT, name); }

/* Owner: initialise the chosen interpreter. PYTHONHOME and PYTHONPATH of the host are not
   read (Py_IgnoreEnvironmentFlag: no PYTHON* variable is), the home is the candidate's
   sys.base_prefix (Py_SetPythonHome), site is not run at start-up (Py_NoSiteFlag) and
   configure() then makes sys.path the candidate's own, with its site directories processed. */
static int init_python(const Candidate *c, char *err, size_t errn)
{
    static wchar_t *home; /* Py_SetPythonHome keeps the pointer */
    int *ignore_env = py_sym("Py_IgnoreEnvironmentFlag");
    int *no_site = py_sym("Py_NoSiteFlag");
    void (*set_home)(const wchar_t *) = (void (*)(const wchar_t *))py_sym("Py_SetPythonHome");
    wchar_t *(*decode)(const char *, size_t *) =
        (wchar_t * (*)(const char *, size_t *)) py_sym("Py_DecodeLocale");
    if (!ignore_env || !no_site || !set_home || !decode) {
        snprintf(err, errn, "%s lacks Py_IgnoreEnvironmentFlag, Py_NoSiteFlag, Py_SetPythonHome "
                 "or Py_DecodeLocale", c->libpython);
        return -1;
    }
    *ignore_env = 1;
    *no_site = 1;
    if (!home) home = decode(c->base_prefix, NULL);
    if (!home) {
        snprintf(err, errn, "cannot decode the Python home %s", c->base_prefix);
        return -1;
    }
    set_home(home);
    py.InitializeEx(0);
    if (!py.IsInitialized()) {
        snprintf(err, errn, "Py_InitializeEx failed for %s", c->libpython);
        return -1;
    }
    g_owner = 1;
    g_init_thread = pthread_self();
    int rc = define_bootstrap(err, errn);
    if (rc == 0) {
        char result[1024];
        rc = call_bootstrap("configure", c->output, result, sizeof result);
        if (rc == 0 && result[0]) {
            snprintf(err, errn, "setting up sys.path of %s failed: %s", c->executable, result);
            rc = -1;
        } else if (rc) {
            snprintf(err, errn, "%s", result);
        }
    }
    g_main_tstate = py.SaveThread(); /* pythonfmu takes the GIL with PyGILState_Ensure */
    return rc;
}

/* Python already initialised (by a Python host or by another FMU's shim): use it, and say in
   *warning what makes it unsuitable (version, numpy), if anything. */
static int adopt_python(char *err, size_t errn)
{
    char *warning = g_warning;
    size_t wn = sizeof g_warning;
    char text[2048], version[32] = "", exe[PATH_MAX] = "", by[16] = "", numpy[512] = "";
    int gil = py.GILStateEnsure();
    int rc = define_bootstrap(err, errn);
    if (rc == 0) rc = call_bootstrap("describe", NULL, text, sizeof text);
    py.GILStateRelease(gil);
    if (rc) {
        snprintf(err, errn, "%s", text);
        return -1;
    }
    line_value(text, "version", version, sizeof version);
    line_value(text, "executable", exe, sizeof exe);
    line_value(text, "by", by, sizeof by);
    int major = 0, minor = 0;
    sscanf(version, "%d.%d", &major, &minor);
    const char *owner = !strcmp(by, "shim") ? "set up by another FMU" : "the host's";
    int has_numpy = line_value(text, "numpy", numpy, sizeof numpy) != NULL;
    snprintf(g_chosen, sizeof g_chosen, "Python %s already in this process (%s), %s%s%s",
             version, owner, exe[0] ? exe : "sys.executable unknown",
             has_numpy ? ", numpy " : "", has_numpy ? numpy : "");
    warning[0] = '\0';
    if (major != 3 || minor < MIN_MINOR) {
        snprintf(warning, wn, "this process already runs Python %s (%s, %s); one process holds "
                 "one interpreter, so the FMU uses it, but it needs Python 3.%d or newer",
                 version, owner, exe, MIN_MINOR);
    } else if (!has_numpy) {
        line_value(text, "numpy_error", numpy, sizeof numpy);
        snprintf(warning, wn, "this process already runs Python %s (%s, %s); one process holds "
                 "one interpreter, so the FMU uses it, but numpy cannot be imported there (%s). "
                 "Fix: %s -m pip install " NUMPY_REQUIREMENT, version, owner, exe, numpy,
                 exe[0] ? exe : "python3");
    }
    if (exe[0]) copy_str(g_executable, sizeof g_executable, exe);
    return 0;
}

/* The report of a failed search: every candidate and why it was rejected, and one fix. */
static void failure_report(const Candidate c[NCANDIDATES], char *err, size_t errn)
{
    size_t k = 0;
    const char *fix = NULL;
    k += snprintf(err + k, errn - k, "no usable Python for this FMU (a host that is not Python "
                  "needs a Python 3.%d or newer with numpy and a shared libpython; tried in "
                  "order):", MIN_MINOR);
    for (int i = 0; i < NCANDIDATES && k < errn; i++) {
        if (c[i].exe[0])
            k += snprintf(err + k, errn - k, "\n  %d. %s: %s %s", i + 1, c[i].how, c[i].exe,
                          c[i].reason);
        else
            k += snprintf(err + k, errn - k, "\n  %d. %s: %s", i + 1, c[i].how, c[i].missing);
        if (!fix && c[i].fix[0]) fix = c[i].fix;
    }
    if (k < errn) {
        if (fix)
            snprintf(err + k, errn - k, "\nFix: %s", fix);
        else
            snprintf(err + k, errn - k, "\nFix: install a Python 3.%d or newer with numpy and a "
                     "shared libpython as python3 (Debian/Ubuntu: apt-get install python3 "
                     "python3-numpy libpython3-dev), or set " PYTHON_ENV_VAR " to one",
                     MIN_MINOR);
    }
}

/* Python for this process: 0, or -1 and a report in err (the instance is then Broken).
   *warning: why an interpreter already in the process may not suit the FMU. */
static int ensure_python(const Layout *L, char *err, size_t errn)
{
    if (g_failure[0]) {
        snprintf(err, errn, "%s", g_failure);
        return -1;
    }
    if (g_python_ready) return 0;
    void *loaded = py_sym("Py_IsInitialized");
    if (loaded && ((int (*)(void))loaded)()) { /* a Python host, or another FMU's shim */
        if (resolve_python(err, errn) || adopt_python(err, errn)) return -1;
        g_python_ready = 1;
        return 0;
    }
    /* No initialised Python in the process: find one. */
    Candidate c[NCANDIDATES];
    find_candidates(L, c);
    int chosen = -1, rc = -1;
    char loaded_lib[PATH_MAX] = "";
    if (loaded) { /* a libpython is loaded but not initialised: only that one can be used */
        Dl_info info;
        if (dladdr(loaded, &info) && info.dli_fname && !realpath(info.dli_fname, loaded_lib))
            copy_str(loaded_lib, sizeof loaded_lib, info.dli_fname);
    }
    for (int i = 0; i < NCANDIDATES && chosen < 0; i++) {
        if (!c[i].exe[0]) continue;
        run_probe(&c[i]);
        if (c[i].reason[0]) continue;
        judge(&c[i]);
        if (c[i].reason[0]) continue;
        if (loaded) {
            char real_lib[PATH_MAX];
            if (!realpath(c[i].libpython, real_lib)) copy_str(real_lib, sizeof real_lib, c[i].libpython);
            if (strcmp(real_lib, loaded_lib)) {
                snprintf(c[i].reason, sizeof c[i].reason, "uses %s, but this process has "
                         "already loaded %s (one process holds one interpreter)", c[i].libpython,
                         loaded_lib);
                continue;
            }
        } else if (!dlopen(c[i].libpython, RTLD_NOW | RTLD_GLOBAL | RTLD_NODELETE)) {
            /* RTLD_GLOBAL: pythonfmu's binary and numpy's C extensions resolve the C-API here.
               RTLD_NODELETE: an interpreter cannot be unloaded. */
            snprintf(c[i].reason, sizeof c[i].reason, "cannot be loaded: %s", dlerror());
            continue;
        }
        chosen = i;
    }
    if (chosen < 0) {
        failure_report(c, err, errn);
    } else if (resolve_python(err, errn) == 0 && init_python(&c[chosen], err, errn) == 0) {
        snprintf(g_chosen, sizeof g_chosen, "Python %s, %s (%s), libpython %s, numpy %s",
                 c[chosen].version, c[chosen].executable, c[chosen].how, c[chosen].libpython,
                 c[chosen].numpy);
        copy_str(g_executable, sizeof g_executable, c[chosen].executable);
        if (chosen > 0 && c[0].exe[0])
            snprintf(g_warning, sizeof g_warning, "%.200s was rejected: %.1000s %.1024s; using %.1000s "
                     "instead",
                     c[0].how, c[0].exe, c[0].reason, c[chosen].executable);
        g_python_ready = 1;
        rc = 0;
    } else {
        /* committed to this libpython: the process cannot try another */
        char why[REPORT_MAX / 2];
        copy_str(why, sizeof why, err);
        snprintf(g_failure, sizeof g_failure, "Python %s (%s, %s) was loaded but could not be "
                 "set up: %s", c[chosen].version, c[chosen].executable, c[chosen].how, why);
        snprintf(err, errn, "%s", g_failure);
    }
    for (int i = 0; i < NCANDIDATES; i++) free(c[i].output);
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
    if (pythonfmu.finalize) pythonfmu.finalize();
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

/* The protocol with the Python slave: its _fmu_state_from_bytes never raises and returns a
   dict; for invalid content the dict has "error": <text>. 1 (and why) if it refused. */
static int slave_refused(fmi2FMUstate state, char *why, size_t n)
{
    int refused = 0;
    int gil = py.GILStateEnsure();
    int is_dict = py.ObjectIsInstance(state, py.DictType);
    if (is_dict != 1) {
        if (is_dict < 0) py.ErrClear();
        snprintf(why, n, "the slave's _fmu_state_from_bytes returned no dict");
        refused = 1;
    } else {
        PyObj *error = py.DictGetItemString(state, "error"); /* borrowed, no exception set */
        if (error) {
            const char *text = py.UnicodeAsUTF8(error);
            if (!text) py.ErrClear();
            snprintf(why, n, "%s", text ? text : "the state is invalid ('error' is not a str)");
            refused = 1;
        }
    }
    py.GILStateRelease(gil);
    return refused;
}

#define REAL_SYM(field, name)                                                                  \
    do {                                                                                       \
        *(void **)(&pythonfmu.field) = dlsym(h, name);                                         \
        if (!pythonfmu.field) {                                                                     \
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
    pythonfmu.StateRefused = slave_refused;
    *(void **)(&pythonfmu.finalize) = dlsym(h, "finalizePythonInterpreter"); /* optional */
    pythonfmu.handle = h;
    hot_install(); /* `real`: pythonfmu's calls, or the compiled corner's (python_hot.c) */
    return 0;
}

/* Python and pythonfmu's binary, once per process; serialised by g_lock. Returns 0, -1 if the
   environment fails the FMU (no usable Python, pythonfmu's binary cannot be loaded: the
   instance is then Broken) or -2 if the FMU is incomplete (fmi2Instantiate returns NULL). */
static int ensure_loaded(const Layout *L, char *err, size_t errn)
{
    int rc = 0;
    pthread_mutex_lock(&g_lock);
    if (!g_loaded) {
        if (!L->real_binary[0] || !readable(L->real_binary)) {
            snprintf(err, errn, "fmi2Instantiate: pythonfmu's binary %s is missing: the FMU is "
                     "incomplete, rebuild it with build_fmu.py",
                     L->real_binary[0] ? L->real_binary : "(path unknown)");
            rc = -2;
        }
        if (rc == 0) rc = ensure_python(L, err, errn);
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

/* The requirement line of resources/requirements.txt for distribution `name` (quoted for a
   shell), or just the name. */
static void requirement_for(const char *resources, const char *name, char *out, size_t n)
{
    char path[PATH_MAX], line[256];
    snprintf(out, n, "%s", name);
    if (join(path, sizeof path, resources, "/requirements.txt")) return;
    FILE *f = fopen(path, "r");
    if (!f) return;
    size_t len = strlen(name);
    while (fgets(line, sizeof line, f)) {
        line[strcspn(line, "\r\n")] = '\0';
        int same = len > 0;
        for (size_t k = 0; same && k < len; k++) {
            char a = line[k], b = name[k];
            if (a == '-') a = '_';
            if (b == '-') b = '_';
            if ((a | 0x20) != (b | 0x20)) same = 0;
        }
        if (same && line[len] && strchr("<>=!~ ;[", line[len]) && !strchr(line, '\'')) {
            snprintf(out, n, "'%s'", line);
            break;
        }
    }
    fclose(f);
}

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                     fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                     const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                     fmi2Boolean loggingOn)
{
    Layout L;
    Interface I;
    char err[REPORT_MAX];
    char uri[PATH_MAX + 8];
    if (!functions || !functions->logger) return NULL; /* no way to say why */
    find_layout(fmuResourceLocation, &L);
    if (check_instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, L.resources, &I, err,
                          sizeof err)) {
        host_log(functions, instanceName, fmi2Error, "%s", err);
        return NULL; /* the master's mistake, or an incomplete FMU */
    }
    int rc = ensure_loaded(&L, err, sizeof err);
    if (rc == -2) {
        host_log(functions, instanceName, fmi2Error, "%s", err);
        return NULL;
    }
    if (rc) {
        /* the environment's failure: a Broken instance, so that a master that does not check
           for NULL goes on, and one that checks statuses gets fmi2Error at its first call */
        host_log(functions, instanceName, fmi2Error, "fmi2Instantiate: %s", err);
        return broken_instance(instanceName, functions, loggingOn, err);
    }
    if (loggingOn)
        host_log(functions, instanceName, fmi2OK, "fmi2Instantiate: using %s", g_chosen);
    if (g_warning[0])
        host_log(functions, instanceName, fmi2Warning, "fmi2Instantiate: %s", g_warning);

    ShimInstance *s = new_instance(instanceName, functions, loggingOn, &I);
    if (!s) return NULL;

    /* pythonfmu strips "file://" and does not decode: give it the decoded local path (always
       known here: fmu_interface.txt was read from it). */
    snprintf(uri, sizeof uri, "file://%s", L.resources);
    /* loggingOn is always true for pythonfmu (it drops messages otherwise, errors included);
       the shim filters for the host. */
    pin_slave_globals(L.resources);
    s->real = real.Instantiate(instanceName, fmuType, fmuGUID, uri, &s->to_real, visible,
                               fmi2True);
    if (s->real) {
        s->fatal_message[0] = '\0'; /* only what happens to the instance from now on counts */
        s->first_error[0] = '\0';
        register_instance(s);
        return s;
    }
    char exe[PATH_MAX] = "";
    if (g_owner) {
        copy_str(exe, sizeof exe, g_executable[0] ? g_executable : "python3");
    } else {
        int gil = py.GILStateEnsure();
        PyObj *e = py.SysGetObject("executable");
        const char *t = e ? py.UnicodeAsUTF8(e) : NULL;
        if (!t) py.ErrClear();
        copy_str(exe, sizeof exe, (t && t[0]) ? t : "python3");
        py.GILStateRelease(gil);
    }
    if (s->missing_module[0]) {
        char top[sizeof s->missing_module], req[300];
        copy_str(top, sizeof top, s->missing_module);
        char *dot = strchr(top, '.');
        if (dot) *dot = '\0';
        requirement_for(L.resources, top, req, sizeof req);
        snprintf(err, sizeof err,
                 "Python module '%s' cannot be imported by the Python this FMU runs in (%s), so "
                 "the FMU cannot be instantiated. Install it with: %s -m pip install %s "
                 "(the distribution name may differ from the module name)",
                 s->missing_module, exe, exe, req);
    } else {
        snprintf(err, sizeof err, "pythonfmu's fmi2Instantiate failed in the Python this FMU "
                 "runs in (%s): %s", exe, s->first_error[0] ? s->first_error : "no message");
    }
    free_shim(s);
    host_log(functions, instanceName, fmi2Error, "fmi2Instantiate: %s", err);
    return broken_instance(instanceName, functions, loggingOn, err);
}
