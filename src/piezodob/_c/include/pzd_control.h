/* pzd_control.h: the built-in controllers as the engine runs them (C99, double): one
 * step per kind with one signature, what the compiled loops and
 * piezodob._c._control.step(kind, p, s, k, y, ref, oracle, u_out, sig) run:
 *
 *   p[0 .. n_p)      the controller's parameters (controller.params())
 *   s[0 .. n_s)      its state, updated in place
 *   k                the tick (>= 0)
 *   y[0 .. 3)        the piezo sample (PZD_PIEZO_SAMPLE_*: value, valid, applied)
 *   ref[0 .. 3)      the reference and its first two derivatives at tick k
 *   oracle[0 .. 3)   the true x, x', f_ext (PZD_PIEZO_ORACLE_*), read only by the
 *                    oracle velocity (OracleVelocity) of the sliding-mode kind
 *   u_out[0]         receives the command [V]
 *   sig[0 .. n_sig)  receives the signals
 *
 * pzd_ctrl_check validates the sizes and every offset stored in p before a run (the
 * steps trust them: call it once, before the loop).  The laws are the PZD_REAL-generic
 * pzd_law_*.h that export-c ships. */
#ifndef PZD_CONTROL_H
#define PZD_CONTROL_H

#include "pzd_common.h"
#include "pzd_layouts.h"
#include "pzd_guard.h"
#include "pzd_compensator.h"
#include "pzd_velocity.h"
#include "pzd_law_basic.h"
#include "pzd_law_ff.h"
#include "pzd_law_pid.h"
#include "pzd_law_smc.h"
#include "pzd_law_adrc.h"

static inline void pzd_ctrl_step_open_loop(const double *p, int64_t n_p, double *s,
                                           int64_t n_s, int64_t k, double *y,
                                           const double *ref, const double *oracle,
                                           double *u_out, double *sig, int64_t n_sig)
{
    (void)s; (void)n_s; (void)y; (void)ref; (void)oracle; (void)sig; (void)n_sig;
    u_out[0] = pzd_law_open_loop(p, n_p, k);
}

/* one coordinate (the piezo loop's): n = min(n_s, 1) */
static inline void pzd_ctrl_step_linear_feedback(const double *p, int64_t n_p, double *s,
                                                 int64_t n_s, int64_t k, double *y,
                                                 const double *ref, const double *oracle,
                                                 double *u_out, double *sig, int64_t n_sig)
{
    (void)n_p; (void)k; (void)oracle; (void)n_sig;
    pzd_law_linear_feedback(p, s, n_s < 1 ? n_s : 1, y, ref, u_out, sig);
}

static inline void pzd_ctrl_step_inverse_feedforward(const double *p, int64_t n_p,
                                                     double *s, int64_t n_s, int64_t k,
                                                     double *y, const double *ref,
                                                     const double *oracle, double *u_out,
                                                     double *sig, int64_t n_sig)
{
    (void)n_p; (void)n_s; (void)k; (void)oracle; (void)n_sig;
    u_out[0] = pzd_law_ff(p, s, y[PZD_PIEZO_SAMPLE_VALUE], y[PZD_PIEZO_SAMPLE_VALID], ref[0],
                          ref[1], ref[2], sig);
}

static inline void pzd_ctrl_step_pid_ff(const double *p, int64_t n_p, double *s, int64_t n_s,
                                        int64_t k, double *y, const double *ref,
                                        const double *oracle, double *u_out, double *sig,
                                        int64_t n_sig)
{
    (void)n_p; (void)n_s; (void)k; (void)oracle; (void)n_sig;
    u_out[0] = pzd_law_pid(p, s, y[PZD_PIEZO_SAMPLE_VALUE], y[PZD_PIEZO_SAMPLE_VALID], ref[0],
                           ref[1], ref[2], sig);
}

static inline void pzd_ctrl_step_piezo_smc(const double *p, int64_t n_p, double *s,
                                           int64_t n_s, int64_t k, double *y,
                                           const double *ref, const double *oracle,
                                           double *u_out, double *sig, int64_t n_sig)
{
    (void)n_p; (void)n_s; (void)n_sig;
    u_out[0] = pzd_law_smc(p, s, k, y[PZD_PIEZO_SAMPLE_VALUE], y[PZD_PIEZO_SAMPLE_VALID],
                           ref[0], ref[1], ref[2], oracle[PZD_PIEZO_ORACLE_XDOT], sig);
}

static inline void pzd_ctrl_step_adrc_ff(const double *p, int64_t n_p, double *s,
                                         int64_t n_s, int64_t k, double *y,
                                         const double *ref, const double *oracle,
                                         double *u_out, double *sig, int64_t n_sig)
{
    (void)n_p; (void)n_s; (void)k; (void)oracle;
    u_out[0] = pzd_law_adrc(p, s, y[PZD_PIEZO_SAMPLE_VALUE], y[PZD_PIEZO_SAMPLE_VALID],
                            ref[0], ref[1], ref[2], sig, n_sig);
}

/* one tick of the built-in controller kind (PZD_KIND_*); an unknown kind does nothing
 * (pzd_ctrl_check refuses it) */
static inline void pzd_ctrl_step(int64_t kind, const double *p, int64_t n_p, double *s,
                                 int64_t n_s, int64_t k, double *y, const double *ref,
                                 const double *oracle, double *u_out, double *sig,
                                 int64_t n_sig)
{
    switch (kind) {
    case PZD_KIND_OPEN_LOOP:
        pzd_ctrl_step_open_loop(p, n_p, s, n_s, k, y, ref, oracle, u_out, sig, n_sig);
        break;
    case PZD_KIND_LINEAR_FEEDBACK:
        pzd_ctrl_step_linear_feedback(p, n_p, s, n_s, k, y, ref, oracle, u_out, sig, n_sig);
        break;
    case PZD_KIND_INVERSE_FEEDFORWARD:
        pzd_ctrl_step_inverse_feedforward(p, n_p, s, n_s, k, y, ref, oracle, u_out, sig,
                                          n_sig);
        break;
    case PZD_KIND_PIEZO_SMC:
        pzd_ctrl_step_piezo_smc(p, n_p, s, n_s, k, y, ref, oracle, u_out, sig, n_sig);
        break;
    case PZD_KIND_PID_FF:
        pzd_ctrl_step_pid_ff(p, n_p, s, n_s, k, y, ref, oracle, u_out, sig, n_sig);
        break;
    case PZD_KIND_ADRC_FF:
        pzd_ctrl_step_adrc_ff(p, n_p, s, n_s, k, y, ref, oracle, u_out, sig, n_sig);
        break;
    default:
        break;
    }
}

/* the vectors' sizes of a kernel with a parameter head, a state head and signals */
static inline int pzd_ctrl_sizes(int64_t n_p, int64_t p_head, int64_t n_s, int64_t s_head,
                                 int64_t n_sig, int64_t sig_min, const char **why)
{
    if (n_p < p_head) {
        *why = "the parameter vector is shorter than the controller's layout";
        return 0;
    }
    if (n_s < s_head) {
        *why = "the state is shorter than the controller's layout";
        return 0;
    }
    if (n_sig < sig_min) {
        *why = "too few signals for the controller";
        return 0;
    }
    return 1;
}

/* whether pzd_ctrl_step(kind, p, n_p, s, n_s, ..., n_sig) stays within the vectors
 * (every size, every offset and count stored in p, the codes it switches on): 1, else
 * 0 and *why says what is wrong.  Call it once before a run. */
static inline int pzd_ctrl_check(int64_t kind, const double *p, int64_t n_p, int64_t n_s,
                          int64_t n_sig, const char **why)
{
    *why = "";
    if (n_p < 0 || n_s < 0 || n_sig < 0) {
        *why = "a negative size";
        return 0;
    }
    switch (kind) {
    case PZD_KIND_OPEN_LOOP:
        if (n_p < 1) {
            *why = "the open loop has no command";
            return 0;
        }
        return 1;
    case PZD_KIND_LINEAR_FEEDBACK:
        return pzd_ctrl_sizes(n_p, PZD_LINEAR_FEEDBACK_PARAMS_SIZE, n_s, 0, n_sig,
                              n_s < 1 ? n_s : 1, why);
    case PZD_KIND_INVERSE_FEEDFORWARD:
        if (!pzd_ctrl_sizes(n_p, PZD_INVERSE_FEEDFORWARD_PARAMS_SIZE, n_s,
                            PZD_INVERSE_FEEDFORWARD_STATE_SIZE, n_sig,
                            PZD_INVERSE_FEEDFORWARD_SIGNALS_SIZE, why)) {
            return 0;
        }
        if (!pzd_chain_fits(p, n_p, PZD_INVERSE_FEEDFORWARD_PARAMS_SIZE,
                            n_s - PZD_INVERSE_FEEDFORWARD_STATE_SIZE)) {
            *why = "the inverse chain lies beyond the parameter vector or has more plays "
                   "than the state holds";
            return 0;
        }
        return 1;
    case PZD_KIND_PID_FF:
        return pzd_ctrl_sizes(n_p, PZD_PID_FF_PARAMS_SIZE, n_s, PZD_PID_FF_STATE_SIZE, n_sig,
                              PZD_PID_FF_SIGNALS_SIZE, why)
               && pzd_compensator_check(p, n_p, PZD_PID_FF_PARAMS_CB, n_s,
                                        PZD_PID_FF_STATE_SIZE, why);
    case PZD_KIND_ADRC_FF:
        return pzd_ctrl_sizes(n_p, PZD_ADRC_FF_PARAMS_SIZE, n_s, PZD_ADRC_FF_STATE_SIZE,
                              n_sig, PZD_ADRC_FF_SIGNALS_SIZE - 1, why)
               && pzd_compensator_check(p, n_p, PZD_ADRC_FF_PARAMS_CB, n_s,
                                        PZD_ADRC_FF_STATE_SIZE, why);
    case PZD_KIND_PIEZO_SMC:
        if (!pzd_ctrl_sizes(n_p, PZD_PIEZO_SMC_PARAMS_SIZE, n_s, PZD_PIEZO_SMC_STATE_SIZE,
                            n_sig, PZD_PIEZO_SMC_SIGNALS_SIZE, why)
            || !pzd_compensator_check(p, n_p, PZD_PIEZO_SMC_PARAMS_CB, n_s,
                                      PZD_PIEZO_SMC_STATE_SIZE, why)) {
            return 0;
        }
        if (!pzd_count_ok(p[PZD_PIEZO_SMC_PARAMS_MODE], PZD_SMC_MODE_SMC, PZD_SMC_MODE_MDOB1)) {
            *why = "unknown sliding-mode mode";
            return 0;
        }
        if (!pzd_count_ok(p[PZD_PIEZO_SMC_PARAMS_VEL_KIND], PZD_VEL_FILTERED, PZD_VEL_ORACLE)) {
            *why = "unknown velocity estimator kind";
            return 0;
        }
        if (!(p[PZD_PIEZO_SMC_PARAMS_K_ON] >= 0.0 && p[PZD_PIEZO_SMC_PARAMS_K_ON] <= 0x1p62)) {
            *why = "the observer's switch-on tick is not in [0, 2**62]";
            return 0;
        }
        return 1;
    default:
        *why = "not a built-in controller kind";
        return 0;
    }
}

#endif
