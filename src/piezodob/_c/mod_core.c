/* mod_core.c: piezodob._c._core, what the engine was built with. */
#include "pzd_py.h"
#include "pzd_common.h"
#include "pzd_layouts.h"
#include <math.h>

static PyObject *build_info(PyObject *self, PyObject *unused)
{
    return Py_BuildValue("{s:s,s:i}",
#if defined(__clang__)
                         "compiler", "clang " __clang_version__,
#elif defined(__GNUC__)
                         "compiler", "gcc " __VERSION__,
#else
                         "compiler", "unknown",
#endif
                         "real_bytes", (int)sizeof(PZD_REAL));
}

/* spin(n, x): n steps of a scalar recurrence with the GIL released, for calibrating
 * what two threads gain on a machine (benchmarks: pure compute, no memory traffic) */
static PyObject *spin(PyObject *self, PyObject *args)
{
    long long n, i;
    double x, acc = 0.0;
    if (!PyArg_ParseTuple(args, "Ld", &n, &x)) {
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    for (i = 0; i < n; ++i) {
        acc = acc * 0.9999999 + sin(acc + x);
    }
    Py_END_ALLOW_THREADS
    return PyFloat_FromDouble(acc);
}

#ifndef PZD_SOURCE_HASH
#define PZD_SOURCE_HASH "unknown"
#endif

/* source_hash(): the hash of the C sources this build was compiled from (setup.py) */
static PyObject *source_hash(PyObject *self, PyObject *unused)
{
    return PyUnicode_FromString(PZD_SOURCE_HASH);
}

static PyMethodDef methods[] = {
    {"source_hash", source_hash, METH_NOARGS,
     "source_hash()\n--\n\nThe hash of the C sources the engine was built from "
     "(piezodob._c._sources.source_hash)."},
    {"spin", spin, METH_VARARGS,
     "spin(n, x, /)\n--\n\nn steps of acc = 0.9999999 acc + sin(acc + x) with the GIL "
     "released (a pure-compute load for thread calibration); returns acc."},
    {"build_info", build_info, METH_NOARGS,
     "build_info()\n--\n\nThe compiler the engine was built with, as a dict."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "piezodob._c._core", "What the C engine was built with.", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__core(void) { return PyModule_Create(&module); }
