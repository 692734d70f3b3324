/* pzd_law_adrc.h: linear ADRC with inverse feedforward, adrc-ff and adrc1-ff (C99,
 * PZD_REAL-generic): the law of piezodob.control.adrc's ADRCFeedforward and
 * ADRC1Feedforward, written once (the engine and export-c).  Parameters
 * PZD_ADRC_FF_PARAMS_* (the ESO's Phi, Gamma, L; the compensator's and the guard's
 * blocks), then the packed chains; state PZD_ADRC_FF_STATE_*, then the compensator's
 * plays; signals PZD_ADRC_FF_SIGNALS_* (adrc1-ff records all but the last, v_hat). */
#ifndef PZD_LAW_ADRC_H
#define PZD_LAW_ADRC_H

#include "pzd_common.h"
#include "pzd_layouts.h"
#include "pzd_guard.h"
#include "pzd_compensator.h"

/* one tick; returns the voltage; sig has n_sig entries (at least up to the fault's) */
PZD_HOT PZD_REAL pzd_law_adrc(const PZD_REAL *p, PZD_REAL *s, PZD_REAL y,
                              PZD_REAL valid, PZD_REAL r0, PZD_REAL r1, PZD_REAL r2,
                              PZD_REAL *sig, int64_t n_sig)
{
    const PZD_REAL *ph = p + PZD_ADRC_FF_PARAMS_PHI, *g = p + PZD_ADRC_FF_PARAMS_GAMMA;
    const PZD_REAL *L = p + PZD_ADRC_FF_PARAMS_L;
    PZD_REAL Ts, yk = y, xh, vh, fh, x_cmd, v, x_app, u_new, ref = r0;
    int code, bad, sat;
    if (!pzd_ref_finite(r0, r1, r2)) { /* a reference fault: hold, state untouched */
        sig[PZD_ADRC_FF_SIGNALS_FAULT] = (PZD_REAL)PZD_GUARD_FAULT_REFERENCE;
        return pzd_guard_hold(p, PZD_ADRC_FF_PARAMS_GUARD, s, PZD_ADRC_FF_STATE_GUARD);
    }
    Ts = p[PZD_ADRC_FF_PARAMS_TS];
    code = pzd_guard_sample(p, PZD_ADRC_FF_PARAMS_GUARD, s, PZD_ADRC_FF_STATE_GUARD, yk,
                            valid, r1, Ts);
    bad = code != 0 || !isfinite(yk) || pzd_eq(valid, PZD_K(0.0));
    if (pzd_eq(s[PZD_ADRC_FF_STATE_STARTED], PZD_K(0.0))) {
        if (bad) { /* no valid first sample: start from rest at 0 */
            yk = PZD_K(0.0);
        }
        /* at rest at the first sample: x = y, x' = 0, f = 0, previous commands y */
        s[PZD_ADRC_FF_STATE_X_HAT] = yk;
        s[PZD_ADRC_FF_STATE_V_HAT] = PZD_K(0.0);
        s[PZD_ADRC_FF_STATE_F_HAT] = PZD_K(0.0);
        s[PZD_ADRC_FF_STATE_U_PREV] = yk;
        s[PZD_ADRC_FF_STATE_U_PEND] = yk;
        s[PZD_ADRC_FF_STATE_STARTED] = PZD_K(1.0);
    } else {
        /* ESO: the prediction with the command applied over the last period, then the
         * correction with the sample (none for a bad one: f_hat frozen) */
        PZD_REAL u = s[PZD_ADRC_FF_STATE_U_PREV];
        PZD_REAL zx = s[PZD_ADRC_FF_STATE_X_HAT], zv = s[PZD_ADRC_FF_STATE_V_HAT];
        PZD_REAL zf = s[PZD_ADRC_FF_STATE_F_HAT];
        PZD_REAL bx = ph[0] * zx + ph[1] * zv + ph[2] * zf + g[0] * u;
        PZD_REAL bv = ph[3] * zx + ph[4] * zv + ph[5] * zf + g[1] * u;
        PZD_REAL bf = ph[6] * zx + ph[7] * zv + ph[8] * zf + g[2] * u;
        PZD_REAL r = bad ? PZD_K(0.0) : yk - bx;
        s[PZD_ADRC_FF_STATE_X_HAT] = bx + L[0] * r;
        s[PZD_ADRC_FF_STATE_V_HAT] = bv + L[1] * r;
        s[PZD_ADRC_FF_STATE_F_HAT] = bf + L[2] * r;
    }
    xh = s[PZD_ADRC_FF_STATE_X_HAT];
    vh = s[PZD_ADRC_FF_STATE_V_HAT];
    fh = s[PZD_ADRC_FF_STATE_F_HAT];
    if (p[PZD_ADRC_FF_PARAMS_DELAY] > PZD_K(0.0)) {
        /* one sample of computation delay: the state at t_{k+1}, predicted with the
         * command applied meanwhile, and the reference there */
        PZD_REAL u = s[PZD_ADRC_FF_STATE_U_PEND];
        PZD_REAL px = ph[0] * xh + ph[1] * vh + ph[2] * fh + g[0] * u;
        PZD_REAL pv = ph[3] * xh + ph[4] * vh + ph[5] * fh + g[1] * u;
        xh = px;
        vh = pv;
        r0 = r0 + Ts * (r1 + PZD_K(0.5) * Ts * r2);
        r1 = r1 + Ts * r2;
    }
    /* the law: feedforward, error feedback, f_hat cancelled */
    x_cmd = (r0 + p[PZD_ADRC_FF_PARAMS_F1] * r1 + p[PZD_ADRC_FF_PARAMS_F2] * r2
             + p[PZD_ADRC_FF_PARAMS_K_X] * (r0 - xh) + p[PZD_ADRC_FF_PARAMS_K_V] * (r1 - vh)
             - p[PZD_ADRC_FF_PARAMS_K_F] * fh);
    v = pzd_guarded_voltage(x_cmd, p, PZD_ADRC_FF_PARAMS_CB, PZD_ADRC_FF_PARAMS_GUARD, s,
                            PZD_ADRC_FF_STATE_SIZE, PZD_ADRC_FF_STATE_GUARD, &x_app, &sat);
    code = pzd_guard_code(s, PZD_ADRC_FF_STATE_GUARD, code);
    /* the command applied (anti-windup), or the law's; the applied one after a
     * non-finite command, which the observer must not see */
    u_new = p[PZD_ADRC_FF_PARAMS_ANTI_WINDUP] > PZD_K(0.0) || code == PZD_GUARD_FAULT_COMMAND
            ? x_app : x_cmd;
    if (p[PZD_ADRC_FF_PARAMS_DELAY] > PZD_K(0.0)) {
        s[PZD_ADRC_FF_STATE_U_PREV] = s[PZD_ADRC_FF_STATE_U_PEND];
        s[PZD_ADRC_FF_STATE_U_PEND] = u_new;
    } else {
        s[PZD_ADRC_FF_STATE_U_PREV] = u_new;
    }
    sig[PZD_ADRC_FF_SIGNALS_ERROR] = ref - (bad ? s[PZD_ADRC_FF_STATE_X_HAT] : yk);
    sig[PZD_ADRC_FF_SIGNALS_X_CMD] = x_cmd;
    sig[PZD_ADRC_FF_SIGNALS_X_APPLIED] = x_app;
    sig[PZD_ADRC_FF_SIGNALS_X_HAT] = s[PZD_ADRC_FF_STATE_X_HAT];
    sig[PZD_ADRC_FF_SIGNALS_F_HAT] = fh;
    sig[PZD_ADRC_FF_SIGNALS_D_HAT] = -p[PZD_ADRC_FF_PARAMS_D_SCALE] * fh;
    sig[PZD_ADRC_FF_SIGNALS_FAULT] = (PZD_REAL)code;
    if (n_sig > PZD_ADRC_FF_SIGNALS_V_HAT) {
        sig[PZD_ADRC_FF_SIGNALS_V_HAT] = s[PZD_ADRC_FF_STATE_V_HAT];
    }
    return v;
}

#endif
