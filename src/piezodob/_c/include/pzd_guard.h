/* pzd_guard.h: the measurement guard of the piezo controllers (C99, PZD_REAL-generic):
 * the one source of piezodob.control.guard's kernels (guard_sample, guard_limit,
 * guard_store, guard_model, guard_code, guard_hold, ref_finite), same arithmetic in the
 * same order.  The engine inlines it (double: bit-identical to the numba kernels) and
 * export-c ships it (also -DPZD_REAL=float, clean under the strict flags).
 *
 * The guard's parameters q[qo ..] (PZD_GUARD_PARAMS_*) and state g[go ..]
 * (PZD_GUARD_STATE_*) are blocks inside a controller's vectors, at offsets. */
#ifndef PZD_GUARD_H
#define PZD_GUARD_H

#include "pzd_common.h"
#include "pzd_layouts.h"

/* exact equality is meant (flags stored as 0/1, a sample repeated to the bit): the
 * kernels' ==, false for a NaN, spelled without == on reals (-Wfloat-equal) */
static inline int pzd_eq(PZD_REAL a, PZD_REAL b) { return a <= b && a >= b; }

/* the tick's reference and its first two derivatives all finite (else a reference
 * fault): guard.ref_finite */
static inline int pzd_ref_finite(PZD_REAL r0, PZD_REAL r1, PZD_REAL r2)
{
    return isfinite(r0) && isfinite(r1) && isfinite(r2);
}

/* classify the sample y (PZD_GUARD_FAULT_*: none, nan, dropout, stuck, spike, range)
 * and update the guard's state: guard.guard_sample */
PZD_HOT int pzd_guard_sample(const PZD_REAL *q, int qo, PZD_REAL *g, int go,
                             PZD_REAL y, PZD_REAL valid, PZD_REAL ref_speed,
                             PZD_REAL Ts)
{
    PZD_REAL bad, last, last2, pred;
    int have, code;
    if (pzd_eq(q[qo + PZD_GUARD_PARAMS_ON], PZD_K(0.0))) {
        return PZD_GUARD_FAULT_NONE;
    }
    bad = g[go + PZD_GUARD_STATE_BAD];
    last = g[go + PZD_GUARD_STATE_LAST];
    last2 = g[go + PZD_GUARD_STATE_LAST2];
    have = g[go + PZD_GUARD_STATE_HAVE] > PZD_K(0.0);
    pred = last + (last - last2) * (bad + PZD_K(1.0));
    if (pzd_eq(valid, PZD_K(0.0)) || !isfinite(y)) {
        code = pzd_eq(valid, PZD_K(0.0)) ? PZD_GUARD_FAULT_DROPOUT : PZD_GUARD_FAULT_NAN;
        /* the model's motion counts from here on */
        g[go + PZD_GUARD_STATE_MODEL_START] = g[go + PZD_GUARD_STATE_X_MODEL];
    } else if (y <= q[qo + PZD_GUARD_PARAMS_Y_MIN] || y >= q[qo + PZD_GUARD_PARAMS_Y_MAX]) {
        code = PZD_GUARD_FAULT_RANGE;
    } else if (have && bad < (PZD_REAL)PZD_GUARD_REACQUIRE
               && PZD_FABS(y - pred) > q[qo + PZD_GUARD_PARAMS_SPIKE] + PZD_FABS(last - last2)) {
        code = PZD_GUARD_FAULT_SPIKE;
    } else {
        if (have && pzd_eq(y, g[go + PZD_GUARD_STATE_SEEN])) {
            g[go + PZD_GUARD_STATE_REPEAT] += PZD_K(1.0);
            g[go + PZD_GUARD_STATE_TRAVEL] += PZD_FABS(ref_speed) * Ts;
        } else {
            g[go + PZD_GUARD_STATE_REPEAT] = PZD_K(0.0);
            g[go + PZD_GUARD_STATE_TRAVEL] = PZD_K(0.0);
            g[go + PZD_GUARD_STATE_MODEL_START] = g[go + PZD_GUARD_STATE_X_MODEL];
        }
        g[go + PZD_GUARD_STATE_SEEN] = y;
        if (g[go + PZD_GUARD_STATE_REPEAT] >= q[qo + PZD_GUARD_PARAMS_STUCK_TICKS]
            && g[go + PZD_GUARD_STATE_TRAVEL] >= q[qo + PZD_GUARD_PARAMS_STUCK_TRAVEL]) {
            code = PZD_GUARD_FAULT_STUCK;
        } else if (q[qo + PZD_GUARD_PARAMS_PLAUSIBLE] > PZD_K(0.0)
                   && g[go + PZD_GUARD_STATE_REPEAT] >= (PZD_REAL)PZD_GUARD_PLAUSIBLE_REPEATS
                   && PZD_FABS(g[go + PZD_GUARD_STATE_X_MODEL]
                               - g[go + PZD_GUARD_STATE_MODEL_START])
                          >= q[qo + PZD_GUARD_PARAMS_PLAUSIBLE]) {
            code = PZD_GUARD_FAULT_STUCK; /* the model moved the stage, the sensor did not */
        } else if (g[go + PZD_GUARD_STATE_STUCK] > PZD_K(0.0)
                   && g[go + PZD_GUARD_STATE_REPEAT] > PZD_K(0.0)) {
            /* the run of equal samples was called stuck: it stays stuck until the value
             * changes (else a law that keeps the model near the frozen value while
             * blind releases the test, and takes the frozen sample as valid) */
            code = PZD_GUARD_FAULT_STUCK;
        } else {
            code = PZD_GUARD_FAULT_NONE;
        }
        /* latched while the run of equal samples lasts (cleared by a new value) */
        g[go + PZD_GUARD_STATE_STUCK] = code == PZD_GUARD_FAULT_STUCK ? PZD_K(1.0)
                                                                      : PZD_K(0.0);
    }
    if (code == PZD_GUARD_FAULT_NONE) {
        /* the previous valid sample, re-spaced to one tick before this one */
        g[go + PZD_GUARD_STATE_LAST2] = have ? y - (y - last) / (bad + PZD_K(1.0)) : y;
        g[go + PZD_GUARD_STATE_LAST] = y;
        g[go + PZD_GUARD_STATE_HAVE] = PZD_K(1.0);
        g[go + PZD_GUARD_STATE_BAD] = PZD_K(0.0);
    } else {
        g[go + PZD_GUARD_STATE_BAD] = bad + PZD_K(1.0);
        g[go + PZD_GUARD_STATE_RECOVER] = q[qo + PZD_GUARD_PARAMS_RECOVERY_TICKS];
    }
    return code;
}

/* the guard's limits on a voltage command v: a non-finite one held (a command fault),
 * the slew limit (after a fault the smaller of it and the recovery slew, until the
 * command is within that step), after the timeout the ramp to the safe voltage:
 * guard.guard_limit */
PZD_HOT PZD_REAL pzd_guard_limit(const PZD_REAL *q, int qo, PZD_REAL *g, int go,
                                 PZD_REAL v)
{
    if (isfinite(v)) {
        g[go + PZD_GUARD_STATE_CMD_BAD] = PZD_K(0.0);
    } else {
        g[go + PZD_GUARD_STATE_CMD_BAD] += PZD_K(1.0);
        g[go + PZD_GUARD_STATE_RECOVER] = q[qo + PZD_GUARD_PARAMS_RECOVERY_TICKS];
    }
    if (g[go + PZD_GUARD_STATE_HAVE_V] > PZD_K(0.0)) {
        PZD_REAL v_prev = g[go + PZD_GUARD_STATE_V_PREV];
        PZD_REAL slew = q[qo + PZD_GUARD_PARAMS_SLEW];
        PZD_REAL rs = q[qo + PZD_GUARD_PARAMS_RECOVERY_SLEW];
        if (!isfinite(v)) {
            v = v_prev;
        }
        if (g[go + PZD_GUARD_STATE_RECOVER] > PZD_K(0.0) && rs > PZD_K(0.0)) {
            if (!(slew > PZD_K(0.0)) || rs < slew) {
                slew = rs;
            }
            if (pzd_eq(g[go + PZD_GUARD_STATE_BAD], PZD_K(0.0))
                && pzd_eq(g[go + PZD_GUARD_STATE_CMD_BAD], PZD_K(0.0))
                && PZD_FABS(v - v_prev) <= rs) { /* a calm tick: enough end the recovery */
                g[go + PZD_GUARD_STATE_RECOVER] -= PZD_K(1.0);
            } else {
                g[go + PZD_GUARD_STATE_RECOVER] = q[qo + PZD_GUARD_PARAMS_RECOVERY_TICKS];
            }
        }
        if (slew > PZD_K(0.0)) { /* slew-rate limit */
            v = pzd_min(v_prev + slew, pzd_max(v_prev - slew, v));
        }
        if (g[go + PZD_GUARD_STATE_BAD] >= q[qo + PZD_GUARD_PARAMS_TIMEOUT_TICKS]
            || g[go + PZD_GUARD_STATE_CMD_BAD] >= q[qo + PZD_GUARD_PARAMS_TIMEOUT_TICKS]) {
            /* blind: ramp to safety */
            v = v_prev + pzd_min(q[qo + PZD_GUARD_PARAMS_RAMP],
                                 pzd_max(-q[qo + PZD_GUARD_PARAMS_RAMP],
                                         q[qo + PZD_GUARD_PARAMS_V_SAFE] - v_prev));
        }
    }
    return v;
}

/* remember the command really sent (a non-finite one is not kept): guard.guard_store */
static inline void pzd_guard_store(PZD_REAL *g, int go, PZD_REAL v)
{
    if (isfinite(v)) {
        g[go + PZD_GUARD_STATE_V_PREV] = v;
        g[go + PZD_GUARD_STATE_HAVE_V] = PZD_K(1.0);
    }
}

/* remember the model's position of the voltage sent: guard.guard_model */
static inline void pzd_guard_model(PZD_REAL *g, int go, PZD_REAL x_model)
{
    if (isfinite(x_model)) {
        g[go + PZD_GUARD_STATE_X_MODEL] = x_model;
    }
}

/* the tick's fault code: the sample's, or command for a non-finite command:
 * guard.guard_code */
static inline int pzd_guard_code(const PZD_REAL *g, int go, int code)
{
    return g[go + PZD_GUARD_STATE_CMD_BAD] > PZD_K(0.0) ? PZD_GUARD_FAULT_COMMAND : code;
}

/* a non-finite reference (a reference fault): the last voltage (v_safe before any), the
 * post-fault limit armed, the law's state untouched by the caller: guard.guard_hold */
static inline PZD_REAL pzd_guard_hold(const PZD_REAL *q, int qo, PZD_REAL *g, int go)
{
    g[go + PZD_GUARD_STATE_RECOVER] = q[qo + PZD_GUARD_PARAMS_RECOVERY_TICKS];
    return g[go + PZD_GUARD_STATE_HAVE_V] > PZD_K(0.0) ? g[go + PZD_GUARD_STATE_V_PREV]
                                                      : q[qo + PZD_GUARD_PARAMS_V_SAFE];
}

#endif
