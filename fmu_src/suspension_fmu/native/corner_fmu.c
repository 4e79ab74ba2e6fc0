/*
 * corner_fmu.c: the model side of the Python-free corner FMU (build_fmu.py --runtime native).
 *
 * What suspension_fmu/slave.py does for the Python FMU, in C, over the same compiled step
 * (suspension/native/corner_step.c): the variables' checks, initialization (the static tyre
 * load, the ride height, the static equilibrium), the road's reach, fmi2DoStep, the outputs,
 * the FMU state and its serialization, each refusal with the Python FMU's message. The FMI
 * state table, the argument checks and the FMU-state registry are fmi2_calls.c's, shared with
 * the Python FMU's shim; they call the functions below through `real`.
 *
 * The model is resources/corner_fmu.bin (corner_fmu.h): the variables, the tables, the laws at
 * the design values. Hardpoints and masses are fixed at build time (the kinematic tables
 * depend on them); everything else the Python FMU has is here, tunables included.
 */
#define _GNU_SOURCE
#include "corner_fmu.h"
#include "corner_layout.h"
#include "shim.h"

#include <errno.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#ifndef _WIN32
#include <fcntl.h>
#include <sys/mman.h>
#include <unistd.h>
#endif

#define CORNER_MAGIC 0x434f524eu /* "CORN" */
#define TEXT_MAX 4096

/* ------------------------------------------------------------------------------------------ */
/* The model's data (corner_fmu.h): variables, tables and laws, shared read-only by instances  */

struct CornerData {
    double *blob;
    const char *text;
    size_t text_size;
    int nv, nlaws, steered;
    const double *vars, *tables, *laws0;
    size_t work_size;
    int no;
    double s_min, s_max, u_min, u_max, z_wc0, radius;
    int i_travel, i_equilibrium, i_max_step, i_external;
    int nout, *out_vr, *out_k; /* the outputs: value reference, corner_outputs index */
};
typedef struct CornerData Data;

static const char *text_at(const Data *d, double offset)
{
    size_t k = (size_t)offset;
    return k < d->text_size ? d->text + k : "?";
}

#define VAR(d, i) ((d)->vars + (size_t)(i) * V_SIZE)

static int data_problem(const double *b, size_t n, const double *tables, char *err, size_t errn)
{
    if (n < F_HEADER || b[F_MAGIC] != CORNER_FMU_MAGIC)
        return snprintf(err, errn, "not a corner FMU data file (no magic number)"), -1;
    if (b[F_VERSION] != CORNER_FMU_VERSION)
        return snprintf(err, errn, "format version %g, this binary reads %g", b[F_VERSION],
                        CORNER_FMU_VERSION), -1;
    double size = b[F_SIZE], nv = b[F_NV];
    if (!(size >= F_HEADER && size <= (double)n) || !(nv >= 1 && nv < 1e6) ||
        !(b[F_OFF_VARS] >= F_HEADER && b[F_OFF_VARS] + nv * V_SIZE <= size) ||
        !(tables || (b[F_OFF_TABLES] >= F_HEADER && b[F_OFF_TABLES] < size)) ||
        !(b[F_OFF_LAWS] >= F_HEADER && b[F_OFF_LAWS] + b[F_LAWS_SIZE] <= size))
        return snprintf(err, errn, "its offsets point outside the file"), -1;
    const double *tab = tables ? tables : b + (size_t)b[F_OFF_TABLES];
    if (!tables && !(tab[T_SIZE] >= T_HEADER && b[F_OFF_TABLES] + tab[T_SIZE] <= size))
        return snprintf(err, errn, "the tables block does not fit in the file"), -1;
    double e[4];
    int code = corner_check_layout(tab, b + (size_t)b[F_OFF_LAWS], e);
    if (code)
        return snprintf(err, errn, "the compiled step refuses its tables or laws (check %g)", e[0]), -1;
    return 0;
}

static int role_index(const Data *d, int role)
{
    for (int i = 0; i < d->nv; i++)
        if ((int)VAR(d, i)[V_ROLE] == role) return i;
    return -1;
}

/* Fills `d` from `blob` (`bytes` long: the doubles, then the text). The tables are the blob's,
   or `tables` when it is given: the Python FMU hands its slave's own tables block over (its
   image has F_OFF_TABLES 0). 0, or -1 and why. */
static int data_init(Data *d, double *blob, size_t bytes, const double *tables, char *err,
                     size_t errn)
{
    size_t n = bytes / sizeof(double);
    if (data_problem(blob, n, tables, err, errn)) return -1;
    if ((double)bytes != blob[F_SIZE] * sizeof(double) + blob[F_TEXT_SIZE])
        return snprintf(err, errn, "its size disagrees with its header"), -1;
    d->blob = blob;
    d->text = (const char *)(blob + (size_t)blob[F_SIZE]);
    d->text_size = (size_t)blob[F_TEXT_SIZE];
    d->nv = (int)blob[F_NV];
    d->vars = blob + (size_t)blob[F_OFF_VARS];
    d->tables = tables ? tables : blob + (size_t)blob[F_OFF_TABLES];
    d->laws0 = blob + (size_t)blob[F_OFF_LAWS];
    d->nlaws = (int)blob[F_LAWS_SIZE];
    const double *t = d->tables;
    d->steered = t[T_STEERED] != 0.0;
    d->no = (int)t[T_NO];
    d->work_size = W_BLOCK + 4 * (size_t)t[T_NSC] + 4 * (size_t)t[T_NR] * ((size_t)t[T_NA] + 1);
    d->s_min = t[T_S_MIN];
    d->s_max = t[T_S_MAX];
    d->u_min = t[T_U_MIN];
    d->u_max = t[T_U_MAX];
    d->z_wc0 = t[T_Z_WC0];
    d->radius = d->laws0[L_RADIUS];
    d->i_travel = role_index(d, R_INITIAL_TRAVEL);
    d->i_equilibrium = role_index(d, R_INITIAL_EQUILIBRIUM);
    d->i_max_step = role_index(d, R_MAX_STEP);
    d->i_external = role_index(d, R_TYRE_EXTERNAL);
    if (d->i_travel < 0 || d->i_equilibrium < 0 || d->i_max_step < 0 || d->i_external < 0 ||
        d->text_size == 0 || d->text[d->text_size - 1] != '\0')
        return snprintf(err, errn, "it lacks initial.travel, initial.equilibrium, "
                        "solver.max_step or tyre.external, or its text is cut"), -1;
    d->out_vr = malloc((size_t)d->nv * sizeof(int));
    d->out_k = malloc((size_t)d->nv * sizeof(int));
    if (!d->out_vr || !d->out_k) {
        free(d->out_vr);
        free(d->out_k);
        return snprintf(err, errn, "out of memory"), -1;
    }
    d->nout = 0;
    for (int i = 0; i < d->nv; i++)
        if ((int)VAR(d, i)[V_ROLE] == R_OUTPUT) {
            d->out_vr[d->nout] = i;
            d->out_k[d->nout++] = (int)VAR(d, i)[V_TARGET];
        }
    return 0;
}

CornerData *corner_data_new(double *blob, size_t bytes, const double *tables, char *err,
                            size_t errn)
{
    Data *d = calloc(1, sizeof *d);
    if (!d) return snprintf(err, errn, "out of memory"), NULL;
    if (data_init(d, blob, bytes, tables, err, errn)) {
        free(d);
        return NULL;
    }
    return d;
}

int corner_data_variables(const CornerData *d) { return d->nv; }

void corner_data_free(CornerData *d)
{
    if (!d) return;
    free(d->out_vr);
    free(d->out_k);
    free(d);
}
/* ------------------------------------------------------------------------------------------ */
/* An instance                                                                                  */

/* The whole state of an instance, and what an FMU state holds. */
typedef struct {
    double *values;            /* [nv]: every variable's value, as slave.py's self.values */
    double state[S_SIZE];      /* the corner: t, travel, rate, inputs as carried by the hold */
    double start_time, stop_time;
    int has_stop, initialized;
    double ride_height, static_load;
} Saved;

struct CornerModel {
    unsigned magic;
    const Data *d;
    fmi2CallbackFunctions cb; /* the shim's (fmi2_common.c) */
    char *name;
    Saved now;
    double *laws, *work, *out, *scratch_laws;
    double err[4];
    double max_step;
    int fresh;
};
typedef struct CornerModel Corner;

static Corner *corner_of(fmi2Component c) { return (Corner *)c; }

static void message(const Corner *C, fmi2Status status, const char *fmt, ...)
    PRINTF_LIKE(3, 4);

static void message(const Corner *C, fmi2Status status, const char *fmt, ...)
{
    char text[2 * TEXT_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    C->cb.logger(C->cb.componentEnvironment, C->name, status, default_category(status), text);
}

#define REFUSE(...) return (message(C, fmi2Error, __VA_ARGS__), fmi2Error)

/* Python's repr() of a float (the Python FMU's messages say {x!r}): the shortest digits that
   read back, in fixed notation for exponents -4 .. 15, else d.ddde+XX. */
static const char *py_repr(double v, char *out)
{
    if (isnan(v)) return strcpy(out, "nan");
    if (isinf(v)) return strcpy(out, v > 0 ? "inf" : "-inf");
    char buf[40];
    int p = 1;
    for (; p < 17; p++) {
        snprintf(buf, sizeof buf, "%.*e", p - 1, v);
        if (strtod(buf, NULL) == v) break;
    }
    snprintf(buf, sizeof buf, "%.*e", p - 1, v);
    char *e = strchr(buf, 'e');
    int exponent = atoi(e + 1), k = 0;
    *e = '\0';
    char digits[24];
    int nd = 0;
    const char *q = buf;
    if (*q == '-') out[k++] = *q++;
    for (; *q; q++)
        if (*q != '.') digits[nd++] = *q;
    while (nd > 1 && digits[nd - 1] == '0') nd--;
    if (exponent < -4 || exponent > 15) {
        out[k++] = digits[0];
        if (nd > 1) {
            out[k++] = '.';
            memcpy(out + k, digits + 1, (size_t)nd - 1);
            k += nd - 1;
        }
        snprintf(out + k, 16, "e%c%02d", exponent < 0 ? '-' : '+', abs(exponent));
        return out;
    }
    if (exponent < 0) {
        k += sprintf(out + k, "0.");
        for (int z = 0; z < -exponent - 1; z++) out[k++] = '0';
        memcpy(out + k, digits, (size_t)nd);
        k += nd;
    } else {
        for (int i = 0; i <= exponent; i++) out[k++] = i < nd ? digits[i] : '0';
        out[k++] = '.';
        if (nd > exponent + 1) {
            memcpy(out + k, digits + exponent + 1, (size_t)(nd - exponent - 1));
            k += nd - exponent - 1;
        } else {
            out[k++] = '0';
        }
    }
    out[k] = '\0';
    return out;
}

static const char *var_name(const Data *d, int i) { return text_at(d, VAR(d, i)[V_NAME]); }
static const char *var_unit(const Data *d, int i) { return text_at(d, VAR(d, i)[V_UNIT]); }

/* guards.checked: `value` within the variable's range, else why not ("" if fine). */
static int check_value(const Data *d, int i, double value, const char *fn, int ranged, char *why,
                       size_t n)
{
    const double *v = VAR(d, i);
    char r[40];
    if (!isfinite(value))
        return snprintf(why, n, "%s: %s = %s: must be a finite number", fn, var_name(d, i),
                        py_repr(value, r)), -1;
    if (ranged && !isnan(v[V_MIN]) && value < v[V_MIN])
        return snprintf(why, n, "%s: %s = %.6g %s: below its minimum %.6g %s", fn, var_name(d, i),
                        value, var_unit(d, i), v[V_MIN], var_unit(d, i)), -1;
    if (ranged && !isnan(v[V_MAX]) && value > v[V_MAX])
        return snprintf(why, n, "%s: %s = %.6g %s: above its maximum %.6g %s", fn, var_name(d, i),
                        value, var_unit(d, i), v[V_MAX], var_unit(d, i)), -1;
    return 0;
}

/* The laws block for `values`: the design laws with every tunable (and gravity) applied. */
static void apply_laws(const Data *d, const double *values, double *laws)
{
    memcpy(laws, d->laws0, (size_t)d->nlaws * sizeof(double));
    for (int i = 0; i < d->nv; i++) {
        const double *v = VAR(d, i);
        if ((int)v[V_ROLE] == R_LAW) laws[(size_t)v[V_TARGET]] = values[i];
    }
    laws[L_EXTERNAL_TYRE] = values[d->i_external] >= 0.5 ? 1.0 : 0.0;
}

/* The corner's inputs from the FMU's values (unsteered corners' rack at 0). */
static void inputs_from_values(const Data *d, const double *values, double *state)
{
    for (int k = S_ROAD_Z; k < S_SIZE; k++) state[k] = 0.0;
    for (int i = 0; i < d->nv; i++) {
        const double *v = VAR(d, i);
        if ((int)v[V_ROLE] == R_INPUT) state[(size_t)v[V_TARGET]] = values[i];
    }
}

/* suspension.corner.check_road: a road higher than the wheel reaches at full bump. `tilted_wc`:
   the wheel centre's X and Y at full bump on a tilted chassis (Corner.check_road), else 0. */
static int check_road(Corner *C, const double *laws, const double *st, double deflection,
                      int tilted_wc, char *why, size_t n)
{
    const Data *d = C->d;
    double top;
    if (st[S_ROLL] == 0.0 && st[S_PITCH] == 0.0) {
        top = st[S_POS_Z] + d->z_wc0 + d->s_max;
    } else {
        double xy[2] = {0.0, 0.0}, e[4];
        if (tilted_wc)
            corner_wheel_centre(d->tables, laws, C->work, d->s_max, d->steered ? st[S_RACK] : 0.0,
                                xy, e);
        double cp = cos(st[S_PITCH]);
        double row[3] = {-sin(st[S_PITCH]), cp * sin(st[S_ROLL]), cp * cos(st[S_ROLL])};
        top = st[S_POS_Z] + (row[0] * xy[0] + row[1] * xy[1] + row[2] * (d->z_wc0 + d->s_max));
    }
    double excess = st[S_ROAD_Z] - (top - d->radius + deflection);
    if (excess > 0.0)
        return snprintf(why, n, "road height %.6g m with the chassis origin at world Z %.6g m is "
                        "%.6g m higher than the road the wheel can reach: beyond the reach of the "
                        "mechanism (max travel %.6g m)", st[S_ROAD_Z], st[S_POS_Z], excess,
                        d->s_max), -1;
    return 0;
}

static int check_rack(const Corner *C, double u, char *why, size_t n)
{
    const Data *d = C->d;
    if (d->steered && !(d->u_min <= u && u <= d->u_max))
        return snprintf(why, n, "rack = %+.6g m is beyond the rack range of the tables (%+.6g .. "
                        "%+.6g m, [steering] of %s)", u, d->u_min, d->u_max,
                        text_at(d, d->blob[F_SOURCE_FILE])), -1;
    return 0;
}

/* Corner.set_inputs' checks on a state's inputs. */
static int check_inputs(Corner *C, const double *laws, const double *st, double static_load,
                        char *why, size_t n)
{
    if (check_rack(C, st[S_RACK], why, n)) return -1;
    if (laws[L_EXTERNAL_TYRE] != 0.0) return 0;
    return check_road(C, laws, st, static_load / laws[L_K_TYRE], 1, why, n);
}

/* SuspensionSlave._build: the corner `values` start (laws, state, ride height, static load). */
static int build(Corner *C, const double *values, double start_time, double *laws, double *st,
                 double *ride_height, double *static_load, char *why, size_t n)
{
    const Data *d = C->d;
    double load = 0.0, *e = C->err;
    apply_laws(d, values, laws);
    int code = corner_static_load(d->tables, laws, C->work, &load, e);
    if (code) return snprintf(why, n, "the static tyre load cannot be computed (status %d)", code), -1;
    if (!(load > 0.0))
        return snprintf(why, n, "%s: the static tyre load at design travel is %.6g N: the springs "
                        "lift the wheel off the road (must be > 0)",
                        text_at(d, d->blob[F_SOURCE_FILE]), load), -1;
    *static_load = load;
    *ride_height = -(d->z_wc0 - d->radius + load / laws[L_K_TYRE]);
    inputs_from_values(d, values, st);
    if (check_inputs(C, laws, st, load, why, n)) return -1;
    double travel = values[d->i_travel];
    if (!(d->s_min <= travel && travel <= d->s_max))
        return snprintf(why, n, "travel = %+.6g m is beyond the reach of the mechanism (%+.6g .. "
                        "%+.6g m)", travel, d->s_min, d->s_max), -1;
    st[S_T] = start_time;
    st[S_S] = travel;
    st[S_SD] = 0.0;
    if (values[d->i_equilibrium] >= 0.5) {
        code = corner_equilibrium(d->tables, laws, st, C->work, &travel, e);
        if (code == CORNER_NO_EQUILIBRIUM)
            return snprintf(why, n, "no static equilibrium within travel %+.4g .. %+.4g m for "
                            "road_z = %.6g m, chassis origin at world Z %.6g m", d->s_min,
                            d->s_max, e[0], e[1]), -1;
        if (code)
            return snprintf(why, n, "the static equilibrium cannot be solved (status %d, travel "
                            "%g m)", code, e[0]), -1;
        st[S_S] = travel;
    }
    return 0;
}

static void outputs_into(const Corner *C, const double *out, double *values)
{
    const Data *d = C->d;
    for (int j = 0; j < d->nout; j++) values[d->out_vr[j]] = out[d->out_k[j]];
}

static void reset_values(Corner *C)
{
    const Data *d = C->d;
    for (int i = 0; i < d->nv; i++) C->now.values[i] = VAR(d, i)[V_START];
    memset(C->now.state, 0, sizeof C->now.state);
    C->now.start_time = 0.0;
    C->now.stop_time = 0.0;
    C->now.has_stop = 0;
    C->now.initialized = 0;
    C->now.ride_height = d->blob[F_RIDE_HEIGHT];
    C->now.static_load = 0.0;
    apply_laws(d, C->now.values, C->laws);
    C->max_step = C->now.values[d->i_max_step];
    C->fresh = 0;
}

void corner_model_free(CornerModel *C)
{
    if (!C) return;
    free(C->now.values);
    free(C->laws);
    free(C->scratch_laws);
    free(C->work);
    free(C->out);
    free(C->name);
    C->magic = 0;
    free(C);
}

CornerModel *corner_model_new(const CornerData *d, const char *name,
                              const fmi2CallbackFunctions *cb)
{
    Corner *C = calloc(1, sizeof *C);
    if (!C) return NULL;
    C->magic = CORNER_MAGIC;
    C->d = d;
    C->cb = *cb;
    C->name = strdup(name);
    C->now.values = calloc((size_t)d->nv, sizeof(double));
    C->laws = calloc((size_t)d->nlaws, sizeof(double));
    C->scratch_laws = calloc((size_t)d->nlaws, sizeof(double));
    C->work = calloc(d->work_size, sizeof(double));
    C->out = calloc((size_t)d->no, sizeof(double));
    if (!C->name || !C->now.values || !C->laws || !C->scratch_laws || !C->work || !C->out) {
        corner_model_free(C);
        return NULL;
    }
    reset_values(C);
    return C;
}

/* ------------------------------------------------------------------------------------------ */
/* The FMI calls (reached through fmi2_calls.c, which has checked the state and the arguments) */

static void cf_FreeInstance(fmi2Component c) { corner_model_free(corner_of(c)); }

static fmi2Status cf_SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                                     fmi2Real tolerance, fmi2Real startTime,
                                     fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    Corner *C = corner_of(c);
    char a[40], b[40];
    if (!isfinite(startTime))
        REFUSE("fmi2SetupExperiment: startTime = %s: must be a finite number", py_repr(startTime, a));
    if (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime))
        REFUSE("fmi2SetupExperiment: stopTime = %s: must be finite and not before startTime = %s s",
               py_repr(stopTime, a), py_repr(startTime, b));
    if (toleranceDefined && !(isfinite(tolerance) && tolerance > 0.0))
        REFUSE("fmi2SetupExperiment: tolerance = %s: must be positive and finite",
               py_repr(tolerance, a));
    C->now.start_time = startTime;
    C->now.has_stop = stopTimeDefined != 0;
    C->now.stop_time = stopTimeDefined ? stopTime : 0.0;
    return fmi2OK;
}

static fmi2Status cf_EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }

static fmi2Status cf_ExitInitializationMode(fmi2Component c)
{
    Corner *C = corner_of(c);
    char why[TEXT_MAX];
    double st[S_SIZE], ride, load;
    if (build(C, C->now.values, C->now.start_time, C->scratch_laws, st, &ride, &load, why,
              sizeof why))
        REFUSE("fmi2ExitInitializationMode: initialization failed: %s", why);
    memcpy(C->laws, C->scratch_laws, (size_t)C->d->nlaws * sizeof(double));
    memcpy(C->now.state, st, sizeof st);
    C->now.ride_height = ride;
    C->now.static_load = load;
    C->now.initialized = 1;
    C->max_step = C->now.values[C->d->i_max_step];
    C->fresh = 0;
    return fmi2OK;
}

static fmi2Status cf_Terminate(fmi2Component c) { (void)c; return fmi2OK; }

static fmi2Status cf_Reset(fmi2Component c)
{
    reset_values(corner_of(c));
    return fmi2OK;
}

/* The outputs of the corner as it is (initialized), or of the one the present values would
   start (initialization mode: SuspensionSlave._refresh_initial). */
static fmi2Status refresh(Corner *C)
{
    const Data *d = C->d;
    if (C->now.initialized) {
        int code = corner_outputs(d->tables, C->laws, C->now.state, C->work, C->out, C->err);
        if (code) REFUSE("fmi2GetReal: the outputs cannot be computed (status %d)", code);
    } else {
        char why[TEXT_MAX];
        double st[S_SIZE], ride, load;
        if (build(C, C->now.values, C->now.start_time, C->scratch_laws, st, &ride, &load, why,
                  sizeof why)) {
            message(C, fmi2OK, "fmi2GetReal in initialization mode: the outputs keep their start "
                    "values until the inputs and parameters make a corner: %s", why);
            return fmi2OK;
        }
        int code = corner_outputs(d->tables, C->scratch_laws, st, C->work, C->out, C->err);
        if (code) REFUSE("fmi2GetReal: the outputs cannot be computed (status %d)", code);
    }
    outputs_into(C, C->out, C->now.values);
    C->fresh = 1;
    return fmi2OK;
}

fmi2Status cf_GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                             fmi2Real value[])
{
    Corner *C = corner_of(c);
    const Data *d = C->d;
    if (!C->fresh) {
        int wanted = C->now.initialized;
        for (size_t k = 0; k < nvr && !wanted; k++)
            wanted = (int)VAR(d, vr[k])[V_CAUSALITY] == C_OUTPUT;
        if (wanted && refresh(C) != fmi2OK) {
            for (size_t k = 0; k < nvr; k++) value[k] = 0.0;
            return fmi2Error;
        }
    }
    for (size_t k = 0; k < nvr; k++) value[k] = C->now.values[vr[k]];
    for (size_t k = 0; k < nvr; k++)
        if (!isfinite(value[k])) {
            char r[40];
            message(C, fmi2Error, "fmi2GetReal: %s = %s is not finite: the model left its valid "
                    "range", var_name(d, (int)vr[k]), py_repr(value[k], r));
            for (size_t j = 0; j < nvr; j++) value[j] = 0.0;
            return fmi2Error;
        }
    return fmi2OK;
}

fmi2Status cf_SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                             const fmi2Real value[])
{
    Corner *C = corner_of(c);
    const Data *d = C->d;
    char why[TEXT_MAX];
    int inputs = 0, tunables = 0;
    for (size_t k = 0; k < nvr; k++) { /* every value first: all or nothing */
        int i = (int)vr[k];
        const double *v = VAR(d, i);
        if ((int)v[V_CAUSALITY] == C_OUTPUT)
            REFUSE("fmi2SetReal: %s is an output and cannot be set", var_name(d, i));
        if (check_value(d, i, value[k], "fmi2SetReal", 1, why, sizeof why)) REFUSE("%s", why);
        if ((int)v[V_CAUSALITY] == C_INPUT)
            inputs = 1;
        else if ((int)v[V_VARIABILITY] == VY_FIXED && C->now.initialized)
            REFUSE("fmi2SetReal: %s = %.6g %s refused: a fixed parameter is set before "
                   "initialization (or after fmi2Reset) only", var_name(d, i), value[k],
                   var_unit(d, i));
        else
            tunables = 1;
    }
    /* the new values are checked without a copy of them all (this runs every step): the
       state with the given inputs over the held ones, the external-tyre flag as it would be */
    double st[S_SIZE], external = C->now.values[d->i_external];
    memcpy(st, C->now.state, sizeof st);
    if (!C->now.initialized) inputs_from_values(d, C->now.values, st);
    for (size_t k = 0; k < nvr; k++) {
        const double *v = VAR(d, vr[k]);
        if ((int)v[V_ROLE] == R_INPUT) st[(size_t)v[V_TARGET]] = value[k];
        if ((int)vr[k] == d->i_external) external = value[k];
    }
    int bad = 0;
    if (C->now.initialized) {
        if (inputs) bad = check_inputs(C, C->laws, st, C->now.static_load, why, sizeof why);
    } else if (external < 0.5) { /* the road's reach from the build's data */
        bad = check_road(C, C->laws, st, d->blob[F_STATIC_DEFLECTION], 0, why, sizeof why);
    }
    if (bad) {
        size_t cap = 64 + nvr * 80, k = 0;
        char *names = malloc(cap);
        if (names) {
            names[0] = '\0';
            for (size_t j = 0; j < nvr && k < cap; j++)
                k += (size_t)snprintf(names + k, cap - k, "%s%s = %.6g", j ? ", " : "",
                                      var_name(d, (int)vr[j]), value[j]);
        }
        message(C, fmi2Error, "fmi2SetReal(%s): %s", names ? names : "...", why);
        free(names);
        return fmi2Error;
    }
    for (size_t k = 0; k < nvr; k++) C->now.values[vr[k]] = value[k];
    if (C->now.initialized) {
        memcpy(C->now.state, st, sizeof st);
        if (tunables) apply_laws(d, C->now.values, C->laws);
    }
    C->fresh = 0;
    return fmi2OK;
}

fmi2Status cf_DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{
    (void)noSetPrior;
    Corner *C = corner_of(c);
    const Data *d = C->d;
    char a[40], b[40];
    if (!C->now.initialized) REFUSE("fmi2DoStep: cannot step: the FMU is not initialized");
    if (!(isfinite(t) && isfinite(h)))
        REFUSE("fmi2DoStep at t = %s s by %s s: time and step must be finite numbers",
               py_repr(t, a), py_repr(h, b));
    double now = C->now.state[S_T];
    if (fabs(t - now) > 1e-9 * fmax(1.0, fabs(now)))
        REFUSE("fmi2DoStep at t = %s s, but the FMU is at t = %s s (restore a state to step from "
               "another time)", py_repr(t, a), py_repr(now, b));
    if (!(h > 0.0)) REFUSE("fmi2DoStep: communication step %s s: must be positive and finite", py_repr(h, a));
    double end = now + h;
    if (C->now.has_stop && end > C->now.stop_time * (1 + 1e-12) + 1e-12)
        REFUSE("fmi2DoStep: a step to t = %s s goes past the stop time %s s given to "
               "fmi2SetupExperiment", py_repr(end, a), py_repr(C->now.stop_time, b));
    /* Corner.advance(end) */
    double step = end - now, max_advance = d->blob[F_MAX_ADVANCE];
    double max_steps = d->blob[F_MAX_INTERNAL_STEPS];
/* the Python FMU's "fmi2DoStep: step from ... refused: <the corner's message>" */
#define REFUSE_STEP(fmt, ...)                                                                  \
    REFUSE("fmi2DoStep: step from t = %.6g s by %.6g s refused: " fmt, t, h, __VA_ARGS__)
    if (!(step > 0.0 && isfinite(step)))
        REFUSE_STEP("communication step %s s: must be positive and finite", py_repr(step, a));
    if (step > max_advance)
        REFUSE_STEP("communication step %.6g s: longer than the limit %g s", step, max_advance);
    double n = fmax(1.0, ceil(step / C->max_step - 1e-9));
    if (n > max_steps)
        REFUSE_STEP("communication step %.6g s needs %.0f internal steps of at most %.6g s "
               "(solver.max_step), more than the bound %.0f: take a shorter communication step "
               "(at most %.6g s) or a larger solver.max_step", step, n, C->max_step,
               max_steps, max_steps * C->max_step);
    double *e = C->err;
    int code = corner_advance(d->tables, C->laws, C->now.state, C->work, step, (int)n, e);
    switch (code) {
    case CORNER_OK:
        break;
    case CORNER_BEYOND_RACK:
        REFUSE_STEP("rack %+.6g m is beyond the rack range of the tables (%+.6g .. %+.6g m) at t = "
               "%.6g s", e[0], d->u_min, d->u_max, now + e[1]);
    case CORNER_BEYOND_TRAVEL:
        REFUSE_STEP("travel %+.6g m is beyond the reach of the mechanism (%+.6g .. %+.6g m) at t = "
               "%.6g s", e[0], d->s_min, d->s_max, now + e[1]);
    case CORNER_DIVERGED:
        REFUSE_STEP("the integration diverged (travel %s m at t = %.6g s): take a smaller "
               "solver.max_step or smaller input rates", py_repr(e[0], a), now + e[1]);
    default:
        REFUSE_STEP("the corner's compiled step failed with status %d", code);
    }
#undef REFUSE_STEP
    C->now.state[S_T] = end;
    C->fresh = 0;
    return fmi2OK;
}

/* -- FMU states ---------------------------------------------------------------------------- */

static Saved *new_saved(const Data *d)
{
    Saved *z = calloc(1, sizeof *z);
    if (z && !(z->values = calloc((size_t)d->nv, sizeof(double)))) {
        free(z);
        z = NULL;
    }
    return z;
}

static void copy_saved(const Data *d, Saved *to, const Saved *from)
{
    double *values = to->values;
    *to = *from;
    to->values = values;
    memcpy(values, from->values, (size_t)d->nv * sizeof(double));
}

static fmi2Status cf_GetFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    Corner *C = corner_of(c);
    Saved *z = new_saved(C->d);
    if (!z) REFUSE("fmi2GetFMUstate: out of memory");
    copy_saved(C->d, z, &C->now);
    *state = z;
    return fmi2OK;
}

static fmi2Status cf_SetFMUstate(fmi2Component c, fmi2FMUstate state)
{
    Corner *C = corner_of(c);
    copy_saved(C->d, &C->now, (const Saved *)state);
    apply_laws(C->d, C->now.values, C->laws);
    C->max_step = C->now.values[C->d->i_max_step];
    C->fresh = 0;
    return fmi2OK;
}

static fmi2Status cf_FreeFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    (void)c;
    Saved *z = state ? (Saved *)*state : NULL;
    if (z) {
        free(z->values);
        free(z);
        *state = NULL;
    }
    return fmi2OK;
}

static size_t saved_size(const Data *d) { return (Z_HEADER + S_SIZE + (size_t)d->nv) * sizeof(double); }

/* `z` as the doubles of corner_saved, into `bytes` (saved_size, any alignment). */
static void saved_write(const Data *d, const Saved *z, void *bytes)
{
    double head[Z_HEADER] = {0.0};
    head[Z_MAGIC] = CORNER_STATE_MAGIC;
    head[Z_VERSION] = CORNER_STATE_VERSION;
    head[Z_NV] = d->nv;
    head[Z_NS] = S_SIZE;
    head[Z_START_TIME] = z->start_time;
    head[Z_HAS_STOP] = z->has_stop;
    head[Z_STOP_TIME] = z->stop_time;
    head[Z_INITIALIZED] = z->initialized;
    head[Z_RIDE_HEIGHT] = z->ride_height;
    head[Z_STATIC_LOAD] = z->static_load;
    char *out = bytes;
    memcpy(out, head, sizeof head);
    memcpy(out + sizeof head, z->state, sizeof z->state);
    memcpy(out + sizeof head + sizeof z->state, z->values, (size_t)d->nv * sizeof(double));
}

/* The inverse of saved_write (`buf` aligned, checked by saved_problem or trusted). */
static void saved_read(const Data *d, Saved *z, const double *buf)
{
    const double *head = buf, *st = buf + Z_HEADER, *values = st + S_SIZE;
    memcpy(z->state, st, sizeof z->state);
    memcpy(z->values, values, (size_t)d->nv * sizeof(double));
    z->start_time = head[Z_START_TIME];
    z->has_stop = head[Z_HAS_STOP] != 0.0;
    z->stop_time = head[Z_STOP_TIME];
    z->initialized = head[Z_INITIALIZED] != 0.0;
    z->ride_height = head[Z_RIDE_HEIGHT];
    z->static_load = head[Z_STATIC_LOAD];
}

static fmi2Status cf_SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size)
{
    (void)state;
    *size = saved_size(corner_of(c)->d);
    return fmi2OK;
}

static fmi2Status cf_SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[],
                                       size_t size)
{
    Corner *C = corner_of(c);
    const Data *d = C->d;
    const Saved *z = (const Saved *)state;
    if (size < saved_size(d)) REFUSE("fmi2SerializeFMUstate: size %zu is too small", size);
    saved_write(d, z, bytes);
    return fmi2OK;
}

/* slave.state_problem for the native state: what is wrong with it, naming the field. */
static int saved_problem(const Data *d, const double *head, const double *st, const double *values,
                         char *why, size_t n)
{
    static const char fn[] = "fmi2DeSerializeFMUstate";
    if (head[Z_MAGIC] != CORNER_STATE_MAGIC || head[Z_VERSION] != CORNER_STATE_VERSION)
        return snprintf(why, n, "%s: not a state of the native corner FMU, format %g (a Python "
                        "FMU's state does not load here, nor this one there)", fn,
                        CORNER_STATE_VERSION), -1;
    if (head[Z_NV] != d->nv || head[Z_NS] != S_SIZE)
        return snprintf(why, n, "%s: the state holds %g values and %g corner slots, this FMU has "
                        "%d and %d", fn, head[Z_NV], head[Z_NS], d->nv, S_SIZE), -1;
    static const char *fields[Z_HEADER] = {"magic", "version", "nv", "ns", "start_time",
                                           "has_stop", "stop_time", "initialized",
                                           "ride_height", "static_load"};
    for (int k = Z_START_TIME; k < Z_HEADER; k++)
        if (!isfinite(head[k]))
            return snprintf(why, n, "%s: %s = %g: must be a finite number", fn, fields[k], head[k]), -1;
    for (int k = 0; k < S_SIZE; k++)
        if (!isfinite(st[k]))
            return snprintf(why, n, "%s: corner[%d] = %g: must be a finite number", fn, k, st[k]), -1;
    char where[32];
    for (int i = 0; i < d->nv; i++) {
        snprintf(where, sizeof where, "values[%d]", i);
        char inner[TEXT_MAX - 64];
        if (check_value(d, i, values[i], where, (int)VAR(d, i)[V_CAUSALITY] != C_OUTPUT, inner,
                        sizeof inner))
            return snprintf(why, n, "%s: %s", fn, inner), -1;
    }
    if (head[Z_INITIALIZED] != 0.0 && !(d->s_min <= st[S_S] && st[S_S] <= d->s_max))
        return snprintf(why, n, "%s: travel %+.6g m is beyond the reach of the mechanism (%+.6g .. "
                        "%+.6g m)", fn, st[S_S], d->s_min, d->s_max), -1;
    return 0;
}

static fmi2Status cf_DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                         fmi2FMUstate *state)
{
    Corner *C = corner_of(c);
    const Data *d = C->d;
    char why[TEXT_MAX];
    if (size != saved_size(d))
        REFUSE("fmi2DeSerializeFMUstate: %zu bytes after the header, a state of this FMU has %zu "
               "(a Python FMU's state does not load here, nor this one there)", size, saved_size(d));
    double *buf = malloc(size);
    if (!buf) REFUSE("fmi2DeSerializeFMUstate: out of memory");
    memcpy(buf, bytes, size); /* aligned */
    const double *head = buf, *st = buf + Z_HEADER, *values = st + S_SIZE;
    if (saved_problem(d, head, st, values, why, sizeof why)) {
        free(buf);
        REFUSE("%s", why);
    }
    Saved *z = new_saved(d);
    if (!z) {
        free(buf);
        REFUSE("fmi2DeSerializeFMUstate: out of memory");
    }
    saved_read(d, z, buf);
    free(buf);
    *state = z;
    return fmi2OK;
}

/* -- status ---------------------------------------------------------------------------------- */

static fmi2Status cf_GetStatus(fmi2Component c, const fmi2StatusKind kind, fmi2Status *value)
{
    Corner *C = corner_of(c);
    (void)value;
    message(C, fmi2Discard, "fmi2GetStatus: status kind %d is not provided (every fmi2DoStep "
            "completes before it returns)", (int)kind);
    return fmi2Discard;
}

fmi2Status cf_GetRealStatus(fmi2Component c, const fmi2StatusKind kind, fmi2Real *value)
{
    Corner *C = corner_of(c);
    if (kind == fmi2LastSuccessfulTime) {
        *value = C->now.initialized ? C->now.state[S_T] : C->now.start_time;
        return fmi2OK;
    }
    message(C, fmi2Discard, "fmi2GetRealStatus: status kind %d is not provided", (int)kind);
    return fmi2Discard;
}

#define NO_STATUS(fn, T)                                                                       \
    static fmi2Status cf_##fn(fmi2Component c, const fmi2StatusKind kind, T *value)            \
    {                                                                                          \
        (void)value;                                                                           \
        message(corner_of(c), fmi2Discard, "fmi2" #fn ": status kind %d is not provided",      \
                (int)kind);                                                                    \
        return fmi2Discard;                                                                    \
    }

NO_STATUS(GetIntegerStatus, fmi2Integer)
NO_STATUS(GetBooleanStatus, fmi2Boolean)
NO_STATUS(GetStringStatus, fmi2String)

/* ------------------------------------------------------------------------------------------ */

/* ------------------------------------------------------------------------------------------ */
/* The Python FMU's hot path (python_hot.c): the instance's state in and out of the slave's     */
/* exchange block, laid out as a serialized state (corner_saved).                               */

void corner_model_load(CornerModel *C, const double *exchange)
{
    saved_read(C->d, &C->now, exchange);
    apply_laws(C->d, C->now.values, C->laws);
    C->max_step = C->now.values[C->d->i_max_step];
    C->fresh = 0;
}

void corner_model_store(const CornerModel *C, double *exchange) { saved_write(C->d, &C->now, exchange); }

int corner_model_all_inputs(const CornerModel *C, const fmi2ValueReference vr[], size_t nvr)
{
    for (size_t k = 0; k < nvr; k++)
        if ((int)VAR(C->d, vr[k])[V_CAUSALITY] != C_INPUT) return 0;
    return 1;
}

/* The native FMU's model side (corner_native.c installs it as `real`). */
void corner_real_api(RealApi *r)
{
    r->FreeInstance = cf_FreeInstance;
    r->SetupExperiment = cf_SetupExperiment;
    r->EnterInitializationMode = cf_EnterInitializationMode;
    r->ExitInitializationMode = cf_ExitInitializationMode;
    r->Terminate = cf_Terminate;
    r->Reset = cf_Reset;
    r->GetReal = cf_GetReal;
    r->SetReal = cf_SetReal;
    r->GetFMUstate = cf_GetFMUstate;
    r->SetFMUstate = cf_SetFMUstate;
    r->FreeFMUstate = cf_FreeFMUstate;
    r->SerializedFMUstateSize = cf_SerializedFMUstateSize;
    r->SerializeFMUstate = cf_SerializeFMUstate;
    r->DeSerializeFMUstate = cf_DeSerializeFMUstate;
    r->DoStep = cf_DoStep;
    r->GetStatus = cf_GetStatus;
    r->GetRealStatus = cf_GetRealStatus;
    r->GetIntegerStatus = cf_GetIntegerStatus;
    r->GetBooleanStatus = cf_GetBooleanStatus;
    r->GetStringStatus = cf_GetStringStatus;
    r->StateRefused = NULL;
}

