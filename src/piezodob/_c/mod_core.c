/* mod_core.c: piezodob._c._core, what the engine was built with. */
#include "pzd_py.h"
#include "pzd_common.h"
#include "pzd_layouts.h"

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

static PyMethodDef methods[] = {
    {"build_info", build_info, METH_NOARGS,
     "build_info()\n--\n\nThe compiler the engine was built with, as a dict."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "piezodob._c._core", "What the C engine was built with.", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__core(void) { return PyModule_Create(&module); }
