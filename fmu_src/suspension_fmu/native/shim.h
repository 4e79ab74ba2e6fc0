/*
 * shim.h: what the parts of an FMU binary share (internal: nothing here is exported).
 *
 *   fmi2_common.c the registry of live instances, the logger given to the model side,
 *                 fmi2Instantiate's checks, helpers;
 *   fmi2_calls.c  the instance side: the FMI 2.0 co-simulation state table, the argument
 *                 checks, the FMU states and their serialization, every other FMI call, each
 *                 forwarded to the model side through `real`;
 * and one model side with fmi2Instantiate:
 *   fmi2_shim.c   the Python FMU: loading libpython and pythonfmu's binary; `real` is
 *                 python_hot.c's calls: pythonfmu's, or the compiled corner's (corner_fmu.c)
 *                 once the slave has handed its corner over;
 *   corner_native.c  the native FMU: `real` is the compiled corner's (corner_fmu.c).
 */
#ifndef SUSPENSION_FMU_SHIM_H
#define SUSPENSION_FMU_SHIM_H

#include "fmi2_abi.h"

#include <stddef.h>

#if defined(__linux__) && defined(__x86_64__)
#include <features.h>
#endif
#if defined(__GLIBC__) && defined(__x86_64__)
/* The oldest versions of the glibc symbols whose default version is newer (glibc 2.34 moved
   them from libdl and libpthread into libc): a binary built here then loads on glibc 2.17
   and later, not only on the build's. The binaries list libdl.so.2 and libpthread.so.0 as
   needed (linked by file name: -ldl alone is an empty archive since 2.34), where old glibc
   has these versions. */
__asm__(".symver dladdr,dladdr@GLIBC_2.2.5");
__asm__(".symver dlopen,dlopen@GLIBC_2.2.5");
__asm__(".symver dlsym,dlsym@GLIBC_2.2.5");
__asm__(".symver dlerror,dlerror@GLIBC_2.2.5");
__asm__(".symver pthread_once,pthread_once@GLIBC_2.2.5");
#endif

#ifdef _WIN32
/* win64 (mingw-w64): the exported FMI functions; printf-style checks of the C99 printf that
   __USE_MINGW_ANSI_STDIO selects (%zu) */
#define EXPORT __declspec(dllexport)
#define PRINTF_LIKE(f, a) __attribute__((format(gnu_printf, f, a)))
#else
#define EXPORT __attribute__((visibility("default")))
#define PRINTF_LIKE(f, a) __attribute__((format(printf, f, a)))
#endif
#define SHIM_MAGIC 0x53484d32u  /* "SHM2" */
#define STATE_MAGIC 0x53544d31u /* "STM1" */
#define GUID_MAX 256            /* longest GUID (bytes, with the NUL) fmu_interface.txt may hold */
#define MSG_MAX 512

/* ------------------------------------------------------------------------------------------ */
/* The Python C-API functions the shim uses, resolved with dlsym (the shim does not link       */
/* libpython, so it loads in any host).                                                         */

typedef void PyObj;
typedef struct {
    int (*IsInitialized)(void);
    void (*InitializeEx)(int);
    int (*FinalizeEx)(void);
    void *(*SaveThread)(void);
    void (*RestoreThread)(void *);
    int (*GILStateEnsure)(void);
    void (*GILStateRelease)(int);
    PyObj *(*ImportAddModule)(const char *);
    PyObj *(*ImportGetModuleDict)(void);
    PyObj *(*ModuleGetDict)(PyObj *);
    PyObj *(*RunStringFlags)(const char *, int, PyObj *, PyObj *, void *);
    PyObj *(*DictGetItemString)(PyObj *, const char *);
    PyObj *(*ObjectCallFunction)(PyObj *, const char *, ...);
    int (*ObjectIsInstance)(PyObj *, PyObj *);
    const char *(*UnicodeAsUTF8)(PyObj *);
    PyObj *(*SysGetObject)(const char *);
    void (*DecRef)(PyObj *);
    void (*IncRef)(PyObj *);
    PyObj *(*ObjectCallMethod)(PyObj *, const char *, const char *, ...);
    int (*DictSetItemString)(PyObj *, const char *, PyObj *);
    char *(*BytesAsString)(PyObj *);
    long (*BytesSize)(PyObj *); /* Py_ssize_t */
    void (*ErrPrint)(void);
    void (*ErrClear)(void);
    PyObj *None;     /* &_Py_NoneStruct */
    PyObj *DictType; /* &PyDict_Type */
} PyApi;
extern PyApi py;

/* ------------------------------------------------------------------------------------------ */
/* pythonfmu's binary                                                                           */

typedef struct {
    void *handle;
    void (*finalize)(void); /* finalizePythonInterpreter(): pythonfmu's "pyState = nullptr" */
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2SetupExperimentTYPE *SetupExperiment;
    fmi2EnterInitializationModeTYPE *EnterInitializationMode;
    fmi2ExitInitializationModeTYPE *ExitInitializationMode;
    fmi2TerminateTYPE *Terminate;
    fmi2ResetTYPE *Reset;
    fmi2GetRealTYPE *GetReal;
    fmi2SetRealTYPE *SetReal;
    fmi2GetFMUstateTYPE *GetFMUstate;
    fmi2SetFMUstateTYPE *SetFMUstate;
    fmi2FreeFMUstateTYPE *FreeFMUstate;
    fmi2SerializedFMUstateSizeTYPE *SerializedFMUstateSize;
    fmi2SerializeFMUstateTYPE *SerializeFMUstate;
    fmi2DeSerializeFMUstateTYPE *DeSerializeFMUstate;
    fmi2DoStepTYPE *DoStep;
    fmi2GetStatusTYPE *GetStatus;
    fmi2GetRealStatusTYPE *GetRealStatus;
    fmi2GetIntegerStatusTYPE *GetIntegerStatus;
    fmi2GetBooleanStatusTYPE *GetBooleanStatus;
    fmi2GetStringStatusTYPE *GetStringStatus;
    /* A deserialized state the model side refuses after all (1, and why): the Python slave
       answers refusals inside the state object it returns. NULL: every state it returns is
       good (it refuses with fmi2Error itself). */
    int (*StateRefused)(fmi2FMUstate state, char *why, size_t n);
} RealApi;
extern RealApi real;       /* what fmi2_calls.c forwards to */
extern RealApi pythonfmu;  /* the Python FMU: pythonfmu's binary (fmi2_shim.c loads it) */
void hot_install(void);    /* the Python FMU: `real` := python_hot.c's calls over pythonfmu's */

/* ------------------------------------------------------------------------------------------ */
/* Instances and FMU states                                                                     */

/* The FMI 2.0 co-simulation states the shim tracks (bits, so that a set of them is a mask).
   StepInProgress, StepFailed and StepCanceled are never entered: every fmi2DoStep completes
   before it returns, and a refused step leaves the instance in StepComplete. */
typedef enum {
    MODE_INSTANTIATED = 1 << 0,
    MODE_INITIALIZATION = 1 << 1,
    MODE_STEP_COMPLETE = 1 << 2,
    MODE_TERMINATED = 1 << 3,
    MODE_FATAL = 1 << 4, /* pythonfmu failed fatally: only fmi2FreeInstance is left */
    MODE_BROKEN = 1 << 5, /* fmi2Instantiate could not start Python or the slave (no usable
                             Python, a missing module): the instance holds only the reason;
                             every call but fmi2FreeInstance returns fmi2Error with it */
} Mode;

typedef struct ShimInstance ShimInstance;

/* What fmi2GetFMUstate/fmi2DeSerializeFMUstate hand out: pythonfmu's state (a Python object)
   plus the state-machine state it was taken in, as the Reference FMUs' setFMUState restores. */
typedef struct ShimState {
    unsigned magic;
    ShimInstance *owner;
    Mode mode;
    fmi2FMUstate real;
    struct ShimState *next; /* the owner's registry */
} ShimState;

struct ShimInstance {
    unsigned magic;
    ShimInstance *next_live;       /* registry of live instances (fmi2_shim.c) */
    fmi2Component real;
    fmi2CallbackFunctions host;    /* the host's callbacks (copied) */
    fmi2CallbackFunctions to_real; /* ours, given to pythonfmu: componentEnvironment = this */
    char *name;
    int logging_on;                /* the host's loggingOn / fmi2SetDebugLogging */
    char **categories;
    size_t ncategories;
    fmi2Status worst;              /* worst status logged during the current call */
    char missing_module[128];      /* from "No module named '...'" during fmi2Instantiate */
    Mode mode;
    char guid[GUID_MAX];           /* from fmu_interface.txt */
    size_t real_variables;         /* value references 0 .. real_variables - 1, all Real */
    ShimState *states;             /* the FMU states handed out and not freed */
    char fatal_message[MSG_MAX];   /* first message pythonfmu or the slave logged as fatal */
    char fatal_reason[2 * MSG_MAX];  /* why the instance is Fatal (empty while it is not) */
    char first_error[MSG_MAX];     /* first error pythonfmu or the slave logged in fmi2Instantiate */
    char *broken_reason;           /* Broken: why (malloc'ed), else NULL */
};

/* What the build recorded about the FMU's interface (resources/fmu_interface.txt). */
#define INTERFACE_FILE_NAME "fmu_interface.txt"
typedef struct {
    char guid[GUID_MAX];
    size_t real_variables;
} Interface;

/* fmi2_common.c */
ShimInstance *shim_of(fmi2Component c); /* c if it is a live instance of this shim, else NULL */
void register_instance(ShimInstance *s);
/* A new instance in Instantiated, its model-side callbacks (to_real) pointing to the shim's
   logger; not registered yet. NULL if out of memory. */
ShimInstance *new_instance(fmi2String instanceName, const fmi2CallbackFunctions *functions,
                           int loggingOn, const Interface *I);
/* A Broken instance (registered): every call but fmi2FreeInstance answers fmi2Error with
   `reason`. NULL only if out of memory. */
ShimInstance *broken_instance(fmi2String instanceName, const fmi2CallbackFunctions *functions,
                              int loggingOn, const char *reason);
int check_instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                      fmi2String fmuResourceLocation, const char *resources, Interface *I,
                      char *err, size_t errn);
int read_interface(const char *resources, Interface *I, const char *resource_uri, char *err,
                   size_t errn);
/* The FMU's resources folder: fmuResourceLocation's, else <this library>/../../resources, the
   one holding `marker` ("/name"). -1 (out empty) if neither has it. */
int find_resources(const char *resource_uri, const char *marker, char *out, size_t n);
void shim_logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                 fmi2String category, fmi2String message, ...);
void *shim_calloc(size_t n, size_t size);
void shim_free(void *p);
const char *default_category(fmi2Status status);
int category_enabled(const ShimInstance *s, const char *category);
void host_log(const fmi2CallbackFunctions *cb, fmi2String name, fmi2Status status,
              const char *fmt, ...) PRINTF_LIKE(4, 5);
int copy_str(char *dst, size_t n, const char *src);
int join(char *dst, size_t n, const char *a, const char *b); /* dst := a + b; -1 if too long */
int uri_to_path(const char *uri, char *out, size_t n);
void dirname_inplace(char *path);
int readable(const char *path);
void unregister_instance(ShimInstance *s);
void free_categories(ShimInstance *s);
void free_shim(ShimInstance *s);
void shim_log(const ShimInstance *s, fmi2Status status, const char *fmt, ...)
    PRINTF_LIKE(3, 4);
/* The first `limit` of `size` bytes as printable ASCII (\xNN escapes, "..." if cut): what a
   message may quote of the host's bytes. */
void printable(char *out, size_t n, const char *bytes, size_t size, size_t limit);

/* ------------------------------------------------------------------------------------------ */
/* corner_fmu.c: the compiled corner's model side (the native FMU's, and the Python FMU's hot   */
/* path once its slave has handed the corner over: python_hot.c)                              */

typedef struct CornerData CornerData;   /* variables, tables, laws (corner_fmu.h) */
typedef struct CornerModel CornerModel; /* one instance's whole state */
/* The data in `blob` (`bytes`: corner_fmu.h's doubles then the text; kept, not copied), its
   tables the blob's or `tables`; NULL and why if it is not a corner's. */
CornerData *corner_data_new(double *blob, size_t bytes, const double *tables, char *err,
                            size_t errn);
int corner_data_variables(const CornerData *d);
void corner_data_free(CornerData *d); /* not the blob */
/* An instance at the start values, logging through `cb`; NULL if out of memory. */
CornerModel *corner_model_new(const CornerData *d, const char *name,
                              const fmi2CallbackFunctions *cb);
void corner_model_free(CornerModel *C);
/* The instance's whole state from / into `exchange`, laid out as corner_saved. */
void corner_model_load(CornerModel *C, const double *exchange);
void corner_model_store(const CornerModel *C, double *exchange);
int corner_model_all_inputs(const CornerModel *C, const fmi2ValueReference vr[], size_t nvr);
/* The FMI calls on a CornerModel (fmi2_calls.c has checked the state and the arguments). */
fmi2Status cf_GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]);
fmi2Status cf_SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                      const fmi2Real value[]);
fmi2Status cf_DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior);
fmi2Status cf_GetRealStatus(fmi2Component c, const fmi2StatusKind kind, fmi2Real *value);
void corner_real_api(RealApi *r);

#endif /* SUSPENSION_FMU_SHIM_H */
