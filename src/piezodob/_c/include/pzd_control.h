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
 * pzd_law_*.h that export-c ships.
 *
 * Two kinds wrap another (PZD_KIND_SHAPED, PZD_KIND_REPETITIVE: pzd_law_shaping.h): a
 * pre-step computes the shaped reference of the tick, then the inner built-in kind's step
 * runs with it on its own block of the vectors (its parameters at p + p0, its state at
 * s + s0, its signals first; the wrapper's head, PZD_SHAPING_INNER_*, says where), and
 * the wrapper writes the shaped reference as the signal after the inner's. */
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
#include "pzd_law_shaping.h"

PZD_HOT void pzd_ctrl_step_open_loop(const double *p, int64_t n_p, double *s,
                                     int64_t n_s, int64_t k, double *y,
                                     const double *ref, const double *oracle,
                                     double *u_out, double *sig, int64_t n_sig)
{
    (void)s; (void)n_s; (void)y; (void)ref; (void)oracle; (void)sig; (void)n_sig;
    u_out[0] = pzd_law_open_loop(p, n_p, k);
}

/* one coordinate (the piezo loop's): n = min(n_s, 1) */
PZD_HOT void pzd_ctrl_step_linear_feedback(const double *p, int64_t n_p, double *s,
                                           int64_t n_s, int64_t k, double *y,
                                           const double *ref, const double *oracle,
                                           double *u_out, double *sig, int64_t n_sig)
{
    (void)n_p; (void)k; (void)oracle; (void)n_sig;
    pzd_law_linear_feedback(p, s, n_s < 1 ? n_s : 1, y, ref, u_out, sig);
}

PZD_HOT void pzd_ctrl_step_inverse_feedforward(const double *p, int64_t n_p,
                                               double *s, int64_t n_s, int64_t k,
                                               double *y, const double *ref,
                                               const double *oracle, double *u_out,
                                               double *sig, int64_t n_sig)
{
    (void)n_p; (void)n_s; (void)k; (void)oracle; (void)n_sig;
    u_out[0] = pzd_law_ff(p, s, y[PZD_PIEZO_SAMPLE_VALUE], y[PZD_PIEZO_SAMPLE_VALID], ref[0],
                          ref[1], ref[2], sig);
}

PZD_HOT void pzd_ctrl_step_pid_ff(const double *p, int64_t n_p, double *s, int64_t n_s,
                                  int64_t k, double *y, const double *ref,
                                  const double *oracle, double *u_out, double *sig,
                                  int64_t n_sig)
{
    (void)n_p; (void)n_s; (void)k; (void)oracle; (void)n_sig;
    u_out[0] = pzd_law_pid(p, s, y[PZD_PIEZO_SAMPLE_VALUE], y[PZD_PIEZO_SAMPLE_VALID], ref[0],
                           ref[1], ref[2], sig);
}

PZD_HOT void pzd_ctrl_step_piezo_smc(const double *p, int64_t n_p, double *s,
                                     int64_t n_s, int64_t k, double *y,
                                     const double *ref, const double *oracle,
                                     double *u_out, double *sig, int64_t n_sig)
{
    (void)n_p; (void)n_s; (void)n_sig;
    u_out[0] = pzd_law_smc(p, s, k, y[PZD_PIEZO_SAMPLE_VALUE], y[PZD_PIEZO_SAMPLE_VALID],
                           ref[0], ref[1], ref[2], oracle[PZD_PIEZO_ORACLE_XDOT], sig);
}

PZD_HOT void pzd_ctrl_step_adrc_ff(const double *p, int64_t n_p, double *s,
                                   int64_t n_s, int64_t k, double *y,
                                   const double *ref, const double *oracle,
                                   double *u_out, double *sig, int64_t n_sig)
{
    (void)n_p; (void)n_s; (void)k; (void)oracle;
    u_out[0] = pzd_law_adrc(p, s, y[PZD_PIEZO_SAMPLE_VALUE], y[PZD_PIEZO_SAMPLE_VALID],
                            ref[0], ref[1], ref[2], sig, n_sig);
}

/* one tick of a built-in controller kind that wraps none (PZD_KIND_OPEN_LOOP ..
 * PZD_KIND_ADRC_FF); another kind does nothing (pzd_ctrl_check refuses it) */
PZD_HOT void pzd_ctrl_step_builtin(int64_t kind, const double *p, int64_t n_p,
                                   double *s, int64_t n_s, int64_t k, double *y,
                                   const double *ref, const double *oracle,
                                   double *u_out, double *sig, int64_t n_sig)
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

/* the inner controller's step of a wrapper whose head's inner block is at p[h], given
 * the shaped reference r3; inner_kind is the block's kind (the compiled loops pass it as a
 * constant: the inner law inlined); the shaped value is the signal after the inner's */
PZD_HOT void pzd_ctrl_step_inner(int64_t inner_kind, const double *p, int64_t h, double *s,
                           int64_t k, double *y, const double *r3,
                           const double *oracle, double *u_out, double *sig)
{
    const int64_t n_sig = (int64_t)p[h + PZD_SHAPING_INNER_N_SIG];
    pzd_ctrl_step_builtin(inner_kind, p + (int64_t)p[h + PZD_SHAPING_INNER_P0],
                          (int64_t)p[h + PZD_SHAPING_INNER_N_P],
                          s + (int64_t)p[h + PZD_SHAPING_INNER_S0],
                          (int64_t)p[h + PZD_SHAPING_INNER_N_S], k, y, r3, oracle, u_out, sig,
                          n_sig);
    sig[n_sig] = r3[0];
}

/* a wrapper's tick (PZD_KIND_SHAPED or PZD_KIND_REPETITIVE) around the inner kind
 * inner_kind (the one its head stores: pzd_ctrl_wrapped_inner) */
PZD_HOT void pzd_ctrl_step_wrapped(int64_t kind, int64_t inner_kind, const double *p,
                             double *s, int64_t k, double *y, const double *ref,
                             const double *oracle, double *u_out, double *sig)
{
    double r3[3];
    if (kind == PZD_KIND_SHAPED) {
        pzd_shape_table(p, s, ref[0], ref[1], ref[2], r3);
        pzd_ctrl_step_inner(inner_kind, p, PZD_SHAPED_PARAMS_INNER, s, k, y, r3, oracle, u_out,
                            sig);
    } else {
        pzd_shape_repetitive(p, s, y[PZD_PIEZO_SAMPLE_VALUE], y[PZD_PIEZO_SAMPLE_VALID],
                             ref[0], ref[1], ref[2], r3);
        pzd_ctrl_step_inner(inner_kind, p, PZD_REPETITIVE_PARAMS_INNER, s, k, y, r3, oracle,
                            u_out, sig);
    }
}

/* the inner kind a wrapper's head stores */
static inline int64_t pzd_ctrl_wrapped_inner(int64_t kind, const double *p)
{
    return (int64_t)p[(kind == PZD_KIND_SHAPED ? PZD_SHAPED_PARAMS_INNER
                                               : PZD_REPETITIVE_PARAMS_INNER)
                      + PZD_SHAPING_INNER_KIND];
}

/* one tick of the built-in controller kind (PZD_KIND_*); an unknown kind does nothing
 * (pzd_ctrl_check refuses it) */
PZD_HOT void pzd_ctrl_step(int64_t kind, const double *p, int64_t n_p, double *s,
                           int64_t n_s, int64_t k, double *y, const double *ref,
                           const double *oracle, double *u_out, double *sig,
                           int64_t n_sig)
{
    switch (kind) {
    case PZD_KIND_SHAPED:
    case PZD_KIND_REPETITIVE:
        pzd_ctrl_step_wrapped(kind, pzd_ctrl_wrapped_inner(kind, p), p, s, k, y, ref, oracle,
                              u_out, sig);
        break;
    default:
        pzd_ctrl_step_builtin(kind, p, n_p, s, n_s, k, y, ref, oracle, u_out, sig, n_sig);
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

/* pzd_ctrl_check of a kind that wraps none */
static inline int pzd_ctrl_check_builtin(int64_t kind, const double *p, int64_t n_p,
                                         int64_t n_s, int64_t n_sig, const char **why)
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

/* a wrapper's inner block at p[h] (its head of p_head values, its state head of s_head):
 * the inner kind one that wraps none, its parameters within p after the head, its state
 * within s after the wrapper's, its signals before the wrapper's last, and the inner
 * kind's own check on its block */
static inline int pzd_shaping_inner_check(const double *p, int64_t n_p, int64_t h,
                                          int64_t p_head, int64_t n_s, int64_t s_head,
                                          int64_t n_sig, const char **why)
{
    const double *b = p + h;
    int64_t kind, p0, np, s0, ns, nsig;
    if (n_sig < 1) {
        *why = "too few signals for the wrapper (its inner controller's and r_shaped)";
        return 0;
    }
    if (!pzd_count_ok(b[PZD_SHAPING_INNER_KIND], PZD_KIND_OPEN_LOOP, PZD_KIND_ADRC_FF)) {
        *why = "the inner controller's kind is not a built-in kind that wraps none";
        return 0;
    }
    if (!pzd_count_ok(b[PZD_SHAPING_INNER_P0], p_head, n_p)
        || !pzd_count_ok(b[PZD_SHAPING_INNER_N_P], 0, n_p - (int64_t)b[PZD_SHAPING_INNER_P0])) {
        *why = "the inner controller's parameters lie beyond the wrapper's parameter vector";
        return 0;
    }
    if (!pzd_count_ok(b[PZD_SHAPING_INNER_S0], s_head, n_s)
        || !pzd_count_ok(b[PZD_SHAPING_INNER_N_S], 0, n_s - (int64_t)b[PZD_SHAPING_INNER_S0])) {
        *why = "the inner controller's state lies beyond the wrapper's state";
        return 0;
    }
    if (!pzd_count_ok(b[PZD_SHAPING_INNER_N_SIG], 0, n_sig - 1)) {
        *why = "the inner controller's signals and r_shaped exceed the wrapper's signals";
        return 0;
    }
    kind = (int64_t)b[PZD_SHAPING_INNER_KIND];
    p0 = (int64_t)b[PZD_SHAPING_INNER_P0];
    np = (int64_t)b[PZD_SHAPING_INNER_N_P];
    s0 = (int64_t)b[PZD_SHAPING_INNER_S0];
    ns = (int64_t)b[PZD_SHAPING_INNER_N_S];
    nsig = (int64_t)b[PZD_SHAPING_INNER_N_SIG];
    (void)s0;
    return pzd_ctrl_check_builtin(kind, p + p0, np, ns, nsig, why);
}

static inline int pzd_shaped_check(const double *p, int64_t n_p, int64_t n_s, int64_t n_sig,
                                   const char **why)
{
    int64_t t0, p0;
    if (!pzd_ctrl_sizes(n_p, PZD_SHAPED_PARAMS_SIZE, n_s, PZD_SHAPED_STATE_SIZE, n_sig, 1,
                        why)
        || !pzd_shaping_inner_check(p, n_p, PZD_SHAPED_PARAMS_INNER, PZD_SHAPED_PARAMS_SIZE,
                                    n_s, PZD_SHAPED_STATE_SIZE, n_sig, why)) {
        return 0;
    }
    p0 = (int64_t)p[PZD_SHAPED_PARAMS_INNER + PZD_SHAPING_INNER_P0]
         + (int64_t)p[PZD_SHAPED_PARAMS_INNER + PZD_SHAPING_INNER_N_P];
    if (!pzd_count_ok(p[PZD_SHAPED_PARAMS_TABLE0], p0, n_p)) {
        *why = "the table lies before the inner controller's parameters' end or beyond the "
               "parameter vector";
        return 0;
    }
    t0 = (int64_t)p[PZD_SHAPED_PARAMS_TABLE0];
    if (!pzd_count_ok(p[PZD_SHAPED_PARAMS_N_ROWS], 1, (n_p - t0) / 3)) {
        *why = "the table's rows are not an integer >= 1 within the parameter vector";
        return 0;
    }
    if (!pzd_count_ok(p[PZD_SHAPED_PARAMS_PERIODIC], 0, 1)) {
        *why = "the table's periodic flag is not 0 or 1";
        return 0;
    }
    return 1;
}

static inline int pzd_repetitive_check(const double *p, int64_t n_p, int64_t n_s,
                                       int64_t n_sig, const char **why)
{
    int64_t N, m, lead, q0, lu, le, u0, e0, p0, s0;
    const double *b = p + PZD_REPETITIVE_PARAMS_INNER;
    if (!pzd_ctrl_sizes(n_p, PZD_REPETITIVE_PARAMS_SIZE, n_s, PZD_REPETITIVE_STATE_SIZE,
                        n_sig, 1, why)) {
        return 0;
    }
    if (!pzd_count_ok(p[PZD_REPETITIVE_PARAMS_PERIOD], 1, (int64_t)1 << 30)
        || !pzd_count_ok(p[PZD_REPETITIVE_PARAMS_M], 0, (int64_t)1 << 30)
        || !pzd_count_ok(p[PZD_REPETITIVE_PARAMS_LEAD], 0, (int64_t)1 << 30)
        || !pzd_count_ok(p[PZD_REPETITIVE_PARAMS_START_TICK], 0, (int64_t)1 << 30)) {
        *why = "the period, the filter's half-length m, the lead or the start tick is not "
               "an integer in range";
        return 0;
    }
    N = (int64_t)p[PZD_REPETITIVE_PARAMS_PERIOD];
    m = (int64_t)p[PZD_REPETITIVE_PARAMS_M];
    lead = (int64_t)p[PZD_REPETITIVE_PARAMS_LEAD];
    if (N < m + lead + 1) {
        *why = "the period is shorter than m + lead + 1 (u_{k+1} needs only past errors)";
        return 0;
    }
    if (!pzd_count_ok(p[PZD_REPETITIVE_PARAMS_Q0], PZD_REPETITIVE_PARAMS_SIZE,
                      n_p - (2 * m + 1))) {
        *why = "the filter's coefficients lie beyond the parameter vector";
        return 0;
    }
    q0 = (int64_t)p[PZD_REPETITIVE_PARAMS_Q0];
    if (!pzd_count_ok(p[PZD_REPETITIVE_PARAMS_LU], N + m + 1, n_s)
        || !pzd_count_ok(p[PZD_REPETITIVE_PARAMS_LE], N + m + 1, n_s)) {
        *why = "a ring buffer is shorter than period + m + 1 or longer than the state";
        return 0;
    }
    lu = (int64_t)p[PZD_REPETITIVE_PARAMS_LU];
    le = (int64_t)p[PZD_REPETITIVE_PARAMS_LE];
    if (!pzd_count_ok(p[PZD_REPETITIVE_PARAMS_U0], PZD_REPETITIVE_STATE_SIZE, n_s - lu)
        || !pzd_count_ok(p[PZD_REPETITIVE_PARAMS_E0], PZD_REPETITIVE_STATE_SIZE, n_s - le)) {
        *why = "a ring buffer lies beyond the state";
        return 0;
    }
    u0 = (int64_t)p[PZD_REPETITIVE_PARAMS_U0];
    e0 = (int64_t)p[PZD_REPETITIVE_PARAMS_E0];
    if (u0 < e0 + le && e0 < u0 + lu) {
        *why = "the two ring buffers overlap";
        return 0;
    }
    if (!(isfinite(p[PZD_REPETITIVE_PARAMS_GAIN]) && isfinite(p[PZD_REPETITIVE_PARAMS_LIMIT])
          && p[PZD_REPETITIVE_PARAMS_LIMIT] >= 0.0 && isfinite(p[PZD_REPETITIVE_PARAMS_TS])
          && p[PZD_REPETITIVE_PARAMS_TS] > 0.0)) {
        *why = "the gain, the limit (>= 0) or Ts (> 0) is not finite";
        return 0;
    }
    if (!pzd_shaping_inner_check(p, n_p, PZD_REPETITIVE_PARAMS_INNER, q0 + 2 * m + 1, n_s,
                                 PZD_REPETITIVE_STATE_SIZE, n_sig, why)) {
        return 0;
    }
    p0 = (int64_t)b[PZD_SHAPING_INNER_P0];
    s0 = (int64_t)b[PZD_SHAPING_INNER_S0];
    if (s0 < (u0 > e0 ? u0 + lu : e0 + le)) {
        *why = "the inner controller's state overlaps the ring buffers";
        return 0;
    }
    (void)p0;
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
    case PZD_KIND_SHAPED:
        return pzd_shaped_check(p, n_p, n_s, n_sig, why);
    case PZD_KIND_REPETITIVE:
        return pzd_repetitive_check(p, n_p, n_s, n_sig, why);
    default:
        return pzd_ctrl_check_builtin(kind, p, n_p, n_s, n_sig, why);
    }
}

#endif
