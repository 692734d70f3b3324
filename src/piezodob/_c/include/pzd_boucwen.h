/* pzd_boucwen.h: the Bouc–Wen "truth" hysteresis of the simulated bench (C99).
 *
 * The kernels behind piezodob/hysteresis/boucwen.py, whose docstring describes the
 * model and its exact update; IEEE double, no contraction (the build's
 * -ffp-contract=off), written to give the bits of the numba engine they replaced
 * (02428a8).  Engine only (double; not part of the exported code).
 *
 * The parameter block p is BoucWenParams.as_array(): PZD_BOUC_WEN_PARAMS_SIZE doubles,
 * read through the PZD_BOUC_WEN_PARAMS_* offsets of pzd_layouts.h.  No function checks
 * its arguments (the bindings do, before the loops); every division is IEEE (a zero
 * divisor gives inf or NaN).
 *
 *   double pzd_bw_f_poly(xi, a, s)       f(xi) = xi + a xi^2 - (s/3) xi^3
 *   double pzd_bw_f_slope(xi, a, s)      f'(xi) = 1 + 2 a xi - s xi^2
 *   double pzd_bw_f_ext(xi, a, s, lo, hi)
 *                                        F: f on [lo, hi], its tangents outside
 *   double pzd_bw_relax(h, sA, lam, u)   h after a distance u >= 0 of dh/du = sA - lam h
 *   double pzd_bw_advance(h, v_prev, v_new, p)
 *                                        Bouc–Wen state h [m] after the input moves
 *                                        monotonically from v_prev to v_new [V]
 *   double pzd_bw_position(v, h, p)      static position x = g(d_p v - h) [m]
 *   double pzd_bw_step(&h, v_prev, v_new, p)
 *                                        the plant's truth step: h <- advance, returns
 *                                        position(v_new, h) (truth_advance's BW branch)
 *   void   pzd_bw_apply(v, n, h0, p, x, hs)
 *                                        bw_apply along n samples: hs[0] = h0, hs[k] the
 *                                        state after v[k-1] -> v[k], x[k] the position
 *   void   pzd_bw_position_many(v, h, n, p, out)
 *                                        out[i] = position(v[i], h[i])
 *
 * Variants (not the default, for measurement only: benchmarks/bench_c_truth.py builds
 * them): -DPZD_BW_ONE_EXP makes pzd_bw_relax compute 1 - e from its one exp instead of
 * calling expm1 as well (the lead); -DPZD_BW_ONE_EXPM1 calls expm1 alone,
 * h + (e^{-lam u} - 1)(h - sA/lam).  Both change the last bits of the results.
 */
#ifndef PZD_BOUCWEN_H
#define PZD_BOUCWEN_H

#include <math.h>
#include <stdint.h>

#include "pzd_common.h"
#include "pzd_layouts.h"

/* f(xi) = xi + a xi^2 - (s/3) xi^3, evaluated as numba does: (xi + (a xi) xi) -
 * (((s/3) xi) xi) xi */
static inline double pzd_bw_f_poly(double xi, double a, double s)
{
    return xi + a * xi * xi - (s / 3.0) * xi * xi * xi;
}

/* f'(xi) = 1 + 2 a xi - s xi^2 */
static inline double pzd_bw_f_slope(double xi, double a, double s)
{
    return 1.0 + 2.0 * a * xi - s * xi * xi;
}

/* F(xi): f on [lo, hi], continued by its tangent lines outside (C^1); a NaN xi falls
 * through to f (NaN) */
static inline double pzd_bw_f_ext(double xi, double a, double s, double lo, double hi)
{
    if (xi < lo) {
        return pzd_bw_f_poly(lo, a, s) + pzd_bw_f_slope(lo, a, s) * (xi - lo);
    }
    if (xi > hi) {
        return pzd_bw_f_poly(hi, a, s) + pzd_bw_f_slope(hi, a, s) * (xi - hi);
    }
    return pzd_bw_f_poly(xi, a, s);
}

/* Exact solution of dh/du = sA - lam h after a distance u >= 0:
 * h e^{-lam u} + sA (1 - e^{-lam u}) / lam  (h + sA u when lam == 0). */
PZD_HOT double pzd_bw_relax(double h, double sA, double lam, double u)
{
    double e;
    if (lam == 0.0) {
        return h + sA * u;
    }
#if defined(PZD_BW_ONE_EXPM1)
    e = expm1(-lam * u); /* e^{-lam u} - 1 */
    return h + e * (h - sA / lam);
#else
    e = exp(-lam * u);
#ifdef PZD_BW_ONE_EXP
    return h * e + sA * ((1.0 - e) / lam);
#else
    return h * e + sA * (-expm1(-lam * u) / lam);
#endif
#endif
}

/* Bouc–Wen state after the input moves monotonically from v_prev to v_new (exact for
 * any monotone path): h moving towards 0 relaxes at beta - gamma until it reaches 0 (the
 * segment is split there), then away from 0 at beta + gamma.  dv == 0 returns h
 * unchanged; a NaN input gives NaN. */
PZD_HOT double pzd_bw_advance(double h, double v_prev, double v_new, const double *p)
{
    double dv = v_new - v_prev;
    double s, u, A, beta, gamma;
    if (dv == 0.0) {
        return h;
    }
    s = dv > 0.0 ? 1.0 : -1.0;
    u = fabs(dv);
    A = p[PZD_BOUC_WEN_PARAMS_A];
    beta = p[PZD_BOUC_WEN_PARAMS_BETA];
    gamma = p[PZD_BOUC_WEN_PARAMS_GAMMA];
    if (h * s < 0.0) {
        /* moving towards h = 0: rate lam = beta - gamma >= 0 */
        double lam = beta - gamma;
        double ah = fabs(h);
        double u0;
        if (lam == 0.0) {
            u0 = ah / A;
        } else {
            double q = lam * ah / A;
            /* u <= u0 for sure without log1p: log1p(q) >= 2q/(2 + q) for q >= 0, and the
             * factor 1 - 1e-7 covers every rounding (log1p's 1 ulp, the division, this
             * test's products) with q kept normal, so the test implies u < u0 as numba
             * computes it and the result is the same; NaN, inf, q <= 0 fall through, and
             * so does lam < 0 (with A < 0, q > 0 while numba's u0 < 0: no shortcut) */
            if (lam > 0.0 && q > 1e-290 && u * lam * (2.0 + q) < 2.0 * q * 0.9999999) {
                return pzd_bw_relax(h, s * A, lam, u);
            }
            u0 = log1p(q) / lam;
        }
        if (u <= u0) {
            return pzd_bw_relax(h, s * A, lam, u);
        }
        u -= u0;
        h = 0.0;
    }
    /* moving away from (or starting at) h = 0: rate beta + gamma > 0 */
    return pzd_bw_relax(h, s * A, beta + gamma, u);
}

/* Static position x = g(d_p v - h) = R (F(xi) - F(xi_0)) [m], xi = (d_p v - h - y_c)/R */
PZD_HOT double pzd_bw_position(double v, double h, const double *p)
{
    double y = p[PZD_BOUC_WEN_PARAMS_D_P] * v - h;
    double R = p[PZD_BOUC_WEN_PARAMS_R];
    double xi = (y - p[PZD_BOUC_WEN_PARAMS_Y_C]) / R;
    double f = pzd_bw_f_ext(xi, p[PZD_BOUC_WEN_PARAMS_ASYMMETRY],
                            p[PZD_BOUC_WEN_PARAMS_SATURATION], p[PZD_BOUC_WEN_PARAMS_XI_LO],
                            p[PZD_BOUC_WEN_PARAMS_XI_HI]);
    return R * (f - p[PZD_BOUC_WEN_PARAMS_G_OFFSET]);
}

/* The truth's step of the plant tick (the Bouc–Wen branch of plants/piezo.py's
 * truth_advance): *h advanced along v_prev -> v_new, returns x_h = position(v_new, *h). */
static inline double pzd_bw_step(double *h, double v_prev, double v_new, const double *p)
{
    double hn = pzd_bw_advance(*h, v_prev, v_new, p);
    *h = hn;
    return pzd_bw_position(v_new, hn, p);
}

/* bw_apply: n samples of v (taken monotone between samples) from state h0 at v[0];
 * writes the positions x[0..n-1] and states hs[0..n-1] (hs[0] = h0, hs[n-1] final). */
static inline void pzd_bw_apply(const double *v, int64_t n, double h0, const double *p,
                                double *x, double *hs)
{
    double h = h0;
    int64_t k;
    for (k = 0; k < n; ++k) {
        if (k > 0) {
            h = pzd_bw_advance(h, v[k - 1], v[k], p);
        }
        hs[k] = h;
        x[k] = pzd_bw_position(v[k], h, p);
    }
}

/* out[i] = position(v[i], h[i]) for i < n */
static inline void pzd_bw_position_many(const double *v, const double *h, int64_t n,
                                        const double *p, double *out)
{
    int64_t i;
    for (i = 0; i < n; ++i) {
        out[i] = pzd_bw_position(v[i], h[i], p);
    }
}

#endif
