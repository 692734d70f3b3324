"""Identification: exact recovery from PI data, fit of the Bouc–Wen truth, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from piezodob.errors import DataError, ParameterError, PiezodobTypeError
from piezodob.hysteresis import ModifiedPI, PrandtlIshlinskii, fit_pi, uniform_thresholds


def _quasi_static_input(n: int = 6000) -> np.ndarray:
    # decreasing-amplitude sine around 50 V: nested loops, -20..120 V
    t = np.arange(n) / n
    return 50.0 + 70.0 * np.cos(2 * np.pi * 5 * t) * (1.0 - 0.8 * t)


def test_classical_recovers_exact_weights() -> None:
    v = _quasi_static_input()
    r = uniform_thresholds(v, 10)
    w = np.array([2.0, 0.5, 0.0, 0.8, 0.3, 0.1, 0.6, 0.2, 0.05, 0.4]) * 1e-6  # m/V
    x = PrandtlIshlinskii(r, w, offset=3e-6).apply(v)
    fit = fit_pi(v, x, n_operators=10)
    np.testing.assert_array_equal(fit.model.thresholds, r)
    np.testing.assert_allclose(fit.model.weights, w, rtol=1e-6, atol=1e-6 * w.max())
    assert fit.model.offset == pytest.approx(3e-6, rel=1e-6)
    assert fit.report.rms_error_pct < 1e-6


def test_user_thresholds_are_used() -> None:
    v = _quasi_static_input()
    r = np.array([0.0, 3.0, 11.0, 40.0])
    w = np.array([1.0, 0.2, 0.7, 0.3])
    x = PrandtlIshlinskii(r, w).apply(v)
    fit = fit_pi(v, x, thresholds=r)
    np.testing.assert_allclose(fit.model.weights, w, rtol=1e-6)


def test_asymmetric_recovers_exact_model() -> None:
    v = _quasi_static_input()
    r = uniform_thresholds(v, 6)
    w = np.array([1.5, 0.6, 0.3, 0.4, 0.2, 0.1])
    p = PrandtlIshlinskii(r, w).apply(v)  # the signal the dead zone sees
    assert p.min() < 0.0
    d = np.array([0.5 * p.min(), 0.0, 0.4 * p.max(), 0.7 * p.max()])
    g = np.array([0.3, 1.0, -0.25, -0.3])  # saturating on top, stiffer at the bottom
    x = ModifiedPI(r, w, d, g, offset=-4.0).apply(v)
    fit = fit_pi(v, x, n_operators=6, model="asymmetric", dz_thresholds=d)
    assert isinstance(fit.model, ModifiedPI)
    assert fit.report.rms_error_pct < 1e-6
    np.testing.assert_allclose(fit.model.weights, w, rtol=1e-6)
    np.testing.assert_allclose(fit.model.dz_weights, g, rtol=1e-6, atol=1e-9)
    fit.model.inverse()  # invertible by construction


def test_asymmetric_beats_classical_on_asymmetric_data() -> None:
    v = _quasi_static_input()
    r = uniform_thresholds(v, 8)
    w = np.linspace(1.0, 0.2, 8)
    x = ModifiedPI(r, w, [0.0, 150.0], [1.0, -0.5]).apply(v)
    classical = fit_pi(v, x, n_operators=8).report.rms_error
    asym = fit_pi(v, x, n_operators=8, model="asymmetric").report.rms_error
    assert asym < 0.2 * classical


@pytest.mark.parametrize("model", ["classical", "asymmetric"])
def test_fitted_models_are_invertible(model: str) -> None:
    rng = np.random.default_rng(3)
    v = _quasi_static_input()
    x = np.tanh(v / 80.0) + 0.02 * rng.normal(size=v.size)  # not a PI model, noisy
    fitted = fit_pi(v, x, n_operators=12, model=model).model  # type: ignore[arg-type]
    assert fitted.weights[0] > 0 and np.all(fitted.weights >= 0)
    fitted.inverse()


@pytest.mark.parametrize(
    ("v", "x", "kwargs", "error", "match"),
    [
        ([0, 1, np.nan, 0], [0, 1, 2, 0], {}, DataError, r"v\[2\]"),
        ([0, 1, 2, 0], [0, np.inf, 2, 0], {}, DataError, r"x\[1\]"),
        ([0, 1, 2, 0], [0, 1, 2], {}, DataError, "same length"),
        ([0, 1, 2, 3], [0, 1, 2, 3], {}, DataError, "no reversal"),
        ([3, 3, 3, 3], [0, 1, 2, 3], {}, DataError, "no reversal"),
        ([0, 1], [0, 1], {}, DataError, "at least 3"),
        ([0, 1, 0], [0, 1, 0], {"n_operators": 0}, ParameterError, "n_operators must be >= 1"),
        ([0, 1, 0], [0, 1, 0], {"thresholds": [0.0, 2.0, 1.0]}, ParameterError,
         r"thresholds\[2\]"),
        ([0, 1, 0], [0, 1, 0], {"thresholds": [-1.0, 1.0]}, ParameterError, r"thresholds\[0\]"),
        ([0, 1, 0], [0, 1, 0], {"model": "preisach"}, ParameterError, "model must be one of"),
        ([0, 1, 0], [2, 2, 2], {}, DataError, "x is constant"),
        ([0, 1, 0], [0, 1, 0], {"n_operators": 2.5}, PiezodobTypeError, "integer"),
    ],
)
def test_bad_input(v, x, kwargs, error, match) -> None:
    with pytest.raises(error, match=match):
        fit_pi(np.asarray(v, dtype=float), np.asarray(x, dtype=float), **kwargs)


def _bouc_wen_identification_data(noise_rms: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    from piezodob.hysteresis.boucwen import BoucWenHysteresis
    from piezodob.hysteresis.signals import decreasing_triangle

    _, v = decreasing_triangle(-20.0, 120.0, 10, 2.0, 1e-3)
    x = BoucWenHysteresis().apply(v)
    if noise_rms:
        x = x + np.random.default_rng(7).normal(0.0, noise_rms, x.size)
    return v, x


@pytest.mark.parametrize("noise_rms", [0.0, 1e-9])
@pytest.mark.parametrize("model", ["classical", "asymmetric"])
def test_fits_bouc_wen_truth_below_one_percent(noise_rms: float, model: str) -> None:
    # The acceptance level (DESIGN.md: literature reaches 0.5-2 % of range);
    # 1 nm RMS noise is 2e-4 % of the 420 um range, so it must not change the verdict.
    v, x = _bouc_wen_identification_data(noise_rms)
    fit = fit_pi(v, x, n_operators=10, model=model)  # type: ignore[arg-type]
    assert fit.report.rms_error_pct < 1.0
    # about 420 um on the closed major loop; the first cycle starts on the virgin curve
    assert 400e-6 < fit.report.output_range < 460e-6
    fit.model.inverse()


def test_bouc_wen_validation_on_minor_loops() -> None:
    from piezodob.hysteresis import fit_report
    from piezodob.hysteresis.boucwen import BoucWenHysteresis
    from piezodob.hysteresis.signals import random_quasistatic

    v, x = _bouc_wen_identification_data()
    model = fit_pi(v, x, n_operators=10).model
    _, v_val = random_quasistatic(-20.0, 120.0, 20, 70.0, 1e-3, np.random.default_rng(1))
    rep = fit_report(model, v_val, BoucWenHysteresis().apply(v_val))
    # minor loops of Bouc-Wen do not close (a real model error for any PI model);
    # DESIGN.md's upper end of realistic identification errors is 2 % of range
    assert rep.rms_error_pct < 2.0
