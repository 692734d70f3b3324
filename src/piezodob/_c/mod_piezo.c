/* mod_piezo.c: piezodob._c._piezo, the piezo family of the sampled-data loop in C.
 *
 * piezo_loop(kind, n_ticks, bench, sched, run, cp, cs)
 *     The compiled loop: n_ticks ticks of pzd_tick_sense, the built-in controller kind
 *     (pzd_ctrl_step), pzd_tick_apply, with the GIL released; returns the ticks
 *     completed.  bench, sched, run are the bundles PiezoBench, PiezoSchedule,
 *     PiezoRun (tuples of numpy arrays, taken apart once per call, every size checked
 *     before the loop: a bad argument raises, never reads out of bounds).
 * Ticker(bench, sched, run, n_ticks)
 *     The same tick functions for the Python driver (a controller with a Python step):
 *     .sense(k) and .apply(k) return whether the tick may go on.
 * force_eval, static_position_at, creep_decay_table, quantize, apply_fault
 *     The plant's kernels for their Python callers. */
/* the controllers' kernels and the Bouc-Wen step inlined into the loops (pzd_common.h) */
#define PZD_ENGINE_INLINE 1
#include "pzd_py.h"
#include "pzd_common.h"
#include "pzd_layouts.h"
#include "pzd_piezo_tick.h"
#include "pzd_control.h"

#if defined(__GNUC__)
#define PZD_ALWAYS_INLINE __attribute__((always_inline)) inline
#else
#define PZD_ALWAYS_INLINE inline
#endif

/* the bundles' fields, in order */
enum {
    B_LP, B_PP, B_BWP, B_TQ, B_FTAB, B_SENSOR, B_DAC, B_M, B_E, B_CE, B_N,
};
enum {
    S_NOISE, S_FCODE, S_FVALUE, S_REF, S_N,
};
enum {
    R_S, R_HV, R_LS, R_Y, R_ORACLE, R_U, R_SIG, R_XS, R_REC, R_CHAN, R_WIN, R_MET, R_N,
};
#define N_ARRS (B_N + S_N + R_N)

typedef struct {
    const char *name;
    char fmt;
    int ndim;
    int writable;
} field_spec;

static const field_spec BENCH[B_N] = {
    {"bench.lp", 'd', 1, 0},       {"bench.pp", 'd', 1, 0},    {"bench.bwp", 'd', 1, 0},
    {"bench.tq", 'd', 1, 0},       {"bench.ftab", 'd', 2, 0},  {"bench.sensor_p", 'd', 1, 0},
    {"bench.dac_p", 'd', 1, 0},    {"bench.M", 'd', 2, 0},     {"bench.e", 'd', 1, 0},
    {"bench.ce", 'd', 2, 0},
};
static const field_spec SCHED[S_N] = {
    {"sched.noise", 'd', 1, 0}, {"sched.fcode", 'q', 1, 0}, {"sched.fvalue", 'd', 1, 0},
    {"sched.ref", 'd', 3, 0},
};
static const field_spec RUN[R_N] = {
    {"run.s", 'd', 1, 1},    {"run.hv", 'd', 1, 1},     {"run.ls", 'd', 1, 1},
    {"run.y", 'd', 1, 1},    {"run.oracle", 'd', 1, 1}, {"run.u", 'd', 1, 1},
    {"run.sig", 'd', 1, 1},  {"run.xs", 'd', 1, 1},     {"run.rec", 'd', 2, 1},
    {"run.chan", 'q', 1, 0}, {"run.win", 'q', 2, 0},    {"run.met", 'd', 2, 1},
};

static int get_bundle(PyObject *obj, const char *what, const field_spec *spec, int n,
                      pzd_arr *out)
{
    int i;
    if (!PyTuple_Check(obj) || PyTuple_GET_SIZE(obj) != n) {
        PyErr_Format(PyExc_TypeError, "%s must be a tuple (namedtuple) of %d arrays, got %.80s",
                     what, n, Py_TYPE(obj)->tp_name);
        return -1;
    }
    for (i = 0; i < n; ++i) {
        if (pzd_get(PyTuple_GET_ITEM(obj, i), spec[i].name, spec[i].fmt, spec[i].ndim,
                    spec[i].writable, &out[i]) != 0) {
            return -1;
        }
    }
    return 0;
}

static int bad(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    PyErr_FormatV(PyExc_ValueError, fmt, ap);
    va_end(ap);
    return -1;
}

/* a whole number in [0, hi] (a count stored as a real) */
static int whole_in(double x, double hi) { return x >= 0.0 && x <= hi && x == floor(x); }

/* Take the bundles apart into c (arrs holds the buffers: pzd_release them after), and
 * check every size the ticks k < n_ticks read or write. */
static int ctx_from(PyObject *bench, PyObject *sched, PyObject *run, int64_t n_ticks,
                    pzd_arr *arrs, pzd_piezo_ctx *c)
{
    pzd_arr *b = arrs, *sc = arrs + B_N, *r = arrs + B_N + S_N;
    Py_ssize_t n_s, n_pp, n_creep, n_rows, j;
    int any_kept = 0;
    memset(c, 0, sizeof(*c));
    if (get_bundle(bench, "bench", BENCH, B_N, b) || get_bundle(sched, "sched", SCHED, S_N, sc)
        || get_bundle(run, "run", RUN, R_N, r)) {
        return -1;
    }
    if (n_ticks < 0) {
        return bad("n_ticks must be >= 0, got %lld", (long long)n_ticks);
    }
    if (pzd_need_size(&b[B_LP], "bench.lp", PZD_PIEZO_LOOP_PARAMS_SIZE)
        || pzd_need_size(&b[B_PP], "bench.pp", PZD_PIEZO_PARAMS_SIZE)
        || pzd_need_size(&b[B_SENSOR], "bench.sensor_p", PZD_QUANTIZER_SIZE)
        || pzd_need_size(&b[B_DAC], "bench.dac_p", PZD_QUANTIZER_SIZE)
        || pzd_need_size(&r[R_S], "run.s", PZD_PIEZO_STATE_SIZE)
        || pzd_need_size(&r[R_LS], "run.ls", PZD_PIEZO_LOOP_STATE_SIZE)
        || pzd_need_size(&r[R_Y], "run.y", PZD_PIEZO_SAMPLE_SIZE)
        || pzd_need_size(&r[R_ORACLE], "run.oracle", PZD_PIEZO_ORACLE_SIZE)
        || pzd_need_size(&r[R_U], "run.u", 1)) {
        return -1;
    }
    c->lp = PZD_D(b[B_LP]);
    c->pp = PZD_D(b[B_PP]);
    c->bwp = PZD_D(b[B_BWP]);
    c->tq = PZD_D(b[B_TQ]);
    c->n_tq = b[B_TQ].size;
    c->ftab = PZD_D(b[B_FTAB]);
    c->n_ftab = b[B_FTAB].shape[0];
    c->sensor_p = PZD_D(b[B_SENSOR]);
    c->dac_p = PZD_D(b[B_DAC]);
    c->M = PZD_D(b[B_M]);
    c->e = PZD_D(b[B_E]);
    c->ce = PZD_D(b[B_CE]);
    c->noise = PZD_D(sc[S_NOISE]);
    c->fcode = PZD_Q(sc[S_FCODE]);
    c->fvalue = PZD_D(sc[S_FVALUE]);
    c->ref = PZD_D(sc[S_REF]);
    c->s = PZD_D(r[R_S]);
    c->hv = PZD_D(r[R_HV]);
    c->ls = PZD_D(r[R_LS]);
    c->y = PZD_D(r[R_Y]);
    c->oracle = PZD_D(r[R_ORACLE]);
    c->u = PZD_D(r[R_U]);
    c->sig = PZD_D(r[R_SIG]);
    c->n_sig = r[R_SIG].size;
    c->xs = PZD_D(r[R_XS]);
    c->rec = PZD_D(r[R_REC]);
    c->rec_cols = r[R_REC].shape[1];
    c->chan = PZD_Q(r[R_CHAN]);
    c->win = PZD_Q(r[R_WIN]);
    c->n_win = r[R_WIN].shape[0];
    c->met = PZD_D(r[R_MET]);
    if (b[B_FTAB].shape[1] != PZD_FORCE_TABLE_WIDTH) { /* before settle reads it */
        return bad("bench.ftab must have %d columns, got %zd", PZD_FORCE_TABLE_WIDTH,
                   b[B_FTAB].shape[1]);
    }
    pzd_piezo_ctx_settle(c);
    /* the plant array and the state */
    n_pp = b[B_PP].size;
    n_s = r[R_S].size;
    if (!whole_in(c->pp[PZD_PIEZO_PARAMS_N_CREEP], (double)n_pp)) {
        return bad("bench.pp: n_creep must be a whole number in [0, %zd]", n_pp);
    }
    n_creep = (Py_ssize_t)c->pp[PZD_PIEZO_PARAMS_N_CREEP];
    if (n_pp < PZD_PZ_CREEP + PZD_CREEP_MODE_SIZE * n_creep) {
        return bad("bench.pp has %zd entries, %zd creep modes need %zd", n_pp, n_creep,
                   (Py_ssize_t)(PZD_PZ_CREEP + PZD_CREEP_MODE_SIZE * n_creep));
    }
    if (n_s < PZD_PS_CREEP + n_creep) {
        return bad("run.s has %zd entries, %zd creep lags need %zd", n_s, n_creep,
                   (Py_ssize_t)(PZD_PS_CREEP + n_creep));
    }
    /* the truth */
    if (c->n_tq > 0) {
        double hi = (double)c->n_tq;
        Py_ssize_t len, n_play;
        if (c->n_tq < 5 || !whole_in(c->tq[2], hi) || !whole_in(c->tq[3], hi)
            || !whole_in(c->tq[4], hi)) {
            return bad("bench.tq is not a packed chain (counts in tq[2:5])");
        }
        len = (Py_ssize_t)pzd_packed_length(c->tq);
        n_play = (Py_ssize_t)c->tq[3];
        if (len > c->n_tq) {
            return bad("bench.tq has %zd entries, its packed chain needs %zd",
                       (Py_ssize_t)c->n_tq, len);
        }
        if (r[R_HV].size < 1 + n_play) {
            return bad("run.hv has %zd entries, the PI truth needs 1 + %zd", r[R_HV].size,
                       n_play);
        }
    } else if (pzd_need_size(&b[B_BWP], "bench.bwp", PZD_BOUC_WEN_PARAMS_SIZE)
               || pzd_need_size(&r[R_HV], "run.hv", 1)) {
        return -1;
    }
    /* the period */
    if (c->exact) {
        Py_ssize_t nm = b[B_M].shape[0];
        c->nm = nm;
        c->n_e = b[B_E].size;
        if (nm != 2 && nm != 4) {
            return bad("bench.M must have 2 or 4 rows (exact path), got %zd", nm);
        }
        if (b[B_M].shape[1] != nm + c->n_e + 4) {
            return bad("bench.M must have %zd columns (with %zd creep lags in bench.e), got %zd",
                       (Py_ssize_t)(nm + c->n_e + 4), (Py_ssize_t)c->n_e, b[B_M].shape[1]);
        }
        if (n_s < PZD_PS_CREEP + c->n_e) {
            return bad("run.s has %zd entries, bench.e's %zd lags need %zd", n_s,
                       (Py_ssize_t)c->n_e, (Py_ssize_t)(PZD_PS_CREEP + c->n_e));
        }
    } else {
        double ns = c->lp[PZD_PIEZO_LOOP_PARAMS_N_SUB];
        if (!(ns >= 1.0 && ns <= 1e9)) {
            return bad("bench.lp: n_sub must be >= 1 for the RK4 path, got %s",
                       ns != ns ? "nan" : "a value out of range");
        }
        c->n_ce = b[B_CE].shape[0];
        c->nq_ce = b[B_CE].shape[1];
        if (c->nq_ce != 2 * c->n_sub + 1) {
            return bad("bench.ce must have 2 n_sub + 1 = %lld columns, got %zd",
                       (long long)(2 * c->n_sub + 1), b[B_CE].shape[1]);
        }
        if (r[R_XS].size < c->nq_ce) {
            return bad("run.xs has %zd entries, needs 2 n_sub + 1 = %zd", r[R_XS].size,
                       (Py_ssize_t)c->nq_ce);
        }
        if (n_pp < PZD_PZ_CREEP + PZD_CREEP_MODE_SIZE * c->n_ce || n_s < PZD_PS_CREEP + c->n_ce) {
            return bad("bench.ce has %zd rows (creep lags): more than bench.pp (%zd entries) "
                       "or run.s (%zd) hold", (Py_ssize_t)c->n_ce, n_pp, n_s);
        }
    }
    /* the schedule */
    if (sc[S_NOISE].size < n_ticks || sc[S_FCODE].size < n_ticks
        || sc[S_FVALUE].size < n_ticks) {
        return bad("sched: noise, fcode, fvalue need %lld entries, got %zd, %zd, %zd",
                   (long long)n_ticks, sc[S_NOISE].size, sc[S_FCODE].size,
                   sc[S_FVALUE].size);
    }
    if (sc[S_REF].shape[0] < n_ticks || sc[S_REF].shape[1] != 3 || sc[S_REF].shape[2] != 1) {
        return bad("sched.ref must have shape (>= %lld, 3, 1), got (%zd, %zd, %zd)",
                   (long long)n_ticks, sc[S_REF].shape[0], sc[S_REF].shape[1],
                   sc[S_REF].shape[2]);
    }
    /* the records and the metrics */
    if (r[R_CHAN].size < PZD_PIEZO_CHANNELS_SIZE + c->n_sig) {
        return bad("run.chan has %zd entries, %d channels and %zd signals need %zd",
                   r[R_CHAN].size, PZD_PIEZO_CHANNELS_SIZE, (Py_ssize_t)c->n_sig,
                   (Py_ssize_t)(PZD_PIEZO_CHANNELS_SIZE + c->n_sig));
    }
    for (j = 0; j < PZD_PIEZO_CHANNELS_SIZE + c->n_sig; ++j) {
        int64_t col = c->chan[j];
        if (col >= 0) {
            any_kept = 1;
            if (col >= c->rec_cols) {
                return bad("run.chan[%zd] = %lld: run.rec has %zd columns", j, (long long)col,
                           (Py_ssize_t)c->rec_cols);
            }
        }
    }
    n_rows = (c->dec >= 1 && n_ticks > 0) ? (Py_ssize_t)((n_ticks - 1) / c->dec + 1) : 0;
    c->keep_fa = c->chan[PZD_PIEZO_CHANNELS_ACTUATOR_FORCE] >= 0;
    if (!any_kept || n_rows == 0) {
        c->dec = 0; /* nothing is recorded */
    } else if (r[R_REC].shape[0] < n_rows) {
        return bad("run.rec has %zd rows, %lld ticks decimated by %lld need %zd",
                   r[R_REC].shape[0], (long long)n_ticks, (long long)c->dec, n_rows);
    }
    if (r[R_WIN].shape[1] != 2) {
        return bad("run.win must have shape (W, 2), got (%zd, %zd)", r[R_WIN].shape[0],
                   r[R_WIN].shape[1]);
    }
    if (r[R_MET].shape[0] < c->n_win || r[R_MET].shape[1] != PZD_WINDOW_METRICS_SIZE) {
        return bad("run.met must have shape (%zd, %d), got (%zd, %zd)", (Py_ssize_t)c->n_win,
                   PZD_WINDOW_METRICS_SIZE, r[R_MET].shape[0], r[R_MET].shape[1]);
    }
    return 0;
}

/* --- the compiled loop ------------------------------------------------------------------ */
static PZD_ALWAYS_INLINE int64_t run_ticks(const int64_t kind, pzd_piezo_ctx *c,
                                           int64_t n_ticks, const double *cp, int64_t n_cp,
                                           double *cs, int64_t n_cs)
{
    int64_t k;
    for (k = 0; k < n_ticks; ++k) {
        if (!pzd_tick_sense(c, k)) {
            return k;
        }
        pzd_ctrl_step(kind, cp, n_cp, cs, n_cs, k, c->y, c->ref + 3 * k, c->oracle, c->u,
                      c->sig, c->n_sig);
        if (!pzd_tick_apply(c, k)) {
            return k;
        }
    }
    return n_ticks;
}

/* one function per kind (the tick and that controller inlined in it, the kind a
 * constant: as numba's loop per kind) */
#if defined(__GNUC__)
#define PZD_NOINLINE __attribute__((noinline))
#else
#define PZD_NOINLINE
#endif
#define PZD_KIND_LOOP(F, K)                                                                  \
    static PZD_NOINLINE int64_t F(pzd_piezo_ctx *c, int64_t n_ticks, const double *cp,       \
                                  int64_t n_cp, double *cs, int64_t n_cs)                    \
    {                                                                                        \
        return run_ticks(K, c, n_ticks, cp, n_cp, cs, n_cs);                                 \
    }
PZD_KIND_LOOP(loop_open_loop, PZD_KIND_OPEN_LOOP)
PZD_KIND_LOOP(loop_linear_feedback, PZD_KIND_LINEAR_FEEDBACK)
PZD_KIND_LOOP(loop_inverse_feedforward, PZD_KIND_INVERSE_FEEDFORWARD)
PZD_KIND_LOOP(loop_piezo_smc, PZD_KIND_PIEZO_SMC)
PZD_KIND_LOOP(loop_pid_ff, PZD_KIND_PID_FF)
PZD_KIND_LOOP(loop_adrc_ff, PZD_KIND_ADRC_FF)
#undef PZD_KIND_LOOP

/* the reference-shaping wrappers: one function per wrapper and inner kind (both
 * constants, the inner law inlined as in the loops above) */
static PZD_ALWAYS_INLINE int64_t run_wrapped(const int64_t kind, const int64_t inner,
                                             pzd_piezo_ctx *c, int64_t n_ticks,
                                             const double *cp, double *cs)
{
    int64_t k;
    for (k = 0; k < n_ticks; ++k) {
        if (!pzd_tick_sense(c, k)) {
            return k;
        }
        pzd_ctrl_step_wrapped(kind, inner, cp, cs, k, c->y, c->ref + 3 * k, c->oracle, c->u,
                              c->sig);
        if (!pzd_tick_apply(c, k)) {
            return k;
        }
    }
    return n_ticks;
}

typedef int64_t (*pzd_wrapped_fn)(pzd_piezo_ctx *, int64_t, const double *, double *);
/* the tables below are indexed by the inner kind: the kinds that wrap none are 0 .. 5 */
typedef char pzd_inner_kinds_in_order[
    (PZD_KIND_OPEN_LOOP == 0 && PZD_KIND_LINEAR_FEEDBACK == 1
     && PZD_KIND_INVERSE_FEEDFORWARD == 2 && PZD_KIND_PIEZO_SMC == 3 && PZD_KIND_PID_FF == 4
     && PZD_KIND_ADRC_FF == 5) ? 1 : -1];
#define PZD_WRAPPED_LOOP(F, W, I)                                                            \
    static PZD_NOINLINE int64_t F(pzd_piezo_ctx *c, int64_t n_ticks, const double *cp,       \
                                  double *cs)                                                \
    {                                                                                        \
        return run_wrapped(W, I, c, n_ticks, cp, cs);                                        \
    }
#define PZD_WRAPPED_LOOPS(W, P)                                                              \
    PZD_WRAPPED_LOOP(P##_open_loop, W, PZD_KIND_OPEN_LOOP)                                   \
    PZD_WRAPPED_LOOP(P##_linear_feedback, W, PZD_KIND_LINEAR_FEEDBACK)                       \
    PZD_WRAPPED_LOOP(P##_inverse_feedforward, W, PZD_KIND_INVERSE_FEEDFORWARD)               \
    PZD_WRAPPED_LOOP(P##_piezo_smc, W, PZD_KIND_PIEZO_SMC)                                   \
    PZD_WRAPPED_LOOP(P##_pid_ff, W, PZD_KIND_PID_FF)                                         \
    PZD_WRAPPED_LOOP(P##_adrc_ff, W, PZD_KIND_ADRC_FF)                                       \
    static const pzd_wrapped_fn P[] = {P##_open_loop, P##_linear_feedback,                   \
                                       P##_inverse_feedforward, P##_piezo_smc, P##_pid_ff,   \
                                       P##_adrc_ff};
PZD_WRAPPED_LOOPS(PZD_KIND_SHAPED, loop_shaped)
PZD_WRAPPED_LOOPS(PZD_KIND_REPETITIVE, loop_repetitive)
#undef PZD_WRAPPED_LOOPS
#undef PZD_WRAPPED_LOOP

static PyObject *piezo_loop(PyObject *self, PyObject *args)
{
    long long kind, n_ticks;
    PyObject *bench, *sched, *run, *cp_o, *cs_o;
    pzd_arr arrs[N_ARRS + 2];
    pzd_arr *cp = arrs + N_ARRS, *cs = arrs + N_ARRS + 1;
    pzd_piezo_ctx c;
    const char *why = "";
    int64_t done = 0;
    int known = 1;
    memset(arrs, 0, sizeof(arrs));
    if (!PyArg_ParseTuple(args, "LLOOOOO:piezo_loop", &kind, &n_ticks, &bench, &sched, &run,
                          &cp_o, &cs_o)) {
        return NULL;
    }
    if (ctx_from(bench, sched, run, (int64_t)n_ticks, arrs, &c) != 0
        || pzd_get(cp_o, "cp", 'd', 1, 0, cp) != 0 || pzd_get(cs_o, "cs", 'd', 1, 1, cs) != 0) {
        pzd_release(arrs, N_ARRS + 2);
        return NULL;
    }
    if (!pzd_ctrl_check((int64_t)kind, PZD_D(*cp), cp->size, cs->size, c.n_sig, &why)) {
        pzd_release(arrs, N_ARRS + 2);
        PyErr_Format(PyExc_ValueError, "piezo_loop: controller kind %lld: %s", kind, why);
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    switch (kind) {
#define PZD_KIND_CASE(K, F)                                                                  \
    case K:                                                                                  \
        done = F(&c, (int64_t)n_ticks, PZD_D(*cp), cp->size, PZD_D(*cs), cs->size);          \
        break;
        PZD_KIND_CASE(PZD_KIND_OPEN_LOOP, loop_open_loop)
        PZD_KIND_CASE(PZD_KIND_LINEAR_FEEDBACK, loop_linear_feedback)
        PZD_KIND_CASE(PZD_KIND_INVERSE_FEEDFORWARD, loop_inverse_feedforward)
        PZD_KIND_CASE(PZD_KIND_PIEZO_SMC, loop_piezo_smc)
        PZD_KIND_CASE(PZD_KIND_PID_FF, loop_pid_ff)
        PZD_KIND_CASE(PZD_KIND_ADRC_FF, loop_adrc_ff)
#undef PZD_KIND_CASE
    case PZD_KIND_SHAPED: /* pzd_ctrl_check: the inner kind is in 0 .. PZD_KIND_ADRC_FF */
        done = loop_shaped[pzd_ctrl_wrapped_inner(kind, PZD_D(*cp))](
            &c, (int64_t)n_ticks, PZD_D(*cp), PZD_D(*cs));
        break;
    case PZD_KIND_REPETITIVE:
        done = loop_repetitive[pzd_ctrl_wrapped_inner(kind, PZD_D(*cp))](
            &c, (int64_t)n_ticks, PZD_D(*cp), PZD_D(*cs));
        break;
    default:
        known = 0;
        break;
    }
    Py_END_ALLOW_THREADS
    pzd_release(arrs, N_ARRS + 2);
    if (!known) {
        PyErr_Format(PyExc_ValueError, "piezo_loop: unknown controller kind %lld", kind);
        return NULL;
    }
    return PyLong_FromLongLong((long long)done);
}

/* --- the ticks for the Python driver ---------------------------------------------------- */
typedef struct {
    PyObject_HEAD
    pzd_arr arrs[N_ARRS];
    pzd_piezo_ctx c;
    int64_t n_ticks;
    int ready;
} Ticker;

static void ticker_dealloc(Ticker *t)
{
    pzd_release(t->arrs, N_ARRS);
    Py_TYPE(t)->tp_free((PyObject *)t);
}

static int ticker_init(Ticker *t, PyObject *args, PyObject *kwds)
{
    static char *kwlist[] = {"bench", "sched", "run", "n_ticks", NULL};
    PyObject *bench, *sched, *run;
    long long n_ticks;
    pzd_release(t->arrs, N_ARRS);
    t->ready = 0;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOL:Ticker", kwlist, &bench, &sched, &run,
                                     &n_ticks)) {
        return -1;
    }
    memset(t->arrs, 0, sizeof(t->arrs));
    if (ctx_from(bench, sched, run, (int64_t)n_ticks, t->arrs, &t->c) != 0) {
        pzd_release(t->arrs, N_ARRS);
        return -1;
    }
    t->n_ticks = (int64_t)n_ticks;
    t->ready = 1;
    return 0;
}

static int ticker_k(Ticker *t, PyObject *arg, int64_t *k)
{
    long long v;
    if (!t->ready) {
        PyErr_SetString(PyExc_RuntimeError, "Ticker not initialised");
        return -1;
    }
    v = PyLong_AsLongLong(arg);
    if (v == -1 && PyErr_Occurred()) {
        return -1;
    }
    if (v < 0 || v >= t->n_ticks) {
        PyErr_Format(PyExc_IndexError, "tick %lld outside the run's [0, %lld)", v,
                     (long long)t->n_ticks);
        return -1;
    }
    *k = (int64_t)v;
    return 0;
}

static PyObject *ticker_sense(Ticker *t, PyObject *arg)
{
    int64_t k;
    if (ticker_k(t, arg, &k) != 0) {
        return NULL;
    }
    return PyBool_FromLong(pzd_tick_sense(&t->c, k));
}

static PyObject *ticker_apply(Ticker *t, PyObject *arg)
{
    int64_t k;
    if (ticker_k(t, arg, &k) != 0) {
        return NULL;
    }
    return PyBool_FromLong(pzd_tick_apply(&t->c, k));
}

static PyObject *ticker_close(Ticker *t, PyObject *unused)
{
    pzd_release(t->arrs, N_ARRS);
    t->ready = 0;
    Py_RETURN_NONE;
}

static PyMethodDef ticker_methods[] = {
    {"sense", (PyCFunction)ticker_sense, METH_O,
     "sense(k)\n--\n\ntick_sense of tick k: False if the state is not finite."},
    {"apply", (PyCFunction)ticker_apply, METH_O,
     "apply(k)\n--\n\ntick_apply of tick k: False if the command is not finite."},
    {"close", (PyCFunction)ticker_close, METH_NOARGS,
     "close()\n--\n\nRelease the run's arrays (no tick after it)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject TickerType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "piezodob._c._piezo.Ticker",
    .tp_basicsize = sizeof(Ticker),
    .tp_dealloc = (destructor)ticker_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Ticker(bench, sched, run, n_ticks)\n--\n\n"
              "The tick functions of a run's bundles, for a Python controller's loop.",
    .tp_methods = ticker_methods,
    .tp_init = (initproc)ticker_init,
    .tp_new = PyType_GenericNew,
};

/* --- the plant's kernels for Python ------------------------------------------------------ */
static PyObject *py_force_eval(PyObject *self, PyObject *args)
{
    PyObject *tab_o;
    double t, x, xdot, f;
    pzd_arr tab;
    if (!PyArg_ParseTuple(args, "Oddd:force_eval", &tab_o, &t, &x, &xdot)
        || pzd_get(tab_o, "table", 'd', 2, 0, &tab) != 0) {
        return NULL;
    }
    if (tab.shape[1] != PZD_FORCE_TABLE_WIDTH) {
        pzd_release(&tab, 1);
        PyErr_Format(PyExc_ValueError, "table must have %d columns, got %zd",
                     PZD_FORCE_TABLE_WIDTH, tab.shape[1]);
        return NULL;
    }
    f = pzd_force_eval(PZD_D(tab), tab.shape[0], t, x, xdot);
    pzd_release(&tab, 1);
    return PyFloat_FromDouble(f);
}

static int plant_array(pzd_arr *pp, Py_ssize_t *n_creep)
{
    double n;
    if (pzd_need_size(pp, "pp", PZD_PIEZO_PARAMS_SIZE) != 0) {
        return -1;
    }
    n = PZD_D(*pp)[PZD_PIEZO_PARAMS_N_CREEP];
    if (!whole_in(n, (double)pp->size)
        || pp->size < PZD_PZ_CREEP + PZD_CREEP_MODE_SIZE * (Py_ssize_t)n) {
        PyErr_SetString(PyExc_ValueError, "pp is not a plant array (n_creep and its size)");
        return -1;
    }
    *n_creep = (Py_ssize_t)n;
    return 0;
}

static PyObject *py_static_position_at(PyObject *self, PyObject *args)
{
    PyObject *s_o, *pp_o;
    double x_h, x;
    pzd_arr a[2];
    Py_ssize_t n;
    memset(a, 0, sizeof(a));
    if (!PyArg_ParseTuple(args, "dOO:static_position_at", &x_h, &s_o, &pp_o)) {
        return NULL;
    }
    if (pzd_get(s_o, "s", 'd', 1, 0, &a[0]) != 0 || pzd_get(pp_o, "pp", 'd', 1, 0, &a[1]) != 0
        || plant_array(&a[1], &n) != 0 || pzd_need_size(&a[0], "s", PZD_PS_CREEP + n) != 0) {
        pzd_release(a, 2);
        return NULL;
    }
    x = pzd_static_position_at(x_h, PZD_D(a[0]), PZD_D(a[1]));
    pzd_release(a, 2);
    return PyFloat_FromDouble(x);
}

static PyObject *py_creep_decay_table(PyObject *self, PyObject *args)
{
    PyObject *pp_o, *out_o;
    double dt;
    long long n_sub;
    pzd_arr a[2];
    Py_ssize_t n;
    memset(a, 0, sizeof(a));
    if (!PyArg_ParseTuple(args, "OdLO:creep_decay_table", &pp_o, &dt, &n_sub, &out_o)) {
        return NULL;
    }
    if (pzd_get(pp_o, "pp", 'd', 1, 0, &a[0]) != 0 || plant_array(&a[0], &n) != 0
        || pzd_get(out_o, "out", 'd', 2, 1, &a[1]) != 0) {
        pzd_release(a, 2);
        return NULL;
    }
    if (n_sub < 0 || a[1].shape[0] != n || a[1].shape[1] != 2 * n_sub + 1) {
        pzd_release(a, 2);
        PyErr_Format(PyExc_ValueError, "out must have shape (%zd, 2 n_sub + 1 = %lld)", n,
                     2 * n_sub + 1);
        return NULL;
    }
    pzd_creep_decay_table(PZD_D(a[0]), dt, (int64_t)n_sub, PZD_D(a[1]));
    pzd_release(a, 2);
    Py_RETURN_NONE;
}

static PyObject *py_quantize(PyObject *self, PyObject *args)
{
    PyObject *p_o;
    double x;
    pzd_arr p;
    if (!PyArg_ParseTuple(args, "dO:quantize", &x, &p_o)
        || pzd_get(p_o, "p", 'd', 1, 0, &p) != 0) {
        return NULL;
    }
    if (pzd_need_size(&p, "p", PZD_QUANTIZER_SIZE) != 0) {
        pzd_release(&p, 1);
        return NULL;
    }
    x = pzd_quantize(x, PZD_D(p));
    pzd_release(&p, 1);
    return PyFloat_FromDouble(x);
}

static PyObject *py_apply_fault(PyObject *self, PyObject *args)
{
    PyObject *y_o, *p_o;
    long long code;
    double value, x_noisy, stuck;
    pzd_arr a[2];
    memset(a, 0, sizeof(a));
    if (!PyArg_ParseTuple(args, "LddOdO:apply_fault", &code, &value, &x_noisy, &y_o, &stuck,
                          &p_o)) {
        return NULL;
    }
    if (pzd_get(y_o, "y", 'd', 1, 1, &a[0]) != 0 || pzd_get(p_o, "sensor_p", 'd', 1, 0, &a[1]) != 0
        || pzd_need_size(&a[0], "y", PZD_PIEZO_SAMPLE_VALID + 1) != 0
        || pzd_need_size(&a[1], "sensor_p", PZD_QUANTIZER_SIZE) != 0) {
        pzd_release(a, 2);
        return NULL;
    }
    pzd_apply_fault((int64_t)code, value, x_noisy, PZD_D(a[0]), stuck, PZD_D(a[1]));
    pzd_release(a, 2);
    Py_RETURN_NONE;
}

/* the mechanical kernels for Python (tests, benchmarks; numba's entry points until it
 * leaves): every size checked first */
static int need(const pzd_arr *a, const char *name, Py_ssize_t n)
{
    return pzd_need_size(a, name, n);
}

static int force_table(const pzd_arr *tab)
{
    if (tab->shape[1] != PZD_FORCE_TABLE_WIDTH) {
        PyErr_Format(PyExc_ValueError, "ftab must have %d columns, got %zd",
                     PZD_FORCE_TABLE_WIDTH, tab->shape[1]);
        return -1;
    }
    return 0;
}

static PyObject *py_piezo_rhs(PyObject *self, PyObject *args)
{
    PyObject *s_o, *pp_o, *tab_o, *out_o;
    double t, x_s, f;
    pzd_arr a[4];
    Py_ssize_t n;
    memset(a, 0, sizeof(a));
    if (!PyArg_ParseTuple(args, "dOdOOO:piezo_rhs", &t, &s_o, &x_s, &pp_o, &tab_o, &out_o)) {
        return NULL;
    }
    if (pzd_get(s_o, "s", 'd', 1, 0, &a[0]) || pzd_get(pp_o, "pp", 'd', 1, 0, &a[1])
        || pzd_get(tab_o, "ftab", 'd', 2, 0, &a[2]) || pzd_get(out_o, "out", 'd', 1, 1, &a[3])
        || plant_array(&a[1], &n) || need(&a[0], "s", PZD_PIEZO_STATE_SIZE)
        || need(&a[3], "out", PZD_PIEZO_STATE_SIZE) || force_table(&a[2])) {
        pzd_release(a, 4);
        return NULL;
    }
    f = pzd_piezo_rhs(t, PZD_D(a[0]), x_s, PZD_D(a[1]), PZD_D(a[2]), a[2].shape[0],
                      PZD_D(a[3]));
    pzd_release(a, 4);
    return PyFloat_FromDouble(f);
}

static PyObject *py_rk4_period(PyObject *self, PyObject *args)
{
    PyObject *s_o, *xs_o, *pp_o, *tab_o;
    double t, dt;
    long long n_sub;
    pzd_arr a[4];
    Py_ssize_t n;
    memset(a, 0, sizeof(a));
    if (!PyArg_ParseTuple(args, "ddLOOOO:rk4_period", &t, &dt, &n_sub, &s_o, &xs_o, &pp_o,
                          &tab_o)) {
        return NULL;
    }
    if (pzd_get(s_o, "s", 'd', 1, 1, &a[0]) || pzd_get(xs_o, "xs", 'd', 1, 0, &a[1])
        || pzd_get(pp_o, "pp", 'd', 1, 0, &a[2]) || pzd_get(tab_o, "ftab", 'd', 2, 0, &a[3])
        || plant_array(&a[2], &n) || need(&a[0], "s", PZD_PIEZO_STATE_SIZE)
        || force_table(&a[3])) {
        pzd_release(a, 4);
        return NULL;
    }
    if (n_sub < 0 || a[1].size < 2 * n_sub + 1) {
        pzd_release(a, 4);
        PyErr_Format(PyExc_ValueError, "xs must have 2 n_sub + 1 = %lld entries (n_sub >= 0)",
                     2 * n_sub + 1);
        return NULL;
    }
    pzd_rk4_period(t, dt, (int64_t)n_sub, PZD_D(a[0]), PZD_D(a[1]), PZD_D(a[2]),
                   PZD_D(a[3]), a[3].shape[0]);
    pzd_release(a, 4);
    Py_RETURN_NONE;
}

static PyObject *py_static_positions(PyObject *self, PyObject *args)
{
    PyObject *s_o, *pp_o, *e_o, *out_o;
    double x_h;
    pzd_arr a[4];
    Py_ssize_t n;
    memset(a, 0, sizeof(a));
    if (!PyArg_ParseTuple(args, "dOOOO:static_positions", &x_h, &s_o, &pp_o, &e_o, &out_o)) {
        return NULL;
    }
    if (pzd_get(s_o, "s", 'd', 1, 0, &a[0]) || pzd_get(pp_o, "pp", 'd', 1, 0, &a[1])
        || pzd_get(e_o, "e", 'd', 2, 0, &a[2]) || pzd_get(out_o, "out", 'd', 1, 1, &a[3])
        || plant_array(&a[1], &n)) {
        pzd_release(a, 4);
        return NULL;
    }
    if (a[2].shape[0] > n || a[0].size < PZD_PS_CREEP + a[2].shape[0]
        || a[3].size < a[2].shape[1]) {
        pzd_release(a, 4);
        PyErr_SetString(PyExc_ValueError, "static_positions: e's rows must be creep modes of "
                        "pp and s, out must hold e's columns");
        return NULL;
    }
    pzd_static_positions(x_h, PZD_D(a[0]), PZD_D(a[1]), PZD_D(a[2]), a[2].shape[0],
                         a[2].shape[1], PZD_D(a[3]));
    pzd_release(a, 4);
    Py_RETURN_NONE;
}

static PyObject *py_creep_advance(PyObject *self, PyObject *args)
{
    PyObject *s_o, *e_o;
    double x_h;
    pzd_arr a[2];
    memset(a, 0, sizeof(a));
    if (!PyArg_ParseTuple(args, "dOO:creep_advance", &x_h, &s_o, &e_o)) {
        return NULL;
    }
    if (pzd_get(s_o, "s", 'd', 1, 1, &a[0]) || pzd_get(e_o, "e", 'd', 2, 0, &a[1])) {
        pzd_release(a, 2);
        return NULL;
    }
    if (a[0].size < PZD_PS_CREEP + a[1].shape[0] || (a[1].shape[0] > 0 && a[1].shape[1] < 1)) {
        pzd_release(a, 2);
        PyErr_SetString(PyExc_ValueError, "creep_advance: s must hold e's creep lags and e "
                        "at least one column");
        return NULL;
    }
    pzd_creep_advance(x_h, PZD_D(a[0]), PZD_D(a[1]), a[1].shape[0], a[1].shape[1]);
    pzd_release(a, 2);
    Py_RETURN_NONE;
}

static PyObject *py_advance_exact(PyObject *self, PyObject *args)
{
    PyObject *M_o, *e_o, *s_o;
    double x_h, f0, f1, f2;
    pzd_arr a[3];
    Py_ssize_t nm;
    memset(a, 0, sizeof(a));
    if (!PyArg_ParseTuple(args, "OOOdddd:advance_exact", &M_o, &e_o, &s_o, &x_h, &f0, &f1,
                          &f2)) {
        return NULL;
    }
    if (pzd_get(M_o, "M", 'd', 2, 0, &a[0]) || pzd_get(e_o, "e", 'd', 1, 0, &a[1])
        || pzd_get(s_o, "s", 'd', 1, 1, &a[2])) {
        pzd_release(a, 3);
        return NULL;
    }
    nm = a[0].shape[0];
    if ((nm != 2 && nm != 4) || a[0].shape[1] != nm + a[1].size + 4
        || a[2].size < PZD_PS_CREEP + a[1].size) {
        pzd_release(a, 3);
        PyErr_SetString(PyExc_ValueError, "advance_exact: M must be (2 or 4, nm + n + 4) with n "
                        "= len(e) creep lags, s must hold 4 + n entries");
        return NULL;
    }
    pzd_advance_exact(PZD_D(a[0]), nm, PZD_D(a[1]), a[1].size, PZD_D(a[2]), x_h, f0, f1, f2);
    pzd_release(a, 3);
    Py_RETURN_NONE;
}

static PyObject *py_force_quadratic(PyObject *self, PyObject *args)
{
    double fa, fb, fc, Ts, f0, f1, f2;
    if (!PyArg_ParseTuple(args, "dddd:force_quadratic", &fa, &fb, &fc, &Ts)) {
        return NULL;
    }
    pzd_force_quadratic(fa, fb, fc, Ts, &f0, &f1, &f2);
    return Py_BuildValue("(ddd)", f0, f1, f2);
}

static PyObject *py_mode2_force(PyObject *self, PyObject *args)
{
    double k2, c2, x1, v1, x2, v2;
    if (!PyArg_ParseTuple(args, "dddddd:mode2_force", &k2, &c2, &x1, &v1, &x2, &v2)) {
        return NULL;
    }
    return PyFloat_FromDouble(pzd_mode2_force(k2, c2, x1, v1, x2, v2));
}

static PyObject *py_truth_advance(PyObject *self, PyObject *args)
{
    PyObject *hv_o, *bwp_o, *tq_o;
    double v_prev, v_new, x;
    pzd_arr a[3];
    memset(a, 0, sizeof(a));
    if (!PyArg_ParseTuple(args, "OddOO:truth_advance", &hv_o, &v_prev, &v_new, &bwp_o, &tq_o)) {
        return NULL;
    }
    if (pzd_get(hv_o, "hv", 'd', 1, 1, &a[0]) || pzd_get(bwp_o, "bwp", 'd', 1, 0, &a[1])
        || pzd_get(tq_o, "tq", 'd', 1, 0, &a[2])) {
        pzd_release(a, 3);
        return NULL;
    }
    if (a[2].size > 0) {
        const double *q = PZD_D(a[2]);
        double hi = (double)a[2].size;
        if (a[2].size < 5 || !whole_in(q[2], hi) || !whole_in(q[3], hi) || !whole_in(q[4], hi)
            || pzd_packed_length(q) > a[2].size || a[0].size < 1 + (Py_ssize_t)q[3]) {
            pzd_release(a, 3);
            PyErr_SetString(PyExc_ValueError, "truth_advance: tq is not a packed chain, or hv "
                            "does not hold 1 + its plays");
            return NULL;
        }
    } else if (need(&a[1], "bwp", PZD_BOUC_WEN_PARAMS_SIZE) || need(&a[0], "hv", 1)) {
        pzd_release(a, 3);
        return NULL;
    }
    x = pzd_truth_advance(PZD_D(a[0]), v_prev, v_new, PZD_D(a[1]), PZD_D(a[2]), a[2].size);
    pzd_release(a, 3);
    return PyFloat_FromDouble(x);
}

static PyMethodDef methods[] = {
    {"piezo_loop", piezo_loop, METH_VARARGS,
     "piezo_loop(kind, n_ticks, bench, sched, run, cp, cs)\n--\n\n"
     "Run n_ticks ticks with the built-in controller kind (GIL released); return the "
     "ticks completed."},
    {"force_eval", py_force_eval, METH_VARARGS,
     "force_eval(table, t, x, xdot)\n--\n\nThe sum of a force table's rows."},
    {"static_position_at", py_static_position_at, METH_VARARGS,
     "static_position_at(x_h, s, pp)\n--\n\nX_s = x_h + sum_k c_k (z_k - w_k x_h)."},
    {"creep_decay_table", py_creep_decay_table, METH_VARARGS,
     "creep_decay_table(pp, dt, n_sub, out)\n--\n\n"
     "out[i, q] = exp(-(q dt / 2) / tau_i), q = 0 .. 2 n_sub."},
    {"piezo_rhs", py_piezo_rhs, METH_VARARGS,
     "piezo_rhs(t, s, x_s, pp, ftab, out)\n--\n\n"
     "d s[0:4] / dt into out[0:4]; returns the external force."},
    {"rk4_period", py_rk4_period, METH_VARARGS,
     "rk4_period(t, dt, n_sub, s, xs, pp, ftab)\n--\n\n"
     "n_sub RK4 steps of s[0:4] over one period (in place)."},
    {"static_positions", py_static_positions, METH_VARARGS,
     "static_positions(x_h, s, pp, e, out)\n--\n\n"
     "The static position at the creep table's stage offsets."},
    {"creep_advance", py_creep_advance, METH_VARARGS,
     "creep_advance(x_h, s, e)\n--\n\nThe creep lags of s to the period's end (in place)."},
    {"advance_exact", py_advance_exact, METH_VARARGS,
     "advance_exact(M, e, s, x_h, f0, f1, f2)\n--\n\nOne exact period of s (in place)."},
    {"force_quadratic", py_force_quadratic, METH_VARARGS,
     "force_quadratic(fa, fb, fc, Ts)\n--\n\n(f0, f1, f2) of the quadratic hold."},
    {"mode2_force", py_mode2_force, METH_VARARGS,
     "mode2_force(k2, c2, x1, v1, x2, v2)\n--\n\nk2 (x1 - x2) + c2 (v1 - v2)."},
    {"truth_advance", py_truth_advance, METH_VARARGS,
     "truth_advance(hv, v_prev, v_new, bwp, tq)\n--\n\n"
     "The true hysteresis along the jump (hv in place); returns x_h(v_new)."},
    {"quantize", py_quantize, METH_VARARGS,
     "quantize(x, p)\n--\n\nClip to [lo, hi] and round to the grid of step lsb."},
    {"apply_fault", py_apply_fault, METH_VARARGS,
     "apply_fault(code, value, x_noisy, y, stuck_value, sensor_p)\n--\n\n"
     "Write the delivered sample y for a fault code (in place)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "piezodob._c._piezo",
    "The piezo family of the sampled-data loop (plant, tick, compiled loop) in C.", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__piezo(void)
{
    return pzd_module_with_type(&module, &TickerType, "Ticker");
}
