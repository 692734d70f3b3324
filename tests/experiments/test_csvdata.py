"""Real records' CSV dialects (issue 13, item 7): delimiters, case, units in brackets,
aliases, headerless whitespace files, explicit columns, the displacement unit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from piezodob.experiments.csvdata import DataFileError, read_record

V = [0.0, 1.5, 3.0, 1.5]
X_UM = [0.0, 10.0, 25.0, 14.0]


def _write(tmp_path: Path, text: str, name: str = "rec.csv") -> Path:
    f = tmp_path / name
    f.write_text(text, encoding="utf-8")
    return f


def _rows(sep: str, header: str | None) -> str:
    body = "\n".join(f"{v}{sep}{x}" for v, x in zip(V, X_UM, strict=True))
    return (header + "\n" if header else "") + body + "\n"


@pytest.mark.parametrize(("sep", "header", "delim"), [
    (";", "V [V];X [um]", "';'"),
    ("\t", "Voltage (V)\tDisplacement (µm)", "tab"),
    (",", "v,x [um]", "','"),
    ("  ", "v   x[um]", "whitespace"),
])
def test_dialects_and_units(tmp_path: Path, sep: str, header: str, delim: str) -> None:
    rec = read_record(_write(tmp_path, _rows(sep, header)))
    np.testing.assert_array_equal(rec.v, V)
    np.testing.assert_allclose(rec.x, np.array(X_UM) * 1e-6, rtol=1e-15)
    assert rec.delimiter == delim and rec.x_unit in ("um", "µm") and rec.t is None


def test_headerless_whitespace_dat_by_position(tmp_path: Path) -> None:
    rows = "\n".join(f"{0.001 * i}  {v}  {x}" for i, (v, x) in enumerate(
        zip(V, X_UM, strict=True)))
    rec = read_record(_write(tmp_path, "# a .dat file\n" + rows + "\n", "rec.dat"),
                      x_unit="um")
    np.testing.assert_array_equal(rec.v, V)
    np.testing.assert_allclose(rec.t, [0.0, 0.001, 0.002, 0.003])
    np.testing.assert_allclose(rec.x, np.array(X_UM) * 1e-6, rtol=1e-15)
    assert rec.columns == {"t": "#1", "v": "#2", "x": "#3"}


def test_explicit_columns_and_time_units(tmp_path: Path) -> None:
    text = "time [ms],Vpiezo,sensor [nm],extra\n" + "\n".join(
        f"{i},{v},{x * 1e3},7" for i, (v, x) in enumerate(zip(V, X_UM, strict=True))) + "\n"
    rec = read_record(_write(tmp_path, text), columns={"v": "vpiezo", "x": 3, "t": "Time"})
    np.testing.assert_array_equal(rec.v, V)
    np.testing.assert_allclose(rec.x, np.array(X_UM) * 1e-6, rtol=1e-15)
    np.testing.assert_allclose(rec.t, [0.0, 1e-3, 2e-3, 3e-3])


def test_missing_columns_are_all_named_with_the_delimiter(tmp_path: Path) -> None:
    f = _write(tmp_path, "a;b;c\n1;2;3\n4;5;6\n7;8;9\n")
    with pytest.raises(DataFileError, match=r"missing columns 'v', 'x' \(header \['a', 'b', "
                       r"'c'\], delimiter ';'\); name them v and x \(optionally t\), or pass "
                       r"--columns v=COL,x=COL"):
        read_record(f)
    with pytest.raises(DataFileError, match="--columns x=zz: no such column"):
        read_record(f, columns={"v": "a", "x": "zz"})
    with pytest.raises(DataFileError, match="unknown displacement unit 'furlong'"):
        read_record(f, columns={"v": 1, "x": 2}, x_unit="furlong")


def test_x_unit_option_overrides_the_header(tmp_path: Path) -> None:
    rec = read_record(_write(tmp_path, _rows(",", "v,x [um]")), x_unit="nm")
    np.testing.assert_allclose(rec.x, np.array(X_UM) * 1e-9, rtol=1e-15)
