/* pzd_play.h: the play (backlash) operator and the play chain every play-based
 * hysteresis model uses (C99, PZD_REAL-generic).  The one source of
 * piezodob.hysteresis.play's kernels: the engine inlines it (PZD_REAL double,
 * bit-identical to the numba kernels it replaces) and export-c ships it in the
 * controllers' C (also with -DPZD_REAL=float, clean under -std=c99 -Wall -Wextra
 * -Wpedantic -Wdouble-promotion -Wconversion -Wfloat-equal -Wshadow).
 *
 * Play operator of threshold r >= 0, state z:  z <- max(v - r, min(v + r, z)),
 * max/min with Python's semantics (pzd_max/pzd_min of pzd_common.h).
 *
 * The chain (module docstring of piezodob.hysteresis.play):
 *     y = c_out + S_post[ sum_i w_i F_{r_i}[ S_pre[x - c_in] ] ],
 * S_pre, S_post dead-zone superpositions (identity when empty).
 *
 * Packed chain vector q (piezodob.hysteresis.play.pack_chain), counts stored as reals:
 *     q[0] c_in, q[1] c_out, q[2] n_pre, q[3] n_play, q[4] n_post,
 *     q[5 ..]  pre_d[n_pre], pre_g[n_pre], r[n_play], w[n_play],
 *              post_d[n_post], post_g[n_post]
 * length 5 + 2 (n_pre + n_play + n_post) (pzd_packed_length).  A chain at an offset
 * qo of a larger vector is the chain at q + qo (numba's packed_chain_step_at(x, z, zo,
 * q, qo) is pzd_chain_step(x, z + zo, q + qo)).
 *
 * Functions (all static inline):
 *   pzd_play(v, n, r, z0, out)              play_kernel: F_r[v] from state z0, returns z
 *   pzd_deadzone_dg(x, d, g, n)             deadzone_eval: sum_i g_i D_{d_i}(x)
 *   pzd_deadzone(x, q, i, n)                _deadzone_at: d = q[i..i+n), g = q[i+n..i+2n)
 *   pzd_chain_unpack(q)                     a pzd_chain view of a packed vector
 *   pzd_chain_eval(c, x, z)                 chain_step on a view; z[0..n_play) in place
 *   pzd_chain_step(x, z, q)                 packed_chain_step(_at): one sample, packed
 *   pzd_chain_apply(c, x, n, z, out)        chain_apply: n samples; z ends final
 *   pzd_operator_outputs(v, n, r, m, z, out) operator_outputs: out[k*m+i] = F_{r_i}[v](k)
 *   pzd_state_map(w, n, z, shift, out)      state_map(_at): Kuhnen's state map
 */
#ifndef PZD_PLAY_H
#define PZD_PLAY_H

#include "pzd_common.h"

/* pzd_operator_outputs runs two operators at a time in SSE2 where it is there (the
 * engine's double build on x86-64; -DPZD_NO_SIMD for the plain loop): maxpd/minpd are
 * exactly pzd_max/pzd_min with the operands swapped (x > y ? x : y and x < y ? x : y,
 * NaNs and signed zeros included), so the results are the same bits. */
#if defined(__SSE2__) && !PZD_SINGLE && !defined(PZD_NO_SIMD)
#include <emmintrin.h>
#define PZD_PLAY_SSE2 1
#else
#define PZD_PLAY_SSE2 0
#endif

/* The play operator over v[0 .. n): out[k] = z = max(v[k] - r, min(v[k] + r, z)),
 * z starting at z0; returns the final state (z0 when n == 0). */
static inline PZD_REAL pzd_play(const PZD_REAL *v, int64_t n, PZD_REAL r, PZD_REAL z0,
                                PZD_REAL *out)
{
    PZD_REAL z = z0;
    int64_t k;
    for (k = 0; k < n; ++k) {
        PZD_REAL vk = v[k];
        z = pzd_max(vk - r, pzd_min(vk + r, z));
        out[k] = z;
    }
    return z;
}

/* Dead-zone superposition sum_j g[j] D_{d[j]}(x) of n dead zones, D_0(x) = x,
 * D_d(x) = max(x - d, 0) for d > 0, min(x - d, 0) for d < 0; n == 0 is the identity. */
PZD_HOT PZD_REAL pzd_deadzone_dg(PZD_REAL x, const PZD_REAL *d, const PZD_REAL *g,
                                 int n)
{
    PZD_REAL y = PZD_K(0.0);
    int j;
    if (n == 0) {
        return x;
    }
    for (j = 0; j < n; ++j) {
        PZD_REAL dj = d[j];
        if (dj > PZD_K(0.0)) {
            if (x > dj) {
                y += g[j] * (x - dj);
            }
        } else if (dj < PZD_K(0.0)) {
            if (x < dj) {
                y += g[j] * (x - dj);
            }
        } else {
            y += g[j] * x;
        }
    }
    return y;
}

/* The same, dead zones d = q[i .. i+n), gains g = q[i+n .. i+2n) (called by the
 * exported code; signature fixed). */
static inline PZD_REAL pzd_deadzone(PZD_REAL x, const PZD_REAL *q, int i, int n)
{
    return pzd_deadzone_dg(x, q + i, q + i + n, n);
}

/* A view of a chain: pointers into the arrays, the counts. */
typedef struct {
    PZD_REAL c_in, c_out;
    int n_pre, n_play, n_post;
    const PZD_REAL *pre_d, *pre_g, *r, *w, *post_d, *post_g;
} pzd_chain;

/* The view of the packed chain at q (layout above; the counts are truncated to int, as
 * numba's int(q[...]); a caller taking q from outside checks them first). */
static inline pzd_chain pzd_chain_unpack(const PZD_REAL *q)
{
    pzd_chain c;
    c.c_in = q[0];
    c.c_out = q[1];
    c.n_pre = (int)q[2];
    c.n_play = (int)q[3];
    c.n_post = (int)q[4];
    c.pre_d = q + 5;
    c.pre_g = c.pre_d + c.n_pre;
    c.r = c.pre_g + c.n_pre;
    c.w = c.r + c.n_play;
    c.post_d = c.w + c.n_play;
    c.post_g = c.post_d + c.n_post;
    return c;
}

/* Length of the packed chain at q: 5 + 2 (n_pre + n_play + n_post). */
static inline int64_t pzd_packed_length(const PZD_REAL *q)
{
    return 5 + 2 * (int64_t)(int)q[2] + 2 * (int64_t)(int)q[3] + 2 * (int64_t)(int)q[4];
}

/* One sample x of the chain c; play states z[0 .. n_play) updated in place; returns y.
 * (numba chain_step, same order: u = S_pre[x - c_in], p = sum w_i z_i from i = 0 up,
 * y = c_out + S_post[p].) */
PZD_HOT PZD_REAL pzd_chain_eval(const pzd_chain *c, PZD_REAL x, PZD_REAL *z)
{
    PZD_REAL u = pzd_deadzone_dg(x - c->c_in, c->pre_d, c->pre_g, c->n_pre);
    PZD_REAL p = PZD_K(0.0);
    int j;
    for (j = 0; j < c->n_play; ++j) {
        PZD_REAL rj = c->r[j];
        PZD_REAL zj = pzd_max(u - rj, pzd_min(u + rj, z[j]));
        z[j] = zj;
        p += c->w[j] * zj;
    }
    return c->c_out + pzd_deadzone_dg(p, c->post_d, c->post_g, c->n_post);
}

/* One sample of the packed chain at q (layout above); play states z[0 .. n_play) in
 * place (called by the exported code; signature fixed). */
PZD_HOT PZD_REAL pzd_chain_step(PZD_REAL x, PZD_REAL *z, const PZD_REAL *q)
{
    pzd_chain c = pzd_chain_unpack(q);
    return pzd_chain_eval(&c, x, z);
}

/* The chain c over x[0 .. n): out[k] = y_k; z ends as the final state. */
static inline void pzd_chain_apply(const pzd_chain *c, const PZD_REAL *x, int64_t n,
                                   PZD_REAL *z, PZD_REAL *out)
{
    int64_t k;
    for (k = 0; k < n; ++k) {
        out[k] = pzd_chain_eval(c, x[k], z);
    }
}

/* Unit-weight play outputs of m operators over v[0 .. n), row-major:
 * out[k*m + i] = F_{r[i]}[v](k); z[0 .. m) the initial states, updated in place (they
 * end as the final ones).  out must not overlap v, r or z. */
static inline void pzd_operator_outputs(const PZD_REAL *v, int64_t n, const PZD_REAL *r,
                                        int64_t m, PZD_REAL *z, PZD_REAL *out)
{
    int64_t k = 0, i;
#if PZD_PLAY_SSE2
    /* four rows at a time, each pair of operators' states held in a register across
     * them (pzd_max(vk - r, pzd_min(vk + r, z)) = maxpd(minpd(z, vk + r), vk - r)) */
    for (; k + 4 <= n; k += 4) {
        __m128d v0 = _mm_set1_pd(v[k]), v1 = _mm_set1_pd(v[k + 1]);
        __m128d v2 = _mm_set1_pd(v[k + 2]), v3 = _mm_set1_pd(v[k + 3]);
        PZD_REAL *row = out + k * m;
        for (i = 0; i + 2 <= m; i += 2) {
            __m128d ri = _mm_loadu_pd(r + i);
            __m128d zi = _mm_loadu_pd(z + i);
            zi = _mm_max_pd(_mm_min_pd(zi, _mm_add_pd(v0, ri)), _mm_sub_pd(v0, ri));
            _mm_storeu_pd(row + i, zi);
            zi = _mm_max_pd(_mm_min_pd(zi, _mm_add_pd(v1, ri)), _mm_sub_pd(v1, ri));
            _mm_storeu_pd(row + m + i, zi);
            zi = _mm_max_pd(_mm_min_pd(zi, _mm_add_pd(v2, ri)), _mm_sub_pd(v2, ri));
            _mm_storeu_pd(row + 2 * m + i, zi);
            zi = _mm_max_pd(_mm_min_pd(zi, _mm_add_pd(v3, ri)), _mm_sub_pd(v3, ri));
            _mm_storeu_pd(row + 3 * m + i, zi);
            _mm_storeu_pd(z + i, zi);
        }
        for (; i < m; ++i) {
            PZD_REAL zi = z[i];
            int64_t j;
            for (j = 0; j < 4; ++j) {
                PZD_REAL vk = v[k + j];
                zi = pzd_max(vk - r[i], pzd_min(vk + r[i], zi));
                row[j * m + i] = zi;
            }
            z[i] = zi;
        }
    }
#endif
    for (; k < n; ++k) {
        PZD_REAL vk = v[k];
        PZD_REAL *row = out + k * m;
        for (i = 0; i < m; ++i) {
            PZD_REAL zi = pzd_max(vk - r[i], pzd_min(vk + r[i], z[i]));
            z[i] = zi;
            row[i] = zi;
        }
    }
}

/* Kuhnen's state map: forward play states z[0 .. n) of weights w[0 .. n) to the inverse
 * model's, out_i = W_i z_i + sum_{j>i} w_j z_j + shift, W_i = sum_{j<=i} w_j (tail sum
 * from the top first, then the partial sums from the bottom, as numba's state_map_at);
 * the same loads and stores as numba's (called by the exported code; signature fixed). */
PZD_HOT void pzd_state_map(const PZD_REAL *w, int n, const PZD_REAL *z,
                           PZD_REAL shift, PZD_REAL *out)
{
    PZD_REAL tail = PZD_K(0.0), partial = PZD_K(0.0);
    int i;
    for (i = n - 1; i >= 0; --i) {
        out[i] = tail + shift; /* sum_{j>i} w_j z_j */
        tail += w[i] * z[i];
    }
    for (i = 0; i < n; ++i) {
        partial += w[i];
        out[i] += partial * z[i];
    }
}

#endif
