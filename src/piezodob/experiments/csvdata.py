"""Measured identification data from CSV: validated in one place, one-line errors."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from piezodob._io import read_text_file
from piezodob.errors import DataFileError

__all__ = ["DataFileError", "read_vx_csv"]


def _cells(p: Path, line_no: int, line: str) -> list[str]:
    try:
        return next(csv.reader([line]))
    except csv.Error as exc:  # e.g. a field longer than csv.field_size_limit()
        raise DataFileError(f"{p}: line {line_no}: {exc}") from None


def read_vx_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Read columns ``v`` and ``x`` (and optionally ``t``) from a CSV with a header.

    Returns ``(v, x, t)`` as float arrays (``t`` is ``None`` when absent).  Lines
    starting with ``#`` are comments.

    Raises
    ------
    DataFileError
        Unreadable or empty file, missing ``v``/``x`` column, a non-numeric or
        non-finite cell (names line and column), rows of the wrong length, fewer
        than 3 rows.
    """
    p = Path(path)
    text = read_text_file(p, DataFileError)  # a leading BOM (spreadsheets) is dropped
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines())
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise DataFileError(f"{p}: empty file (expected a header with columns v and x)")
    header_no, header_line = lines[0]
    header = [h.strip() for h in _cells(p, header_no, header_line)]
    for col in ("v", "x"):
        if col not in header:
            raise DataFileError(f"{p}: line {header_no}: missing column '{col}' in header "
                                f"{header!r} (need v and x, optionally t)")
    for c in ("v", "x", "t"):
        if header.count(c) > 1:
            raise DataFileError(f"{p}: line {header_no}: column '{c}' appears "
                                f"{header.count(c)} times in header {header!r}")
    idx = {c: header.index(c) for c in ("v", "x", "t") if c in header}
    cols: dict[str, list[float]] = {c: [] for c in idx}
    for line_no, line in lines[1:]:
        row = _cells(p, line_no, line)
        if len(row) != len(header):
            raise DataFileError(f"{p}: line {line_no}: {len(row)} cells, header has "
                                f"{len(header)}")
        for c, j in idx.items():
            cell = row[j].strip()
            try:
                val = float(cell)
            except ValueError:
                raise DataFileError(f"{p}: line {line_no}, column '{c}': not a number: "
                                    f"{cell!r}") from None
            if not math.isfinite(val):
                raise DataFileError(f"{p}: line {line_no}, column '{c}': {cell!r} is not "
                                    "finite")
            cols[c].append(val)
    if len(cols["v"]) < 3:
        raise DataFileError(f"{p}: {len(cols['v'])} data rows; at least 3 are needed")
    t = np.array(cols["t"]) if "t" in cols else None
    return np.array(cols["v"]), np.array(cols["x"]), t
