/* pzd_piezo.h: the simulated piezo actuator (C99, double; simulator code, not part of
 * the exported controller code).  The one source of the plant kernels of
 * piezodob.plants.piezo, piezodob.plants.piezo_exact and piezodob.plants.forces, in
 * the same arithmetic and order of operations as the numba kernels they replace, so
 * results are bit-identical:
 *
 *   pzd_force_eval(tab, n_rows, t, x, xdot)   forces.force_eval (_switched, _sine,
 *                                             _contact): the sum of a force table's rows
 *   pzd_mode2_force(k2, c2, x1, v1, x2, v2)   piezo.mode2_force
 *   pzd_static_position_at(x_h, s, pp)        piezo.static_position_at
 *   pzd_static_position_n(x_h, s, pp, n)      the same, n creep modes given
 *   pzd_creep_decay_table(pp, dt, n_sub, out) piezo.creep_decay_table
 *   pzd_static_positions(x_h, s, pp, e, n, nq, out)  piezo.static_positions
 *   pzd_creep_advance(x_h, s, e, n, nq)       piezo.creep_advance
 *   pzd_piezo_mech(...)                       piezo.piezo_mech (scalar derivatives)
 *   pzd_piezo_rhs(t, s, x_s, pp, tab, n_rows, out)   piezo.piezo_rhs
 *   pzd_rk4_period(t, dt, n_sub, s, xs, pp, tab, n_rows)  piezo.rk4_period
 *   pzd_advance_exact(M, nm, e, n, s, x_h, f0, f1, f2)     piezo_exact.advance_exact
 *   pzd_force_quadratic(fa, fb, fc, Ts, &f0, &f1, &f2)     piezo_exact.force_quadratic
 *   pzd_truth_advance(hv, v_prev, v_new, bwp, tq, n_tq)    piezo.truth_advance
 *
 * Arrays are row-major: a force table has PZD_FORCE_TABLE_WIDTH columns, the creep
 * decay table e is (n, nq), the exact period matrix M is (nm, nm + n + 4).  Offsets are
 * those of the declared layouts (pzd_layouts.h).  The callers check the sizes. */
#ifndef PZD_PIEZO_H
#define PZD_PIEZO_H

#include <math.h>
#include <stdint.h>

#include "pzd_common.h"
#include "pzd_layouts.h"
#include "pzd_boucwen.h"
#include "pzd_play.h"

#define PZD_PI_D 3.141592653589793

/* the simulator's kernels are inlined into the loop, as numba's parts were (gcc and
 * clang; other compilers decide for themselves) */
#if defined(__GNUC__)
#define PZD_SIM_INLINE static inline __attribute__((always_inline))
#else
#define PZD_SIM_INLINE static inline
#endif

/* int(x) of numba (truncation to int64): NaN and values outside int64's range give
 * INT64_MIN (x86's cvttsd2si, what the numba kernels compute). */
PZD_SIM_INLINE int64_t pzd_trunc_i64(double x)
{
    if (x >= -9223372036854775808.0 && x < 9223372036854775808.0) {
        return (int64_t)x;
    }
    return INT64_MIN;
}

/* --- forces (piezodob.plants.forces) ------------------------------------------------- */
PZD_SIM_INLINE double pzd_force_switched(double t, double mag, double t_on, double t_off,
                                        double rise)
{
    if (t < t_on) {
        return 0.0;
    }
    if (rise > 0.0) {
        double s = 1.0;
        if (t < t_on + rise) {
            s = 0.5 * (1.0 - cos(PZD_PI_D * (t - t_on) / rise));
        }
        if (t >= t_off) {
            double tau = t - t_off;
            s = tau < rise ? 0.5 * (1.0 + cos(PZD_PI_D * tau / rise)) : 0.0;
        }
        return mag * s;
    }
    if (t >= t_off) {
        return 0.0;
    }
    return mag;
}

PZD_SIM_INLINE double pzd_force_sine(double t, double amp, double freq, double phase,
                                    double offset, double t_on, double t_off)
{
    if (t < t_on || t >= t_off) {
        return 0.0;
    }
    return offset + amp * sin(2.0 * PZD_PI_D * freq * t + phase);
}

PZD_SIM_INLINE double pzd_force_contact(double x, double xdot, double wall, double stiffness,
                                       double damping)
{
    double f;
    if (x <= wall) {
        return 0.0;
    }
    f = stiffness * (x - wall) + damping * xdot;
    return f > 0.0 ? f : 0.0;
}

/* The sum of the n_rows rows of the force table tab (rows of PZD_FORCE_TABLE_WIDTH:
 * kind, p0 .. p6), added in order from 0.0; NaN for a row of an unknown kind. */
PZD_SIM_INLINE double pzd_force_eval(const double *tab, int64_t n_rows, double t, double x,
                                    double xdot)
{
    double total = 0.0;
    int64_t i;
    for (i = 0; i < n_rows; ++i) {
        const double *r = tab + i * PZD_FORCE_TABLE_WIDTH;
        int64_t kind = pzd_trunc_i64(r[0]);
        if (kind == PZD_FORCE_ZERO) {
            continue;
        }
        if (kind == PZD_FORCE_SWITCHED) {
            total += pzd_force_switched(t, r[1], r[2], r[3], r[4]);
        } else if (kind == PZD_FORCE_SINE) {
            total += pzd_force_sine(t, r[1], r[2], r[3], r[4], r[5], r[6]);
        } else if (kind == PZD_FORCE_CONTACT) {
            total += pzd_force_contact(x, xdot, r[1], r[2], r[3]);
        } else {
            return NAN;
        }
    }
    return total;
}

/* --- the plant (piezodob.plants.piezo) ----------------------------------------------- */
#define PZD_PZ_CREEP PZD_PIEZO_PARAMS_SIZE  /* first creep mode in the plant array */
#define PZD_PS_CREEP PZD_PIEZO_STATE_SIZE   /* first creep lag in the state */

/* f_2 = k2 (x1 - x2) + c2 (x1' - x2') */
PZD_SIM_INLINE double pzd_mode2_force(double k2, double c2, double x1, double v1, double x2,
                                     double v2)
{
    return k2 * (x1 - x2) + c2 * (v1 - v2);
}

/* X_s = x_h + sum_k c_k (z_k - w_k x_h) over n creep modes */
PZD_SIM_INLINE double pzd_static_position_n(double x_h, const double *s, const double *pp,
                                            int64_t n)
{
    double x = x_h;
    int64_t i;
    for (i = 0; i < n; ++i) {
        const double *mode = pp + PZD_PZ_CREEP + PZD_CREEP_MODE_SIZE * i;
        x += mode[PZD_CREEP_MODE_C] * (s[PZD_PS_CREEP + i] - mode[PZD_CREEP_MODE_W] * x_h);
    }
    return x;
}

/* the same over the pp[n_creep] modes (static_position_at) */
PZD_SIM_INLINE double pzd_static_position_at(double x_h, const double *s, const double *pp)
{
    return pzd_static_position_n(x_h, s, pp, pzd_trunc_i64(pp[PZD_PIEZO_PARAMS_N_CREEP]));
}

/* E[i, q] = exp(-(q dt / 2) / tau_i), q = 0 .. 2 n_sub, into out (n_creep, 2 n_sub + 1) */
PZD_SIM_INLINE void pzd_creep_decay_table(const double *pp, double dt, int64_t n_sub,
                                         double *out)
{
    int64_t n = pzd_trunc_i64(pp[PZD_PIEZO_PARAMS_N_CREEP]);
    int64_t nq = 2 * n_sub + 1;
    double half = 0.5 * dt;
    int64_t i, q;
    for (i = 0; i < n; ++i) {
        double inv_tau = pp[PZD_PZ_CREEP + PZD_CREEP_MODE_SIZE * i + PZD_CREEP_MODE_INV_TAU];
        for (q = 0; q < nq; ++q) {
            out[i * nq + q] = exp(-((double)q * half) * inv_tau);
        }
    }
}

/* out[q] = x_h + sum_i c_i (x_h + (z_i - x_h) E[i, q] - w_i x_h), q < nq; e (n, nq) */
PZD_SIM_INLINE void pzd_static_positions(double x_h, const double *s, const double *pp,
                                        const double *e, int64_t n, int64_t nq, double *out)
{
    int64_t i, q;
    for (q = 0; q < nq; ++q) {
        out[q] = x_h;
    }
    for (i = 0; i < n; ++i) {
        const double *mode = pp + PZD_PZ_CREEP + PZD_CREEP_MODE_SIZE * i;
        const double ci = mode[PZD_CREEP_MODE_C];
        const double wx = mode[PZD_CREEP_MODE_W] * x_h;
        const double dz = s[PZD_PS_CREEP + i] - x_h;
        const double *ei = e + i * nq;
        for (q = 0; q < nq; ++q) {
            out[q] += ci * (x_h + dz * ei[q] - wx);
        }
    }
}

/* the creep lags to the period's end (q = nq - 1) */
PZD_SIM_INLINE void pzd_creep_advance(double x_h, double *s, const double *e, int64_t n,
                                     int64_t nq)
{
    int64_t i;
    for (i = 0; i < n; ++i) {
        s[PZD_PS_CREEP + i] = x_h + (s[PZD_PS_CREEP + i] - x_h) * e[i * nq + nq - 1];
    }
}

/* Scalar mechanical derivatives d[0..4) = (x1', v1', x2', v2') for static position x_s;
 * returns f_ext. */
PZD_SIM_INLINE double pzd_piezo_mech(double t, double x1, double v1, double x2, double v2,
                                    double x_s, double m, double c, double k, int has2,
                                    double m2, double c2, double k2, const double *tab,
                                    int64_t n_rows, double *d)
{
    double f_ext = pzd_force_eval(tab, n_rows, t, x1, v1);
    double f = k * x_s - f_ext - c * v1 - k * x1;
    d[0] = v1;
    if (has2) {
        double f2 = pzd_mode2_force(k2, c2, x1, v1, x2, v2);
        f -= f2;
        d[1] = f / m;
        d[2] = v2;
        d[3] = f2 / m2;
    } else {
        d[1] = f / m;
        d[2] = 0.0;
        d[3] = 0.0;
    }
    return f_ext;
}

/* d s[0:4] / dt into out[0:4]; returns the external force */
PZD_SIM_INLINE double pzd_piezo_rhs(double t, const double *s, double x_s, const double *pp,
                                   const double *tab, int64_t n_rows, double *out)
{
    return pzd_piezo_mech(t, s[PZD_PIEZO_STATE_X1], s[PZD_PIEZO_STATE_V1],
                          s[PZD_PIEZO_STATE_X2], s[PZD_PIEZO_STATE_V2], x_s,
                          pp[PZD_PIEZO_PARAMS_M], pp[PZD_PIEZO_PARAMS_C],
                          pp[PZD_PIEZO_PARAMS_K], pp[PZD_PIEZO_PARAMS_HAS2] > 0.0,
                          pp[PZD_PIEZO_PARAMS_M2], pp[PZD_PIEZO_PARAMS_C2],
                          pp[PZD_PIEZO_PARAMS_K2], tab, n_rows, out);
}

/* n_sub classical RK4 steps of s[0:4] over one period from t; xs[0 .. 2 n_sub] the
 * static positions at the stage offsets (pzd_static_positions). */
PZD_SIM_INLINE void pzd_rk4_period(double t, double dt, int64_t n_sub, double *s,
                                  const double *xs, const double *pp, const double *tab,
                                  int64_t n_rows)
{
    const double m = pp[PZD_PIEZO_PARAMS_M];
    const double c = pp[PZD_PIEZO_PARAMS_C];
    const double k = pp[PZD_PIEZO_PARAMS_K];
    const int has2 = pp[PZD_PIEZO_PARAMS_HAS2] > 0.0;
    const double m2 = pp[PZD_PIEZO_PARAMS_M2];
    const double c2 = pp[PZD_PIEZO_PARAMS_C2];
    const double k2 = pp[PZD_PIEZO_PARAMS_K2];
    double x1 = s[PZD_PIEZO_STATE_X1];
    double v1 = s[PZD_PIEZO_STATE_V1];
    double x2 = s[PZD_PIEZO_STATE_X2];
    double v2 = s[PZD_PIEZO_STATE_V2];
    const double hh = 0.5 * dt;
    const double h6 = dt / 6.0;
    double d1[4], d2[4], d3[4], d4[4];
    int64_t j;
    for (j = 0; j < n_sub; ++j) { /* without a second mode x2, v2 have zero derivative */
        double tj = t + (double)j * dt;
        pzd_piezo_mech(tj, x1, v1, x2, v2, xs[2 * j], m, c, k, has2, m2, c2, k2, tab, n_rows,
                       d1);
        pzd_piezo_mech(tj + hh, x1 + hh * d1[0], v1 + hh * d1[1], x2 + hh * d1[2],
                       v2 + hh * d1[3], xs[2 * j + 1], m, c, k, has2, m2, c2, k2, tab,
                       n_rows, d2);
        pzd_piezo_mech(tj + hh, x1 + hh * d2[0], v1 + hh * d2[1], x2 + hh * d2[2],
                       v2 + hh * d2[3], xs[2 * j + 1], m, c, k, has2, m2, c2, k2, tab,
                       n_rows, d3);
        pzd_piezo_mech(tj + dt, x1 + dt * d3[0], v1 + dt * d3[1], x2 + dt * d3[2],
                       v2 + dt * d3[3], xs[2 * j + 2], m, c, k, has2, m2, c2, k2, tab,
                       n_rows, d4);
        x1 = x1 + h6 * (d1[0] + 2.0 * d2[0] + 2.0 * d3[0] + d4[0]);
        v1 = v1 + h6 * (d1[1] + 2.0 * d2[1] + 2.0 * d3[1] + d4[1]);
        if (has2) {
            x2 = x2 + h6 * (d1[2] + 2.0 * d2[2] + 2.0 * d3[2] + d4[2]);
            v2 = v2 + h6 * (d1[3] + 2.0 * d2[3] + 2.0 * d3[3] + d4[3]);
        }
    }
    s[PZD_PIEZO_STATE_X1] = x1;
    s[PZD_PIEZO_STATE_V1] = v1;
    s[PZD_PIEZO_STATE_X2] = x2;
    s[PZD_PIEZO_STATE_V2] = v2;
}

/* --- the exact period (piezodob.plants.piezo_exact) ---------------------------------- */

/* The quadratic f0 + f1 tau + f2 tau^2 through (0, fa), (Ts/2, fb), (Ts, fc). */
PZD_SIM_INLINE void pzd_force_quadratic(double fa, double fb, double fc, double Ts,
                                       double *f0, double *f1, double *f2)
{
    *f0 = fa;
    *f1 = (-3.0 * fa + 4.0 * fb - fc) / Ts;
    *f2 = 2.0 * (fa - 2.0 * fb + fc) / (Ts * Ts);
}

/* s over one period, exactly: M (nm, nm + n + 4) row-major, nm 4 (second mode) or 2
 * (s[2], s[3] untouched), e (n,) the creep decay factors. */
PZD_SIM_INLINE void pzd_advance_exact(const double *M, int64_t nm, const double *e, int64_t n,
                                     double *s, double x_h, double f0, double f1, double f2)
{
    const int64_t w = nm + n + 4; /* M's row length */
    const int64_t b = nm + n;
    int64_t i;
    if (nm == 4) {
        const double *M0 = M, *M1 = M + w, *M2 = M + 2 * w, *M3 = M + 3 * w;
        double x1 = s[PZD_PIEZO_STATE_X1];
        double v1 = s[PZD_PIEZO_STATE_V1];
        double x2 = s[PZD_PIEZO_STATE_X2];
        double v2 = s[PZD_PIEZO_STATE_V2];
        double r0 = M0[0] * x1 + M0[1] * v1 + M0[2] * x2 + M0[3] * v2;
        double r1 = M1[0] * x1 + M1[1] * v1 + M1[2] * x2 + M1[3] * v2;
        double r2 = M2[0] * x1 + M2[1] * v1 + M2[2] * x2 + M2[3] * v2;
        double r3 = M3[0] * x1 + M3[1] * v1 + M3[2] * x2 + M3[3] * v2;
        for (i = 0; i < n; ++i) {
            double zi = s[PZD_PS_CREEP + i];
            r0 += M0[4 + i] * zi;
            r1 += M1[4 + i] * zi;
            r2 += M2[4 + i] * zi;
            r3 += M3[4 + i] * zi;
        }
        r0 += M0[b] * x_h + M0[b + 1] * f0 + M0[b + 2] * f1 + M0[b + 3] * f2;
        r1 += M1[b] * x_h + M1[b + 1] * f0 + M1[b + 2] * f1 + M1[b + 3] * f2;
        r2 += M2[b] * x_h + M2[b + 1] * f0 + M2[b + 2] * f1 + M2[b + 3] * f2;
        r3 += M3[b] * x_h + M3[b + 1] * f0 + M3[b + 2] * f1 + M3[b + 3] * f2;
        s[PZD_PIEZO_STATE_X1] = r0;
        s[PZD_PIEZO_STATE_V1] = r1;
        s[PZD_PIEZO_STATE_X2] = r2;
        s[PZD_PIEZO_STATE_V2] = r3;
    } else {
        const double *M0 = M, *M1 = M + w;
        double x1 = s[PZD_PIEZO_STATE_X1];
        double v1 = s[PZD_PIEZO_STATE_V1];
        double r0 = M0[0] * x1 + M0[1] * v1;
        double r1 = M1[0] * x1 + M1[1] * v1;
        for (i = 0; i < n; ++i) {
            double zi = s[PZD_PS_CREEP + i];
            r0 += M0[2 + i] * zi;
            r1 += M1[2 + i] * zi;
        }
        r0 += M0[b] * x_h + M0[b + 1] * f0 + M0[b + 2] * f1 + M0[b + 3] * f2;
        r1 += M1[b] * x_h + M1[b + 1] * f0 + M1[b + 2] * f1 + M1[b + 3] * f2;
        s[PZD_PIEZO_STATE_X1] = r0;
        s[PZD_PIEZO_STATE_V1] = r1;
    }
    for (i = 0; i < n; ++i) {
        s[PZD_PS_CREEP + i] = x_h + (s[PZD_PS_CREEP + i] - x_h) * e[i];
    }
}

/* --- the true hysteresis ------------------------------------------------------------- */

/* Advance the truth along the jump v_prev -> v_new (hv in place: [h, PI play states])
 * and return x_h(v_new): the packed PI chain tq when n_tq > 0, else Bouc-Wen (bwp). */
PZD_SIM_INLINE double pzd_truth_advance(double *hv, double v_prev, double v_new,
                                       const double *bwp, const double *tq, int64_t n_tq)
{
    double h;
    if (n_tq > 0) {
        return pzd_chain_step(v_new, hv + 1, tq);
    }
    h = pzd_bw_advance(hv[0], v_prev, v_new, bwp);
    hv[0] = h;
    return pzd_bw_position(v_new, h, bwp);
}

#endif
