/*
 * corner_layout.h: the data layout of one suspension corner's compiled step.
 *
 * Three blocks of doubles; Python (suspension/kernel.py) writes them, corner_step.c reads them.
 * kernel.py reads the enums below from this file, so the two sides cannot disagree on a slot.
 * Counts and flags are stored as doubles too (exact below 2^53): one element type, so that a
 * block is one numpy array, shared without copying, and one binary file later on.
 *
 *   tables  read-only, shared by every instance of one model: sizes, the travel grid, the
 *           rack's interpolation nodes and the piecewise-cubic coefficients of the scalars
 *           (suspension.tables.Tables.scalar_spline);
 *   laws    per instance, rewritten when a tunable parameter changes: tyre rates and radius,
 *           gravity, spring and damper laws (suspension.forces), with their curves;
 *   state   per instance: time, travel, travel rate and the 33 inputs (suspension.corner.INPUTS,
 *           in that order); corner_advance writes it back only when a step succeeds.
 */
#ifndef SUSPENSION_CORNER_LAYOUT_H
#define SUSPENSION_CORNER_LAYOUT_H

#define CORNER_TABLES_MAGIC 1414676803.0 /* "CBAT" */
#define CORNER_LAWS_MAGIC 1398227779.0   /* "CWAS" */
#define CORNER_LAYOUT_VERSION 1.0

/* tables: header slots; arrays start at the offsets (in doubles from the block's start) */
enum corner_tables {
    T_MAGIC, T_VERSION, T_SIZE,   /* T_SIZE: length of the block in doubles */
    T_NA,                         /* EOM coefficients = length of the load vector x (basis - sdd) */
    T_NE, T_NS, T_ND,             /* elements = springs + dampers */
    T_NSC,                        /* scalars per (travel, rack) point */
    T_NI,                         /* travel intervals */
    T_NU,                         /* rack nodes (1: not steered) */
    T_STEERED,
    T_S0, T_H,                    /* travel grid: first node, spacing (m) */
    T_S_MIN, T_S_MAX, T_U_MIN, T_U_MAX, /* reach of the tables (m) */
    T_Z_WC0,                      /* wheel-centre Z at design, chassis axes (m) */
    T_SPIN_SIGN,                  /* +1 or -1: spin about the bearing axis turned to +Y */
    T_OFF_COEF,                   /* [4][NI][NU][NSC], highest power first */
    T_OFF_RACK,                   /* [NU] rack nodes (m) */
    T_OFF_LAM,                    /* [NU] barycentric weights of the rack nodes */
    T_NR,                         /* reaction rows (suspension.tables.row_names) */
    T_OFF_ROWS_Y,                 /* [NI + 1][NU][NR][NA + 1] reaction rows at the travel nodes */
    T_OFF_ROWS_D,                 /* [NI + 1][NU][NR][NA + 1] their slopes in travel (spline) */
    T_OUTBOARD,                   /* +1 or -1: the spin axis turned outboard, for camber and toe */
    T_NO,                         /* outputs of corner_outputs (Corner.output_names) */
    T_HEADER
};

/* laws: header slots, then NS spring records, ND damper records and the curves they name */
enum corner_laws {
    L_MAGIC, L_SIZE,
    L_K_TYRE, L_C_TYRE,           /* N/m, N.s/m */
    L_RADIUS,                     /* m */
    L_EXTERNAL_TYRE,              /* 1: no built-in vertical tyre, the wheel load is an input */
    L_GRAVITY,                    /* m/s2: the model's, not the tables' (tables may be shared
                                     by corners of different gravity) */
    L_NS, L_ND,
    L_OFF_SPRINGS, L_OFF_DAMPERS,
    L_HEADER
};

/* one spring (suspension.forces.SpringLaw); a curve slot holds the curve's offset or -1 */
enum spring_record {
    SP_FREE_LENGTH, SP_RATE,      /* m, N/m (used when there is no curve) */
    SP_CURVE,                     /* force against deflection = free length - length */
    SP_HAS_BUMP, SP_BUMP_LENGTH, SP_BUMP_RATE,
    SP_HAS_REBOUND, SP_REBOUND_LENGTH, SP_REBOUND_RATE,
    SP_SCALE,                     /* factor on the curve's force (stops excluded): 1 when the
                                     curve is already scaled; the native FMU's table_scale */
    SP_SIZE
};

/* one damper (suspension.forces.DamperLaw): each direction a linear rate or a curve */
enum damper_record {
    DP_BUMP_CURVE, DP_BUMP_RATE,        /* force against compression speed */
    DP_REBOUND_CURVE, DP_REBOUND_RATE,  /* force against extension speed */
    DP_SIZE
};

/* one curve (suspension.forces.Curve, PCHIP): N points, then x[N], then [N-1][4] coefficients */
enum curve_record {
    CV_N, CV_Y0, CV_Y1, CV_SLOPE0, CV_SLOPE1,
    CV_X
};

/* state: the corner's whole mutable state */
enum corner_state {
    S_T, S_S, S_SD,
    S_ROAD_Z, S_ROAD_DZ, S_SPIN, S_SPIN_ACC,
    S_POS_X, S_POS_Y, S_POS_Z, S_ROLL, S_PITCH, S_YAW,
    S_VEL_X, S_VEL_Y, S_VEL_Z, S_ACC_X, S_ACC_Y, S_ACC_Z,
    S_ANGVEL_X, S_ANGVEL_Y, S_ANGVEL_Z, S_ANGACC_X, S_ANGACC_Y, S_ANGACC_Z,
    S_RACK, S_RACK_V, S_RACK_A,
    S_TYRE_FX, S_TYRE_FY,
    S_LOAD_FX, S_LOAD_FY, S_LOAD_FZ, S_LOAD_MX, S_LOAD_MY, S_LOAD_MZ,
    S_SIZE
};

/* work: per instance, not state: what the rack weights give for one travel interval, kept
 * while the rack holds still (a held rack then costs what an unsteered corner does).
 *   W_BLOCK ...             [4][NSC] the scalars' coefficients at (W_U, W_I)
 *   W_BLOCK + 4 NSC ...     [4][NA + 1][NR] the reaction rows' cubic coefficients on
 *                           interval W_ROWS_I at rack W_ROWS_U, highest power first
 * W_VALID = 0 (W_ROWS_VALID = 0) empties a cache. */
enum corner_work {
    W_VALID, W_U, W_I,
    W_ROWS_VALID, W_ROWS_U, W_ROWS_I,
    W_BLOCK
};

/* what corner_advance returns; err[] says where */
enum corner_status {
    CORNER_OK = 0,
    CORNER_BEYOND_TRAVEL = 1, /* err[0] travel (m), err[1] time into the step (s) */
    CORNER_DIVERGED = 2,      /* err[0] the non-finite travel, err[1] time into the step */
    CORNER_BEYOND_RACK = 3,   /* err[0] rack (m), err[1] time into the step */
    CORNER_BAD_LAYOUT = 4,    /* err[0] which check failed */
    CORNER_NO_EQUILIBRIUM = 5 /* err[0] road height, err[1] chassis origin's world Z (m) */
};

#define CORNER_MAX_SCALARS 512
#define CORNER_MAX_RACK_NODES 64
#define CORNER_MAX_TERMS 128

int corner_advance(const double *tables, const double *laws, double *state, double *work,
                   double step, int internal_steps, double *err);
int corner_outputs(const double *tables, const double *laws, const double *state, double *work,
                   double *out, double *err);
int corner_check_layout(const double *tables, const double *laws, double *err);
/* Initialization (Corner.equilibrium, Corner._static_tyre_load, the road's reach): */
int corner_equilibrium(const double *tables, const double *laws, const double *state,
                       double *work, double *travel, double *err);
int corner_static_load(const double *tables, const double *laws, double *work, double *load,
                       double *err);
int corner_wheel_centre(const double *tables, const double *laws, double *work, double travel,
                        double rack, double *xy, double *err);

#endif
