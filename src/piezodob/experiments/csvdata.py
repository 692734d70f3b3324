"""Measured identification data from CSV: validated in one place, one-line errors.

A record is a table with a voltage column ``v``, a displacement column ``x`` and
optionally a time column ``t``, as real instruments and spreadsheets write it:

* the delimiter is sniffed from the first line: ``,``, ``;``, a tab, or runs of
  whitespace (``.dat`` files);
* header names are matched case-insensitively, with a unit in brackets stripped and
  read (``V [V]``, ``x [um]``, ``t (s)``), and the usual aliases (``voltage``, ``u`` for
  ``v``; ``displacement``, ``position`` for ``x``; ``time`` for ``t``);
* a file without a header is read by position: ``v, x`` (two columns) or ``t, v, x``
  (three);
* ``columns={"v": "Vpiezo", "x": 3}`` names the columns (a header name or a 1-based
  index) when the names are anything else.

The displacement is returned in metres: its unit comes from ``x_unit``, else from the
header's brackets, else it is taken as metres.  The time is returned in seconds.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from piezodob._io import read_text_file
from piezodob.errors import DataFileError

__all__ = ["LENGTH_UNITS", "DataFileError", "VXRecord", "read_record", "read_vx_csv"]

#: displacement units and their size [m]
LENGTH_UNITS = {"m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "μm": 1e-6, "micron": 1e-6,
                "nm": 1e-9}
#: time units and their size [s]
_TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6}
_ALIASES = {"v": ("v", "voltage", "u", "input", "vin"),
            "x": ("x", "displacement", "position", "y", "output", "pos", "disp"),
            "t": ("t", "time")}
_DELIMITERS = {"\t": "tab", ";": "';'", ",": "','"}
_UNIT = re.compile(r"^(.*?)\s*[\[(]\s*([^\])]*?)\s*[\])]\s*$")


@dataclass(frozen=True, eq=False)
class VXRecord:
    """A measured record.

    Attributes
    ----------
    v : numpy.ndarray
        Voltage [V].
    x : numpy.ndarray
        Displacement [m].
    t : numpy.ndarray or None
        Time [s], when the file has it.
    x_unit : str
        The unit ``x`` was given in (converted to metres).
    delimiter : str
        The delimiter found: ``"','"``, ``"';'"``, ``"tab"`` or ``"whitespace"``.
    columns : dict
        ``v``, ``x`` (and ``t``) -> the header name or position they were read from.
    """

    v: np.ndarray
    x: np.ndarray
    t: np.ndarray | None
    x_unit: str
    delimiter: str
    columns: dict[str, str]


def _split(p: Path, line_no: int, line: str, delim: str | None) -> list[str]:
    if delim is None:
        return line.split()
    try:
        return [c.strip() for c in next(csv.reader([line], delimiter=delim))]
    except csv.Error as exc:  # e.g. a field longer than csv.field_size_limit()
        raise DataFileError(f"{p}: line {line_no}: {exc}") from None


def _sniff(line: str) -> str | None:
    for d in _DELIMITERS:
        if d in line:
            return d
    return None  # whitespace


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _name_and_unit(cell: str) -> tuple[str, str]:
    m = _UNIT.match(cell.strip())
    if m:
        return m.group(1).strip().lower(), m.group(2).strip()
    return cell.strip().lower(), ""


def _unit_size(p: Path, what: str, unit: str, table: Mapping[str, float]) -> float:
    key = unit.replace(" ", "")
    for k, size in table.items():
        if key.lower() == k.lower():
            return size
    raise DataFileError(f"{p}: unknown {what} unit {unit!r}; known: {', '.join(table)}")


def read_record(path: str | Path, *, columns: Mapping[str, str | int] | None = None,
                x_unit: str | None = None) -> VXRecord:
    """Read a measured ``v``/``x`` (``t``) record (module docstring for the formats).

    Parameters
    ----------
    path : str or path-like
        The file.
    columns : mapping, optional
        ``{"v": COL, "x": COL, "t": COL}`` (``t`` optional): a header name
        (case-insensitive, units ignored) or a 1-based column index.
    x_unit : {"m", "mm", "um", "nm"}, optional
        The unit of the displacement, over what the header says.

    Returns
    -------
    VXRecord

    Raises
    ------
    DataFileError
        Unreadable or empty file; missing columns (all of them named, with the delimiter
        found and the header); a non-numeric or non-finite cell (line and column); rows
        of the wrong length; fewer than 3 rows; an unknown unit.
    """
    p = Path(path)
    text = read_text_file(p, DataFileError)  # a leading BOM (spreadsheets) is dropped
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines())
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise DataFileError(f"{p}: empty file (expected columns v and x, optionally t)")
    delim = _sniff(lines[0][1])
    dname = _DELIMITERS.get(delim, "whitespace") if delim else "whitespace"
    first_no, first_line = lines[0]
    first = _split(p, first_no, first_line, delim)
    has_header = not all(_is_number(c) for c in first)
    names_units = [_name_and_unit(c) for c in first] if has_header else []
    names = [n for n, _ in names_units]
    idx: dict[str, int] = {}
    if columns:
        for key, col in columns.items():
            if key not in _ALIASES:
                raise DataFileError(f"{p}: --columns: unknown key {key!r}; allowed: v, x, t")
            if isinstance(col, int) or (isinstance(col, str) and col.strip().isdigit()):
                j = int(col) - 1
                if not 0 <= j < len(first):
                    raise DataFileError(f"{p}: --columns {key}={col}: the file has "
                                        f"{len(first)} columns")
            else:
                want = _name_and_unit(str(col))[0]
                if want not in names:
                    raise DataFileError(f"{p}: --columns {key}={col}: no such column in "
                                        f"header {first!r} (delimiter {dname})")
                j = names.index(want)
            idx[key] = j
    elif has_header:
        for key, aliases in _ALIASES.items():
            for alias in aliases:  # the first alias present (``x`` before ``y``)
                hits = [j for j, n in enumerate(names) if n == alias]
                if len(hits) > 1:
                    raise DataFileError(f"{p}: line {first_no}: column '{key}' appears "
                                        f"{len(hits)} times in header {first!r}")
                if hits:
                    idx[key] = hits[0]
                    break
    elif len(first) in (2, 3):
        idx = {"v": 0, "x": 1} if len(first) == 2 else {"t": 0, "v": 1, "x": 2}
    missing = [k for k in ("v", "x") if k not in idx]
    if missing:
        seen = f"header {first!r}" if has_header else f"{len(first)} unnamed columns"
        raise DataFileError(
            f"{p}: line {first_no}: missing column{'s' if len(missing) > 1 else ''} "
            f"{', '.join(repr(m) for m in missing)} ({seen}, delimiter {dname}); name them "
            "v and x (optionally t), or pass --columns v=COL,x=COL")
    # units: --x-unit, else the header's brackets, else metres
    xu = x_unit if x_unit is not None else (names_units[idx["x"]][1] if has_header else "")
    xu = xu or "m"
    x_scale = _unit_size(p, "displacement", xu, LENGTH_UNITS)
    t_scale = 1.0
    if "t" in idx and has_header and names_units[idx["t"]][1]:
        t_scale = _unit_size(p, "time", names_units[idx["t"]][1], _TIME_UNITS)
    cols: dict[str, list[float]] = {c: [] for c in idx}
    shown = {c: (first[j] if has_header else f"#{j + 1}") for c, j in idx.items()}
    for line_no, line in (lines[1:] if has_header else lines):
        row = _split(p, line_no, line, delim)
        if len(row) != len(first):
            raise DataFileError(f"{p}: line {line_no}: {len(row)} cells, "
                                f"{'the header has' if has_header else 'the first row has'}"
                                f" {len(first)}")
        for c, j in idx.items():
            cell = row[j]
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
    t = np.array(cols["t"]) * t_scale if "t" in cols else None
    return VXRecord(np.array(cols["v"]), np.array(cols["x"]) * x_scale, t, xu, dname, shown)


def read_vx_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(v, x, t)`` of :func:`read_record` (``t`` is ``None`` when absent).

    Parameters
    ----------
    path : str or path-like
        The file.
    """
    rec = read_record(path)
    return rec.v, rec.x, rec.t
