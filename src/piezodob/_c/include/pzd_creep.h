/* pzd_creep.h: linear creep, a bank of first-order lags (C99).
 *
 * The port of the numba kernels of piezodob/hysteresis/creep.py (the creep model on
 * its own, parameter block CreepParams.as_array()) and of the creep parts of the
 * plant tick in piezodob/plants/piezo.py (the same lags in the plant's array, modes of
 * CREEP_MODE after the PIEZO_PARAMS head, lags after the PIEZO_STATE head of the
 * continuous state).  Same arithmetic in the same order as numba: bit-identical.
 * The model is described in creep.py's docstring.  Engine only (double).
 *
 * No function checks its arguments (the bindings do: n from the block must be a whole
 * number >= 0 with the block and the states long enough).  IEEE divisions.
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
 *
 * --- the plant's arrays: pp = PiezoActuator.params_array() (n = pp[N_CREEP] modes of
 *     [inv_tau, c, w] from PZD_PIEZO_PARAMS_SIZE on), s = the continuous state (lag k
 *     at s[PZD_PIEZO_STATE_SIZE + k]), e = the decay table, row-major n x nq
 *   int64_t pzd_creep_plant_n(pp)          (int64_t)pp[PZD_PIEZO_PARAMS_N_CREEP]
 *   double  pzd_creep_plant_static_position(x_h, s, pp)
 *                                          X_s = x_h + sum_k c_k (z_k - w_k x_h)
 *                                          (piezo.py static_position_at)
 *   double  pzd_creep_plant_decay(inv_tau, q, half)
 *                                          exp(-(q half) inv_tau), one entry of the table
 *   void    pzd_creep_plant_decay_table(pp, dt, n_sub, e)
 *                                          e[i nq + q] = exp(-(q dt/2)/tau_i),
 *                                          nq = 2 n_sub + 1 (piezo.py creep_decay_table)
 *   void    pzd_creep_plant_static_positions(x_h, s, pp, e, n, nq, out)
 *                                          out[q] = x_h + sum_i c_i (x_h + (z_i - x_h)
 *                                          e[i,q] - w_i x_h) (piezo.py static_positions)
 *   void    pzd_creep_plant_advance(x_h, s, e, n, nq)
 *                                          z_i = x_h + (z_i - x_h) e[i, nq-1]
 *                                          (piezo.py creep_advance)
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

static inline void pzd_creep_apply(const double *u, int64_t N, double dt, double *z,
                                   const double *p, double *x)
{
    int64_t k;
    for (k = 0; k < N; ++k) {
        x[k] = pzd_creep_output(z, u[k], p);
        pzd_creep_step(z, u[k], dt, p);
    }
}

/* ---- the plant's arrays (plants/piezo.py) ---------------------------------------- */

static inline int64_t pzd_creep_plant_n(const double *pp)
{
    return (int64_t)pp[PZD_PIEZO_PARAMS_N_CREEP];
}

static inline double pzd_creep_plant_static_position(double x_h, const double *s,
                                                     const double *pp)
{
    double x = x_h;
    int64_t n = pzd_creep_plant_n(pp);
    int64_t i;
    for (i = 0; i < n; ++i) {
        int64_t j = PZD_PIEZO_PARAMS_SIZE + PZD_CREEP_MODE_SIZE * i;
        x += pp[j + PZD_CREEP_MODE_C] * (s[PZD_PIEZO_STATE_SIZE + i]
                                         - pp[j + PZD_CREEP_MODE_W] * x_h);
    }
    return x;
}

static inline double pzd_creep_plant_decay(double inv_tau, int64_t q, double half)
{
    return exp(-((double)q * half) * inv_tau);
}

static inline void pzd_creep_plant_decay_table(const double *pp, double dt, int64_t n_sub,
                                               double *e)
{
    int64_t n = pzd_creep_plant_n(pp);
    int64_t nq = 2 * n_sub + 1;
    double half = 0.5 * dt;
    int64_t i, q;
    for (i = 0; i < n; ++i) {
        double inv_tau = pp[PZD_PIEZO_PARAMS_SIZE + PZD_CREEP_MODE_SIZE * i
                            + PZD_CREEP_MODE_INV_TAU];
        for (q = 0; q < nq; ++q) {
            e[i * nq + q] = pzd_creep_plant_decay(inv_tau, q, half);
        }
    }
}

static inline void pzd_creep_plant_static_positions(double x_h, const double *s,
                                                    const double *pp, const double *e,
                                                    int64_t n, int64_t nq, double *out)
{
    int64_t i, q;
    for (q = 0; q < nq; ++q) {
        out[q] = x_h;
    }
    for (i = 0; i < n; ++i) {
        int64_t j = PZD_PIEZO_PARAMS_SIZE + PZD_CREEP_MODE_SIZE * i;
        double ci = pp[j + PZD_CREEP_MODE_C];
        double wx = pp[j + PZD_CREEP_MODE_W] * x_h;
        double dz = s[PZD_PIEZO_STATE_SIZE + i] - x_h;
        for (q = 0; q < nq; ++q) {
            out[q] += ci * (x_h + dz * e[i * nq + q] - wx);
        }
    }
}

static inline void pzd_creep_plant_advance(double x_h, double *s, const double *e, int64_t n,
                                           int64_t nq)
{
    int64_t qe = nq - 1;
    int64_t i;
    for (i = 0; i < n; ++i) {
        s[PZD_PIEZO_STATE_SIZE + i] = x_h + (s[PZD_PIEZO_STATE_SIZE + i] - x_h) * e[i * nq + qe];
    }
}

#endif
