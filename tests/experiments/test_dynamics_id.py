"""Identification of a loop's dynamics: exact recovery, the noise's covariance, the
bench's open loop against the ZOH of the paper's plant, excitations, overfit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.signal

from piezodob.control.dynamics import DynamicsModel
from piezodob.errors import DataError, ParameterError
from piezodob.experiments.dynamics_id import (
    bench_record,
    chirp,
    empirical_response,
    identify_dynamics,
    identify_record,
    make_excitation,
    multisine,
    prbs,
)

TS = 1e-3
B, A, D = (0.3, -0.1), (1.0, -1.5, 0.7), 2  # poles 0.75 +- 0.37j (|p| = 0.84)
TRUE = DynamicsModel(B, A, D, TS)
ORDERS = [(1, 0), (1, 1), (2, 0), (2, 1), (2, 2), (3, 1), (3, 2)]


def _ms(seed: int | None = None) -> np.ndarray:
    return multisine(TS, f_min=1.0, f_max=450.0, period=1000, periods=4).u


def test_a_known_system_is_recovered_exactly_without_noise() -> None:
    u = _ms()
    u2 = prbs(TS, f_max=400.0, bits=11, periods=2).u
    # an operating point: the output rests at 5 before the record, 3 before the other
    res = identify_dynamics(u, TRUE.response(u) + 5.0, TS, orders=ORDERS,
                            delays=(0, 1, 2, 3), validation=(u2, TRUE.response(u2) + 3.0, 0.0),
                            u_rest=0.0, period=1000)
    g = res.model
    assert (g.order, g.delay) == ((2, 1), 2)  # the parsimony rule: not (2, 2) or (3, 1)
    np.testing.assert_allclose(g.num, B, rtol=0, atol=1e-8)
    np.testing.assert_allclose(g.den, A, rtol=0, atol=1e-8)
    assert res.selected.validation_pct < 1e-6
    assert not res.overfit and res.validated and res.warnings == ()
    # the empirical response of the periodic record is exact at its lines
    assert res.empirical.method == "welch"  # the validation pair is not marked periodic
    emp = empirical_response(u, TRUE.response(u), TS, period=1000)
    assert emp.method == "periodic" and emp.f_hz.size == 450
    np.testing.assert_allclose(emp.G, TRUE.frequency_response(emp.f_hz), rtol=1e-9)
    np.testing.assert_allclose(emp.std_rel, 0.0, atol=1e-9)


def _oe_covariance(u: np.ndarray, sigma: float) -> np.ndarray:
    """sigma^2 (J^T J)^-1 at the true parameters (a1, a2, b0, b1), the output error's
    asymptotic covariance for white noise: J = d y_hat / d theta written out."""
    w = scipy.signal.lfilter([1.0], A, u)          # u / A
    g = scipy.signal.lfilter([1.0], A, TRUE.response(u))  # (B/A q^-d u) / A

    def sh(x: np.ndarray, s: int) -> np.ndarray:
        return np.r_[np.zeros(s), x[: x.size - s]]
    t = np.arange(u.size) / (u.size - 1)
    h = scipy.signal.lfilter([1.0], A, np.r_[1.0, np.zeros(u.size - 1)])
    # the nuisance: offset, quadratic drift, the initial state's free responses
    # (max(n, d + m) = 3 of them)
    nuisance = [np.ones(u.size), t, t * t, h, sh(h, 1), sh(h, 2)]
    J = np.column_stack([-sh(g, 1), -sh(g, 2), sh(w, D), sh(w, D + 1), *nuisance])
    return np.asarray(sigma**2 * np.linalg.inv(J.T @ J))[:4, :4]


def test_with_noise_the_coefficients_are_within_the_output_errors_covariance() -> None:
    rng = np.random.default_rng(4)
    u, u2 = _ms(), chirp(TS, f_min=1.0, f_max=400.0, duration=4.0).u
    sigma = 0.01  # 2 % of the output's RMS
    y = TRUE.response(u) + sigma * rng.standard_normal(u.size)
    y2 = TRUE.response(u2) + sigma * rng.standard_normal(u2.size)
    res = identify_dynamics(u, y, TS, orders=ORDERS, delays=(1, 2, 3), validation=(u2, y2),
                            u_rest=0.0, period=1000)
    g = res.model
    assert (g.order, g.delay) == ((2, 1), 2)
    sd = np.sqrt(np.diag(_oe_covariance(u, sigma)))
    err = np.r_[np.array(g.den[1:]) - A[1:], np.array(g.num) - B]
    assert np.all(np.abs(err) < 5.0 * sd), (err, sd)  # 5 sigma: ~1e-6 false alarms
    # the fit's RMS is the noise's, sigma sqrt(1 - p/N) within its sampling spread
    assert res.selected.fit_rms == pytest.approx(sigma, rel=0.05)
    # the bound covers the true model where the model was checked
    f = np.array(g.bound_freq_hz)
    rel = np.abs(TRUE.frequency_response(f) - g.frequency_response(f)) / np.abs(
        g.frequency_response(f))
    assert np.all(rel <= np.array(g.bound_rel))


def test_an_overfit_is_flagged_and_not_selected() -> None:
    rng = np.random.default_rng(1)
    u = rng.standard_normal(120)
    u2 = rng.standard_normal(2000)
    sigma = 0.3
    y = TRUE.response(u) + sigma * rng.standard_normal(u.size)
    y2 = TRUE.response(u2) + sigma * rng.standard_normal(u2.size)
    # forced to 8 + 9 parameters on 120 noisy samples: it fits the noise
    res = identify_dynamics(u, y, TS, orders=[(8, 8)], delays=(2,), validation=(u2, y2),
                            u_rest=0.0, trend=False, initial="rest")
    assert res.overfit and "overfit" in res.warnings[0]
    # given the choice, validation prefers the true structure's size
    res = identify_dynamics(u, y, TS, orders=[(2, 1), (8, 8)], delays=(2,),
                            validation=(u2, y2), u_rest=0.0, trend=False, initial="rest")
    assert res.model.order == (2, 1)
    # and without a validation record the user is told
    res = identify_dynamics(u, y, TS, orders=[(2, 1)], delays=(2,), u_rest=0.0)
    assert not res.validated and "no validation record" in res.warnings[0]


def test_excitations() -> None:
    ex = multisine(TS, f_min=2.0, f_max=100.0, period=500, periods=3, amplitude=2.0)
    assert ex.u.size == 1500 and ex.period == 500 and ex.band == (2.0, 100.0)
    assert np.max(np.abs(ex.u)) == pytest.approx(2.0, rel=1e-12)
    np.testing.assert_array_equal(ex.u[:500], ex.u[500:1000])
    spec = np.abs(np.fft.rfft(ex.u[:500]))
    lines = np.arange(1, 51)  # 2 Hz resolution: lines 1..50
    np.testing.assert_allclose(spec[lines], spec[1], rtol=1e-9)  # flat
    assert np.all(spec[51:] < 1e-9 * spec[1]) and spec[0] < 1e-9 * spec[1]
    p = prbs(TS, f_max=100.0, bits=5, periods=2, amplitude=0.5)
    assert set(np.unique(p.u)) == {-0.5, 0.5} and p.period == 31 * 4
    c = chirp(TS, f_min=1.0, f_max=50.0, duration=2.0)
    assert c.u.size == 2000 and c.u[0] == 0.0 and c.period is None
    e = make_excitation("multisine", TS, f_min=1.0, f_max=200.0, duration=4.0,
                        amplitude=1e-5, periods=4)
    assert e.period == 1000 and e.band == (1.0, 200.0)
    with pytest.raises(ParameterError, match="excitation must be one of"):
        make_excitation("noise", TS, f_min=1.0, f_max=2.0, duration=1.0, amplitude=1.0)
    with pytest.raises(ParameterError, match="f_max <= 1/\\(2 Ts\\)"):
        multisine(TS, f_min=1.0, f_max=600.0, period=1000, periods=1)


def test_bad_records_are_refused() -> None:
    with pytest.raises(DataError, match="same length"):
        identify_dynamics(np.ones(100), np.ones(99), TS)
    with pytest.raises(DataError, match="too few"):
        identify_dynamics(np.ones(20), np.ones(20), TS)


def _exact_bench(plant: dict | None = None) -> tuple:
    """The default bench with the identified model as the truth's hysteresis (so the
    compensator is its exact inverse) and no creep: the open loop is the linear plant."""
    from piezodob.experiments import identify_bench
    from piezodob.experiments.bench import bench_from

    hyst = identify_bench(quick=True)
    bench = bench_from({}, {"creep": False, **(plant or {})})
    return dataclasses.replace(bench, plant=dataclasses.replace(bench.plant,
                                                                 pi_truth=hyst)), hyst


def test_the_bench_open_loop_is_the_zoh_of_the_papers_plant_within_the_bound() -> None:
    bench, hyst = _exact_bench()
    ex = make_excitation("multisine", TS, f_min=1.0, f_max=450.0, duration=4.0,
                         amplitude=10e-6, periods=4)
    r1 = bench_record(bench, hyst, ex)
    r2 = bench_record(bench, hyst, ex, seed=7)
    res = identify_record(r1, r2, orders=[(1, 0), (2, 0), (2, 1), (3, 2)], delays=(0, 1, 2))
    p = bench.plant
    num, den, _ = scipy.signal.cont2discrete(([p.k], [p.m, p.c, p.k]), TS, method="zoh")
    zoh = DynamicsModel.from_transfer(num.ravel(), den, TS)
    g = res.model
    assert (g.order, g.delay) == ((2, 1), 1) == (zoh.order, zoh.delay)
    f = np.array(g.bound_freq_hz)
    gm = g.frequency_response(f)
    rel = np.abs(zoh.frequency_response(f) - gm) / np.abs(gm)
    assert np.all(rel <= np.array(g.bound_rel))
    # and well within it where the loop works (below 100 Hz): the ADC, the DAC and the
    # sensor noise only (1 nm on a 10 um excitation)
    assert np.all(rel[f < 100.0] < 2e-3)
    assert g.dc_gain == pytest.approx(1.0, abs=2e-3)
    assert r1.meta["loop"] == "open-loop" and r1.u_rest == pytest.approx(150e-6)


def test_the_resonant_stages_mode_is_identified_at_the_payload_sensor() -> None:
    """500 Hz, zeta 0.02, sampled at 10 kHz: the identified poles hold the mode."""
    bench, hyst = _exact_bench({"mode": {"frequency_hz": 500.0, "zeta": 0.02}})
    bench = dataclasses.replace(bench, Ts=1e-4)
    ex = make_excitation("multisine", 1e-4, f_min=5.0, f_max=2000.0, duration=0.8,
                         amplitude=5e-6, periods=4)
    r1 = bench_record(bench, hyst, ex)
    r2 = bench_record(bench, hyst, ex, seed=3)
    res = identify_record(r1, r2, orders=[(2, 1), (4, 3)], delays=(1,))
    g = res.model
    assert g.order == (4, 3)
    s = np.log(g.poles.astype(complex)) / 1e-4  # the continuous poles
    mode = s[np.argmax(np.abs(s.imag))]
    # the true coupled mode: the eigenvalues of the two masses (actuator + payload)
    p, sm = bench.plant, bench.plant.second_mode
    m, c, k, m2, c2, k2 = p.m, p.c, p.k, sm.mass, sm.damping, sm.stiffness
    Am = np.array([[0.0, 1.0, 0.0, 0.0], [-(k + k2) / m, -(c + c2) / m, k2 / m, c2 / m],
                   [0.0, 0.0, 0.0, 1.0], [k2 / m2, c2 / m2, -k2 / m2, -c2 / m2]])
    lam = np.linalg.eigvals(Am)
    true = lam[np.argmax(np.abs(lam.imag))]
    # between fn (actuator held) and fn sqrt(1 + m2/m) (actuator free)
    assert 500.0 <= abs(true) / (2 * np.pi) <= 500.0 * np.sqrt(1 + 0.1 / 2.0)
    assert abs(mode) == pytest.approx(abs(true), rel=2e-3)
    assert -mode.real / abs(mode) == pytest.approx(-true.real / abs(true), rel=0.05)
