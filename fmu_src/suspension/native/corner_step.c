/*
 * corner_step.c: one communication step of a suspension corner, compiled.
 *
 * The same integration as suspension/corner.py (Corner.advance and what it calls): the
 * 1-degree-of-freedom equation s'' = sum_k a_k(s, u) x_k, Butcher's 7-stage 6th-order
 * Runge-Kutta with a fixed number of internal steps, each split where the regime switches
 * (tyre lift-off or landing, a stop touching, a damper changing direction) by bisection, then
 * the inputs carried on by their hold. Python stays the reference: tests/test_kernel.py runs
 * both on every model and motion. The data layout is corner_layout.h. No allocation, no global
 * state, no Python: an instance on one thread never waits for one on another.
 */
#include "corner_layout.h"

#include <math.h>
#include <stdint.h>
#include <string.h>

#ifndef CORNER_API
#define CORNER_API __attribute__((visibility("default")))
#endif

#define EVENT_BISECTIONS 12
#define DAMPER_REST 1e-6
#define BASE_TERMS 28  /* x without the rack terms, springs and dampers */
#define RACK_TERMS 7

typedef struct {
    const double *tab, *laws, *coef, *rack, *lam;
    const double *rows_y, *rows_d;
    double *work;
    int na, ne, ns, nd, nsc, ni, nu, steered, external, nr, nb, no;
    double outboard;
    double s0, h, s_min, s_max, u_min, u_max, z_wc0, g, spin_sign, k_t, c_t, radius;
    int iL, iLs, iLu, iwc;
    uint64_t damper_bits;
} Model;

/* The inputs as they continue over one step (suspension.corner.Hold). */
typedef struct {
    double zr, dzr, p, pd, u, ud, ua;
    double R0[3][3], n0[3], w0[3], al[3], v0[3], a0[3], p0[3], vw[3], aw[3], f0[3];
    double fx, fy, Fe0[3], Me0[3];
    int external, rotating;
    int at_rest; /* a relative equilibrium: no tyre damping (Hold.at_rest) */
} Hold;

typedef struct {
    double acc;
    uint64_t regime;
} Point;

typedef struct {
    int code;
    double value, tau;
} Fault;

/* Everything one evaluation of the right-hand side finds (Corner._terms with details). */
typedef struct {
    double sc[CORNER_MAX_SCALARS];
    double x[CORNER_MAX_TERMS + 1]; /* the full basis: x[0] = s'', then the load vector */
    double acc, u, ud, w[3], wc[3], v_rel[3], zr, penetration, fz;
    uint64_t regime;
} Terms;

/* -- rotations (suspension.frames) ------------------------------------------------------- */

static void euler_to_matrix(double roll, double pitch, double yaw, double R[3][3]) {
    double cr = cos(roll), sr = sin(roll), cp = cos(pitch), sp = sin(pitch), cy = cos(yaw),
           sy = sin(yaw);
    R[0][0] = cy * cp; R[0][1] = cy * sp * sr - sy * cr; R[0][2] = cy * sp * cr + sy * sr;
    R[1][0] = sy * cp; R[1][1] = sy * sp * sr + cy * cr; R[1][2] = sy * sp * cr - cy * sr;
    R[2][0] = -sp;     R[2][1] = cp * sr;                R[2][2] = cp * cr;
}

static void matrix_to_euler(double R[3][3], double *roll, double *pitch, double *yaw) {
    double sp = -R[2][0];
    *pitch = asin(sp < -1.0 ? -1.0 : (sp > 1.0 ? 1.0 : sp));
    *roll = atan2(R[2][1], R[2][2]);
    *yaw = atan2(R[1][0], R[0][0]);
}

static void rotation(double x, double y, double z, double R[3][3]) {
    double angle = sqrt(x * x + y * y + z * z);
    if (angle < 1e-300) {
        memset(R, 0, 9 * sizeof(double));
        R[0][0] = R[1][1] = R[2][2] = 1.0;
        return;
    }
    double kx = x / angle, ky = y / angle, kz = z / angle, s = sin(angle), c = cos(angle);
    double v = 1.0 - c;
    R[0][0] = c + kx * kx * v;      R[0][1] = kx * ky * v - kz * s; R[0][2] = kx * kz * v + ky * s;
    R[1][0] = ky * kx * v + kz * s; R[1][1] = c + ky * ky * v;      R[1][2] = ky * kz * v - kx * s;
    R[2][0] = kz * kx * v - ky * s; R[2][1] = kz * ky * v + kx * s; R[2][2] = c + kz * kz * v;
}

static void apply(double R[3][3], const double v[3], double out[3]) {
    double r[3];
    for (int i = 0; i < 3; i++) r[i] = R[i][0] * v[0] + R[i][1] * v[1] + R[i][2] * v[2];
    memcpy(out, r, sizeof r);
}

static void apply_transpose(double R[3][3], const double v[3], double out[3]) {
    double r[3];
    for (int i = 0; i < 3; i++) r[i] = R[0][i] * v[0] + R[1][i] * v[1] + R[2][i] * v[2];
    memcpy(out, r, sizeof r);
}

static void multiply(double A[3][3], double B[3][3], double out[3][3]) {
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            out[i][j] = A[i][0] * B[0][j] + A[i][1] * B[1][j] + A[i][2] * B[2][j];
}

static void cross(const double a[3], const double b[3], double out[3]) {
    double r[3] = {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
    memcpy(out, r, sizeof r);
}

static double dot(const double a[3], const double b[3]) {
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/* -- the layout --------------------------------------------------------------------------- */

static int load_model(const double *tab, const double *laws, double *work, Model *m, double *err) {
    if (tab[T_MAGIC] != CORNER_TABLES_MAGIC || tab[T_VERSION] != CORNER_LAYOUT_VERSION) {
        err[0] = 1.0;
        return CORNER_BAD_LAYOUT;
    }
    if (laws[L_MAGIC] != CORNER_LAWS_MAGIC) {
        err[0] = 2.0;
        return CORNER_BAD_LAYOUT;
    }
    m->tab = tab;
    m->laws = laws;
    m->work = work;
    m->na = (int)tab[T_NA];
    m->ne = (int)tab[T_NE];
    m->ns = (int)tab[T_NS];
    m->nd = (int)tab[T_ND];
    m->nsc = (int)tab[T_NSC];
    m->ni = (int)tab[T_NI];
    m->nu = (int)tab[T_NU];
    m->steered = tab[T_STEERED] != 0.0;
    m->s0 = tab[T_S0];
    m->h = tab[T_H];
    m->s_min = tab[T_S_MIN];
    m->s_max = tab[T_S_MAX];
    m->u_min = tab[T_U_MIN];
    m->u_max = tab[T_U_MAX];
    m->z_wc0 = tab[T_Z_WC0];
    m->spin_sign = tab[T_SPIN_SIGN];
    m->coef = tab + (int64_t)tab[T_OFF_COEF];
    m->rack = tab + (int64_t)tab[T_OFF_RACK];
    m->lam = tab + (int64_t)tab[T_OFF_LAM];
    m->nr = (int)tab[T_NR];
    m->nb = m->na + 1;
    m->no = (int)tab[T_NO];
    m->rows_y = tab + (int64_t)tab[T_OFF_ROWS_Y];
    m->rows_d = tab + (int64_t)tab[T_OFF_ROWS_D];
    m->outboard = tab[T_OUTBOARD];
    m->g = laws[L_GRAVITY];
    m->k_t = laws[L_K_TYRE];
    m->c_t = laws[L_C_TYRE];
    m->radius = laws[L_RADIUS];
    m->external = laws[L_EXTERNAL_TYRE] != 0.0;
    m->iL = m->na;
    m->iLs = m->na + m->ne;
    m->iLu = m->na + 2 * m->ne;
    m->iwc = m->na + 3 * m->ne;
    int terms = BASE_TERMS + (m->steered ? RACK_TERMS : 0) + m->ns + m->nd;
    if (m->na != terms || m->ne != m->ns + m->nd || (int)laws[L_NS] != m->ns
        || (int)laws[L_ND] != m->nd || m->nsc > CORNER_MAX_SCALARS || m->nsc < m->iwc + 24
        || m->nu < 1 || m->nu > CORNER_MAX_RACK_NODES || m->na > CORNER_MAX_TERMS || m->ni < 1
        || 1 + 2 * m->ns + m->nd > 63 || !(m->h > 0.0) || m->nr < 1
        || m->no != m->nr + 10 + 3 * m->ne + 24) {
        err[0] = 3.0;
        return CORNER_BAD_LAYOUT;
    }
    uint64_t first = (uint64_t)2 << (2 * m->ns);
    m->damper_bits = 0;
    for (int j = 0; j < m->nd; j++) m->damper_bits |= first << j;
    return CORNER_OK;
}

/* Barycentric weights of the rack nodes at u (suspension.tables.RackWeights). */
static void rack_weights(const Model *m, double u, double *w) {
    int nu = m->nu, node = -1;
    if (nu == 1) {
        w[0] = 1.0;
        return;
    }
    for (int k = 0; k < nu; k++)
        if (m->rack[k] == u) node = k;
    if (node >= 0) { /* on a node: the formula would divide by zero */
        for (int k = 0; k < nu; k++) w[k] = k == node ? 1.0 : 0.0;
        return;
    }
    double sum = 0.0;
    for (int k = 0; k < nu; k++) {
        w[k] = m->lam[k] / (u - m->rack[k]);
        sum += w[k];
    }
    for (int k = 0; k < nu; k++) w[k] /= sum;
}

/* The coefficients of travel interval i contracted with the rack weights at u: [4][NSC],
 * from the work block when it holds (u, i) (Spline.block). */
static const double *rack_block(const Model *m, double u, int i) {
    double *work = m->work, *b = work + W_BLOCK;
    if (work[W_VALID] != 0.0 && work[W_U] == u && work[W_I] == (double)i) return b;
    int nsc = m->nsc, nu = m->nu;
    size_t power = (size_t)m->ni * nu * nsc;
    const double *c = m->coef + (size_t)i * nu * nsc;
    double w[CORNER_MAX_RACK_NODES];
    rack_weights(m, u, w);
    for (int p = 0; p < 4; p++) {
        double *row = b + (size_t)p * nsc;
        const double *cp = c + p * power;
        for (int j = 0; j < nsc; j++) row[j] = 0.0;
        for (int k = 0; k < nu; k++) {
            double wk = w[k];
            const double *ck = cp + (size_t)k * nsc;
            for (int j = 0; j < nsc; j++) row[j] += wk * ck[j];
        }
    }
    work[W_VALID] = 1.0;
    work[W_U] = u;
    work[W_I] = (double)i;
    return b;
}

#if defined(__GNUC__) /* gcc, clang, mingw: vector extensions */
typedef double quad __attribute__((vector_size(32)));
#define QUAD 4 /* doubles a quad holds: SSE2 takes it as two pairs, AVX as one register */
#else
#define QUAD 0 /* no vector types: one value at a time */
#endif
#if defined(__GNUC__) && defined(__x86_64__) && defined(__linux__) && !defined(__clang__) && \
    !defined(CORNER_NO_ISA_CLONES) /* -DCORNER_NO_ISA_CLONES: the baseline only (a test's) */
#define ISA_CLONES __attribute__((target_clones("avx2", "default"))) /* chosen at load (ifunc) */
#else
#define ISA_CLONES
#endif

/* t^3 c0 + t^2 c1 + t c2 + c3 element by element, four at a time in a quad (two SSE2 pairs, or
 * one AVX2 register in that clone): the same bits as one at a time. */
ISA_CLONES
static void cubic(int n, double t, const double *c0, const double *c1, const double *c2,
                  const double *c3, double *out) {
    double t3 = t * t * t, t2 = t * t;
    int j = 0;
#if QUAD
    quad q3 = {t3, t3, t3, t3}, q2 = {t2, t2, t2, t2}, q1 = {t, t, t, t};
    for (; j + QUAD <= n; j += QUAD) {
        quad a, b, c, d, y;
        memcpy(&a, c0 + j, sizeof a);
        memcpy(&b, c1 + j, sizeof b);
        memcpy(&c, c2 + j, sizeof c);
        memcpy(&d, c3 + j, sizeof d);
        y = q3 * a + q2 * b + q1 * c + d;
        memcpy(out + j, &y, sizeof y);
    }
#endif
    for (; j < n; j++) out[j] = t3 * c0[j] + t2 * c1[j] + t * c2[j] + c3[j];
}

/* Scalars at (s, u): suspension.tables.Tables.scalars. */
static void scalars(const Model *m, double s, double u, double *out) {
    int i = (int)((s - m->s0) / m->h);
    i = i < 0 ? 0 : (i > m->ni - 1 ? m->ni - 1 : i);
    double t = s - (m->s0 + i * m->h);
    int nsc = m->nsc;
    if (m->nu == 1) {
        size_t power = (size_t)m->ni * nsc;
        const double *c = m->coef + (size_t)i * nsc;
        cubic(nsc, t, c, c + power, c + 2 * power, c + 3 * power, out);
        return;
    }
    const double *b = rack_block(m, u, i);
    cubic(nsc, t, b, b + nsc, b + 2 * nsc, b + 3 * nsc, out);
}

/* -- force laws (suspension.forces) --------------------------------------------------------- */

static double curve(const double *cv, double v) {
    int n = (int)cv[CV_N];
    const double *x = cv + CV_X, *coef = cv + CV_X + n;
    if (v <= x[0]) return cv[CV_Y0] + cv[CV_SLOPE0] * (v - x[0]);
    if (v >= x[n - 1]) return cv[CV_Y1] + cv[CV_SLOPE1] * (v - x[n - 1]);
    int lo = 0, hi = n - 1; /* x[lo] <= v < x[hi] */
    while (hi - lo > 1) {
        int mid = (lo + hi) / 2;
        if (x[mid] <= v) lo = mid; else hi = mid;
    }
    const double *a = coef + 4 * lo;
    double t = v - x[lo];
    return ((a[0] * t + a[1]) * t + a[2]) * t + a[3];
}

static double spring_force(const Model *m, int j, double length, int *bump, int *rebound) {
    const double *sp = m->laws + (int64_t)m->laws[L_OFF_SPRINGS] + j * SP_SIZE;
    double deflection = sp[SP_FREE_LENGTH] - length;
    double force = sp[SP_CURVE] < 0.0
                       ? sp[SP_RATE] * deflection
                       : sp[SP_SCALE] * curve(m->laws + (int64_t)sp[SP_CURVE], deflection);
    *bump = sp[SP_HAS_BUMP] != 0.0 && length < sp[SP_BUMP_LENGTH];
    *rebound = sp[SP_HAS_REBOUND] != 0.0 && length > sp[SP_REBOUND_LENGTH];
    if (*bump) force += sp[SP_BUMP_RATE] * (sp[SP_BUMP_LENGTH] - length);
    if (*rebound) force -= sp[SP_REBOUND_RATE] * (length - sp[SP_REBOUND_LENGTH]);
    return force;
}

static double damper_force(const Model *m, int j, double rate) {
    const double *dp = m->laws + (int64_t)m->laws[L_OFF_DAMPERS] + j * DP_SIZE;
    if (rate >= 0.0) { /* extending: rebound */
        double f = dp[DP_REBOUND_CURVE] < 0.0 ? dp[DP_REBOUND_RATE] * rate
                                              : curve(m->laws + (int64_t)dp[DP_REBOUND_CURVE], rate);
        return -f;
    }
    return dp[DP_BUMP_CURVE] < 0.0 ? dp[DP_BUMP_RATE] * -rate
                                   : curve(m->laws + (int64_t)dp[DP_BUMP_CURVE], -rate);
}

/* -- the hold of the inputs ----------------------------------------------------------------- */

static void hold_init(const Model *m, const double *st, Hold *H) {
    const double *in = st;
    H->zr = in[S_ROAD_Z];
    H->dzr = in[S_ROAD_DZ];
    H->p = m->spin_sign * in[S_SPIN];
    H->pd = m->spin_sign * in[S_SPIN_ACC];
    if (m->steered) {
        H->u = in[S_RACK]; H->ud = in[S_RACK_V]; H->ua = in[S_RACK_A];
    } else {
        H->u = H->ud = H->ua = 0.0;
    }
    euler_to_matrix(in[S_ROLL], in[S_PITCH], in[S_YAW], H->R0);
    for (int c = 0; c < 3; c++) {
        H->n0[c] = H->R0[2][c];
        H->w0[c] = in[S_ANGVEL_X + c];
        H->al[c] = in[S_ANGACC_X + c];
        H->v0[c] = in[S_VEL_X + c];
        H->a0[c] = in[S_ACC_X + c];
        H->p0[c] = in[S_POS_X + c];
    }
    apply(H->R0, H->v0, H->vw);
    apply(H->R0, H->a0, H->aw);
    H->fx = in[S_TYRE_FX];
    H->fy = in[S_TYRE_FY];
    double Fw[3] = {in[S_LOAD_FX], in[S_LOAD_FY], in[S_LOAD_FZ]};
    double Mw[3] = {in[S_LOAD_MX], in[S_LOAD_MY], in[S_LOAD_MZ]};
    apply_transpose(H->R0, Fw, H->Fe0);
    apply_transpose(H->R0, Mw, H->Me0);
    H->external = Fw[0] != 0.0 || Fw[1] != 0.0 || Fw[2] != 0.0 || Mw[0] != 0.0 || Mw[1] != 0.0
                  || Mw[2] != 0.0;
    H->rotating = H->w0[0] != 0.0 || H->w0[1] != 0.0 || H->w0[2] != 0.0 || H->al[0] != 0.0
                  || H->al[1] != 0.0 || H->al[2] != 0.0;
    for (int c = 0; c < 3; c++) H->f0[c] = H->a0[c] + m->g * H->n0[c];
    H->at_rest = 0;
}

/* Rotation of the chassis over tau and its angular velocity then (Hold.delta). */
static void hold_delta(const Hold *H, double tau, double dR[3][3], double w[3]) {
    if (!H->rotating) {
        memset(dR, 0, 9 * sizeof(double));
        dR[0][0] = dR[1][1] = dR[2][2] = 1.0;
        memcpy(w, H->w0, 3 * sizeof(double));
        return;
    }
    double h = 0.5 * tau * tau, c = tau * tau * tau / 12.0, wa[3];
    cross(H->w0, H->al, wa);
    rotation(H->w0[0] * tau + H->al[0] * h + wa[0] * c, H->w0[1] * tau + H->al[1] * h + wa[1] * c,
             H->w0[2] * tau + H->al[2] * h + wa[2] * c, dR);
    for (int k = 0; k < 3; k++) w[k] = H->w0[k] + H->al[k] * tau;
}

/* -- the right-hand side (Corner._terms) ------------------------------------------------------ */

static int terms(const Model *m, double s, double sd, double tau, const Hold *H, Terms *T,
                 Fault *fault) {
    if (!(m->s_min <= s && s <= m->s_max)) {
        fault->code = isfinite(s) ? CORNER_BEYOND_TRAVEL : CORNER_DIVERGED;
        fault->value = s;
        fault->tau = tau;
        return fault->code;
    }
    double u = H->u + (H->ud + 0.5 * H->ua * tau) * tau;
    double ud = H->ud + H->ua * tau;
    if (m->steered && !(m->u_min <= u && u <= m->u_max)) {
        fault->code = CORNER_BEYOND_RACK;
        fault->value = u;
        fault->tau = tau;
        return fault->code;
    }
    double *sc = T->sc, *w = T->w;
    scalars(m, s, u, sc);
    double dR[3][3], n[3], f[3], Fe[3], Me[3];
    if (H->rotating) {
        hold_delta(H, tau, dR, w);
        apply_transpose(dR, H->n0, n);
        apply_transpose(dR, H->f0, f);
        if (H->external) {
            apply_transpose(dR, H->Fe0, Fe);
            apply_transpose(dR, H->Me0, Me);
        } else {
            Fe[0] = Fe[1] = Fe[2] = Me[0] = Me[1] = Me[2] = 0.0;
        }
    } else {
        memcpy(w, H->w0, 3 * sizeof(double));
        memcpy(n, H->n0, sizeof n);
        memcpy(f, H->f0, sizeof f);
        memcpy(Fe, H->Fe0, sizeof Fe);
        memcpy(Me, H->Me0, sizeof Me);
    }
    int k = m->iwc;
    double *wc = T->wc, *v_rel = T->v_rel;
    wc[0] = sc[k];
    wc[1] = sc[k + 1];
    wc[2] = m->z_wc0 + s;
    double wc_rate[3] = {sc[k + 2] * sd + sc[k + 4] * ud, sc[k + 3] * sd + sc[k + 5] * ud, sd};
    double pz = H->p0[2] + (H->vw[2] + 0.5 * H->aw[2] * tau) * tau;
    double vz = H->vw[2] + H->aw[2] * tau;
    double zw = pz + dot(n, wc);
    double zr = H->zr + H->dzr * tau;
    double penetration = zr - (zw - m->radius);
    uint64_t regime = 0;
    double fz = 0.0;
    cross(w, wc, v_rel);
    for (int c = 0; c < 3; c++) v_rel[c] += wc_rate[c];
    if (penetration > 0.0 && !m->external) {
        double rate = H->at_rest ? 0.0 : H->dzr - (vz + dot(n, v_rel));
        fz = m->k_t * penetration + m->c_t * rate;
        if (fz > 0.0) regime = 1; else fz = 0.0;
    }
    double F[3], M[3];
    for (int c = 0; c < 3; c++) {
        F[c] = fz * n[c] + Fe[c];
        M[c] = Me[c];
    }
    if ((H->fx != 0.0 || H->fy != 0.0) && !m->external) {
        double sign = m->spin_sign;
        double axis[3] = {sign * sc[k + 6], sign * sc[k + 7], sign * sc[k + 8]}, xt[3], yt[3];
        cross(axis, n, xt);
        double norm = sqrt(dot(xt, xt));
        for (int c = 0; c < 3; c++) xt[c] /= norm;
        cross(n, xt, yt);
        double rho = zw - zr;
        for (int c = 0; c < 3; c++) {
            F[c] += H->fx * xt[c] + H->fy * yt[c];
            M[c] -= rho * (H->fx * yt[c] - H->fy * xt[c]);
        }
    }
    double p = H->p + H->pd * tau;
    double w0 = w[0], w1 = w[1], w2 = w[2];
    double base[BASE_TERMS] = {
        sd * sd, p * sd, H->pd, p * p, f[0], f[1], f[2], H->al[0], H->al[1], H->al[2],
        w0 * w0, w1 * w1, w2 * w2, w0 * w1, w0 * w2, w1 * w2, w0 * sd, w1 * sd, w2 * sd,
        w0 * p, w1 * p, w2 * p, F[0], F[1], F[2], M[0], M[1], M[2]};
    double *x = T->x + 1;
    memcpy(x, base, sizeof base);
    int nx = BASE_TERMS;
    if (m->steered) {
        double extra[RACK_TERMS] = {H->ua, sd * ud, ud * ud, p * ud, w0 * ud, w1 * ud, w2 * ud};
        memcpy(x + nx, extra, sizeof extra);
        nx += RACK_TERMS;
    }
    uint64_t bit = 2;
    for (int j = 0; j < m->ns; j++) {
        int bump, rebound;
        x[nx++] = spring_force(m, j, sc[m->iL + j], &bump, &rebound);
        regime |= (bump ? bit : 0) | (rebound ? 2 * bit : 0);
        bit *= 4;
    }
    for (int j = 0; j < m->nd; j++) {
        double rate = sc[m->iLs + m->ns + j] * sd + sc[m->iLu + m->ns + j] * ud;
        x[nx++] = damper_force(m, j, rate);
        if (rate > 0.0) regime |= bit;
        bit *= 2;
    }
    double acc = 0.0;
    for (int j = 0; j < m->na; j++) acc += sc[j] * x[j];
    T->x[0] = T->acc = acc;
    T->regime = regime;
    T->u = u;
    T->ud = ud;
    T->zr = zr;
    T->penetration = penetration;
    T->fz = fz;
    return CORNER_OK;
}

static int rhs(const Model *m, double s, double sd, double tau, const Hold *H, Point *out,
               Fault *fault) {
    Terms T;
    int e = terms(m, s, sd, tau, H, &T, fault);
    if (e) return e;
    out->acc = T.acc;
    out->regime = T.regime;
    return CORNER_OK;
}

/* -- integration (Corner._step, _substep, _creeping) ------------------------------------------- */

#define F(s_, v_, t_, k_)                                    \
    do {                                                     \
        Point pt_;                                           \
        int e_ = rhs(m, (s_), (v_), (t_), H, &pt_, fault);   \
        if (e_) return e_;                                   \
        k_ = pt_.acc;                                        \
    } while (0)

static int rk_step(const Model *m, double s, double sd, double a1, double tau, double h,
                   const Hold *H, double *s_out, double *sd_out, Fault *fault) {
    double v1 = sd, k1 = a1, k2, k3, k4, k5, k6, k7;
    double v2 = sd + h * (k1 / 3.0);
    F(s + h * (v1 / 3.0), v2, tau + h / 3.0, k2);
    double v3 = sd + h * (2.0 / 3.0) * k2;
    F(s + h * (2.0 / 3.0) * v2, v3, tau + h * (2.0 / 3.0), k3);
    double v4 = sd + h * (k1 / 12.0 + k2 / 3.0 - k3 / 12.0);
    F(s + h * (v1 / 12.0 + v2 / 3.0 - v3 / 12.0), v4, tau + h / 3.0, k4);
    double v5 = sd + h * (-k1 / 16.0 + 1.125 * k2 - 0.1875 * k3 - 0.375 * k4);
    F(s + h * (-v1 / 16.0 + 1.125 * v2 - 0.1875 * v3 - 0.375 * v4), v5, tau + 0.5 * h, k5);
    double v6 = sd + h * (1.125 * k2 - 0.375 * k3 - 0.75 * k4 + 0.5 * k5);
    F(s + h * (1.125 * v2 - 0.375 * v3 - 0.75 * v4 + 0.5 * v5), v6, tau + 0.5 * h, k6);
    double v7 = sd + h * (9.0 / 44.0 * k1 - 9.0 / 11.0 * k2 + 63.0 / 44.0 * k3 + 18.0 / 11.0 * k4
                          - 16.0 / 11.0 * k6);
    F(s + h * (9.0 / 44.0 * v1 - 9.0 / 11.0 * v2 + 63.0 / 44.0 * v3 + 18.0 / 11.0 * v4
               - 16.0 / 11.0 * v6), v7, tau + h, k7);
    *s_out = s + h * (11.0 / 120.0 * (v1 + v7) + 27.0 / 40.0 * (v3 + v4) - 4.0 / 15.0 * (v5 + v6));
    *sd_out = sd + h * (11.0 / 120.0 * (k1 + k7) + 27.0 / 40.0 * (k3 + k4) - 4.0 / 15.0 * (k5 + k6));
    return CORNER_OK;
}
#undef F

/* Only damper directions changed, at damper speeds below DAMPER_REST at both ends. */
static int creeping(const Model *m, uint64_t changed, const double start[3], const double end[3],
                    const Hold *H) {
    if (changed & ~m->damper_bits) return 0;
    const double *ends[2] = {start, end};
    double sc[CORNER_MAX_SCALARS];
    for (int e = 0; e < 2; e++) {
        double s = ends[e][0], sd = ends[e][1], tau = ends[e][2];
        double ud = H->ud + H->ua * tau;
        double u = H->u + (H->ud + 0.5 * H->ua * tau) * tau;
        scalars(m, s, u, sc);
        for (int j = 0; j < m->nd; j++)
            if (fabs(sc[m->iLs + m->ns + j] * sd + sc[m->iLu + m->ns + j] * ud) >= DAMPER_REST)
                return 0;
    }
    return 1;
}

static int substep(const Model *m, double *s, double *sd, Point *state, double tau, double h,
                   const Hold *H, Fault *fault) {
    double s1, sd1;
    Point end, mid_pt;
    int e;
    if ((e = rk_step(m, *s, *sd, state->acc, tau, h, H, &s1, &sd1, fault))) return e;
    if ((e = rhs(m, s1, sd1, tau + h, H, &end, fault))) return e;
    double a[3] = {*s, *sd, tau}, b[3] = {s1, sd1, tau + h};
    if (end.regime == state->regime || creeping(m, state->regime ^ end.regime, a, b, H)) {
        *s = s1; *sd = sd1; *state = end;
        return CORNER_OK;
    }
    double lo = 0.0, hi = 1.0;
    for (int i = 0; i < EVENT_BISECTIONS; i++) {
        double mid = 0.5 * (lo + hi), sm, sdm;
        if ((e = rk_step(m, *s, *sd, state->acc, tau, mid * h, H, &sm, &sdm, fault))) return e;
        if ((e = rhs(m, sm, sdm, tau + mid * h, H, &mid_pt, fault))) return e;
        if (mid_pt.regime == state->regime) lo = mid; else hi = mid;
    }
    double x, xd;
    Point before, after;
    if ((e = rk_step(m, *s, *sd, state->acc, tau, lo * h, H, &x, &xd, fault))) return e;
    if ((e = rhs(m, x, xd, tau + lo * h, H, &before, fault))) return e;
    if ((e = rk_step(m, x, xd, before.acc, tau + lo * h, (hi - lo) * h, H, &x, &xd, fault))) return e;
    if ((e = rhs(m, x, xd, tau + hi * h, H, &after, fault))) return e;
    if ((e = rk_step(m, x, xd, after.acc, tau + hi * h, (1.0 - hi) * h, H, &s1, &sd1, fault))) return e;
    if ((e = rhs(m, s1, sd1, tau + h, H, &end, fault))) return e;
    *s = s1; *sd = sd1; *state = end;
    return CORNER_OK;
}

/* The inputs at the end of a step, as the hold carried them (Corner._continue_inputs). */
static void continue_inputs(const Model *m, Hold *H, double step, double *st) {
    int moving = H->dzr != 0.0 || H->pd != 0.0 || H->ud != 0.0 || H->ua != 0.0 || H->rotating;
    for (int c = 0; c < 3; c++) moving |= H->vw[c] != 0.0 || H->aw[c] != 0.0;
    if (!moving) return;
    st[S_ROAD_Z] = H->zr + H->dzr * step;
    st[S_SPIN] = st[S_SPIN] + st[S_SPIN_ACC] * step;
    if (m->steered) {
        st[S_RACK] = H->u + (H->ud + 0.5 * H->ua * step) * step;
        st[S_RACK_V] = H->ud + H->ua * step;
    }
    double dR[3][3], w[3], d[3], dp[3], v[3], a[3], half = 0.5 * step * step;
    hold_delta(H, step, dR, w);
    for (int c = 0; c < 3; c++) d[c] = H->v0[c] * step + H->a0[c] * half;
    apply(H->R0, d, dp);
    for (int c = 0; c < 3; c++) {
        st[S_POS_X + c] += dp[c];
        d[c] = H->v0[c] + H->a0[c] * step;
    }
    apply_transpose(dR, d, v);
    apply_transpose(dR, H->a0, a);
    for (int c = 0; c < 3; c++) {
        st[S_VEL_X + c] = v[c];
        st[S_ACC_X + c] = a[c];
        st[S_ANGVEL_X + c] = w[c];
    }
    if (H->rotating) {
        double R[3][3];
        multiply(H->R0, dR, R);
        matrix_to_euler(R, &st[S_ROLL], &st[S_PITCH], &st[S_YAW]);
    }
}

/* -- outputs (Corner.output_values) ------------------------------------------------------------ */

/* The reaction rows' cubic coefficients on travel interval i at rack u: [4][NB][NR], highest
 * power first, from the rows' values and slopes at both ends (the Hermite cubic with the
 * spline's slopes is the spline: suspension.tables.Spline.coefficients), the rack weights
 * contracted first; rows innermost, for reaction_rows. Kept in the work block while (u, i)
 * holds. */
static const double *rows_block(const Model *m, double u, int i) {
    double *work = m->work, *b = work + W_BLOCK + 4 * (size_t)m->nsc;
    if (work[W_ROWS_VALID] != 0.0 && work[W_ROWS_U] == u && work[W_ROWS_I] == (double)i) return b;
    size_t n = (size_t)m->nr * m->nb, node = (size_t)m->nu * n;
    double w[CORNER_MAX_RACK_NODES];
    rack_weights(m, u, w);
    memset(b, 0, 4 * n * sizeof(double));
    for (int k = 0; k < m->nu; k++) { /* y0, y1, d0, d1 at u */
        double wk = w[k];
        if (wk == 0.0) continue;
        const double *y0 = m->rows_y + i * node + k * n, *y1 = y0 + node;
        const double *d0 = m->rows_d + i * node + k * n, *d1 = d0 + node;
        for (int r = 0; r < m->nr; r++) /* the tables' [NR][NB] -> [NB][NR] */
            for (int a = 0; a < m->nb; a++) {
                size_t j = (size_t)r * m->nb + a, o = (size_t)a * m->nr + r;
                b[o] += wk * y0[j];
                b[n + o] += wk * y1[j];
                b[2 * n + o] += wk * d0[j];
                b[3 * n + o] += wk * d1[j];
            }
    }
    double h = m->h;
    for (size_t j = 0; j < n; j++) { /* -> (t / h, (secant - d0) / h - t, d0, y0) */
        double y0 = b[j], y1 = b[n + j], d0 = b[2 * n + j], d1 = b[3 * n + j];
        double secant = (y1 - y0) / h, tt = (d0 + d1 - 2.0 * secant) / h;
        b[j] = tt / h;
        b[n + j] = (secant - d0) / h - tt;
        b[2 * n + j] = d0;
        b[3 * n + j] = y0;
    }
    work[W_ROWS_VALID] = 1.0;
    work[W_ROWS_U] = u;
    work[W_ROWS_I] = (double)i;
    return b;
}

/* rows(s, u) @ x (suspension.tables.Spline.dot): per power, the coefficients times the basis,
 * then the cubic in travel. Four rows go together, the basis innermost: each row's sums run
 * in basis order as in the plain loop (the same bits: a multiply, then an add, never fused),
 * but one instruction serves two rows (SSE2) or four (AVX2, where the processor has it). */
ISA_CLONES
static void reaction_rows(const Model *m, double s, double u, const double *x, double *out) {
    int i = (int)((s - m->s0) / m->h);
    i = i < 0 ? 0 : (i > m->ni - 1 ? m->ni - 1 : i);
    double t = s - (m->s0 + i * m->h);
    size_t n = (size_t)m->nr * m->nb;
    const double *b = rows_block(m, u, i);
    int nr = m->nr, nb = m->nb, r = 0;
#if QUAD
    for (; r + QUAD <= nr; r += QUAD) {
        quad c0 = {0.0, 0.0, 0.0, 0.0}, c1 = c0, c2 = c0, c3 = c0;
        for (int k = 0; k < nb; k++) {
            const double *q = b + (size_t)k * nr + r;
            quad xk = {x[k], x[k], x[k], x[k]}, q0, q1, q2, q3; /* memcpy: unaligned loads */
            memcpy(&q0, q, sizeof q0);
            memcpy(&q1, q + n, sizeof q1);
            memcpy(&q2, q + 2 * n, sizeof q2);
            memcpy(&q3, q + 3 * n, sizeof q3);
            c0 += q0 * xk;
            c1 += q1 * xk;
            c2 += q2 * xk;
            c3 += q3 * xk;
        }
        quad tt = {t, t, t, t}, y = ((c0 * tt + c1) * tt + c2) * tt + c3;
        memcpy(out + r, &y, sizeof y);
    }
#endif
    for (; r < nr; r++) {
        double c[4] = {0.0, 0.0, 0.0, 0.0};
        for (int k = 0; k < nb; k++) {
            const double *q = b + (size_t)k * nr + r;
            c[0] += q[0] * x[k];
            c[1] += q[n] * x[k];
            c[2] += q[2 * n] * x[k];
            c[3] += q[3 * n] * x[k];
        }
        out[r] = ((c[0] * t + c[1]) * t + c[2]) * t + c[3];
    }
}

/* What both entry points start with: the model from its blocks, the hold of the inputs. */
static int begin(const double *tables, const double *laws, double *work, const double *state,
                 Model *m, Hold *H, double *err) {
    int e = load_model(tables, laws, work, m, err);
    if (e) return e;
    hold_init(m, state, H);
    return CORNER_OK;
}

CORNER_API int corner_outputs(const double *tables, const double *laws, const double *state,
                              double *work, double *out, double *err) {
    Model m;
    Hold H;
    int e = begin(tables, laws, work, state, &m, &H, err);
    if (e) return e;
    Fault fault = {0, 0.0, 0.0};
    Terms T;
    double s = state[S_S], sd = state[S_SD];
    if ((e = terms(&m, s, sd, 0.0, &H, &T, &fault))) {
        err[0] = fault.value;
        err[1] = fault.tau;
        return e;
    }
    const double *sc = T.sc, *x = T.x;
    double *o = out;
    reaction_rows(&m, s, T.u, x, o);
    o += m.nr;
    int k = m.iwc;
    double ex = m.outboard * sc[k + 6], ey = m.outboard * sc[k + 7], ez = m.outboard * sc[k + 8];
    *o++ = s;
    *o++ = sd;
    *o++ = x[0];
    *o++ = T.wc[0];
    *o++ = T.wc[1];
    *o++ = T.wc[2];
    *o++ = -asin(ez < -1.0 ? -1.0 : (ez > 1.0 ? 1.0 : ez));
    *o++ = atan2(ex, fabs(ey));
    *o++ = T.fz;
    *o++ = T.penetration;
    int first_element = 1 + BASE_TERMS + (m.steered ? RACK_TERMS : 0);
    for (int j = 0; j < m.ne; j++) {
        *o++ = x[first_element + j];
        *o++ = sc[m.iL + j];
        *o++ = j < m.ns ? -sc[m.iLs + j] : sc[m.iLs + j] * sd + sc[m.iLu + j] * T.ud;
    }
    /* the wheel state, world axes (Corner._wheel_state) */
    double pos[3], vel[3], v[3], omega[3], axis[3], out3[3], carrier_c[3][3], carrier[3][3];
    apply(H.R0, T.wc, pos);
    for (int c = 0; c < 3; c++) {
        pos[c] += state[S_POS_X + c];
        v[c] = H.v0[c] + T.v_rel[c];
    }
    apply(H.R0, v, vel);
    int q = m.iwc + 6;
    double sign = m.spin_sign, spin = state[S_SPIN];
    for (int c = 0; c < 3; c++) axis[c] = sign * sc[q + c];
    for (int c = 0; c < 3; c++)
        omega[c] = T.w[c] + sc[q + 3 + c] * sd + sc[q + 6 + c] * T.ud + spin * axis[c];
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++) carrier_c[r][c] = sc[q + 9 + 3 * r + c];
    multiply(H.R0, carrier_c, carrier);
    for (int c = 0; c < 3; c++) *o++ = pos[c];
    for (int c = 0; c < 3; c++) *o++ = vel[c];
    apply(H.R0, omega, out3);
    for (int c = 0; c < 3; c++) *o++ = out3[c];
    apply(H.R0, axis, out3);
    for (int c = 0; c < 3; c++) *o++ = out3[c];
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++) *o++ = carrier[r][c];
    *o++ = pos[0];
    *o++ = pos[1];
    *o++ = T.zr;
    return CORNER_OK;
}

CORNER_API int corner_check_layout(const double *tables, const double *laws, double *err) {
    Model m;
    return load_model(tables, laws, NULL, &m, err);
}

/* One communication step of `step` seconds in `internal_steps` equal internal steps. The state
 * (travel, rate, inputs; not the time) is written back only on success; on failure err[] holds the fault (corner_status). */
CORNER_API int corner_advance(const double *tables, const double *laws, double *state,
                              double *work, double step, int internal_steps, double *err) {
    Model m;
    Hold H;
    int e = begin(tables, laws, work, state, &m, &H, err);
    if (e) return e;
    Fault fault = {0, 0.0, 0.0};
    double s = state[S_S], sd = state[S_SD], h = step / internal_steps;
    Point point;
    if ((e = rhs(&m, s, sd, 0.0, &H, &point, &fault))) goto failed;
    for (int i = 0; i < internal_steps; i++)
        if ((e = substep(&m, &s, &sd, &point, i * h, h, &H, &fault))) goto failed;
    continue_inputs(&m, &H, step, state);
    state[S_S] = s;
    state[S_SD] = sd;
    return CORNER_OK; /* the time is the caller's: it knows the communication point */
failed:
    err[0] = fault.value;
    err[1] = fault.tau;
    return e;
}

/* -- initialization ------------------------------------------------------------------------------ */

/* Brent's root of f(s) = s'' at rest (sd = 0, tau = 0, no tyre damping) between the ends of the
 * travel: suspension.numerics.brentq with xtol = rtol = 1e-14, step for step (Corner.equilibrium). */
static int at_rest_acc(const Model *m, const Hold *H, double s, double *acc, Fault *fault) {
    Point p;
    int e = rhs(m, s, 0.0, 0.0, H, &p, fault);
    if (e) return e;
    if (isnan(p.acc)) {
        fault->code = CORNER_DIVERGED;
        fault->value = p.acc;
        return CORNER_DIVERGED;
    }
    *acc = p.acc;
    return CORNER_OK;
}

static int negative(double v) { return signbit(v) != 0; }

CORNER_API int corner_equilibrium(const double *tables, const double *laws, const double *state,
                                  double *work, double *travel, double *err) {
    Model m;
    Hold H;
    int e = begin(tables, laws, work, state, &m, &H, err);
    if (e) return e;
    H.at_rest = 1;
    Fault fault = {0, 0.0, 0.0};
    const double xtol = 1e-14, rtol = 1e-14;
    double lo = m.s_min, hi = m.s_max, flo, fhi;
    if ((e = at_rest_acc(&m, &H, lo, &flo, &fault)) || (e = at_rest_acc(&m, &H, hi, &fhi, &fault)))
        goto failed;
    if (flo * fhi > 0.0) {
        err[0] = H.zr;
        err[1] = H.p0[2];
        return CORNER_NO_EQUILIBRIUM;
    }
    double xpre = lo, xcur = hi, fpre = flo, fcur = fhi;
    if (fpre == 0.0) { *travel = xpre; return CORNER_OK; }
    if (fcur == 0.0) { *travel = xcur; return CORNER_OK; }
    double xblk = 0.0, fblk = 0.0, spre = 0.0, scur = 0.0;
    for (int it = 0; it < 100; it++) {
        if (fpre != 0.0 && fcur != 0.0 && negative(fpre) != negative(fcur)) {
            xblk = xpre; fblk = fpre;
            spre = scur = xcur - xpre;
        }
        if (fabs(fblk) < fabs(fcur)) {
            double x = xcur, f = fcur; /* (pre, cur, blk) := (cur, blk, cur) */
            xpre = x; xcur = xblk; xblk = x;
            fpre = f; fcur = fblk; fblk = f;
        }
        double delta = (xtol + rtol * fabs(xcur)) / 2.0, sbis = (xblk - xcur) / 2.0;
        if (fcur == 0.0 || fabs(sbis) < delta) { *travel = xcur; return CORNER_OK; }
        if (fabs(spre) > delta && fabs(fcur) < fabs(fpre)) {
            double stry;
            if (xpre == xblk) {
                stry = -fcur * (xcur - xpre) / (fcur - fpre);
            } else {
                double dpre = (fpre - fcur) / (xpre - xcur), dblk = (fblk - fcur) / (xblk - xcur);
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre));
            }
            double bound = 3.0 * fabs(sbis) - delta;
            if (2.0 * fabs(stry) < (fabs(spre) < bound ? fabs(spre) : bound)) {
                spre = scur; scur = stry;
            } else {
                spre = scur = sbis;
            }
        } else {
            spre = scur = sbis;
        }
        xpre = xcur; fpre = fcur;
        xcur += fabs(scur) > delta ? scur : (sbis > 0.0 ? delta : -delta);
        if ((e = at_rest_acc(&m, &H, xcur, &fcur, &fault))) goto failed;
    }
    err[0] = xcur;
    err[1] = 0.0;
    return CORNER_DIVERGED;
failed:
    err[0] = fault.value;
    err[1] = fault.tau;
    return e;
}

/* Tyre load (N) in static equilibrium at design travel, chassis at rest and level, far above
 * the road (Corner._static_tyre_load): -s''(0) without the tyre over the tyre force's coefficient. */
CORNER_API int corner_static_load(const double *tables, const double *laws, double *work,
                                  double *load, double *err) {
    double state[S_SIZE] = {0.0};
    state[S_POS_Z] = 1e3;
    Model m;
    Hold H;
    int e = begin(tables, laws, work, state, &m, &H, err);
    if (e) return e;
    Fault fault = {0, 0.0, 0.0};
    Terms T;
    if ((e = terms(&m, 0.0, 0.0, 0.0, &H, &T, &fault))) {
        err[0] = fault.value;
        err[1] = fault.tau;
        return e;
    }
    *load = -T.acc / T.sc[22 + 2]; /* x[22 + 2]: W.fz, the Z force on the wheel */
    return CORNER_OK;
}

/* The wheel centre's chassis X and Y at (travel, rack): the road's reach on a tilted chassis. */
CORNER_API int corner_wheel_centre(const double *tables, const double *laws, double *work,
                                   double travel, double rack, double *xy, double *err) {
    Model m;
    int e = load_model(tables, laws, work, &m, err);
    if (e) return e;
    double sc[CORNER_MAX_SCALARS];
    scalars(&m, travel, rack, sc);
    xy[0] = sc[m.iwc];
    xy[1] = sc[m.iwc + 1];
    return CORNER_OK;
}
