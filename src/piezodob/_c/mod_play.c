/* mod_play.c: piezodob._c._play, the play operator and the play chain (pzd_play.h)
 * for Python: identification's regressors, the models' apply/step, Kuhnen's state map.
 *
 * Every argument is checked before the kernel runs (dtype float64, C-contiguous, 1-d,
 * writable where written, matching lengths, the counts and offsets of a packed chain
 * inside their vectors); loops over samples run with the GIL released. */
#include "pzd_py.h"
#include "pzd_common.h"
#include "pzd_play.h"

#include <limits.h>

static PyObject *np_empty; /* numpy.empty, for operator_outputs' result */

static int nargs_is(Py_ssize_t nargs, Py_ssize_t n, const char *fn)
{
    if (nargs != n) {
        PyErr_Format(PyExc_TypeError, "%s() takes %zd positional arguments, got %zd", fn, n,
                     nargs);
        return -1;
    }
    return 0;
}

static int get_real(PyObject *obj, const char *name, double *out)
{
    double v = PyFloat_AsDouble(obj);
    if (v == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s must be a real number, got %.80s", name,
                     Py_TYPE(obj)->tp_name);
        return -1;
    }
    *out = v;
    return 0;
}

static int get_offset(PyObject *obj, const char *name, Py_ssize_t *out)
{
    Py_ssize_t v;
    if (PyFloat_Check(obj)) {
        PyErr_Format(PyExc_TypeError, "%s must be an integer, got float", name);
        return -1;
    }
    v = PyNumber_AsSsize_t(obj, PyExc_OverflowError);
    if (v == -1 && PyErr_Occurred()) {
        if (PyErr_ExceptionMatches(PyExc_TypeError)) {
            PyErr_Clear();
            PyErr_Format(PyExc_TypeError, "%s must be an integer, got %.80s", name,
                         Py_TYPE(obj)->tp_name);
        }
        return -1;
    }
    if (v < 0) {
        PyErr_Format(PyExc_ValueError, "%s must be >= 0, got %zd", name, v);
        return -1;
    }
    *out = v;
    return 0;
}

static int same_length(const pzd_arr *a, const char *an, const pzd_arr *b, const char *bn)
{
    if (a->size != b->size) {
        PyErr_Format(PyExc_ValueError, "%s and %s must have the same length, got %zd and %zd",
                     an, bn, a->size, b->size);
        return -1;
    }
    return 0;
}

static int fits_int(const pzd_arr *a, const char *name)
{
    if (a->size > INT_MAX / 4) {
        PyErr_Format(PyExc_ValueError, "%s is too long (%zd elements)", name, a->size);
        return -1;
    }
    return 0;
}

/* A packed chain at q[qo ..] (pzd_play.h): its head inside q, the counts finite,
 * >= 0 and small enough for int, the whole chain inside q; play states z[zo ..
 * zo + n_play) inside z. */
static int check_packed(const pzd_arr *q, Py_ssize_t qo, const pzd_arr *z, Py_ssize_t zo)
{
    static const char *const names[3] = {"n_pre", "n_play", "n_post"};
    const double *h;
    double n[3];
    Py_ssize_t len = 5;
    int i;
    if (qo > q->size || q->size - qo < 5) {
        PyErr_Format(PyExc_ValueError,
                     "q: a packed chain at offset %zd needs its 5 head values inside q "
                     "(%zd elements)", qo, q->size);
        return -1;
    }
    h = (const double *)q->data + qo;
    for (i = 0; i < 3; ++i) {
        n[i] = h[2 + i];
        if (!(n[i] >= 0.0 && n[i] < (double)(INT_MAX / 8))) {
            PyObject *val = PyFloat_FromDouble(n[i]);
            if (val != NULL) {
                PyErr_Format(PyExc_ValueError, "q: the packed chain's %s (q[%zd]) must be "
                             "a count >= 0, got %R", names[i], qo + 2 + i, val);
                Py_DECREF(val);
            }
            return -1;
        }
        len += 2 * (Py_ssize_t)(int)n[i];
    }
    if (q->size - qo < len) {
        PyErr_Format(PyExc_ValueError,
                     "q: the packed chain at offset %zd has %zd values, past the end of q "
                     "(%zd elements)", qo, len, q->size);
        return -1;
    }
    if (zo > z->size || z->size - zo < (Py_ssize_t)(int)n[1]) {
        PyErr_Format(PyExc_ValueError,
                     "z: the chain's %d play states at offset %zd do not fit in z (%zd "
                     "elements)", (int)n[1], zo, z->size);
        return -1;
    }
    return 0;
}

/* ------------------------------------------------------------------------------ */

static PyObject *py_play_kernel(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    pzd_arr a[2];
    double r, z0, z;
    (void)self;
    memset(a, 0, sizeof(a));
    if (nargs_is(nargs, 4, "play_kernel") || pzd_get(args[0], "v", 'd', 1, 0, &a[0])
        || get_real(args[1], "r", &r) || get_real(args[2], "z0", &z0)
        || pzd_get(args[3], "out", 'd', 1, 1, &a[1]) || same_length(&a[0], "v", &a[1], "out")) {
        pzd_release(a, 2);
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    z = pzd_play(PZD_D(a[0]), (int64_t)a[0].size, r, z0, PZD_D(a[1]));
    Py_END_ALLOW_THREADS
    pzd_release(a, 2);
    return PyFloat_FromDouble(z);
}

static PyObject *py_deadzone_eval(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    pzd_arr a[2];
    double x, y;
    (void)self;
    memset(a, 0, sizeof(a));
    if (nargs_is(nargs, 3, "deadzone_eval") || get_real(args[0], "x", &x)
        || pzd_get(args[1], "d", 'd', 1, 0, &a[0]) || pzd_get(args[2], "g", 'd', 1, 0, &a[1])
        || same_length(&a[0], "d", &a[1], "g") || fits_int(&a[0], "d")) {
        pzd_release(a, 2);
        return NULL;
    }
    y = pzd_deadzone_dg(x, PZD_D(a[0]), PZD_D(a[1]), (int)a[0].size);
    pzd_release(a, 2);
    return PyFloat_FromDouble(y);
}

/* the chain's arguments (z, c_in, pre_d, pre_g, r, w, post_d, post_g, c_out) at args,
 * into a[0 .. 7) and c */
static int get_chain(PyObject *const *args, pzd_arr *a, pzd_chain *c)
{
    static const char *const names[7] = {"z", "pre_d", "pre_g", "r", "w", "post_d",
                                         "post_g"};
    double c_in, c_out;
    if (pzd_get(args[0], names[0], 'd', 1, 1, &a[0]) || get_real(args[1], "c_in", &c_in)
        || pzd_get(args[2], names[1], 'd', 1, 0, &a[1])
        || pzd_get(args[3], names[2], 'd', 1, 0, &a[2])
        || pzd_get(args[4], names[3], 'd', 1, 0, &a[3])
        || pzd_get(args[5], names[4], 'd', 1, 0, &a[4])
        || pzd_get(args[6], names[5], 'd', 1, 0, &a[5])
        || pzd_get(args[7], names[6], 'd', 1, 0, &a[6]) || get_real(args[8], "c_out", &c_out)
        || same_length(&a[1], "pre_d", &a[2], "pre_g") || same_length(&a[3], "r", &a[4], "w")
        || same_length(&a[5], "post_d", &a[6], "post_g") || same_length(&a[0], "z", &a[3], "r")
        || fits_int(&a[1], "pre_d") || fits_int(&a[3], "r") || fits_int(&a[5], "post_d")) {
        return -1;
    }
    c->c_in = c_in;
    c->c_out = c_out;
    c->n_pre = (int)a[1].size;
    c->n_play = (int)a[3].size;
    c->n_post = (int)a[5].size;
    c->pre_d = PZD_D(a[1]);
    c->pre_g = PZD_D(a[2]);
    c->r = PZD_D(a[3]);
    c->w = PZD_D(a[4]);
    c->post_d = PZD_D(a[5]);
    c->post_g = PZD_D(a[6]);
    return 0;
}

static PyObject *py_chain_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    pzd_arr a[7];
    pzd_chain c;
    double x, y;
    (void)self;
    memset(a, 0, sizeof(a));
    if (nargs_is(nargs, 10, "chain_step") || get_real(args[0], "x", &x)
        || get_chain(args + 1, a, &c)) {
        pzd_release(a, 7);
        return NULL;
    }
    y = pzd_chain_eval(&c, x, PZD_D(a[0]));
    pzd_release(a, 7);
    return PyFloat_FromDouble(y);
}

static PyObject *py_chain_apply(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    pzd_arr a[9];
    pzd_chain c;
    (void)self;
    memset(a, 0, sizeof(a));
    if (nargs_is(nargs, 11, "chain_apply") || pzd_get(args[0], "x", 'd', 1, 0, &a[7])
        || get_chain(args + 1, a, &c) || pzd_get(args[10], "out", 'd', 1, 1, &a[8])
        || same_length(&a[7], "x", &a[8], "out")) {
        pzd_release(a, 9);
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    pzd_chain_apply(&c, PZD_D(a[7]), (int64_t)a[7].size, PZD_D(a[0]), PZD_D(a[8]));
    Py_END_ALLOW_THREADS
    pzd_release(a, 9);
    Py_RETURN_NONE;
}

static PyObject *py_operator_outputs(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    pzd_arr a[3];
    PyObject *res = NULL;
    double *z = NULL;
    Py_ssize_t n, m;
    (void)self;
    memset(a, 0, sizeof(a));
    if (nargs_is(nargs, 3, "operator_outputs") || pzd_get(args[0], "v", 'd', 1, 0, &a[0])
        || pzd_get(args[1], "r", 'd', 1, 0, &a[1]) || pzd_get(args[2], "z0", 'd', 1, 0, &a[2])
        || same_length(&a[1], "r", &a[2], "z0")) {
        goto done;
    }
    n = a[0].size;
    m = a[1].size;
    if (m > 0 && n > PY_SSIZE_T_MAX / 8 / m) {
        PyErr_Format(PyExc_ValueError, "operator_outputs: %zd x %zd outputs overflow", n, m);
        goto done;
    }
    z = (double *)PyMem_Malloc((size_t)(m > 0 ? m : 1) * sizeof(double));
    if (z == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    memcpy(z, a[2].data, (size_t)m * sizeof(double)); /* z0 is not modified */
    res = PyObject_CallFunction(np_empty, "((nn))", n, m);
    if (res == NULL) {
        goto done;
    }
    {
        pzd_arr out;
        if (pzd_get(res, "out", 'd', 2, 1, &out) != 0) {
            Py_CLEAR(res);
            goto done;
        }
        Py_BEGIN_ALLOW_THREADS
        pzd_operator_outputs(PZD_D(a[0]), (int64_t)n, PZD_D(a[1]), (int64_t)m, z,
                             PZD_D(out));
        Py_END_ALLOW_THREADS
        pzd_release(&out, 1);
    }
done:
    PyMem_Free(z);
    pzd_release(a, 3);
    return res;
}

static PyObject *py_packed_step(PyObject *const *args, Py_ssize_t nargs, int at)
{
    /* at: (x, z, zo, q, qo); else (x, z, q) */
    pzd_arr a[2];
    double x, y;
    Py_ssize_t zo = 0, qo = 0;
    memset(a, 0, sizeof(a));
    if (nargs_is(nargs, at ? 5 : 3, at ? "packed_chain_step_at" : "packed_chain_step")
        || get_real(args[0], "x", &x) || pzd_get(args[1], "z", 'd', 1, 1, &a[0])
        || (at && get_offset(args[2], "zo", &zo))
        || pzd_get(args[at ? 3 : 2], "q", 'd', 1, 0, &a[1])
        || (at && get_offset(args[4], "qo", &qo)) || check_packed(&a[1], qo, &a[0], zo)) {
        pzd_release(a, 2);
        return NULL;
    }
    y = pzd_chain_step(x, PZD_D(a[0]) + zo, PZD_D(a[1]) + qo);
    pzd_release(a, 2);
    return PyFloat_FromDouble(y);
}

static PyObject *py_packed_chain_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    return py_packed_step(args, nargs, 0);
}

static PyObject *py_packed_chain_step_at(PyObject *self, PyObject *const *args,
                                         Py_ssize_t nargs)
{
    (void)self;
    return py_packed_step(args, nargs, 1);
}

static PyObject *py_packed_chain_apply(PyObject *self, PyObject *const *args,
                                       Py_ssize_t nargs)
{
    pzd_arr a[4];
    pzd_chain c;
    (void)self;
    memset(a, 0, sizeof(a));
    if (nargs_is(nargs, 4, "packed_chain_apply") || pzd_get(args[0], "x", 'd', 1, 0, &a[0])
        || pzd_get(args[1], "z", 'd', 1, 1, &a[1]) || pzd_get(args[2], "q", 'd', 1, 0, &a[2])
        || pzd_get(args[3], "out", 'd', 1, 1, &a[3]) || same_length(&a[0], "x", &a[3], "out")
        || check_packed(&a[2], 0, &a[1], 0)) {
        pzd_release(a, 4);
        return NULL;
    }
    c = pzd_chain_unpack(PZD_D(a[2]));
    Py_BEGIN_ALLOW_THREADS
    pzd_chain_apply(&c, PZD_D(a[0]), (int64_t)a[0].size, PZD_D(a[1]), PZD_D(a[3]));
    Py_END_ALLOW_THREADS
    pzd_release(a, 4);
    Py_RETURN_NONE;
}

static int check_block(const pzd_arr *a, const char *name, Py_ssize_t o, Py_ssize_t n)
{
    if (o > a->size || a->size - o < n) {
        PyErr_Format(PyExc_ValueError, "%s: %zd values at offset %zd do not fit in %s (%zd "
                     "elements)", name, n, o, name, a->size);
        return -1;
    }
    return 0;
}

static PyObject *py_state_map(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    pzd_arr a[3];
    double shift;
    Py_ssize_t n;
    (void)self;
    memset(a, 0, sizeof(a));
    if (nargs_is(nargs, 4, "state_map") || pzd_get(args[0], "w", 'd', 1, 0, &a[0])
        || pzd_get(args[1], "z", 'd', 1, 0, &a[1]) || get_real(args[2], "shift", &shift)
        || pzd_get(args[3], "out", 'd', 1, 1, &a[2]) || fits_int(&a[0], "w")
        || check_block(&a[1], "z", 0, a[0].size) || check_block(&a[2], "out", 0, a[0].size)) {
        pzd_release(a, 3);
        return NULL;
    }
    n = a[0].size;
    pzd_state_map(PZD_D(a[0]), (int)n, PZD_D(a[1]), shift, PZD_D(a[2]));
    pzd_release(a, 3);
    Py_RETURN_NONE;
}

static PyObject *py_state_map_at(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    /* (w, wo, n, z, zo, shift, out, oo) */
    pzd_arr a[3];
    double shift;
    Py_ssize_t wo, n, zo, oo;
    (void)self;
    memset(a, 0, sizeof(a));
    if (nargs_is(nargs, 8, "state_map_at") || pzd_get(args[0], "w", 'd', 1, 0, &a[0])
        || get_offset(args[1], "wo", &wo) || get_offset(args[2], "n", &n)
        || pzd_get(args[3], "z", 'd', 1, 0, &a[1]) || get_offset(args[4], "zo", &zo)
        || get_real(args[5], "shift", &shift) || pzd_get(args[6], "out", 'd', 1, 1, &a[2])
        || get_offset(args[7], "oo", &oo) || check_block(&a[0], "w", wo, n)
        || check_block(&a[1], "z", zo, n) || check_block(&a[2], "out", oo, n)) {
        pzd_release(a, 3);
        return NULL;
    }
    if (n > INT_MAX / 4) {
        PyErr_Format(PyExc_ValueError, "n is too large (%zd)", n);
        pzd_release(a, 3);
        return NULL;
    }
    pzd_state_map(PZD_D(a[0]) + wo, (int)n, PZD_D(a[1]) + zo, shift, PZD_D(a[2]) + oo);
    pzd_release(a, 3);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"play_kernel", (PyCFunction)(void (*)(void))py_play_kernel, METH_FASTCALL,
     "play_kernel(v, r, z0, out)\n--\n\nThe play operator F_r[v] from state z0 into out "
     "(len(v)); returns the final state."},
    {"deadzone_eval", (PyCFunction)(void (*)(void))py_deadzone_eval, METH_FASTCALL,
     "deadzone_eval(x, d, g)\n--\n\nThe dead-zone superposition sum_i g_i D_{d_i}(x) "
     "(identity when d is empty)."},
    {"chain_step", (PyCFunction)(void (*)(void))py_chain_step, METH_FASTCALL,
     "chain_step(x, z, c_in, pre_d, pre_g, r, w, post_d, post_g, c_out)\n--\n\n"
     "One sample of the play chain; z (len(r)) updated in place."},
    {"chain_apply", (PyCFunction)(void (*)(void))py_chain_apply, METH_FASTCALL,
     "chain_apply(x, z, c_in, pre_d, pre_g, r, w, post_d, post_g, c_out, out)\n--\n\n"
     "The play chain over x into out (len(x)); z ends as the final state."},
    {"operator_outputs", (PyCFunction)(void (*)(void))py_operator_outputs, METH_FASTCALL,
     "operator_outputs(v, r, z0)\n--\n\nA new (len(v), len(r)) array of unit-weight play "
     "outputs, out[k, i] = F_{r_i}[v](k) from states z0 (not modified)."},
    {"packed_chain_step", (PyCFunction)(void (*)(void))py_packed_chain_step, METH_FASTCALL,
     "packed_chain_step(x, z, q)\n--\n\nOne sample of the packed chain q (pack_chain); z "
     "in place."},
    {"packed_chain_step_at", (PyCFunction)(void (*)(void))py_packed_chain_step_at,
     METH_FASTCALL,
     "packed_chain_step_at(x, z, zo, q, qo)\n--\n\nOne sample of the packed chain at "
     "q[qo], play states z[zo:zo + n_play] in place."},
    {"packed_chain_apply", (PyCFunction)(void (*)(void))py_packed_chain_apply, METH_FASTCALL,
     "packed_chain_apply(x, z, q, out)\n--\n\nThe packed chain q over x into out; z ends "
     "as the final state."},
    {"state_map", (PyCFunction)(void (*)(void))py_state_map, METH_FASTCALL,
     "state_map(w, z, shift, out)\n--\n\nKuhnen's state map of the len(w) forward states "
     "z into out."},
    {"state_map_at", (PyCFunction)(void (*)(void))py_state_map_at, METH_FASTCALL,
     "state_map_at(w, wo, n, z, zo, shift, out, oo)\n--\n\nKuhnen's state map on offsets: "
     "w[wo:wo+n], z[zo:zo+n] into out[oo:oo+n]."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "piezodob._c._play",
    "The play operator and the play chain (pzd_play.h).", -1, methods, NULL, NULL, NULL,
    NULL,
};

PyMODINIT_FUNC PyInit__play(void)
{
    PyObject *m;
    np_empty = pzd_numpy_attr("empty");
    if (np_empty == NULL) {
        return NULL;
    }
    m = PyModule_Create(&module);
    if (m == NULL) {
        Py_CLEAR(np_empty);
    }
    return m;
}
