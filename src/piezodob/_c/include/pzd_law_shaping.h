/* pzd_law_shaping.h: reference shaping, the pre-step of the two wrappers (C99,
 * PZD_REAL-generic): the laws of piezodob.control.shaping's Shaped (a feedforward table)
 * and Repetitive (plug-in repetitive control), written once (the engine runs them before
 * the inner controller's law, export-c ships them).  Each computes, at tick k, the shaped
 * reference out[0..3) = (r~, r~', r~'') the inner controller is given; the loop keeps the
 * target r.
 *
 * Shaped: parameters PZD_SHAPED_PARAMS_* (the table at table0, row-major (n_rows, 3));
 * state PZD_SHAPED_STATE_* (the row of the tick).
 * Repetitive: parameters PZD_REPETITIVE_PARAMS_* (the 2m + 1 coefficients of Q at q0);
 * state PZD_REPETITIVE_STATE_* (the ring positions), then the rings of u (lu slots at
 * u0) and of e (le slots at e0).
 * The steps trust the offsets and sizes stored in p (the engine's pzd_ctrl_check checks
 * them before a run); positions read from the state are brought back into range. */
#ifndef PZD_LAW_SHAPING_H
#define PZD_LAW_SHAPING_H

#include "pzd_common.h"
#include "pzd_layouts.h"
#include "pzd_guard.h"

/* a stored position brought into [0, n) (0 when it is not: a corrupted state) */
static inline int64_t pzd_shaping_pos(PZD_REAL x, int64_t n)
{
    return (x >= PZD_K(0.0) && x < (PZD_REAL)n) ? (int64_t)x : 0;
}

/* Shaped: out = r + table row of the tick; the row advances (k % n_rows periodic; else
 * the rows, then zeros): FeedforwardTable.row */
PZD_HOT void pzd_shape_table(const PZD_REAL *p, PZD_REAL *s, PZD_REAL r0, PZD_REAL r1,
                             PZD_REAL r2, PZD_REAL *out)
{
    const int64_t n = (int64_t)p[PZD_SHAPED_PARAMS_N_ROWS];
    int64_t row = pzd_shaping_pos(s[PZD_SHAPED_STATE_ROW], n + 1);
    if (row < n) {
        const PZD_REAL *d = p + (int64_t)p[PZD_SHAPED_PARAMS_TABLE0] + 3 * row;
        out[0] = r0 + d[0];
        out[1] = r1 + d[1];
        out[2] = r2 + d[2];
        row += 1;
        if (row >= n && p[PZD_SHAPED_PARAMS_PERIODIC] > PZD_K(0.0)) {
            row = 0;
        }
    } else {
        out[0] = r0;
        out[1] = r1;
        out[2] = r2;
    }
    s[PZD_SHAPED_STATE_ROW] = (PZD_REAL)row;
}

/* Repetitive: e_k = r_k - y_k (0 for a NaN or invalid sample, a non-finite error, or a
 * tick before start_tick: the state counts the ticks up to it) into its ring; u_{k+1} = sum_{j=-m..m} q_j (u_{k+1-N+j} + gain e_{k+1-N+j+lead}), |u| <=
 * limit (0 if not finite), into its ring; out = (r + u_k, r' + (u_{k+1} - u_{k-1}) / (2 Ts),
 * r'' + (u_{k+1} - 2 u_k + u_{k-1}) / Ts^2).  u and e are 0 before tick 0 (the rings
 * start zeroed), so u_0 = 0. */
PZD_HOT void pzd_shape_repetitive(const PZD_REAL *p, PZD_REAL *s, PZD_REAL y,
                                  PZD_REAL valid, PZD_REAL r0, PZD_REAL r1,
                                  PZD_REAL r2, PZD_REAL *out)
{
    const int64_t N = (int64_t)p[PZD_REPETITIVE_PARAMS_PERIOD];
    const int64_t m = (int64_t)p[PZD_REPETITIVE_PARAMS_M];
    const int64_t lead = (int64_t)p[PZD_REPETITIVE_PARAMS_LEAD];
    const int64_t lu = (int64_t)p[PZD_REPETITIVE_PARAMS_LU];
    const int64_t le = (int64_t)p[PZD_REPETITIVE_PARAMS_LE];
    const PZD_REAL *q = p + (int64_t)p[PZD_REPETITIVE_PARAMS_Q0];
    const PZD_REAL gain = p[PZD_REPETITIVE_PARAMS_GAIN];
    const PZD_REAL limit = p[PZD_REPETITIVE_PARAMS_LIMIT];
    const PZD_REAL Ts = p[PZD_REPETITIVE_PARAMS_TS];
    PZD_REAL *u = s + (int64_t)p[PZD_REPETITIVE_PARAMS_U0];
    PZD_REAL *e = s + (int64_t)p[PZD_REPETITIVE_PARAMS_E0];
    const int64_t iu = pzd_shaping_pos(s[PZD_REPETITIVE_STATE_IU], lu);
    const int64_t ie = pzd_shaping_pos(s[PZD_REPETITIVE_STATE_IE], le);
    int64_t j, su, se, inext, iprev;
    PZD_REAL err, acc, uk, ukm1;
    const PZD_REAL n = s[PZD_REPETITIVE_STATE_N];
    const int learning = n >= p[PZD_REPETITIVE_PARAMS_START_TICK];
    if (!learning) {
        s[PZD_REPETITIVE_STATE_N] = n + PZD_K(1.0);
    }
    err = (learning && isfinite(y) && !pzd_eq(valid, PZD_K(0.0))) ? r0 - y : PZD_K(0.0);
    /* an error beyond the correction's limit is no repeating error the correction could
     * learn (a spike, a fault the inner guard will reject): it counts as zero, as an
     * invalid sample does, rather than being replayed every period */
    e[ie] = (isfinite(err) && PZD_FABS(err) <= limit) ? err : PZD_K(0.0);
    acc = PZD_K(0.0);
    for (j = -m; j <= m; ++j) {
        su = iu + 1 - N + j; /* u_{k+1-N+j}: in (-lu, 0] relative to iu, checked */
        se = ie + 1 - N + j + lead;
        if (su < 0) {
            su += lu;
        }
        if (se < 0) {
            se += le;
        }
        acc += q[j + m] * (u[su] + gain * e[se]);
    }
    if (!isfinite(acc)) {
        acc = PZD_K(0.0);
    } else if (acc > limit) {
        acc = limit;
    } else if (acc < -limit) {
        acc = -limit;
    }
    inext = iu + 1 < lu ? iu + 1 : 0;
    iprev = iu > 0 ? iu - 1 : lu - 1;
    uk = u[iu];
    ukm1 = u[iprev];
    u[inext] = acc;
    out[0] = r0 + uk;
    out[1] = r1 + (acc - ukm1) / (PZD_K(2.0) * Ts);
    out[2] = r2 + (acc - PZD_K(2.0) * uk + ukm1) / (Ts * Ts);
    s[PZD_REPETITIVE_STATE_IU] = (PZD_REAL)inext;
    s[PZD_REPETITIVE_STATE_IE] = (PZD_REAL)(ie + 1 < le ? ie + 1 : 0);
}

#endif
