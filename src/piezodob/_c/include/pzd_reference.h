/* pzd_reference.h: reference trajectories evaluated at the tick times (C99).
 *
 * pzd_multisine: x_d(t) = offset + sum_i a_i sin(w_i t + phi_i) and its first two
 * derivatives, written into out[3 n] as rows (value, velocity, acceleration) per
 * sample: out[3 k + 0] = x_d(t_k), out[3 k + 1] = x_d'(t_k), out[3 k + 2] = x_d''(t_k).
 *
 * The operations, in this order: arg = w_i t + phi_i; s = sin(arg), c = cos(arg); the
 * three sums start at +0.0 and add the terms i = 0 .. m-1 in order (the value's offset
 * is added last), with the coefficients a_i, a_i w_i and a_i (w_i w_i) formed first:
 *   value = offset + sum_i a_i s_i, velocity = sum_i (a_i w_i) c_i,
 *   acceleration = -(sum_i (a_i (w_i w_i)) s_i).
 * With one component and the same sin/cos that is numpy's closed form offset +
 * sin(outer(t, w) + phi) @ a ... bit for bit (a zero product summed to +0.0 as its
 * matrix product does); with several, numpy's BLAS may sum in another order, and
 * numpy's own SIMD sin/cos (AVX-512 builds) may differ from libm's by an ulp. */
#ifndef PZD_REFERENCE_H
#define PZD_REFERENCE_H

#include "pzd_common.h"

static inline void pzd_multisine(const double *t, int64_t n, double offset, const double *a,
                                 const double *w, const double *ph, int64_t m, double *out)
{
    int64_t k, i;
    for (k = 0; k < n; ++k) {
        double x = 0.0, v = 0.0, acc = 0.0;
        for (i = 0; i < m; ++i) {
            double arg = t[k] * w[i] + ph[i];
            double s = sin(arg), c = cos(arg);
            double av = a[i] * w[i], aa = a[i] * (w[i] * w[i]);
            x = x + a[i] * s;
            v = v + av * c;
            acc = acc + aa * s;
        }
        out[3 * k + 0] = offset + x;
        out[3 * k + 1] = v;
        out[3 * k + 2] = -acc;
    }
}

#endif
