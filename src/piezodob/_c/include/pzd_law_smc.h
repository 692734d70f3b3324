/* pzd_law_smc.h: the sliding-mode family, smc, dob-smc, mdob-smc and the first-order
 * smc1, dob-smc1, mdob-smc1 (C99, PZD_REAL-generic): the laws of
 * piezodob.control.piezo_smc's PiezoSMC and PiezoSMC1, written once.
 * Parameters PZD_PIEZO_SMC_PARAMS_* (the velocity estimator's, the guard's and the
 * compensator's blocks), then the packed chains; state PZD_PIEZO_SMC_STATE_*, then the
 * compensator's plays; signals PZD_PIEZO_SMC_SIGNALS_*; modes PZD_SMC_MODE_*. */
#ifndef PZD_LAW_SMC_H
#define PZD_LAW_SMC_H

#include "pzd_common.h"
#include "pzd_layouts.h"
#include "pzd_guard.h"
#include "pzd_compensator.h"
#include "pzd_velocity.h"

/* the force applied over the period starting now: u_new without delay; with one sample
 * of delay the one computed last tick (u_new waits in u_pend): piezo_smc._applied_force */
static inline PZD_REAL pzd_smc_applied_force(const PZD_REAL *p, PZD_REAL *s, PZD_REAL u_new)
{
    if (p[PZD_PIEZO_SMC_PARAMS_DELAY] > PZD_K(0.0)) {
        PZD_REAL u_app = s[PZD_PIEZO_SMC_STATE_U_PEND];
        s[PZD_PIEZO_SMC_STATE_U_PEND] = u_new;
        return u_app;
    }
    return u_new;
}

/* the switching term's sat(S / phi) (sgn(S) for phi <= 0) */
static inline PZD_REAL pzd_smc_switch(PZD_REAL S, PZD_REAL phi)
{
    return phi > PZD_K(0.0) ? pzd_min(PZD_K(1.0), pzd_max(-PZD_K(1.0), S / phi)) : pzd_sign(S);
}

/* whether the observer is on at tick k (k >= int(k_on)) */
static inline int pzd_smc_reached(const PZD_REAL *p, int64_t k)
{
    return k >= (int64_t)p[PZD_PIEZO_SMC_PARAMS_K_ON];
}

/* the last steps of both laws, written once: the switching term (not in the MDOB
 * modes: switching = 0), the exact inverse with the limits and the guard; *code becomes
 * the guard's code, *u_eff the force the voltage applies and *u_app the force the
 * observer is told, through the computation delay (without anti-windup the unreachable
 * force; the applied one after a non-finite command, which the observer must not see);
 * returns the voltage */
static inline PZD_REAL pzd_smc_command(const PZD_REAL *p, PZD_REAL *s, PZD_REAL u,
                                       PZD_REAL S, int switching, int *code,
                                       PZD_REAL *u_eff, PZD_REAL *u_app)
{
    PZD_REAL kk = p[PZD_PIEZO_SMC_PARAMS_K], x_app, v;
    int sat;
    if (switching && p[PZD_PIEZO_SMC_PARAMS_ETA2] > PZD_K(0.0)) {
        u -= p[PZD_PIEZO_SMC_PARAMS_ETA2] * pzd_smc_switch(S, p[PZD_PIEZO_SMC_PARAMS_PHI]);
    }
    v = pzd_guarded_voltage(u / kk, p, PZD_PIEZO_SMC_PARAMS_CB, PZD_PIEZO_SMC_PARAMS_GUARD,
                            s, PZD_PIEZO_SMC_STATE_SIZE, PZD_PIEZO_SMC_STATE_GUARD, &x_app,
                            &sat);
    *code = pzd_guard_code(s, PZD_PIEZO_SMC_STATE_GUARD, *code);
    *u_eff = kk * x_app;
    *u_app = pzd_smc_applied_force(
        p, s, p[PZD_PIEZO_SMC_PARAMS_ANTI_WINDUP] > PZD_K(0.0) || *code == PZD_GUARD_FAULT_COMMAND
                  ? *u_eff : u);
    return v;
}

/* one tick of the first-order modes (PiezoSMC1): piezo_smc._first_order_tick */
PZD_HOT PZD_REAL pzd_law_smc1(int mode, const PZD_REAL *p, PZD_REAL *s, int64_t k,
                              PZD_REAL y, PZD_REAL valid, PZD_REAL r0, PZD_REAL r1,
                              PZD_REAL r2, PZD_REAL *sig)
{
    PZD_REAL c = p[PZD_PIEZO_SMC_PARAMS_C], kk = p[PZD_PIEZO_SMC_PARAMS_K];
    PZD_REAL Ts = p[PZD_PIEZO_SMC_PARAMS_TS], a = p[PZD_PIEZO_SMC_PARAMS_A1];
    PZD_REAL b = PZD_K(1.0) - a;
    int code = pzd_guard_sample(p, PZD_PIEZO_SMC_PARAMS_GUARD, s, PZD_PIEZO_SMC_STATE_GUARD,
                                y, valid, r1, Ts);
    int ok = code == 0, observe;
    PZD_REAL u_last = s[PZD_PIEZO_SMC_STATE_U_EFF]; /* applied over the period just ended */
    PZD_REAL yk, dhat = PZD_K(0.0), x0, S, x_next, u, v, u_eff, u_app;
    if (ok) {
        yk = y;
    } else { /* a bad sample: the model's prediction instead (first tick: rest at 0) */
        yk = k > 0 ? a * s[PZD_PIEZO_SMC_STATE_Y_PREV]
                         + b * (u_last - s[PZD_PIEZO_SMC_STATE_D_HAT]) / kk
                   : PZD_K(0.0);
    }
    observe = mode != PZD_SMC_MODE_SMC1 && pzd_smc_reached(p, k);
    if (observe) {
        if (pzd_eq(s[PZD_PIEZO_SMC_STATE_ACTIVE], PZD_K(0.0))) { /* bumpless switch-on */
            s[PZD_PIEZO_SMC_STATE_D_HAT] = PZD_K(0.0);
            s[PZD_PIEZO_SMC_STATE_ACTIVE] = PZD_K(1.0);
        } else if (ok && s[PZD_PIEZO_SMC_STATE_PREV_OK] > PZD_K(0.0)) {
            /* the force the exact ZOH model needs to explain the last period */
            PZD_REAL d_meas = u_last - (kk / b) * (yk - a * s[PZD_PIEZO_SMC_STATE_Y_PREV]);
            PZD_REAL ell = p[PZD_PIEZO_SMC_PARAMS_ELL];
            PZD_REAL dh = (PZD_K(1.0) - ell) * s[PZD_PIEZO_SMC_STATE_D_HAT] + ell * d_meas;
            if (mode == PZD_SMC_MODE_MDOB1) {
                dh -= p[PZD_PIEZO_SMC_PARAMS_GAMMA] * Ts * s[PZD_PIEZO_SMC_STATE_S_PREV];
            }
            s[PZD_PIEZO_SMC_STATE_D_HAT] = dh;
        }
        dhat = s[PZD_PIEZO_SMC_STATE_D_HAT];
    }
    x0 = yk;
    if (p[PZD_PIEZO_SMC_PARAMS_DELAY] > PZD_K(0.0)) {
        /* the command acts from t_{k+1}: the position there, predicted with the force
         * applied meanwhile, and the reference there */
        /* the nominal model run in parallel on the applied force (kept every tick) */
        PZD_REAL xm = s[PZD_PIEZO_SMC_STATE_X_MODEL];
        PZD_REAL xm1 = a * xm + b * s[PZD_PIEZO_SMC_STATE_U_PEND] / kk;
        s[PZD_PIEZO_SMC_STATE_X_MODEL] = xm1;
        if (observe) { /* with the observer's d_hat */
            x0 = a * yk + b * (s[PZD_PIEZO_SMC_STATE_U_PEND] - dhat) / kk;
        } else {
            /* no observer (smc1, or before it is switched on): the classic Smith
             * predictor, y_k plus the model's increment (exact at rest: the static
             * error of the undelayed law; a y_k + b u_pend / k would double it) */
            x0 = yk + (xm1 - xm);
        }
        r0 = r0 + Ts * (r1 + PZD_K(0.5) * Ts * r2);
        r1 = r1 + Ts * r2;
    }
    S = x0 - r0;
    x_next = r0 + Ts * (r1 + PZD_K(0.5) * Ts * r2); /* the reference one period later */
    u = dhat + (kk / b) * (x_next + p[PZD_PIEZO_SMC_PARAMS_Q1] * S - a * x0);
    v = pzd_smc_command(p, s, u, S, mode != PZD_SMC_MODE_MDOB1, &code, &u_eff, &u_app);
    s[PZD_PIEZO_SMC_STATE_U_EFF] = u_app;
    s[PZD_PIEZO_SMC_STATE_Y_PREV] = yk;
    s[PZD_PIEZO_SMC_STATE_PREV_OK] = ok ? PZD_K(1.0) : PZD_K(0.0);
    s[PZD_PIEZO_SMC_STATE_S_PREV] = S;
    sig[PZD_PIEZO_SMC_SIGNALS_S] = S;
    sig[PZD_PIEZO_SMC_SIGNALS_D_HAT] = dhat;
    sig[PZD_PIEZO_SMC_SIGNALS_U_FORCE] = u_eff;
    sig[PZD_PIEZO_SMC_SIGNALS_V_HAT] = (u_app - dhat - kk * yk) / c; /* the model's */
    sig[PZD_PIEZO_SMC_SIGNALS_FAULT] = (PZD_REAL)code;
    return v;
}

/* one tick of PiezoSMC / PiezoSMC1 at tick k (xdot: the true velocity, read by the
 * oracle estimator only); returns the voltage: piezo_smc.piezo_smc_step */
PZD_HOT PZD_REAL pzd_law_smc(const PZD_REAL *p, PZD_REAL *s, int64_t k, PZD_REAL y,
                             PZD_REAL valid, PZD_REAL r0, PZD_REAL r1, PZD_REAL r2,
                             PZD_REAL xdot, PZD_REAL *sig)
{
    int mode, vel_kind, code, ok, observe;
    PZD_REAL m, c, kk, lam, L, Ts, bad_before, u_prev, yk, v_hat, tau, xd, vd, e, ed, S, pv;
    PZD_REAL x0, v0;
    PZD_REAL dhat = PZD_K(0.0), u, v, u_eff, u_app;
    if (!pzd_ref_finite(r0, r1, r2)) { /* a reference fault: hold, state untouched */
        sig[PZD_PIEZO_SMC_SIGNALS_FAULT] = (PZD_REAL)PZD_GUARD_FAULT_REFERENCE;
        return pzd_guard_hold(p, PZD_PIEZO_SMC_PARAMS_GUARD, s, PZD_PIEZO_SMC_STATE_GUARD);
    }
    mode = (int)p[PZD_PIEZO_SMC_PARAMS_MODE];
    if (mode >= PZD_SMC_MODE_SMC1) {
        return pzd_law_smc1(mode, p, s, k, y, valid, r0, r1, r2, sig);
    }
    m = p[PZD_PIEZO_SMC_PARAMS_M];
    c = p[PZD_PIEZO_SMC_PARAMS_C];
    kk = p[PZD_PIEZO_SMC_PARAMS_K];
    lam = p[PZD_PIEZO_SMC_PARAMS_LAM];
    L = p[PZD_PIEZO_SMC_PARAMS_L];
    Ts = p[PZD_PIEZO_SMC_PARAMS_TS];
    vel_kind = (int)p[PZD_PIEZO_SMC_PARAMS_VEL_KIND];
    bad_before = s[PZD_PIEZO_SMC_STATE_GUARD_BAD];
    code = pzd_guard_sample(p, PZD_PIEZO_SMC_PARAMS_GUARD, s, PZD_PIEZO_SMC_STATE_GUARD, y,
                            valid, r1, Ts);
    ok = code == 0;
    u_prev = s[PZD_PIEZO_SMC_STATE_U_EFF] - s[PZD_PIEZO_SMC_STATE_D_HAT];
    if (ok) {
        yk = y;
        if (bad_before >= p[PZD_PIEZO_SMC_PARAMS_GUARD_TIMEOUT_TICKS]) {
            s[PZD_PIEZO_SMC_STATE_VELOCITY_STARTED] = PZD_K(0.0); /* re-acquire */
        }
        v_hat = vel_kind == PZD_VEL_ORACLE
                ? xdot
                : pzd_velocity_step(vel_kind, p, PZD_PIEZO_SMC_PARAMS_VELOCITY, s,
                                    PZD_PIEZO_SMC_STATE_VELOCITY, yk, u_prev);
    } else if (k > 0) {
        /* a bad sample: the state the nominal model reaches from the last one under the
         * net force applied over the period just ended (its exact ZOH step), not the
         * last sample extrapolated at a held velocity: the law then acts on a state that
         * answers its own commands, so the stage follows the feedforward of the model
         * whatever the gains, instead of being pushed by the gain times a fictitious
         * error (a stuck sensor: the samples before the guard caught it slowed the
         * velocity estimate, which the extrapolation kept) */
        const PZD_REAL *ad = p + PZD_PIEZO_SMC_PARAMS_PRED_AD;
        const PZD_REAL *bd = p + PZD_PIEZO_SMC_PARAMS_PRED_BD;
        PZD_REAL yp = s[PZD_PIEZO_SMC_STATE_Y_PREV];
        PZD_REAL vp = vel_kind == PZD_VEL_ORACLE ? s[PZD_PIEZO_SMC_STATE_V_PREV]
                                                 : s[PZD_PIEZO_SMC_STATE_VELOCITY_V];
        PZD_REAL vm = ad[2] * yp + ad[3] * vp + bd[1] * u_prev;
        yk = ad[0] * yp + ad[1] * vp + bd[0] * u_prev;
        if (vel_kind == PZD_VEL_ORACLE) {
            v_hat = xdot;
        } else {
            (void)pzd_velocity_hold(vel_kind, p, PZD_PIEZO_SMC_PARAMS_VELOCITY, s,
                                    PZD_PIEZO_SMC_STATE_VELOCITY, yk, u_prev);
            s[PZD_PIEZO_SMC_STATE_VELOCITY_V] = vm;
            v_hat = vm;
        }
    } else { /* no sample yet: at rest at the last valid one (none: 0) */
        yk = s[PZD_PIEZO_SMC_STATE_GUARD_LAST];
        v_hat = vel_kind == PZD_VEL_ORACLE
                ? xdot
                : pzd_velocity_hold(vel_kind, p, PZD_PIEZO_SMC_PARAMS_VELOCITY, s,
                                    PZD_PIEZO_SMC_STATE_VELOCITY, yk, u_prev);
    }
    observe = mode != PZD_SMC_MODE_SMC && pzd_smc_reached(p, k);
    pv = -L * m * v_hat;
    if (observe) {
        if (pzd_eq(s[PZD_PIEZO_SMC_STATE_ACTIVE], PZD_K(0.0))) { /* bumpless: d_hat = 0 */
            s[PZD_PIEZO_SMC_STATE_Z] = -pv;
            s[PZD_PIEZO_SMC_STATE_ACTIVE] = PZD_K(1.0);
            dhat = s[PZD_PIEZO_SMC_STATE_Z] + pv;
        } else if (!ok) { /* frozen on a bad sample: d_hat kept, z so that it stays */
            dhat = s[PZD_PIEZO_SMC_STATE_D_HAT];
            s[PZD_PIEZO_SMC_STATE_Z] = dhat - pv;
        } else {
            dhat = s[PZD_PIEZO_SMC_STATE_Z] + pv;
        }
    }
    /* the state the law acts on: y_k, v_k; with delay the state at t_{k+1}, where the
     * command acts: the nominal model's exact ZOH step from (y_k, v_k) under the net
     * force applied meanwhile, u_pend - d_hat (a one-step Smith predictor) */
    x0 = yk;
    v0 = v_hat;
    if (p[PZD_PIEZO_SMC_PARAMS_DELAY] > PZD_K(0.0)) {
        const PZD_REAL *ad = p + PZD_PIEZO_SMC_PARAMS_PRED_AD;
        const PZD_REAL *bd = p + PZD_PIEZO_SMC_PARAMS_PRED_BD;
        PZD_REAL un = s[PZD_PIEZO_SMC_STATE_U_PEND] - dhat;
        x0 = ad[0] * yk + ad[1] * v_hat + bd[0] * un;
        v0 = ad[2] * yk + ad[3] * v_hat + bd[1] * un;
    }
    /* the reference previewed by tau (with delay the command acts from t_{k+1}) */
    tau = p[PZD_PIEZO_SMC_PARAMS_PREVIEW] + p[PZD_PIEZO_SMC_PARAMS_DELAY] * Ts;
    xd = r0 + tau * (r1 + PZD_K(0.5) * tau * r2);
    vd = r1 + tau * r2;
    e = x0 - xd;
    ed = v0 - vd;
    S = ed + lam * e;
    u = c * v0 + kk * x0 + m * (r2 - lam * ed) + dhat - p[PZD_PIEZO_SMC_PARAMS_ETA1] * S;
    /* the exact inverse from the forward memory; the limits; the force really commanded */
    v = pzd_smc_command(p, s, u, S, mode != PZD_SMC_MODE_MDOB, &code, &u_eff, &u_app);
    if (observe && ok) { /* the observer, frozen on bad samples */
        PZD_REAL upd = L * (u_app - c * v_hat - kk * yk - dhat);
        if (mode == PZD_SMC_MODE_MDOB) {
            upd -= p[PZD_PIEZO_SMC_PARAMS_GAMMA] * S;
        }
        s[PZD_PIEZO_SMC_STATE_Z] += Ts * upd;
    }
    s[PZD_PIEZO_SMC_STATE_U_EFF] = u_app;
    s[PZD_PIEZO_SMC_STATE_D_HAT] = dhat;
    s[PZD_PIEZO_SMC_STATE_Y_PREV] = yk; /* the state a bad sample's prediction starts */
    if (vel_kind == PZD_VEL_ORACLE) { /* and the oracle's velocity it starts from */
        s[PZD_PIEZO_SMC_STATE_V_PREV] = v_hat;
    }
    sig[PZD_PIEZO_SMC_SIGNALS_S] = S;
    sig[PZD_PIEZO_SMC_SIGNALS_D_HAT] = dhat;
    sig[PZD_PIEZO_SMC_SIGNALS_U_FORCE] = u_eff;
    sig[PZD_PIEZO_SMC_SIGNALS_V_HAT] = v_hat;
    sig[PZD_PIEZO_SMC_SIGNALS_FAULT] = (PZD_REAL)code;
    return v;
}

#endif
