/* pzd_law_basic.h: the open loop and the linear PI feedback (C99, PZD_REAL-generic):
 * the laws of piezodob.control.basic's OpenLoop and LinearFeedback, written once (the
 * engine runs them; export-c does not ship them). */
#ifndef PZD_LAW_BASIC_H
#define PZD_LAW_BASIC_H

#include "pzd_common.h"
#include "pzd_layouts.h"

/* open loop: the command p[min(k, n_p - 1)] (the last one held; n_p >= 1, k >= 0):
 * basic.open_loop_step */
PZD_HOT PZD_REAL pzd_law_open_loop(const PZD_REAL *p, int64_t n_p, int64_t k)
{
    return p[k < n_p - 1 ? k : n_p - 1];
}

/* u_i = u0 + g r_i + kp e_i + ki (s_i += Ts e_i), e_i = r_i - y_i, for i < n (r: the
 * reference row, one value per coordinate; sig_i = e_i): basic.linear_feedback_step */
PZD_HOT void pzd_law_linear_feedback(const PZD_REAL *p, PZD_REAL *s, int64_t n,
                                     const PZD_REAL *y, const PZD_REAL *r,
                                     PZD_REAL *u_out, PZD_REAL *sig)
{
    int64_t i;
    for (i = 0; i < n; ++i) {
        PZD_REAL e = r[i] - y[i];
        s[i] += p[PZD_LINEAR_FEEDBACK_PARAMS_TS] * e;
        u_out[i] = p[PZD_LINEAR_FEEDBACK_PARAMS_U0] + p[PZD_LINEAR_FEEDBACK_PARAMS_G_FF] * r[i]
                   + p[PZD_LINEAR_FEEDBACK_PARAMS_KP] * e
                   + p[PZD_LINEAR_FEEDBACK_PARAMS_KI] * s[i];
        sig[i] = e;
    }
}

#endif
