/* mod_csvtext.c: piezodob._c._csvtext, CSV text of float arrays, "%.10g" per number.
 *
 * format_rows(x) gives exactly the bytes np.savetxt(fh, x, fmt="%.10g", delimiter=",")
 * writes for a 2-D float64 array (no header), with the GIL released.  Each finite
 * non-zero number is scaled by an exact power of ten into [1e9, 1e10) (one correctly
 * rounded operation) and rounded to an integer, whose 10 digits are laid out as %g
 * does (trailing zeros dropped, exponent form below 1e-4 and from 1e10, at least two
 * exponent digits).  The rare numbers for which that rounding could differ from the
 * exactly rounded one (the scaled value within 1e-5 of a half-integer), or whose power
 * of ten is not exact (magnitudes below about 1e-13 or from 1e32), are formatted
 * afterwards, with the GIL held, by Python's own PyOS_double_to_string (what "%.10g"
 * of a float is; never the C library's printf, whose decimal point follows the
 * locale).  NaN is "nan" whatever its sign bit (as Python prints it), infinities
 * "inf"/"-inf". */
#include "pzd_py.h"
#include <math.h>
#include <stdlib.h>

/* the longest cell: "-1.234567891e-100" and its separator */
#define CELL_MAX 18

static const double P10[23] = {
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11,
    1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
};

/* a cell format_one leaves to Python */
#define LEFT ((size_t)-1)

/* one number at out; returns the bytes written, or LEFT */
static size_t format_one(double v, char *out)
{
    char dig[10];
    double a, m, r;
    int e, p, nd, d, ok;
    size_t w = 0;
    uint64_t mi;
    if (isnan(v)) {
        memcpy(out, "nan", 3);
        return 3;
    }
    if (v == 0.0 || isinf(v)) {
        if (signbit(v)) {
            out[w++] = '-';
        }
        if (v == 0.0) {
            out[w++] = '0';
        } else {
            memcpy(out + w, "inf", 3);
            w += 3;
        }
        return w;
    }
    a = fabs(v);
    e = (int)floor(log10(a));
    p = 9 - e;
    ok = -22 <= p && p <= 22;
    r = 0.0;
    if (ok) {
        m = p >= 0 ? a * P10[p] : a / P10[-p];
        r = rint(m);
        ok = fabs(m - r) < 0.49999;
        if (r == 1e10) {
            r = 1e9;
            e += 1;
        }
        ok = ok && 1e9 <= r && r < 1e10;
    }
    if (!ok) {
        return LEFT;
    }
    mi = (uint64_t)r;
    for (d = 9; d >= 0; --d) {
        dig[d] = (char)('0' + (int)(mi % 10u));
        mi /= 10u;
    }
    nd = 10;
    while (dig[nd - 1] == '0') {
        --nd;
    }
    if (v < 0.0) {
        out[w++] = '-';
    }
    if (0 <= e && e <= 9) {  /* ddd.ddd */
        int last = nd > e + 1 ? nd : e + 1;
        for (d = 0; d < last; ++d) {
            out[w++] = dig[d];
            if (d == e && last > e + 1) {
                out[w++] = '.';
            }
        }
    } else if (-4 <= e && e < 0) {  /* 0.000ddd */
        out[w++] = '0';
        out[w++] = '.';
        for (d = 0; d < -e - 1; ++d) {
            out[w++] = '0';
        }
        for (d = 0; d < nd; ++d) {
            out[w++] = dig[d];
        }
    } else {  /* d.ddde+XX */
        out[w++] = dig[0];
        if (nd > 1) {
            out[w++] = '.';
            for (d = 1; d < nd; ++d) {
                out[w++] = dig[d];
            }
        }
        out[w++] = 'e';
        out[w++] = e < 0 ? '-' : '+';
        e = e < 0 ? -e : e;
        if (e >= 100) {
            out[w++] = (char)('0' + e / 100);
        }
        out[w++] = (char)('0' + (e / 10) % 10);
        out[w++] = (char)('0' + e % 10);
    }
    return w;
}

static PyObject *format_rows(PyObject *self, PyObject *arg)
{
    pzd_arr x;
    Py_ssize_t n, k, i, j, n_left = 0, m, extra = 0;
    size_t w = 0, start, at, len;
    char *out, *dst, **texts = NULL;
    Py_ssize_t *left_cell = NULL;
    size_t *left_at = NULL;
    PyObject *res = NULL;
    const double *v;
    if (pzd_get(arg, "x", 'd', 2, 0, &x) != 0) {
        return NULL;
    }
    n = x.shape[0];
    k = x.shape[1];
    if (k == 0) {  /* a row of no cells is an empty line */
        pzd_release(&x, 1);
        res = PyBytes_FromStringAndSize(NULL, n);
        if (res != NULL) {
            memset(PyBytes_AS_STRING(res), '\n', (size_t)n);
        }
        return res;
    }
    if (n > 0 && (size_t)k > ((size_t)PY_SSIZE_T_MAX / CELL_MAX) / (size_t)n) {
        pzd_release(&x, 1);
        return PyErr_NoMemory();
    }
    out = malloc((size_t)(n * k) * CELL_MAX + 1);
    left_cell = malloc((size_t)(n * k) * sizeof(*left_cell) + 1);
    left_at = malloc((size_t)(n * k) * sizeof(*left_at) + 1);
    if (out == NULL || left_cell == NULL || left_at == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    v = PZD_D(x);
    Py_BEGIN_ALLOW_THREADS
    for (i = 0; i < n; ++i) {
        for (j = 0; j < k; ++j) {
            size_t c = format_one(v[i * k + j], out + w);
            if (c == LEFT) {  /* its text goes in at w */
                left_cell[n_left] = i * k + j;
                left_at[n_left] = w;
                ++n_left;
            } else {
                w += c;
            }
            out[w++] = j < k - 1 ? ',' : '\n';
        }
    }
    Py_END_ALLOW_THREADS
    texts = calloc((size_t)n_left + 1, sizeof(*texts));
    if (texts == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    for (m = 0; m < n_left; ++m) {
        texts[m] = PyOS_double_to_string(v[left_cell[m]], 'g', 10, 0, NULL);
        if (texts[m] == NULL) {
            goto done;
        }
        extra += (Py_ssize_t)strlen(texts[m]);
    }
    res = PyBytes_FromStringAndSize(NULL, (Py_ssize_t)w + extra);
    if (res == NULL) {
        goto done;
    }
    dst = PyBytes_AS_STRING(res);
    start = 0;
    for (m = 0; m < n_left; ++m) {
        at = left_at[m];
        memcpy(dst, out + start, at - start);
        dst += at - start;
        len = strlen(texts[m]);
        memcpy(dst, texts[m], len);
        dst += len;
        start = at;
    }
    memcpy(dst, out + start, w - start);
done:
    if (texts != NULL) {
        for (m = 0; m < n_left; ++m) {
            PyMem_Free(texts[m]);  /* NULL past a failure: a no-op */
        }
        free(texts);
    }
    free(left_at);
    free(left_cell);
    free(out);
    pzd_release(&x, 1);
    return res;
}

static PyMethodDef methods[] = {
    {"format_rows", format_rows, METH_O,
     "format_rows(x, /)\n--\n\nThe CSV rows of the 2-D float64 array x, \"%.10g\" per "
     "number, as bytes."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "piezodob._c._csvtext", "CSV text of float arrays.", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__csvtext(void) { return PyModule_Create(&module); }
