/*
 * corner_native.c: the Python-free corner FMU's fmi2Instantiate and its data file.
 *
 * The model side is corner_fmu.c (shared with the Python FMU's shim, whose hot path steps with
 * it); this file maps resources/corner_fmu.bin once per process and installs corner_fmu.c's
 * functions as `real`, the model side fmi2_calls.c forwards to.
 */
#define _GNU_SOURCE
#include "corner_fmu.h"
#include "shim.h"

#include <errno.h>
#include <limits.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#ifndef _WIN32
#include <fcntl.h>
#include <sys/mman.h>
#include <unistd.h>
#endif

RealApi real;

/* The file's bytes, mapped read-only (the tables are tens of MB: mapped, an instance touches
   only the pages of the travel it visits, so start-up does not read them all); NULL and err
   if it cannot be had. Without mmap (win64) it is read into memory. */
static double *map_file(const char *path, long *bytes, char *err, size_t errn)
{
    void *p = NULL;
#ifndef _WIN32
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    off_t size = fd >= 0 ? lseek(fd, 0, SEEK_END) : -1; /* not fstat: glibc 2.33's symbol */
    if (size > 0) {
        p = mmap(NULL, (size_t)size, PROT_READ, MAP_PRIVATE, fd, 0);
        if (p == MAP_FAILED) p = NULL;
        else *bytes = (long)size;
    }
    int e = errno;
    if (fd >= 0) close(fd);
    if (!p)
        snprintf(err, errn, "fmi2Instantiate: cannot read %s (%s): the FMU is incomplete, "
                 "rebuild it with build_fmu.py --runtime native", path, strerror(e));
#else
    FILE *f = fopen(path, "rb");
    if (f && fseek(f, 0, SEEK_END) == 0 && (*bytes = ftell(f)) > 0 && fseek(f, 0, SEEK_SET) == 0 &&
        (p = malloc((size_t)*bytes)) && fread(p, 1, (size_t)*bytes, f) != (size_t)*bytes) {
        free(p);
        p = NULL;
    }
    if (!p)
        snprintf(err, errn, "fmi2Instantiate: cannot read %s (%s): the FMU is incomplete, "
                 "rebuild it with build_fmu.py --runtime native", path, f ? "short read" : strerror(errno));
    if (f) fclose(f);
#endif
    return (double *)p;
}

static void unmap_file(double *blob, long bytes)
{
#ifndef _WIN32
    munmap(blob, (size_t)bytes);
#else
    (void)bytes;
    free(blob);
#endif
}

/* The data files read so far: one per resources folder, shared read-only by the instances. */
typedef struct Loaded {
    struct Loaded *next;
    char path[PATH_MAX];
    CornerData *d;
} Loaded;

static pthread_mutex_t g_data_lock = PTHREAD_MUTEX_INITIALIZER;
static Loaded *g_loaded;

/* The data of the FMU whose resources folder is `resources`; NULL and err if it cannot be read. */
static const CornerData *load_data(const char *resources, char *err, size_t errn)
{
    char path[PATH_MAX], why[512];
    if (join(path, sizeof path, resources, "/" CORNER_FMU_FILE))
        return snprintf(err, errn, "the resources path is too long"), NULL;
    pthread_mutex_lock(&g_data_lock);
    Loaded *l = g_loaded;
    while (l && strcmp(l->path, path)) l = l->next;
    if (l) {
        pthread_mutex_unlock(&g_data_lock);
        return l->d;
    }
    long bytes = -1;
    double *blob = map_file(path, &bytes, err, errn);
    CornerData *d = NULL;
    if (blob) {
        l = calloc(1, sizeof *l);
        d = l ? corner_data_new(blob, (size_t)bytes, NULL, why, sizeof why) : NULL;
        if (!d) {
            snprintf(err, errn, "fmi2Instantiate: %s: %s", path, l ? why : "out of memory");
            unmap_file(blob, bytes);
            free(l);
        } else {
            copy_str(l->path, sizeof l->path, path);
            l->d = d;
            l->next = g_loaded;
            g_loaded = l;
        }
    }
    pthread_mutex_unlock(&g_data_lock);
    return d;
}

static void install_api(void) { corner_real_api(&real); }

static pthread_once_t g_api_once = PTHREAD_ONCE_INIT;

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                     fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                     const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                     fmi2Boolean loggingOn)
{
    (void)visible;
    char resources[PATH_MAX], err[8192];
    Interface I;
    if (!functions || !functions->logger) return NULL; /* no way to say why */
    pthread_once(&g_api_once, install_api);
    find_resources(fmuResourceLocation, "/" INTERFACE_FILE_NAME, resources, sizeof resources);
    if (check_instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, resources, &I, err,
                          sizeof err)) {
        host_log(functions, instanceName, fmi2Error, "%s", err);
        return NULL; /* the master's mistake, or an incomplete FMU */
    }
    const CornerData *d = load_data(resources, err, sizeof err);
    if (!d) {
        host_log(functions, instanceName, fmi2Error, "%s", err);
        return NULL;
    }
    if ((size_t)corner_data_variables(d) != I.real_variables) {
        host_log(functions, instanceName, fmi2Error, "fmi2Instantiate: %.1000s/" INTERFACE_FILE_NAME
                 " declares %zu Real variables, " CORNER_FMU_FILE " has %d: the FMU is "
                 "inconsistent, rebuild it", resources, I.real_variables, corner_data_variables(d));
        return NULL;
    }
    ShimInstance *s = new_instance(instanceName, functions, loggingOn, &I);
    if (!s) return NULL;
    CornerModel *C = corner_model_new(d, instanceName, &s->to_real);
    if (!C) {
        free_shim(s);
        return NULL;
    }
    s->real = C;
    register_instance(s);
    return s;
}
