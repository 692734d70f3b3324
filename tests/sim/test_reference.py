"""Reference trajectories: values against closed forms, derivatives against the
integral of the next row (exact trapezoid checks on a fine grid)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from piezodob.errors import ParameterError
from piezodob.sim.reference import MultiSine, StepSequence, TriangleScan


def _integrates(ref, t: np.ndarray) -> None:
    """Each row is the integral of the next: x(t) - x(0) = int x' and likewise x',
    to within the trapezoid rule's error bound ``(t_end) h^2 / 12 max|f''|`` (``f``
    the integrand; its second derivative by finite differences, with a factor 2)."""
    o = ref.evaluate(t)
    h = t[1] - t[0]
    for row in (0, 1):
        f = o[:, row + 1, 0]
        lhs = o[:, row, 0] - o[0, row, 0]
        rhs = cumulative_trapezoid(f, t, initial=0.0)
        f2 = np.max(np.abs(np.diff(f, 2))) / h**2
        bound = 2.0 * t[-1] * h**2 / 12.0 * f2 + 1e-12 * np.max(np.abs(lhs))
        np.testing.assert_allclose(lhs, rhs, rtol=0, atol=bound)


@pytest.mark.parametrize("smoothing", [0.0, 0.1, 0.5, 1.0])
def test_triangle_reaches_its_turning_points_with_its_speed(smoothing: float) -> None:
    r = TriangleScan(30e-6, 270e-6, 2.0, smoothing)
    t = np.linspace(0.0, 6.0, 600_001)
    o = r.evaluate(t)
    assert o[:, 0, 0].min() == pytest.approx(30e-6, abs=1e-15)
    assert o[:, 0, 0].max() == pytest.approx(270e-6, abs=1e-12)
    # the straight segments run at v = (high - low) / (P/2 - Tr + 2 Tr / pi)
    v = 240e-6 / (1.0 - smoothing + 2 * smoothing / np.pi)
    assert r.speed == pytest.approx(v, rel=1e-14)
    assert np.max(np.abs(o[:, 1, 0])) == pytest.approx(v, rel=1e-9)
    # periodic, starts at low at rest (smoothed) and is symmetric about the half period
    np.testing.assert_allclose(r.evaluate(t[:1000] + 2.0), o[:1000], rtol=1e-9, atol=1e-18)
    if smoothing > 0:
        assert o[0, 1, 0] == 0.0
        # the acceleration peaks at pi v / Tr at the vertices and is continuous
        assert np.max(np.abs(o[:, 2, 0])) == pytest.approx(np.pi * v / smoothing, rel=1e-9)
        assert np.max(np.abs(np.diff(o[:, 2, 0]))) < 1e-3 * np.pi * v / smoothing
        _integrates(r, t)


def test_steps_are_minimum_jerk_transitions() -> None:
    levels = np.array([50e-6, 200e-6, 120e-6])
    r = StepSequence(levels, dwell=1.0, rise_time=0.2)
    t = np.linspace(0.0, 3.5, 350_001)
    o = r.evaluate(t)
    np.testing.assert_array_equal(o[t < 1.0, 0, 0], 50e-6)
    np.testing.assert_allclose(o[(t > 1.2) & (t < 2.0), 0, 0], 200e-6, rtol=1e-15)
    np.testing.assert_allclose(o[t > 2.2, 0, 0], 120e-6, rtol=1e-15)
    # midpoint of a transition, and the peak velocity 1.875 dl / T
    assert r.evaluate(np.array([1.1]))[0, 0, 0] == pytest.approx(125e-6, rel=1e-14)
    assert np.max(o[:, 1, 0]) == pytest.approx(1.875 * 150e-6 / 0.2, rel=1e-8)
    _integrates(r, t)
    # rise_time 0: pure steps, no derivatives
    s = StepSequence(levels, 1.0).evaluate(t)
    assert not s[:, 1:, 0].any() and s[-1, 0, 0] == 120e-6


@pytest.mark.parametrize(("cls", "kwargs", "match"), [
    (TriangleScan, {"low": 1.0, "high": 1.0, "period": 1.0}, "low must be < high"),
    (TriangleScan, {"low": 0.0, "high": 1.0, "period": 1.0, "smoothing": 0.6},
     "smoothing must be <= period / 2"),
    (TriangleScan, {"low": 0.0, "high": 1.0, "period": 0.0}, "period must be > 0"),
    (StepSequence, {"levels": [], "dwell": 1.0}, "levels"),
    (StepSequence, {"levels": [1.0], "dwell": 1.0, "rise_time": 2.0},
     "rise_time must be <= dwell"),
])
def test_bad_parameters(cls, kwargs, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        cls(**kwargs)


# ---- Sampled references: how their derivatives are estimated (issue 12, item 4) -------
def _step(n: int = 400, at: int = 200, height: float = 20e-6) -> np.ndarray:
    x = np.zeros(n)
    x[at:] = height
    return x


def test_sampled_central_differences_spike_on_a_step() -> None:
    """The default: second-order central differences; a 20 um step becomes a
    ``height / (2 Ts)`` = 10 mm/s velocity for the two ticks around it."""
    from piezodob.sim import Sampled

    out = Sampled(_step(), 1e-3).evaluate(np.arange(400) * 1e-3)
    np.testing.assert_allclose(out[199:201, 1, 0], [10e-3, 10e-3], rtol=1e-12)
    assert np.count_nonzero(out[:, 1, 0]) == 2


def test_sampled_without_derivatives() -> None:
    from piezodob.sim import Sampled

    out = Sampled(_step(), 1e-3, derivatives="none").evaluate(np.arange(400) * 1e-3)
    np.testing.assert_array_equal(out[:, 0, 0], _step())
    assert not out[:, 1:, 0].any()


def test_sampled_filtered_derivatives_are_bounded_and_integrate_to_the_step() -> None:
    """``derivatives="filtered"``: the derivatives of the samples low-passed forward and
    backward (zero phase) at ``bandwidth``; the values stay the samples.  The velocity
    integrates to the step (the filter has unit DC gain) and stays far below the central
    difference's spike."""
    from piezodob.sim import Sampled

    Ts, h = 1e-3, 20e-6
    ref = Sampled(_step(height=h), Ts, derivatives="filtered", bandwidth=100.0)
    out = ref.evaluate(np.arange(400) * Ts)
    np.testing.assert_array_equal(out[:, 0, 0], _step(height=h))
    vel = out[:, 1, 0]
    assert abs(np.sum(vel) * Ts - h) < 1e-3 * h
    assert np.max(np.abs(vel)) < h * 100.0  # the bandwidth bounds the slope: h * omega
    assert np.max(np.abs(vel)) < 0.2 * h / (2 * Ts)
    # symmetric about the step (zero phase)
    np.testing.assert_allclose(vel[200 - 50:200], vel[200:200 + 50][::-1], rtol=0.2, atol=h)


def test_sampled_rejects_bad_derivative_settings() -> None:
    from piezodob.errors import ParameterError
    from piezodob.sim import Sampled

    with pytest.raises(ParameterError, match="derivatives must be one of"):
        Sampled(_step(), 1e-3, derivatives="spline")
    with pytest.raises(ParameterError, match=r"bandwidth must be in \(0, pi / Ts\)"):
        Sampled(_step(), 1e-3, derivatives="filtered", bandwidth=1e4)
    with pytest.raises(ParameterError, match="bandwidth is needed"):
        Sampled(_step(), 1e-3, derivatives="filtered")


def _multisine_numpy(offset: float, a: np.ndarray, w: np.ndarray, ph: np.ndarray,
                     t: np.ndarray) -> np.ndarray:
    """The closed form in numpy (what ``MultiSine.evaluate`` computed before the C
    kernel)."""
    arg = np.outer(t, w) + ph
    s, c = np.sin(arg), np.cos(arg)
    return np.stack([offset + s @ a, c @ (a * w), -(s @ (a * w**2))], axis=1)


@pytest.mark.parametrize("n_sines", [0, 1, 3, 7])
def test_multisine_is_its_closed_form(n_sines: int) -> None:
    """The C kernel against numpy's closed form: equal to the rounding of an
    ``n``-term sum plus an ulp of numpy's own sin/cos (which may be SIMD code, not
    libm's), per row: ``4 n`` ulp of the row's sum of the terms' magnitudes; against
    libm's sin/cos (``math``) in the kernel's order, the same bytes with one term; and
    its rows integrate to each other."""
    rng = np.random.default_rng(n_sines)
    a = rng.uniform(-50e-6, 50e-6, n_sines)
    w = rng.uniform(0.0, 40.0, n_sines)
    ph = rng.uniform(-np.pi, np.pi, n_sines)
    t = np.arange(20001) * 1e-3
    ref = MultiSine(150e-6, a, w, ph)
    got = ref.evaluate(t)[:, :, 0]
    want = _multisine_numpy(150e-6, a, w, ph, t)
    if n_sines <= 1:  # libm's sin/cos in the kernel's order: the same bytes
        libm = [[150e-6 + sum((0.0, *(a[i] * math.sin(tk * w[i] + ph[i])
                                      for i in range(n_sines)))),
                 sum((0.0, *((a[i] * w[i]) * math.cos(tk * w[i] + ph[i])
                             for i in range(n_sines)))),
                 -sum((0.0, *((a[i] * (w[i] * w[i])) * math.sin(tk * w[i] + ph[i])
                              for i in range(n_sines))))] for tk in t[:2000]]
        assert got[:2000].tobytes() == np.array(libm).tobytes()
    scale = np.array([150e-6 + np.abs(a).sum(), np.abs(a * w).sum(),
                      np.abs(a * w**2).sum()])
    for row in range(3):
        np.testing.assert_allclose(got[:, row], want[:, row], rtol=0, atol=max(
            n_sines, 1) * 4 * np.finfo(float).eps * scale[row])
    if n_sines:
        _integrates(ref, np.arange(200001) * 1e-5)


def test_multisine_takes_any_time_array() -> None:
    """Times as a list or a strided view evaluate like the same times contiguous."""
    ref = MultiSine(0.0, [1e-6], [3.0], [0.5])
    t = np.arange(20) * 1e-3
    want = ref.evaluate(t)
    np.testing.assert_array_equal(ref.evaluate(list(t)), want)
    np.testing.assert_array_equal(ref.evaluate(np.repeat(t, 2)[::2]), want)
    assert ref.evaluate(np.empty(0)).shape == (0, 3, 1)
    unaligned = np.frombuffer(np.zeros(20 * 8 + 1, np.uint8).tobytes(), np.float64, 20, 1)
    unaligned = unaligned.copy() if unaligned.flags.aligned else unaligned
    np.testing.assert_array_equal(ref.evaluate(unaligned), ref.evaluate(np.zeros(20)))


def test_multisine_sums_a_zero_product_to_plus_zero() -> None:
    """A term that is -0.0 (a negative amplitude at a zero sine) sums to +0.0, as the
    matrix product of the closed form does: the same bytes as numpy's."""
    ref = MultiSine(0.0, [-1e-6], [3.0], [0.0])
    got = ref.evaluate(np.array([0.0]))[0, :, 0]
    assert got.tobytes() == np.array([0.0, -3e-6, -0.0]).tobytes()
