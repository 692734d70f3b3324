/* pzd_law_ff.h: inverse-hysteresis feedforward with PI feedback, the ff baseline (C99,
 * PZD_REAL-generic): the law of piezodob.control.basic.InverseFeedforward, written once.
 * Parameters: PZD_INVERSE_FEEDFORWARD_PARAMS_*, then the packed inverse chain; state:
 * PZD_INVERSE_FEEDFORWARD_STATE_*, then the inverse play states; signals
 * PZD_INVERSE_FEEDFORWARD_SIGNALS_*. */
#ifndef PZD_LAW_FF_H
#define PZD_LAW_FF_H

#include "pzd_common.h"
#include "pzd_layouts.h"
#include "pzd_play.h"
#include "pzd_guard.h"

/* one tick: the sample y (valid 0 on a dropout), the reference r0 and its derivatives
 * r1, r2; returns the voltage.  A NaN sample or a dropout counts as zero error; a
 * non-finite reference or command holds the last voltage, the state untouched. */
PZD_HOT PZD_REAL pzd_law_ff(const PZD_REAL *p, PZD_REAL *s, PZD_REAL y, PZD_REAL valid,
                            PZD_REAL r0, PZD_REAL r1, PZD_REAL r2, PZD_REAL *sig)
{
    PZD_REAL Ts, e, integral, xd, x_cmd, v;
    int bad;
    if (!pzd_ref_finite(r0, r1, r2)) {
        sig[PZD_INVERSE_FEEDFORWARD_SIGNALS_FAULT] = (PZD_REAL)PZD_GUARD_FAULT_REFERENCE;
        return s[PZD_INVERSE_FEEDFORWARD_STATE_V_LAST];
    }
    bad = !isfinite(y) || pzd_eq(valid, PZD_K(0.0));
    e = bad ? PZD_K(0.0) : r0 - y;
    Ts = p[PZD_INVERSE_FEEDFORWARD_PARAMS_TS];
    integral = s[PZD_INVERSE_FEEDFORWARD_STATE_INTEGRAL] + Ts * e;
    xd = r0;
    if (p[PZD_INVERSE_FEEDFORWARD_PARAMS_DELAY] > PZD_K(0.0)) {
        /* the command acts from t_{k+1}: the reference there (Taylor) */
        xd += Ts * (r1 + PZD_K(0.5) * Ts * r2);
    }
    x_cmd = xd + p[PZD_INVERSE_FEEDFORWARD_PARAMS_KP] * e
            + p[PZD_INVERSE_FEEDFORWARD_PARAMS_KI] * integral;
    sig[PZD_INVERSE_FEEDFORWARD_SIGNALS_ERROR] = e;
    sig[PZD_INVERSE_FEEDFORWARD_SIGNALS_X_CMD] = x_cmd;
    if (!isfinite(x_cmd)) { /* a command fault (a non-finite gain): hold, state kept */
        sig[PZD_INVERSE_FEEDFORWARD_SIGNALS_FAULT] = (PZD_REAL)PZD_GUARD_FAULT_COMMAND;
        return s[PZD_INVERSE_FEEDFORWARD_STATE_V_LAST];
    }
    s[PZD_INVERSE_FEEDFORWARD_STATE_INTEGRAL] = integral;
    v = pzd_chain_step(x_cmd, s + PZD_INVERSE_FEEDFORWARD_STATE_SIZE,
                       p + PZD_INVERSE_FEEDFORWARD_PARAMS_SIZE);
    s[PZD_INVERSE_FEEDFORWARD_STATE_V_LAST] = v;
    sig[PZD_INVERSE_FEEDFORWARD_SIGNALS_FAULT] = (PZD_REAL)PZD_GUARD_FAULT_NONE;
    return v;
}

#endif
