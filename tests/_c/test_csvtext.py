"""The C engine's CSV text: the bytes of ``np.savetxt(fmt="%.10g")`` (Python's exactly
rounded formatting is the reference)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from piezodob._c._csvtext import format_rows


def _savetxt(x: np.ndarray) -> bytes:
    b = io.BytesIO()
    np.savetxt(b, x, fmt="%.10g", delimiter=",")
    return b.getvalue()


def test_random_magnitudes_over_the_whole_range() -> None:
    rng = np.random.default_rng(7)
    mant = rng.random((4000, 6)) - 0.5
    x = mant * np.exp2(rng.integers(-1074, 1023, mant.shape).astype(float))
    assert format_rows(x) == _savetxt(x)


def test_the_edges_of_the_fast_path() -> None:
    # the %g switches (1e-4, 1e10), the rounding carry to 1e10, half-integers after
    # scaling, subnormals, the largest double, signed zeros and NaNs
    vals = [np.nan, -np.nan, np.inf, -np.inf, 0.0, -0.0, 5e-324, -2.2250738585072014e-308,
            1.7976931348623157e308, 1e-4, 9.9999999995e-5, 1e-5, 9999999999.5, 9999999999.4,
            1e10, 123456789.05, 0.1, 1 / 3, -2 / 3, 1e22, 1e23, 1e-13, 1e-14, 100.0, 1e16]
    near = np.array([np.nextafter(v, s) for v in (1e-4, 1e10, 0.5, 1e9)
                     for s in (-np.inf, np.inf)])
    x = np.concatenate([np.array(vals), near]).reshape(-1, 1)
    assert format_rows(x) == _savetxt(x)
    assert format_rows(x.reshape(1, -1)) == _savetxt(x.reshape(1, -1))


def test_shapes_and_bad_arguments() -> None:
    assert format_rows(np.zeros((0, 3))) == b""
    assert format_rows(np.zeros((2, 0))) == b"\n\n"
    with pytest.raises(ValueError, match="x must have 2 dimension"):
        format_rows(np.zeros(3))
    with pytest.raises(TypeError, match="x must be an array of float64"):
        format_rows(np.zeros((2, 2), dtype=np.float32))
    with pytest.raises(TypeError, match="C-contiguous"):
        format_rows(np.zeros((4, 4))[:, ::2])
    odd = np.frombuffer(bytearray(8 * 4 + 1), dtype=np.float64, offset=1, count=4)
    with pytest.raises(TypeError, match="x must be an aligned array"):
        format_rows(odd.reshape(2, 2))


def test_independent_of_the_locale(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # a process whose LC_NUMERIC has a decimal comma (as any GUI application sets it)
    import shutil
    import subprocess
    import sys

    if shutil.which("localedef") is None:
        pytest.skip("no localedef to build a decimal-comma locale")
    made = subprocess.run(["localedef", "-i", "de_DE", "-f", "UTF-8", str(tmp_path / "de")],
                          capture_output=True, check=False)
    if not (tmp_path / "de").is_dir():
        pytest.skip(f"localedef could not build de_DE: {made.stderr[-200:]!r}")
    code = (
        "import locale, sys, numpy as np\n"
        "locale.setlocale(locale.LC_ALL, 'de')\n"
        "assert locale.localeconv()['decimal_point'] == ','\n"
        "from piezodob._c._csvtext import format_rows\n"
        "x = np.array([[0.1, 1e-20, 4.940656458e-324, 1.5e40, 123456.5]])\n"
        "sys.stdout.write(format_rows(x).decode())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**__import__("os").environ, "LOCPATH": str(tmp_path)},
                         check=True)
    assert out.stdout == "0.1,1e-20,4.940656458e-324,1.5e+40,123456.5\n"
