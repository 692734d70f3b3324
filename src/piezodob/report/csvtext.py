"""CSV text of float arrays, ``"%.10g"`` per number, written fast.

:func:`format_csv` gives exactly the bytes of ``np.savetxt(fh, data, fmt="%.10g",
delimiter=",", header=..., comments="")``, from a compiled loop (about 5 times
faster, and it releases the GIL).  Each number is scaled by an exact power of ten
into ``[1e9, 1e10)`` (one correctly rounded operation) and rounded to an integer,
whose 10 digits are laid out as C's ``%g`` does (trailing zeros dropped, exponent
form below 1e-4 and from 1e10, at least two exponent digits).  The rare numbers for
which that rounding could differ from the exactly rounded one (the scaled value
within 1e-5 of a half-integer), or whose power of ten is not exact (magnitudes
below about 1e-13 or from 1e32), are formatted by Python's ``"%.10g"`` instead.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numba
import numpy as np

from piezodob._io import atomic_write
from piezodob.errors import DataError

__all__ = ["format_csv", "write_csv"]

_P10 = 10.0 ** np.arange(23)  # exact binary64 values
_PAIRS = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode("ascii"),
                       dtype=np.uint8).copy()
_MAX_CELL = 18  # "-1.234567891e-100" and the separator


@numba.njit(cache=True, nogil=True)
def _format_rows(x, p10, pairs, out, fail_cell, fail_at):  # pragma: no cover - compiled
    """Write the rows of ``x`` into ``out``; return (bytes written, cells left to
    Python), the latter's flat indices and output offsets in ``fail_cell``/``fail_at``."""
    n, k = x.shape
    dig = np.empty(10, dtype=np.uint8)
    w = 0
    nfail = 0
    for i in range(n):
        for j in range(k):
            v = x[i, j]
            if v != v:  # nan (C prints no sign)
                out[w] = 110
                out[w + 1] = 97
                out[w + 2] = 110
                w += 3
            elif v == 0.0 or math.isinf(v):
                if math.copysign(1.0, v) < 0.0:
                    out[w] = 45
                    w += 1
                if v == 0.0:
                    out[w] = 48
                    w += 1
                else:
                    out[w] = 105
                    out[w + 1] = 110
                    out[w + 2] = 102
                    w += 3
            else:
                a = abs(v)
                e = math.floor(math.log10(a))
                p = 9 - e
                ok = -22 <= p <= 22
                r = 0.0
                if ok:
                    m = a * p10[p] if p >= 0 else a / p10[-p]
                    r = np.rint(m)
                    ok = abs(m - r) < 0.49999
                    if r == 1e10:
                        r = 1e9
                        e += 1
                    ok = ok and 1e9 <= r < 1e10
                if not ok:
                    fail_cell[nfail] = i * k + j
                    fail_at[nfail] = w
                    nfail += 1
                else:
                    mi = np.uint64(r)
                    for d in range(4, -1, -1):
                        q = mi // np.uint64(100)
                        two = 2 * (mi - q * np.uint64(100))
                        dig[2 * d] = pairs[two]
                        dig[2 * d + 1] = pairs[two + 1]
                        mi = q
                    nd = 10
                    while dig[nd - 1] == 48:
                        nd -= 1
                    if v < 0.0:
                        out[w] = 45
                        w += 1
                    if 0 <= e <= 9:  # ddd.ddd
                        last = max(nd, e + 1)
                        for d in range(last):
                            out[w] = dig[d]
                            w += 1
                            if d == e and last > e + 1:
                                out[w] = 46
                                w += 1
                    elif -4 <= e < 0:  # 0.000ddd
                        out[w] = 48
                        out[w + 1] = 46
                        w += 2
                        for _ in range(-e - 1):
                            out[w] = 48
                            w += 1
                        for d in range(nd):
                            out[w] = dig[d]
                            w += 1
                    else:  # d.ddde+XX
                        out[w] = dig[0]
                        w += 1
                        if nd > 1:
                            out[w] = 46
                            w += 1
                            for d in range(1, nd):
                                out[w] = dig[d]
                                w += 1
                        out[w] = 101
                        out[w + 1] = 45 if e < 0 else 43
                        w += 2
                        e = abs(e)
                        if e >= 100:
                            out[w] = 48 + e // 100
                            w += 1
                        out[w] = 48 + (e // 10) % 10
                        out[w + 1] = 48 + e % 10
                        w += 2
            out[w] = 44 if j < k - 1 else 10
            w += 1
    return w, nfail


def _chunks(data: np.ndarray) -> list[bytes | memoryview]:
    """The CSV rows of ``data`` as pieces of bytes (concatenate them in order)."""
    n, k = data.shape
    if n == 0 or k == 0:
        return [b"\n" * n] if k == 0 else []
    out = np.empty(n * k * _MAX_CELL, dtype=np.uint8)
    fail_cell = np.empty(n * k, dtype=np.int64)
    fail_at = np.empty(n * k, dtype=np.int64)
    w, nfail = _format_rows(data, _P10, _PAIRS, out, fail_cell, fail_at)
    flat = data.ravel()
    view = memoryview(out)  # type: ignore[arg-type]  # a uint8 buffer
    pieces: list[bytes | memoryview] = []
    start = 0
    for cell, at in zip(fail_cell[:nfail].tolist(), fail_at[:nfail].tolist(), strict=True):
        pieces += [view[start:at], f"{float(flat[cell]):.10g}".encode("ascii")]
        start = at
    pieces.append(view[start:w])
    return pieces


def format_csv(data: np.ndarray, header: Sequence[str] | None = None) -> bytes:
    """CSV text of a 2-D float array, numbers as ``"%.10g"``, rows ending in ``\\n``.

    Parameters
    ----------
    data : numpy.ndarray
        ``(n_rows, n_columns)`` values (converted to float64).
    header : sequence of str, optional
        Column names, written comma-separated as the first line.

    Returns
    -------
    bytes
        The same bytes as ``np.savetxt(fh, data, fmt="%.10g", delimiter=",",
        header=",".join(header), comments="")`` writes.

    Raises
    ------
    DataError
        ``data`` is not 2-D.
    """
    head, pieces = _csv_pieces("format_csv", data, header)
    return b"".join([head, *pieces])


def _csv_pieces(who: str, data: np.ndarray, header: Sequence[str] | None
                ) -> tuple[bytes, list[bytes | memoryview]]:
    """The header line and the body pieces of the CSV text of ``data``."""
    arr = np.ascontiguousarray(data, dtype=np.float64)
    if arr.ndim != 2:
        raise DataError(f"{who}: expected a 2-D array, got shape {arr.shape}")
    head = (",".join(header) + "\n").encode("utf-8") if header is not None else b""
    return head, _chunks(arr)


def write_csv(path: str | os.PathLike[str], data: np.ndarray,
              header: Sequence[str] | None = None) -> None:
    """Write :func:`format_csv` of ``data`` to ``path`` atomically.

    Parameters
    ----------
    path : path-like
        Destination (its directory must exist); replaced only once complete.
    data : numpy.ndarray
        ``(n_rows, n_columns)`` values.
    header : sequence of str, optional
        Column names for the first line.

    Raises
    ------
    DataError
        ``data`` is not 2-D.
    """
    head, pieces = _csv_pieces("write_csv", data, header)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            fh.write(head)
            for piece in pieces:
                fh.write(piece)

    atomic_write(path, write)
