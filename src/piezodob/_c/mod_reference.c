/* mod_reference.c: piezodob._c._reference, the reference trajectories of
 * pzd_reference.h for Python (piezodob.sim.reference).
 *
 * Every argument is checked before the kernel runs (float64, C-contiguous, 1-d, the
 * output (n, 3, 1) and writable, matching lengths); the loop runs with the GIL
 * released. */
#include "pzd_py.h"
#include "pzd_common.h"
#include "pzd_reference.h"

static PyObject *py_multisine(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    pzd_arr a[5];
    double offset;
    (void)self;
    memset(a, 0, sizeof(a));
    if (nargs != 6) {
        PyErr_Format(PyExc_TypeError, "multisine() takes 6 positional arguments, got %zd",
                     nargs);
        return NULL;
    }
    offset = PyFloat_AsDouble(args[1]);
    if (offset == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "offset must be a real number, got %.80s",
                     Py_TYPE(args[1])->tp_name);
        return NULL;
    }
    if (pzd_get(args[0], "t", 'd', 1, 0, &a[0]) || pzd_get(args[2], "amplitudes", 'd', 1, 0, &a[1])
        || pzd_get(args[3], "omegas", 'd', 1, 0, &a[2])
        || pzd_get(args[4], "phases", 'd', 1, 0, &a[3])
        || pzd_get(args[5], "out", 'd', 3, 1, &a[4])) {
        pzd_release(a, 5);
        return NULL;
    }
    if (a[2].size != a[1].size || a[3].size != a[1].size) {
        PyErr_Format(PyExc_ValueError, "amplitudes, omegas and phases must have the same "
                     "length, got %zd, %zd, %zd", a[1].size, a[2].size, a[3].size);
        pzd_release(a, 5);
        return NULL;
    }
    if (a[4].shape[0] != a[0].size || a[4].shape[1] != 3 || a[4].shape[2] != 1) {
        PyErr_Format(PyExc_ValueError, "out must have shape (len(t), 3, 1) = (%zd, 3, 1), "
                     "got (%zd, %zd, %zd)", a[0].size, a[4].shape[0], a[4].shape[1],
                     a[4].shape[2]);
        pzd_release(a, 5);
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    pzd_multisine(PZD_D(a[0]), (int64_t)a[0].size, offset, PZD_D(a[1]), PZD_D(a[2]),
                  PZD_D(a[3]), (int64_t)a[1].size, PZD_D(a[4]));
    Py_END_ALLOW_THREADS
    pzd_release(a, 5);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"multisine", (PyCFunction)(void (*)(void))py_multisine, METH_FASTCALL,
     "multisine(t, offset, amplitudes, omegas, phases, out, /)\n--\n\n"
     "offset + sum_i a_i sin(w_i t + phi_i) and its two derivatives at the times t, "
     "into out (len(t), 3, 1) (pzd_reference.h)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "piezodob._c._reference",
    "Reference trajectories at the tick times (pzd_reference.h).", -1, methods, NULL, NULL,
    NULL, NULL,
};

PyMODINIT_FUNC PyInit__reference(void) { return PyModule_Create(&module); }
