/*
 * fmi2_common.c: what every binary of this project that exports the FMI 2.0 API shares: the
 * registry of live instances, the logger between the model side and the host (it raises a
 * call's status to the worst one logged during it), fmi2Instantiate's argument checks against
 * resources/fmu_interface.txt, Broken instances, and small string and path helpers.
 *
 * Two binaries link it: the Python FMU's shim (fmi2_shim.c: Python and pythonfmu's binary
 * behind it) and the Python-free native FMU (corner_fmu.c: the compiled corner behind it).
 * fmi2_calls.c, the FMI state table and the argument checks, is the same for both.
 */
#define _GNU_SOURCE
#include "shim.h"

#ifdef _WIN32
#include <windows.h>
#else
#include <dlfcn.h>
#endif
#include <errno.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

/* ------------------------------------------------------------------------------------------ */
/* Helpers                                                                                      */

const char *default_category(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

void host_log(const fmi2CallbackFunctions *cb, fmi2String name, fmi2Status status,
                     const char *fmt, ...) PRINTF_LIKE(4, 5);

void host_log(const fmi2CallbackFunctions *cb, fmi2String name, fmi2Status status,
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

int copy_str(char *dst, size_t n, const char *src)
{
    size_t len = strlen(src);
    if (len >= n) return -1;
    memcpy(dst, src, len + 1);
    return 0;
}

/* dst := a + b; -1 (dst empty) if it does not fit. */
int join(char *dst, size_t n, const char *a, const char *b)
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
int uri_to_path(const char *uri, char *out, size_t n)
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
#ifdef _WIN32
    if (k > 2 && out[0] == '/' && out[2] == ':') { /* file:///C:/x -> C:/x */
        memmove(out, out + 1, k);
        k--;
    }
#endif
    return k ? 0 : -1;
}

void dirname_inplace(char *path)
{
    char *slash = strrchr(path, '/');
    if (slash && slash != path)
        *slash = '\0';
    else if (slash)
        slash[1] = '\0';
}

int readable(const char *path) { return access(path, R_OK) == 0; }


/* Reads fmu_interface.txt from the resources folder find_layout() found; -1 and err if it is
   missing or does not say what the shim needs. */
int read_interface(const char *resources, Interface *I, const char *resource_uri, char *err,
                          size_t errn)
{
    char path[PATH_MAX], line[GUID_MAX + 64], shown[4 * 200 + 8];
    int format = 0, have_count = 0, lineno = 0, rc = 0;
    memset(I, 0, sizeof *I);
    if (!resources[0] ||
        join(path, sizeof path, resources, "/" INTERFACE_FILE_NAME)) {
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
/* The logger given to pythonfmu                                                                */

int category_enabled(const ShimInstance *s, const char *category)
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
void shim_logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    ShimInstance *s = (ShimInstance *)env;
    if (!s || s->magic != SHIM_MAGIC) return;
    if (!message) message = "";
    if (!category || !category[0]) category = default_category(status);
    if ((status == fmi2Error || status == fmi2Fatal) && status > s->worst) s->worst = status;
    if (status == fmi2Fatal && !s->fatal_message[0])
        snprintf(s->fatal_message, sizeof s->fatal_message, "%s", message);
    if (status >= fmi2Error && !s->first_error[0])
        snprintf(s->first_error, sizeof s->first_error, "%s", message);
    note_missing_module(s, message);
    if ((status == fmi2Error || status == fmi2Fatal || category_enabled(s, category)) &&
        s->host.logger)
        s->host.logger(s->host.componentEnvironment, instance ? instance : s->name, status,
                       category, "%s", message);
}

void *shim_calloc(size_t n, size_t size) { return calloc(n, size); }
void shim_free(void *p) { free(p); }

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

void register_instance(ShimInstance *s)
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
    free(s->broken_reason);
    s->magic = 0;
    free(s);
}

EXPORT const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

EXPORT const char *fmi2GetVersion(void) { return fmi2Version; }

/* The checks pythonfmu skips (it aborts on a NULL instanceName, ignores fmuType and fmuGUID),
   done before Python is loaded; the GUID against resources/fmu_interface.txt. */
int check_instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                             fmi2String fmuResourceLocation, const char *resources, Interface *I,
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
    if (read_interface(resources, I, fmuResourceLocation, err, errn)) return -1;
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

/* A Broken instance: registered, holds only the reason; every call but fmi2FreeInstance
   answers fmi2Error with it (fmi2_calls.c). NULL only if out of memory. */
ShimInstance *broken_instance(fmi2String instanceName,
                                     const fmi2CallbackFunctions *functions, int loggingOn,
                                     const char *reason)
{
    ShimInstance *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->magic = SHIM_MAGIC;
    s->host = *functions;
    s->name = strdup(instanceName);
    s->broken_reason = strdup(reason);
    if (!s->name || !s->broken_reason) {
        free_shim(s);
        return NULL;
    }
    s->logging_on = loggingOn;
    s->mode = MODE_BROKEN;
    register_instance(s);
    return s;
}

/* ------------------------------------------------------------------------------------------ */

int find_resources(const char *resource_uri, const char *marker, char *out, size_t n)
{
    char self[PATH_MAX] = "", candidate[PATH_MAX];
    out[0] = '\0';
    if (resource_uri && uri_to_path(resource_uri, out, n) == 0 &&
        join(candidate, sizeof candidate, out, marker) == 0 && readable(candidate))
        return 0;
#ifdef _WIN32
    HMODULE module = NULL;
    if (GetModuleHandleExA(GET_MODULE_HANDLE_EX_FLAG_FROM_ADDRESS |
                               GET_MODULE_HANDLE_EX_FLAG_UNCHANGED_REFCOUNT,
                           (LPCSTR)(void *)&find_resources, &module) &&
        GetModuleFileNameA(module, self, sizeof self) < sizeof self) {
        for (char *c = self; *c; c++)
            if (*c == '\\') *c = '/';
    }
    int absolute = self[0] && self[1] == ':';
#else
    Dl_info info;
    if (dladdr((void *)&find_resources, &info) && info.dli_fname)
        copy_str(self, sizeof self, info.dli_fname);
    int absolute = self[0] == '/';
#endif
    if (absolute) { /* <root>/binaries/<platform>/<id>.so */
        char root[PATH_MAX];
        copy_str(root, sizeof root, self);
        dirname_inplace(root);
        dirname_inplace(root);
        dirname_inplace(root);
        if (join(out, n, root, "/resources") == 0 &&
            join(candidate, sizeof candidate, out, marker) == 0 && readable(candidate))
            return 0;
    }
    out[0] = '\0';
    return -1;
}

ShimInstance *new_instance(fmi2String instanceName, const fmi2CallbackFunctions *functions,
                           int loggingOn, const Interface *I)
{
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
    copy_str(s->guid, sizeof s->guid, I->guid);
    s->real_variables = I->real_variables;
    s->to_real.logger = shim_logger;
    s->to_real.allocateMemory = functions->allocateMemory ? functions->allocateMemory : shim_calloc;
    s->to_real.freeMemory = functions->freeMemory ? functions->freeMemory : shim_free;
    s->to_real.stepFinished = NULL;
    s->to_real.componentEnvironment = s;
    return s;
}
