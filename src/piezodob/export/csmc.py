"""The C of the sliding-mode family (``smc``, ``dob-smc``, ``mdob-smc`` and the
first-order ``smc1``, ``dob-smc1``, ``mdob-smc1``: one kernel,
:func:`piezodob.control.piezo_smc.piezo_smc_step`), with its velocity estimators
(:mod:`piezodob.control.velocity`: the filtered difference, Levant's differentiator,
the model observer), in the kernel's order of operations."""

from __future__ import annotations

__all__ = ["SMC_C"]

SMC_C = r"""
/* the observers' switch-on: at least k_on ticks since pzd_init */
static int pzd_reached(const pzd_state_t *s, PZD_REAL k_on)
{
    return (PZD_REAL)pzd_elapsed(s) >= k_on;
}

/* the force applied over the period starting now (one sample of delay: last tick's) */
static PZD_REAL pzd_applied_force(const PZD_REAL *q, PZD_REAL *x, PZD_REAL u_new)
{
    if (q[PZD_P_DELAY] > 0) {
        PZD_REAL u_app = x[PZD_S_U_PEND];
        x[PZD_S_U_PEND] = u_new;
        return u_app;
    }
    return u_new;
}

static PZD_REAL pzd_sign(PZD_REAL a) { return a > 0 ? 1 : (a < 0 ? -1 : 0); }

/* the switching term's sat(S / phi) (sgn(S) for phi = 0) */
static PZD_REAL pzd_switch(PZD_REAL S, PZD_REAL phi)
{
    return phi > 0 ? pzd_min(1, pzd_max(-1, S / phi)) : pzd_sign(S);
}

/* velocity estimators: parameters q[qo ..], state s[so ..] (velocity.velocity_step) */
static void pzd_model_predict(const PZD_REAL *q, int qo, const PZD_REAL *s, int so,
                              PZD_REAL u_prev, PZD_REAL *xp, PZD_REAL *vp)
{
    PZD_REAL x = s[so + PZD_VS_X], v = s[so + PZD_VS_V];
    *xp = q[qo + PZD_VM_AD] * x + q[qo + PZD_VM_AD + 1] * v + q[qo + PZD_VM_BD] * u_prev;
    *vp = q[qo + PZD_VM_AD + 2] * x + q[qo + PZD_VM_AD + 3] * v
          + q[qo + PZD_VM_BD + 1] * u_prev;
}

static PZD_REAL pzd_velocity_step(int kind, const PZD_REAL *q, int qo, PZD_REAL *s, int so,
                                  PZD_REAL y, PZD_REAL u_prev)
{
    PZD_REAL xp, vp, innov;
    if (pzd_eq(s[so + PZD_VS_STARTED], 0)) {
        s[so + PZD_VS_X] = y;
        s[so + PZD_VS_V] = 0;
        s[so + PZD_VS_SPARE] = 0;
        s[so + PZD_VS_STARTED] = 1;
        return 0;
    }
    if (kind == 0) { /* filtered difference */
        PZD_REAL a = q[qo + PZD_VF_A];
        PZD_REAL v = a * s[so + PZD_VS_V] + (1 - a) * (y - s[so + PZD_VS_X]) / q[qo + PZD_VF_TS];
        s[so + PZD_VS_X] = y;
        s[so + PZD_VS_V] = v;
        return v;
    }
    if (kind == 1) { /* Levant's differentiator */
        PZD_REAL L = q[qo + PZD_VL_L], Ts = q[qo + PZD_VL_TS];
        PZD_REAL d = s[so + PZD_VS_X] - y;
        PZD_REAL sg = pzd_sign(d);
        PZD_REAL z0 = s[so + PZD_VS_X]
                      + Ts * (-q[qo + PZD_VL_LAMBDA1] * PZD_SQRT(L * PZD_FABS(d)) * sg
                            + s[so + PZD_VS_V]);
        PZD_REAL z1 = s[so + PZD_VS_V] + Ts * (-q[qo + PZD_VL_LAMBDA0] * L * sg);
        s[so + PZD_VS_X] = z0;
        s[so + PZD_VS_V] = z1;
        return z1;
    }
    /* model observer: predict with the held net force, correct with the sample */
    pzd_model_predict(q, qo, s, so, u_prev, &xp, &vp);
    innov = y - xp;
    s[so + PZD_VS_X] = xp + q[qo + PZD_VM_K] * innov;
    s[so + PZD_VS_V] = vp + q[qo + PZD_VM_K + 1] * innov;
    return s[so + PZD_VS_V];
}

static PZD_REAL pzd_velocity_hold(int kind, const PZD_REAL *q, int qo, PZD_REAL *s, int so,
                                  PZD_REAL y_pred, PZD_REAL u_prev)
{
    if (kind == 2 && !pzd_eq(s[so + PZD_VS_STARTED], 0)) {
        PZD_REAL xp, vp;
        pzd_model_predict(q, qo, s, so, u_prev, &xp, &vp);
        s[so + PZD_VS_X] = xp;
        s[so + PZD_VS_V] = vp;
    } else if (!pzd_eq(s[so + PZD_VS_STARTED], 0)) {
        s[so + PZD_VS_X] = y_pred;
    }
    return s[so + PZD_VS_V];
}

/* the compensated voltage of a force command u [N] and the force it stands for */
static PZD_REAL pzd_smc_voltage(PZD_REAL u, const PZD_REAL *q, PZD_REAL *x, PZD_REAL *u_eff)
{
    PZD_REAL kk = q[PZD_P_K];
    PZD_REAL v = pzd_inverse_voltage(u / kk, q, PZD_P_CB, x, PZD_S_HEAD);
    PZD_REAL x_app;
    v = pzd_guard_limit(q, PZD_P_GUARD, x, PZD_S_GUARD, v); /* finite from here */
    v = pzd_min(q[PZD_P_CB_V_MAX], pzd_max(q[PZD_P_CB_V_MIN], v));
    pzd_guard_store(x, PZD_S_GUARD, v);
    x_app = pzd_apply_voltage(v, q, PZD_P_CB, x, PZD_S_HEAD);
    pzd_guard_model(x, PZD_S_GUARD, x_app);
    *u_eff = kk * x_app;
    return v;
}

/* the first-order modes: smc1 (3), dob-smc1 (4), mdob-smc1 (5) */
static PZD_REAL pzd_first_order(int mode, pzd_state_t *st, const PZD_REAL *q, PZD_REAL y,
                                PZD_REAL valid, PZD_REAL ref, PZD_REAL ref_d, PZD_REAL ref_dd)
{
    PZD_REAL *x = st->x;
    PZD_REAL c = q[PZD_P_C], kk = q[PZD_P_K], Ts = q[PZD_P_TS], a = q[PZD_P_A1];
    PZD_REAL b = 1 - a;
    int code = pzd_guard_sample(q, PZD_P_GUARD, x, PZD_S_GUARD, y, valid, ref_d, Ts);
    int ok = code == 0, observe;
    PZD_REAL u_last = x[PZD_S_U_EFF], yk, dhat = 0, r0 = ref, r1 = ref_d, r2 = ref_dd;
    PZD_REAL x0, S, x_next, u, v, u_eff, u_obs, u_app;
    if (ok) {
        yk = y;
    } else { /* a bad sample: the model's prediction (first tick: rest at 0) */
        yk = pzd_elapsed(st) > 0u ? a * x[PZD_S_Y_PREV] + b * (u_last - x[PZD_S_D_HAT]) / kk
                                  : 0;
    }
    observe = mode != 3 && pzd_reached(st, q[PZD_P_K_ON]);
    if (observe) {
        if (pzd_eq(x[PZD_S_ACTIVE], 0)) { /* bumpless switch-on */
            x[PZD_S_D_HAT] = 0;
            x[PZD_S_ACTIVE] = 1;
        } else if (ok && x[PZD_S_PREV_OK] > 0) {
            /* the force the exact ZOH model needs to explain the last period */
            PZD_REAL d_meas = u_last - (kk / b) * (yk - a * x[PZD_S_Y_PREV]);
            PZD_REAL ell = q[PZD_P_ELL];
            PZD_REAL dh = (1 - ell) * x[PZD_S_D_HAT] + ell * d_meas;
            if (mode == 5) {
                dh -= q[PZD_P_GAMMA] * Ts * x[PZD_S_S_PREV];
            }
            x[PZD_S_D_HAT] = dh;
        }
        dhat = x[PZD_S_D_HAT];
    }
    x0 = yk;
    if (q[PZD_P_DELAY] > 0) { /* the position and the reference at t_{k+1} */
        x0 = a * yk + b * (x[PZD_S_U_PEND] - dhat) / kk;
        r0 = r0 + Ts * (r1 + PZD_K(0.5) * Ts * r2);
        r1 = r1 + Ts * r2;
    }
    S = x0 - r0;
    x_next = r0 + Ts * (r1 + PZD_K(0.5) * Ts * r2);
    u = dhat + (kk / b) * (x_next + q[PZD_P_Q1] * S - a * x0);
    if (mode != 5 && q[PZD_P_ETA2] > 0) {
        u -= q[PZD_P_ETA2] * pzd_switch(S, q[PZD_P_PHI]);
    }
    v = pzd_smc_voltage(u, q, x, &u_eff);
    code = pzd_guard_code(x, PZD_S_GUARD, code);
    u_obs = q[PZD_P_ANTI_WINDUP] > 0 || code == 6 ? u_eff : u;
    u_app = pzd_applied_force(q, x, u_obs);
    x[PZD_S_U_EFF] = u_app;
    x[PZD_S_Y_PREV] = yk;
    x[PZD_S_PREV_OK] = ok ? 1 : 0;
    x[PZD_S_S_PREV] = S;
    st->sig[PZD_SIG_S] = S;
    st->sig[PZD_SIG_D_HAT] = dhat;
    st->sig[PZD_SIG_U_FORCE] = u_eff;
    st->sig[PZD_SIG_V_HAT] = (u_app - dhat - kk * yk) / c;
    st->sig[PZD_SIG_FAULT] = (PZD_REAL)code;
    return v;
}

static PZD_REAL pzd_law(pzd_state_t *st, const PZD_REAL *q, PZD_REAL y, int y_valid,
                        PZD_REAL ref, PZD_REAL ref_d, PZD_REAL ref_dd)
{
    PZD_REAL *x = st->x;
    int mode = (int)q[PZD_P_MODE], vel_kind = (int)q[PZD_P_VEL_KIND], code, ok, observe;
    PZD_REAL valid = y_valid ? 1 : 0, m, c, kk, lam, L, Ts, bad_before, u_prev, yk, v_hat;
    PZD_REAL tau, xd, vd, e, ed, S, pv, dhat = 0, u, v, u_eff, u_obs, u_app;
    if (!pzd_ref_finite(ref, ref_d, ref_dd)) { /* a reference fault: hold, state kept */
        st->sig[PZD_SIG_FAULT] = 7;
        return pzd_guard_hold(q, PZD_P_GUARD, x, PZD_S_GUARD);
    }
    if (mode >= 3) {
        return pzd_first_order(mode, st, q, y, valid, ref, ref_d, ref_dd);
    }
    m = q[PZD_P_M];
    c = q[PZD_P_C];
    kk = q[PZD_P_K];
    lam = q[PZD_P_LAM];
    L = q[PZD_P_L];
    Ts = q[PZD_P_TS];
    bad_before = x[PZD_S_GUARD_BAD];
    code = pzd_guard_sample(q, PZD_P_GUARD, x, PZD_S_GUARD, y, valid, ref_d, Ts);
    ok = code == 0;
    u_prev = x[PZD_S_U_EFF] - x[PZD_S_D_HAT];
    if (ok) {
        yk = y;
        if (bad_before >= q[PZD_P_GUARD_TIMEOUT_TICKS]) { /* re-acquire after a timeout */
            x[PZD_S_VELOCITY_STARTED] = 0;
        }
        v_hat = pzd_velocity_step(vel_kind, q, PZD_P_VELOCITY, x, PZD_S_VELOCITY, yk, u_prev);
    } else { /* a bad sample: predict it, hold the velocity */
        yk = x[PZD_S_GUARD_LAST] + x[PZD_S_VELOCITY_V] * Ts * x[PZD_S_GUARD_BAD];
        v_hat = pzd_velocity_hold(vel_kind, q, PZD_P_VELOCITY, x, PZD_S_VELOCITY, yk, u_prev);
    }
    /* the reference previewed by tau (with delay the command acts from t_{k+1}) */
    tau = q[PZD_P_PREVIEW] + q[PZD_P_DELAY] * Ts;
    xd = ref + tau * (ref_d + PZD_K(0.5) * tau * ref_dd);
    vd = ref_d + tau * ref_dd;
    e = yk - xd;
    ed = v_hat - vd;
    S = ed + lam * e;
    observe = mode != 0 && pzd_reached(st, q[PZD_P_K_ON]);
    pv = -L * m * v_hat;
    if (observe) {
        if (pzd_eq(x[PZD_S_ACTIVE], 0)) { /* bumpless switch-on: d_hat = 0 */
            x[PZD_S_Z] = -pv;
            x[PZD_S_ACTIVE] = 1;
        }
        dhat = x[PZD_S_Z] + pv;
    }
    u = c * v_hat + kk * yk + m * (ref_dd - lam * ed) + dhat - q[PZD_P_ETA1] * S;
    if (mode != 2 && q[PZD_P_ETA2] > 0) {
        u -= q[PZD_P_ETA2] * pzd_switch(S, q[PZD_P_PHI]);
    }
    v = pzd_smc_voltage(u, q, x, &u_eff);
    code = pzd_guard_code(x, PZD_S_GUARD, code);
    u_obs = q[PZD_P_ANTI_WINDUP] > 0 || code == 6 ? u_eff : u;
    u_app = pzd_applied_force(q, x, u_obs);
    if (observe && ok) { /* the observer, frozen on bad samples */
        PZD_REAL upd = L * (u_app - c * v_hat - kk * yk - dhat);
        if (mode == 2) {
            upd -= q[PZD_P_GAMMA] * S;
        }
        x[PZD_S_Z] += Ts * upd;
    }
    x[PZD_S_U_EFF] = u_app;
    x[PZD_S_D_HAT] = dhat;
    st->sig[PZD_SIG_S] = S;
    st->sig[PZD_SIG_D_HAT] = dhat;
    st->sig[PZD_SIG_U_FORCE] = u_eff;
    st->sig[PZD_SIG_V_HAT] = v_hat;
    st->sig[PZD_SIG_FAULT] = (PZD_REAL)code;
    return v;
}
"""
