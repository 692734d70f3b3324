"""Tests of the identification / validation input generators."""

from __future__ import annotations

import numpy as np
import pytest

from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.hysteresis.signals import decreasing_triangle, random_quasistatic, turning_points


def test_decreasing_triangle_shape() -> None:
    v_min, v_max, n, period, Ts = -20.0, 120.0, 7, 2.0, 1e-3
    t, v = decreasing_triangle(v_min, v_max, n, period, Ts)
    m = 1000  # samples per half period
    assert t.shape == v.shape == (2 * m * n + 1,)
    np.testing.assert_array_equal(t, np.arange(2 * m * n + 1) * Ts)
    assert v[0] == v_min
    assert v[-1] == v_min
    assert v.min() == v_min
    assert v.max() == v_max
    # turning points: peaks at odd half periods, valleys at even ones
    tp = turning_points(v)
    np.testing.assert_array_equal(tp, np.arange(1, 2 * n) * m)
    peaks = v_max - np.arange(n) * (v_max - v_min) / n
    np.testing.assert_allclose(v[tp[::2]], peaks, rtol=0.0, atol=1e-12 * (v_max - v_min))
    np.testing.assert_array_equal(v[tp[1::2]], v_min)
    # constant slope (p_i - v_min)/(period/2) within each half cycle
    slope = np.diff(v) / Ts
    for i in range(n):
        s = (peaks[i] - v_min) / (period / 2)
        np.testing.assert_allclose(slope[2 * i * m : (2 * i + 1) * m], s, rtol=1e-9)
        np.testing.assert_allclose(slope[(2 * i + 1) * m : (2 * i + 2) * m], -s, rtol=1e-9)


def test_decreasing_triangle_options() -> None:
    _t, v = decreasing_triangle(0.0, 100.0, 1, 0.5, 0.01)
    assert v.max() == 100.0
    assert turning_points(v).tolist() == [25]
    _, v = decreasing_triangle(0.0, 100.0, 3, 0.2, 0.01, last_peak=40.0)
    np.testing.assert_allclose(v[turning_points(v)[::2]], [100.0, 70.0, 40.0], atol=1e-12)


@pytest.mark.parametrize(
    ("args", "kwargs", "name"),
    [
        ((-20.0, 120.0, 0, 2.0, 1e-3), {}, "n_cycles"),
        ((120.0, 120.0, 3, 2.0, 1e-3), {}, "v_min"),
        ((130.0, 120.0, 3, 2.0, 1e-3), {}, "v_min"),
        ((-20.0, 120.0, 3, 2.0, 0.0), {}, "Ts"),
        ((-20.0, 120.0, 3, 2.0, -1e-3), {}, "Ts"),
        ((-20.0, 120.0, 3, -2.0, 1e-3), {}, "period"),
        ((-20.0, 120.0, 3, 1.0005, 1e-3), {}, "period/\\(2\\*Ts\\)"),
        ((-20.0, 120.0, 3, 2.0, 1e-3), {"last_peak": -20.0}, "last_peak"),
        ((-20.0, 120.0, 3, 2.0, 1e-3), {"last_peak": 121.0}, "last_peak"),
    ],
)
def test_decreasing_triangle_bad_input(args: tuple, kwargs: dict, name: str) -> None:
    with pytest.raises(ParameterError, match=name):
        decreasing_triangle(*args, **kwargs)


def test_random_quasistatic_properties() -> None:
    v_min, v_max, n_rev, rate, Ts = -20.0, 120.0, 40, 25.0, 1e-3
    t, v = random_quasistatic(v_min, v_max, n_rev, rate, Ts, np.random.default_rng(7))
    np.testing.assert_array_equal(t, np.arange(t.size) * Ts)
    assert v[0] == v_min
    assert v.min() >= v_min
    assert v.max() <= v_max
    # constant slope ±rate (the level is an integer multiple of rate*Ts)
    np.testing.assert_allclose(np.abs(np.diff(v)), rate * Ts, rtol=1e-9)
    tp = turning_points(v)
    assert tp.size == n_rev
    ends = np.concatenate([[0], tp, [v.size - 1]])
    amps = np.abs(np.diff(v[ends]))
    assert np.all(amps >= 0.02 * (v_max - v_min) - 1e-9)
    # nested minor loops: some segment reverses inside the span of the previous one
    nested = np.sum(amps[1:] < amps[:-1])
    assert nested >= n_rev // 4
    # the first segment goes up
    assert v[ends[1]] > v_min


def test_random_quasistatic_determinism() -> None:
    a = random_quasistatic(0.0, 100.0, 20, 10.0, 1e-3, np.random.default_rng(123))
    b = random_quasistatic(0.0, 100.0, 20, 10.0, 1e-3, np.random.default_rng(123))
    c = random_quasistatic(0.0, 100.0, 20, 10.0, 1e-3, np.random.default_rng(124))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[1].shape != c[1].shape or not np.array_equal(a[1], c[1])


def test_random_quasistatic_min_amplitude_and_zero_reversals() -> None:
    _, v = random_quasistatic(
        0.0, 100.0, 30, 50.0, 1e-3, np.random.default_rng(1), min_amplitude=30.0
    )
    ends = np.concatenate([[0], turning_points(v), [v.size - 1]])
    assert np.all(np.abs(np.diff(v[ends])) >= 30.0 - 1e-9)
    _, v = random_quasistatic(0.0, 100.0, 0, 50.0, 1e-3, np.random.default_rng(1))
    assert turning_points(v).size == 0
    assert np.all(np.diff(v) > 0)


@pytest.mark.parametrize(
    ("args", "kwargs", "exc", "name"),
    [
        ((10.0, 10.0, 5, 10.0, 1e-3), {}, ParameterError, "v_min"),
        ((0.0, 100.0, -1, 10.0, 1e-3), {}, ParameterError, "n_reversals"),
        ((0.0, 100.0, 5, 0.0, 1e-3), {}, ParameterError, "rate"),
        ((0.0, 100.0, 5, 10.0, 0.0), {}, ParameterError, "Ts"),
        ((0.0, 100.0, 5, 1e6, 1e-3), {}, ParameterError, "rate\\*Ts"),
        ((0.0, 100.0, 5, 10.0, 1e-3), {"min_amplitude": 150.0}, ParameterError, "min_amplitude"),
    ],
)
def test_random_quasistatic_bad_input(args: tuple, kwargs: dict, exc: type, name: str) -> None:
    with pytest.raises(exc, match=name):
        random_quasistatic(*args, np.random.default_rng(0), **kwargs)


def test_random_quasistatic_needs_generator() -> None:
    with pytest.raises(PiezodobTypeError, match="Generator"):
        random_quasistatic(0.0, 1.0, 3, 1.0, 1e-3, np.random.RandomState(0))  # type: ignore[arg-type]
    with pytest.raises(PiezodobTypeError, match="Generator"):
        random_quasistatic(0.0, 1.0, 3, 1.0, 1e-3, 42)  # type: ignore[arg-type]


def test_turning_points_with_flats() -> None:
    assert turning_points([0.0, 1.0, 1.0, 0.0, 0.0, 2.0]).tolist() == [1, 3]
    assert turning_points([0.0, 1.0, 2.0]).tolist() == []
    assert turning_points([3.0]).tolist() == []
