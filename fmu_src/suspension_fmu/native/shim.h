/*
 * shim.h: what the two halves of the shim share (internal: nothing here is exported).
 *
 *   fmi2_shim.c   the process side: finding the FMU's files, loading libpython and pythonfmu's
 *                 binary, the logger given to pythonfmu, the registry of live instances,
 *                 fmi2Instantiate;
 *   fmi2_calls.c  the instance side: the FMI 2.0 co-simulation state table, the argument
 *                 checks, the FMU states and their serialization, every other FMI call.
 */
#ifndef SUSPENSION_FMU_SHIM_H
#define SUSPENSION_FMU_SHIM_H

#include "fmi2_abi.h"

#include <stddef.h>

#define EXPORT __attribute__((visibility("default")))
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
} RealApi;
extern RealApi real;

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

/* fmi2_shim.c */
ShimInstance *shim_of(fmi2Component c); /* c if it is a live instance of this shim, else NULL */
void unregister_instance(ShimInstance *s);
void free_categories(ShimInstance *s);
void free_shim(ShimInstance *s);
void shim_log(const ShimInstance *s, fmi2Status status, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
/* The first `limit` of `size` bytes as printable ASCII (\xNN escapes, "..." if cut): what a
   message may quote of the host's bytes. */
void printable(char *out, size_t n, const char *bytes, size_t size, size_t limit);

#endif /* SUSPENSION_FMU_SHIM_H */
