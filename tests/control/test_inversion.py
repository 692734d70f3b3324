"""Stable inversion against theory: exact known inverses, the lifted system solved
directly, ZPETC's zero phase, the preview's truncation bound, consistent tables."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from piezodob.control.dynamics import DynamicsModel
from piezodob.control.inversion import design_inverse, inverse_table, stable_inverse
from piezodob.errors import ParameterError
from piezodob.sim.reference import MultiSine, StepSequence, TriangleScan

TS = 1e-3
#: double-precision rounding, scaled by the size of the operations (a few hundred taps)
RTOL = 1e-11


def _model(zeros: Sequence[complex], poles: Sequence[complex], delay: int, b0: float = 0.3
           ) -> DynamicsModel:
    return DynamicsModel(num=tuple((b0 * np.real(np.poly(zeros))).tolist()),
                         den=tuple(np.real(np.poly(poles)).tolist()), delay=delay, Ts=TS)


def _smooth(n: int, start: int = 20) -> np.ndarray:
    """A smooth reference at rest (0) for ``start`` samples, then a minimum-jerk rise and
    a sine."""
    k = np.arange(n, dtype=float)
    s = np.clip((k - start) / 60.0, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2) + 0.3 * np.sin(0.07 * np.maximum(k - start, 0))**3


def _impulse(b: np.ndarray, a: np.ndarray, n: int) -> np.ndarray:
    imp = np.zeros(n)
    imp[0] = 1.0
    return np.asarray(scipy.signal.lfilter(b, a, imp))


# -- exact known inverses --------------------------------------------------------------

def test_pure_delay_is_an_advance_with_the_end_held() -> None:
    g = DynamicsModel(num=(2.0,), den=(1.0,), delay=3, Ts=TS)
    r = np.arange(10.0)
    u = stable_inverse(g, r)
    np.testing.assert_array_equal(u, np.r_[r[3:], [9.0] * 3] / 2.0)


def test_first_order_with_delay_has_the_closed_form_inverse() -> None:
    # G = z^-2 b0 / (1 + a1 z^-1): u_k = (r_{k+2} + a1 r_{k+1}) / b0
    b0, a1 = 0.25, -0.75
    g = DynamicsModel(num=(b0,), den=(1.0, a1), delay=2, Ts=TS)
    r = _smooth(300)
    u = stable_inverse(g, r)
    want = (r[2:] + a1 * r[1:-1]) / b0
    np.testing.assert_allclose(u[:-2], want, rtol=RTOL, atol=RTOL * np.max(np.abs(want)))
    # G u = r once the delay has passed (from rest: r starts at rest at 0)
    np.testing.assert_allclose(g.response(u)[2:-2], r[2:-2], rtol=0, atol=1e-13)


def test_an_inside_zero_is_inverted_causally() -> None:
    # G = (1 - 0.5 z^-1): u_k = r_k + 0.5 u_{k-1}; nothing of the future is used
    g = DynamicsModel(num=(1.0, -0.5), den=(1.0,), delay=0, Ts=TS)
    r = _smooth(200)
    u = stable_inverse(g, r)
    want = scipy.signal.lfilter([1.0], [1.0, -0.5], r)
    np.testing.assert_allclose(u, want, rtol=0, atol=1e-14)
    assert design_inverse(g).lead == 0


# -- the lifted system, solved directly ------------------------------------------------

def _lifted(g: DynamicsModel, n_rows: int, n_pre: int) -> np.ndarray:
    """Toeplitz matrix of G shifted by its delay: y_{k+d} = sum_j h'_{k-j} u_j, rows the
    times 0 .. n_rows - 1, columns the inputs at -n_pre .. n_rows - 1 (from rest before)."""
    n = n_rows + n_pre
    h = _impulse(np.asarray(g.num), np.asarray(g.den), n)
    T = scipy.linalg.toeplitz(h, np.zeros(n))
    return T[n_pre:, :]


def test_minimum_phase_matches_the_lifted_solve() -> None:
    # zeros inside the unit circle (one close to it, still inverted causally with
    # zero_radius = 1), resonant poles, two samples of delay
    g = _model([0.5, -0.95], [0.9 * np.exp(0.3j), 0.9 * np.exp(-0.3j), 0.6], delay=2)
    n = 400
    r = _smooth(n + 2)
    T = _lifted(g, n, 0)  # square, lower triangular, diagonal b0
    u_lift = scipy.linalg.solve_triangular(T, r[2:n + 2], lower=True)
    for method in ("zpetc", "exact"):
        u = stable_inverse(g, r, method=method, zero_radius=1.0)
        np.testing.assert_allclose(u[:n], u_lift, rtol=0,
                                   atol=RTOL * np.max(np.abs(u_lift)) * 10)


def test_non_minimum_phase_exact_matches_the_lifted_least_squares() -> None:
    """The exact stable inverse is the bounded solution: the minimum-norm solution of
    the lifted equations G u = r on [0, N) with the input free before 0 (pre-actuation)
    and nothing asked past N.  The two differ only by modes decaying from the ends, as
    the inverse's rates say: compare in the interior, margins from those rates."""
    zeros = [1.6, -0.3]
    g = _model(zeros, [0.8, 0.5 * np.exp(1j), 0.5 * np.exp(-1j)], delay=1)
    n, pre = 360, 120
    r = _smooth(n + 1 + 200, start=pre + 20)  # time 0 of the lifted system at index pre
    T = _lifted(g, n, pre)
    target = r[pre + 1:pre + 1 + n]  # y_{k+d} = r_{k+d}
    u_lift = np.linalg.lstsq(T, target, rcond=None)[0]
    u = stable_inverse(g, r, method="exact")[:n + pre]
    tol = 1e-8
    # decay from the ends: the backward run's rate (1 / 1.6), the causal one's (0.3)
    m_end = math.ceil(math.log(tol) / math.log(1 / 1.6))
    m_start = math.ceil(math.log(tol) / math.log(0.3))
    inner = slice(pre + m_start, n + pre - m_end)
    scale = np.max(np.abs(u_lift))
    np.testing.assert_allclose(u[inner], u_lift[inner], rtol=0, atol=10 * tol * scale)
    # and G u = r there (the inverse is exact, pre-actuation included)
    y = g.response(u)
    np.testing.assert_allclose(y[inner], r[inner], rtol=0, atol=10 * tol * scale)


def test_exact_inverse_frequency_response_is_one_over_g() -> None:
    g = _model([1.6, -0.3, 0.4 + 0.5j, 0.4 - 0.5j], [0.8, 0.6], delay=3)
    inv = design_inverse(g, method="exact")
    f = np.linspace(0.0, 0.5 / TS, 101)
    np.testing.assert_allclose(inv.frequency_response(f) * g.frequency_response(f), 1.0,
                               rtol=1e-12, atol=1e-12)


# -- ZPETC ------------------------------------------------------------------------------

@pytest.mark.parametrize("zeros", [[-1.0], [1.6, -0.3], [-1.0, 1.25, 0.5],
                                   [0.95 * np.exp(2.5j), 0.95 * np.exp(-2.5j)]])
def test_zpetc_leaves_zero_phase_and_the_gain_of_its_zeros(zeros: Sequence[complex]) -> None:
    """G F = B_u(z) B_u(z^-1) / B_u(1)^2: a symmetric impulse response (zero phase) of
    2 m_u + 1 taps, exactly, whatever the delay, poles and causally inverted zeros."""
    g = _model(zeros, [0.7, 0.3 * np.exp(2j), 0.3 * np.exp(-2j)], delay=2)
    inv = design_inverse(g, method="zpetc")
    bu = np.asarray(inv.b_u)
    want = np.convolve(bu, bu[::-1]) / np.sum(bu) ** 2  # symmetric, sums to 1
    n, k0 = 400, 150
    r = np.zeros(n)
    r[k0] = 1.0
    y = g.response(stable_inverse(g, r, method="zpetc"))
    m = bu.size - 1
    np.testing.assert_allclose(y[k0 - m:k0 + m + 1], want, rtol=0, atol=1e-12)
    y[k0 - m:k0 + m + 1] = 0.0
    np.testing.assert_allclose(y, 0.0, rtol=0, atol=1e-12)
    # in the frequency domain: the phase of G F is 0 (its imaginary part vanishes)
    f = np.linspace(0.0, 0.5 / TS, 201)
    gf = g.frequency_response(f) * inv.frequency_response(f)
    np.testing.assert_allclose(gf.imag, 0.0, rtol=0, atol=1e-12)
    assert np.all(gf.real >= -1e-12)
    assert gf.real[0] == pytest.approx(1.0, rel=1e-12)


def test_zpetc_of_the_zoh_zero_lowers_the_gain_as_cos_squared() -> None:
    # a zero at -1: |1 + e^{-jw}|^2 / 4 = cos^2(w / 2)
    g = _model([-1.0], [0.5], delay=1)
    inv = design_inverse(g)
    f = np.linspace(0.0, 0.5 / TS, 51)
    w = 2 * np.pi * f * TS
    gf = g.frequency_response(f) * inv.frequency_response(f)
    np.testing.assert_allclose(gf.real, np.cos(w / 2) ** 2, rtol=0, atol=1e-12)


# -- preview ----------------------------------------------------------------------------

def test_preview_truncation_error_is_bounded_by_the_tail() -> None:
    g = _model([1.3, 0.2], [0.85, 0.4], delay=2)
    inv = design_inverse(g, method="exact")
    assert inv.lead == 3  # the delay and the backward run's shift
    r = _smooth(600)
    full = stable_inverse(g, r, method="exact")
    # the signal entering the backward run is bounded by ||A tilde(B_u) / B_s||_1 max|r|
    causal = _impulse(np.convolve(inv.a, inv.b_u[::-1]), np.asarray(inv.b_s), 400)
    x_max = np.sum(np.abs(causal)) * np.max(np.abs(r))
    for tol in (1e-3, 1e-6, 1e-9):
        p = inv.preview_for(tol)
        assert inv.truncation_error(p) <= tol
        assert p == inv.lead or inv.truncation_error(p - 1) > tol  # the shortest
        # the tail of (1/1.3)^j: sum_{j > L} = rho^(L+1) / (1 - rho) / |gain|
        rho = 1 / 1.3
        L = p - inv.lead
        assert inv.truncation_error(p) == pytest.approx(
            rho ** (L + 1) / (1 - rho) / abs(inv.gain), rel=1e-9)
        u = stable_inverse(g, r, method="exact", preview=p)
        err = np.max(np.abs(u - full)[: r.size - p - 1])  # away from the held end
        assert err <= tol * x_max
    with pytest.raises(ParameterError, match="preview must be >= 3"):
        stable_inverse(g, r, method="exact", preview=2)


def test_zpetc_needs_only_its_lead() -> None:
    g = _model([1.6, -1.0, 0.3], [0.5], delay=2)
    inv = design_inverse(g, method="zpetc")
    assert inv.lead == 4 and inv.preview_for(1e-12) == 4 and inv.truncation_error(4) == 0
    r = _smooth(300)
    full = stable_inverse(g, r, method="zpetc")
    np.testing.assert_array_equal(stable_inverse(g, r, preview=4, method="zpetc"), full)
    np.testing.assert_array_equal(stable_inverse(g, r, preview=50, method="zpetc"), full)


# -- tables -----------------------------------------------------------------------------

def test_table_rows_are_the_inverse_of_a_sine_and_its_derivatives() -> None:
    """F commutes with d/dt: on a sine, u = |1/G| sin(w t + phase(1/G)) and its
    derivatives, in closed form (the exact inverse of a minimum-phase model)."""
    g = _model([0.5, -0.7], [0.9 * np.exp(0.2j), 0.9 * np.exp(-0.2j)], delay=2)
    a, w = 20e-6, 2 * np.pi * 37.0
    ref = MultiSine(100e-6, np.array([a]), np.array([w]))
    table = inverse_table(g, ref, 0.3, TS, method="exact", zero_radius=1.0)
    n = round(0.3 / TS) + 1
    assert table.delta.shape == (n, 3) and not table.periodic
    t = np.arange(n) * TS
    finv = 1.0 / g.frequency_response(w / (2 * np.pi))
    gain0 = 1.0 / g.dc_gain
    ph = w * t + np.angle(finv)
    u = np.stack([100e-6 * gain0 + a * abs(finv) * np.sin(ph),
                  a * w * abs(finv) * np.cos(ph),
                  -a * w**2 * abs(finv) * np.sin(ph)], axis=1)
    r = ref.evaluate(t)[:, :, 0]
    for j in range(3):
        scale = a * w**j * abs(finv)
        np.testing.assert_allclose(table.delta[:, j], u[:, j] - r[:, j], rtol=0,
                                   atol=1e-10 * scale)
    assert table.meta["kind"] == "inverse-dynamics" and table.meta["method"] == "exact"


def test_table_of_a_staircase_tracks_it_through_the_model() -> None:
    """G (r + delta) = r on every row with the exact inverse; with ZPETC the error is
    the zero-phase FIR of its zeros, which vanishes where the reference is constant."""
    g = _model([1.5, -1.0, 0.4], [0.8, 0.3], delay=1)
    ref = StepSequence(np.array([30e-6, 50e-6, 70e-6]), dwell=0.1, rise_time=0.02)
    t = np.arange(301) * TS
    r = ref.evaluate(t)[:, 0, 0]
    for method in ("exact", "zpetc"):
        table = inverse_table(g, ref, 0.3, TS, method=method)
        u = r + table.delta[:, 0]
        # from rest at r_0's steady state: add the offset the response from 0 misses
        y = g.response(u - u[0]) + r[0]
        inv = design_inverse(g, method=method)
        bu = np.asarray(inv.b_u)
        want = np.convolve(np.convolve(bu, bu[::-1]) / np.sum(bu) ** 2, r)[bu.size - 1:]
        want = want[:r.size]
        edge = bu.size  # the FIR's reach at each end (np.convolve pads with zeros)
        np.testing.assert_allclose(y[edge:-edge], want[edge:-edge], rtol=0, atol=1e-16)
        if method == "zpetc":  # settled exactly once a transition is over
            k = np.arange(t.size)
            still = ((k % 100 > 20 + bu.size) & (k % 100 < 100 - bu.size) & (k > 100)
                     & (k < 290))  # the FIR reaches m_u samples to each side
            np.testing.assert_allclose(y[still], r[still], rtol=0, atol=1e-16)


def test_periodic_table_repeats() -> None:
    g = _model([-1.0, 0.5], [0.8], delay=1)
    ref = TriangleScan(30e-6, 270e-6, period=0.1, smoothing=0.02)
    table = inverse_table(g, ref, 0.1, TS, periodic=True)
    longer = inverse_table(g, ref, 0.2, TS)
    assert table.periodic and table.n_rows == 100
    for j in range(3):  # the same rows, to rounding (the reference repeats)
        np.testing.assert_allclose(longer.delta[100:200, j], table.delta[:, j], rtol=0,
                                   atol=RTOL * np.max(np.abs(table.delta[:, j])))


def test_bad_arguments_are_refused() -> None:
    g = _model([0.5], [0.5], delay=1)
    ref = StepSequence(np.array([0.0, 1e-6]), dwell=0.1)
    with pytest.raises(ParameterError, match="method must be one of"):
        stable_inverse(g, [0.0, 1.0], method="magic")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="zero_radius"):
        stable_inverse(g, [0.0, 1.0], zero_radius=1.5)
    with pytest.raises(ParameterError, match="model's sampling period"):
        inverse_table(g, ref, 0.2, 2e-3)
    from piezodob.sim.reference import Lissajous

    with pytest.raises(ParameterError, match="one coordinate"):
        inverse_table(g, Lissajous(0, 0, 1e-6, 1e-6, 1.0, 2.0), 0.2, TS)


def test_robust_table_weighs_the_correction_by_the_models_trust() -> None:
    """No bound: the weight is 1 (the plain inverse); on a sine the robust correction is
    the plain one times Q(f) (zero phase: the same phase), Q = x^2 / (1 + x^2)."""
    from piezodob.control.inversion import trust_weight

    g = _model([0.5], [0.8], delay=1, b0=0.2)  # G(1) = 0.1 / 0.2 = 0.5
    ref = MultiSine(0.0, np.array([1e-6]), np.array([2 * np.pi * 50.0]))
    plain = inverse_table(g, ref, 2.0, TS)
    np.testing.assert_array_equal(inverse_table(g, ref, 2.0, TS, robust=True).delta,
                                  plain.delta)
    gb = DynamicsModel(g.num, g.den, g.delay, TS, (1.0, 400.0), (0.3, 0.3))
    robust = inverse_table(gb, ref, 2.0, TS, robust=True)
    gg = gb.frequency_response(50.0)
    x2 = (abs(1 - gg) / (0.3 * abs(gg))) ** 2
    assert trust_weight(gb, 50.0) == pytest.approx(x2 / (1 + x2), rel=1e-12)
    # far from the ends: the transform pads the record with its end values, whose kink
    # leaks through Q's impulse response, which decays with the distance
    inner = slice(800, 1200)
    for j in range(3):
        scale = np.max(np.abs(plain.delta[:, j]))
        np.testing.assert_allclose(robust.delta[inner, j],
                                   x2 / (1 + x2) * plain.delta[inner, j], rtol=0,
                                   atol=1e-9 * scale)
    assert robust.meta["robust"] is True
