/* pzd_creep.h: linear creep, a bank of first-order lags (C99).
 *
 * The creep model on its own (parameter block CreepParams.as_array()), the kernels
 * behind piezodob/hysteresis/creep.py, whose docstring describes the model (written
 * to give the bits of the numba engine they replaced, 02428a8).  Engine only (double).
 *
 * No function checks its arguments (the bindings do: n from the block must be a whole
 * number >= 0 with the block and the states long enough).  IEEE divisions (a tau of 0,
 * which CreepParams refuses, would give inf or NaN).
 *
 * --- CreepParams.as_array() block p: [n, t_ref, tau_0..tau_{n-1}, c_0.., w_0..]
 *     (offsets PZD_CREEP_N, PZD_CREEP_T_REF, PZD_CREEP_HEADER)
 *   int64_t pzd_creep_n(p)                 n = (int64_t)p[PZD_CREEP_N] (truncated, as int())
 *   void    pzd_creep_step(z, u, dt, p)    lags z[0..n-1] advanced over dt, u held:
 *                                          z_k += (1 - e^{-dt/tau_k}) (u - z_k)
 *   double  pzd_creep_output(z, u, p)      x = u + sum_k c_k (z_k - w_k u)
 *   void    pzd_creep_apply(u, N, dt, z, p, x)
 *                                          x[k] = output(z, u[k]) then step(z, u[k], dt);
 *                                          z holds the states at N dt at the end
 *                                          (the gains 1 - e^{-dt/tau_k} computed once)
 *
 * The same lags in the plant's arrays (plants/piezo.py: static_position_at,
 * creep_decay_table, static_positions, creep_advance) are in pzd_piezo.h.
 */
#ifndef PZD_CREEP_H
#define PZD_CREEP_H

#include <math.h>
#include <stdint.h>

#include "pzd_common.h"
#include "pzd_layouts.h"

/* ---- CreepParams.as_array() ------------------------------------------------------ */

static inline int64_t pzd_creep_n(const double *p) { return (int64_t)p[PZD_CREEP_N]; }

static inline void pzd_creep_step(double *z, double u, double dt, const double *p)
{
    int64_t n = pzd_creep_n(p);
    int64_t k;
    for (k = 0; k < n; ++k) {
        double tau = p[PZD_CREEP_HEADER + k];
        z[k] += -expm1(-dt / tau) * (u - z[k]);
    }
}

static inline double pzd_creep_output(const double *z, double u, const double *p)
{
    int64_t n = pzd_creep_n(p);
    double x = u;
    int64_t k;
    for (k = 0; k < n; ++k) {
        x += p[PZD_CREEP_HEADER + n + k] * (z[k] - p[PZD_CREEP_HEADER + 2 * n + k] * u);
    }
    return x;
}

/* the lags' gains 1 - e^{-dt/tau_k} are the same at every sample: computed once (the
 * same values as creep_step's, so the results are too) when n <= PZD_CREEP_HOIST */
#define PZD_CREEP_HOIST 64

static inline void pzd_creep_apply(const double *u, int64_t N, double dt, double *z,
                                   const double *p, double *x)
{
    int64_t n = pzd_creep_n(p);
    int64_t k, i;
    if (n <= PZD_CREEP_HOIST) {
        double g[PZD_CREEP_HOIST];
        const double *c = p + PZD_CREEP_HEADER + n;
        const double *w = p + PZD_CREEP_HEADER + 2 * n;
        for (i = 0; i < n; ++i) {
            g[i] = -expm1(-dt / p[PZD_CREEP_HEADER + i]);
        }
        for (k = 0; k < N; ++k) {
            double uk = u[k];
            double xk = uk;
            for (i = 0; i < n; ++i) {
                xk += c[i] * (z[i] - w[i] * uk);
            }
            x[k] = xk;
            for (i = 0; i < n; ++i) {
                z[i] += g[i] * (uk - z[i]);
            }
        }
        return;
    }
    for (k = 0; k < N; ++k) {
        x[k] = pzd_creep_output(z, u[k], p);
        pzd_creep_step(z, u[k], dt, p);
    }
}

#endif
