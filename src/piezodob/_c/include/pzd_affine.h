/* pzd_affine.h: the control-affine family of the sampled-data loop (C99, double).
 *
 * The built-in plants X'' = f(X, X') + b(X) u + d (piezodob.plants.examples calls
 * them through mod_affine.c):
 *   pzd_two_link_mass_matrix  (two_link_mass_matrix)
 *   pzd_two_link_energy       (two_link_energy)
 *   pzd_two_link_fb           (two_link_fb)
 *   pzd_xy_stage_fb           (xy_stage_fb)
 * and the tick of a built-in plant's run (piezodob.sim.affine):
 *   pzd_affine_rhs            [X', f + b u + d]
 *   pzd_affine_period         n_sub classical RK4 steps
 *   pzd_affine_tick_sense     _affine.tick_sense
 *   pzd_affine_tick_command   the DAC, delay and records of tick_apply (and of
 *                             run_python, the loop of a Python plant)
 *   pzd_affine_tick_apply     _affine.tick_apply
 *   pzd_affine_loop           the compiled loop of each controller kind
 *                             (affine_loop), the controller's step from pzd_control.h
 * Pure IEEE double arithmetic in a fixed order (no fast-math, no contraction): the C
 * loop and the Python loop around the same tick functions give the same bits.
 *
 * Arrays are flat, C order.  A matrix b of shape (m, m) is b[i * m + j]; the
 * run's arrays are described with pzd_affine_run below.  Nothing here checks a size:
 * the caller (mod_affine.c) checks every shape before a loop runs. */
#ifndef PZD_AFFINE_H
#define PZD_AFFINE_H

#include <math.h>
#include <stdint.h>

#include "pzd_layouts.h"
#include "pzd_sample.h"
#include "pzd_control.h"

#if defined(__GNUC__)
#define PZD_AFFINE_INLINE static inline __attribute__((always_inline))
#else
#define PZD_AFFINE_INLINE static inline
#endif

/* the number of coordinates of both built-in plants */
#define PZD_AFFINE_M 2

/* --- the two-link arm (TwoLinkParams; p a TWO_LINK_PARAMS block) ------------------- */

/* out (2 x 2, row stride ld) = the mass matrix M(q) */
PZD_AFFINE_INLINE void pzd_two_link_mass_matrix(const double *q, const double *p,
                                                double *out, int64_t ld)
{
    const double m1 = p[PZD_TWO_LINK_PARAMS_M1], m2 = p[PZD_TWO_LINK_PARAMS_M2];
    const double l1 = p[PZD_TWO_LINK_PARAMS_L1], l2 = p[PZD_TWO_LINK_PARAMS_L2];
    const double c2 = cos(q[1]);
    const double m22 = m2 * l2 * l2;
    const double m12 = m22 + m2 * l1 * l2 * c2;
    out[0] = (m1 + m2) * l1 * l1 + m22 + 2.0 * m2 * l1 * l2 * c2;
    out[1] = m12;
    out[ld] = m12;
    out[ld + 1] = m22;
}

/* total mechanical energy q'^T M q' / 2 + V(q) [J] */
PZD_AFFINE_INLINE double pzd_two_link_energy(const double *q, const double *qd,
                                             const double *p)
{
    double M[4];
    double kinetic, potential;
    const double m1 = p[PZD_TWO_LINK_PARAMS_M1], m2 = p[PZD_TWO_LINK_PARAMS_M2];
    const double l1 = p[PZD_TWO_LINK_PARAMS_L1], l2 = p[PZD_TWO_LINK_PARAMS_L2];
    const double g = p[PZD_TWO_LINK_PARAMS_G];
    pzd_two_link_mass_matrix(q, p, M, 2);
    kinetic = 0.5 * (M[0] * qd[0] * qd[0] + 2.0 * M[1] * qd[0] * qd[1]
                     + M[3] * qd[1] * qd[1]);
    potential = (m1 + m2) * g * l1 * sin(q[0]) + m2 * g * l2 * sin(q[0] + q[1]);
    return kinetic + potential;
}

/* f = -M^{-1}(C q' + G + F_v q'), b = M^{-1} (b: 2 x 2, row stride ld) */
PZD_AFFINE_INLINE void pzd_two_link_fb(const double *q, const double *qd, const double *p,
                                       double *f, double *b, int64_t ld)
{
    const double m1 = p[PZD_TWO_LINK_PARAMS_M1], m2 = p[PZD_TWO_LINK_PARAMS_M2];
    const double l1 = p[PZD_TWO_LINK_PARAMS_L1], l2 = p[PZD_TWO_LINK_PARAMS_L2];
    const double g = p[PZD_TWO_LINK_PARAMS_G];
    const double c2 = cos(q[1]);
    const double s2 = sin(q[1]);
    const double m22 = m2 * l2 * l2;
    const double m12 = m22 + m2 * l1 * l2 * c2;
    const double m11 = (m1 + m2) * l1 * l1 + m22 + 2.0 * m2 * l1 * l2 * c2;
    const double det = m11 * m22 - m12 * m12;
    const double i11 = m22 / det;
    const double i12 = -m12 / det;
    const double i22 = m11 / det;
    const double h = m2 * l1 * l2 * s2;
    const double c12 = cos(q[0] + q[1]);
    const double n1 = (-h * (2.0 * qd[0] * qd[1] + qd[1] * qd[1])
                       + (m1 + m2) * g * l1 * cos(q[0]) + m2 * g * l2 * c12
                       + p[PZD_TWO_LINK_PARAMS_FV1] * qd[0]);
    const double n2 = h * qd[0] * qd[0] + m2 * g * l2 * c12
                      + p[PZD_TWO_LINK_PARAMS_FV2] * qd[1];
    f[0] = -(i11 * n1 + i12 * n2);
    f[1] = -(i12 * n1 + i22 * n2);
    b[0] = i11;
    b[1] = i12;
    b[ld] = i12;
    b[ld + 1] = i22;
}

/* --- the XY stage (XYStageParams; p an XY_STAGE_PARAMS block) ---------------------- */

/* f = -M^{-1}(C X' + K X) */
PZD_AFFINE_INLINE void pzd_xy_stage_f(const double *X, const double *Xd, const double *p,
                                      double *f)
{
    f[0] = -(p[PZD_XY_STAGE_PARAMS_CX] * Xd[0] + p[PZD_XY_STAGE_PARAMS_KX] * X[0])
           / p[PZD_XY_STAGE_PARAMS_MX];
    f[1] = -(p[PZD_XY_STAGE_PARAMS_CY] * Xd[1] + p[PZD_XY_STAGE_PARAMS_KY] * X[1])
           / p[PZD_XY_STAGE_PARAMS_MY];
}

/* b = M^{-1} Gamma (2 x 2, row stride ld): constant, so the RK4 period computes it once
 * (the same values as at every stage) */
PZD_AFFINE_INLINE void pzd_xy_stage_b(const double *p, double *b, int64_t ld)
{
    const double mx = p[PZD_XY_STAGE_PARAMS_MX], my = p[PZD_XY_STAGE_PARAMS_MY];
    const double kappa = p[PZD_XY_STAGE_PARAMS_KAPPA];
    b[0] = 1.0 / mx;
    b[1] = kappa / mx;
    b[ld] = kappa / my;
    b[ld + 1] = 1.0 / my;
}

/* f = -M^{-1}(C X' + K X), b = M^{-1} Gamma (b: 2 x 2, row stride ld) */
PZD_AFFINE_INLINE void pzd_xy_stage_fb(const double *X, const double *Xd, const double *p,
                                       double *f, double *b, int64_t ld)
{
    pzd_xy_stage_f(X, Xd, p, f);
    pzd_xy_stage_b(p, b, ld);
}

/* --- the RK4 period of a built-in plant --------------------------------------------- */

/* out = [X', f + b u + d] for the order-2 state [X, X'] of m coordinates; f (m), b
 * (m x m) scratch.  kind: PZD_AFFINE_KIND_TWO_LINK (f and b computed here) or
 * PZD_AFFINE_KIND_XY_STAGE (f here; b, constant, set by the caller: pzd_xy_stage_b);
 * any other: f and b are used as they are. */
PZD_AFFINE_INLINE void pzd_affine_rhs(int64_t kind, const double *p, int64_t m,
                                      const double *X, const double *Xd, const double *u,
                                      const double *d, double *f, double *b, double *out)
{
    int64_t i, j;
    if (kind == PZD_AFFINE_KIND_TWO_LINK) {
        pzd_two_link_fb(X, Xd, p, f, b, m);
    } else if (kind == PZD_AFFINE_KIND_XY_STAGE) {
        pzd_xy_stage_f(X, Xd, p, f);
    }
    for (i = 0; i < m; ++i) {
        double acc = 0.0;
        out[i] = Xd[i];
        for (j = 0; j < m; ++j) {
            acc += b[i * m + j] * u[j];
        }
        out[m + i] = f[i] + acc + d[i];
    }
}

/* n_sub classical RK4 steps of s (2 m) with the input v held; dist_k (n_sub, 3, m) the
 * disturbance at the stage times; st (2 m), f (m), b (m x m), kb (4 x 2 m) scratch,
 * which end holding the last stage's values (f, b, st and the four stages).  For
 * m = PZD_AFFINE_M (the built-in plants; the only m it takes) the stages run in local
 * arrays, which the compiler keeps in registers (the scratch arrays could alias the
 * state for all it knows), and are copied to the scratch at the end: the same
 * operations in the same order, so the same bits. */
PZD_AFFINE_INLINE void pzd_affine_period(int64_t kind, const double *p, int64_t m,
                                         const double *dist_k, int64_t n_sub, double dt,
                                         double *s, const double *v, double *st, double *f,
                                         double *b, double *kb)
{
    enum { M = PZD_AFFINE_M, N = 2 * PZD_AFFINE_M };
    const double hh = 0.5 * dt;
    const double h6 = dt / 6.0;
    double sl[N], stl[N], fl[M], bl[M * M], vl[M], k1[N], k2[N], k3[N], k4[N];
    int64_t i, j;
    (void)m;
    if (n_sub <= 0) {
        return;
    }
    for (i = 0; i < N; ++i) {
        sl[i] = s[i];
    }
    for (i = 0; i < M; ++i) {
        vl[i] = v[i];
        fl[i] = f[i];
    }
    for (i = 0; i < M * M; ++i) {
        bl[i] = b[i];
    }
    if (kind == PZD_AFFINE_KIND_XY_STAGE) {
        pzd_xy_stage_b(p, bl, M);
    }
    for (j = 0; j < n_sub; ++j) {
        const double *dj = dist_k + j * 3 * M;
        pzd_affine_rhs(kind, p, M, sl, sl + M, vl, dj, fl, bl, k1);
        for (i = 0; i < N; ++i) {
            stl[i] = sl[i] + hh * k1[i];
        }
        pzd_affine_rhs(kind, p, M, stl, stl + M, vl, dj + M, fl, bl, k2);
        for (i = 0; i < N; ++i) {
            stl[i] = sl[i] + hh * k2[i];
        }
        pzd_affine_rhs(kind, p, M, stl, stl + M, vl, dj + M, fl, bl, k3);
        for (i = 0; i < N; ++i) {
            stl[i] = sl[i] + dt * k3[i];
        }
        pzd_affine_rhs(kind, p, M, stl, stl + M, vl, dj + 2 * M, fl, bl, k4);
        for (i = 0; i < N; ++i) {
            sl[i] = sl[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
    }
    for (i = 0; i < N; ++i) {
        s[i] = sl[i];
        st[i] = stl[i];
        kb[i] = k1[i];
        kb[N + i] = k2[i];
        kb[2 * N + i] = k3[i];
        kb[3 * N + i] = k4[i];
    }
    for (i = 0; i < M; ++i) {
        f[i] = fl[i];
    }
    for (i = 0; i < M * M; ++i) {
        b[i] = bl[i];
    }
}

/* --- the tick ------------------------------------------------------------------------ */

/* The arrays of a built-in plant's run (the fields of AffineBench, AffineSchedule and
 * AffineRun of the same names); m coordinates, state [X, X'] of n = 2 m (n: the state's
 * length, which tick_sense alone also takes for a plant of any order, n = order m).
 *   noise (N, m), dist (n_dist, dist_sub, 3, m), ref (N, ref_rows, m);
 *   records rec_* (N, m), rec_sig (N, n_sig); kb (4, n), st (n), f (m), b (m, m).
 * The caller guarantees n_dist >= 1, dist_sub >= n_sub (lp), every row index k < N. */
typedef struct {
    int64_t m, n, n_dist, dist_sub;
    const double *lp, *pp, *sensor_p, *dac_p;
    const double *noise, *dist;
    double *s, *y, *u, *oracle, *v_app, *v_pending;
    double *rec_x, *rec_xdot, *rec_y, *rec_u, *rec_v, *rec_f;
    double *f, *b, *kb, *st;
} pzd_affine_run;

/* the disturbance row of period k (a single row: the same every period) */
PZD_AFFINE_INLINE const double *pzd_affine_dist_row(const pzd_affine_run *r, int64_t k)
{
    const int64_t kd = k < r->n_dist - 1 ? k : r->n_dist - 1;
    return r->dist + kd * (r->dist_sub * 3 * r->m);
}

/* t_k: 0 if the state is not finite; else sample every coordinate (noise, then ADC)
 * into y, set the oracle [state, d(t_k)] when lp's oracle_on > 0, and return 1. */
PZD_AFFINE_INLINE int pzd_affine_tick_sense(const pzd_affine_run *r, int64_t k)
{
    const int64_t m = r->m;
    const int64_t n = r->n;
    int64_t i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(r->s[i])) {
            return 0;
        }
    }
    for (i = 0; i < m; ++i) {
        r->y[i] = pzd_quantize(r->s[i] + r->noise[k * m + i], r->sensor_p);
    }
    if (r->lp[PZD_AFFINE_LOOP_PARAMS_ORACLE_ON] > 0.0) {
        const double *d_k = pzd_affine_dist_row(r, k);
        for (i = 0; i < n; ++i) {
            r->oracle[i] = r->s[i];
        }
        for (i = 0; i < m; ++i) {
            r->oracle[n + i] = d_k[i];
        }
    }
    return 1;
}

/* After the controller, the command half of tick_apply (for a plant of any order,
 * n = order m, which the Python path of a Python plant also calls): 0 if the command u
 * is not finite; else DAC and delay into v_app and v_pending, the records of row k
 * (rec_xdot: X' = s[m .. 2m), or 0 for a plant of order 1), and 1. */
PZD_AFFINE_INLINE int pzd_affine_tick_command(const pzd_affine_run *r, int64_t k)
{
    const int64_t m = r->m;
    const int delay = r->lp[PZD_AFFINE_LOOP_PARAMS_DELAY] > 0.0;
    const double *d_k = pzd_affine_dist_row(r, k);
    int64_t i;
    for (i = 0; i < m; ++i) {
        if (!isfinite(r->u[i])) {
            return 0;
        }
    }
    for (i = 0; i < m; ++i) {
        const double v_cmd = pzd_quantize(r->u[i], r->dac_p);
        if (delay) {
            r->v_app[i] = r->v_pending[i];
            r->v_pending[i] = v_cmd;
        } else {
            r->v_app[i] = v_cmd;
        }
    }
    for (i = 0; i < m; ++i) {
        const int64_t o = k * m + i;
        r->rec_x[o] = r->s[i];
        r->rec_xdot[o] = r->n > m ? r->s[m + i] : 0.0;
        r->rec_y[o] = r->y[i];
        r->rec_u[o] = r->u[i];
        r->rec_v[o] = r->v_app[i];
        r->rec_f[o] = d_k[i];
    }
    return 1;
}

/* After the controller: 0 if the command u is not finite; else DAC and delay,
 * recording of row k (pzd_affine_tick_command), the period's n_sub RK4 steps of the
 * built-in plant (lp's plant_kind: PZD_AFFINE_KIND_TWO_LINK, anything else the XY
 * stage), and 1.  Needs m = PZD_AFFINE_M (2) and n = 2 m. */
PZD_AFFINE_INLINE int pzd_affine_tick_apply(const pzd_affine_run *r, int64_t k)
{
    const double *d_row;
    int64_t n_sub;
    double dt;
    if (!pzd_affine_tick_command(r, k)) {
        return 0;
    }
    d_row = pzd_affine_dist_row(r, k);
    n_sub = (int64_t)r->lp[PZD_AFFINE_LOOP_PARAMS_N_SUB];
    dt = r->lp[PZD_AFFINE_LOOP_PARAMS_TS] / (double)n_sub;
    if ((int64_t)r->lp[PZD_AFFINE_LOOP_PARAMS_PLANT_KIND] == PZD_AFFINE_KIND_TWO_LINK) {
        pzd_affine_period(PZD_AFFINE_KIND_TWO_LINK, r->pp, PZD_AFFINE_M, d_row, n_sub, dt,
                          r->s, r->v_app, r->st, r->f, r->b, r->kb);
    } else {
        pzd_affine_period(PZD_AFFINE_KIND_XY_STAGE, r->pp, PZD_AFFINE_M, d_row, n_sub, dt,
                          r->s, r->v_app, r->st, r->f, r->b, r->kb);
    }
    return 1;
}

/* --- the loop ------------------------------------------------------------------------ */

/* The controller of the loop: its kind (PZD_KIND_*), parameters p (n_p), state s (n_s),
 * the reference ref (N, ref_rows, m) and the signal records sig (N, n_sig). */
typedef struct {
    int64_t kind, n_p, n_s, ref_rows, n_sig, n_lf;
    const double *p, *ref;
    double *s, *sig;
} pzd_affine_ctrl;

/* The controller's step at tick k (what _control.step computes for the kind): the
 * linear feedback on each of its n_lf = min(n_s, m) coordinates (ref row 0), the other
 * kinds through pzd_ctrl_step with the sample [y0, y1, NaN] (they read value and valid,
 * y[0] and y[1]), the reference column 0 and the oracle. */
PZD_AFFINE_INLINE void pzd_affine_controller(const int64_t kind, const pzd_affine_ctrl *c,
                                             const pzd_affine_run *r, int64_t k)
{
    const double *ref_k = c->ref + k * c->ref_rows * r->m;
    double *sig_k = c->sig + k * c->n_sig;
    if (kind == PZD_KIND_LINEAR_FEEDBACK) {
        pzd_law_linear_feedback(c->p, c->s, c->n_lf, r->y, ref_k, r->u, sig_k);
    } else {
        double y3[PZD_PIEZO_SAMPLE_SIZE], r3[3];
        y3[PZD_PIEZO_SAMPLE_VALUE] = r->y[0];
        y3[PZD_PIEZO_SAMPLE_VALID] = r->y[1];
        y3[PZD_PIEZO_SAMPLE_APPLIED] = NAN;
        r3[0] = ref_k[0];
        r3[1] = ref_k[r->m];
        r3[2] = ref_k[2 * r->m];
        pzd_ctrl_step(kind, c->p, c->n_p, c->s, c->n_s, k, y3, r3, r->oracle, r->u, sig_k,
                      c->n_sig);
    }
}

PZD_AFFINE_INLINE int64_t pzd_affine_loop_kind(const int64_t kind, int64_t n_ticks,
                                               const pzd_affine_run *r,
                                               const pzd_affine_ctrl *c)
{
    int64_t k;
    for (k = 0; k < n_ticks; ++k) {
        if (!pzd_affine_tick_sense(r, k)) {
            return k;
        }
        pzd_affine_controller(kind, c, r, k);
        if (!pzd_affine_tick_apply(r, k)) {
            return k;
        }
    }
    return n_ticks;
}

/* n_ticks ticks of a built-in plant (m = 2, n = 4) with the built-in controller c->kind
 * (one loop specialised per kind); returns the ticks
 * completed (fewer if the state or the command became non-finite).  The caller checks
 * every size (and pzd_ctrl_check) first, m >= 2 and ref_rows >= 3. */
static inline int64_t pzd_affine_loop(int64_t n_ticks, const pzd_affine_run *r,
                                      const pzd_affine_ctrl *c)
{
    switch (c->kind) {
    case PZD_KIND_OPEN_LOOP:
        return pzd_affine_loop_kind(PZD_KIND_OPEN_LOOP, n_ticks, r, c);
    case PZD_KIND_LINEAR_FEEDBACK:
        return pzd_affine_loop_kind(PZD_KIND_LINEAR_FEEDBACK, n_ticks, r, c);
    case PZD_KIND_INVERSE_FEEDFORWARD:
        return pzd_affine_loop_kind(PZD_KIND_INVERSE_FEEDFORWARD, n_ticks, r, c);
    case PZD_KIND_PIEZO_SMC:
        return pzd_affine_loop_kind(PZD_KIND_PIEZO_SMC, n_ticks, r, c);
    case PZD_KIND_PID_FF:
        return pzd_affine_loop_kind(PZD_KIND_PID_FF, n_ticks, r, c);
    case PZD_KIND_ADRC_FF:
        return pzd_affine_loop_kind(PZD_KIND_ADRC_FF, n_ticks, r, c);
    default:
        return 0;
    }
}

#endif
