/* pzd_piezo_tick.h: one tick of the piezo family of the sampled-data loop (C99; the one
 * source of piezodob.sim.piezo.tick_sense and tick_apply, bit-identical to them).
 *
 * A tick is two functions around the controller:
 *   pzd_tick_sense(c, k)  divergence check, sampling (noise, faults, ADC), the external
 *                         force at t_k, the oracle; 0 if the state is not finite
 *   pzd_tick_apply(c, k)  DAC, amplifier and delay, the truth's jump, one period of the
 *                         plant (exact or RK4), recording and the metric sums; 0 if the
 *                         command is not finite
 * The compiled loop (mod_piezo.c) and the Python driver (a Python controller's step
 * between the two) call the same two functions.
 *
 * pzd_piezo_ctx holds the run's arrays (the fields of the bundles PiezoBench,
 * PiezoSchedule and PiezoRun, taken apart once per call) and the scalars that do not
 * change during the run (read once by pzd_piezo_ctx_settle: the same values the numba
 * kernel reads each tick).  The binding checks every size before a tick runs.
 *
 * The sensed point: the actuator's x1, or with a second mode whose plant array has
 * has2 == 2 (SecondMode(sensed="payload")) the payload's x2, as on a flexure stage whose
 * platform carries the sensor target.  The sample, the oracle's x and x', the recorded
 * x and xdot and the metrics' error x - x_d all follow the sensed point; the forces
 * (a contact acts on the actuator) and the divergence check keep x1, x1'. */
#ifndef PZD_PIEZO_TICK_H
#define PZD_PIEZO_TICK_H

#include "pzd_piezo.h"
#include "pzd_sample.h"

typedef struct {
    /* PiezoBench */
    const double *lp, *pp, *bwp, *tq, *ftab, *sensor_p, *dac_p, *M, *e, *ce;
    int64_t n_tq, n_ftab;     /* tq's length, ftab's rows */
    int64_t nm, n_e;          /* M's rows (2 or 4), e's length (exact path) */
    int64_t n_ce, nq_ce;      /* ce's shape (RK4 path) */
    /* PiezoSchedule */
    const double *noise;
    const int64_t *fcode;
    const double *fvalue, *ref;  /* ref (N, 3, 1): row k at ref + 3 k */
    /* PiezoRun */
    double *s, *hv, *ls, *y, *oracle, *u, *sig, *xs, *rec;
    const int64_t *chan, *win;
    double *met;
    int64_t n_sig, rec_cols, n_win;
    /* settled scalars (pzd_piezo_ctx_settle) */
    double Ts, K, K2, C2, dac_lo, dac_hi;
    int delay, oracle_on, exact, has2;
    int sense2;      /* the sensor measures the payload x2 (pp[has2] == 2), not x1 */
    int64_t n_sub, dec;
    double dt;       /* Ts / n_sub (RK4 path) */
    int64_t n_creep; /* pp[n_creep] (checked by the binding) */
    int keep_fa;     /* the actuator force is recorded */
    int rec_all;     /* dec == 1: every tick recorded, row k (no division per tick) */
    /* the exact period's force at t_{k+1}, kept for tick k+1's sense (the same call:
     * a force table without a contact row does not read x, x'); f_next_k = -1: none */
    int time_only;
    int64_t f_next_k;
    double f_next;
} pzd_piezo_ctx;

/* Read the run's constant scalars from the bench (once, before the ticks). */
PZD_SIM_INLINE void pzd_piezo_ctx_settle(pzd_piezo_ctx *c)
{
    int64_t i;
    c->Ts = c->lp[PZD_PIEZO_LOOP_PARAMS_TS];
    c->delay = c->lp[PZD_PIEZO_LOOP_PARAMS_DELAY] > 0.0;
    c->oracle_on = c->lp[PZD_PIEZO_LOOP_PARAMS_ORACLE_ON] > 0.0;
    c->exact = c->lp[PZD_PIEZO_LOOP_PARAMS_EXACT] > 0.0;
    c->n_sub = pzd_trunc_i64(c->lp[PZD_PIEZO_LOOP_PARAMS_N_SUB]);
    c->dec = pzd_trunc_i64(c->lp[PZD_PIEZO_LOOP_PARAMS_DECIMATE]);
    c->rec_all = c->dec == 1;
    c->dt = c->Ts / (double)c->n_sub;
    c->K = c->pp[PZD_PIEZO_PARAMS_K];
    c->K2 = c->pp[PZD_PIEZO_PARAMS_K2];
    c->C2 = c->pp[PZD_PIEZO_PARAMS_C2];
    c->has2 = c->pp[PZD_PIEZO_PARAMS_HAS2] > 0.0;
    c->sense2 = c->pp[PZD_PIEZO_PARAMS_HAS2] > 1.5;
    c->dac_lo = c->dac_p[PZD_QUANTIZER_LO];
    c->dac_hi = c->dac_p[PZD_QUANTIZER_HI];
    c->n_creep = pzd_trunc_i64(c->pp[PZD_PIEZO_PARAMS_N_CREEP]);
    c->keep_fa = 1; /* the binding clears it when the channel is not kept */
    c->time_only = 1;
    for (i = 0; i < c->n_ftab; ++i) {
        if (pzd_trunc_i64(c->ftab[i * PZD_FORCE_TABLE_WIDTH]) == PZD_FORCE_CONTACT) {
            c->time_only = 0;
        }
    }
    c->f_next_k = -1;
}

/* t_k: check the state, deliver the sample y, the external force, the oracle. */
PZD_SIM_INLINE int pzd_tick_sense(pzd_piezo_ctx *c, int64_t k)
{
    double *s = c->s, *ls = c->ls;
    const double x1 = s[PZD_PIEZO_STATE_X1];
    const double v1 = s[PZD_PIEZO_STATE_V1];
    /* the sensed point: the actuator, or the payload of the second mode */
    const double xm = c->sense2 ? s[PZD_PIEZO_STATE_X2] : x1;
    const double vm = c->sense2 ? s[PZD_PIEZO_STATE_V2] : v1;
    const int64_t code = c->fcode[k];
    double f;
    if (!(isfinite(x1) && isfinite(v1) && isfinite(xm) && isfinite(vm))) {
        return 0;
    }
    if (code == PZD_FAULT_CODE_STUCK && (k == 0 || c->fcode[k - 1] != PZD_FAULT_CODE_STUCK)) {
        ls[PZD_PIEZO_LOOP_STATE_STUCK] = c->y[PZD_PIEZO_SAMPLE_VALUE];
    }
    pzd_apply_fault(code, c->fvalue[k], xm + c->noise[k], c->y, ls[PZD_PIEZO_LOOP_STATE_STUCK],
                    c->sensor_p);
    f = c->f_next_k == k ? c->f_next
                         : pzd_force_eval(c->ftab, c->n_ftab, (double)k * c->Ts, x1, v1);
    ls[PZD_PIEZO_LOOP_STATE_F_TICK] = f;
    if (c->has2) {
        f += pzd_mode2_force(c->K2, c->C2, x1, v1, s[PZD_PIEZO_STATE_X2], s[PZD_PIEZO_STATE_V2]);
    }
    ls[PZD_PIEZO_LOOP_STATE_F_EXT] = f;
    if (c->oracle_on) {
        c->oracle[PZD_PIEZO_ORACLE_X] = xm;
        c->oracle[PZD_PIEZO_ORACLE_XDOT] = vm;
        c->oracle[PZD_PIEZO_ORACLE_F_EXT] = f;
    }
    return 1;
}

/* After the controller: DAC, delay, the record and the metric sums of tick k, the truth's
 * jump, one period.  (The record and the metric sums come before the truth and the
 * period: they read only values known by then, x, x' at t_k, y, u, v, f_ext, the
 * signals, and nothing of the plant's reads them, so the results are the same; this
 * way those values are not held across the calls of the Bouc-Wen step and the period,
 * which spill every live register.  The actuator force, known after the jump, is
 * stored then.) */
PZD_SIM_INLINE int pzd_tick_apply(pzd_piezo_ctx *c, int64_t k)
{
    double *s = c->s, *ls = c->ls;
    const double u = c->u[0];
    const double Ts = c->Ts;
    const double t = (double)k * Ts;
    const int64_t dec = c->dec;
    /* rec_all, not dec == 1: gcc folds `dec == 1 ? k : k / dec` into an idiv at every
     * tick (k / 1 == k), some 3-10 % of a tick; the flag keeps the division for the
     * decimated case */
    const int rec_now = c->rec_all || (dec > 1 && k % dec == 0);
    double v_cmd, v_app, v_prev, x1, xd1, xm, vm, x_h, f_act = 0.0, err, dv, sat;
    double *row = NULL;
    int64_t w;
    if (!isfinite(u)) {
        return 0;
    }
    v_cmd = pzd_quantize(u, c->dac_p);
    c->y[PZD_PIEZO_SAMPLE_APPLIED] = v_cmd; /* told to the controller with the next sample */
    if (c->delay) {
        v_app = ls[PZD_PIEZO_LOOP_STATE_V_PENDING];
        ls[PZD_PIEZO_LOOP_STATE_V_PENDING] = v_cmd;
    } else {
        v_app = v_cmd;
    }
    v_prev = ls[PZD_PIEZO_LOOP_STATE_V_PREV];
    x1 = s[PZD_PIEZO_STATE_X1];
    xd1 = s[PZD_PIEZO_STATE_V1];
    xm = c->sense2 ? s[PZD_PIEZO_STATE_X2] : x1; /* the sensed point (recorded, the error) */
    vm = c->sense2 ? s[PZD_PIEZO_STATE_V2] : xd1;
    /* record (every `decimate` ticks) */
    if (rec_now) {
        const int64_t *ch = c->chan;
        int64_t j;
        row = c->rec + (c->rec_all ? k : k / dec) * c->rec_cols;
        if (ch[PZD_PIEZO_CHANNELS_X] >= 0) {
            row[ch[PZD_PIEZO_CHANNELS_X]] = xm;
        }
        if (ch[PZD_PIEZO_CHANNELS_XDOT] >= 0) {
            row[ch[PZD_PIEZO_CHANNELS_XDOT]] = vm;
        }
        if (ch[PZD_PIEZO_CHANNELS_Y] >= 0) {
            row[ch[PZD_PIEZO_CHANNELS_Y]] = c->y[PZD_PIEZO_SAMPLE_VALUE];
        }
        if (ch[PZD_PIEZO_CHANNELS_U] >= 0) {
            row[ch[PZD_PIEZO_CHANNELS_U]] = u;
        }
        if (ch[PZD_PIEZO_CHANNELS_V] >= 0) {
            row[ch[PZD_PIEZO_CHANNELS_V]] = v_app;
        }
        if (ch[PZD_PIEZO_CHANNELS_EXTERNAL_FORCE] >= 0) {
            row[ch[PZD_PIEZO_CHANNELS_EXTERNAL_FORCE]] = ls[PZD_PIEZO_LOOP_STATE_F_EXT];
        }
        for (j = 0; j < c->n_sig; ++j) {
            int64_t col = ch[PZD_PIEZO_CHANNELS_SIZE + j];
            if (col >= 0) {
                row[col] = c->sig[j];
            }
        }
    }
    /* the metric sums */
    err = xm - c->ref[3 * k];
    dv = (v_app - v_prev) / Ts;
    sat = (u < c->dac_lo || u > c->dac_hi) ? 1.0 : 0.0;
    for (w = 0; w < c->n_win; ++w) {
        if (c->win[2 * w] <= k && k < c->win[2 * w + 1]) {
            double *mw = c->met + w * PZD_WINDOW_METRICS_SIZE;
            double ae = fabs(err);
            mw[PZD_WINDOW_METRICS_SUM_E2] += err * err;
            if (ae > mw[PZD_WINDOW_METRICS_MAX_ABS_E]) {
                mw[PZD_WINDOW_METRICS_MAX_ABS_E] = ae;
            }
            mw[PZD_WINDOW_METRICS_COUNT] += 1.0;
            mw[PZD_WINDOW_METRICS_SUM_DV2] += dv * dv;
            mw[PZD_WINDOW_METRICS_N_SAT] += sat;
        }
    }
    /* t_k^+: the held voltage jumps; the hysteresis follows it exactly */
    x_h = pzd_truth_advance(c->hv, v_prev, v_app, c->bwp, c->tq, c->n_tq);
    /* (t_k, t_{k+1}): the plant over the period with the voltage held */
    if (c->exact) {
        double fb, fc, f0, f1, f2;
        if (rec_now && c->keep_fa) { /* only recorded: computed for the record alone */
            f_act = c->K * pzd_static_position_n(x_h, s, c->pp, c->n_creep);
        }
        if (rec_now && c->chan[PZD_PIEZO_CHANNELS_ACTUATOR_FORCE] >= 0) {
            row[c->chan[PZD_PIEZO_CHANNELS_ACTUATOR_FORCE]] = f_act;
        }
        fb = pzd_force_eval(c->ftab, c->n_ftab, t + 0.5 * Ts, x1, xd1);
        fc = pzd_force_eval(c->ftab, c->n_ftab, (double)(k + 1) * Ts, x1, xd1);
        if (c->time_only) {
            c->f_next = fc;
            c->f_next_k = k + 1;
        }
        pzd_force_quadratic(ls[PZD_PIEZO_LOOP_STATE_F_TICK], fb, fc, Ts, &f0, &f1, &f2);
        pzd_advance_exact(c->M, c->nm, c->e, c->n_e, s, x_h, f0, f1, f2);
    } else {
        pzd_static_positions(x_h, s, c->pp, c->ce, c->n_ce, c->nq_ce, c->xs);
        f_act = c->K * c->xs[0];
        if (rec_now && c->chan[PZD_PIEZO_CHANNELS_ACTUATOR_FORCE] >= 0) {
            row[c->chan[PZD_PIEZO_CHANNELS_ACTUATOR_FORCE]] = f_act;
        }
        pzd_rk4_period(t, c->dt, c->n_sub, s, c->xs, c->pp, c->ftab, c->n_ftab);
        pzd_creep_advance(x_h, s, c->ce, c->n_ce, c->nq_ce);
    }
    ls[PZD_PIEZO_LOOP_STATE_V_PREV] = v_app;
    return 1;
}

#endif
