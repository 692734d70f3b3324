"""The learning law (piezodob.control.ilc) against closed forms and scipy."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import signal

from piezodob.control.ilc import (
    MIN_BAND_BINS,
    LearningFilter,
    Robustness,
    convergence,
    derivatives,
    design_filter,
    noise_cutoff,
    update,
)
from piezodob.errors import DataError, ParameterError

TS = 1e-3


class FirstOrder:
    """``G(z) = b z^-1 / (1 - a z^-1)``: a loop model with a closed form (scipy's freqz
    gives its response, lfilter its output)."""

    def __init__(self, a: float = 0.9, b: float = 0.1, bound: float = 0.0) -> None:
        self.a, self.b, self.bound, self.Ts = a, b, bound, TS

    @property
    def num(self) -> np.ndarray:
        return np.array([0.0, self.b])

    @property
    def den(self) -> np.ndarray:
        return np.array([1.0, -self.a])

    def frequency_response(self, f_hz: object) -> np.ndarray:
        f = np.asarray(f_hz, dtype=float)
        _, h = signal.freqz(self.num, self.den, worN=2 * math.pi * f * TS)
        return np.asarray(h)

    def uncertainty(self, f_hz: object) -> np.ndarray:
        return np.full(np.shape(f_hz), self.bound)

    def periodic_output(self, u: np.ndarray, periods: int = 40) -> np.ndarray:
        """The periodic steady state of ``G`` under the period ``u`` (lfilter over many
        periods: the transient ``a^(periods n)`` is gone)."""
        y = signal.lfilter(self.num, self.den, np.tile(u, periods))
        return y[-u.size:]


def _reference(n: int) -> np.ndarray:
    k = np.arange(n)
    return 1e-5 * (np.sin(2 * math.pi * k / n) + 0.3 * np.cos(6 * math.pi * k / n + 0.4))


def test_periodic_learning_converges_to_the_fixed_point_at_the_predicted_rate() -> None:
    G = FirstOrder()
    n = 200
    r = _reference(n)
    filt = LearningFilter(TS, "inverse", 0.7, 400.0, model=G)
    delta = np.zeros(n)
    errors = []
    for _ in range(12):
        e = r - G.periodic_output(r + delta)
        errors.append(e)
        delta = update(filt, delta, e, periodic=True)
    # the fixed point, per frequency: delta* (1 - Q + Q g L G) = Q g L (1 - G) r
    f = np.fft.rfftfreq(n, TS)
    Gf, Lf, Qf = G.frequency_response(f), filt.learning_response(f), filt.q_response(f)
    g = filt.gain
    fixed = np.fft.irfft(Qf * g * Lf * (1 - Gf) * np.fft.rfft(r)
                         / (1 - Qf + Qf * g * Lf * Gf), n)
    # the exact inverse: u = r / G, delta = u - r; the fixed point differs from it by
    # the regularisation and (1 - Q) on the reference's three lines (both ~1e-6 here)
    exact = np.fft.irfft((1 / Gf - 1) * np.fft.rfft(r), n)
    assert np.max(np.abs(fixed - exact)) <= 1e-5 * np.max(np.abs(exact))
    # the error contracts by |Q (1 - g L G)| on each of the reference's lines
    rate = np.max(np.abs(Qf * (1 - g * Lf * Gf))[[1, 3]])
    for j in range(1, len(errors)):
        assert np.linalg.norm(errors[j]) <= rate * np.linalg.norm(errors[j - 1]) * (1 + 1e-6) \
            + 1e-15
    assert np.max(np.abs(delta - fixed)) <= rate ** 12 * np.max(np.abs(fixed)) * 1.01 + 1e-18


def test_finite_trial_learning_decreases_the_error_monotonically() -> None:
    G = FirstOrder()
    n = 400
    k = np.arange(n)
    r = 1e-5 * (1 - np.cos(2 * math.pi * k / n))  # starts and ends at rest
    filt = design_filter(G)
    check = convergence(filt, G)
    assert check.robust
    delta = np.zeros(n)
    norms = []
    for _ in range(10):
        e = r - signal.lfilter(G.num, G.den, r + delta)
        norms.append(float(np.linalg.norm(e)))
        delta = update(filt, delta, e, periodic=False)
    assert all(b <= a for a, b in itertools.pairwise(norms))
    assert norms[-1] <= 1e-2 * norms[0]


def test_the_check_of_an_exact_inverse_is_the_gain() -> None:
    G = FirstOrder()
    filt = LearningFilter(TS, "inverse", 0.6, 500.0, model=G, regularization=1e-9)
    check = convergence(filt, G, robustness=Robustness(gain=0.0, delay=0))
    q = filt.q_response(check.f_hz)
    np.testing.assert_allclose(check.rho, q * 0.4, rtol=1e-9, atol=1e-12)
    assert check.monotone and check.peak == pytest.approx(0.4 * q[0], rel=1e-9)


def test_p_type_check_against_the_closed_form() -> None:
    G = FirstOrder()
    filt = LearningFilter(TS, "p", 0.8, 100.0, kp=2.0, lead=1)
    f = np.array([1.0, 10.0, 100.0, 300.0])
    check = convergence(filt, G, robustness=Robustness(gain=0.0, delay=0), f_hz=f)
    z = np.exp(2j * math.pi * f * TS)
    closed = (1 / (1 + (f / 100.0) ** 8)) * np.abs(1 - 0.8 * 2.0 * z * 0.1 / (z - 0.9))
    np.testing.assert_allclose(check.rho, closed, rtol=1e-12)


def test_robustness_envelope_closed_forms() -> None:
    f = np.array([0.0, 125.0, 250.0, 500.0])
    np.testing.assert_allclose(Robustness(0.2, 0).envelope(f, TS), 0.2, rtol=1e-12)
    env = Robustness(0.2, 1).envelope(f, TS)
    # at Nyquist one sample is -1: |1.2 (-1) - 1| = 2.2; at 250 Hz it is -j
    assert env[3] == pytest.approx(2.2, rel=1e-12)
    assert env[2] == pytest.approx(math.hypot(1.0, 1.2), rel=1e-12)


def test_design_picks_the_highest_robust_cutoff() -> None:
    G = FirstOrder()
    filt = design_filter(G, gain=0.5)
    assert convergence(filt, G).peak_robust <= 0.9
    higher = LearningFilter(TS, "inverse", 0.5, min(filt.q_cutoff_hz * 10 ** (1 / 24), 500.0),
                            model=G)
    if higher.q_cutoff_hz > filt.q_cutoff_hz * 1.0001:
        assert convergence(higher, G).peak_robust > 0.9
    # a wider identified bound can only lower the cutoff
    loose = design_filter(FirstOrder(bound=0.8), gain=0.5)
    assert loose.q_cutoff_hz <= filt.q_cutoff_hz


def test_no_robust_cutoff_is_refused() -> None:
    with pytest.raises(ParameterError, match="no Q cutoff"):
        design_filter(FirstOrder(bound=5.0), gain=1.5)


def test_spectral_derivatives_of_a_period() -> None:
    n = 256
    t = np.arange(n) * TS
    w = 2 * math.pi / (n * TS) * 3
    rows = derivatives(np.sin(w * t), TS, periodic=True)
    np.testing.assert_allclose(rows[:, 1], w * np.cos(w * t), atol=1e-9 * w)
    np.testing.assert_allclose(rows[:, 2], -w * w * np.sin(w * t), atol=1e-9 * w * w)


def test_difference_derivatives_are_exact_on_a_quadratic() -> None:
    t = np.arange(50) * TS
    rows = derivatives(3.0 * t * t - t + 2.0, TS, periodic=False)
    np.testing.assert_allclose(rows[:, 1], 6.0 * t - 1.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rows[:, 2], 6.0, rtol=1e-6)


def test_bad_input_names_what_is_wrong() -> None:
    G = FirstOrder()
    with pytest.raises(ParameterError, match="gain must be in"):
        LearningFilter(TS, "inverse", 2.5, 100.0, model=G)
    with pytest.raises(ParameterError, match="needs a loop model"):
        LearningFilter(TS, "inverse", 0.5, 100.0)
    with pytest.raises(ParameterError, match="law must be one of"):
        LearningFilter(TS, "bogus", 0.5, 100.0)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="q_cutoff_hz"):
        LearningFilter(TS, "p", 0.5, 900.0)
    filt = LearningFilter(TS, "p", 0.5, 100.0)
    with pytest.raises(DataError, match="same length"):
        update(filt, np.zeros(5), np.zeros(6), periodic=True)
    with pytest.raises(DataError, match="index 2"):
        update(filt, np.zeros(5), [0, 0, np.nan, 0, 0], periodic=False)


def test_noise_cutoff_stops_above_the_repeating_lines() -> None:
    """Lines at 5, 10 and 20 Hz (1 um) under white noise (0.1 um RMS, independent in the
    two records): learning pays up to the third-octave band holding 20 Hz and no higher
    (the bands above hold noise only: their repeating power estimate is Re(A conj B), of
    mean zero and a spread far below g / (2 - g) of the noise over their many bins)."""
    n = 4000  # 0.25 Hz bins
    t = np.arange(n) * TS
    rep = 1e-6 * sum(np.sin(2 * math.pi * f * t + f) for f in (5.0, 10.0, 20.0))
    rng = np.random.default_rng(7)
    a = rep + 1e-7 * rng.standard_normal(n)
    b = rep + 1e-7 * rng.standard_normal(n)
    fc = noise_cutoff(a, b, TS, gain=0.6)
    f_lo = MIN_BAND_BINS * 0.25  # one band below 32 bins, then third octaves
    band = math.floor(3 * math.log2(20.0 / f_lo))
    assert fc == pytest.approx(f_lo * 2 ** ((band + 1) / 3), rel=1e-12)
    # without noise learning adds nothing, so it pays in every band (up to Nyquist)
    assert noise_cutoff(rep, rep, TS, gain=0.6) == 0.5 / TS
    # noise alone: no band pays beyond its scatter (three standard deviations; these two
    # records, seeded, pass none), so Q is left with the lowest band's lower edge
    assert noise_cutoff(a - rep, b - rep, TS, gain=0.6) == pytest.approx(f_lo, rel=1e-12)
    with pytest.raises(DataError, match="same length"):
        noise_cutoff(a, b[:-1], TS, gain=0.6)
    with pytest.raises(ParameterError, match="gain"):
        noise_cutoff(a, b, TS, gain=2.0)


def test_a_finite_trial_keeps_a_constant_correction_up_to_its_ends() -> None:
    """With no error, Q on a constant correction (a DC signal, where Q = 1) returns it
    unchanged at every sample, the trial's ends included (held, not zero-padded)."""
    filt = LearningFilter(TS, "p", 0.5, 50.0)
    delta = np.full(300, 1e-6)
    for _ in range(10):
        delta = update(filt, delta, np.zeros(300), periodic=False)
    np.testing.assert_allclose(delta, 1e-6, rtol=1e-9)
