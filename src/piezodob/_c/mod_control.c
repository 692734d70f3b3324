/* mod_control.c: piezodob._c._control, the built-in controllers' step and the
 * compensator for Python (pzd_control.h, pzd_compensator.h).  Every argument is checked
 * (types, shapes, and pzd_ctrl_check / pzd_compensator_check on the offsets stored in
 * the parameters) before the kernel runs: bad input raises, never reads out of bounds. */
#include "pzd_py.h"
#include "pzd_common.h"
#include "pzd_layouts.h"
#include "pzd_control.h"
#include <limits.h>

static int get_i64(PyObject *obj, const char *name, int64_t lo, int64_t *out)
{
    long long v;
    if (PyBool_Check(obj) || !PyIndex_Check(obj)) {
        PyErr_Format(PyExc_TypeError, "%s must be an int, got %.80s", name,
                     Py_TYPE(obj)->tp_name);
        return -1;
    }
    v = PyLong_AsLongLong(obj);
    if (v == -1 && PyErr_Occurred()) {
        if (PyErr_ExceptionMatches(PyExc_OverflowError)) {
            PyErr_Clear();
            PyErr_Format(PyExc_ValueError, "%s is out of the int64 range", name);
        }
        return -1;
    }
    if (v < lo) {
        PyErr_Format(PyExc_ValueError, "%s must be >= %lld, got %lld", name, (long long)lo, v);
        return -1;
    }
    *out = (int64_t)v;
    return 0;
}

static int get_f64(PyObject *obj, const char *name, double *out)
{
    double v = PyFloat_AsDouble(obj);
    if (v == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s must be a float, got %.80s", name,
                     Py_TYPE(obj)->tp_name);
        return -1;
    }
    *out = v;
    return 0;
}

static int nargs_ok(const char *fn, Py_ssize_t nargs, Py_ssize_t n)
{
    if (nargs != n) {
        PyErr_Format(PyExc_TypeError, "%s() takes %zd arguments, got %zd", fn, n, nargs);
        return -1;
    }
    return 0;
}

PyDoc_STRVAR(step_doc,
"step(kind, p, s, k, y, ref, oracle, u_out, sig)\n--\n\n"
"One tick of the built-in controller ``kind`` (pzd_ctrl_step): ``p`` its\n"
"parameters, ``s`` its state (updated), ``k`` the tick, ``y`` the sample ``[value,\n"
"valid, applied]`` (a bare ``[value]`` is valid), ``ref`` (rows: reference and its two\n"
"derivatives; columns: coordinates), ``oracle`` ``[x, x', f_ext]``, ``u_out`` receives\n"
"the command, ``sig`` the signals.  All float64, C-contiguous.");

static PyObject *step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    pzd_arr a[7];
    int64_t kind, k, n_p, n_s, n_sig;
    const char *why = "";
    double y3[PZD_PIEZO_SAMPLE_SIZE], r3[3], o3[PZD_PIEZO_ORACLE_SIZE];
    Py_ssize_t rows, cols, i;
    (void)self;
    memset(a, 0, sizeof a);
    if (nargs_ok("step", nargs, 9) || get_i64(args[0], "kind", INT64_MIN, &kind)
        || get_i64(args[3], "k", 0, &k)) {
        return NULL;
    }
    if (pzd_get(args[1], "p", 'd', 1, 0, &a[0]) || pzd_get(args[2], "s", 'd', 1, 1, &a[1])
        || pzd_get(args[4], "y", 'd', 1, 0, &a[2]) || pzd_get(args[5], "ref", 'd', 2, 0, &a[3])
        || pzd_get(args[6], "oracle", 'd', 1, 0, &a[4])
        || pzd_get(args[7], "u_out", 'd', 1, 1, &a[5])
        || pzd_get(args[8], "sig", 'd', 1, 1, &a[6])) {
        goto fail;
    }
    n_p = a[0].size;
    n_s = a[1].size;
    n_sig = a[6].size;
    rows = a[3].shape[0];
    cols = a[3].shape[1];
    if (a[2].size < 1 || a[5].size < 1) {
        PyErr_SetString(PyExc_ValueError, a[2].size < 1 ? "y must have at least 1 element"
                                                        : "u_out must have at least 1 element");
        goto fail;
    }
    if (cols < 1 || rows < (kind == PZD_KIND_LINEAR_FEEDBACK ? 1 : 3)) {
        PyErr_Format(PyExc_ValueError, "ref must have at least %d rows and 1 column, got "
                     "shape (%zd, %zd)", kind == PZD_KIND_LINEAR_FEEDBACK ? 1 : 3, rows, cols);
        goto fail;
    }
    if (!pzd_ctrl_check(kind, PZD_D(a[0]), n_p, n_s, n_sig, &why)) {
        PyErr_Format(PyExc_ValueError, "controller kind %lld: %s", (long long)kind, why);
        goto fail;
    }
    if (kind == PZD_KIND_LINEAR_FEEDBACK) { /* every coordinate within all the sizes */
        int64_t n = n_s;
        if (a[2].size < n) n = a[2].size;
        if (cols < n) n = cols;
        if (a[5].size < n) n = a[5].size;
        if (n_sig < n) {
            PyErr_Format(PyExc_ValueError, "sig must have at least %lld elements, got %lld",
                         (long long)n, (long long)n_sig);
            goto fail;
        }
        pzd_law_linear_feedback(PZD_D(a[0]), PZD_D(a[1]), n, PZD_D(a[2]), PZD_D(a[3]),
                                PZD_D(a[5]), PZD_D(a[6]));
    } else {
        const double *y = PZD_D(a[2]), *r = PZD_D(a[3]), *o = PZD_D(a[4]);
        for (i = 0; i < PZD_PIEZO_SAMPLE_SIZE; ++i) {
            y3[i] = i < a[2].size ? y[i] : (i == PZD_PIEZO_SAMPLE_VALID ? 1.0 : NAN);
        }
        for (i = 0; i < 3; ++i) {
            r3[i] = r[i * cols];
        }
        for (i = 0; i < PZD_PIEZO_ORACLE_SIZE; ++i) {
            o3[i] = i < a[4].size ? o[i] : NAN;
        }
        pzd_ctrl_step(kind, PZD_D(a[0]), n_p, PZD_D(a[1]), n_s, k, y3, r3, o3, PZD_D(a[5]),
                      PZD_D(a[6]), n_sig);
    }
    pzd_release(a, 7);
    Py_RETURN_NONE;
fail:
    pzd_release(a, 7);
    return NULL;
}

PyDoc_STRVAR(check_doc,
"check(kind, p, n_s, n_sig)\n--\n\n"
"None if the controller ``kind`` with parameters ``p``, a state of ``n_s`` and ``n_sig``\n"
"signals stays within its vectors (pzd_ctrl_check), else the reason (a str).");

static PyObject *check(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    pzd_arr a;
    int64_t kind, n_s, n_sig;
    const char *why = "";
    int ok;
    (void)self;
    if (nargs_ok("check", nargs, 4) || get_i64(args[0], "kind", INT64_MIN, &kind)
        || get_i64(args[2], "n_s", 0, &n_s) || get_i64(args[3], "n_sig", 0, &n_sig)
        || pzd_get(args[1], "p", 'd', 1, 0, &a)) {
        return NULL;
    }
    ok = pzd_ctrl_check(kind, PZD_D(a), a.size, n_s, n_sig, &why);
    pzd_release(&a, 1);
    if (ok) {
        Py_RETURN_NONE;
    }
    return PyUnicode_FromString(why);
}

/* the arguments of the compensator functions: (x, p, h, s, s0) */
static int comp_args(const char *fn, PyObject *const *args, Py_ssize_t nargs, double *x,
                     pzd_arr *a, int64_t *h, int64_t *s0)
{
    const char *why = "";
    memset(a, 0, 2 * sizeof *a);
    if (nargs_ok(fn, nargs, 5) || get_f64(args[0], "x", x) || get_i64(args[2], "h", 0, h)
        || get_i64(args[4], "s0", 0, s0)) {
        return -1;
    }
    if (*h > INT_MAX || *s0 > INT_MAX) {  /* the kernels take int offsets */
        PyErr_Format(PyExc_ValueError, "%s(): the offsets h and s0 must be at most %d, got "
                     "%lld and %lld", fn, INT_MAX, (long long)*h, (long long)*s0);
        return -1;
    }
    if (pzd_get(args[1], "p", 'd', 1, 0, &a[0]) || pzd_get(args[3], "s", 'd', 1, 1, &a[1])) {
        pzd_release(a, 2);
        return -1;
    }
    if (!pzd_compensator_check(PZD_D(a[0]), a[0].size, *h, a[1].size, *s0, &why)) {
        PyErr_Format(PyExc_ValueError, "%s(): %s", fn, why);
        pzd_release(a, 2);
        return -1;
    }
    return 0;
}

PyDoc_STRVAR(inverse_voltage_doc,
"inverse_voltage(x_cmd, p, h, s, s0)\n--\n\n"
"H^-1(x_cmd) of the compensator block p[h:] from the forward memory s[s0:] (not\n"
"clamped, memory unchanged): compensator.inverse_voltage.");

static PyObject *inverse_voltage(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    pzd_arr a[2];
    double x, v;
    int64_t h, s0;
    (void)self;
    if (comp_args("inverse_voltage", args, nargs, &x, a, &h, &s0)) {
        return NULL;
    }
    v = pzd_inverse_voltage(x, PZD_D(a[0]), (int)h, PZD_D(a[1]), (int)s0);
    pzd_release(a, 2);
    return PyFloat_FromDouble(v);
}

PyDoc_STRVAR(apply_voltage_doc,
"apply_voltage(v, p, h, s, s0)\n--\n\n"
"Advance the forward memory s[s0:] with the applied voltage v; return H(v):\n"
"compensator.apply_voltage.");

static PyObject *apply_voltage(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    pzd_arr a[2];
    double x, v;
    int64_t h, s0;
    (void)self;
    if (comp_args("apply_voltage", args, nargs, &x, a, &h, &s0)) {
        return NULL;
    }
    v = pzd_apply_voltage(x, PZD_D(a[0]), (int)h, PZD_D(a[1]), (int)s0);
    pzd_release(a, 2);
    return PyFloat_FromDouble(v);
}

PyDoc_STRVAR(compensate_doc,
"compensate(x_cmd, p, h, s, s0)\n--\n\n"
"The inverse clamped to the amplifier range, the memory advanced: (v, x_app, sat),\n"
"compensator.compensate.");

static PyObject *compensate(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    pzd_arr a[2];
    double x, v, x_app;
    int64_t h, s0;
    int sat;
    (void)self;
    if (comp_args("compensate", args, nargs, &x, a, &h, &s0)) {
        return NULL;
    }
    v = pzd_compensate(x, PZD_D(a[0]), (int)h, PZD_D(a[1]), (int)s0, &x_app, &sat);
    pzd_release(a, 2);
    return Py_BuildValue("(ddi)", v, x_app, sat);
}

PyDoc_STRVAR(step_loop_doc,
"step_loop(kind, p, s, n, ref, y_amp, u_out, sig)\n--\n\n"
"``n`` ticks of the controller ``kind`` alone on a synthetic measurement ``y_k = ref[0] +\n"
"y_amp sin(1e-3 k)`` (valid, nothing applied yet), the reference ``ref`` (3 values) held,\n"
"with the GIL released; returns the sum of the commands.  What a controller's own step\n"
"costs, for the benchmarks (benchmarks/bench_sim.py).");

static PyObject *step_loop(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    pzd_arr a[5];
    int64_t kind, n, k;
    double amp, acc = 0.0, y[PZD_PIEZO_SAMPLE_SIZE], r3[3], o3[PZD_PIEZO_ORACLE_SIZE];
    const char *why = "";
    int i;
    (void)self;
    memset(a, 0, sizeof a);
    if (nargs_ok("step_loop", nargs, 8) || get_i64(args[0], "kind", INT64_MIN, &kind)
        || get_i64(args[3], "n", 0, &n) || get_f64(args[5], "y_amp", &amp)) {
        return NULL;
    }
    if (pzd_get(args[1], "p", 'd', 1, 0, &a[0]) || pzd_get(args[2], "s", 'd', 1, 1, &a[1])
        || pzd_get(args[4], "ref", 'd', 0, 0, &a[2])
        || pzd_get(args[6], "u_out", 'd', 1, 1, &a[3])
        || pzd_get(args[7], "sig", 'd', 1, 1, &a[4])) {
        goto fail;
    }
    if (a[2].size < 3 || a[3].size < 1) {
        PyErr_SetString(PyExc_ValueError, "ref must have 3 values and u_out at least 1");
        goto fail;
    }
    if (kind == PZD_KIND_LINEAR_FEEDBACK
        || !pzd_ctrl_check(kind, PZD_D(a[0]), a[0].size, a[1].size, a[4].size, &why)) {
        PyErr_Format(PyExc_ValueError, "controller kind %lld: %s", (long long)kind,
                     kind == PZD_KIND_LINEAR_FEEDBACK ? "not a piezo controller" : why);
        goto fail;
    }
    for (i = 0; i < 3; ++i) {
        r3[i] = PZD_D(a[2])[i];
    }
    for (i = 0; i < PZD_PIEZO_ORACLE_SIZE; ++i) {
        o3[i] = NAN;
    }
    y[PZD_PIEZO_SAMPLE_VALID] = 1.0;
    y[PZD_PIEZO_SAMPLE_APPLIED] = NAN;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < n; ++k) {
        y[PZD_PIEZO_SAMPLE_VALUE] = r3[0] + amp * sin(1e-3 * (double)k);
        pzd_ctrl_step(kind, PZD_D(a[0]), a[0].size, PZD_D(a[1]), a[1].size, k, y, r3, o3,
                      PZD_D(a[3]), PZD_D(a[4]), a[4].size);
        acc += PZD_D(a[3])[0];
    }
    Py_END_ALLOW_THREADS
    pzd_release(a, 5);
    return PyFloat_FromDouble(acc);
fail:
    pzd_release(a, 5);
    return NULL;
}

static PyMethodDef methods[] = {
    {"step", (PyCFunction)(void (*)(void))step, METH_FASTCALL, step_doc},
    {"check", (PyCFunction)(void (*)(void))check, METH_FASTCALL, check_doc},
    {"step_loop", (PyCFunction)(void (*)(void))step_loop, METH_FASTCALL, step_loop_doc},
    {"inverse_voltage", (PyCFunction)(void (*)(void))inverse_voltage, METH_FASTCALL,
     inverse_voltage_doc},
    {"apply_voltage", (PyCFunction)(void (*)(void))apply_voltage, METH_FASTCALL,
     apply_voltage_doc},
    {"compensate", (PyCFunction)(void (*)(void))compensate, METH_FASTCALL, compensate_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "piezodob._c._control",
    "The built-in controllers' step and the hysteresis compensator, in C.", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__control(void) { return PyModule_Create(&module); }
