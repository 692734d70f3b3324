/* pzd_law_pid.h: PID with inverse feedforward, pid-ff (C99, PZD_REAL-generic): the law
 * of piezodob.control.pid.PIDFeedforward, written once.  Parameters PZD_PID_FF_PARAMS_* (the
 * compensator's and the guard's blocks inside), then the packed chains; state
 * PZD_PID_FF_STATE_* (the guard's block inside), then the compensator's plays; signals
 * PZD_PID_FF_SIGNALS_*. */
#ifndef PZD_LAW_PID_H
#define PZD_LAW_PID_H

#include "pzd_common.h"
#include "pzd_layouts.h"
#include "pzd_guard.h"
#include "pzd_compensator.h"

/* one tick (the sample y, valid 0 on a dropout; the reference and its derivatives);
 * returns the voltage; sig: all PZD_PID_FF_SIGNALS_SIZE signals */
PZD_HOT PZD_REAL pzd_law_pid(const PZD_REAL *p, PZD_REAL *s, PZD_REAL y, PZD_REAL valid,
                             PZD_REAL r0, PZD_REAL r1, PZD_REAL r2, PZD_REAL *sig)
{
    PZD_REAL kp, ki, kd, tau, Ts, xd, e, d, integral, x_cmd, x_app, v;
    int code, bad, sat;
    if (!pzd_ref_finite(r0, r1, r2)) { /* a reference fault: hold, state untouched */
        sig[PZD_PID_FF_SIGNALS_FAULT] = (PZD_REAL)PZD_GUARD_FAULT_REFERENCE;
        return pzd_guard_hold(p, PZD_PID_FF_PARAMS_GUARD, s, PZD_PID_FF_STATE_GUARD);
    }
    kp = p[PZD_PID_FF_PARAMS_KP];
    ki = p[PZD_PID_FF_PARAMS_KI];
    kd = p[PZD_PID_FF_PARAMS_KD];
    tau = p[PZD_PID_FF_PARAMS_TAU_D];
    Ts = p[PZD_PID_FF_PARAMS_TS];
    xd = r0;
    if (p[PZD_PID_FF_PARAMS_DELAY] > PZD_K(0.0)) {
        /* the command acts from t_{k+1}: feed the reference there forward */
        xd += Ts * (r1 + PZD_K(0.5) * Ts * r2);
    }
    code = pzd_guard_sample(p, PZD_PID_FF_PARAMS_GUARD, s, PZD_PID_FF_STATE_GUARD, y, valid,
                            r1, Ts);
    bad = code != 0 || !isfinite(y) || pzd_eq(valid, PZD_K(0.0));
    sig[PZD_PID_FF_SIGNALS_FAULT] = (PZD_REAL)code;
    if (bad && !pzd_eq(s[PZD_PID_FF_STATE_STARTED], PZD_K(0.0))) {
        /* a sample the guard rejects: hold the last error, freeze I and D */
        x_cmd = xd + kp * s[PZD_PID_FF_STATE_E_PREV] + ki * s[PZD_PID_FF_STATE_INTEGRAL]
                + s[PZD_PID_FF_STATE_DERIVATIVE];
        v = pzd_guarded_voltage(x_cmd, p, PZD_PID_FF_PARAMS_CB, PZD_PID_FF_PARAMS_GUARD, s,
                                PZD_PID_FF_STATE_SIZE, PZD_PID_FF_STATE_GUARD, &x_app, &sat);
        sig[PZD_PID_FF_SIGNALS_FAULT] =
            (PZD_REAL)pzd_guard_code(s, PZD_PID_FF_STATE_GUARD, code);
        sig[PZD_PID_FF_SIGNALS_ERROR] = s[PZD_PID_FF_STATE_E_PREV];
        sig[PZD_PID_FF_SIGNALS_X_CMD] = x_cmd;
        sig[PZD_PID_FF_SIGNALS_X_APPLIED] = x_app;
        sig[PZD_PID_FF_SIGNALS_INTEGRAL] = s[PZD_PID_FF_STATE_INTEGRAL];
        sig[PZD_PID_FF_SIGNALS_DERIVATIVE] = s[PZD_PID_FF_STATE_DERIVATIVE];
        return v;
    }
    e = !bad ? r0 - y : PZD_K(0.0);
    if (pzd_eq(s[PZD_PID_FF_STATE_STARTED], PZD_K(0.0))) { /* no derivative kick at first */
        s[PZD_PID_FF_STATE_E_PREV] = e;
        s[PZD_PID_FF_STATE_STARTED] = PZD_K(1.0);
    }
    d = (tau * s[PZD_PID_FF_STATE_DERIVATIVE] + kd * (e - s[PZD_PID_FF_STATE_E_PREV]))
        / (tau + Ts);
    integral = s[PZD_PID_FF_STATE_INTEGRAL] + Ts * e;
    x_cmd = xd + kp * e + ki * integral + d;
    v = pzd_guarded_voltage(x_cmd, p, PZD_PID_FF_PARAMS_CB, PZD_PID_FF_PARAMS_GUARD, s,
                            PZD_PID_FF_STATE_SIZE, PZD_PID_FF_STATE_GUARD, &x_app, &sat);
    if (p[PZD_PID_FF_PARAMS_ANTI_WINDUP] > PZD_K(0.0) && (PZD_REAL)sat * e > PZD_K(0.0)) {
        /* conditional integration: the clamped side would be pushed further; freeze */
        integral = s[PZD_PID_FF_STATE_INTEGRAL];
    }
    s[PZD_PID_FF_STATE_INTEGRAL] = integral;
    s[PZD_PID_FF_STATE_DERIVATIVE] = d;
    s[PZD_PID_FF_STATE_E_PREV] = e;
    sig[PZD_PID_FF_SIGNALS_FAULT] = (PZD_REAL)pzd_guard_code(s, PZD_PID_FF_STATE_GUARD, code);
    sig[PZD_PID_FF_SIGNALS_ERROR] = e;
    sig[PZD_PID_FF_SIGNALS_X_CMD] = x_cmd;
    sig[PZD_PID_FF_SIGNALS_X_APPLIED] = x_app;
    sig[PZD_PID_FF_SIGNALS_INTEGRAL] = integral;
    sig[PZD_PID_FF_SIGNALS_DERIVATIVE] = d;
    return v;
}

#endif
