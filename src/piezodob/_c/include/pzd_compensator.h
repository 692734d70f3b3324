/* pzd_compensator.h: the hysteresis compensator of the piezo controllers (C99,
 * PZD_REAL-generic): the one source of piezodob.control.compensator's kernels
 * (inverse_voltage, apply_voltage, compensate, guarded_voltage), same arithmetic in the
 * same order.  The play chain and Kuhnen's state map are pzd_play.h's.
 *
 * The block p[h ..] (PZD_COMPENSATOR_*): amplifier range, number of plays n, the state
 * map's shift, and the absolute indices in p of the packed forward chain, the packed
 * inverse chain and the forward weights.  Its state s[s0 ..]: the forward play states
 * (n), then scratch for the inverse ones (n).  pzd_compensator_check validates all of
 * that against the vectors' sizes (the engine calls it before a run). */
#ifndef PZD_COMPENSATOR_H
#define PZD_COMPENSATOR_H

#include "pzd_common.h"
#include "pzd_layouts.h"
#include "pzd_play.h"
#include "pzd_guard.h"

/* v = H^-1(x_cmd) from the forward memory s[s0 .. s0+n) (not clamped, memory unchanged;
 * s[s0+n .. s0+2n) scratch): compensator.inverse_voltage */
PZD_HOT PZD_REAL pzd_inverse_voltage(PZD_REAL x_cmd, const PZD_REAL *p, int h,
                                     PZD_REAL *s, int s0)
{
    int n = (int)p[h + PZD_COMPENSATOR_N_OPS];
    pzd_state_map(p + (int)p[h + PZD_COMPENSATOR_I_W], n, s + s0,
                  p[h + PZD_COMPENSATOR_SHIFT], s + s0 + n);
    return pzd_chain_step(x_cmd, s + s0 + n, p + (int)p[h + PZD_COMPENSATOR_I_INV]);
}

/* advance the forward memory with the applied voltage v; returns H(v):
 * compensator.apply_voltage */
PZD_HOT PZD_REAL pzd_apply_voltage(PZD_REAL v, const PZD_REAL *p, int h, PZD_REAL *s,
                                   int s0)
{
    return pzd_chain_step(v, s + s0, p + (int)p[h + PZD_COMPENSATOR_I_FWD]);
}

/* the exact inverse clamped to the amplifier range, the memory advanced; returns v,
 * *x_app = H(v), *sat = +1 / -1 if the upper / lower limit clamped: compensator.compensate */
PZD_HOT PZD_REAL pzd_compensate(PZD_REAL x_cmd, const PZD_REAL *p, int h, PZD_REAL *s,
                                int s0, PZD_REAL *x_app, int *sat)
{
    PZD_REAL v = pzd_inverse_voltage(x_cmd, p, h, s, s0);
    *sat = 0;
    if (v > p[h + PZD_COMPENSATOR_V_MAX]) {
        v = p[h + PZD_COMPENSATOR_V_MAX];
        *sat = 1;
    } else if (v < p[h + PZD_COMPENSATOR_V_MIN]) {
        v = p[h + PZD_COMPENSATOR_V_MIN];
        *sat = -1;
    }
    *x_app = pzd_apply_voltage(v, p, h, s, s0);
    return v;
}

/* the compensator behind the guard (guard parameters at p[g], state at s[gs]): the
 * inverse, sat if beyond the range, the guard's limits, the clamp, the guard told the
 * voltage sent, the memory advanced, the guard told H(v); returns v, *x_app = H(v),
 * *sat also when the guard held the command back: compensator.guarded_voltage */
PZD_HOT PZD_REAL pzd_guarded_voltage(PZD_REAL x_cmd, const PZD_REAL *p, int h, int g,
                                     PZD_REAL *s, int s0, int gs, PZD_REAL *x_app,
                                     int *sat)
{
    PZD_REAL v_law = pzd_inverse_voltage(x_cmd, p, h, s, s0), v;
    *sat = v_law > p[h + PZD_COMPENSATOR_V_MAX] ? 1
           : (v_law < p[h + PZD_COMPENSATOR_V_MIN] ? -1 : 0);
    v = pzd_guard_limit(p, g, s, gs, v_law); /* finite from here */
    v = pzd_min(p[h + PZD_COMPENSATOR_V_MAX], pzd_max(p[h + PZD_COMPENSATOR_V_MIN], v));
    if (*sat == 0) { /* the guard held the command back (slew, ramp): a saturation too */
        *sat = v < v_law ? 1 : (v > v_law ? -1 : 0);
    }
    pzd_guard_store(s, gs, v);
    *x_app = pzd_apply_voltage(v, p, h, s, s0);
    pzd_guard_model(s, gs, *x_app);
    return v;
}

/* a stored count or index: a finite integer in [lo, hi] */
static inline int pzd_count_ok(PZD_REAL x, int64_t lo, int64_t hi)
{
    return isfinite(x) && x >= (PZD_REAL)lo && x <= (PZD_REAL)hi
           && pzd_eq(x, (PZD_REAL)(int64_t)x);
}

/* a packed chain at q[qo ..] lies within q[0 .. n_q) and has at most max_play plays */
static inline int pzd_chain_fits(const PZD_REAL *q, int64_t n_q, int64_t qo,
                                 int64_t max_play)
{
    int64_t len;
    if (qo < 0 || qo + 5 > n_q || !pzd_count_ok(q[qo + 2], 0, n_q)
        || !pzd_count_ok(q[qo + 3], 0, max_play) || !pzd_count_ok(q[qo + 4], 0, n_q)) {
        return 0;
    }
    len = pzd_packed_length(q + qo);
    return qo + len <= n_q;
}

/* the compensator block at p[h] and its state at s[s0] fit p[0 .. n_p) and
 * s[0 .. n_s): 1, else 0 and *why says what is wrong */
static inline int pzd_compensator_check(const PZD_REAL *p, int64_t n_p, int64_t h,
                                        int64_t n_s, int64_t s0, const char **why)
{
    int64_t n;
    /* every comparison in a form that cannot overflow (h, s0 come from the caller) */
    if (h < 0 || n_p < PZD_COMPENSATOR_SIZE || h > n_p - PZD_COMPENSATOR_SIZE) {
        *why = "the compensator block lies beyond the parameter vector";
        return 0;
    }
    if (!pzd_count_ok(p[h + PZD_COMPENSATOR_N_OPS], 0, n_p)) {
        *why = "the compensator's number of plays is not an integer within the parameters";
        return 0;
    }
    n = (int64_t)p[h + PZD_COMPENSATOR_N_OPS];
    if (s0 < 0 || s0 > n_s || n > (n_s - s0) / 2) {
        *why = "the state is too short for the compensator's play states";
        return 0;
    }
    if (!pzd_count_ok(p[h + PZD_COMPENSATOR_I_W], 0, n_p - n)) {
        *why = "the compensator's weights lie beyond the parameter vector";
        return 0;
    }
    if (!pzd_count_ok(p[h + PZD_COMPENSATOR_I_FWD], 0, n_p)
        || !pzd_chain_fits(p, n_p, (int64_t)p[h + PZD_COMPENSATOR_I_FWD], n)) {
        *why = "the compensator's forward chain lies beyond the parameter vector or has "
               "more plays than the compensator";
        return 0;
    }
    if (!pzd_count_ok(p[h + PZD_COMPENSATOR_I_INV], 0, n_p)
        || !pzd_chain_fits(p, n_p, (int64_t)p[h + PZD_COMPENSATOR_I_INV], n)) {
        *why = "the compensator's inverse chain lies beyond the parameter vector or has "
               "more plays than the compensator";
        return 0;
    }
    return 1;
}

#endif
