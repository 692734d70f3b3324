/* pzd_velocity.h: the velocity estimators of the sliding-mode controllers (C99,
 * PZD_REAL-generic): the one source of piezodob.control.velocity's kernels
 * (velocity_step, _model_predict, velocity_hold), same arithmetic in the same order.
 * Parameters q[qo ..] in the layout of the kind (PZD_FILTERED_DIFFERENCE_*,
 * PZD_LEVANT_*, PZD_MODEL_OBSERVER_*), state s[so ..] (PZD_VELOCITY_STATE_*).  The
 * oracle (PZD_VEL_ORACLE) is the caller's: it reads the true velocity itself. */
#ifndef PZD_VELOCITY_H
#define PZD_VELOCITY_H

#include "pzd_common.h"
#include "pzd_layouts.h"
#include "pzd_guard.h"

/* the sign of a: 1, -1, or 0 (also for a NaN) */
static inline PZD_REAL pzd_sign(PZD_REAL a)
{
    return a > PZD_K(0.0) ? PZD_K(1.0) : (a < PZD_K(0.0) ? -PZD_K(1.0) : PZD_K(0.0));
}

/* the model observer's one-period prediction Ad [x, v] + Bd u_prev:
 * velocity._model_predict */
static inline void pzd_model_predict(const PZD_REAL *q, int qo, const PZD_REAL *s, int so,
                                     PZD_REAL u_prev, PZD_REAL *xp, PZD_REAL *vp)
{
    PZD_REAL x = s[so + PZD_VELOCITY_STATE_X], v = s[so + PZD_VELOCITY_STATE_V];
    *xp = q[qo + PZD_MODEL_OBSERVER_AD] * x + q[qo + PZD_MODEL_OBSERVER_AD + 1] * v
          + q[qo + PZD_MODEL_OBSERVER_BD] * u_prev;
    *vp = q[qo + PZD_MODEL_OBSERVER_AD + 2] * x + q[qo + PZD_MODEL_OBSERVER_AD + 3] * v
          + q[qo + PZD_MODEL_OBSERVER_BD + 1] * u_prev;
}

/* advance the estimator of kind with the sample y; returns the velocity estimate
 * (u_prev: the net force of the last period, for the model observer):
 * velocity.velocity_step */
PZD_HOT PZD_REAL pzd_velocity_step(int kind, const PZD_REAL *q, int qo, PZD_REAL *s,
                                   int so, PZD_REAL y, PZD_REAL u_prev)
{
    PZD_REAL xp, vp, innov;
    if (pzd_eq(s[so + PZD_VELOCITY_STATE_STARTED], PZD_K(0.0))) {
        s[so + PZD_VELOCITY_STATE_X] = y;
        s[so + PZD_VELOCITY_STATE_V] = PZD_K(0.0);
        s[so + PZD_VELOCITY_STATE_SPARE] = PZD_K(0.0);
        s[so + PZD_VELOCITY_STATE_STARTED] = PZD_K(1.0);
        return PZD_K(0.0);
    }
    if (kind == PZD_VEL_FILTERED) {
        PZD_REAL a = q[qo + PZD_FILTERED_DIFFERENCE_A];
        PZD_REAL v = a * s[so + PZD_VELOCITY_STATE_V]
                     + (PZD_K(1.0) - a) * (y - s[so + PZD_VELOCITY_STATE_X])
                           / q[qo + PZD_FILTERED_DIFFERENCE_TS];
        s[so + PZD_VELOCITY_STATE_X] = y;
        s[so + PZD_VELOCITY_STATE_V] = v;
        return v;
    }
    if (kind == PZD_VEL_LEVANT) {
        PZD_REAL L = q[qo + PZD_LEVANT_L], Ts = q[qo + PZD_LEVANT_TS];
        PZD_REAL d = s[so + PZD_VELOCITY_STATE_X] - y;
        PZD_REAL sg = pzd_sign(d);
        PZD_REAL z0 = s[so + PZD_VELOCITY_STATE_X]
                      + Ts * (-q[qo + PZD_LEVANT_LAMBDA1] * PZD_SQRT(L * PZD_FABS(d)) * sg
                              + s[so + PZD_VELOCITY_STATE_V]);
        PZD_REAL z1 = s[so + PZD_VELOCITY_STATE_V] + Ts * (-q[qo + PZD_LEVANT_LAMBDA0] * L * sg);
        s[so + PZD_VELOCITY_STATE_X] = z0;
        s[so + PZD_VELOCITY_STATE_V] = z1;
        return z1;
    }
    /* model observer: predict with the held net force, correct with the sample */
    pzd_model_predict(q, qo, s, so, u_prev, &xp, &vp);
    innov = y - xp;
    s[so + PZD_VELOCITY_STATE_X] = xp + q[qo + PZD_MODEL_OBSERVER_K] * innov;
    s[so + PZD_VELOCITY_STATE_V] = vp + q[qo + PZD_MODEL_OBSERVER_K + 1] * innov;
    return s[so + PZD_VELOCITY_STATE_V];
}

/* advance the estimator over a tick without a valid sample; returns the held estimate
 * (the difference-based ones take y_pred as their last position, the model observer
 * predicts without a correction): velocity.velocity_hold */
static inline PZD_REAL pzd_velocity_hold(int kind, const PZD_REAL *q, int qo, PZD_REAL *s,
                                         int so, PZD_REAL y_pred, PZD_REAL u_prev)
{
    if (kind == PZD_VEL_MODEL && !pzd_eq(s[so + PZD_VELOCITY_STATE_STARTED], PZD_K(0.0))) {
        PZD_REAL xp, vp;
        pzd_model_predict(q, qo, s, so, u_prev, &xp, &vp);
        s[so + PZD_VELOCITY_STATE_X] = xp;
        s[so + PZD_VELOCITY_STATE_V] = vp;
    } else if (!pzd_eq(s[so + PZD_VELOCITY_STATE_STARTED], PZD_K(0.0))) {
        s[so + PZD_VELOCITY_STATE_X] = y_pred;
    }
    return s[so + PZD_VELOCITY_STATE_V];
}

#endif
