"""CSV text of float arrays, ``"%.10g"`` per number, written fast.

:func:`format_csv` gives exactly the bytes of ``np.savetxt(fh, data, fmt="%.10g",
delimiter=",", header=..., comments="")``, from the C engine's
:mod:`piezodob._c._csvtext` (several times faster, and it releases the GIL; the
algorithm, and why it rounds exactly as ``"%.10g"``, is in its source,
``src/piezodob/_c/mod_csvtext.c``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from piezodob._c._csvtext import format_rows
from piezodob._io import atomic_write
from piezodob.errors import DataError

__all__ = ["format_csv", "write_csv"]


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
                ) -> tuple[bytes, list[bytes]]:
    """The header line and the body of the CSV text of ``data``."""
    arr = np.ascontiguousarray(data, dtype=np.float64)
    if arr.ndim != 2:
        raise DataError(f"{who}: expected a 2-D array, got shape {arr.shape}")
    head = (",".join(header) + "\n").encode("utf-8") if header is not None else b""
    return head, [format_rows(arr)]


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
