/* mod_truth.c: piezodob._c._truth, the Bouc–Wen truth and the creep model from Python.
 *
 * Thin bindings over pzd_boucwen.h and pzd_creep.h (the kernels behind
 * hysteresis/boucwen.py and hysteresis/creep.py).  Every argument is checked before a
 * kernel runs (dtype, shape, contiguity, writability, the layout sizes and the mode counts stored in the blocks),
 * so bad input raises TypeError/ValueError, never reads out of bounds; the loops run
 * with the GIL released.  Output arrays are new float64 numpy arrays (numpy.empty). */
#include "pzd_py.h"
#include "pzd_common.h"
#include "pzd_layouts.h"
#include "pzd_boucwen.h"
#include "pzd_creep.h"

static PyObject *np_empty = NULL; /* numpy.empty */

/* ---- helpers ---------------------------------------------------------------------- */

static int get_doubles(PyObject *const *args, Py_ssize_t nargs, Py_ssize_t want,
                       const char *fname, const char *const *names, double *out)
{
    Py_ssize_t i;
    if (nargs != want) {
        PyErr_Format(PyExc_TypeError, "%s() takes %zd arguments (%zd given)", fname, want,
                     nargs);
        return -1;
    }
    for (i = 0; i < want; ++i) {
        if (names[i] == NULL) {
            continue; /* an array argument, taken by the caller */
        }
        if (PyFloat_CheckExact(args[i])) {
            out[i] = PyFloat_AS_DOUBLE(args[i]);
            continue;
        }
        out[i] = PyFloat_AsDouble(args[i]);
        if (out[i] == -1.0 && PyErr_Occurred()) {
            PyErr_Clear();
            PyErr_Format(PyExc_TypeError, "%s() argument %s must be a real number, got %.80s",
                         fname, names[i], Py_TYPE(args[i])->tp_name);
            return -1;
        }
    }
    return 0;
}

/* a new float64 array of shape (n0,) or (n0, n1) (n1 < 0: 1-D), taken as a writable
 * buffer into *a */
static PyObject *new_array(Py_ssize_t n0, Py_ssize_t n1, const char *name, pzd_arr *a)
{
    PyObject *arr = n1 < 0 ? PyObject_CallFunction(np_empty, "n", n0)
                           : PyObject_CallFunction(np_empty, "((nn))", n0, n1);
    if (arr == NULL) {
        return NULL;
    }
    if (pzd_get(arr, name, 'd', n1 < 0 ? 1 : 2, 1, a) != 0) {
        Py_DECREF(arr);
        return NULL;
    }
    return arr;
}

static int bw_block(PyObject *obj, const char *name, pzd_arr *a)
{
    if (pzd_get(obj, name, 'd', 1, 0, a) != 0) {
        return -1;
    }
    if (a->size != PZD_BOUC_WEN_PARAMS_SIZE) {
        PyErr_Format(PyExc_ValueError,
                     "%s must be a Bouc-Wen parameter block of %d elements "
                     "(BoucWenParams.as_array()), got %zd",
                     name, PZD_BOUC_WEN_PARAMS_SIZE, a->size);
        return -1;
    }
    return 0;
}

/* a mode count stored as a float: a whole number in [0, limit] */
static int mode_count(double v, const char *what, Py_ssize_t limit, int64_t *n)
{
    if (!(v >= 0.0 && v <= (double)limit && floor(v) == v)) {
        PyObject *got = PyFloat_FromDouble(v);
        if (got != NULL) {
            PyErr_Format(PyExc_ValueError,
                         "%s must be a whole number of modes in [0, %zd] for this block, "
                         "got %R", what, limit, got);
            Py_DECREF(got);
        }
        return -1;
    }
    *n = (int64_t)v;
    return 0;
}

/* CreepParams.as_array(): [n, t_ref, tau(n), c(n), w(n)], exactly 2 + 3n elements */
static int creep_block(PyObject *obj, const char *name, pzd_arr *a, int64_t *n)
{
    double nv;
    if (pzd_get(obj, name, 'd', 1, 0, a) != 0) {
        return -1;
    }
    if (a->size < PZD_CREEP_HEADER) {
        PyErr_Format(PyExc_ValueError,
                     "%s must be a creep parameter block (CreepParams.as_array()) of at "
                     "least %d elements, got %zd", name, PZD_CREEP_HEADER, a->size);
        return -1;
    }
    nv = PZD_D(*a)[PZD_CREEP_N];
    if (mode_count(nv, "the mode count p[CREEP_N]", (a->size - PZD_CREEP_HEADER) / 3, n)
        != 0) {
        return -1;
    }
    if (a->size != PZD_CREEP_HEADER + 3 * *n) {
        PyErr_Format(PyExc_ValueError,
                     "%s must have 2 + 3n = %zd elements for its n = %zd modes, got %zd", name,
                     (Py_ssize_t)(PZD_CREEP_HEADER + 3 * *n), (Py_ssize_t)*n, a->size);
        return -1;
    }
    return 0;
}

/* ---- scalar kernels --------------------------------------------------------------- */

static PyObject *py_f_poly(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *const names[] = {"xi", "a", "s"};
    double d[3];
    if (get_doubles(args, nargs, 3, "f_poly", names, d) != 0) {
        return NULL;
    }
    return PyFloat_FromDouble(pzd_bw_f_poly(d[0], d[1], d[2]));
}

static PyObject *py_f_slope(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *const names[] = {"xi", "a", "s"};
    double d[3];
    if (get_doubles(args, nargs, 3, "f_slope", names, d) != 0) {
        return NULL;
    }
    return PyFloat_FromDouble(pzd_bw_f_slope(d[0], d[1], d[2]));
}

static PyObject *py_f_ext(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *const names[] = {"xi", "a", "s", "lo", "hi"};
    double d[5];
    if (get_doubles(args, nargs, 5, "f_ext", names, d) != 0) {
        return NULL;
    }
    return PyFloat_FromDouble(pzd_bw_f_ext(d[0], d[1], d[2], d[3], d[4]));
}

static PyObject *py_relax(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *const names[] = {"h", "sA", "lam", "u"};
    double d[4];
    if (get_doubles(args, nargs, 4, "relax", names, d) != 0) {
        return NULL;
    }
    return PyFloat_FromDouble(pzd_bw_relax(d[0], d[1], d[2], d[3]));
}

static PyObject *py_bw_advance(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *const names[] = {"h", "v_prev", "v_new", NULL};
    double d[4], r;
    pzd_arr p;
    memset(&p, 0, sizeof(p));
    if (get_doubles(args, nargs, 4, "bw_advance", names, d) != 0
        || bw_block(args[3], "p", &p) != 0) {
        pzd_release(&p, 1);
        return NULL;
    }
    r = pzd_bw_advance(d[0], d[1], d[2], PZD_D(p));
    pzd_release(&p, 1);
    return PyFloat_FromDouble(r);
}

static PyObject *py_bw_position(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *const names[] = {"v", "h", NULL};
    double d[3], r;
    pzd_arr p;
    memset(&p, 0, sizeof(p));
    if (get_doubles(args, nargs, 3, "bw_position", names, d) != 0
        || bw_block(args[2], "p", &p) != 0) {
        pzd_release(&p, 1);
        return NULL;
    }
    r = pzd_bw_position(d[0], d[1], PZD_D(p));
    pzd_release(&p, 1);
    return PyFloat_FromDouble(r);
}

/* ---- Bouc–Wen loops --------------------------------------------------------------- */

static PyObject *py_bw_apply(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *const names[] = {NULL, "h0", NULL};
    double d[3];
    pzd_arr a[4]; /* v, p, x, h */
    PyObject *x = NULL, *hs = NULL, *res;
    memset(a, 0, sizeof(a));
    if (get_doubles(args, nargs, 3, "bw_apply", names, d) != 0) {
        return NULL;
    }
    if (pzd_get(args[0], "v", 'd', 1, 0, &a[0]) != 0 || bw_block(args[2], "p", &a[1]) != 0) {
        goto fail;
    }
    if ((x = new_array(a[0].size, -1, "x", &a[2])) == NULL
        || (hs = new_array(a[0].size, -1, "h", &a[3])) == NULL) {
        goto fail;
    }
    Py_BEGIN_ALLOW_THREADS
    pzd_bw_apply(PZD_D(a[0]), (int64_t)a[0].size, d[1], PZD_D(a[1]), PZD_D(a[2]), PZD_D(a[3]));
    Py_END_ALLOW_THREADS
    pzd_release(a, 4);
    res = PyTuple_Pack(2, x, hs);
    Py_DECREF(x);
    Py_DECREF(hs);
    return res;
fail:
    pzd_release(a, 4);
    Py_XDECREF(x);
    Py_XDECREF(hs);
    return NULL;
}

static PyObject *py_bw_position_many(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    pzd_arr a[4]; /* v, h, p, out */
    PyObject *out = NULL;
    memset(a, 0, sizeof(a));
    if (nargs != 3) {
        PyErr_Format(PyExc_TypeError, "bw_position_many() takes 3 arguments (%zd given)",
                     nargs);
        return NULL;
    }
    if (pzd_get(args[0], "v", 'd', 1, 0, &a[0]) != 0
        || pzd_get(args[1], "h", 'd', 1, 0, &a[1]) != 0 || bw_block(args[2], "p", &a[2]) != 0) {
        goto fail;
    }
    if (a[1].size != a[0].size) {
        PyErr_Format(PyExc_ValueError, "v and h must have the same length, got %zd and %zd",
                     a[0].size, a[1].size);
        goto fail;
    }
    if ((out = new_array(a[0].size, -1, "out", &a[3])) == NULL) {
        goto fail;
    }
    Py_BEGIN_ALLOW_THREADS
    pzd_bw_position_many(PZD_D(a[0]), PZD_D(a[1]), (int64_t)a[0].size, PZD_D(a[2]),
                         PZD_D(a[3]));
    Py_END_ALLOW_THREADS
    pzd_release(a, 4);
    return out;
fail:
    pzd_release(a, 4);
    Py_XDECREF(out);
    return NULL;
}

/* ---- creep (CreepParams.as_array()) ----------------------------------------------- */

static int creep_lags(PyObject *obj, int writable, int64_t n, pzd_arr *a)
{
    if (pzd_get(obj, "z", 'd', 1, writable, a) != 0) {
        return -1;
    }
    if (a->size != n) {
        PyErr_Format(PyExc_ValueError, "z must have one lag state per mode (%zd), got %zd",
                     (Py_ssize_t)n, a->size);
        return -1;
    }
    return 0;
}

static PyObject *py_creep_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *const names[] = {NULL, "u", "dt", NULL};
    double d[4];
    pzd_arr a[2]; /* p, z */
    int64_t n;
    memset(a, 0, sizeof(a));
    if (get_doubles(args, nargs, 4, "creep_step", names, d) != 0) {
        return NULL;
    }
    if (creep_block(args[3], "p", &a[0], &n) != 0 || creep_lags(args[0], 1, n, &a[1]) != 0) {
        pzd_release(a, 2);
        return NULL;
    }
    pzd_creep_step(PZD_D(a[1]), d[1], d[2], PZD_D(a[0]));
    pzd_release(a, 2);
    Py_RETURN_NONE;
}

static PyObject *py_creep_output(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *const names[] = {NULL, "u", NULL};
    double d[3], r;
    pzd_arr a[2]; /* p, z */
    int64_t n;
    memset(a, 0, sizeof(a));
    if (get_doubles(args, nargs, 3, "creep_output", names, d) != 0) {
        return NULL;
    }
    if (creep_block(args[2], "p", &a[0], &n) != 0 || creep_lags(args[0], 0, n, &a[1]) != 0) {
        pzd_release(a, 2);
        return NULL;
    }
    r = pzd_creep_output(PZD_D(a[1]), d[1], PZD_D(a[0]));
    pzd_release(a, 2);
    return PyFloat_FromDouble(r);
}

static PyObject *py_creep_apply(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *const names[] = {NULL, "dt", NULL, NULL};
    double d[4];
    pzd_arr a[4]; /* u, p, z, x */
    int64_t n;
    PyObject *x = NULL;
    memset(a, 0, sizeof(a));
    if (get_doubles(args, nargs, 4, "creep_apply", names, d) != 0) {
        return NULL;
    }
    if (pzd_get(args[0], "u", 'd', 1, 0, &a[0]) != 0 || creep_block(args[3], "p", &a[1], &n) != 0
        || creep_lags(args[2], 1, n, &a[2]) != 0) {
        goto fail;
    }
    if ((x = new_array(a[0].size, -1, "x", &a[3])) == NULL) {
        goto fail;
    }
    Py_BEGIN_ALLOW_THREADS
    pzd_creep_apply(PZD_D(a[0]), (int64_t)a[0].size, d[1], PZD_D(a[2]), PZD_D(a[1]),
                    PZD_D(a[3]));
    Py_END_ALLOW_THREADS
    pzd_release(a, 4);
    return x;
fail:
    pzd_release(a, 4);
    Py_XDECREF(x);
    return NULL;
}

/* ---- module ----------------------------------------------------------------------- */

#define FAST(name, fn, doc) {name, (PyCFunction)(void (*)(void))fn, METH_FASTCALL, doc}

static PyMethodDef methods[] = {
    FAST("f_poly", py_f_poly, "f_poly(xi, a, s)\n--\n\nf(xi) = xi + a xi^2 - (s/3) xi^3."),
    FAST("f_slope", py_f_slope, "f_slope(xi, a, s)\n--\n\nf'(xi) = 1 + 2 a xi - s xi^2."),
    FAST("f_ext", py_f_ext,
         "f_ext(xi, a, s, lo, hi)\n--\n\nf on [lo, hi], continued by its tangents outside."),
    FAST("relax", py_relax,
         "relax(h, sA, lam, u)\n--\n\nExact solution of dh/du = sA - lam h after u >= 0."),
    FAST("bw_advance", py_bw_advance,
         "bw_advance(h, v_prev, v_new, p)\n--\n\nBouc-Wen state after a monotone input "
         "v_prev -> v_new (p: BoucWenParams.as_array())."),
    FAST("bw_position", py_bw_position,
         "bw_position(v, h, p)\n--\n\nStatic position g(d_p v - h) [m]."),
    FAST("bw_apply", py_bw_apply,
         "bw_apply(v, h0, p)\n--\n\nPositions and states (x, h) along the samples v "
         "(float64, 1-D, C-contiguous) from state h0 at v[0]."),
    FAST("bw_position_many", py_bw_position_many,
         "bw_position_many(v, h, p)\n--\n\nout[i] = bw_position(v[i], h[i], p)."),
    FAST("creep_step", py_creep_step,
         "creep_step(z, u, dt, p)\n--\n\nAdvance the lags z in place over dt with u held "
         "(p: CreepParams.as_array())."),
    FAST("creep_output", py_creep_output,
         "creep_output(z, u, p)\n--\n\nx = u + sum_k c_k (z_k - w_k u)."),
    FAST("creep_apply", py_creep_apply,
         "creep_apply(u, dt, z, p)\n--\n\nPositions along the held input u; z is "
         "overwritten with the final lags."),
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "piezodob._c._truth",
    "The Bouc-Wen truth hysteresis and the creep model (pzd_boucwen.h, pzd_creep.h).", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__truth(void)
{
    if (np_empty == NULL) {
        np_empty = pzd_numpy_attr("empty");
        if (np_empty == NULL) {
            return NULL;
        }
    }
    return PyModule_Create(&module);
}
