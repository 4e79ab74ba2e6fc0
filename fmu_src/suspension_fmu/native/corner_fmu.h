/*
 * corner_fmu.h: the data file of the Python-free corner FMU, resources/corner_fmu.bin.
 *
 * suspension_fmu/native_fmu.py writes it at build time, corner_fmu.c reads it in
 * fmi2Instantiate; native_fmu.py reads the enums below from this file, so a slot has one
 * definition. All numbers are little-endian IEEE doubles (counts, flags and offsets too, exact
 * below 2^53), then the names as NUL-terminated UTF-8:
 *
 *   [F_HEADER]             the header below;
 *   [NV][V_SIZE]           one record per FMU variable, in value-reference order;
 *   tables                 the corner's tables block (suspension/native/corner_layout.h), as
 *                          suspension.kernel.tables_block writes it: the C step reads it in place;
 *   laws                   the laws block at the design values: every spring curve unscaled,
 *                          its factor in SP_SCALE (table_scale stays tunable);
 *   text                   F_TEXT_SIZE bytes: names and units (V_NAME, V_UNIT and
 *                          F_SOURCE_FILE are byte offsets into it).
 *
 * Offsets F_OFF_* count doubles from the start of the file; F_SIZE doubles precede the text.
 * The Python FMU hands its initialized corner to its shim in the same layout, without the
 * tables (F_OFF_TABLES 0: they are at F_TABLES_AT) and with the laws as they are (every curve
 * scaled, SP_SCALE 1).
 */
#ifndef SUSPENSION_CORNER_FMU_H
#define SUSPENSION_CORNER_FMU_H

#define CORNER_FMU_MAGIC 1313231427.0 /* "CFFN" */
#define CORNER_FMU_VERSION 1.0
#define CORNER_FMU_FILE "corner_fmu.bin"
#define CORNER_STATE_MAGIC 1096045395.0 /* "SATA" */
#define CORNER_STATE_VERSION 1.0

enum corner_fmu {
    F_MAGIC, F_VERSION,
    F_SIZE,                       /* doubles before the text */
    F_NV, F_OFF_VARS,             /* variables and their records */
    F_OFF_TABLES, F_OFF_LAWS, F_LAWS_SIZE,
    F_TEXT_SIZE,                  /* bytes */
    F_RIDE_HEIGHT,                /* m: the build's start of chassis.pos.z */
    F_STATIC_DEFLECTION,          /* m: the build's static tyre deflection (the road's reach
                                     before initialization) */
    F_SOURCE_FILE,                /* text offset: the model file's name, for messages */
    F_MAX_ADVANCE,                /* s: longest communication step (suspension.corner) */
    F_MAX_INTERNAL_STEPS,         /* internal steps one fmi2DoStep may take */
    F_TABLES_AT, F_EXCHANGE_AT,   /* 0 in a file. The Python FMU's hand-over (suspension_fmu/
                                     hot.py, python_hot.c): the addresses of the slave's tables
                                     block and exchange block (corner_saved), exact as doubles
                                     (user-space addresses are below 2^47) */
    F_HEADER
};

/* one FMU variable */
enum variable_record {
    V_CAUSALITY,                  /* corner_causality */
    V_VARIABILITY,                /* corner_variability */
    V_ROLE,                       /* corner_role: what a value does */
    V_TARGET,                     /* R_INPUT: state slot (S_*); R_OUTPUT: corner_outputs index;
                                     R_LAW: laws slot; else unused */
    V_MIN, V_MAX,                 /* NaN: none */
    V_START,
    V_NAME, V_UNIT,               /* text offsets */
    V_SIZE
};

enum corner_causality { C_PARAMETER, C_INPUT, C_OUTPUT };
enum corner_variability { VY_FIXED, VY_TUNABLE, VY_CONTINUOUS };

enum corner_role {
    R_INPUT,                      /* a corner input: written into the state block */
    R_OUTPUT,                     /* computed by corner_outputs */
    R_LAW,                        /* written into the laws block as it is (rates, lengths, gravity) */
    R_TYRE_EXTERNAL,              /* L_EXTERNAL_TYRE := value >= 0.5 */
    R_INITIAL_TRAVEL,
    R_INITIAL_EQUILIBRIUM,        /* >= 0.5: start in static equilibrium */
    R_MAX_STEP,                   /* solver.max_step */
    R_VALUE                       /* a value only: the Python FMU's slave applies it (its hot
                                     path hands every call that sets one to Python) */
};

/* The serialized FMU state (the payload after fmi2_calls.c's header line), doubles:
 *   [Z_HEADER], then state [S_SIZE] (corner_layout.h), then values [NV]. */
enum corner_saved {
    Z_MAGIC, Z_VERSION, Z_NV, Z_NS,  /* Z_NS: S_SIZE */
    Z_START_TIME, Z_HAS_STOP, Z_STOP_TIME,
    Z_INITIALIZED,                /* 1: the corner exists (after fmi2ExitInitializationMode) */
    Z_RIDE_HEIGHT, Z_STATIC_LOAD, /* m, N */
    Z_HEADER
};

#endif
