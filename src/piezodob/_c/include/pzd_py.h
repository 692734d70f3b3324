/* pzd_py.h: array arguments of the extension modules, through the buffer protocol.
 *
 * Every array a kernel takes is checked once per call, before the GIL is released:
 * its element type (float64 'd' or int64 'q'), C-contiguity, writability when the
 * kernel writes it, and its number of dimensions; the shape is then read from
 * a.shape[].  A bad argument raises TypeError/ValueError naming the argument.  The
 * buffers stay held (numpy refuses to resize or free an exported array) until
 * pzd_release, after the kernel ran with the GIL released. */
#ifndef PZD_PY_H
#define PZD_PY_H

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

#define PZD_MAX_DIM 3

typedef struct {
    Py_buffer view;
    int held;
    void *data;
    Py_ssize_t size;                 /* number of elements */
    Py_ssize_t shape[PZD_MAX_DIM];   /* 1 for dimensions beyond ndim */
} pzd_arr;

/* fmt 'd' (float64) or 'q' (int64); ndim the exact number of dimensions (0: any, up
 * to PZD_MAX_DIM); writable 1 if the kernel writes it.  Returns 0, or -1 with an
 * exception set. */
static inline int pzd_get(PyObject *obj, const char *name, char fmt, int ndim, int writable,
                   pzd_arr *a)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    const char *f;
    int i;
    memset(a, 0, sizeof(*a));
    if (PyObject_GetBuffer(obj, &a->view, flags) != 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError,
                     "%s must be a C-contiguous%s numpy array of %s, got %.80s", name,
                     writable ? ", writable" : "", fmt == 'd' ? "float64" : "int64",
                     Py_TYPE(obj)->tp_name);
        return -1;
    }
    a->held = 1;
    f = a->view.format ? a->view.format : "B";
    /* the byte-order prefixes that mean this machine's order */
#if PY_LITTLE_ENDIAN
    if (f[0] == '<' || f[0] == '=' || f[0] == '@') {
#else
    if (f[0] == '>' || f[0] == '!' || f[0] == '=' || f[0] == '@') {
#endif
        ++f;
    }
    if (!(a->view.itemsize == 8 && f[0] != '\0' && f[1] == '\0'
          && (f[0] == fmt || (fmt == 'q' && (f[0] == 'l' || f[0] == 'q'))))) {
        PyErr_Format(PyExc_TypeError, "%s must be an array of %s, got format '%s'", name,
                     fmt == 'd' ? "float64" : "int64", a->view.format ? a->view.format : "B");
        PyBuffer_Release(&a->view);
        a->held = 0;
        return -1;
    }
    if ((uintptr_t)a->view.buf % 8u != 0) {  /* a load of it would be undefined */
        PyErr_Format(PyExc_TypeError, "%s must be an aligned array (its data starts at a "
                     "multiple of 8 bytes; numpy.require(a, requirements='A') copies it)",
                     name);
        PyBuffer_Release(&a->view);
        a->held = 0;
        return -1;
    }
    if ((ndim > 0 && a->view.ndim != ndim) || a->view.ndim > PZD_MAX_DIM) {
        PyErr_Format(PyExc_ValueError, "%s must have %d dimension(s), got %d", name,
                     ndim > 0 ? ndim : PZD_MAX_DIM, a->view.ndim);
        PyBuffer_Release(&a->view);
        a->held = 0;
        return -1;
    }
    for (i = 0; i < PZD_MAX_DIM; ++i) {
        a->shape[i] = i < a->view.ndim ? a->view.shape[i] : 1;
    }
    a->data = a->view.buf;
    a->size = a->view.len / 8;
    return 0;
}

/* the array's element count must be n (a scalar block of a declared layout) */
static inline int pzd_need_size(const pzd_arr *a, const char *name, Py_ssize_t n)
{
    if (a->size < n) {
        PyErr_Format(PyExc_ValueError, "%s must have at least %zd elements, got %zd", name,
                     n, a->size);
        return -1;
    }
    return 0;
}

static inline void pzd_release(pzd_arr *arrs, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (arrs[i].held) {
            PyBuffer_Release(&arrs[i].view);
            arrs[i].held = 0;
        }
    }
}

/* numpy's attribute `name` (a new reference), or NULL with an exception set: what a
 * module keeps to build its results (numpy.empty) */
static inline PyObject *pzd_numpy_attr(const char *name)
{
    PyObject *np = PyImport_ImportModule("numpy"), *attr;
    if (np == NULL) {
        return NULL;
    }
    attr = PyObject_GetAttrString(np, name);
    Py_DECREF(np);
    return attr;
}

/* the module of `def` with its one type `type` added as `name`, or NULL with an
 * exception set */
static inline PyObject *pzd_module_with_type(PyModuleDef *def, PyTypeObject *type,
                                             const char *name)
{
    PyObject *mod;
    if (PyType_Ready(type) < 0) {
        return NULL;
    }
    mod = PyModule_Create(def);
    if (mod == NULL) {
        return NULL;
    }
    Py_INCREF(type);
    if (PyModule_AddObject(mod, name, (PyObject *)type) < 0) {
        Py_DECREF(type);
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}

#define PZD_D(a) ((double *)(a).data)
#define PZD_Q(a) ((int64_t *)(a).data)

#endif
