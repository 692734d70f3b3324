/* mod_affine.c: piezodob._c._affine, the control-affine family of the simulator.
 *
 * The kernels are in include/pzd_affine.h (plants, RK4 period, tick); this file is the
 * Python side: every array is taken through the buffer protocol and every size, shape
 * and index a kernel will use is checked before it runs (a bad argument raises
 * TypeError/ValueError naming it, never a crash).  The plant functions take the arrays
 * piezodob.plants.examples passes; tick_sense and tick_apply the fields of
 * piezodob.sim.affine's bundles. */
#include "pzd_py.h"
#include "pzd_common.h"
#include "pzd_layouts.h"
#include "pzd_affine.h"

#include <stdarg.h>
#include <stdio.h>

/* ---------------------------------------------------------------------------------- */
/* a 4-D float64 array (pzd_py.h's arrays have at most PZD_MAX_DIM dimensions): the
 * disturbance table (N or 1, n_sub, 3, m) */
typedef struct {
    Py_buffer view;
    int held;
    const double *data;
    Py_ssize_t shape[4];
} dist_arr;

static int get_dist(PyObject *obj, dist_arr *d)
{
    const char *f;
    int i;
    memset(d, 0, sizeof(*d));
    if (PyObject_GetBuffer(obj, &d->view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError,
                     "dist must be a C-contiguous numpy array of float64, got %.80s",
                     Py_TYPE(obj)->tp_name);
        return -1;
    }
    d->held = 1;
    f = d->view.format ? d->view.format : "B";
    if (f[0] == '<' || f[0] == '=' || f[0] == '@') {
        ++f;
    }
    if (!(d->view.itemsize == 8 && f[0] == 'd' && f[1] == '\0')) {
        PyErr_Format(PyExc_TypeError, "dist must be an array of float64, got format '%s'",
                     d->view.format ? d->view.format : "B");
        return -1;
    }
    if (d->view.ndim != 4) {
        PyErr_Format(PyExc_ValueError,
                     "dist must have 4 dimensions (N or 1, n_sub, 3, m), got %d",
                     d->view.ndim);
        return -1;
    }
    for (i = 0; i < 4; ++i) {
        d->shape[i] = d->view.shape[i];
    }
    d->data = (const double *)d->view.buf;
    return 0;
}

static void release_dist(dist_arr *d)
{
    if (d->held) {
        PyBuffer_Release(&d->view);
        d->held = 0;
    }
}

static int bad(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    PyErr_FormatV(PyExc_ValueError, fmt, ap);
    va_end(ap);
    return -1;
}

/* a 1-D array of exactly n elements */
static int need_1d(const pzd_arr *a, const char *name, Py_ssize_t n)
{
    if (a->view.ndim != 1 || a->shape[0] != n) {
        return bad("%s must have shape (%zd,), got %zd dimension(s) of %zd elements", name,
                   n, (Py_ssize_t)a->view.ndim, a->size);
    }
    return 0;
}

/* a 2-D array of at least rows rows and exactly cols columns */
static int need_rows(const pzd_arr *a, const char *name, Py_ssize_t rows, Py_ssize_t cols)
{
    if (a->view.ndim != 2 || a->shape[1] != cols || a->shape[0] < rows) {
        return bad("%s must have shape (N, %zd) with N >= %zd, got shape (%zd, %zd) of %d "
                   "dimension(s)", name, cols, rows, a->shape[0], a->shape[1],
                   a->view.ndim);
    }
    return 0;
}

/* the truncation int(x) of a loop setting, refused unless finite and within [lo, hi] */
static int setting(const double *lp, int idx, const char *name, int64_t lo, int64_t hi,
                   int64_t *out)
{
    const double x = lp[idx];
    if (!(x > (double)lo - 1.0 && x < (double)hi + 1.0)) {
        char buf[32];
        snprintf(buf, sizeof buf, "%.17g", x);
        return bad("lp[%s] = %s must be finite and within [%lld, %lld] (int() of it)", name,
                   buf, (long long)lo, (long long)hi);
    }
    *out = (int64_t)x;
    return 0;
}

static int plant_params(int64_t kind, const pzd_arr *pp)
{
    const Py_ssize_t need = kind == PZD_AFFINE_KIND_TWO_LINK ? PZD_TWO_LINK_PARAMS_SIZE
                                                             : PZD_XY_STAGE_PARAMS_SIZE;
    return pzd_need_size(pp, "pp", need);
}

/* ---------------------------------------------------------------------------------- */
/* what tick_sense reads and writes: m = y.size, n = s.size (any order: the Python path
 * of a plant of any order may call it), rows: the ticks the run will address */
static int check_sense(pzd_affine_run *r, const pzd_arr *lp, const pzd_arr *sp,
                       const pzd_arr *noise, const dist_arr *dist, const pzd_arr *s,
                       const pzd_arr *y, const pzd_arr *oracle, Py_ssize_t rows)
{
    Py_ssize_t m, n;
    if (pzd_need_size(lp, "lp", PZD_AFFINE_LOOP_PARAMS_SIZE)
        || pzd_need_size(sp, "sensor_p", PZD_QUANTIZER_SIZE)) {
        return -1;
    }
    if (y->view.ndim != 1 || y->shape[0] < 1) {
        return bad("y must be a 1-D array of at least one coordinate");
    }
    m = y->shape[0];
    if (s->view.ndim != 1 || s->shape[0] < m) {
        return bad("s must be a 1-D array of at least m = %zd elements, got %zd", m,
                   s->size);
    }
    n = s->shape[0];
    if (need_rows(noise, "noise", rows, m)) {
        return -1;
    }
    if (dist->shape[0] < 1 || dist->shape[1] < 1 || dist->shape[2] != 3
        || dist->shape[3] != m) {
        return bad("dist must have shape (N or 1, n_sub, 3, %zd) with N, n_sub >= 1, got "
                   "(%zd, %zd, %zd, %zd)", m, dist->shape[0], dist->shape[1],
                   dist->shape[2], dist->shape[3]);
    }
    if (oracle->view.ndim != 1 || oracle->shape[0] < n + m) {
        return bad("oracle must be a 1-D array of at least n + m = %zd elements, got %zd",
                   n + m, oracle->size);
    }
    r->m = m;
    r->n = n;
    r->n_dist = dist->shape[0];
    r->dist_sub = dist->shape[1];
    r->lp = PZD_D(*lp);
    r->sensor_p = PZD_D(*sp);
    r->noise = PZD_D(*noise);
    r->dist = dist->data;
    r->s = PZD_D(*s);
    r->y = PZD_D(*y);
    r->oracle = PZD_D(*oracle);
    return 0;
}

/* the rest of what tick_command and tick_apply read and write, after check_sense's
 * fields m, n, dist and lp are set from the same arrays */
enum { X_PP, X_DP, X_U, X_VAPP, X_VPEND, X_OX, X_OXD, X_OY, X_OU, X_OV, X_OF, X_F, X_B,
       X_KB, X_ST, X_N };
static const char *const X_NAMES[X_N] = {"pp", "dac_p", "u", "v_app", "v_pending", "o_x",
                                         "o_xd", "o_y", "o_u", "o_v", "o_f", "f", "b",
                                         "kbuf", "st"};

/* tick_command: the DAC, delay and records of a plant of any order (n = order m) */
static int check_command(pzd_affine_run *r, pzd_arr *x, Py_ssize_t rows)
{
    const Py_ssize_t m = r->m, n = r->n;
    int i;
    if (n < m || n % m != 0) {
        return bad("s (the state, %zd elements) must hold order * m values, m = y.size = "
                   "%zd", n, m);
    }
    if (pzd_need_size(&x[X_DP], "dac_p", PZD_QUANTIZER_SIZE)) {
        return -1;
    }
    for (i = X_U; i <= X_VPEND; ++i) {
        if (need_1d(&x[i], X_NAMES[i], m)) {
            return -1;
        }
    }
    for (i = X_OX; i <= X_OF; ++i) {
        if (need_rows(&x[i], X_NAMES[i], rows, m)) {
            return -1;
        }
    }
    r->dac_p = PZD_D(x[X_DP]);
    r->u = PZD_D(x[X_U]);
    r->v_app = PZD_D(x[X_VAPP]);
    r->v_pending = PZD_D(x[X_VPEND]);
    r->rec_x = PZD_D(x[X_OX]);
    r->rec_xdot = PZD_D(x[X_OXD]);
    r->rec_y = PZD_D(x[X_OY]);
    r->rec_u = PZD_D(x[X_OU]);
    r->rec_v = PZD_D(x[X_OV]);
    r->rec_f = PZD_D(x[X_OF]);
    return 0;
}

/* tick_apply: tick_command's arrays and a built-in plant of m = 2 coordinates */
static int check_apply(pzd_affine_run *r, pzd_arr *x, Py_ssize_t rows)
{
    const Py_ssize_t m = r->m, n = r->n;
    int64_t kind, n_sub;
    if (m != PZD_AFFINE_M || n != 2 * m) {
        return bad("a built-in plant has m = %d coordinates and a state of %d, got y of "
                   "%zd and s of %zd", PZD_AFFINE_M, 2 * PZD_AFFINE_M, m, n);
    }
    if (check_command(r, x, rows)
        || setting(r->lp, PZD_AFFINE_LOOP_PARAMS_PLANT_KIND, "plant_kind",
                   PZD_AFFINE_KIND_TWO_LINK, PZD_AFFINE_KIND_XY_STAGE, &kind)
        || setting(r->lp, PZD_AFFINE_LOOP_PARAMS_N_SUB, "n_sub", 0, r->dist_sub, &n_sub)
        || plant_params(kind, &x[X_PP])) {
        return -1;
    }
    if (need_1d(&x[X_F], "f", m) || need_rows(&x[X_B], "b", m, m)
        || x[X_B].shape[0] != m || need_rows(&x[X_KB], "kbuf", 4, n)
        || x[X_KB].shape[0] != 4 || need_1d(&x[X_ST], "st", n)) {
        if (!PyErr_Occurred()) {
            bad("b must have shape (%zd, %zd) and kbuf (4, %zd)", m, m, n);
        }
        return -1;
    }
    r->pp = PZD_D(x[X_PP]);
    r->f = PZD_D(x[X_F]);
    r->b = PZD_D(x[X_B]);
    r->kb = PZD_D(x[X_KB]);
    r->st = PZD_D(x[X_ST]);
    return 0;
}

static int tick_index(long long k, Py_ssize_t rows)
{
    if (k < 0 || k >= rows) {
        return bad("k = %lld is outside the records' %zd rows", k, rows);
    }
    return 0;
}

/* --- tick_sense / tick_apply -------------------------------------------------------- */
enum { S_LP, S_SP, S_NOISE, S_S, S_Y, S_OR, S_N };

static PyObject *tick_sense(PyObject *self, PyObject *args)
{
    long long k;
    PyObject *o[S_N + 1];
    pzd_arr a[S_N];
    dist_arr dist;
    pzd_affine_run r;
    int ok = 0, res = 0;
    memset(a, 0, sizeof a);
    memset(&dist, 0, sizeof dist);
    memset(&r, 0, sizeof r);
    if (!PyArg_ParseTuple(args, "LOOOOOOO:tick_sense", &k, &o[S_LP], &o[S_SP],
                          &o[S_NOISE], &o[S_N], &o[S_S], &o[S_Y], &o[S_OR])) {
        return NULL;
    }
    if (pzd_get(o[S_LP], "lp", 'd', 1, 0, &a[S_LP])
        || pzd_get(o[S_SP], "sensor_p", 'd', 1, 0, &a[S_SP])
        || pzd_get(o[S_NOISE], "noise", 'd', 2, 0, &a[S_NOISE]) || get_dist(o[S_N], &dist)
        || pzd_get(o[S_S], "s", 'd', 1, 0, &a[S_S]) || pzd_get(o[S_Y], "y", 'd', 1, 1, &a[S_Y])
        || pzd_get(o[S_OR], "oracle", 'd', 1, 1, &a[S_OR])
        || tick_index(k, a[S_NOISE].shape[0])
        || check_sense(&r, &a[S_LP], &a[S_SP], &a[S_NOISE], &dist, &a[S_S], &a[S_Y],
                       &a[S_OR], (Py_ssize_t)k + 1)) {
        goto done;
    }
    res = pzd_affine_tick_sense(&r, (int64_t)k);
    ok = 1;
done:
    pzd_release(a, S_N);
    release_dist(&dist);
    if (!ok) {
        return NULL;
    }
    return PyBool_FromLong(res);
}

/* tick_apply (plant = 1) and tick_command (plant = 0): the same arrays but for the
 * plant's (pp, f, b, kbuf, st) */
static PyObject *tick_after(PyObject *args, int plant)
{
    long long k;
    PyObject *lp_o, *dist_o, *s_o, *y_o, *x_o[X_N];
    pzd_arr lp, s, y, x[X_N];
    dist_arr dist;
    pzd_affine_run r;
    int ok = 0, res = 0, i;
    const int last = plant ? X_N : X_OF + 1;
    memset(x, 0, sizeof x);
    memset(x_o, 0, sizeof x_o);
    memset(&lp, 0, sizeof lp);
    memset(&s, 0, sizeof s);
    memset(&y, 0, sizeof y);
    memset(&dist, 0, sizeof dist);
    memset(&r, 0, sizeof r);
    if (plant) {
        if (!PyArg_ParseTuple(args, "LOOOOOOOOOOOOOOOOOOO:tick_apply", &k, &lp_o,
                              &x_o[X_PP], &x_o[X_DP], &dist_o, &s_o, &y_o, &x_o[X_U],
                              &x_o[X_VAPP], &x_o[X_VPEND], &x_o[X_OX], &x_o[X_OXD],
                              &x_o[X_OY], &x_o[X_OU], &x_o[X_OV], &x_o[X_OF], &x_o[X_F],
                              &x_o[X_B], &x_o[X_KB], &x_o[X_ST])) {
            return NULL;
        }
    } else if (!PyArg_ParseTuple(args, "LOOOOOOOOOOOOOO:tick_command", &k, &lp_o,
                                 &x_o[X_DP], &dist_o, &s_o, &y_o, &x_o[X_U], &x_o[X_VAPP],
                                 &x_o[X_VPEND], &x_o[X_OX], &x_o[X_OXD], &x_o[X_OY],
                                 &x_o[X_OU], &x_o[X_OV], &x_o[X_OF])) {
        return NULL;
    }
    if (pzd_get(lp_o, "lp", 'd', 1, 0, &lp) || get_dist(dist_o, &dist)
        || pzd_get(s_o, "s", 'd', 1, plant, &s) || pzd_get(y_o, "y", 'd', 1, 0, &y)) {
        goto done;
    }
    for (i = plant ? 0 : X_DP; i < last; ++i) {
        const int w = !(i == X_PP || i == X_DP || i == X_U);
        const int nd = (i >= X_OX && i <= X_OF) || i == X_B || i == X_KB ? 2 : 1;
        if (pzd_get(x_o[i], X_NAMES[i], 'd', nd, w, &x[i])) {
            goto done;
        }
    }
    if (pzd_need_size(&lp, "lp", PZD_AFFINE_LOOP_PARAMS_SIZE)) {
        goto done;
    }
    /* the fields tick_sense would set, from the same arrays */
    if (y.shape[0] < 1 || dist.shape[0] < 1 || dist.shape[1] < 1 || dist.shape[2] != 3
        || dist.shape[3] != y.shape[0]) {
        bad("dist must have shape (N or 1, n_sub, 3, m) with m = y.size = %zd, got "
            "(%zd, %zd, %zd, %zd)", y.shape[0], dist.shape[0], dist.shape[1],
            dist.shape[2], dist.shape[3]);
        goto done;
    }
    r.m = y.shape[0];
    r.n = s.shape[0];
    r.n_dist = dist.shape[0];
    r.dist_sub = dist.shape[1];
    r.lp = PZD_D(lp);
    r.dist = dist.data;
    r.s = PZD_D(s);
    r.y = PZD_D(y);
    if (tick_index(k, x[X_OX].shape[0])
        || (plant ? check_apply(&r, x, (Py_ssize_t)k + 1)
                  : check_command(&r, x, (Py_ssize_t)k + 1))) {
        goto done;
    }
    if (plant) {
        Py_BEGIN_ALLOW_THREADS
        res = pzd_affine_tick_apply(&r, (int64_t)k);
        Py_END_ALLOW_THREADS
    } else {
        res = pzd_affine_tick_command(&r, (int64_t)k);
    }
    ok = 1;
done:
    pzd_release(&lp, 1);
    pzd_release(&s, 1);
    pzd_release(&y, 1);
    pzd_release(x, X_N);
    release_dist(&dist);
    if (!ok) {
        return NULL;
    }
    return PyBool_FromLong(res);
}

static PyObject *tick_apply(PyObject *self, PyObject *args) { return tick_after(args, 1); }

static PyObject *tick_command(PyObject *self, PyObject *args)
{
    return tick_after(args, 0);
}

/* --- the plants ---------------------------------------------------------------------- */
/* q, qd, p, f_out, b_out as piezodob.plants.examples passes them: q, qd at least 2
 * elements, p the plant's parameter block, f_out at least 2, b_out 2-D of at least 2 x 2
 * (filled at row stride b_out.shape[1]: b_out[i, j] in numpy) */
static int get_fb_args(PyObject *args, const char *fname, int64_t need_p, pzd_arr *a)
{
    PyObject *o[5];
    static const char *const names[5] = {"q", "qd", "p", "f_out", "b_out"};
    int i;
    if (!PyArg_UnpackTuple(args, fname, 5, 5, &o[0], &o[1], &o[2], &o[3], &o[4])) {
        return -1;
    }
    for (i = 0; i < 5; ++i) {
        if (pzd_get(o[i], names[i], 'd', i == 4 ? 2 : 1, i >= 3, &a[i])) {
            return -1;
        }
    }
    if (pzd_need_size(&a[0], "q", 2) || pzd_need_size(&a[1], "qd", 2)
        || pzd_need_size(&a[2], "p", need_p) || pzd_need_size(&a[3], "f_out", 2)) {
        return -1;
    }
    if (a[4].shape[0] < 2 || a[4].shape[1] < 2) {
        return bad("b_out must have shape (2, 2), got (%zd, %zd)", a[4].shape[0],
                   a[4].shape[1]);
    }
    return 0;
}

static PyObject *two_link_fb(PyObject *self, PyObject *args)
{
    pzd_arr a[5];
    memset(a, 0, sizeof a);
    if (get_fb_args(args, "two_link_fb", PZD_TWO_LINK_PARAMS_SIZE, a)) {
        pzd_release(a, 5);
        return NULL;
    }
    pzd_two_link_fb(PZD_D(a[0]), PZD_D(a[1]), PZD_D(a[2]), PZD_D(a[3]), PZD_D(a[4]),
                    (int64_t)a[4].shape[1]);
    pzd_release(a, 5);
    Py_RETURN_NONE;
}

static PyObject *xy_stage_fb(PyObject *self, PyObject *args)
{
    pzd_arr a[5];
    memset(a, 0, sizeof a);
    if (get_fb_args(args, "xy_stage_fb", PZD_XY_STAGE_PARAMS_SIZE, a)) {
        pzd_release(a, 5);
        return NULL;
    }
    pzd_xy_stage_fb(PZD_D(a[0]), PZD_D(a[1]), PZD_D(a[2]), PZD_D(a[3]), PZD_D(a[4]),
                    (int64_t)a[4].shape[1]);
    pzd_release(a, 5);
    Py_RETURN_NONE;
}

static PyObject *two_link_mass_matrix(PyObject *self, PyObject *args)
{
    PyObject *o[3];
    pzd_arr a[3];
    int ok = 0;
    memset(a, 0, sizeof a);
    if (!PyArg_UnpackTuple(args, "two_link_mass_matrix", 3, 3, &o[0], &o[1], &o[2])) {
        return NULL;
    }
    if (pzd_get(o[0], "q", 'd', 1, 0, &a[0]) || pzd_get(o[1], "p", 'd', 1, 0, &a[1])
        || pzd_get(o[2], "out", 'd', 2, 1, &a[2]) || pzd_need_size(&a[0], "q", 2)
        || pzd_need_size(&a[1], "p", PZD_TWO_LINK_PARAMS_SIZE)) {
        goto done;
    }
    if (a[2].shape[0] < 2 || a[2].shape[1] < 2) {
        bad("out must have shape (2, 2), got (%zd, %zd)", a[2].shape[0], a[2].shape[1]);
        goto done;
    }
    pzd_two_link_mass_matrix(PZD_D(a[0]), PZD_D(a[1]), PZD_D(a[2]), (int64_t)a[2].shape[1]);
    ok = 1;
done:
    pzd_release(a, 3);
    if (!ok) {
        return NULL;
    }
    Py_RETURN_NONE;
}

static PyObject *two_link_energy(PyObject *self, PyObject *args)
{
    PyObject *o[3];
    pzd_arr a[3];
    double e = 0.0;
    int ok = 0;
    memset(a, 0, sizeof a);
    if (!PyArg_UnpackTuple(args, "two_link_energy", 3, 3, &o[0], &o[1], &o[2])) {
        return NULL;
    }
    if (pzd_get(o[0], "q", 'd', 1, 0, &a[0]) || pzd_get(o[1], "qd", 'd', 1, 0, &a[1])
        || pzd_get(o[2], "p", 'd', 1, 0, &a[2]) || pzd_need_size(&a[0], "q", 2)
        || pzd_need_size(&a[1], "qd", 2)
        || pzd_need_size(&a[2], "p", PZD_TWO_LINK_PARAMS_SIZE)) {
        goto done;
    }
    e = pzd_two_link_energy(PZD_D(a[0]), PZD_D(a[1]), PZD_D(a[2]));
    ok = 1;
done:
    pzd_release(a, 3);
    if (!ok) {
        return NULL;
    }
    return PyFloat_FromDouble(e);
}

static PyObject *quantize(PyObject *self, PyObject *args)
{
    double x, q;
    PyObject *po;
    pzd_arr p;
    if (!PyArg_ParseTuple(args, "dO:quantize", &x, &po)) {
        return NULL;
    }
    if (pzd_get(po, "p", 'd', 1, 0, &p) || pzd_need_size(&p, "p", PZD_QUANTIZER_SIZE)) {
        pzd_release(&p, 1);
        return NULL;
    }
    q = pzd_quantize(x, PZD_D(p));
    pzd_release(&p, 1);
    return PyFloat_FromDouble(q);
}

/* --- the loop ------------------------------------------------------------------------ */
/* the fields of a bundle (a NamedTuple, or any sequence of n arrays): *seq holds them
 * (a new reference the caller releases) */
static int fields(PyObject *bundle, const char *name, Py_ssize_t n, PyObject **seq,
                  PyObject **out)
{
    Py_ssize_t i;
    *seq = PySequence_Fast(bundle, "");
    if (*seq == NULL || PySequence_Fast_GET_SIZE(*seq) != n) {
        PyErr_Clear();
        Py_CLEAR(*seq);
        PyErr_Format(PyExc_TypeError, "%s must be a sequence of %zd arrays", name, n);
        return -1;
    }
    for (i = 0; i < n; ++i) {
        out[i] = PySequence_Fast_GET_ITEM(*seq, i);
    }
    return 0;
}

static PyObject *loop(PyObject *self, PyObject *args)
{
    long long kind, n_ticks;
    PyObject *bo, *so, *ro, *cpo, *cso, *b_o[4], *s_o[3], *r_o[17];
    PyObject *seqs[3] = {NULL, NULL, NULL};
    /* bench: lp pp sensor_p dac_p; schedule: noise dist ref; run: s y u oracle v_app
     * v_pending rec_x rec_xdot rec_y rec_u rec_v rec_f rec_sig f b kbuf st */
    pzd_arr lp, sp, noise, ref, s, y, oracle, rec_sig, cp, cs, x[X_N];
    pzd_arr *all[10] = {&lp, &sp, &noise, &ref, &s, &y, &oracle, &rec_sig, &cp, &cs};
    dist_arr dist;
    pzd_affine_run r;
    pzd_affine_ctrl c;
    const char *why = "";
    int64_t done = 0;
    int ok = 0, i;
    Py_ssize_t rows;
    memset(x, 0, sizeof x);
    for (i = 0; i < 10; ++i) {
        memset(all[i], 0, sizeof(pzd_arr));
    }
    memset(&dist, 0, sizeof dist);
    memset(&r, 0, sizeof r);
    memset(&c, 0, sizeof c);
    if (!PyArg_ParseTuple(args, "LLOOOOO:loop", &kind, &n_ticks, &bo, &so, &ro, &cpo, &cso)) {
        return NULL;
    }
    if (n_ticks < 0) {
        bad("n_ticks must be >= 0, got %lld", n_ticks);
        return NULL;
    }
    rows = (Py_ssize_t)n_ticks;
    if (fields(bo, "bench", 4, &seqs[0], b_o) || fields(so, "schedule", 3, &seqs[1], s_o)
        || fields(ro, "run", 17, &seqs[2], r_o)) {
        goto done;
    }
    if (pzd_get(b_o[0], "lp", 'd', 1, 0, &lp) || pzd_get(b_o[1], "pp", 'd', 1, 0, &x[X_PP])
        || pzd_get(b_o[2], "sensor_p", 'd', 1, 0, &sp)
        || pzd_get(b_o[3], "dac_p", 'd', 1, 0, &x[X_DP])
        || pzd_get(s_o[0], "noise", 'd', 2, 0, &noise) || get_dist(s_o[1], &dist)
        || pzd_get(s_o[2], "ref", 'd', 3, 0, &ref) || pzd_get(r_o[0], "s", 'd', 1, 1, &s)
        || pzd_get(r_o[1], "y", 'd', 1, 1, &y) || pzd_get(r_o[2], "u", 'd', 1, 1, &x[X_U])
        || pzd_get(r_o[3], "oracle", 'd', 1, 1, &oracle)
        || pzd_get(r_o[4], "v_app", 'd', 1, 1, &x[X_VAPP])
        || pzd_get(r_o[5], "v_pending", 'd', 1, 1, &x[X_VPEND])) {
        goto done;
    }
    for (i = 0; i < 6; ++i) {
        if (pzd_get(r_o[6 + i], X_NAMES[X_OX + i], 'd', 2, 1, &x[X_OX + i])) {
            goto done;
        }
    }
    if (pzd_get(r_o[12], "rec_sig", 'd', 2, 1, &rec_sig)
        || pzd_get(r_o[13], "f", 'd', 1, 1, &x[X_F]) || pzd_get(r_o[14], "b", 'd', 2, 1, &x[X_B])
        || pzd_get(r_o[15], "kbuf", 'd', 2, 1, &x[X_KB])
        || pzd_get(r_o[16], "st", 'd', 1, 1, &x[X_ST]) || pzd_get(cpo, "cp", 'd', 1, 0, &cp)
        || pzd_get(cso, "cs", 'd', 1, 1, &cs)) {
        goto done;
    }
    if (check_sense(&r, &lp, &sp, &noise, &dist, &s, &y, &oracle, rows)
        || check_apply(&r, x, rows)) {
        goto done;
    }
    if (ref.shape[0] < rows || ref.shape[1] < 3 || ref.shape[2] != r.m) {
        bad("ref must have shape (N, 3, %lld) with N >= %lld, got (%zd, %zd, %zd)",
            (long long)r.m, n_ticks, ref.shape[0], ref.shape[1], ref.shape[2]);
        goto done;
    }
    if (rec_sig.shape[0] < rows) {
        bad("rec_sig must have at least %lld rows, got %zd", n_ticks, rec_sig.shape[0]);
        goto done;
    }
    c.kind = kind;
    c.n_p = cp.size;
    c.n_s = cs.size;
    c.ref_rows = ref.shape[1];
    c.n_sig = rec_sig.shape[1];
    c.n_lf = c.n_s < r.m ? c.n_s : r.m;
    c.p = PZD_D(cp);
    c.ref = PZD_D(ref);
    c.s = PZD_D(cs);
    c.sig = PZD_D(rec_sig);
    if (!pzd_ctrl_check(c.kind, c.p, c.n_p, c.n_s, c.n_sig, &why)) {
        bad("controller kind %lld: %s", kind, why);
        goto done;
    }
    if (kind == PZD_KIND_LINEAR_FEEDBACK && c.n_sig < c.n_lf) {
        bad("the linear feedback of %lld coordinates needs as many signals, got %lld",
            (long long)c.n_lf, (long long)c.n_sig);
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    done = pzd_affine_loop((int64_t)n_ticks, &r, &c);
    Py_END_ALLOW_THREADS
    ok = 1;
done:
    for (i = 0; i < 10; ++i) {
        pzd_release(all[i], 1);
    }
    pzd_release(x, X_N);
    release_dist(&dist);
    for (i = 0; i < 3; ++i) {
        Py_XDECREF(seqs[i]);
    }
    if (!ok) {
        return NULL;
    }
    return PyLong_FromLongLong((long long)done);
}

/* --- Ticks: the tick functions of one run, its arrays checked once ------------------ */
/* Ticks(bench, schedule, run, plant=True): the arrays of AffineBench, AffineSchedule and
 * AffineRun checked once and held (referenced, so numpy refuses to resize them; the
 * small blocks lp, pp, sensor_p and dac_p are copied as checked) for the per-tick calls
 * sense(k), command(k) and, for a built-in plant, apply(k), which then only check k: the Python loop of a Python controller, or of a
 * Python plant (plant=False: a state of order * m values; pp and the plant's scratch
 * are not used), calls the C ticks at the cost of a method call. */
enum { T_LP, T_SP, T_NOISE, T_S, T_Y, T_OR, T_N };

#define PP_MAX (PZD_TWO_LINK_PARAMS_SIZE > PZD_XY_STAGE_PARAMS_SIZE \
                ? PZD_TWO_LINK_PARAMS_SIZE : PZD_XY_STAGE_PARAMS_SIZE)

typedef struct {
    PyObject_HEAD
    pzd_arr a[T_N];
    pzd_arr x[X_N];
    dist_arr dist;
    pzd_affine_run r;
    Py_ssize_t rows;
    int plant;
    /* copies of the settings and parameters, as checked at __init__ (a controller's
     * step that wrote lp could not make a later tick read out of bounds) */
    double lp[PZD_AFFINE_LOOP_PARAMS_SIZE], pp[PP_MAX], sp[PZD_QUANTIZER_SIZE],
        dp[PZD_QUANTIZER_SIZE];
} TicksObject;

static void ticks_dealloc(TicksObject *self)
{
    pzd_release(self->a, T_N);
    pzd_release(self->x, X_N);
    release_dist(&self->dist);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int ticks_init(TicksObject *self, PyObject *args, PyObject *kw)
{
    static char *kwlist[] = {"bench", "schedule", "run", "plant", NULL};
    PyObject *bo, *so, *ro, *b_o[4], *s_o[3], *r_o[17];
    PyObject *seqs[3] = {NULL, NULL, NULL};
    int plant = 1, i, res = -1;
    Py_ssize_t rows;
    pzd_release(self->a, T_N); /* __init__ called again */
    pzd_release(self->x, X_N);
    release_dist(&self->dist);
    memset(self->a, 0, sizeof self->a);
    memset(self->x, 0, sizeof self->x);
    memset(&self->dist, 0, sizeof self->dist);
    memset(&self->r, 0, sizeof self->r);
    self->rows = 0;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "OOO|p:Ticks", kwlist, &bo, &so, &ro,
                                     &plant)) {
        return -1;
    }
    self->plant = plant;
    if (fields(bo, "bench", 4, &seqs[0], b_o) || fields(so, "schedule", 3, &seqs[1], s_o)
        || fields(ro, "run", 17, &seqs[2], r_o)) {
        goto done;
    }
    if (pzd_get(b_o[0], "lp", 'd', 1, 0, &self->a[T_LP])
        || (plant && pzd_get(b_o[1], "pp", 'd', 1, 0, &self->x[X_PP]))
        || pzd_get(b_o[2], "sensor_p", 'd', 1, 0, &self->a[T_SP])
        || pzd_get(b_o[3], "dac_p", 'd', 1, 0, &self->x[X_DP])
        || pzd_get(s_o[0], "noise", 'd', 2, 0, &self->a[T_NOISE])
        || get_dist(s_o[1], &self->dist)
        || pzd_get(r_o[0], "s", 'd', 1, 1, &self->a[T_S])
        || pzd_get(r_o[1], "y", 'd', 1, 1, &self->a[T_Y])
        || pzd_get(r_o[2], "u", 'd', 1, 0, &self->x[X_U])
        || pzd_get(r_o[3], "oracle", 'd', 1, 1, &self->a[T_OR])
        || pzd_get(r_o[4], "v_app", 'd', 1, 1, &self->x[X_VAPP])
        || pzd_get(r_o[5], "v_pending", 'd', 1, 1, &self->x[X_VPEND])) {
        goto done;
    }
    for (i = 0; i < 6; ++i) {
        if (pzd_get(r_o[6 + i], X_NAMES[X_OX + i], 'd', 2, 1, &self->x[X_OX + i])) {
            goto done;
        }
    }
    if (plant && (pzd_get(r_o[13], "f", 'd', 1, 1, &self->x[X_F])
                  || pzd_get(r_o[14], "b", 'd', 2, 1, &self->x[X_B])
                  || pzd_get(r_o[15], "kbuf", 'd', 2, 1, &self->x[X_KB])
                  || pzd_get(r_o[16], "st", 'd', 1, 1, &self->x[X_ST]))) {
        goto done;
    }
    rows = self->a[T_NOISE].shape[0];
    for (i = X_OX; i <= X_OF; ++i) {
        if (self->x[i].shape[0] < rows) {
            rows = self->x[i].shape[0];
        }
    }
    if (check_sense(&self->r, &self->a[T_LP], &self->a[T_SP], &self->a[T_NOISE], &self->dist,
                    &self->a[T_S], &self->a[T_Y], &self->a[T_OR], rows)
        || (plant ? check_apply(&self->r, self->x, rows)
                  : check_command(&self->r, self->x, rows))) {
        goto done;
    }
    memcpy(self->lp, self->r.lp, sizeof self->lp);
    memcpy(self->sp, self->r.sensor_p, sizeof self->sp);
    memcpy(self->dp, self->r.dac_p, sizeof self->dp);
    self->r.lp = self->lp;
    self->r.sensor_p = self->sp;
    self->r.dac_p = self->dp;
    if (plant) {
        const int64_t kind = (int64_t)self->lp[PZD_AFFINE_LOOP_PARAMS_PLANT_KIND];
        memcpy(self->pp, self->r.pp, sizeof(double)
               * (kind == PZD_AFFINE_KIND_TWO_LINK ? PZD_TWO_LINK_PARAMS_SIZE
                                                   : PZD_XY_STAGE_PARAMS_SIZE));
        self->r.pp = self->pp;
    }
    self->rows = rows;
    res = 0;
done:
    for (i = 0; i < 3; ++i) {
        Py_XDECREF(seqs[i]);
    }
    if (res) {
        pzd_release(self->a, T_N);
        pzd_release(self->x, X_N);
        release_dist(&self->dist);
        self->rows = 0; /* every call refuses its k */
    }
    return res;
}

static int ticks_k(TicksObject *self, PyObject *arg, int64_t *k)
{
    long long v = PyLong_AsLongLong(arg);
    if (v == -1 && PyErr_Occurred()) {
        return -1;
    }
    if (v < 0 || v >= self->rows) {
        return bad("k = %lld is outside the run's %zd ticks", v, self->rows);
    }
    *k = (int64_t)v;
    return 0;
}

static PyObject *ticks_sense(TicksObject *self, PyObject *arg)
{
    int64_t k;
    if (ticks_k(self, arg, &k)) {
        return NULL;
    }
    return PyBool_FromLong(pzd_affine_tick_sense(&self->r, k));
}

static PyObject *ticks_command(TicksObject *self, PyObject *arg)
{
    int64_t k;
    if (ticks_k(self, arg, &k)) {
        return NULL;
    }
    return PyBool_FromLong(pzd_affine_tick_command(&self->r, k));
}

static PyObject *ticks_apply(TicksObject *self, PyObject *arg)
{
    int64_t k;
    if (!self->plant) {
        PyErr_SetString(PyExc_ValueError, "apply needs a built-in plant (Ticks(..., plant="
                                          "True)); a Python plant calls command");
        return NULL;
    }
    if (ticks_k(self, arg, &k)) {
        return NULL;
    }
    return PyBool_FromLong(pzd_affine_tick_apply(&self->r, k));
}

static PyMethodDef ticks_methods[] = {
    {"sense", (PyCFunction)ticks_sense, METH_O,
     "sense(k)\n--\n\ntick_sense at tick k: False if the state is not finite."},
    {"apply", (PyCFunction)ticks_apply, METH_O,
     "apply(k)\n--\n\ntick_apply at tick k (a built-in plant): False if u is not "
     "finite."},
    {"command", (PyCFunction)ticks_command, METH_O,
     "command(k)\n--\n\ntick_command at tick k (DAC, delay, records): False if u is not "
     "finite."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject TicksType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "piezodob._c._affine.Ticks",
    .tp_basicsize = sizeof(TicksObject),
    .tp_dealloc = (destructor)ticks_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Ticks(bench, schedule, run, plant=True)\n--\n\n"
              "The tick functions of one run (sense, apply, command), its arrays checked "
              "once and held.",
    .tp_methods = ticks_methods,
    .tp_init = (initproc)ticks_init,
    .tp_new = PyType_GenericNew,
};

/* ---------------------------------------------------------------------------------- */
static PyMethodDef methods[] = {
    {"loop", loop, METH_VARARGS,
     "loop(kind, n_ticks, bench, schedule, run, cp, cs)\n--\n\n"
     "n_ticks ticks of a built-in plant with the built-in controller kind "
     "(piezodob.sim.affine.affine_loop; the bundles AffineBench, AffineSchedule, "
     "AffineRun), the GIL released; returns the ticks completed."},
    {"tick_sense", tick_sense, METH_VARARGS,
     "tick_sense(k, lp, sensor_p, noise, dist, s, y, oracle)\n--\n\n"
     "t_k of a built-in plant's run (piezodob.sim.affine): False if the state is not "
     "finite; else "
     "sample y and set the oracle, True."},
    {"tick_apply", tick_apply, METH_VARARGS,
     "tick_apply(k, lp, pp, dac_p, dist, s, y, u, v_app, v_pending, o_x, o_xd, o_y, o_u, "
     "o_v, o_f, f, b, kbuf, st)\n--\n\n"
     "After the controller (piezodob.sim.affine's tick): False if u is not finite; "
     "else DAC and delay, records, the period's RK4 steps, True."},
    {"tick_command", tick_command, METH_VARARGS,
     "tick_command(k, lp, dac_p, dist, s, y, u, v_app, v_pending, o_x, o_xd, o_y, o_u, o_v, "
     "o_f)\n--\n\n"
     "The command half of tick_apply for a plant of any order (s: order * m values): False "
     "if u is not finite; else DAC and delay, the records of row k (o_xd: X', or 0 for "
     "order 1), True."},
    {"two_link_fb", two_link_fb, METH_VARARGS,
     "two_link_fb(q, qd, p, f_out, b_out)\n--\n\nf and b of the two-link arm, in place."},
    {"xy_stage_fb", xy_stage_fb, METH_VARARGS,
     "xy_stage_fb(X, Xd, p, f_out, b_out)\n--\n\nf and b of the XY stage, in place."},
    {"two_link_mass_matrix", two_link_mass_matrix, METH_VARARGS,
     "two_link_mass_matrix(q, p, out)\n--\n\nThe two-link arm's M(q) into out (2, 2)."},
    {"two_link_energy", two_link_energy, METH_VARARGS,
     "two_link_energy(q, qd, p)\n--\n\nThe two-link arm's total mechanical energy [J]."},
    {"quantize", quantize, METH_VARARGS,
     "quantize(x, p)\n--\n\npiezodob.sim.components.quantize (pzd_sample.h)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "piezodob._c._affine",
    "The control-affine family of the simulator (pzd_affine.h).", -1, methods, NULL, NULL,
    NULL, NULL,
};

PyMODINIT_FUNC PyInit__affine(void)
{
    return pzd_module_with_type(&module, &TicksType, "Ticks");
}
